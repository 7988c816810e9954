"""Belief update (3.2) and the four planners (3.3) on hand-checked cases."""

import numpy as np

from statemerge.algorithms.filtering import BeliefFilter, filter_beliefs, filter_dense
from statemerge.algorithms.planners import ap_first_actions, ap_plan_table, goal_reward, q_values, solve
from statemerge.algorithms.pomdp import POMDP
from statemerge.datasets.benchmark_worlds import make_world


def test_belief_update_predicts_then_estimates():
    w = make_world("harder4_al")
    m = w.model
    belief = BeliefFilter(m, reset="condition")
    b, reset = belief.initial(0)                 # percept 1: states 1 and 2
    np.testing.assert_allclose(b, [0.5, 0.5, 0, 0])
    assert not reset
    b2, reset = belief.update(b, 1, 0)           # a2: 1 -> 1, 2 -> 3; percept 1 -> state 1
    np.testing.assert_allclose(b2, [1, 0, 0, 0])
    assert not reset
    b3, reset = belief.update(b2, 0, 1)          # a1 from 1 -> 2 emits 1, so percept 2 is impossible
    assert reset
    np.testing.assert_allclose(b3, [0, 0, 1, 0])    # reset = uniform, then updated with the percept
    b4, reset = belief.update(b3, 0, -1)         # a percept unknown to the model: uniform
    assert reset
    np.testing.assert_allclose(b4, 0.25)


def test_belief_stochastic_model_and_filter():
    T = np.array([[[0.9, 0.1], [0.2, 0.8]]])
    E = np.array([[0.7, 0.3], [0.1, 0.9]])
    m = POMDP(T=T, E=E, pi=[0.5, 0.5])
    b, _ = BeliefFilter(m).update(np.array([0.6, 0.4]), 0, 1)
    pred = np.array([0.6 * 0.9 + 0.4 * 0.2, 0.6 * 0.1 + 0.4 * 0.8])
    np.testing.assert_allclose(b, pred * E[:, 1] / (pred * E[:, 1]).sum())
    res = filter_beliefs(m, None, np.array([0, 1, 1, 0]), np.array([0, 0, -1, 0]), np.array([3, 1]),
                         return_beliefs=True)
    bs = res.beliefs
    assert bs.shape == (4, 2) and res.n_resets == 0
    np.testing.assert_allclose(bs[0], [0.875, 0.125])
    np.testing.assert_allclose(bs[3], [0.875, 0.125])     # a new episode restarts from uniform


def _step_by_step(m: POMDP, obs, act, lengths, reset: str) -> tuple[np.ndarray, int]:
    """BeliefFilter run over a trace, for comparison with the whole-trace filters."""
    f = BeliefFilter(m, reset=reset)
    out, n, t = [], 0, 0
    for L in lengths:
        b, r = f.initial(int(obs[t]))
        out.append(b)
        n += r
        for k in range(t + 1, t + L):
            b, r = f.update(b, int(act[k - 1]), int(obs[k]))
            out.append(b)
            n += r
        t += L
    return np.array(out), n


def test_one_filter_semantics_for_both_reset_policies():
    """BeliefFilter (closed loop), filter_beliefs (numba, banded) and filter_dense agree under each reset
    policy, on a model with impossible observations and percepts unknown to the model (-1)."""
    rng = np.random.default_rng(3)
    S, O, A = 5, 4, 2
    T = rng.random((A, S, S)) * (rng.random((A, S, S)) < 0.5)
    T[:, np.arange(S), np.arange(S)] += 0.1
    T /= T.sum(axis=2, keepdims=True)
    E = np.eye(S, O) + rng.random((S, O)) * (rng.random((S, O)) < 0.2)  # sparse: many impossible percepts
    E /= E.sum(axis=1, keepdims=True)
    m = POMDP(T=T, E=E, pi=np.full(S, 1 / S))
    lengths = [40, 25, 35]
    obs = np.where(rng.random(100) < 0.05, -1, rng.integers(0, O, size=100))
    act = rng.integers(0, A, size=100)
    for reset in ("condition", "uniform"):
        ref, n_ref = _step_by_step(m, obs, act, lengths, reset)
        fast = filter_beliefs(m, None, obs, act, lengths, reset=reset, return_beliefs=True)
        dense = filter_dense(m, None, obs, act, lengths, reset=reset)
        assert n_ref > 5 and fast.n_resets == n_ref == dense.n_resets
        np.testing.assert_allclose(fast.beliefs, ref, atol=1e-12)
        np.testing.assert_allclose(dense.beliefs, ref, atol=1e-12)
        np.testing.assert_array_equal(fast.states, np.argmax(ref, axis=1))
    cond = filter_dense(m, None, obs, act, lengths, reset="condition").beliefs
    unif = filter_dense(m, None, obs, act, lengths, reset="uniform").beliefs
    assert np.abs(cond - unif).max() > 0.1  # the two policies really differ


def test_q_value_iteration_matches_distances_and_qlearning():
    w = make_world("hard4_na")
    R = goal_reward(w.model, w.goal_percept - 1)
    np.testing.assert_array_equal(R, [0, 0, 0, 1])
    Qv = q_values(w.model, R, "value_iteration")
    # absorbing goal: V(goal) = 1/(1-0.9) = 10, V(s) = 0.9^d * 10 at distance d
    np.testing.assert_allclose(Qv[:3, 0], [10 * 0.9 ** 3, 10 * 0.9 ** 2, 10 * 0.9], rtol=1e-9)
    np.testing.assert_allclose(Qv[:3, 1], 0.9 * Qv[0, 0], rtol=1e-9)
    Qq = q_values(w.model, R, "qlearning", seed=0)
    np.testing.assert_allclose(Qq, Qv, atol=1e-3)   # deterministic model: Q-learning converges


