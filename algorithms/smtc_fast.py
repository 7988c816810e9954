"""Fast SMTC: the exact result of Algorithm 1 + maximum spanning tree, without the N x N matrix.

Returns the same spanning-tree weights and the same partition as the reference in
:mod:`statemerge.algorithms.smtc` (same tie-break: decreasing similarity, then increasing
(min(i, j), max(i, j))).  Section 5.2 suggests bucketing the matching subsequences by length and
running Kruskal longest-first; this module does that with a suffix array, and proves which few
candidate edges can be in the tree so that it never needs the other N^2 pairs.

Notation (per pair of steps with equal observations, sigma): b = backward match, f = forward match,
kappa = 1 when the forward loop of Algorithm 1 hit a contradiction (same action, different next
observation).  The variant weight is  w = a_c (1 - kappa) + a_b b + a_f (1 - kappa) f.

1. *Backward strings.*  Step t is the symbol string O_t, A_{t-1}, O_{t-1}, A_{t-2}, ... (ending at
   the episode start with a sentinel unique to t).  A suffix array of these strings (prefix doubling)
   and its LCP array (Kasai) give the symbol LCP k of two steps; b = floor(k / 2), sigma = (k >= 1).
2. *Classes.*  The LCP-interval tree: a node of depth k is the set of steps whose first k symbols agree.
   Each step's *part* is its next action (or a unique "none" at an episode end / missing action).
3. *kappa = 0 edges* are runs: the pair (e, e') where the forward match stops (different next actions)
   has exact LCP k, and every pair (e-d, e'-d), d = 0..(k-1)//2, lies on the same run with
   w = a_c + a_b (k//2 - d) + a_f d.  In the node of depth k the cross-part pairs form a complete
   multipartite graph; with g = its smallest step and h = its smallest step in another part, only the
   edges (g, x) and (h, y) (and their shifts by d) can be in the tree: any other cross-part edge closes a
   cycle with shifted star edges that are at least as similar and earlier in the tie-break.
4. *kappa = 1 edges* have w = a_b b; in a class of depth 2b every pair is at least that similar, so only
   the star from the class's smallest step can be in the tree.
5. Kruskal on these candidates, level by level (bucketed by weight); at the level that reaches K
   components the level's candidates are sorted by (min, max).  Weight-0 pairs (everything else) are
   never listed: at level 0 Kruskal's first edges are (0, j), j ascending, so the component of step 0
   absorbs the others in order of their smallest step.

Cost: O(N log N) for the suffix array, plus the candidate count (about N times the typical run length
for random exploration); worst case (very long exact repeats) is quadratic, like the thesis's bound.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from statemerge.algorithms._common import find_root as _find
from statemerge.algorithms._common import relabel_first_appearance, trace_arrays

__all__ = ["VARIANTS", "variant_coefficients", "fast_cluster", "fast_tree_weights", "candidate_edges"]

#: SMTC similarity variants: which of the c(urrent), b(ackward), f(orward) match lengths are summed
VARIANTS = ("c", "b", "f", "cb", "cf", "bf", "cbf")


def variant_coefficients(variant: str) -> tuple[int, int, int]:
    """(alpha_c, alpha_b, alpha_f): 1 where the letter is part of the variant."""
    if variant not in VARIANTS:
        raise ValueError(f"SMTC variant must be one of {VARIANTS}, got {variant!r}")
    return int("c" in variant), int("b" in variant), int("f" in variant)


# --- 1. suffix array of the backward strings --------------------------------------------------------

def _backward_suffix_array(obs: np.ndarray, act: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sa, key0): steps sorted by their backward symbol strings; key0 = the step symbol (O_t, A_{t-1})."""
    n = obs.size
    n_act = int(act.max(initial=-1)) + 1
    valid_in = np.zeros(n, dtype=bool)
    valid_in[1:] = valid[:-1]
    prev_act = np.empty(n, dtype=np.int64)
    prev_act[1:] = act[:-1]
    # O major, previous action minor: lexicographic on step symbols == lexicographic on symbols.
    # A missing previous transition gets a sentinel unique to the step (so no match extends past it).
    minor = np.where(valid_in, prev_act, n_act + np.arange(n, dtype=np.int64))
    key0 = obs * (n_act + n + 1) + minor
    _, rank = np.unique(key0, return_inverse=True)
    rank = rank.astype(np.int64)
    h = 1
    while h < n and rank.max(initial=0) + 1 < n:
        second = np.full(n, -1, dtype=np.int64)
        second[h:] = rank[:-h]  # rank of the string starting h steps back (irrelevant if a sentinel came first)
        _, rank = np.unique(rank * (n + 1) + (second + 1), return_inverse=True)
        rank = rank.astype(np.int64)
        h *= 2
    sa = np.argsort(rank, kind="stable")
    return sa.astype(np.int64), key0


