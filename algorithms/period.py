"""Loop counting and period search for a robot circling a contour (thesis 6.4-6.5, Algorithm 3).

Observations are compass symbols ``0..n_dirs-1`` in bearing order (N=0, NE=1, ..., NW=7, i.e.
clockwise), as in Fig. 6.4. A change N -> NW is counter-clockwise and counts +1 (thesis 6.5).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numba
import numpy as np

__all__ = ["PeriodResult", "circular_distance", "direction_change_count", "mismatch", "mismatch_numpy",
           "period_bounds", "period_search"]


def circular_distance(a: np.ndarray | int, b: np.ndarray | int, n_dirs: int = 8) -> np.ndarray | int:
    """Circular distance between direction symbols (0..n_dirs/2; in [0, 4] for 8 directions)."""
    d = np.abs(np.asarray(a) - np.asarray(b)) % n_dirs
    out = np.minimum(d, n_dirs - d)
    return int(out) if out.ndim == 0 else out


def direction_change_count(obs: np.ndarray, n_dirs: int = 8) -> int:
    """The counter C: +1 per counter-clockwise change of the compass reading, -1 per clockwise one.

    A jump over several bins between two steps counts as that many single changes (the signed
    circular difference); a jump of exactly half a turn is ambiguous and counts 0.
    """
    o = np.asarray(obs, dtype=np.int64)
    d = np.diff(o) % n_dirs                       # clockwise steps in bearing order, 0..n-1
    signed = np.where(d > n_dirs // 2, d - n_dirs, d)   # -n/2+1 .. n/2
    signed = np.where(d == n_dirs // 2, 0, signed)
    return int(-signed.sum())                    # bearing index decreasing = counter-clockwise


def period_bounds(n_obs: int, count: int, n_dirs: int = 8) -> tuple[int, int, int]:
    """(n, L_min, L_max): n = floor(|C| / n_dirs) loops, L in [ceil(N/(n+1)), floor(N/n)]."""
    n = abs(int(count)) // n_dirs
    if n < 2:
        raise ValueError(f"the trace holds {abs(count) / n_dirs:.2f} loops (C = {count}); the period "
                         "search compares repeated loops and needs at least 2 complete loops")
    return n, int(-(-n_obs // (n + 1))), int(n_obs // n)


@numba.njit(cache=True, nogil=True)
def _mismatch_kernel(o, lags, n, M, n_dirs, partial):  # pragma: no cover - numba
    """Per lag: (integer sum of d over compared pairs, number of compared pairs).

    Rows i = 0..n-1 (and with ``partial`` the incomplete row n, over the phases k < N - n l).
    Few rows: every pair of rows directly; many rows: per phase symbol counts c, sum_{x<y} c_x c_y M.
    """
    N = o.shape[0]
    out = np.empty(lags.shape[0], dtype=np.int64)
    cnt = np.empty(lags.shape[0], dtype=np.int64)
    rows = n + 1 if partial else n
    c = np.zeros(n_dirs, dtype=np.int64)
    for idx in range(lags.shape[0]):
        l = lags[idx]
        tot = 0
        pairs = 0
        if rows * (rows - 1) // 2 <= 2 * n_dirs:
            for i in range(rows - 1):
                for j in range(i + 1, rows):
                    a = i * l
                    b = j * l
                    kk = min(l, N - b)
                    if kk <= 0:
                        continue
                    pairs += kk
                    for k in range(kk):
                        tot += M[o[a + k], o[b + k]]
        else:
            for k in range(l):
                c[:] = 0
                m = 0
                for i in range(rows):
                    t = i * l + k
                    if t < N:
                        c[o[t]] += 1
                        m += 1
                pairs += m * (m - 1) // 2
                s = 0
                for x in range(n_dirs):
                    if c[x]:
                        for y in range(x + 1, n_dirs):
                            s += c[x] * c[y] * M[x, y]
                tot += s
        out[idx] = tot
        cnt[idx] = pairs
    return out, cnt


def mismatch(obs: np.ndarray, lags: np.ndarray, n: int, n_dirs: int = 8, partial: bool = False) -> np.ndarray:
    """D(l) of Algorithm 3 for each candidate period l in ``lags`` (needs n * l <= N); numba kernel.

    D(l) = (sum of d over the compared pairs) / (2 * number of compared pairs): with ``partial=False``
    (Algorithm 3 as written: n complete rows) that is exactly 1 / (n (n-1) l) * sum_{k<l} sum_{i<j<n};
    ``partial=True`` also compares the incomplete (n+1)-th repetition where it exists (6.4 mentions
    comparing n or n+1 candidate states), so the tail of the trace is not wasted.
    The sums are exact integers (the same values as :func:`mismatch_numpy` for ``partial=False``).
    """
    o = np.ascontiguousarray(obs, dtype=np.int64)
    lags = np.ascontiguousarray(lags, dtype=np.int64)
    if np.any(n * lags > len(o)):
        raise ValueError("every candidate period l needs n * l <= N")
    if len(o) and (o.min() < 0 or o.max() >= n_dirs):
        raise ValueError(f"compass symbols must be in 0..{n_dirs - 1}")
    M = np.asarray(circular_distance(np.arange(n_dirs)[:, None], np.arange(n_dirs)[None, :], n_dirs), dtype=np.int64)
    tot, pairs = _mismatch_kernel(o, lags, int(n), M, int(n_dirs), bool(partial))
    return tot / (2.0 * pairs)


def mismatch_numpy(obs: np.ndarray, lags: np.ndarray, n: int, n_dirs: int = 8) -> np.ndarray:
    """D(l) of Algorithm 3 for each candidate period l in ``lags`` (needs n * l <= N), plain numpy.

    D(l) = 1 / (n (n-1) l) * sum_{k<l} sum_{i<j<n} d(O[i l + k], O[j l + k]).
    For few loops the n (n-1) / 2 row pairs are compared directly; for many loops the per-phase
    symbol counts c (l, n_dirs) give sum_{i<j} d = (c^T M c) / 2 with the distance matrix M.
    Note: the thesis's normalisation by n (n-1) l is twice the pair-average; kept as written.
    """
    o = np.asarray(obs, dtype=np.int64)
    lags = np.asarray(lags, dtype=np.int64)
    if np.any(n * lags > len(o)):
        raise ValueError("every candidate period l needs n * l <= N")
    out = np.empty(len(lags))
    npairs = n * (n - 1) // 2
    M = np.asarray(circular_distance(np.arange(n_dirs)[:, None], np.arange(n_dirs)[None, :], n_dirs), dtype=float)
    for idx, l in enumerate(lags):
        rows = o[: n * l].reshape(n, l)
        tot: float
        if npairs <= n_dirs * 2:
            tot = 0
            for i in range(n - 1):
                d = np.abs(rows[i + 1:] - rows[i]) % n_dirs
                tot += int(np.minimum(d, n_dirs - d).sum())
        else:
            c = np.zeros((l, n_dirs))
            np.add.at(c, (np.broadcast_to(np.arange(l), (n, l)), rows), 1.0)
            tot = 0.5 * float(np.einsum("ka,ab,kb->", c, M, c))
        out[idx] = tot / (n * (n - 1) * l)
    return out


@dataclass(frozen=True)
class PeriodResult:
    """Result of the period search: L, the D(l) curve over lags L_min..L_max, and the loop count."""

    period: int
    lags: np.ndarray
    D: np.ndarray
    count: int
    n_loops: int
    l_min: int
    l_max: int


def period_search(obs: np.ndarray, n_dirs: int = 8, l_min: int | None = None, l_max: int | None = None,
                  n_loops: int | None = None, partial: bool = False) -> PeriodResult:
    """Algorithm 3 (first part): L = argmin_l D(l) over the bounds given by the direction counter.

    ``obs`` (N,) compass symbols of one trace. Bounds and n may be forced (e.g. for tests).
    ``partial`` also compares the incomplete last repetition (see :func:`mismatch`).
    Ties go to the smallest l (numpy argmin). When the minimum lies on an edge of the searched range (and the
    range has more than one lag) without standing out (D(L) above a quarter of the median D) a ``UserWarning``
    says so: on a trace that does not repeat, argmin D(l) sits on an edge and is no period (the pipeline
    records the warning in the artifact's manifest).
    """
    o = np.asarray(obs, dtype=np.int64)
    C = direction_change_count(o, n_dirs)
    if n_loops is None or l_min is None or l_max is None:
        n, lo, hi = period_bounds(len(o), C, n_dirs)
        n = n if n_loops is None else n_loops
        lo = lo if l_min is None else l_min
        hi = hi if l_max is None else l_max
    else:
        n, lo, hi = n_loops, l_min, l_max
    hi = min(hi, len(o) // n)
    if lo > hi:
        raise ValueError(f"empty period range [{lo}, {hi}]")
    lags = np.arange(lo, hi + 1)
    D = mismatch(o, lags, n, n_dirs, partial=partial)
    best = int(np.argmin(D))
    # An edge minimum is suspicious only when it does not stand out: a trace of exactly n loops has its
    # period at the upper bound N/n (and a near-perfect match, D ~ 0, is a period wherever it lies).
    clear = float(D[best]) <= 0.25 * float(np.median(D))
    if len(lags) > 1 and best in (0, len(lags) - 1) and not clear:
        warnings.warn(f"period search: the minimum of D(l) is at the {'lower' if best == 0 else 'upper'} edge of "
                      f"the searched range [{lo}, {hi}] (L = {int(lags[best])}, D = {float(D[best]):.3g}, median "
                      f"D = {float(np.median(D)):.3g}); the trace may not be periodic, and L may be no period",
                      UserWarning, stacklevel=2)
    return PeriodResult(int(lags[best]), lags, D, C, n, lo, hi)
