"""Fast SMTC equals the reference Algorithm 1 implementation (hypothesis property test)."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from statemerge.algorithms import smtc, smtc_fast


def world_trace(seed: int, n: int, n_states: int, n_obs: int, n_act: int, n_episodes: int, noise: float):
    """Random deterministic world (random percept per state, optional random jumps), split in episodes."""
    rng = np.random.default_rng(seed)
    T = rng.integers(0, n_states, (n_act, n_states))
    E = rng.integers(0, n_obs, n_states)
    act = rng.integers(0, n_act, n)
    s = np.empty(n, dtype=np.int64)
    s[0] = rng.integers(n_states)
    for t in range(1, n):
        s[t] = rng.integers(n_states) if rng.random() < noise else T[act[t - 1], s[t - 1]]
    cuts = np.sort(rng.choice(np.arange(1, n), size=min(n_episodes - 1, n - 1), replace=False))
    lengths = np.diff(np.concatenate([[0], cuts, [n]]))
    ends = np.cumsum(lengths) - 1
    act[ends[rng.random(ends.size) < 0.7]] = -1  # most episodes end with "no action", some keep one
    return E[s], act, lengths


def _check(obs, act, lengths, ks):
    n = obs.size
    for variant in smtc.VARIANTS:
        ti, tj, tw = smtc.reference_tree(obs, act, lengths, variant)
        fast_w = smtc.spanning_tree_weights(obs, act, lengths, variant, method="fast")
        assert np.array_equal(np.sort(tw)[::-1], fast_w), variant
        for k in ks:
            ref = smtc.cut_tree(n, ti, tj, k)
            fast = smtc.cluster(obs, act, lengths, k, variant, method="fast")
            assert np.array_equal(ref, fast), (variant, k)


@st.composite
def traces(draw):
    size = draw(st.sampled_from(["tiny", "small", "small", "medium", "large"]))
    lo, hi = {"tiny": (2, 12), "small": (12, 150), "medium": (150, 800), "large": (800, 3000)}[size]
    # N from a drawn seed: spreads sizes over the class (hypothesis would favour its boundaries)
    n = int(np.random.default_rng(draw(st.integers(0, 2**31))).integers(lo, hi + 1))
    # a single action makes long exact repeats, where the reference (Algorithm 1) is O(N^3): small N only
    n_act = draw(st.integers(1 if n <= 150 else 2, 3))
    return (draw(st.integers(0, 2**31)), n, draw(st.integers(1, 12)), draw(st.integers(1, 4)),
            n_act, draw(st.integers(1, 8)), draw(st.sampled_from([0.0, 0.0, 0.05, 1.0])))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
@given(traces(), st.lists(st.integers(1, 40), min_size=1, max_size=3))
def test_fast_equals_reference(params, ks):
    obs, act, lengths = world_trace(*params)
    _check(obs, act, lengths, sorted(set(ks + [1, params[2]])))


def test_fast_equals_reference_at_3000():
    obs, act, lengths = world_trace(7, 3000, 10, 3, 2, 5, 0.02)
    _check(obs, act, lengths, [1, 10, 37])


def test_candidates_carry_true_weights():
    obs, act, lengths = world_trace(3, 300, 6, 2, 2, 3, 0.05)
    for variant in smtc.VARIANTS:
        M = smtc.similarity_matrix(obs, act, lengths, variant)
        u, v, w = smtc_fast.candidate_edges(obs, act, lengths, variant)
        assert np.all(u < v) and np.all(w >= 1)
        assert np.array_equal(M[u, v], w), variant
        # far fewer candidates than pairs
        assert u.size < obs.size * (obs.size - 1) // 2


def test_fast_is_deterministic_and_skips_quadratic_memory():
    obs, act, lengths = world_trace(11, 20000, 30, 6, 3, 4, 0.0)
    a = smtc.cluster(obs, act, lengths, 30, "cbf")
    b = smtc.cluster(obs, act, lengths, 30, "cbf")
    assert np.array_equal(a, b) and a.max() == 29


def test_forward_rmq_path_gives_the_same_candidates():
    # Long exact repeats switch the contradiction test from direct walks to a forward-LCP range-minimum
    # query; both must give the same candidate edges.
    for seed, n_act in ((1, 1), (2, 2), (5, 3)):
        obs, act, lengths = world_trace(seed, 400, 5, 2, n_act, 3, 0.0)
        for variant in ("b", "cbf"):
            a = smtc_fast._candidate_arrays(obs, act, lengths, variant)
            b = smtc_fast._candidate_arrays(obs, act, lengths, variant, force_rmq=True)
            assert all(np.array_equal(x, y) for x, y in zip(a, b))


def test_periodic_trace_long_repeats():
    # One action in a 4-cycle: every same-phase pair matches to the end of the trace.
    n = 300
    obs, act, lengths = np.arange(n) % 4, np.zeros(n, dtype=np.int64), np.array([n])
    act[-1] = -1
    _check(obs, act, lengths, [1, 4, 9])
    tm: dict = {}
    smtc_fast.fast_cluster(np.arange(6000) % 4, np.r_[np.zeros(5999, int), -1], np.array([6000]), 4,
                           timings=tm)
    assert tm["forward_rmq"]
