"""Average-reward policy iteration (algorithms/avg_reward.py) against brute-force evaluation."""

from __future__ import annotations

import numpy as np
import pytest

from statemerge.algorithms import avg_reward as ar


def _random_mdp(rng: np.random.Generator, S: int, A: int, sparse: bool) -> tuple[np.ndarray, np.ndarray]:
    P = rng.random((A, S, S)) ** 3
    if sparse:  # zero out entries: absorbing sets, several recurrent classes, periodic chains
        P *= rng.random((A, S, S)) < 0.45
        for a in range(A):
            for s in range(S):
                if P[a, s].sum() == 0:
                    P[a, s, rng.integers(S)] = 1.0
    P /= P.sum(axis=2, keepdims=True)
    R = rng.normal(0, 1, (S, A))
    return P, R


@pytest.mark.parametrize("sparse", [False, True])
def test_policy_iteration_matches_brute_force(sparse: bool) -> None:
    rng = np.random.default_rng(3 + sparse)
    for _ in range(12):
        S, A = int(rng.integers(2, 5)), 2
        P, R = _random_mdp(rng, S, A, sparse)
        res = ar.policy_iteration(P, R, s0=0, seed=int(rng.integers(100)))
        best_pol, best, values = ar.brute_force(P, R, s0=0, horizon=4000)
        assert res.gain_s0 == pytest.approx(best, abs=5e-3)
        # the gain of the returned policy, evaluated independently, is that optimum
        assert values[tuple(int(a) for a in res.policy)] == pytest.approx(best, abs=5e-3)


def test_periodic_chain_gain() -> None:
    # two states swapping deterministically: the average of the two rewards
    P = np.array([[[0.0, 1.0], [1.0, 0.0]]])
    R = np.array([[3.0], [1.0]])
    g, V = ar.evaluate_policy(P, R, np.array([0, 0]), s0=0)
    assert np.allclose(g, 2.0)
    assert V[0] == 0.0 and V[1] == pytest.approx(-1.0)


def test_thesis_unichain_system_equals_general_evaluation() -> None:
    rng = np.random.default_rng(0)
    P, R = _random_mdp(rng, 6, 2, sparse=False)
    for pol in (np.zeros(6, int), np.ones(6, int), rng.integers(0, 2, 6)):
        g, V = ar.evaluate_policy(P, R, pol, s0=2)
        R_hat, V2 = ar.evaluate_unichain(P, R, pol, s0=2)
        assert np.allclose(g, R_hat) and np.allclose(V, V2)
    # two absorbing states: the unichain system is singular
    P2 = np.array([[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.5, 0.5, 0.0]]])
    with pytest.raises(ar.MultichainError):
        ar.evaluate_unichain(P2, np.zeros((3, 1)), np.zeros(3, int), s0=2)
    g, _ = ar.evaluate_policy(P2, np.array([[1.0], [3.0], [0.0]]), np.zeros(3, int), s0=2)
    assert g == pytest.approx([1.0, 3.0, 2.0])


def test_unavailable_actions_are_never_chosen() -> None:
    P = np.array([[[0.0, 1.0], [0.0, 1.0]], [[1.0, 0.0], [1.0, 0.0]]])
    R = np.array([[0.0, 10.0], [1.0, 10.0]])
    av = np.array([[True, False], [True, True]])
    res = ar.policy_iteration(P, R, s0=0, available=av)
    assert res.policy[0] == 0
    # from 0 (only action 0 -> 1), then in 1 take action 1 (-> 0, reward 10): cycle of 0 and 10
    assert res.gain_s0 == pytest.approx(5.0)
    _, best, _ = ar.brute_force(P, R, s0=0, available=av, horizon=2000)
    assert best == pytest.approx(5.0, abs=1e-2)


def test_policy_intervals_and_means() -> None:
    iv = ar.policy_intervals(np.array([25.0, 5.0, 35.0, 15.0, 45.0]), np.array([1, 0, 0, 1, 1]))
    assert iv == [(-np.inf, 10.0, 0), (10.0, 30.0, 1), (30.0, 40.0, 0), (40.0, np.inf, 1)]
    m, n = ar.mean_by_state_action(np.array([0, 0, 1]), np.array([1, 1, 0]), np.array([2.0, 4.0, 5.0]), 2, 2)
    assert n.tolist() == [[0, 2], [1, 0]]
    assert m[0, 1] == 3.0 and m[1, 0] == 5.0 and np.isnan(m[0, 0])


def _toy_trace(n: int = 400, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A 1-D 'height' that a rises and b lowers, with noise; actions alternate in runs."""
    rng = np.random.default_rng(seed)
    h = np.empty(n)
    act = np.empty(n, dtype=np.int64)
    h[0] = 0.0
    for t in range(n):
        act[t] = int((t // 3) % 2)
        if t + 1 < n:
            h[t + 1] = np.clip(h[t] + (6.0 if act[t] == 0 else -5.0) + rng.normal(0, 2), 0, 30)
    act[-1] = -1
    return h, act


def test_interval_mdp_counts() -> None:
    h = np.array([1.0, 12.0, 25.0, 14.0, 3.0])
    act = np.array([0, 0, 1, 1, -1])
    m = ar.interval_mdp(h, act, np.arange(4), np.array([10.0, 20.0]), np.array([50.0, 0.0]), 0.5)
    assert m.states.tolist() == [0, 1, 2, 1, 0] and m.s0 == 0
    assert m.P[0, 0, 1] == 1.0 and m.P[0, 1, 2] == 1.0 and m.P[1, 2, 1] == 1.0 and m.P[1, 1, 0] == 1.0
    assert m.R[1, 0] == pytest.approx(25.0 - 25.0) and m.R[2, 1] == pytest.approx(14.0)
    assert not m.available[0, 1] and m.available[1].all()


@pytest.mark.parametrize("cv", [False, True])
def test_joint_boundaries_ascend_to_a_local_optimum(cv: bool) -> None:
    h, act = _toy_trace()
    cost = np.array([20.0, 0.0])
    init = np.array([5.0, 10.0, 15.0, 20.0, 25.0])
    cand = np.quantile(h, np.linspace(0.05, 0.95, 12))
    folds = (np.arange(h.size - 1) * 2) // (h.size - 1) if cv else None
    m, res, score, _ = ar.joint_boundaries(h, act, cost, 0.5, init, candidates=cand, folds=folds, sweeps=3)
    ok = np.flatnonzero(act[:-1] >= 0)

    def in_sample(b: np.ndarray) -> float:
        mm = ar.interval_mdp(h, act, ok, b, cost, 0.5)
        return ar.policy_iteration(mm.P, mm.R, mm.s0, available=mm.available).gain_s0

    assert res.gain_s0 == pytest.approx(in_sample(m.bounds))
    if not cv:
        assert score >= in_sample(init) - 1e-9
        for i in range(m.bounds.size):  # no single boundary move improves the chosen set
            for v in cand:
                trial = m.bounds.copy()
                trial[i] = v
                if np.unique(trial).size == trial.size:
                    assert in_sample(np.sort(trial)) <= score + 1e-9
