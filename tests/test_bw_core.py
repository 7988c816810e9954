"""Baum-Welch: brute-force likelihood and posteriors, monotone EM, Viterbi, known answers."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from statemerge.algorithms.baum_welch import (
    DiscreteEmission,
    baum_welch,
    forward_backward,
    log_likelihood,
    prepare,
    viterbi,
)
from statemerge.algorithms.pomdp import POMDP


def _random_pomdp(rng, K, A, O, zeros=False):
    T = rng.random((A, K, K))
    E = rng.random((K, O))
    if zeros:  # some impossible transitions/emissions, as in learned models
        T[rng.random(T.shape) < 0.3] = 0.0
        T[..., 0] += 1e-3
        E[rng.random(E.shape) < 0.3] = 0.0
        E[:, 0] += 1e-3
    T /= T.sum(axis=2, keepdims=True)
    E /= E.sum(axis=1, keepdims=True)
    pi = rng.random(K)
    return POMDP(T=T, E=E, pi=pi / pi.sum())


def _random_trace(rng, lengths, A, O):
    N = int(sum(lengths))
    obs = rng.integers(0, O, N)
    act = rng.integers(0, A, N)
    ends = np.cumsum(lengths) - 1
    act[ends[::2]] = -1  # some episodes end in the goal (no action), others do not
    return obs, act


def _paths(m: POMDP, obs, act, lengths):
    """Yield (episode start, path, joint probability) for every state sequence of every episode."""
    s0 = 0
    for L in lengths:
        for seq in itertools.product(range(m.n_states), repeat=int(L)):
            p = m.pi[seq[0]] * m.E[seq[0], obs[s0]]
            for t in range(1, L):
                p *= m.T[act[s0 + t - 1], seq[t - 1], seq[t]] * m.E[seq[t], obs[s0 + t]]
            yield s0, seq, p
        s0 += int(L)


def _brute_loglik(m, obs, act, lengths):
    tot: dict[int, float] = {}
    for s0, _, p in _paths(m, obs, act, lengths):
        tot[s0] = tot.get(s0, 0.0) + p
    with np.errstate(divide="ignore"):
        return float(np.sum(np.log(list(tot.values()))))


@pytest.mark.parametrize("seed", range(6))
def test_likelihood_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    K, A, O = 2 + seed % 2, 2, 3
    m = _random_pomdp(rng, K, A, O, zeros=seed >= 3)
    lengths = [3, 4, 2] if seed % 2 else [5, 1]
    obs, act = _random_trace(rng, lengths, A, O)
    ref = _brute_loglik(m, obs, act, lengths)
    got = log_likelihood(m, obs, act, lengths)
    if np.isfinite(ref):
        assert got == pytest.approx(ref, rel=1e-12, abs=1e-12)
    else:
        assert got == -np.inf


def test_impossible_trace_is_minus_inf():
    m = POMDP(T=np.array([[[1.0, 0.0], [0.0, 1.0]]]), E=np.eye(2), pi=np.array([1.0, 0.0]))
    assert log_likelihood(m, np.array([0, 1]), None, None) == -np.inf
    assert log_likelihood(m, np.array([0, 0]), None, None) == 0.0


def test_posteriors_and_gradient_match_brute_force():
    rng = np.random.default_rng(7)
    K, A, O = 3, 2, 3
    m = _random_pomdp(rng, K, A, O)
    lengths = [4, 3]
    obs, act = _random_trace(rng, lengths, A, O)
    N = sum(lengths)
    gamma = np.zeros((N, K))
    xi = np.zeros((A, K, K))
    Z = {}
    for s0, _seq, p in _paths(m, obs, act, lengths):
        Z[s0] = Z.get(s0, 0.0) + p
    for s0, seq, p in _paths(m, obs, act, lengths):
        w = p / Z[s0]
        for t, s in enumerate(seq):
            gamma[s0 + t, s] += w
            if t + 1 < len(seq):
                xi[act[s0 + t], s, seq[t + 1]] += w
    data = prepare(obs, act, lengths)
    st = forward_backward(m.T, m.pi, DiscreteEmission(m.E).likelihood(obs), data)
    np.testing.assert_allclose(st.gamma, gamma, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(m.T * st.G, xi, rtol=1e-10, atol=1e-13)
    # G is the gradient of log L with respect to T (unconstrained): central differences.
    h = 1e-6
    for a, i, j in [(0, 0, 1), (1, 2, 0), (1, 1, 1)]:
        Tp, Tm = m.T.copy(), m.T.copy()
        Tp[a, i, j] += h
        Tm[a, i, j] -= h
        num = (log_likelihood(POMDP(T=Tp, E=m.E, pi=m.pi), obs, act, lengths)
               - log_likelihood(POMDP(T=Tm, E=m.E, pi=m.pi), obs, act, lengths)) / (2 * h)
        assert st.G[a, i, j] == pytest.approx(num, rel=1e-6)


@pytest.mark.parametrize("seed", range(4))
def test_em_likelihood_never_decreases(seed):
    rng = np.random.default_rng(100 + seed)
    true = _random_pomdp(rng, 4, 2, 5)
    # Sample a trace from the true model so that EM has structure to find.
    lengths = [150, 90, 60]
    obs, act = [], []
    for L in lengths:
        s = rng.choice(4, p=true.pi)
        for t in range(L):
            obs.append(rng.choice(5, p=true.E[s]))
            a = rng.integers(2)
            act.append(a if t < L - 1 else -1)
            s = rng.choice(4, p=true.T[a, s])
    res = baum_welch(np.array(obs), np.array(act), lengths, 4, n_restarts=2, max_iter=60, tol=0.0,
                     seed=seed)
    for h in res.histories:
        assert np.all(np.diff(h) >= -1e-9 * np.abs(h[1:]))
        assert h[-1] > h[0] + 1.0  # it really learned something
    assert res.history[-1] == max(h[-1] for h in res.histories)
    res.model.check()
    ll = log_likelihood(res.model, np.array(obs), np.array(act), lengths)
    assert ll == pytest.approx(res.history[-1], abs=1e-6)


def test_hmm_without_actions_and_determinism():
    rng = np.random.default_rng(3)
    obs = rng.integers(0, 4, 400)
    a = baum_welch(obs, None, None, 3, n_restarts=2, max_iter=20, seed=11)
    b = baum_welch(obs, None, None, 3, n_restarts=2, max_iter=20, seed=11)
    assert a.model.n_actions == 1
    np.testing.assert_array_equal(a.model.T, b.model.T)
    np.testing.assert_array_equal(a.history, b.history)
    c = baum_welch(obs, None, None, 3, n_restarts=2, max_iter=20, seed=12)
    assert not np.array_equal(a.model.T, c.model.T)


def test_fully_observable_recovers_counts_in_one_step():
    """With identity emissions held fixed, the posteriors are the states and BW = counting."""
    rng = np.random.default_rng(5)
    K, A = 4, 2
    states = rng.integers(0, K, 200)
    act = rng.integers(0, A, 200)
    act[-1] = -1
    init = POMDP(T=np.full((A, K, K), 1.0 / K), E=np.eye(K), pi=np.full(K, 1.0 / K))
    res = baum_welch(states, act, None, K, init=init, fit_emissions=False, max_iter=1)
    counts = np.zeros((A, K, K))
    np.add.at(counts, (act[:-1], states[:-1], states[1:]), 1.0)
    np.testing.assert_allclose(res.model.T, counts / counts.sum(axis=2, keepdims=True), atol=1e-12)
    np.testing.assert_array_equal(res.model.E, np.eye(K))


def test_unvisited_action_rows_are_empty():
    obs = np.array([0, 1, 0, 1, 0])
    act = np.array([0, 0, 0, 0, -1])
    res = baum_welch(obs, act, None, 2, n_actions=2, max_iter=5, seed=0)
    assert not res.model.experienced[1].any()
    assert np.all(res.model.T[1] == 0)
    res.model.check()


def test_missing_action_inside_episode_is_rejected():
    with pytest.raises(ValueError, match="no action at step 1 of episode 0"):
        prepare(np.array([0, 1, 0]), np.array([0, -1, 0]), None)


@pytest.mark.parametrize("seed", range(4))
def test_viterbi_matches_brute_force(seed):
    rng = np.random.default_rng(40 + seed)
    m = _random_pomdp(rng, 3, 2, 3, zeros=seed % 2 == 1)
    m.E[:] = np.maximum(m.E, 0.05)  # every episode possible (zeros stay in T)
    m.E /= m.E.sum(axis=1, keepdims=True)
    lengths = [4, 3]
    obs, act = _random_trace(rng, lengths, 2, 3)
    best: dict[int, tuple[float, tuple]] = {}
    for s0, seq, p in _paths(m, obs, act, lengths):
        if s0 not in best or p > best[s0][0]:
            best[s0] = (p, seq)
    assert all(v[0] > 0 for v in best.values())
    path, lp = viterbi(m, obs, act, lengths, return_logprob=True)
    assert np.array_equal(path, np.concatenate([best[s0][1] for s0 in sorted(best)]))
    assert lp == pytest.approx(sum(np.log(v[0]) for v in best.values()), rel=1e-12)
