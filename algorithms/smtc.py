"""State Merging by Trajectory Clustering (SMTC), thesis Section 5.2 and Algorithm 1.

Two implementations share one definition of the result:

* ``method="reference"``: Algorithm 1 literally (the full N x N similarity matrix M), then Kruskal's
  algorithm on *all* N(N-1)/2 pairs and the cut of the K-1 least-similar tree edges.  O(N^2) memory.
* ``method="fast"`` (default, :mod:`statemerge.algorithms.smtc_fast`): never forms M; returns exactly
  the same spanning-tree weights and the same partition.

Similarity (Algorithm 1, 0-based, pairs i > j).  A *transition* at step t exists when t is not the last
step of its episode and ``act[t] >= 0`` (:func:`valid_transitions`); matching never crosses an episode
boundary.  If ``obs[i] == obs[j]``: c = 1; the forward loop runs while both steps have a transition and
the actions agree: equal next observations add 1 to f, a different next observation sets c = f = 0 and
stops (the trajectories contradict each other); the loop also stops (keeping c, f) at an action mismatch
or when either trajectory has no further transition.  The backward loop counts b = the number of
matching (previous action, observation) pairs going back, stopping at a mismatch or at an episode start.
It is *not* reset by a forward contradiction.  If the observations differ, c = b = f = 0.
M = the sum of the letters of the variant ("c", "b", "f", "cb", "cf", "bf", "cbf").

Clustering.  M is a similarity, so the tree is the *maximum* spanning tree (Kruskal on -M).  The
documented tie-break is a total order on the edges of the complete graph: edges are taken by
decreasing similarity, and equally similar edges by increasing (min(i, j), max(i, j)) (lowest index
first).  The spanning tree is unique under this order.  The K-1 tree edges that come last in the same
order (least similar, then highest index) are cut; equivalently Kruskal stops when K components
remain.  Clusters are numbered 0..K-1 in order of their first step in the trace.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["VARIANTS", "similarity_matrix", "cluster", "spanning_tree_weights", "valid_transitions",
           "variant_coefficients", "check_trace", "reference_tree", "cut_tree"]

VARIANTS = ("c", "b", "f", "cb", "cf", "bf", "cbf")


def variant_coefficients(variant: str) -> tuple[int, int, int]:
    """(alpha_c, alpha_b, alpha_f): 1 where the letter is part of the variant."""
    if variant not in VARIANTS:
        raise ValueError(f"SMTC variant must be one of {VARIANTS}, got {variant!r}")
    return int("c" in variant), int("b" in variant), int("f" in variant)


def check_trace(obs, act, lengths) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The trace as int64 arrays; raises ValueError on inconsistent shapes."""
    obs = np.ascontiguousarray(obs, dtype=np.int64)
    act = np.ascontiguousarray(act, dtype=np.int64)
    lengths = np.ascontiguousarray(lengths, dtype=np.int64)
    if obs.ndim != 1 or act.shape != obs.shape:
        raise ValueError(f"obs and act must be 1-D of equal length, got {obs.shape} and {act.shape}")
    if lengths.ndim != 1 or np.any(lengths < 1) or int(lengths.sum()) != obs.size:
        raise ValueError(f"lengths must be positive and sum to N={obs.size}, got sum {int(lengths.sum())}")
    if obs.size and obs.min() < 0:
        raise ValueError("observations must be non-negative indices")
    return obs, act, lengths


