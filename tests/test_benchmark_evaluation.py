"""Closed-loop evaluation, Table 5.5 with the true models, random baselines and the z test of 5.4."""

import math

import numpy as np
import pytest

from statemerge.algorithms.evaluation import (
    cell_stats,
    evaluate_model,
    random_baseline_exact,
    random_baseline_sim,
    z_statistic,
)
from statemerge.algorithms.planners import PLANNERS
from statemerge.algorithms.pomdp import POMDP
from statemerge.datasets.benchmark_worlds import WORLD_NAMES, make_world
from statemerge.datasets.thesis_tables import THESIS_TABLES

# Computed by hand from the world definitions (not from the thesis): optimal rewards, averaged over starts
OPTIMAL = {
    "easy4": (1 + 0.9 + 0.81 + 0.9) / 4,
    "easy8": (1 + 2 * (0.9 + 0.81 + 0.729) + 0.6561) / 8,
    "hard4": (1 + 0.9 + 0.81 + 0.729) / 4,
    "gold6": (1 + 0.6561 + 0.9 + 0.9 + 0.729 + 0.81) / 6,
}
FULLY_OBSERVABLE = [w for w in WORLD_NAMES if w.endswith("_na")]


def mdp_optimum(world: POMDP, goal: int, gamma: float = 0.9) -> np.ndarray:
    """Exact optimal value of reaching ``goal`` (reward gamma ** steps) from each state: value iteration on the
    state space, written independently of the planners (no Q, no beliefs), shape (S,)."""
    V = np.zeros(world.n_states)
    V[goal] = 1.0
    for _ in range(10_000):
        new = gamma * np.einsum("ast,t->as", world.T, V).max(axis=0)
        new[goal] = 1.0
        if np.max(np.abs(new - V)) < 1e-15:
            break
        V = new
    return V


def test_mdp_optimum_matches_hand_computed_values():
    for name in ("easy4_na", "easy8_na", "hard4_na", "gold6_na"):
        w = make_world(name)
        assert mdp_optimum(w.model, w.goal).mean() == pytest.approx(OPTIMAL[name.split("_")[0]], abs=1e-12)


@pytest.mark.parametrize("name", FULLY_OBSERVABLE)
def test_true_model_planners_reach_the_exact_optimum_in_fully_observable_worlds(name):
    """With the true model of a fully observable world the belief is the true state, so MLS, Voting and QMDP
    (exact Q) and AP (depth limit >= the world's size) must score exactly the MDP optimum, under either tie rule.
    Thesis Q-learning (1000 sweeps) must reach it too in these deterministic worlds."""
    w = make_world(name)
    opt = mdp_optimum(w.model, w.goal).mean()
    for ties in ("random", "lowest"):
        got = evaluate_model(w.model, w.goal, str(w.goal_percept), w.model, q_method="value_iteration",
                             depth_limit=w.n_states, ties=ties, seed=3)
        for p in PLANNERS:
            assert got[p] == pytest.approx(opt, abs=1e-12), (name, ties, p, got[p], opt)
    got = evaluate_model(w.model, w.goal, str(w.goal_percept), w.model, planners=("MLS", "QMDP"), seed=3)
    assert got["MLS"] == pytest.approx(opt, abs=1e-12) and got["QMDP"] == pytest.approx(opt, abs=1e-12)


def test_depth_limit_effect_on_a_constructed_chain():
    """Hard 8 NA: from state 1 the only plan has 7 actions. With depth_limit 6 AP has no plan there and acts at
    random (a1 advances, a2 stays), so V1 = 0.9 (V2 + V1) / 2 with V2 = 0.9**6 from the plan: V1 = 0.45 V2 / 0.55.
    With depth_limit 7 it plans: V1 = 0.9**7."""
    w = make_world("hard8_na")
    v2 = 0.9 ** 6
    exact_v1 = 0.45 * v2 / 0.55
    from statemerge.algorithms.evaluation import evaluate_planner
    from statemerge.algorithms.planners import solve

    g = w.goal_percept - 1
    per7 = evaluate_planner(w.model, w.goal, w.model, solve("AP", w.model, g, depth_limit=7), seed=0)
    np.testing.assert_allclose(per7, mdp_optimum(w.model, w.goal), atol=1e-12)
    per6 = evaluate_planner(w.model, w.goal, w.model, solve("AP", w.model, g, depth_limit=6), seed=0,
                            rollouts=4000)
    np.testing.assert_allclose(per6[1:], mdp_optimum(w.model, w.goal)[1:], atol=1e-12)  # within reach: optimal
    # 4000 runs from state 1: the sd of one run's reward is < 0.2, so 4 SE < 0.013
    assert abs(per6[0] - exact_v1) < 0.013 and exact_v1 < 0.9 ** 7 - 0.04