@njit(cache=True)
def _symbol_lcp(sa, key0, obs, valid):  # pragma: no cover - numba
    """lcp[r] = symbol LCP of the backward strings of sa[r-1] and sa[r] (lcp[0] = 0), via Kasai."""
    n = sa.shape[0]
    rank = np.empty(n, dtype=np.int64)
    for r in range(n):
        rank[sa[r]] = r
    step_lcp = np.zeros(n, dtype=np.int64)
    h = 0
    for t in range(n - 1, -1, -1):
        r = rank[t]
        if r > 0:
            j = sa[r - 1]
            while t - h >= 0 and j - h >= 0 and key0[t - h] == key0[j - h]:
                h += 1
            step_lcp[r] = h
        else:
            h = 0
        # the string of t-1 is the string of t without its first step, if t-1 -> t is a transition
        if t > 0 and valid[t - 1]:
            if h > 0:
                h -= 1
        else:
            h = 0
    lcp = np.zeros(n, dtype=np.int64)
    for r in range(1, n):
        m = step_lcp[r]
        t = sa[r]
        j = sa[r - 1]
        extra = 0
        if obs[t - m] == obs[j - m]:
            extra = 1
        lcp[r] = 2 * m + extra
    return lcp


# --- 2. the LCP-interval tree with (g, h) summaries ----------------------------------------------

@njit(cache=True)
def _interval_tree(sa, lcp, part):  # pragma: no cover - numba
    """Internal nodes of the LCP-interval tree, post-order.

    Returns per node: lb, rb (SA range), depth k, g (smallest step), its child range (gl, gr),
    h (smallest step whose part differs from part[g], -1 if none) and its child range (hl, hr).
    """
    n = sa.shape[0]
    cap = max(n, 1)
    lb_ = np.empty(cap, np.int64)
    rb_ = np.empty(cap, np.int64)
    dep = np.empty(cap, np.int64)
    gg = np.empty(cap, np.int64)
    gl = np.empty(cap, np.int64)
    gr = np.empty(cap, np.int64)
    hh = np.empty(cap, np.int64)
    hl = np.empty(cap, np.int64)
    hr = np.empty(cap, np.int64)
    ch_head = np.full(cap, -1, np.int64)
    ch_tail = np.full(cap, -1, np.int64)
    ch_next = np.full(cap, -1, np.int64)
    st = np.empty(cap + 1, np.int64)  # stack of node ids
    nn = 0
    sp = 0
    # root
    lb_[0] = 0
    dep[0] = 0
    nn = 1
    st[0] = 0
    sp = 1
    for i in range(1, n + 1):
        li = lcp[i] if i < n else -1
        lb = i - 1
        last = -1
        while sp > 0 and li < dep[st[sp - 1]]:
            v = st[sp - 1]
            sp -= 1
            rb_[v] = i - 1
            _finalize(v, sa, part, lb_, rb_, gg, gl, gr, hh, hl, hr, ch_head, ch_next)
            last = v
            lb = lb_[v]
            if sp > 0 and li <= dep[st[sp - 1]]:
                p = st[sp - 1]
                _attach(p, v, ch_head, ch_tail, ch_next)
                last = -1
        if sp > 0 and li > dep[st[sp - 1]]:
            v = nn
            nn += 1
            lb_[v] = lb
            dep[v] = li
            st[sp] = v
            sp += 1
            if last != -1:
                _attach(v, last, ch_head, ch_tail, ch_next)
        elif sp == 0:
            break
    return nn, lb_[:nn], rb_[:nn], dep[:nn], gg[:nn], gl[:nn], gr[:nn], hh[:nn], hl[:nn], hr[:nn]


