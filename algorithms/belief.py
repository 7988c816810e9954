"""Belief updating (thesis section 3.2) with a reset after an impossible observation.

Prediction: ``b_hat(s') = sum_s T[a, s, s'] b(s)``; estimation: ``b(s') = alpha E[s', o] b_hat(s')``.
An observation is *impossible* when the estimation leaves no mass (the model gives the percept zero
probability under the prediction, the percept is unknown to the model (``obs = -1``), or every believed
state's row for ``a`` is unexperienced). Then the belief is reset: it restarts from uniform and is updated
with the current percept, exactly like the initial belief (uniform over the model's states, updated with the
first percept). If even that leaves no mass (no state emits the percept) it stays uniform.
"""

from __future__ import annotations

import numpy as np

from statemerge.algorithms.pomdp import POMDP

__all__ = ["initial", "update", "filter_beliefs"]


def initial(obs: int, model: POMDP) -> tuple[np.ndarray, bool]:
    """Uniform belief over the model's states updated with the first observation index ``obs``.

    Returns (belief (S,), was_reset); was_reset is True when no state can emit ``obs`` (belief uniform).
    """
    S = model.n_states
    if 0 <= obs < model.n_obs:
        b = model.E[:, obs].astype(float, copy=True)
        z = b.sum()
        if z > 0:
            return b / z, False
    return np.full(S, 1.0 / S), True


def update(belief: np.ndarray, action: int, obs: int, model: POMDP) -> tuple[np.ndarray, bool]:
    """One prediction-estimation step. belief (S,), action index (-1: no prediction step), obs index
    (-1: a percept the model never saw). Returns (new belief (S,), was_reset)."""
    pred = belief if action < 0 else belief @ model.T[action]
    if 0 <= obs < model.n_obs:
        post = pred * model.E[:, obs]
        z = post.sum()
        if z > 0:
            return post / z, False
    b, _ = initial(obs, model)
    return b, True


def filter_beliefs(model: POMDP, obs: np.ndarray, act: np.ndarray,
                   lengths: np.ndarray) -> tuple[np.ndarray, int]:
    """Beliefs after every step of a trace (obs/act/lengths convention of algorithms/pomdp.py).

    Each episode starts from ``initial``; returns (beliefs (N, S), number of resets, not counting a start
    whose percept no state emits).
    """
    obs = np.asarray(obs, dtype=np.int64)
    act = np.asarray(act, dtype=np.int64)
    out = np.empty((len(obs), model.n_states))
    resets = 0
    t = 0
    for L in np.asarray(lengths, dtype=np.int64):
        b, _ = initial(int(obs[t]), model)
        out[t] = b
        for k in range(t + 1, t + int(L)):
            b, r = update(b, int(act[k - 1]), int(obs[k]), model)
            resets += r
            out[k] = b
        t += int(L)
    return out, resets
