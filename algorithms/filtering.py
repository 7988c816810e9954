"""Belief filtering (thesis 3.2 prediction-estimation cycle) that exploits banded transitions.

The ring HMMs of Chapter 6 have K ~ 400-600 states and each state only stays, advances or
skips, so ``T[a]`` is cyclically banded: ``T[a, s, (s + d) mod K] != 0`` only for a few offsets
``d``.  A dense update costs K^2 per step; the banded one costs D*K and runs in numba.  With
emission tables that have zeros (as learned ones do) a localised belief is non-zero on a few
states only; the filter then tracks that support and visits only it (see ``_filter_band``).

Semantics (one definition, shared by :func:`filter_beliefs`, the dense reference :func:`filter_dense` and the
step-by-step :class:`BeliefFilter` used in closed loop):

* At an episode's first step ``b = b0 * E[:, o]`` normalised (``b0`` uniform by default);
  then ``b_t = normalise((b_{t-1} @ T[act[t-1]]) * E[:, o_t])``.
* ``o = -1`` is a percept the model never saw (an evaluator maps a world's percepts to the model's
  by label); it has probability 0 under every state.
* If the normaliser is 0 the observation was impossible and the belief is **reset**, by an explicit
  policy: ``reset="condition"`` (thesis 3.2, the benchmark planners) restarts from ``b0`` updated with
  the current percept, exactly like an episode start; ``reset="uniform"`` (thesis 6.2, localization:
  the lost robot starts over knowing nothing) restarts from the uniform belief, not conditioned on
  that percept. If conditioning leaves no mass either (no state emits the percept) the belief is
  uniform. Every reset is counted, including an episode start whose percept no state emits.
* The reported most likely state is the argmax of ``b_t``, ties to the lowest index.
* :func:`filter_beliefs` sets belief entries below 1e-200 to 0 (subnormal arithmetic is ~100x
  slower); it agrees with :func:`filter_dense` to far better than 1e-12.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from statemerge.algorithms.pomdp import POMDP, episode_bounds
from statemerge.algorithms.trace import Trace

__all__ = ["Band", "FilterResult", "BeliefFilter", "RESETS", "to_band", "ring_band", "filter_beliefs",
           "filter_dense"]

#: the reset policies after an impossible observation (see the module docstring)
RESETS = ("condition", "uniform")


@dataclass
class Band:
    """Cyclically banded transitions.

    offsets  (D,) int, distinct, each in (-K/2, K/2]
    values   (A, D, K) float: ``values[a, d, s] = P((s + offsets[d]) mod K | s, a)``
    """

    offsets: np.ndarray
    values: np.ndarray

    @property
    def n_states(self) -> int:
        return int(self.values.shape[2])

    @property
    def n_actions(self) -> int:
        return int(self.values.shape[0])

    def dense(self) -> np.ndarray:
        """The (A, K, K) transition array."""
        A, D, K = self.values.shape
        T = np.zeros((A, K, K))
        s = np.arange(K)
        for d, off in enumerate(self.offsets):
            T[:, s, (s + off) % K] += self.values[:, d, :]
        return T


def _signed(off: np.ndarray, K: int) -> np.ndarray:
    off = np.mod(off, K)
    return np.where(off > K // 2, off - K, off)


def to_band(T: np.ndarray, atol: float = 0.0) -> Band:
    """The band of a dense (A, K, K) array: every cyclic offset with an entry > atol."""
    T = np.asarray(T, dtype=float)
    if T.ndim == 2:
        T = T[None]
    A, K, _ = T.shape
    a_, i_, j_ = np.nonzero(T > atol)
    offs = np.unique(_signed(j_ - i_, K))
    if offs.size == 0:
        offs = np.array([0])
    s = np.arange(K)
    vals = np.stack([T[:, s, (s + o) % K] for o in offs], axis=1)
    return Band(offsets=offs.astype(np.int64), values=np.ascontiguousarray(vals))


def ring_band(K: int, p_stay: float, p_advance: float, p_skip: float) -> Band:
    """An HMM ring (A = 1) where every state stays, advances by 1 or skips by 2."""
    vals = np.empty((1, 3, K))
    vals[0, 0], vals[0, 1], vals[0, 2] = p_stay, p_advance, p_skip
    return Band(offsets=np.array([0, 1, 2]), values=vals)


@dataclass
class FilterResult:
    """states (N,) argmax belief per step; n_resets; reset (N,) bool (steps that reset);
    beliefs (N, K) when requested, else None; final (K,) the last belief; n_sparse_steps: steps
    computed on the tracked support only (0 for the dense reference)."""

    states: np.ndarray
    n_resets: int
    reset: np.ndarray
    final: np.ndarray
    beliefs: np.ndarray | None = None
    n_sparse_steps: int = 0


# Belief entries below this (relative to a normalised belief) are set to 0: subnormal floats make
# every operation ~100x slower, and exact zeros feed the support tracking.  The change to the
# belief is < 1e-200 per entry; only an observation with predictive probability < K * 1e-200
# could turn into a reset that the exact filter would not make.
_FLUSH = 1e-200


@numba.njit(cache=True, nogil=True)
def _cyclic_support(cur):  # pragma: no cover - numba
    """(lo, length) of the shortest cyclic interval holding every non-zero of cur; (0, 0) if none."""
    K = cur.shape[0]
    f = -1
    for j in range(K):
        if cur[j] != 0.0:
            f = j
            break
    if f < 0:
        return 0, 0
    gap = 0
    start = f
    run = 0
    for m in range(1, K + 1):
        j = f + m
        if j >= K:
            j -= K
        if cur[j] == 0.0:
            run += 1
        else:
            if run > gap:
                gap = run
                start = j
            run = 0
    return start, K - gap


@numba.njit(cache=True, nogil=True, fastmath=True)
def _filter_band(offs, bandT, Et, b0, obs, act, starts, lengths, pad_lo, pad_hi,
                 states, resets, beliefs, store, final, track, cond):  # pragma: no cover - numba
    """Banded forward filter. ``bandT[a, d, j] = P(j | j - offs[d], a)`` (indexed by target).

    The belief lives unnormalised in ``X[buf, pad_lo: pad_lo + K]`` with wrap-around copies on
    both sides, so every shifted read is a contiguous slice (which LLVM vectorises); two buffers
    alternate.  The normaliser of step t is folded into step t+1's update.

    Full step: with D == 3 offsets prediction and update are one fused vectorised pass (fewer
    offsets are padded with zero weights by the caller), otherwise D + 1 passes; then one
    branch-free pass finds the argmax.

    Support tracking (``track``): each buffer remembers a cyclic interval outside which its belief
    is exactly 0.  Emission tables with zeros (learned ones, thesis 6.2) keep a localised belief's
    support to a few states, and the next support lies within the old one widened by the band
    (max offset - min offset).  While that is at most K / 4 states the step only visits it (a
    scalar loop), so its cost no longer grows with K.  Results are the same either way.
    """
    A, D, K = bandT.shape
    W = pad_lo + K + pad_hi
    X = np.zeros((2, W))
    win_lo = np.zeros(2, dtype=np.int64)
    win_len = np.full(2, K, dtype=np.int64)  # conservative: everything may be non-zero
    omin = offs.min()
    spread = offs.max() - omin
    pred = np.empty(K)
    inv = 1.0
    n_resets = 0
    n_sparse = 0
    buf = 0
    cur = X[0, pad_lo: pad_lo + K]
    for e in range(starts.shape[0]):
        s0 = starts[e]
        for t in range(s0, s0 + lengths[e]):
            o = obs[t]
            eo = Et[o]
            tot = 0.0
            mx = 0.0
            src = X[buf]
            sb = buf
            buf = 1 - buf
            dst = X[buf]
            cur = dst[pad_lo: pad_lo + K]
            new_lo = 0
            new_len = K
            L2 = win_len[sb] + spread
            if track and t > s0 and 4 * L2 <= K:
                # Sparse step: clear this buffer's stale support, then visit the widened window.
                n_sparse += 1
                lo_d = win_lo[buf]
                for m in range(win_len[buf]):
                    j = lo_d + m
                    if j >= K:
                        j -= K
                    cur[j] = 0.0
                lo2 = (win_lo[sb] + omin) % K
                a = act[t - 1]
                first = -1
                last = -1
                best = K
                for m in range(L2):
                    j = lo2 + m
                    if j >= K:
                        j -= K
                    acc = 0.0
                    for d in range(D):
                        acc += src[pad_lo + j - offs[d]] * bandT[a, d, j]
                    v = acc * eo[j] * inv
                    v = v if v >= _FLUSH else 0.0
                    cur[j] = v
                    if v != 0.0:
                        if first < 0:
                            first = m
                        last = m
                        tot += v
                        if v > mx or (v == mx and j < best):
                            mx = v
                            best = j
                if first >= 0:
                    new_lo = (lo2 + first) % K
                    new_len = last - first + 1
            else:
                nnz = 0
                if t == s0:
                    for j in range(K):
                        v = b0[j] * eo[j]
                        v = v if v >= _FLUSH else 0.0
                        cur[j] = v
                        tot += v
                        mx = max(mx, v)
                        nnz += v != 0.0
                elif D == 3:
                    a = act[t - 1]
                    e0 = src[pad_lo - offs[0]: pad_lo - offs[0] + K]
                    e1 = src[pad_lo - offs[1]: pad_lo - offs[1] + K]
                    e2 = src[pad_lo - offs[2]: pad_lo - offs[2] + K]
                    w0 = bandT[a, 0]
                    w1 = bandT[a, 1]
                    w2 = bandT[a, 2]
                    for j in range(K):
                        v = (e0[j] * w0[j] + e1[j] * w1[j] + e2[j] * w2[j]) * eo[j] * inv
                        v = v if v >= _FLUSH else 0.0
                        cur[j] = v
                        tot += v
                        mx = max(mx, v)
                        nnz += v != 0.0
                else:
                    a = act[t - 1]
                    w = bandT[a, 0]
                    ed = src[pad_lo - offs[0]: pad_lo - offs[0] + K]
                    for j in range(K):
                        pred[j] = ed[j] * w[j]
                    for d in range(1, D):
                        w = bandT[a, d]
                        ed = src[pad_lo - offs[d]: pad_lo - offs[d] + K]
                        for j in range(K):
                            pred[j] += ed[j] * w[j]
                    for j in range(K):
                        v = pred[j] * eo[j] * inv
                        v = v if v >= _FLUSH else 0.0
                        cur[j] = v
                        tot += v
                        mx = max(mx, v)
                        nnz += v != 0.0
                # First index of the maximum, branch-free so that it vectorises.
                best = K
                for j in range(K):
                    best = min(best, j if cur[j] == mx else K)
                if track and 0 < nnz and 4 * nnz <= K:
                    new_lo, new_len = _cyclic_support(cur)
            if not (tot > 0.0) and cond and t > s0:
                # Impossible observation, reset="condition": restart from b0 updated with this percept.
                mx = 0.0
                best = K
                for j in range(K):
                    v = b0[j] * eo[j]
                    v = v if v >= _FLUSH else 0.0
                    cur[j] = v
                    tot += v
                    if v > mx:
                        mx = v
                        best = j
                new_lo = 0
                new_len = K
                if tot > 0.0:
                    resets[t] = True
                    n_resets += 1
            if not (tot > 0.0):
                # Impossible observation (reset="uniform", or nothing emits it): lost; restart from uniform.
                u = 1.0 / K
                for j in range(K):
                    cur[j] = u
                tot = 1.0
                best = 0
                new_lo = 0
                new_len = K
                resets[t] = True
                n_resets += 1
            win_lo[buf] = new_lo
            win_len[buf] = new_len
            inv = 1.0 / tot
            states[t] = best
            if store:
                for j in range(K):
                    beliefs[t, j] = cur[j] * inv
            for j in range(pad_lo):
                dst[j] = dst[K + j]
            for j in range(pad_hi):
                dst[pad_lo + K + j] = dst[pad_lo + j]
    for j in range(K):
        final[j] = cur[j] * inv
    return n_resets, n_sparse


def _check_reset(reset: str) -> None:
    if reset not in RESETS:
        raise ValueError(f"reset must be one of {RESETS}, got {reset!r}")


def _inputs(T, E, obs, act, lengths):
    if isinstance(T, POMDP):
        E = T.E if E is None else E
        T = T.T
    band = T if isinstance(T, Band) else to_band(T)
    E = np.asarray(E, dtype=float)
    obs = np.asarray(obs, dtype=np.int64)
    if obs.size and (obs.min() < -1 or obs.max() >= E.shape[1]):
        raise ValueError(f"obs must be in -1..{E.shape[1] - 1} (-1: a percept the model never saw)")
    # The one trace validator (act = -1 only on an episode's last step); -1 percepts are checked above.
    tr = Trace(np.maximum(obs, 0), act, lengths, n_obs=E.shape[1], n_actions=band.n_actions)
    act, lengths = tr.act, tr.lengths
    bounds = episode_bounds(lengths)
    # A percept the model never saw (-1) reads an extra all-zero column of E.
    E = np.concatenate([E, np.zeros((E.shape[0], 1))], axis=1)
    obs = np.where(obs < 0, E.shape[1] - 1, obs)
    return band, E, obs, act, lengths, bounds


def filter_beliefs(T: Band | np.ndarray | POMDP, E: np.ndarray | None, obs: np.ndarray,
                   act: np.ndarray | None = None, lengths: np.ndarray | None = None,
                   b0: np.ndarray | None = None, return_beliefs: bool = False,
                   track_support: bool = True, reset: str = "condition") -> FilterResult:
    """Filter a trace; ``T`` is a :class:`Band`, a dense (A, K, K) array (its band is
    extracted) or a POMDP (then ``E`` may be None).  ``E`` (K, O).  ``act=None``: an HMM.
    ``obs`` (N,) model symbol indices, -1 for a percept the model never saw; ``reset``: the
    policy after an impossible observation, "condition" or "uniform" (module docstring).

    ``return_beliefs`` stores the full (N, K) belief array (N*K*8 bytes: keep N small).
    ``track_support`` skips the states whose belief is exactly 0 (same results; False forces a
    full pass every step, e.g. to measure the worst case).
    """
    _check_reset(reset)
    band, E, obs, act, lengths, bounds = _inputs(T, E, obs, act, lengths)
    K = band.n_states
    N = obs.shape[0]
    offs = _signed(band.offsets.astype(np.int64), K)  # wrap copies need |offset| <= K / 2
    vals = band.values
    if offs.size < 3:
        # Pad to three offsets with zero weights: the fused 3-offset pass is the fast path.
        extra = [o for o in (0, 1, -1, 2) if o not in offs][: 3 - offs.size]
        offs = np.concatenate([offs, extra]).astype(np.int64)
        vals = np.concatenate([vals, np.zeros((vals.shape[0], len(extra), K))], axis=1)
    s = np.arange(K)
    # Re-index by target state: bandT[a, d, j] = values[a, d, (j - off) mod K].
    bandT = np.ascontiguousarray(np.stack([vals[:, d, (s - o) % K] for d, o in enumerate(offs)],
                                          axis=1))
    b0 = np.full(K, 1.0 / K) if b0 is None else np.asarray(b0, dtype=float)
    pad_lo = int(max(0, offs.max()))
    pad_hi = int(max(0, -offs.min()))
    states = np.zeros(N, dtype=np.int64)
    resets = np.zeros(N, dtype=bool)
    beliefs = np.empty((N, K) if return_beliefs else (0, K))
    final = np.zeros(K)
    n, n_sparse = _filter_band(offs, bandT, np.ascontiguousarray(E.T), b0, obs, act, bounds[:-1].copy(), lengths,
                     pad_lo, pad_hi, states, resets, beliefs, return_beliefs, final, track_support,
                     reset == "condition")
    return FilterResult(states=states, n_resets=int(n), reset=resets, final=final,
                        beliefs=beliefs if return_beliefs else None, n_sparse_steps=int(n_sparse))


def filter_dense(T: np.ndarray | Band | POMDP, E: np.ndarray | None, obs: np.ndarray,
                 act: np.ndarray | None = None, lengths: np.ndarray | None = None,
                 b0: np.ndarray | None = None, reset: str = "condition") -> FilterResult:
    """The plain numpy dense reference (one matrix-vector product per step); always stores beliefs."""
    _check_reset(reset)
    if isinstance(T, POMDP):
        E = T.E if E is None else E
        T = T.T
    Td = T.dense() if isinstance(T, Band) else np.asarray(T, dtype=float)
    if Td.ndim == 2:
        Td = Td[None]
    _, E, obs, act, lengths, bounds = _inputs(Td, E, obs, act, lengths)
    K = Td.shape[1]
    N = obs.shape[0]
    b0 = np.full(K, 1.0 / K) if b0 is None else np.asarray(b0, dtype=float)
    beliefs = np.empty((N, K))
    resets = np.zeros(N, dtype=bool)
    starts = set(bounds[:-1].tolist())
    b = b0
    for t in range(N):
        prior = b0 if t in starts else b @ Td[act[t - 1]]
        b = prior * E[:, obs[t]]
        z = b.sum()
        if z == 0 and reset == "condition" and t not in starts:
            b = b0 * E[:, obs[t]]
            z = b.sum()
            resets[t] = z > 0
        if z > 0:
            b = b / z
        else:
            b = np.full(K, 1.0 / K)
            resets[t] = True
        beliefs[t] = b
    return FilterResult(states=np.argmax(beliefs, axis=1), n_resets=int(resets.sum()), reset=resets,
                        final=beliefs[-1].copy() if N else b0.copy(), beliefs=beliefs)


class BeliefFilter:
    """The step-by-step filter of a POMDP for closed-loop control (same semantics as :func:`filter_beliefs`).

    ``initial(o)`` is the belief at an episode's first step, ``update(b, a, o)`` one prediction-estimation
    step; both return ``(belief (S,), was_reset)``. ``o`` is a model symbol index (-1: unknown percept),
    ``a`` a model action index.
    """

    def __init__(self, model: POMDP, *, reset: str = "condition", b0: np.ndarray | None = None) -> None:
        _check_reset(reset)
        self.model = model
        self.reset = reset
        S = model.n_states
        self.b0 = np.full(S, 1.0 / S) if b0 is None else np.asarray(b0, dtype=float)

    def _likelihood(self, obs: int) -> np.ndarray | None:
        return self.model.E[:, obs] if 0 <= obs < self.model.n_obs else None

    def _restart(self, lik: np.ndarray | None, condition: bool) -> tuple[np.ndarray, bool]:
        if condition and lik is not None:
            b = self.b0 * lik
            z = b.sum()
            if z > 0:
                return b / z, True
        return np.full(self.model.n_states, 1.0 / self.model.n_states), True

    def initial(self, obs: int) -> tuple[np.ndarray, bool]:
        """``b0 * E[:, obs]`` normalised; uniform (a reset) if no state emits ``obs``."""
        lik = self._likelihood(obs)
        if lik is not None:
            b = self.b0 * lik
            z = b.sum()
            if z > 0:
                return b / z, False
        return self._restart(None, False)

    def update(self, belief: np.ndarray, action: int, obs: int) -> tuple[np.ndarray, bool]:
        """Predict with ``T[action]``, then condition on ``obs``; resets by the filter's policy."""
        lik = self._likelihood(obs)
        if lik is not None:
            post = (belief @ self.model.T[action]) * lik
            z = post.sum()
            if z > 0:
                return post / z, False
        return self._restart(lik, self.reset == "condition")