@njit(cache=True)
def _attach(p, v, ch_head, ch_tail, ch_next):  # pragma: no cover - numba
    # children complete left to right, so appending keeps them sorted by lb
    if ch_head[p] == -1:
        ch_head[p] = v
    else:
        ch_next[ch_tail[p]] = v
    ch_tail[p] = v


@njit(cache=True)
def _finalize(v, sa, part, lb_, rb_, gg, gl, gr, hh, hl, hr, ch_head, ch_next):  # pragma: no cover
    """Compute g, h and their child ranges of node v from its children (internal ones and leaves)."""
    big = np.int64(1) << 62
    # pass 1: g
    g = big
    g_l = -1
    g_r = -1
    r = lb_[v]
    c = ch_head[v]
    while r <= rb_[v]:
        if c != -1 and lb_[c] == r:
            if gg[c] < g:
                g = gg[c]
                g_l = lb_[c]
                g_r = rb_[c]
            r = rb_[c] + 1
            c = ch_next[c]
        else:
            if sa[r] < g:
                g = sa[r]
                g_l = r
                g_r = r
            r += 1
    pg = part[g]
    h = big
    h_l = -1
    h_r = -1
    r = lb_[v]
    c = ch_head[v]
    while r <= rb_[v]:
        if c != -1 and lb_[c] == r:
            cand = gg[c] if part[gg[c]] != pg else hh[c]
            if cand != -1 and cand < h:
                h = cand
                h_l = lb_[c]
                h_r = rb_[c]
            r = rb_[c] + 1
            c = ch_next[c]
        else:
            x = sa[r]
            if part[x] != pg and x < h:
                h = x
                h_l = r
                h_r = r
            r += 1
    gg[v] = g
    gl[v] = g_l
    gr[v] = g_r
    if h == big:
        hh[v] = -1
    else:
        hh[v] = h
    hl[v] = h_l
    hr[v] = h_r


# --- 3./4. candidate edges ------------------------------------------------------------------------

