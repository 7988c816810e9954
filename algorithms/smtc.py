"""State Merging by Trajectory Clustering (SMTC), thesis Section 5.2 and Algorithm 1.

Two implementations share one definition of the result:

* ``method="reference"``: Algorithm 1 literally (the full N x N similarity matrix M), then Kruskal's
  algorithm on *all* N(N-1)/2 pairs and the cut of the K-1 least-similar tree edges.  O(N^2) memory.
* ``method="fast"`` (default, :mod:`statemerge.algorithms.smtc_fast`): never forms M; returns exactly
  the same spanning-tree weights and the same partition.

Similarity (Algorithm 1, 0-based, pairs i > j). A *transition* at step t exists when t is not the last
step of its episode (``Trace.has_transition``); matching never crosses an episode boundary. If ``obs[i]
== obs[j]``: c = 1; the forward loop runs while both steps have a transition and the actions agree:
equal next observations add 1 to f, a different next observation sets c = f = 0 and stops (the
trajectories contradict each other); the loop also stops (keeping c, f) at an action mismatch or when
either trajectory has no further transition. The backward loop counts b = the number of matching
(previous action, observation) pairs going back, stopping at a mismatch or at an episode start. It is
*not* reset by a forward contradiction. If the observations differ, c = b = f = 0.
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
from numpy.typing import ArrayLike

from statemerge.algorithms._common import find_root as _find
from statemerge.algorithms._common import relabel_first_appearance, trace_arrays
from statemerge.algorithms._validation import Interval, Options
from statemerge.algorithms.base import Learner
from statemerge.algorithms.counting import estimate_by_counting
from statemerge.algorithms.smtc_fast import VARIANTS, fast_cluster, fast_tree_weights, variant_coefficients
from statemerge.algorithms.trace import Trace

__all__ = ["SMTC", "VARIANTS", "similarity_matrix", "cluster", "spanning_tree_weights", "variant_coefficients",
           "reference_tree", "cut_tree"]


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


def similarity_matrix(obs: ArrayLike, act: ArrayLike, lengths: ArrayLike, variant: str = "cbf") -> np.ndarray:
    """Algorithm 1: the (N, N) int32 similarity matrix M of the variant (diagonal 0)."""
    obs, act, lengths, valid = trace_arrays(obs, act, lengths)
    ac, ab, af = variant_coefficients(variant)
    return _compute_distances(obs, act, valid, ac, ab, af)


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


def reference_tree(obs: ArrayLike, act: ArrayLike, lengths: ArrayLike, variant: str = "cbf") -> tuple[np.ndarray,
                   np.ndarray, np.ndarray]:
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


def cluster(obs: ArrayLike, act: ArrayLike, lengths: ArrayLike, k: int, variant: str = "cbf",
            method: str = "fast") -> np.ndarray:
    """SMTC state labels, int64 (N,), values 0..min(K, N)-1 numbered by first appearance.

    obs (N,) observation indices, act (N,) action indices (-1 = none), lengths (E,) episode lengths.
    """
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    obs, act, lengths, _ = trace_arrays(obs, act, lengths)
    variant_coefficients(variant)
    if method == "reference":
        return _reference_cluster(obs, act, lengths, k, variant)
    if method == "fast":
        return fast_cluster(obs, act, lengths, k, variant)
    raise ValueError(f"method must be 'fast' or 'reference', got {method!r}")


def spanning_tree_weights(obs: ArrayLike, act: ArrayLike, lengths: ArrayLike, variant: str = "cbf",
                          method: str = "fast") -> np.ndarray:
    """The N-1 maximum-spanning-tree edge weights of M, sorted in decreasing order (int64)."""
    obs, act, lengths, _ = trace_arrays(obs, act, lengths)
    variant_coefficients(variant)
    if method == "reference":
        _, _, w = _reference_tree(similarity_matrix(obs, act, lengths, variant))
        return np.sort(w)[::-1]
    if method == "fast":
        return fast_tree_weights(obs, act, lengths, variant)
    raise ValueError(f"method must be 'fast' or 'reference', got {method!r}")


class SMTC(Learner):
    """State Merging by Trajectory Clustering (thesis 5.2, Algorithm 1) as an estimator.

    Parameters
    ----------
    n_states : int
        Number of states K (the thesis gives the true number).
    variant : str
        Similarity: the sum of the c(urrent), b(ackward) and f(orward) match lengths named by its letters.
    method : str
        "fast": the O(N log N) suffix-array Kruskal; "reference": the full N x N matrix (same result).
    smoothing : float
        Pseudo-count added to every T/E/pi entry of the counted model (0: unseen (s, a) rows stay empty).

    After ``fit``: ``labels_`` (N,) the state of every step (0..K-1, by first appearance) and ``model_``,
    the POMDP counted from those labels.
    """

    _parameter_constraints = {
        "n_states": [Interval(int, 1, None)],
        "variant": [Options(VARIANTS)],
        "method": [Options(("fast", "reference"))],
        "smoothing": [Interval(float, 0.0, None)],
    }

    def __init__(self, n_states: int = 4, *, variant: str = "cbf", method: str = "fast",
                 smoothing: float = 0.0) -> None:
        self.n_states = n_states
        self.variant = variant
        self.method = method
        self.smoothing = smoothing

    def _fit(self, trace: Trace) -> None:
        self.labels_ = cluster(trace.obs, trace.act, trace.lengths, self.n_states, self.variant, self.method)
        self.model_ = estimate_by_counting(self.labels_, trace.obs, trace.act, trace.lengths, self.n_states,
                                           trace.n_obs, trace.n_actions, smoothing=self.smoothing)
