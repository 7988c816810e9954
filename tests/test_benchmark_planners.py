"""Belief update (3.2) and the four planners (3.3) on hand-checked cases."""

import numpy as np

from statemerge.algorithms import belief
from statemerge.algorithms.planners import ap_plan_table, goal_reward, make_planner, q_values
from statemerge.algorithms.pomdp import POMDP
from statemerge.datasets.benchmark_worlds import make_world


def test_belief_update_predicts_then_estimates():
    w = make_world("harder4_al")
    m = w.model
    b, reset = belief.initial(0, m)                 # percept 1: states 1 and 2
    np.testing.assert_allclose(b, [0.5, 0.5, 0, 0])
    assert not reset
    b2, reset = belief.update(b, 1, 0, m)           # a2: 1 -> 1, 2 -> 3; percept 1 -> state 1
    np.testing.assert_allclose(b2, [1, 0, 0, 0])
    assert not reset
    b3, reset = belief.update(b2, 0, 1, m)          # a1 from 1 -> 2 emits 1, so percept 2 is impossible
    assert reset
    np.testing.assert_allclose(b3, [0, 0, 1, 0])    # reset = uniform, then updated with the percept
    b4, reset = belief.update(b3, 0, -1, m)         # a percept unknown to the model: uniform
    assert reset
    np.testing.assert_allclose(b4, 0.25)


def test_belief_stochastic_model_and_filter():
    T = np.array([[[0.9, 0.1], [0.2, 0.8]]])
    E = np.array([[0.7, 0.3], [0.1, 0.9]])
    m = POMDP(T=T, E=E, pi=[0.5, 0.5])
    b, _ = belief.update(np.array([0.6, 0.4]), 0, 1, m)
    pred = np.array([0.6 * 0.9 + 0.4 * 0.2, 0.6 * 0.1 + 0.4 * 0.8])
    np.testing.assert_allclose(b, pred * E[:, 1] / (pred * E[:, 1]).sum())
    bs, resets = belief.filter_beliefs(m, np.array([0, 1, 1, 0]), np.array([0, 0, -1, 0]), np.array([3, 1]))
    assert bs.shape == (4, 2) and resets == 0
    np.testing.assert_allclose(bs[0], [0.875, 0.125])
    np.testing.assert_allclose(bs[3], [0.875, 0.125])     # a new episode restarts from uniform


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
    pl = make_planner("AP", w.model, g, depth_limit=6)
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
    assert make_planner("MLS", w.model, g, q=Q).act(b, rng)[0] == 0      # state 1 (lowest) -> a1
    assert make_planner("Voting", w.model, g, q=Q).act(b, rng)[0] == 0   # 0.5 / 0.5 tie -> a1
    assert make_planner("QMDP", w.model, g, q=Q).act(b, rng)[0] == 1     # V2+V1 < V1+V3 -> a2
