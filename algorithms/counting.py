"""Estimation by counting: a POMDP from a labelled trace (thesis 5.2 step 5, and the oracle).

Once every step carries a state label the model is fully observable and maximum likelihood is
frequency counting: T[a, s, s2] from the transitions t -> t+1 inside episodes with act[t] = a,
E[s, o] from the observations, pi[s] from the labels of the episodes' first steps.
"""

from __future__ import annotations

import numpy as np

from statemerge.algorithms.pomdp import POMDP, episode_bounds, transitions

__all__ = ["estimate_by_counting", "count_arrays"]


def count_arrays(labels, obs, act, lengths, n_states: int, n_obs: int, n_actions: int):
    """Raw counts (T (A, S, S), E (S, O), pi (S,)) as float arrays."""
    labels = np.asarray(labels, dtype=np.int64)
    obs = np.asarray(obs, dtype=np.int64)
    act = np.asarray(act, dtype=np.int64)
    lengths = np.asarray(lengths, dtype=np.int64)
    n = labels.size
    if obs.shape != (n,) or act.shape != (n,) or int(lengths.sum()) != n:
        raise ValueError(f"labels, obs, act must have the same length N = sum(lengths); got {labels.shape}, "
                         f"{obs.shape}, {act.shape}, sum {int(lengths.sum())}")
    if n and (labels.min() < 0 or labels.max() >= n_states):
        raise ValueError(f"labels must lie in 0..{n_states - 1}")
    if n and (obs.min() < 0 or obs.max() >= n_obs):
        raise ValueError(f"observations must lie in 0..{n_obs - 1}")
    if n and act.max() >= n_actions:
        raise ValueError(f"actions must lie in -1..{n_actions - 1}")
    t = transitions(act, lengths)
    T = np.zeros((n_actions, n_states, n_states))
    np.add.at(T, (act[t], labels[t], labels[t + 1]), 1.0)
    E = np.zeros((n_states, n_obs))
    np.add.at(E, (labels, obs), 1.0)
    pi = np.bincount(labels[episode_bounds(lengths)[:-1]], minlength=n_states).astype(float)
    return T, E, pi


def estimate_by_counting(labels, obs, act, lengths, n_states: int, n_obs: int, n_actions: int,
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
