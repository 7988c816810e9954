"""Best-First Model Merging (BFMM), Stolcke & Omohundro (1993) as adapted to POMDPs in thesis 5.1.

Start with one state per step (state t emits obs[t] and goes to state t+1 under act[t]); repeatedly
merge the pair of states whose merger lowers the Viterbi-approximated log-likelihood the least, until
K states remain.  With every step's state fixed, that log-likelihood is the count form of 5.1:

    LL = sum_{s,a,s'} c(s'|s,a) log P(s'|s,a) + sum_{s,o} c(o|s) log P(o|s),   P = counts / row sums,

with transition tables kept per action.  Merging two states adds their counts (their emission rows,
their transition rows per action, and their columns in every other row); the change of LL is computed
exactly from the entries the two states share.  Ties (within 1e-9 nats) go to the pair whose earliest
steps are lowest, (first step of the earlier state, first step of the later one); the merged state keeps
the earlier one's identity.

On-line variant (``online_m = m``): start with the states of the first m steps, then alternately add the
next step as a new state and merge the best pair, so only m (+1) candidate states are ever considered;
at the end of the trace merge down to K.  Cost O(m^2 N) pair evaluations instead of O(N^3).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from statemerge.algorithms._common import relabel_first_appearance, trace_arrays
from statemerge.algorithms._validation import Interval
from statemerge.algorithms.base import Learner
from statemerge.algorithms.counting import count_arrays, estimate_by_counting
from statemerge.algorithms.trace import Trace, TraceError

#: the off-line variant's largest trace (it holds dense N x N x A tables)
OFFLINE_LIMIT = 2000

__all__ = ["BFMM", "merge", "log_likelihood", "OFFLINE_LIMIT"]

_TIE = 1e-9


@njit(cache=True)
def _h(x):  # pragma: no cover - numba
    return x * np.log(x) if x > 0 else 0.0


@njit(cache=True)
def _bfmm(obs, act, valid, k, m, n_obs, n_act):  # pragma: no cover - numba
    n = obs.shape[0]
    cap = min(n, max(m, k) + 1)
    E = np.zeros((cap, n_obs))
    T = np.zeros((n_act, cap, cap))
    active = np.zeros(cap, dtype=np.bool_)
    first = np.full(cap, n + 1, dtype=np.int64)  # earliest step of each state (identity for ties)
    # each state is named by its first step; merging j into i sets parent[first j] = first i
    parent = np.arange(n)
    last_slot = -1  # slot of the state of the most recently added step
    n_active = 0
    nxt = 0
    limit = max(m, k)
    # scratch lists of nonzero entries, rebuilt before each scoring round
    out_ptr = np.zeros(n_act * cap + 1, dtype=np.int64)
    in_ptr = np.zeros(n_act * cap + 1, dtype=np.int64)
    out_idx = np.zeros(n + 1, dtype=np.int64)  # nonzero T entries <= transitions <= N
    in_idx = np.zeros(n + 1, dtype=np.int64)
    e_ptr = np.zeros(cap + 1, dtype=np.int64)
    e_idx = np.zeros(n + 1, dtype=np.int64)
    rows = np.zeros((n_act, cap))
    erow = np.zeros(cap)
    while True:
        # add steps up to `limit` states, then one more (the on-line variant's new sample)
        while nxt < n and n_active <= limit:
            f = 0
            while active[f]:
                f += 1
            active[f] = True
            first[f] = nxt
            E[f, obs[nxt]] += 1.0
            if nxt > 0 and valid[nxt - 1]:
                T[act[nxt - 1], last_slot, f] += 1.0
            last_slot = f
            n_active += 1
            nxt += 1
            if n_active == limit + 1:
                break
        if n_active <= k:
            if nxt >= n:
                break
            continue
        # build nonzero lists
        p = 0
        q = 0
        for a in range(n_act):
            for s in range(cap):
                out_ptr[a * cap + s] = p
                in_ptr[a * cap + s] = q
                tot = 0.0
                if active[s]:
                    for s2 in range(cap):
                        if T[a, s, s2] > 0:
                            out_idx[p] = s2
                            p += 1
                            tot += T[a, s, s2]
                        if T[a, s2, s] > 0:
                            in_idx[q] = s2
                            q += 1
                rows[a, s] = tot
        out_ptr[n_act * cap] = p
        in_ptr[n_act * cap] = q
        p = 0
        for s in range(cap):
            e_ptr[s] = p
            tot = 0.0
            if active[s]:
                for o in range(n_obs):
                    if E[s, o] > 0:
                        e_idx[p] = o
                        p += 1
                        tot += E[s, o]
            erow[s] = tot
        e_ptr[cap] = p
        # score every pair
        best = -np.inf
        bi = -1
        bj = -1
        bfi = n + 1
        bfj = n + 1
        for i in range(cap):
            if not active[i]:
                continue
            for j in range(cap):
                if not active[j] or first[j] <= first[i]:
                    continue
                d = 0.0
                for pp in range(e_ptr[i], e_ptr[i + 1]):
                    o = e_idx[pp]
                    if E[j, o] > 0:
                        d += _h(E[i, o] + E[j, o]) - _h(E[i, o]) - _h(E[j, o])
                d -= _h(erow[i] + erow[j]) - _h(erow[i]) - _h(erow[j])
                for a in range(n_act):
                    ri = a * cap + i
                    for pp in range(out_ptr[ri], out_ptr[ri + 1]):
                        s = out_idx[pp]
                        if s != i and s != j and T[a, j, s] > 0:
                            d += _h(T[a, i, s] + T[a, j, s]) - _h(T[a, i, s]) - _h(T[a, j, s])
                    qq = T[a, i, i] + T[a, i, j] + T[a, j, i] + T[a, j, j]
                    d += _h(qq) - _h(T[a, i, i]) - _h(T[a, i, j]) - _h(T[a, j, i]) - _h(T[a, j, j])
                    d -= _h(rows[a, i] + rows[a, j]) - _h(rows[a, i]) - _h(rows[a, j])
                    for pp in range(in_ptr[ri], in_ptr[ri + 1]):
                        kk = in_idx[pp]
                        if kk != i and kk != j and T[a, kk, j] > 0:
                            d += _h(T[a, kk, i] + T[a, kk, j]) - _h(T[a, kk, i]) - _h(T[a, kk, j])
                fi = first[i]
                fj = first[j]
                better = False
                if d > best + _TIE:
                    better = True
                elif d >= best - _TIE and (fi < bfi or (fi == bfi and fj < bfj)):
                    better = True
                if better:
                    best = d
                    bi = i
                    bj = j
                    bfi = fi
                    bfj = fj
        # merge bj into bi (bi is the earlier state)
        for o in range(n_obs):
            E[bi, o] += E[bj, o]
            E[bj, o] = 0.0
        for a in range(n_act):
            for s in range(cap):
                T[a, bi, s] += T[a, bj, s]
                T[a, bj, s] = 0.0
            for s in range(cap):
                T[a, s, bi] += T[a, s, bj]
                T[a, s, bj] = 0.0
        active[bj] = False
        parent[first[bj]] = first[bi]
        first[bj] = n + 1
        n_active -= 1
        if last_slot == bj:
            last_slot = bi
    out = np.empty(n, dtype=np.int64)
    for t in range(n):
        r = t
        while parent[r] != r:
            r = parent[r]
        out[t] = r
    return out


def merge(obs: ArrayLike, act: ArrayLike, lengths: ArrayLike, k: int, n_obs: int | None = None,
          n_actions: int | None = None,
          online_m: int | None = None) -> np.ndarray:
    """BFMM state labels, int64 (N,), values 0..min(K, N)-1 numbered by first appearance.

    obs (N,) observation indices, act (N,) action indices (-1 = none), lengths (E,) episode lengths;
    online_m = None merges among all N initial states, an int m uses the on-line variant.
    """
    obs, act, lengths, valid = trace_arrays(obs, act, lengths)
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    n = obs.size
    n_obs = int(obs.max(initial=-1)) + 1 if n_obs is None else int(n_obs)
    n_actions = max(int(act.max(initial=-1)) + 1, 1) if n_actions is None else max(int(n_actions), 1)
    if online_m is None:
        m = n
        if n > OFFLINE_LIMIT:
            raise ValueError(f"off-line BFMM holds N x N tables; N = {n} is too large, use online_m")
    else:
        m = int(online_m)
        if m < 2:
            raise ValueError(f"online_m must be >= 2, got {online_m}")
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    slots = _bfmm(obs, act, valid, int(k), m, n_obs, n_actions)
    return relabel_first_appearance(slots)


def log_likelihood(labels: ArrayLike, obs: ArrayLike, act: ArrayLike, lengths: ArrayLike, n_states: int, n_obs: int,
                   n_actions: int) -> float:
    """The Viterbi-approximated (count-form) log-likelihood of a labelling, nats."""
    T, E, _ = count_arrays(labels, obs, act, lengths, n_states, n_obs, n_actions)

    def f(c: np.ndarray) -> float:
        tot = c.sum(axis=-1, keepdims=True)
        with np.errstate(divide="ignore", invalid="ignore"):
            return float(np.where(c > 0, c * np.log(c / np.where(tot > 0, tot, 1.0)), 0.0).sum())

    return f(T) + f(E)


class BFMM(Learner):
    """Best-First Model Merging (thesis 5.1) as an estimator.

    Parameters
    ----------
    n_states : int
        Number of states K (the thesis gives the true number).
    online_m : int or None
        None: merge among all N initial states (off-line, N <= 2000); m >= 2: the on-line variant with m
        candidate states.
    smoothing : float
        Pseudo-count added to every T/E/pi entry of the counted model (0: unseen (s, a) rows stay empty).

    After ``fit``: ``labels_`` (N,) and ``model_`` counted from them.
    """

    _parameter_constraints = {
        "n_states": [Interval(int, 1, None)],
        "online_m": [Interval(int, 2, None), None],
        "smoothing": [Interval(float, 0.0, None)],
    }

    def __init__(self, n_states: int = 4, *, online_m: int | None = None, smoothing: float = 0.0) -> None:
        self.n_states = n_states
        self.online_m = online_m
        self.smoothing = smoothing

    def _check_data(self, trace: Trace) -> None:
        super()._check_data(trace)
        if self.online_m is None and trace.n_steps > OFFLINE_LIMIT:
            raise TraceError(f"BFMM: off-line merging holds N x N tables and N = {trace.n_steps} > {OFFLINE_LIMIT}; "
                             "set parameter 'online_m' (e.g. 50) for longer traces")

    def _fit(self, trace: Trace) -> None:
        self.labels_ = merge(trace.obs, trace.act, trace.lengths, self.n_states, n_obs=trace.n_obs,
                             n_actions=trace.n_actions, online_m=self.online_m)
        self.model_ = estimate_by_counting(self.labels_, trace.obs, trace.act, trace.lengths, self.n_states,
                                           trace.n_obs, trace.n_actions, smoothing=self.smoothing)
