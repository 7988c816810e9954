"""Best-first model merging: tiny worlds with known answers and a brute-force greedy check."""

from __future__ import annotations

import numpy as np
import pytest

from statemerge.algorithms import bfmm
from statemerge.algorithms._common import relabel_first_appearance


def _ring(n_states: int, n: int, seed: int):
    rng = np.random.default_rng(seed)
    act = rng.integers(0, 2, n)
    s = np.empty(n, dtype=np.int64)
    s[0] = 0
    for t in range(1, n):
        s[t] = (s[t - 1] + (1 if act[t - 1] == 0 else -1)) % n_states
    act[-1] = -1
    return s, act


@pytest.mark.parametrize("online_m", [None, 12])
def test_tiny_deterministic_world_recovered(online_m):
    states, act = _ring(4, 120, seed=0)
    labels = bfmm.merge(states, act, [120], 4, n_obs=4, n_actions=2, online_m=online_m)
    assert np.array_equal(labels, relabel_first_appearance(states))
    # the recovered labelling explains the data perfectly: log-likelihood 0
    assert bfmm.log_likelihood(labels, states, act, [120], 4, 4, 2) == pytest.approx(0.0, abs=1e-9)


def _brute_greedy(obs, act, lengths, k, n_obs, n_act):
    """Merge by recomputing the count log-likelihood of every candidate labelling (tiny N only)."""
    lab = np.arange(len(obs))
    while np.unique(lab).size > k:
        states = sorted(set(lab.tolist()), key=lambda s: int(np.flatnonzero(lab == s)[0]))
        best = None
        for a, i in enumerate(states):
            for j in states[a + 1:]:
                r = relabel_first_appearance(np.where(lab == j, i, lab))
                ll = bfmm.log_likelihood(r, obs, act, lengths, int(r.max()) + 1, n_obs, n_act)
                if best is None or ll > best[0] + 1e-9:
                    best = (ll, i, j)
        lab = np.where(lab == best[2], best[1], lab)
    return relabel_first_appearance(lab)


@pytest.mark.parametrize("seed", range(8))
def test_matches_brute_force_greedy(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(5, 16))
    obs = rng.integers(0, 3, n)
    act = rng.integers(0, 2, n)
    lengths = np.array([n]) if seed % 2 else np.array([n // 2, n - n // 2])
    act[np.cumsum(lengths) - 1] = -1
    k = int(rng.integers(1, n - 1))
    assert np.array_equal(bfmm.merge(obs, act, lengths, k, 3, 2), _brute_greedy(obs, act, lengths, k, 3, 2))


def test_online_with_large_m_equals_offline_and_respects_k():
    rng = np.random.default_rng(5)
    obs = rng.integers(0, 3, 60)
    act = rng.integers(0, 2, 60)
    off = bfmm.merge(obs, act, [60], 5, 3, 2)
    assert np.array_equal(off, bfmm.merge(obs, act, [60], 5, 3, 2, online_m=60))
    on = bfmm.merge(obs, act, [60], 5, 3, 2, online_m=8)
    assert on.shape == (60,) and np.unique(on).size == 5


def test_bad_params():
    with pytest.raises(ValueError):
        bfmm.merge([0, 1], [0, -1], [2], 0)
    with pytest.raises(ValueError):
        bfmm.merge([0, 1], [0, -1], [2], 1, online_m=1)