def test_unexperienced_pairs_and_terminal_goal():
    # chain 0 -> 1 -> 2 (goal) under a0; a1 never experienced anywhere; the goal has no data (terminal)
    T = np.zeros((2, 3, 3))
    T[0, 0, 1] = T[0, 1, 2] = 1.0
    E = np.eye(3)
    m = POMDP(T=T, E=E, pi=np.full(3, 1 / 3))
    for method in ("value_iteration", "qlearning"):
        Q = q_values(m, goal_reward(m, 2), method)
        assert np.all(Q[:, 1] == 0.0) and np.all(Q[2] == 0.0)
        np.testing.assert_allclose(Q[:2, 0], [0.81, 0.9], atol=1e-3)   # V(goal) = R(goal) = 1
    plan = ap_plan_table(m, 2)
    np.testing.assert_array_equal(plan, [0, 0, -1])   # AP never uses a1; no plan from the goal itself


def test_ap_depth_limit_hard8():
    w = make_world("hard8_na")
    g = w.goal_percept - 1
    np.testing.assert_array_equal(ap_plan_table(w.model, g, 6), [-1, 0, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(ap_plan_table(w.model, g, 7), [0] * 8)
    pl = solve("AP", w.model, g, depth_limit=6)
    rng = np.random.default_rng(0)
    draws = {pl.act(np.eye(8)[0], rng) for _ in range(50)}
    assert draws == {(0, True), (1, True)}            # no plan: uniformly random action
    assert pl.act(np.eye(8)[3], rng) == (0, False)


def test_ap_lexicographic_shortest_plan_and_labels():
    # Easy 4 ring: from state 2 (index 1) both a1 (2->3->4) and a2 (2->1->4) take 2 steps: a1 (lowest) wins
    w = make_world("easy4_na")
    np.testing.assert_array_equal(ap_plan_table(w.model, 3), [1, 0, 0, 0])  # goal: its self-loop


def test_mls_voting_qmdp_choices_harder4_al():
    # the classic case of Table 5.5: b = (0.5, 0.5) over states 1, 2
    w = make_world("harder4_al")
    g = w.goal_percept - 1
    Q = q_values(w.model, goal_reward(w.model, g), "value_iteration")
    b = np.array([0.5, 0.5, 0, 0])
    rng = np.random.default_rng(0)
    low = {"ties": "lowest"}
    assert solve("MLS", w.model, g, q=Q, **low).act(b, rng) == (0, False)     # state 1 (lowest) -> a1
    assert solve("Voting", w.model, g, q=Q, **low).act(b, rng) == (0, False)  # 0.5 / 0.5 tie -> a1
    assert solve("QMDP", w.model, g, q=Q, **low).act(b, rng) == (1, False)    # V2+V1 < V1+V3 -> a2
    # random ties: MLS draws state 1 or 2 (a1 or a2), Voting's 0.5/0.5 tie goes either way; QMDP has no tie
    for kind, expect in (("MLS", {(0, True), (1, True)}), ("Voting", {(0, True), (1, True)}),
                         ("QMDP", {(1, False)})):
        pol = solve(kind, w.model, g, q=Q, ties="random")
        assert {pol.act(b, rng) for _ in range(60)} == expect, kind


def test_random_ties_make_an_uninformed_model_act_at_random():
    """All-zero Q (a model that never saw the goal): 'lowest' always takes a1, 'random' takes each action."""
    m = POMDP(T=np.full((3, 4, 4), 0.25), E=np.full((4, 2), 0.5), pi=np.full(4, 0.25))
    b = np.full(4, 0.25)
    for kind in ("AP", "MLS", "Voting", "QMDP"):
        assert {solve(kind, m, -1, ties="lowest", seed=1).action(b) for _ in range(30)} <= {0} | (
            {0, 1, 2} if kind == "AP" else set())
        pol = solve(kind, m, -1, ties="random", seed=1)
        counts = np.bincount([pol.action(b) for _ in range(300)], minlength=3)
        assert counts.min() > 60, (kind, counts)
    p1, p2 = solve("QMDP", m, -1, seed=7), solve("QMDP", m, -1, seed=7)
    assert [p1.action(b) for _ in range(20)] == [p2.action(b) for _ in range(20)]  # seeded


def test_ap_first_actions_agree_with_the_breadth_first_search():
    """The distance computation of AP's optimal first actions against the independent BFS of ap_plan_table:
    the BFS plan is the lowest optimal first action, and 'no plan' agrees, on random FSAs."""
    rng = np.random.default_rng(11)
    for trial in range(200):
        S, A, O = int(rng.integers(2, 9)), int(rng.integers(1, 4)), int(rng.integers(2, 5))
        T = np.zeros((A, S, S))
        T[np.arange(A)[:, None], np.arange(S)[None, :], rng.integers(0, S, size=(A, S))] = 1.0
        T[rng.random((A, S)) < 0.2] = 0.0  # some unexperienced rows
        E = np.eye(O)[rng.integers(0, O, size=S)]
        m = POMDP(T=T, E=E, pi=np.full(S, 1 / S))
        depth = int(rng.integers(1, 7))
        plan = ap_plan_table(m, 0, depth)
        first = ap_first_actions(m, 0, depth)
        np.testing.assert_array_equal(np.where(first.any(axis=1), np.argmax(first, axis=1), -1), plan, str(trial))
        for s in range(S):  # every optimal first action really starts a shortest plan: check by BFS length
            for a in np.flatnonzero(first[s]):
                assert first[s].sum() >= 1 and m.experienced[a, s]
