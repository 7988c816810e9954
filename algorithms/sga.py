"""Steepest gradient ascent in log-likelihood (thesis 4.1, Russell et al. 1994), on the simplex.

The thesis's rule for a transition entry is ``w <- w + eta * sum_t xi_t / w``; ``sum_t xi_t / w``
is exactly ``d log L / d w``, which the forward-backward of :mod:`baum_welch` returns as ``G``
(computed without dividing by w, so zero entries are fine).  Following 4.1 ("the estimates for
the same probability in all time slices are averaged") the gradient is divided by the number of
cases that contribute to it (transitions, steps or episodes) when ``average=True``.  After each
step every row is projected back onto the probability simplex (Euclidean projection).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from statemerge.algorithms._validation import Interval
from statemerge.algorithms.baum_welch import (
    BaumWelch,
    DiscreteEmission,
    Emission,
    _experienced,
    _to_pomdp,
    default_emission,
    forward_backward,
    prepare,
    random_model,
)
from statemerge.algorithms.pomdp import POMDP
from statemerge.algorithms.trace import Trace

__all__ = ["SGA", "SGAResult", "project_simplex", "sga"]


def project_simplex(V: np.ndarray) -> np.ndarray:
    """Euclidean projection of every row (last axis) onto {x >= 0, sum x = 1} (Duchi et al. 2008)."""
    V = np.asarray(V, dtype=float)
    shape = V.shape
    X = V.reshape(-1, shape[-1])
    n = X.shape[1]
    U = -np.sort(-X, axis=1)
    css = np.cumsum(U, axis=1) - 1.0
    ind = np.arange(1, n + 1)
    cond = U - css / ind > 0
    rho = n - 1 - np.argmax(cond[:, ::-1], axis=1)  # last index where cond holds
    theta = css[np.arange(X.shape[0]), rho] / (rho + 1)
    return np.maximum(X - theta[:, None], 0.0).reshape(shape)


@dataclass
class SGAResult:
    """model: the POMDP; history: log L (nats) of the parameters after 0, 1, ... steps;
    histories: one per restart; best: index of the best restart."""

    model: POMDP
    emission: Emission
    history: np.ndarray
    histories: list[np.ndarray] = field(default_factory=list)
    best: int = 0


def sga(obs: np.ndarray, act: np.ndarray | None, lengths: np.ndarray | None, k: int, *,
        eta: float = 0.1, n_actions: int | None = None, n_obs: int | None = None,
        n_restarts: int = 1, tol: float = 1e-6, max_iter: int = 100, seed: int = 0,
        init: POMDP | None = None, emission: DiscreteEmission | None = None,
        fit_transitions: bool = True, fit_emissions: bool = True, fit_pi: bool = True,
        average: bool = True, min_count: float = 1e-8) -> SGAResult:
    """Fit a POMDP with k states by projected gradient ascent; arguments as :func:`baum_welch`.

    eta      the learning rate of 4.1
    tol      stop when |change of log L| < tol nats
    A step after which the trace has probability 0 (the projection zeroed a needed entry) is
    undone and ends that restart.
    """
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    data = prepare(obs, act, lengths, n_actions)
    A = data.n_actions
    rng = np.random.default_rng(seed)
    if emission is None:
        emission = default_emission(k, data, init, n_obs)
    n_tr = max(1, sum(idx.size for idx in data.by_action))
    n_steps = max(1, data.n_steps)
    n_ep = max(1, data.starts.size)
    best = None
    histories: list[np.ndarray] = []
    for r in range(max(1, n_restarts)):
        T, pi, em = random_model(rng, k, A, emission, data.obs)
        if r == 0 and init is not None:
            T = np.array(init.T, dtype=float)
            T[T.sum(axis=2) == 0] = 1.0 / k
            pi = np.array(init.pi, dtype=float)
            em = emission
        elif not fit_emissions:
            em = emission
        if not fit_pi and init is not None:
            pi = np.array(init.pi, dtype=float)
        hist: list[float] = []
        prev = None
        for it in range(max_iter + 1):
            st = forward_backward(T, pi, em.likelihood(data.obs), data, need_G=fit_transitions)
            if not np.isfinite(st.loglik) and prev is not None:
                # The projection zeroed a probability the data needs (log L = -inf): undo that
                # step and stop, rather than return a model that cannot explain its own trace.
                T, pi, em, st = prev
                break
            hist.append(st.loglik)
            if it == max_iter or (len(hist) > 1 and abs(hist[-1] - hist[-2]) < tol):
                break
            if not np.isfinite(st.loglik):
                break
            prev = (T, pi, em, st)
            if fit_transitions:
                T = project_simplex(T + eta * st.G / (n_tr if average else 1.0))
            if fit_emissions:
                g = em.gradient(st.gamma, data.obs)
                em = DiscreteEmission(project_simplex(em.E + eta * g / (n_steps if average else 1.0)))
            if fit_pi:
                gp = np.divide(st.start, pi, out=np.zeros_like(pi), where=pi > 0)
                pi = project_simplex(pi + eta * gp / (n_ep if average else 1.0))
        h = np.array(hist)
        histories.append(h)
        if best is None or h[-1] > best[0]:
            best = (h[-1], r, T, pi, em, st.gamma)
    _, r, T, pi, em, gamma = best
    exp = _experienced(T, gamma, data, min_count)
    return SGAResult(model=_to_pomdp(T, pi, em, exp), emission=em, history=histories[r],
                     histories=histories, best=r)


class SGA(BaumWelch):
    """Steepest gradient ascent in log-likelihood (thesis 4.1), projected onto the simplex, as an estimator.

    Parameters
    ----------
    n_states : int
        Number of hidden states K.
    n_restarts : int
        Random initialisations (seeded by ``seed``); the best final likelihood wins.
    tol : float
        Stop when an iteration changes log L by less than this many nats.
    max_iter : int
        Iterations per restart.
    seed : int
        Seed of the random initialisations.
    eta : float
        The learning rate of 4.1 (the gradient is averaged over the cases that contribute to it).

    Results as :class:`~statemerge.algorithms.baum_welch.BaumWelch` (``converged_`` is always False).
    """

    _parameter_constraints = {**BaumWelch._parameter_constraints, "eta": [Interval(float, 0.0, None, "neither")]}

    def __init__(self, n_states: int = 4, *, n_restarts: int = 5, tol: float = 1e-4, max_iter: int = 200,
                 seed: int = 0, eta: float = 0.1) -> None:
        super().__init__(n_states, n_restarts=n_restarts, tol=tol, max_iter=max_iter, seed=seed)
        self.eta = eta

    def _run(self, trace: Trace) -> SGAResult:  # type: ignore[override]
        return sga(trace.obs, trace.act, trace.lengths, self.n_states, eta=self.eta, n_actions=trace.n_actions,
                   n_obs=trace.n_obs, n_restarts=self.n_restarts, tol=self.tol, max_iter=self.max_iter,
                   seed=self.seed)
