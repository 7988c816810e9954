"""Banded belief filter against the dense numpy reference (1e-12), resets, band extraction."""

from __future__ import annotations

import numpy as np
import pytest

from statemerge.algorithms.filtering import Band, filter_beliefs, filter_dense, ring_band, to_band
from statemerge.algorithms.pomdp import POMDP


def _sparse_E(rng, K, O, per_state=3):
    E = np.zeros((K, O))
    for s in range(K):
        E[s, rng.choice(O, per_state, replace=False)] = rng.random(per_state) + 0.05
    return E / E.sum(axis=1, keepdims=True)


def test_ring_547_matches_dense_with_resets():
    rng = np.random.default_rng(0)
    K, O, N = 547, 12, 1500
    band = ring_band(K, 0.2, 0.7, 0.1)
    E = _sparse_E(rng, K, O)
    obs = rng.integers(0, O, N)  # random symbols: many are impossible, which forces resets
    lengths = [700, 800]
    fast = filter_beliefs(band, E, obs, lengths=lengths, return_beliefs=True)
    ref = filter_dense(band, E, obs, lengths=lengths)
    assert ref.n_resets > 10
    assert fast.n_resets == ref.n_resets
    np.testing.assert_array_equal(fast.reset, ref.reset)
    assert np.max(np.abs(fast.beliefs - ref.beliefs)) <= 1e-12
    np.testing.assert_array_equal(fast.states, ref.states)
    np.testing.assert_allclose(fast.final, ref.beliefs[-1], atol=1e-12)
    # The argmax-only path (no belief storage) gives the same states.
    lean = filter_beliefs(band, E, obs, lengths=lengths)
    np.testing.assert_array_equal(lean.states, fast.states)
    assert lean.beliefs is None


@pytest.mark.parametrize("K,offsets", [(1, [0]), (2, [0, 1]), (5, [0]), (9, [-2, 0, 1, 3]), (40, [0, 1, 2])])
def test_random_bands_multi_action_match_dense(K, offsets):
    rng = np.random.default_rng(K)
    A, O, N = 2, 4, 300
    vals = rng.random((A, len(offsets), K))
    vals /= vals.sum(axis=1, keepdims=True)
    band = Band(offsets=np.array(offsets), values=vals)
    E = rng.random((K, O)) * (rng.random((K, O)) < 0.7)
    E[:, 0] += 1e-3
    E /= E.sum(axis=1, keepdims=True)
    obs = rng.integers(0, O, N)
    act = rng.integers(0, A, N)
    lengths = [100, 150, 50]
    act[99] = -1
    fast = filter_beliefs(band, E, obs, act, lengths, return_beliefs=True)
    ref = filter_dense(band.dense(), E, obs, act, lengths)
    assert np.max(np.abs(fast.beliefs - ref.beliefs)) <= 1e-12
    assert fast.n_resets == ref.n_resets


def test_dense_model_input_and_band_round_trip():
    rng = np.random.default_rng(2)
    K = 30
    T = ring_band(K, 0.3, 0.5, 0.2).dense()
    b = to_band(T)
    assert list(b.offsets) == [0, 1, 2]
    np.testing.assert_array_equal(b.dense(), T)
    E = _sparse_E(rng, K, 5, per_state=2)
    m = POMDP(T=T, E=E, pi=np.full(K, 1 / K))
    obs = rng.integers(0, 5, 200)
    fast = filter_beliefs(m, None, obs, return_beliefs=True)
    ref = filter_dense(m, None, obs)
    assert np.max(np.abs(fast.beliefs - ref.beliefs)) <= 1e-12


def test_impossible_observation_resets_by_the_chosen_policy():
    K = 4
    band = ring_band(K, 0.0, 1.0, 0.0)  # deterministic advance
    E = np.eye(K)
    obs = np.array([0, 1, 3, 0, 1])  # 1 -> 3 is impossible (the ring goes 1 -> 2)
    r = filter_beliefs(band, E, obs, return_beliefs=True, reset="uniform")
    assert r.n_resets == 1
    assert r.reset.tolist() == [False, False, True, False, False]
    np.testing.assert_allclose(r.beliefs[2], 0.25)
    assert r.states.tolist() == [0, 1, 0, 0, 1]  # reset reports state 0; then obs 0 localises
    c = filter_beliefs(band, E, obs, return_beliefs=True, reset="condition")
    assert c.reset.tolist() == [False, False, True, False, False]
    np.testing.assert_allclose(c.beliefs[2], [0, 0, 0, 1])  # restarted, then conditioned on percept 3
    assert c.states.tolist() == [0, 1, 3, 0, 1]
    with pytest.raises(ValueError, match="reset must be one of"):
        filter_beliefs(band, E, obs, reset="keep")