def _forward_rmq(obs: np.ndarray, act: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rank, sparse table) of the forward token strings z_t = (A_t, O_{t+1}), z_{t+1}, ...

    The forward match length f of Algorithm 1 from (i, j) is then an O(1) range-minimum query
    (:func:`_forward_lcp`).  Built only when direct forward walks get long (long exact repeats).
    """
    n = obs.size
    n_obs = int(obs.max(initial=0)) + 1
    n_act = int(act.max(initial=0)) + 1
    nxt = np.zeros(n, dtype=np.int64)
    nxt[:-1] = obs[1:]
    key = np.where(valid, act * n_obs + nxt, n_act * n_obs + np.arange(n, dtype=np.int64))
    _, rank = np.unique(key, return_inverse=True)
    rank = rank.astype(np.int64)
    h = 1
    while h < n and rank.max(initial=0) + 1 < n:
        second = np.full(n, -1, dtype=np.int64)
        second[:-h] = rank[h:]
        _, rank = np.unique(rank * (n + 1) + (second + 1), return_inverse=True)
        rank = rank.astype(np.int64)
        h *= 2
    sa = np.argsort(rank, kind="stable").astype(np.int64)
    lcp = _forward_kasai(sa, rank, key, valid)
    levels = max(int(np.log2(max(n, 2))) + 1, 1)
    table = np.zeros((levels, n), dtype=np.int64)
    table[0] = lcp
    for lev in range(1, levels):
        half = 1 << (lev - 1)
        table[lev] = table[lev - 1]
        table[lev, : n - half] = np.minimum(table[lev - 1, : n - half], table[lev - 1, half:])
    return rank, table


@njit(cache=True)
def _forward_kasai(sa, rank, key, valid):  # pragma: no cover - numba
    n = sa.shape[0]
    lcp = np.zeros(n, dtype=np.int64)
    h = 0
    for t in range(n):
        r = rank[t]
        if r > 0:
            j = sa[r - 1]
            while t + h < n and j + h < n and key[t + h] == key[j + h]:
                h += 1
            lcp[r] = h
        else:
            h = 0
        if valid[t]:
            if h > 0:
                h -= 1
        else:
            h = 0
    return lcp


@njit(cache=True)
def _forward_lcp(i, j, frank, table):  # pragma: no cover - numba
    r1 = frank[i]
    r2 = frank[j]
    if r1 > r2:
        r1, r2 = r2, r1
    length = r2 - r1
    lev = 0
    while (1 << (lev + 1)) <= length:
        lev += 1
    a = table[lev, r1 + 1]
    b = table[lev, r2 - (1 << lev) + 1]
    return a if a < b else b


@njit(cache=True)
def _contradiction(g, x, obs, act, valid, walk, use_rmq, frank, table):  # pragma: no cover - numba
    """True when the forward loop of Algorithm 1 from (g, x) ends with c = f = 0."""
    if use_rmq:
        f = _forward_lcp(g, x, frank, table)
        return valid[g + f] and valid[x + f] and act[g + f] == act[x + f]
    l = 0
    while valid[g + l] and valid[x + l] and act[g + l] == act[x + l]:
        if obs[g + l + 1] != obs[x + l + 1]:
            return True
        l += 1
        walk[0] += 1
    return False


@njit(cache=True)
def _candidates(fill, nn, lb_, rb_, dep, gg, gl, gr, hh, hl, hr, sa, part, obs, act, valid,
                ac, ab, af, counts, pos, out_u, out_v, walk, budget, use_rmq, frank, table):  # pragma: no cover
    """fill=False: counts[w] += number of candidates of weight w.  fill=True: write them at pos[w].

    Returns False (counting pass only) when the direct forward walks exceed ``budget`` steps.
    """
    for v in range(nn):
        if not fill and not use_rmq and walk[0] > budget:
            return False
        k = dep[v]
        if k < 1:
            continue
        g = gg[v]
        pg = part[g]
        bk = k // 2
        nshift = (k - 1) // 2 + 1
        for side in range(2):
            if side == 0:
                u = g
                ex_l = gl[v]
                ex_r = gr[v]
            else:
                u = hh[v]
                if u == -1:
                    break
                ex_l = hl[v]
                ex_r = hr[v]
            for r in range(lb_[v], rb_[v] + 1 - (ex_r - ex_l + 1)):
                if r >= ex_l:
                    r = r + (ex_r - ex_l + 1)  # skip the child range [ex_l, ex_r]
                x = sa[r]
                if side == 0:
                    if part[x] == pg:
                        # same next action: a kappa = 1 edge of weight a_b * b, if it contradicts
                        w = ab * bk
                        if w > 0 and _contradiction(g, x, obs, act, valid, walk, use_rmq, frank, table):
                            if fill:
                                p = pos[w]
                                out_u[p] = min(g, x)
                                out_v[p] = max(g, x)
                                pos[w] = p + 1
                            else:
                                counts[w] += 1
                        continue
                else:
                    if part[x] != pg or x == g:
                        continue
                # a kappa = 0 run end: emit the run, shifted back by d
                for d in range(nshift):
                    w = ac + ab * (bk - d) + af * d
                    if w <= 0:
                        continue
                    if fill:
                        p = pos[w]
                        a = u - d
                        b = x - d
                        out_u[p] = min(a, b)
                        out_v[p] = max(a, b)
                        pos[w] = p + 1
                    else:
                        counts[w] += 1
    return True


def _candidate_arrays(obs, act, lengths, variant: str, timings: dict | None = None, force_rmq: bool = False):
    """(u, v, offs): candidates with u < v; those of weight w are u[offs[w]:offs[w+1]]."""
    import time

    t0 = time.perf_counter()
    ac, ab, af = variant_coefficients(variant)
    n = obs.size
    valid = trace_arrays(obs, act, lengths)[3]
    # part = next action, or a unique negative id when the step has no transition
    part = np.where(valid, act, -1 - np.arange(n, dtype=np.int64)).astype(np.int64)
    sa, key0 = _backward_suffix_array(obs, act, valid)
    t1 = time.perf_counter()
    lcp = _symbol_lcp(sa, key0, obs, valid)
    nn, lb_, rb_, dep, gg, gl, gr, hh, hl, hr = _interval_tree(sa, lcp, part)
    t2 = time.perf_counter()
    maxk = int(lcp.max(initial=0))
    maxw = ac + (ab + af) * (maxk // 2 + 1) + 1
    counts = np.zeros(maxw + 1, dtype=np.int64)
    dummy = np.zeros(1, dtype=np.int32)
    walk = np.zeros(1, dtype=np.int64)
    budget = 64 * n + 100_000  # direct forward walks beyond this: long repeats, use the RMQ instead
    frank = np.zeros(1, dtype=np.int64)
    table = np.zeros((1, 1), dtype=np.int64)
    use_rmq = bool(force_rmq)
    if use_rmq:
        frank, table = _forward_rmq(obs, act, valid)
    ok = _candidates(False, nn, lb_, rb_, dep, gg, gl, gr, hh, hl, hr, sa, part, obs, act, valid,
                     ac, ab, af, counts, counts, dummy, dummy, walk, budget, use_rmq, frank, table)
    if not ok:
        use_rmq = True
        frank, table = _forward_rmq(obs, act, valid)
        counts[:] = 0
        _candidates(False, nn, lb_, rb_, dep, gg, gl, gr, hh, hl, hr, sa, part, obs, act, valid,
                    ac, ab, af, counts, counts, dummy, dummy, walk, budget, use_rmq, frank, table)
    offs = np.concatenate([[0], np.cumsum(counts)])
    pos = offs[:-1].copy()
    total = int(offs[-1])
    out_u = np.empty(total, dtype=np.int32)
    out_v = np.empty(total, dtype=np.int32)
    _candidates(True, nn, lb_, rb_, dep, gg, gl, gr, hh, hl, hr, sa, part, obs, act, valid,
                ac, ab, af, counts, pos, out_u, out_v, walk, budget, use_rmq, frank, table)
    t3 = time.perf_counter()
    if timings is not None:
        timings.update(suffix_array=t1 - t0, lcp_tree=t2 - t1, candidates=t3 - t2, n_candidates=total,
                       forward_rmq=use_rmq)
    return out_u, out_v, offs


def candidate_edges(obs: ArrayLike, act: ArrayLike, lengths: ArrayLike, variant: str = "cbf") -> tuple[np.ndarray,
                    np.ndarray, np.ndarray]:
    """Candidate edges (u, v, w) with u < v, grouped by increasing weight w (w >= 1).

    Every edge of the reference maximum spanning tree with w >= 1 is among them (with its true weight).
    """
    obs, act, lengths, _ = trace_arrays(obs, act, lengths)
    if obs.size < 2:
        e = np.zeros(0, np.int64)
        return e, e, e
    u, v, offs = _candidate_arrays(obs, act, lengths, variant)
    w = np.repeat(np.arange(offs.size - 1, dtype=np.int64), np.diff(offs))
    return u, v, w


# --- 5. Kruskal by levels -----------------------------------------------------------------------

@njit(cache=True)
def _union_range(parent, u, v, lo, hi, ncomp, stop_at):  # pragma: no cover - numba
    """Union edges lo..hi-1; returns (components left, merges done); stops when ncomp == stop_at."""
    merges = 0
    for e in range(lo, hi):
        if ncomp == stop_at:
            break
        a = _find(parent, u[e])
        b = _find(parent, v[e])
        if a != b:
            if a < b:
                parent[b] = a
            else:
                parent[a] = b
            ncomp -= 1
            merges += 1
    return ncomp, merges


def _levels(u, v, offs, n: int, k: int | None):
    """Kruskal by decreasing weight. Returns (parent, ncomp, merges per weight level).

    k=None builds the whole positive-weight forest; otherwise stops at k components with the
    tie-break order inside the level that reaches k.
    """
    parent = np.arange(n, dtype=np.int64)
    ncomp = n
    maxw = offs.size - 2
    bounds = offs
    merges = np.zeros(maxw + 1, dtype=np.int64)
    for lev in range(maxw, 0, -1):
        lo, hi = int(bounds[lev]), int(bounds[lev + 1])
        if hi == lo:
            continue
        if k is None:
            ncomp, m = _union_range(parent, u, v, lo, hi, ncomp, 0)
            merges[lev] = m
            continue
        snap = parent.copy()
        c2, m = _union_range(parent, u, v, lo, hi, ncomp, 0)
        if c2 > k:
            ncomp = c2
            merges[lev] = m
            continue
        # this level reaches K: redo it in the tie-break order (min, max) and stop at K
        parent = snap
        key = u[lo:hi].astype(np.int64) * n + v[lo:hi]
        order = np.argsort(key, kind="stable")
        uu = np.ascontiguousarray(u[lo:hi][order])
        vv = np.ascontiguousarray(v[lo:hi][order])
        ncomp, m = _union_range(parent, uu, vv, 0, hi - lo, ncomp, k)
        merges[lev] = m
        break
    return parent, ncomp, merges


@njit(cache=True)
def _roots(parent):  # pragma: no cover - numba
    out = np.empty(parent.shape[0], dtype=np.int64)
    for x in range(parent.shape[0]):
        out[x] = _find(parent, x)
    return out


def fast_cluster(obs: ArrayLike, act: ArrayLike, lengths: ArrayLike, k: int, variant: str = "cbf",
                 timings: dict | None = None) -> np.ndarray:
    """SMTC labels (N,) equal to ``smtc.cluster(..., method="reference")``.

    ``timings``, if given, receives the seconds spent per phase (for the benchmark's profile).
    """
    import time

    obs, act, lengths, _ = trace_arrays(obs, act, lengths)
    n = obs.size
    if k >= n:
        return np.arange(n, dtype=np.int64)
    u, v, offs = _candidate_arrays(obs, act, lengths, variant, timings)
    t0 = time.perf_counter()
    parent, ncomp, _ = _levels(u, v, offs, n, k)
    roots = _roots(parent)
    if ncomp > k:
        # level 0: the component of step 0 absorbs the others in order of their smallest step.
        # roots are component minima (union keeps the smaller root), so sort the distinct roots.
        comp_min = np.unique(roots)  # ascending; comp_min[0] == 0
        absorbed = comp_min[1:1 + (ncomp - k)]
        roots = np.where(np.isin(roots, absorbed), 0, roots)
    out = relabel_first_appearance(roots)
    if timings is not None:
        timings["kruskal"] = time.perf_counter() - t0
    return out


def fast_tree_weights(obs: ArrayLike, act: ArrayLike, lengths: ArrayLike, variant: str = "cbf") -> np.ndarray:
    """The N-1 spanning-tree weights, sorted decreasing, equal to the reference's."""
    obs, act, lengths, _ = trace_arrays(obs, act, lengths)
    n = obs.size
    if n < 2:
        return np.zeros(0, dtype=np.int64)
    u, v, offs = _candidate_arrays(obs, act, lengths, variant)
    _, ncomp, merges = _levels(u, v, offs, n, None)
    levels = np.arange(merges.size, dtype=np.int64)
    pos = np.repeat(levels, merges)
    out = np.concatenate([pos, np.zeros(ncomp - 1, dtype=np.int64)])
    return np.sort(out)[::-1]