def valid_transitions(act: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Bool (N,): step t has a transition t -> t+1 inside its episode with a real action."""
    n = int(np.sum(lengths))
    ok = np.asarray(act) >= 0
    ends = np.cumsum(lengths) - 1
    ok = ok.copy()
    ok[ends] = False
    return ok[:n]


@njit(cache=True)
def _compute_distances(obs, act, valid, ac, ab, af):  # pragma: no cover - numba
    """Algorithm 1 COMPUTEDISTANCES, episode-aware; returns int32 (N, N) with a zero diagonal."""
    n = obs.shape[0]
    M = np.zeros((n, n), dtype=np.int32)
    for i in range(1, n):
        for j in range(i):
            c = 0
            f = 0
            b = 0
            if obs[i] == obs[j]:
                c = 1
                l = 0
                while valid[i + l] and valid[j + l] and act[i + l] == act[j + l]:
                    if obs[i + l + 1] == obs[j + l + 1]:
                        f += 1
                        l += 1
                    else:
                        c = 0
                        f = 0
                        break
                l = 0
                while (j - l - 1 >= 0 and valid[i - l - 1] and valid[j - l - 1]
                       and act[i - l - 1] == act[j - l - 1] and obs[i - l] == obs[j - l]):
                    b += 1
                    l += 1
            m = ac * c + ab * b + af * f
            M[i, j] = m
            M[j, i] = m
    return M


def similarity_matrix(obs, act, lengths, variant: str = "cbf") -> np.ndarray:
    """Algorithm 1: the (N, N) int32 similarity matrix M of the variant (diagonal 0)."""
    obs, act, lengths = check_trace(obs, act, lengths)
    ac, ab, af = variant_coefficients(variant)
    valid = valid_transitions(act, lengths)
    return _compute_distances(obs, act, valid, ac, ab, af)


@njit(cache=True)
def _find(parent, x):  # pragma: no cover - numba
    root = x
    while parent[root] != root:
        root = parent[root]
    while parent[x] != root:
        nxt = parent[x]
        parent[x] = root
        x = nxt
    return root


@njit(cache=True)
def _kruskal_order(ii, jj, n):  # pragma: no cover - numba
    """Indices (into the sorted edge list) of the n-1 spanning-tree edges, in Kruskal order."""
    parent = np.arange(n)
    out = np.empty(max(n - 1, 0), dtype=np.int64)
    m = 0
    for e in range(ii.shape[0]):
        if m == n - 1:
            break
        a = _find(parent, ii[e])
        b = _find(parent, jj[e])
        if a != b:
            if a < b:
                parent[b] = a
            else:
                parent[a] = b
            out[m] = e
            m += 1
    return out[:m]


def relabel_first_appearance(root: np.ndarray) -> np.ndarray:
    """Cluster ids 0.. in order of first appearance of each root in the trace, int64 (N,)."""
    _, first, inv = np.unique(root, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return rank[inv].astype(np.int64)


def _reference_tree(M: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Maximum spanning tree of M under the documented order: (i, j, w) of the N-1 edges, in order."""
    n = M.shape[0]
    ii, jj = np.triu_indices(n, k=1)
    w = M[ii, jj].astype(np.int64)
    # one int64 key: decreasing w, then increasing i, then increasing j (i < j here)
    key = (int(w.max(initial=0)) - w) * (n * n) + ii.astype(np.int64) * n + jj
    order = np.argsort(key, kind="stable")
    ii, jj, w = ii[order].astype(np.int64), jj[order].astype(np.int64), w[order]
    tree = _kruskal_order(ii, jj, n)
    return ii[tree], jj[tree], w[tree]


def reference_tree(obs, act, lengths, variant: str = "cbf") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference maximum spanning tree: (i, j, w) of its N-1 edges in Kruskal (tie-break) order."""
    return _reference_tree(similarity_matrix(obs, act, lengths, variant))


def cut_tree(n: int, ti: np.ndarray, tj: np.ndarray, k: int) -> np.ndarray:
    """Labels after cutting the K-1 last edges of a spanning tree given in Kruskal order."""
    keep = max(n - k, 0)  # cut the K-1 edges that come last in the order (least similar)
    parent = np.arange(n)
    for a, b in zip(ti[:keep], tj[:keep]):
        ra, rb = _find(parent, a), _find(parent, b)
        parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([_find(parent, x) for x in range(n)], dtype=np.int64)
    return relabel_first_appearance(roots)


def _reference_cluster(obs, act, lengths, k: int, variant: str) -> np.ndarray:
    ti, tj, _ = reference_tree(obs, act, lengths, variant)
    return cut_tree(obs.size, ti, tj, k)


def cluster(obs, act, lengths, k: int, variant: str = "cbf", method: str = "fast") -> np.ndarray:
    """SMTC state labels, int64 (N,), values 0..min(K, N)-1 numbered by first appearance.

    obs (N,) observation indices, act (N,) action indices (-1 = none), lengths (E,) episode lengths.
    """
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    obs, act, lengths = check_trace(obs, act, lengths)
    variant_coefficients(variant)
    if method == "reference":
        return _reference_cluster(obs, act, lengths, k, variant)
    if method == "fast":
        from statemerge.algorithms.smtc_fast import fast_cluster

        return fast_cluster(obs, act, lengths, k, variant)
    raise ValueError(f"method must be 'fast' or 'reference', got {method!r}")


def spanning_tree_weights(obs, act, lengths, variant: str = "cbf", method: str = "fast") -> np.ndarray:
    """The N-1 maximum-spanning-tree edge weights of M, sorted in decreasing order (int64)."""
    obs, act, lengths = check_trace(obs, act, lengths)
    variant_coefficients(variant)
    if method == "reference":
        _, _, w = _reference_tree(similarity_matrix(obs, act, lengths, variant))
        return np.sort(w)[::-1]
    if method == "fast":
        from statemerge.algorithms.smtc_fast import fast_tree_weights

        return fast_tree_weights(obs, act, lengths, variant)
    raise ValueError(f"method must be 'fast' or 'reference', got {method!r}")