def test_uninformed_model_scores_random_under_random_ties():
    """A uniform model (T, E, pi) that knows the goal percept acts at random under random ties: each planner's
    score is the random walk's exact value within sampling noise; under lowest ties it always takes a1."""
    from statemerge.algorithms.baselines import Uninformed
    from statemerge.algorithms.trace import Trace

    w = make_world("hard4_na")
    tr = Trace(np.arange(4), [0] * 3 + [-1], [4], n_obs=4, obs_labels=w.model.obs_labels,
               action_labels=w.model.action_labels)
    m = Uninformed(n_states=4).fit(tr).model_
    exact = random_baseline_exact(w.model, w.goal)
    got = evaluate_model(w.model, w.goal, "4", m, seed=1, rollouts=150)
    for p in PLANNERS:
        assert abs(got[p] - exact) < 0.04, (p, got[p], exact)   # 3 x 150 random runs: 4 SE < 0.04
    assert max(got.values()) < mdp_optimum(w.model, w.goal).mean() - 0.15
    low = evaluate_model(w.model, w.goal, "4", m, planners=("MLS",), ties="lowest")
    assert low["MLS"] == pytest.approx(mdp_optimum(w.model, w.goal).mean())   # a1 is optimal in Hard: luck


def test_harder4_al_exact_values():
    # belief (0.5, 0.5) over states 1, 2: MLS/Voting take a1 forever from 1 and 2 -> (0 + 0 + .9 + 1)/4
    w = make_world("harder4_al")
    got = evaluate_model(w.model, w.goal, "3", w.model, q_method="value_iteration", ties="lowest")
    assert got["MLS"] == pytest.approx(0.475) and got["Voting"] == pytest.approx(0.475)
    assert got["AP"] == pytest.approx(0.475)
    assert got["QMDP"] == pytest.approx((0.6561 + 0.81 + 0.9 + 1) / 4)


def test_random_baseline_exact_closed_form_and_simulation():
    w = make_world("easy4_na")
    v1 = 0.45 / 0.595                       # V1 = V3 = .45 + .45 V2, V2 = .9 V1
    assert random_baseline_exact(w.model, w.goal) == pytest.approx((2 * v1 + 0.9 * v1 + 1) / 4, abs=1e-12)
    for name in WORLD_NAMES:
        w = make_world(name)
        ex = random_baseline_exact(w.model, w.goal)
        assert ex == pytest.approx(random_baseline_exact(w.model, w.goal, max_steps=250), abs=1e-9)
        sim = random_baseline_sim(w.model, w.goal, rollouts=150, seed=2)
        se = sim.std(ddof=1) / math.sqrt(len(sim))
        assert abs(sim.mean() - ex) < 4 * se, (name, ex, sim.mean(), se)
    # documented differences from the thesis's (simulated) random column, not fitted
    assert random_baseline_exact(make_world("easy8_na").model, 7) == pytest.approx(0.5195, abs=1e-4)
    g6 = make_world("gold6_na")
    assert random_baseline_exact(g6.model, 0, actions=[0, 1]) == pytest.approx(1.9 / 6)


