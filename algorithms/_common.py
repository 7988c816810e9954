"""Small pieces the learners share: the trace arrays they run on, union-find, and first-appearance labels."""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from statemerge.algorithms.trace import as_trace

__all__ = ["trace_arrays", "find_root", "relabel_first_appearance"]


def trace_arrays(obs: Any, act: Any, lengths: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(obs, act, lengths, has_transition) of a discrete trace, validated by :class:`~statemerge.algorithms.trace.Trace`
    (int64 arrays; ``has_transition`` (N,) bool)."""
    tr = as_trace(obs, act, lengths)
    if not tr.is_discrete:
        raise ValueError("this learner needs discrete observation symbols, got continuous (N, D) observations")
    return tr.obs, tr.act, tr.lengths, tr.has_transition()


@njit(cache=True)
def find_root(parent, x):  # pragma: no cover - numba
    """Union-find root of x with path compression (``parent`` is modified)."""
    root = x
    while parent[root] != root:
        root = parent[root]
    while parent[x] != root:
        nxt = parent[x]
        parent[x] = root
        x = nxt
    return root


def relabel_first_appearance(root: np.ndarray) -> np.ndarray:
    """Cluster ids 0.. in order of first appearance of each root in the trace, int64 (N,)."""
    _, first, inv = np.unique(root, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return rank[inv].astype(np.int64)
