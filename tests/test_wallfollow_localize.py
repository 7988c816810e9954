"""Ring HMM learning and localization end to end on a short simulated run; metric helpers."""

import numpy as np
import pytest

from statemerge.algorithms.localization import arc_distance, localize, state_arc_map, time_to_localize
from statemerge.algorithms.period import period_search
from statemerge.algorithms.ring_hmm import count_emissions, learn_ring_hmm, ring_transitions
from statemerge.datasets.wallfollow import simulate


def test_ring_transitions():
    T = ring_transitions(5, "deterministic")
    assert np.array_equal(T.argmax(axis=1), [1, 2, 3, 4, 0]) and np.allclose(T.sum(1), 1)
    T = ring_transitions(6, "stochastic", 0.2, 0.6, 0.2)
    assert T[5, 5] == pytest.approx(0.2) and T[5, 0] == pytest.approx(0.6) and T[5, 1] == pytest.approx(0.2)
    assert np.allclose(T.sum(1), 1)


def test_count_emissions_algorithm3():
    obs = np.array([0, 1, 0, 2, 0, 1])
    E = count_emissions(obs, np.arange(6) % 2, 2, 8)
    assert np.allclose(E[0, :3], [1, 0, 0]) and np.allclose(E[1, :3], [0, 2 / 3, 1 / 3])


def test_metrics_helpers():
    assert np.allclose(arc_distance(np.array([0.1, 9.9]), np.array([9.9, 0.1]), 10.0), [0.2, 0.2])
    lab = np.array([0, 1, 0, 1])
    arcs = np.array([9.95, 5.0, 0.05, 5.2])     # state 0 straddles the origin of the contour
    m = state_arc_map(lab, arcs, 3, 10.0)
    assert m[0] == pytest.approx(0.0, abs=1e-9) or m[0] == pytest.approx(10.0, abs=1e-9)
    assert m[1] == pytest.approx(5.1) and np.isnan(m[2])
    assert time_to_localize(np.array([50, 3, 40, 2, 1, 1]), 10) == 3
    assert time_to_localize(np.array([1, 1]), 10) == 0
    assert time_to_localize(np.array([1, 50]), 10) is None


@pytest.fixture(scope="module")
def run():
    return simulate("office3", 2300, seed=7, speed="v13")


def test_learn_and_localize_end_to_end(run):
    n_train = 1800
    res = period_search(run.compass[:n_train])
    true = run.mean_loop_period(0, n_train)
    assert abs(res.period / true - 1.0) < 0.01
    step_cm = 100 * 0.13 * 0.1
    for emission in ("vonmises", "discrete"):
        model, info = learn_ring_hmm(run.compass[:n_train], res.period, emission=emission)
        model.check()
        smap = state_arc_map(info["labels"], run.arc_m[:n_train], res.period, run.perimeter_m)
        lr = localize(model, run.compass[n_train:], run.arc_m[n_train:], smap, run.perimeter_m, tol_cm=30.0)
        assert lr.t_localize is not None and lr.t_localize < 250
        assert lr.median_err_after_cm <= 6 * step_cm   # ~8 cm; the figures per run are in the report
        if emission == "vonmises":
            assert lr.n_resets == 0
            assert np.all(model.E > 0)


def test_median_after_localization_two_readings():
    # a perfectly observable 10-state ring: the filter knows the state from step 0 on. The truth is
    # 5 cm off for 15 steps, then one 50 cm excursion at step 15, then exact: the clock
    # restarts after the excursion (t_localize 16, median over 4 exact steps), the first fix is 0
    from statemerge.algorithms.pomdp import POMDP

    K = 10
    model = POMDP(T=ring_transitions(K, "deterministic")[None], E=np.eye(K), pi=np.full(K, 1.0 / K))
    obs = np.arange(20) % K
    smap = np.arange(K) * 0.1
    true = smap[obs] + np.r_[np.full(15, 0.05), 0.5, np.zeros(4)]
    lr = localize(model, obs, true, smap, 1.0, tol_cm=30.0)
    assert np.allclose(lr.err_cm, 100 * np.r_[np.full(15, 0.05), 0.5, np.zeros(4)])
    assert lr.t_localize == 16 and lr.median_err_after_cm == pytest.approx(0.0)
    assert lr.t_first == 0 and lr.median_err_first_cm == pytest.approx(5.0)
