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
from statemerge.datasets.thesis_tables import THESIS_TABLES, thesis_value

# Computed by hand from the world definitions (not from the thesis): optimal rewards, averaged over starts
OPTIMAL = {
    "easy4": (1 + 0.9 + 0.81 + 0.9) / 4,
    "easy8": (1 + 2 * (0.9 + 0.81 + 0.729) + 0.6561) / 8,
    "hard4": (1 + 0.9 + 0.81 + 0.729) / 4,
    "gold6": (1 + 0.6561 + 0.9 + 0.9 + 0.729 + 0.81) / 6,
}


@pytest.mark.parametrize("q_method", ["qlearning", "value_iteration"])
def test_true_model_reproduces_table_5_5(q_method):
    for name in WORLD_NAMES:
        w = make_world(name)
        got = evaluate_model(w.model, w.goal, str(w.goal_percept), w.model, q_method=q_method, ties="lowest",
                             rollouts=100, seed=11)
        for p in PLANNERS:
            thesis = thesis_value("5.5", name, p)
            if (name, p) == ("easy4_al", "Voting"):
                # exact tie in state 2 (a1 and a2 both 2 steps): lowest index gives 0.860; thesis 0.885
                assert got[p] == pytest.approx(0.85975, abs=1e-9)
                continue
            assert abs(got[p] - thesis) <= 0.005, (name, p, got[p], thesis)
        base = name.split("_")[0]
        if base in OPTIMAL:
            assert got["MLS"] == pytest.approx(OPTIMAL[base], abs=1e-12)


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
    assert got["QMDP"] == pytest.approx(thesis_value("5.5", "harder8_al", "QMDP"), abs=0.005)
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
