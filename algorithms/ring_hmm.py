"""Ring HMM of a robot circling a contour (thesis 6.5-6.7).

Once the period L is known, step t of the training trace is labelled with state ``t mod L``
(the states at times k, L+k, 2L+k, ... are merged). Transitions go around the ring:
deterministic advance (s -> s+1), or stochastic stay / advance / skip (s -> s, s+1, s+2), which
absorbs the non-integer period and the varying corner negotiation (6.6). Emissions are counted
(LEARNDISCRETEHMM, 6.5) or von Mises fits discretised over the compass bins (6.7).
The result is an HMM as a :class:`~statemerge.algorithms.pomdp.POMDP` with one action.
"""

from __future__ import annotations

import numpy as np

from statemerge.algorithms.pomdp import POMDP
from statemerge.algorithms.vonmises import vonmises_emissions

__all__ = ["COMPASS_LABELS", "count_emissions", "learn_ring_hmm", "ring_labels", "ring_transitions"]

COMPASS_LABELS = ["N", "NE", "E", "SE", "S", "SW", "W", "NW"]


def ring_labels(n_steps: int, period: int) -> np.ndarray:
    """State label of each training step: t mod L, shape (n_steps,)."""
    return np.arange(n_steps, dtype=np.int64) % period


def ring_transitions(period: int, mode: str = "stochastic", p_stay: float = 0.1, p_advance: float = 0.8,
                     p_skip: float = 0.1) -> np.ndarray:
    """Transition matrix (L, L) of the ring: 'deterministic' advance, or stay/advance/skip (renormalised)."""
    L = int(period)
    T = np.zeros((L, L))
    idx = np.arange(L)
    if mode == "deterministic":
        T[idx, (idx + 1) % L] = 1.0
        return T
    if mode != "stochastic":
        raise ValueError(f"transition mode must be 'deterministic' or 'stochastic', got {mode!r}")
    p = np.array([p_stay, p_advance, p_skip], dtype=float)
    if np.any(p < 0) or p.sum() <= 0:
        raise ValueError("stay/advance/skip probabilities must be >= 0 with a positive sum")
    p = p / p.sum()
    for off, pr in enumerate(p):
        np.add.at(T, (idx, (idx + off) % L), pr)  # add: for L <= 2 offsets coincide
    return T


def count_emissions(obs: np.ndarray, labels: np.ndarray, n_states: int, n_obs: int = 8) -> np.ndarray:
    """E (n_states, n_obs) by counting (Algorithm 3, lines 13-30); a state never seen is uniform."""
    C = np.zeros((n_states, n_obs))
    np.add.at(C, (np.asarray(labels), np.asarray(obs)), 1.0)
    tot = C.sum(axis=1, keepdims=True)
    return np.where(tot > 0, C / np.where(tot > 0, tot, 1.0), 1.0 / n_obs)


def learn_ring_hmm(obs: np.ndarray, period: int, *, transition: str = "stochastic", p_stay: float = 0.1,
                   p_advance: float = 0.8, p_skip: float = 0.1, emission: str = "discrete",
                   exact_bins: bool = False, n_obs: int = 8) -> tuple[POMDP, dict]:
    """The ring HMM of a compass trace ``obs`` (N,) with period L.

    Returns (model, info): info holds the training labels, and for von Mises emissions ``mu`` (L,)
    radians and ``kappa``. pi is uniform (the robot starts lost).
    """
    obs = np.asarray(obs, dtype=np.int64)
    labels = ring_labels(len(obs), period)
    info: dict = {"labels": labels}
    if emission == "discrete":
        E = count_emissions(obs, labels, period, n_obs)
    elif emission == "vonmises":
        E, mu, kappa = vonmises_emissions(obs, labels, period, n_obs, exact=exact_bins)
        info.update(mu=mu, kappa=kappa)
    else:
        raise ValueError(f"emission must be 'discrete' or 'vonmises', got {emission!r}")
    T = ring_transitions(period, transition, p_stay, p_advance, p_skip)
    model = POMDP(T=T[None], E=E, pi=np.full(period, 1.0 / period), action_labels=["follow"],
                  obs_labels=COMPASS_LABELS[:n_obs] if n_obs == 8 else [str(i) for i in range(n_obs)])
    return model, info
