"""Period search: circular distance, direction counter, bounds, D(l), exact recovery with noise."""

import time

import numpy as np
import pytest

from statemerge.algorithms.period import (
    circular_distance,
    direction_change_count,
    mismatch,
    mismatch_numpy,
    period_bounds,
    period_search,
)


def test_circular_distance():
    assert circular_distance(0, 7) == 1
    assert circular_distance(7, 0) == 1
    assert circular_distance(0, 4) == 4
    assert circular_distance(1, 6) == 3
    assert circular_distance(3, 3) == 0
    a, b = np.meshgrid(np.arange(8), np.arange(8))
    d = circular_distance(a, b)
    assert d.max() == 4 and np.array_equal(d, d.T)
    assert np.array_equal(circular_distance(np.array([2, 2]), np.array([6, 5])), [4, 3])


def test_direction_change_counter():
    ccw_loop = [0, 7, 6, 5, 4, 3, 2, 1, 0]        # N -> NW -> W ...: counter-clockwise
    assert direction_change_count(ccw_loop) == 8
    assert direction_change_count(ccw_loop[::-1]) == -8
    assert direction_change_count([0, 0, 0, 7, 7, 0, 7]) == 1   # a flicker cancels out
    assert direction_change_count([0, 6]) == 2                  # a two-bin jump counts two changes
    assert direction_change_count([0, 4]) == 0                  # half a turn is ambiguous


def test_bounds_thesis_example():
    # 6.6: C = 28 over N = 1500 -> n = 3, L in [375, 500]: 126 candidate periods
    n, lo, hi = period_bounds(1500, 28)
    assert (n, lo, hi) == (3, 375, 500)
    assert hi - lo + 1 == 126
    with pytest.raises(ValueError):
        period_bounds(1500, 12)


def _brute(o, l, n):
    tot = 0
    for k in range(l):
        for i in range(n - 1):
            for j in range(i + 1, n):
                tot += circular_distance(o[i * l + k], o[j * l + k])
    return tot / (n * (n - 1) * l)


@pytest.mark.parametrize("n", [3, 9])   # 9 loops uses the count-based branch
def test_mismatch_matches_algorithm3_loops(n):
    rng = np.random.default_rng(0)
    o = rng.integers(0, 8, size=n * 13 + 5)
    lags = np.arange(8, 14)
    ref = [_brute(o, l, n) for l in lags]
    assert np.allclose(mismatch(o, lags, n), ref, rtol=0, atol=1e-12)
    assert np.allclose(mismatch_numpy(o, lags, n), ref, rtol=0, atol=1e-12)


def _synthetic(period, n_steps, rng, noise=0.05):
    """A compass-like loop: CCW runs of directions with random lengths, repeated, with symbol noise."""
    runs = rng.integers(10, 50, size=200)
    base = []
    d = 0
    while len(base) < period:
        base += [d] * int(runs[len(base) % 200])
        d = (d - 1) % 8 if rng.random() < 0.8 else (d + 1) % 8
    base = np.array(base[:period])
    o = np.resize(base, n_steps)
    flip = rng.random(n_steps) < noise
    o[flip] = (o[flip] + rng.choice([-1, 1], flip.sum())) % 8
    return o


@pytest.mark.parametrize("period, seed", [(437, 0), (424, 1), (547, 2)])
def test_period_recovered_exactly_with_noise(period, seed):
    rng = np.random.default_rng(seed)
    o = _synthetic(period, int(3.5 * period), rng)
    res = period_search(o, l_min=int(3.5 * period) // 4, l_max=int(3.5 * period) // 3, n_loops=3)
    assert res.period == period
    assert res.D.min() < 0.5 * np.median(res.D)


def test_period_search_uses_counter_bounds():
    rng = np.random.default_rng(5)
    o = _synthetic(430, 1500, rng)
    res = period_search(o)
    assert res.n_loops == abs(res.count) // 8
    assert res.l_min <= res.period <= res.l_max
    assert len(res.lags) == len(res.D) == res.l_max - res.l_min + 1


def test_period_search_is_fast_on_1500():
    rng = np.random.default_rng(6)
    o = _synthetic(424, 1500, rng)
    period_search(o, l_min=375, l_max=500, n_loops=3)   # warm-up
    t0 = time.perf_counter()
    res = period_search(o, l_min=375, l_max=500, n_loops=3)
    assert res.period == 424
    assert time.perf_counter() - t0 < 0.5   # the bench checks the 50 ms target; this is a loose guard


@pytest.mark.parametrize("n", [2, 3, 9])
def test_partial_repetition_matches_brute_force(n):
    rng = np.random.default_rng(3)
    o = rng.integers(0, 8, size=n * 13 + 7)
    lags = np.arange(9, 14)
    ref = []
    for l in lags:
        tot = cnt = 0
        for k in range(l):
            idx = [i * l + k for i in range(n + 1) if i * l + k < len(o)]
            for a in range(len(idx)):
                for b in range(a + 1, len(idx)):
                    tot += circular_distance(o[idx[a]], o[idx[b]])
                    cnt += 1
        ref.append(tot / (2 * cnt))
    assert np.allclose(mismatch(o, lags, n, partial=True), ref, rtol=0, atol=1e-12)
    # without the partial row it is Algorithm 3's normalisation exactly
    assert np.allclose(mismatch(o, lags, n), [_brute(o, l, n) for l in lags], rtol=0, atol=1e-12)


def _chirp(n: int) -> np.ndarray:
    """A steady counter-clockwise turn whose dwell per direction grows: no two loops match (not periodic)."""
    d: list[int] = []
    k = 0
    while len(d) < n:
        d += [(-k) % 8] * (5 + k)
        k += 1
    return np.array(d[:n])


def test_non_periodic_trace_warns_at_the_edge_of_the_range():
    import warnings

    with pytest.warns(UserWarning, match="edge of the searched range"):
        res = period_search(_chirp(1200))
    assert res.period in (res.l_min, res.l_max)
    with warnings.catch_warnings():
        warnings.simplefilter("error")            # a periodic trace, period inside the range: no warning
        assert period_search(_synthetic(300, 1000, np.random.default_rng(5)), l_min=250, l_max=330,
                             n_loops=3).period == 300
        # exactly 20 loops: the period is the range's edge N/n, but it stands out (D = 0), so no warning
        loops = np.tile(np.repeat(np.arange(8), 3), 20)
        res = period_search(loops)
        assert res.period == 24 and res.period in (res.l_min, res.l_max)


def test_period_search_stage_passes_the_warning_on():
    """The stage warns too; the runner records a stage's warnings in the artifact's manifest."""
    import polars as pl

    from statemerge.stages.period_search import period_search as stage_fn

    o = _chirp(1200)
    n = len(o)
    trace = pl.DataFrame({"episode": np.zeros(n, np.int32), "step": np.arange(n, dtype=np.int32),
                          "t_ns": np.arange(n, dtype=np.int64), "action": ["MoveStraight"] * n,
                          "obs": o.astype(np.int32), "reward": pl.Series([None] * n, dtype=pl.Float64)})
    with pytest.warns(UserWarning, match="may not be periodic"):
        stage_fn.func(trace=trace, train_steps=0, n_dirs=8, partial=False)
