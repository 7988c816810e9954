"""Finite-horizon value iteration on a model's transitions (the policy checks of thesis 4.3 and 4.4).

``Q_0 = 0``, ``V_n(s) = max_a Q_n(s, a)``, ``Q_{n+1}(s, a) = R(s) + gamma * sum_s2 T[a, s, s2] V_n(s2)``;
after ``steps`` updates the greedy policy is ``argmax_a Q(s, a)``.  This is
``planners.q_values(method="value_iteration", max_iter=steps, tol=0)`` on a model whose (a, s) rows
are all experienced, compiled, because Chapter 4 runs it after every learning iteration.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["value_iteration_q", "greedy_policy"]


@numba.njit(cache=True, nogil=True)
def _vi(T, R, gamma, steps, Q):  # pragma: no cover - numba
    A, S, _ = T.shape
    V = np.zeros(S)
    for _ in range(steps):
        for s in range(S):
            m = Q[s, 0]
            for a in range(1, A):
                if Q[s, a] > m:
                    m = Q[s, a]
            V[s] = m
        for a in range(A):
            for s in range(S):
                acc = 0.0
                for s2 in range(S):
                    acc += T[a, s, s2] * V[s2]
                Q[s, a] = R[s] + gamma * acc


def value_iteration_q(T: np.ndarray, R: np.ndarray, gamma: float, steps: int) -> np.ndarray:
    """Q after ``steps`` value-iteration updates from 0, shape (S, A).

    T  (A, S, S) transition probabilities; R (S,) reward of being in a state (utility units);
    gamma  discount factor in [0, 1].
    """
    T = np.ascontiguousarray(T, dtype=float)
    R = np.ascontiguousarray(R, dtype=float)
    if T.ndim != 3 or T.shape[1] != T.shape[2] or R.shape != (T.shape[1],):
        raise ValueError(f"value_iteration_q: T must be (A, S, S) and R (S,), got {T.shape} and {R.shape}")
    if steps < 0 or not 0.0 <= gamma <= 1.0:
        raise ValueError(f"value_iteration_q: need steps >= 0 and 0 <= gamma <= 1, got {steps}, {gamma}")
    Q = np.zeros((T.shape[1], T.shape[0]))
    _vi(T, R, float(gamma), int(steps), Q)
    return Q


def greedy_policy(Q: np.ndarray) -> np.ndarray:
    """argmax_a Q(s, a) per state, shape (S,) int64; -1 where the best actions tie (exactly)."""
    Q = np.asarray(Q, dtype=float)
    best = Q.argmax(axis=1)
    ties = (Q == Q.max(axis=1, keepdims=True)).sum(axis=1) > 1
    return np.where(ties, -1, best).astype(np.int64)