def test_learned_model_with_other_labels_and_state_order():
    """A model whose states are permuted and whose obs labels come in another order plays identically."""
    w = make_world("harder8_al")
    perm = np.random.default_rng(0).permutation(w.n_states)
    inv = np.argsort(perm)
    operm = np.random.default_rng(1).permutation(w.n_percepts)
    T = w.model.T[:, perm][:, :, perm]
    E = w.model.E[perm][:, operm]
    m = POMDP(T=T, E=E, pi=w.model.pi[perm], action_labels=list(w.model.action_labels),
              obs_labels=[w.model.obs_labels[i] for i in operm])
    assert np.array_equal(inv[perm], np.arange(w.n_states))
    got = evaluate_model(w.model, w.goal, str(w.goal_percept), m, planners=("QMDP",), ties="lowest",
                         q_method="value_iteration")
    ref = evaluate_model(w.model, w.goal, str(w.goal_percept), w.model, planners=("QMDP",), ties="lowest",
                         q_method="value_iteration")
    assert got["QMDP"] == pytest.approx(ref["QMDP"], abs=1e-12)
    # a model that knows none of the percepts has no goal: Q = 0, so a1 (lowest) always; in Harder 8 that
    # only reaches the goal from state 7 (and the goal start earns 1)
    m2 = POMDP(T=T, E=E, pi=m.pi, action_labels=m.action_labels, obs_labels=[f"x{i}" for i in range(8)])
    got2 = evaluate_model(w.model, w.goal, str(w.goal_percept), m2, planners=("MLS",), ties="lowest")
    assert got2["MLS"] == pytest.approx((1 + 0.9) / 8)


def test_seeded_and_deterministic():
    w = make_world("hard8_na")
    a = evaluate_model(w.model, w.goal, "8", w.model, seed=4)
    b = evaluate_model(w.model, w.goal, "8", w.model, seed=4)
    assert a == b


def test_z_statistic_and_cell_stats():
    # thesis formula by hand: n1 = 5, n2 = 55
    mu, s, mu_r, s_r = 0.33, 0.07, 0.269, 0.056
    sp = math.sqrt((4 * s * s + 54 * s_r * s_r) / 59)
    expected = (mu - mu_r) / (sp * math.sqrt(1 / 5 + 1 / 55))
    assert z_statistic(mu, s, 5, mu_r, s_r, 55) == pytest.approx(expected)
    assert z_statistic(0.5, 0, 10, 0.5, 0, 10) == 0.0
    assert z_statistic(0.6, 0, 10, 0.5, 0, 10) == math.inf
    cs = cell_stats(np.array([0.8, 0.9, 0.85, 0.9]), np.array([0.5, 0.52, 0.48, 0.5, 0.51]))
    assert cs.better and cs.z > 5 and cs.ci_low < cs.mean < cs.ci_high
    assert cs.ci_high - cs.mean == pytest.approx(3.182446305 * cs.sd / 2, rel=1e-6)
    assert not cell_stats(np.array([0.5, 0.52, 0.49]), np.array([0.5, 0.51, 0.49, 0.5])).better


def test_thesis_tables_module_shape():
    assert set(THESIS_TABLES) == {"5.1", "5.2", "5.3", "5.4", "5.5"}
    for tab in THESIS_TABLES.values():
        assert set(tab) == set(WORLD_NAMES)


def test_loop_shortcut_changes_nothing():
    """Stopping a run whose (state, belief) repeats gives the same rewards as running all 250 steps."""
    from statemerge.algorithms.evaluation import label_maps, rollout
    from statemerge.algorithms.planners import solve

    w = make_world("hard8_al")
    rng = np.random.default_rng(5)
    T = 0.7 * w.model.T + 0.3 * rng.dirichlet(np.ones(8), size=(2, 8))   # a smeared model
    m = POMDP(T=T, E=0.8 * w.model.E + 0.2 / 7, pi=w.model.pi, action_labels=w.model.action_labels,
              obs_labels=w.model.obs_labels)
    om, am = label_maps(w.model, m)
    for kind in ("MLS", "Voting", "QMDP", "AP"):
        pl = solve(kind, m, 6, q_method="value_iteration", depth_limit=3)
        for s in range(8):
            a = rollout(w.model, 7, m, pl, s, np.random.default_rng(s), om, am, deterministic_world=True)
            b = rollout(w.model, 7, m, pl, s, np.random.default_rng(s), om, am, deterministic_world=False)
            assert a == b, (kind, s)
