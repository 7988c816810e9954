"""Ring HMM of a robot circling a contour (thesis 6.5-6.7).

Once the period L is known, step t of the training trace is labelled with state ``t mod L``
(the states at times k, L+k, 2L+k, ... are merged). Transitions go around the ring:
deterministic advance (s -> s+1), or stochastic stay / advance / skip (s -> s, s+1, s+2), which
absorbs the non-integer period and the varying corner negotiation (6.6). Emissions are counted
(LEARNDISCRETEHMM, 6.5) or von Mises fits discretised over the compass bins (6.7).
The result is an HMM as a :class:`~statemerge.algorithms.pomdp.POMDP` with one action.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from statemerge.algorithms._validation import Interval, Options
from statemerge.algorithms.base import Learner
from statemerge.algorithms.pomdp import POMDP
from statemerge.algorithms.trace import Trace, TraceError
from statemerge.algorithms.vonmises import vonmises_emissions

__all__ = ["RingHMM", "COMPASS_LABELS", "count_emissions", "learn_ring_hmm", "ring_labels", "ring_transitions"]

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


class RingHMM(Learner):
    """The ring HMM of a robot circling a contour with period ``period`` (thesis 6.5-6.7) as an estimator.

    Parameters
    ----------
    period : int
        The period L in control steps (from :func:`~statemerge.algorithms.period.period_search`).
    transition : str
        "stochastic" (stay / advance / skip) or "deterministic" (advance).
    p_stay : float
        Prior probability of staying in a state (stochastic ring; renormalised with the other two).
    p_advance : float
        Prior probability of advancing by one state.
    p_skip : float
        Prior probability of skipping one state.
    emission : str
        "discrete" (counted, Algorithm 3) or "vonmises" (thesis 6.7).
    exact_bins : bool
        Von Mises: integrate the density over each compass bin instead of taking bin centres.
    n_obs : int
        Number of compass sectors.

    ``fit(trace)`` takes a one-action compass trace (symbols 0..n_obs-1 in bearing order). After ``fit``:
    ``model_`` (one action, "follow"), ``labels_`` (N,) = t mod L, and for von Mises ``mu_`` (L,) radians
    and ``kappa_``.
    """

    _n_states_param = "period"
    _parameter_constraints = {
        "period": [Interval(int, 1, None)],
        "transition": [Options(("stochastic", "deterministic"))],
        "p_stay": [Interval(float, 0.0, 1.0, "both")],
        "p_advance": [Interval(float, 0.0, 1.0, "both")],
        "p_skip": [Interval(float, 0.0, 1.0, "both")],
        "emission": [Options(("discrete", "vonmises"))],
        "exact_bins": [bool],
        "n_obs": [Interval(int, 1, None)],
    }

    def __init__(self, period: int = 1, *, transition: str = "stochastic", p_stay: float = 0.1,
                 p_advance: float = 0.8, p_skip: float = 0.1, emission: str = "discrete", exact_bins: bool = False,
                 n_obs: int = 8) -> None:
        self.period = period
        self.transition = transition
        self.p_stay = p_stay
        self.p_advance = p_advance
        self.p_skip = p_skip
        self.emission = emission
        self.exact_bins = exact_bins
        self.n_obs = n_obs

    @classmethod
    def _check_fixture(cls) -> tuple[dict[str, Any], Trace]:
        """For the shared learner contract: a noisy one-action compass trace of period 12."""
        rng = np.random.default_rng(0)
        clean = np.repeat(np.arange(8), [2, 1, 2, 1, 2, 1, 2, 1])
        obs = np.where(rng.random(120) < 0.1, rng.integers(0, 8, 120), np.tile(clean, 10))
        return {"period": 12}, Trace(obs, np.r_[np.zeros(119, int), -1], [120], n_obs=8,
                                     obs_labels=COMPASS_LABELS, action_labels=["follow"])

    def _fit(self, trace: Trace) -> None:
        if not trace.is_discrete or trace.obs.max() >= self.n_obs:
            raise TraceError(f"RingHMM: observations must be compass symbols 0..{self.n_obs - 1}")
        model, info = learn_ring_hmm(trace.obs, self.period, transition=self.transition, p_stay=self.p_stay,
                                     p_advance=self.p_advance, p_skip=self.p_skip, emission=self.emission,
                                     exact_bins=self.exact_bins, n_obs=self.n_obs)
        self.model_ = model
        self.labels_ = info["labels"]
        if "mu" in info:
            self.mu_ = info["mu"]
            self.kappa_ = info["kappa"]