def test_b0_and_validation():
    K = 6
    band = ring_band(K, 0.5, 0.5, 0.0)
    E = np.full((K, 2), 0.5)
    b0 = np.zeros(K)
    b0[3] = 1.0
    r = filter_beliefs(band, E, np.array([0, 1]), b0=b0, return_beliefs=True)
    assert r.states[0] == 3
    np.testing.assert_allclose(r.beliefs[1][[3, 4]], [0.5, 0.5])
    with pytest.raises(ValueError):
        filter_beliefs(band, E, np.array([0, 2]))


def test_unnormalised_offsets_are_wrapped():
    rng = np.random.default_rng(3)
    K = 7
    vals = rng.random((1, 2, K))
    vals /= vals.sum(axis=1, keepdims=True)
    far = Band(offsets=np.array([K + 1, -2 * K]), values=vals)  # same as offsets (1, 0)
    near = Band(offsets=np.array([1, 0]), values=vals)
    E = rng.random((K, 3))
    E /= E.sum(axis=1, keepdims=True)
    obs = rng.integers(0, 3, 100)
    a = filter_beliefs(far, E, obs, return_beliefs=True)
    b = filter_dense(near, E, obs)
    assert np.max(np.abs(a.beliefs - b.beliefs)) <= 1e-12
    np.testing.assert_allclose(far.dense(), near.dense())


@pytest.mark.parametrize("track", [True, False])
def test_support_tracking_matches_dense_on_a_localising_walk(track):
    """A walk on the true ring: the belief localises to a few states (the sparse path), with
    occasional corrupted symbols that reset it (the full path), over several episodes."""
    rng = np.random.default_rng(11)
    K, O, N = 547, 12, 3000
    band = ring_band(K, 0.2, 0.7, 0.1)
    E = _sparse_E(rng, K, O)
    states = (int(rng.integers(K)) + np.cumsum(rng.choice(3, N, p=[0.2, 0.7, 0.1]))) % K
    cum = np.cumsum(E, axis=1)
    obs = np.minimum((rng.random(N)[:, None] > cum[states]).sum(axis=1), O - 1)
    bad = rng.random(N) < 1e-2
    obs[bad] = rng.integers(0, O, int(bad.sum()))
    lengths = [1000, 1200, 800]
    fast = filter_beliefs(band, E, obs, lengths=lengths, return_beliefs=True, track_support=track)
    ref = filter_dense(band, E, obs, lengths=lengths)
    if track:
        assert fast.n_sparse_steps > N // 2  # the sparse path really ran
    else:
        assert fast.n_sparse_steps == 0
    assert ref.n_resets >= 3 and fast.n_resets == ref.n_resets
    assert np.max(np.abs(fast.beliefs - ref.beliefs)) <= 1e-12
    np.testing.assert_array_equal(fast.states, ref.states)
    assert np.mean(fast.states == states) > 0.5  # it does localise


def test_support_tracking_multi_action_negative_offsets():
    rng = np.random.default_rng(12)
    K, A, O, N = 64, 2, 6, 2000
    offsets = np.array([-1, 0, 2])
    vals = rng.random((A, 3, K))
    vals /= vals.sum(axis=1, keepdims=True)
    band = Band(offsets=offsets, values=vals)
    E = _sparse_E(rng, K, O, per_state=1)  # each state emits one symbol: very sparse beliefs
    Td = band.dense()
    s = int(rng.integers(K))
    obs = np.empty(N, dtype=np.int64)
    act = rng.integers(0, A, N)
    for t in range(N):
        obs[t] = rng.choice(O, p=E[s])
        s = rng.choice(K, p=Td[act[t], s])
    fast = filter_beliefs(band, E, obs, act, return_beliefs=True)
    ref = filter_dense(band, E, obs, act)
    assert fast.n_sparse_steps > 0
    assert np.max(np.abs(fast.beliefs - ref.beliefs)) <= 1e-12
    np.testing.assert_array_equal(fast.states, ref.states)


def test_all_positive_emissions_match_dense_over_long_trace():
    """No exact zeros: far-away beliefs decay towards subnormals and are flushed at 1e-200."""
    rng = np.random.default_rng(13)
    K, O, N = 201, 5, 3000
    band = ring_band(K, 0.02, 0.96, 0.02)
    E = _sparse_E(rng, K, O, per_state=2) + 1e-10
    E /= E.sum(axis=1, keepdims=True)
    states = (np.cumsum(rng.choice(3, N, p=[0.02, 0.96, 0.02]))) % K
    cum = np.cumsum(E, axis=1)
    obs = np.minimum((rng.random(N)[:, None] > cum[states]).sum(axis=1), O - 1)
    fast = filter_beliefs(band, E, obs, return_beliefs=True)
    ref = filter_dense(band, E, obs)
    assert np.mean(ref.beliefs < 1e-200) > 0.1  # the reference really goes below the flush level
    assert np.max(np.abs(fast.beliefs - ref.beliefs)) <= 1e-12
    np.testing.assert_array_equal(fast.states, ref.states)
