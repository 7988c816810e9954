"""Estimation by counting: a POMDP from a labelled trace (thesis 5.2 step 5, and the oracle).

Once every step carries a state label the model is fully observable and maximum likelihood is
frequency counting: T[a, s, s2] from the transitions t -> t+1 inside episodes with act[t] = a,
E[s, o] from the observations, pi[s] from the labels of the episodes' first steps.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Self

import numpy as np
from numpy.typing import ArrayLike

from statemerge.algorithms._validation import Interval
from statemerge.algorithms.base import Estimator
from statemerge.algorithms.pomdp import POMDP
from statemerge.algorithms.trace import Trace, TraceError, as_trace

__all__ = ["Counting", "estimate_by_counting", "count_arrays"]


def count_arrays(labels: ArrayLike, obs: ArrayLike, act: ArrayLike, lengths: ArrayLike, n_states: int, n_obs: int,
                 n_actions: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Raw counts (T (A, S, S), E (S, O), pi (S,)) as float arrays; the trace is checked by :class:`Trace`."""
    tr = Trace(obs, act, lengths, n_obs=n_obs, n_actions=n_actions)
    labels = np.asarray(labels, dtype=np.int64)
    if labels.shape != (tr.n_steps,):
        raise ValueError(f"labels must have shape ({tr.n_steps},) like the trace, got {labels.shape}")
    if labels.min() < 0 or labels.max() >= n_states:
        raise ValueError(f"labels must lie in 0..{n_states - 1}")
    t = tr.transitions()
    T = np.zeros((n_actions, n_states, n_states))
    np.add.at(T, (tr.act[t], labels[t], labels[t + 1]), 1.0)
    E = np.zeros((n_states, n_obs))
    np.add.at(E, (labels, tr.obs), 1.0)
    pi = np.bincount(labels[tr.starts], minlength=n_states).astype(float)
    return T, E, pi


def estimate_by_counting(labels: ArrayLike, obs: ArrayLike, act: ArrayLike, lengths: ArrayLike, n_states: int,
                         n_obs: int, n_actions: int,
                         smoothing: float = 0.0) -> POMDP:
    """Frequency estimate of T per action, E and pi from state labels (N,).

    smoothing = 0: a never-experienced (s, a) row of T stays empty (experienced False), as in the
    thesis.  smoothing > 0: that pseudo-count is added to every entry of T, E and pi, so all rows
    are full and marked experienced.  A state that never occurs gets a uniform emission row (and,
    without smoothing, empty transition rows), so the model always passes ``POMDP.check``.
    """
    if smoothing < 0:
        raise ValueError(f"smoothing must be >= 0, got {smoothing}")
    T, E, pi = count_arrays(labels, obs, act, lengths, n_states, n_obs, n_actions)
    T += smoothing
    E += smoothing
    pi += smoothing
    rows = T.sum(axis=2, keepdims=True)
    experienced = rows[..., 0] > 0
    T = np.divide(T, rows, out=np.zeros_like(T), where=rows > 0)
    erows = E.sum(axis=1, keepdims=True)
    E = np.where(erows > 0, E / np.where(erows > 0, erows, 1.0), 1.0 / max(n_obs, 1))
    pi = pi / pi.sum() if pi.sum() > 0 else np.full(n_states, 1.0 / n_states)
    return POMDP(T=T, E=E, pi=pi, experienced=experienced)


class Counting(Estimator):
    """Maximum-likelihood counting from given state labels (thesis 5.2 step 5; the oracle on true states).

    Parameters
    ----------
    n_states : int or None
        Number of states; None: the largest label + 1.
    smoothing : float
        Pseudo-count added to every T/E/pi entry (0: unseen (s, a) rows stay empty).

    ``fit(trace, labels)`` with ``labels`` (N,) int states; sets ``model_`` and ``labels_``.
    """

    _parameter_constraints = {
        "n_states": [Interval(int, 1, None), None],
        "smoothing": [Interval(float, 0.0, None)],
    }

    def __init__(self, n_states: int | None = None, *, smoothing: float = 0.0) -> None:
        self.n_states = n_states
        self.smoothing = smoothing

    def fit(self, trace: Trace | Sequence[Any], labels: Any) -> Self:
        self._check_params()
        tr = as_trace(trace)
        lab = np.asarray(labels, dtype=np.int64)
        if lab.shape != (tr.n_steps,):
            raise TraceError(f"Counting: labels must have shape ({tr.n_steps},) like the trace, got {lab.shape}")
        if lab.min() < 0:
            raise TraceError(f"Counting: negative state label {int(lab.min())}")
        k = max(self.n_states or 0, int(lab.max()) + 1)
        self.labels_ = lab
        self.model_ = estimate_by_counting(lab, tr.obs, tr.act, tr.lengths, k, tr.n_obs, tr.n_actions,
                                           smoothing=self.smoothing)
        self.model_.obs_labels = list(tr.obs_labels)
        self.model_.action_labels = list(tr.action_labels)
        return self
