"""Baum-Welch (EM) for action-conditioned POMDPs (thesis 4.2), plus likelihood and Viterbi.

Model: ``T[a, s, s2] = P(s2 | s, a)`` (A, K, K), emissions behind the :class:`Emission`
interface (discrete ``E[s, o]`` now; a Gaussian family can implement the same four methods),
``pi`` (K,).  Traces follow ``algorithms/pomdp.py``: flat ``obs`` (N,), ``act`` (N,) with -1
only on an episode's final step, ``lengths`` (E,).  The transition t -> t+1 uses ``act[t]``.

Forward-backward is the scaled (Rabiner) form: ``alpha_hat[t] = P(s_t | o_<=t)``,
``c[t] = P(o_t | o_<t)``, ``log L = sum log c``.  The time recursions run in numba (they are
inherently sequential, and a per-step numpy loop costs ~5 us/step in interpreter overhead);
the backward pass also accumulates ``G[a] = sum_{t: act[t]=a} outer(alpha_hat[t], W[t+1])``
with ``W[t] = B[t] * beta_hat[t] / c[t]``, so that ``xi_sum[a] = T[a] * G[a]`` and
``G[a] = d log L / d T[a]`` (which SGA reuses).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numba
import numpy as np

from statemerge.algorithms._validation import Interval
from statemerge.algorithms.base import Learner
from statemerge.algorithms.pomdp import POMDP, episode_bounds
from statemerge.algorithms.trace import Trace

__all__ = [
    "BaumWelch",
    "Emission",
    "DiscreteEmission",
    "MissingActionError",
    "TraceData",
    "FBStats",
    "BWResult",
    "prepare",
    "forward_backward",
    "baum_welch",
    "log_likelihood",
    "viterbi",
    "random_model",
]

# --------------------------------------------------------------------------------------------
# Emission families
# --------------------------------------------------------------------------------------------
class Emission(Protocol):
    """An emission family P(o | s) for K states; ``obs`` is whatever the family consumes."""

    @property
    def n_states(self) -> int: ...

    def likelihood(self, obs: np.ndarray) -> np.ndarray:
        """P(o_t | s), shape (N, K), a fresh writable C-contiguous float64 array."""
        ...

    def reestimate(self, gamma: np.ndarray, obs: np.ndarray) -> Emission:
        """The M-step: a new emission from posteriors ``gamma`` (N, K)."""
        ...

    def random(self, rng: np.random.Generator, k: int, obs: np.ndarray) -> Emission:
        """A random initial emission with k states (used by restarts)."""
        ...


@dataclass
class DiscreteEmission:
    """Categorical emissions ``E[s, o]``, shape (K, O); ``obs`` is (N,) int in 0..O-1."""

    E: np.ndarray

    @property
    def n_states(self) -> int:
        return int(self.E.shape[0])

    @property
    def n_obs(self) -> int:
        return int(self.E.shape[1])

    def likelihood(self, obs: np.ndarray) -> np.ndarray:
        # E.T is (O, K); fancy indexing yields a fresh (N, K) C-contiguous copy.
        return np.ascontiguousarray(self.E.T)[obs]

    def counts(self, gamma: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Expected emission counts, shape (K, O)."""
        out = np.zeros((self.n_obs, self.n_states))
        _accumulate_rows(obs, gamma, out)
        return out.T

    def reestimate(self, gamma: np.ndarray, obs: np.ndarray) -> DiscreteEmission:
        cnt = self.counts(gamma, obs)
        tot = cnt.sum(axis=1, keepdims=True)
        # A state with no posterior mass keeps its old row (it cannot affect the likelihood).
        E = np.where(tot > 0, cnt / np.where(tot > 0, tot, 1.0), self.E)
        return DiscreteEmission(E)

    def gradient(self, gamma: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """d log L / d E[s, o] = sum_{t: o_t = o} gamma_t(s) / E[s, o] (0 where E = 0), (K, O)."""
        cnt = self.counts(gamma, obs)
        return np.divide(cnt, self.E, out=np.zeros_like(cnt), where=self.E > 0)

    def random(self, rng: np.random.Generator, k: int, obs: np.ndarray) -> DiscreteEmission:
        n_obs = max(self.n_obs, int(np.max(obs)) + 1 if len(obs) else 1)
        E = rng.random((k, n_obs)) + 1e-3
        return DiscreteEmission(E / E.sum(axis=1, keepdims=True))


@numba.njit(cache=True, nogil=True)
def _accumulate_rows(idx, vals, out):  # pragma: no cover - numba
    """out[idx[t], :] += vals[t, :]."""
    for t in range(idx.shape[0]):
        r = idx[t]
        for k in range(vals.shape[1]):
            out[r, k] += vals[t, k]


# --------------------------------------------------------------------------------------------
# Trace preparation
# --------------------------------------------------------------------------------------------
class MissingActionError(ValueError):
    """A step inside an episode has no action (``t`` is its flat index)."""

    def __init__(self, t: int, msg: str) -> None:
        super().__init__(msg)
        self.t = t


@dataclass
class TraceData:
    """A validated trace: episode starts/lengths and transition indices grouped by action."""

    obs: np.ndarray
    act: np.ndarray  # (N,) int64
    starts: np.ndarray  # (E,) int64
    lengths: np.ndarray  # (E,) int64
    n_actions: int
    by_action: list[np.ndarray]  # t indices with act[t] = a and t -> t+1 inside an episode

    @property
    def n_steps(self) -> int:
        return int(self.lengths.sum())


def prepare(obs: np.ndarray, act: np.ndarray | None, lengths: np.ndarray | None,
            n_actions: int | None = None) -> TraceData:
    """Validate a trace and group its transitions by action.

    ``act=None`` means an HMM (one action everywhere).  An action of -1 is allowed only on an
    episode's last step; a missing action inside an episode raises ValueError (the transition
    model would be undefined there).
    """
    obs = np.asarray(obs)
    N = int(obs.shape[0])
    lengths = np.array([N] if lengths is None else lengths, dtype=np.int64)
    if lengths.sum() != N or np.any(lengths < 1):
        raise ValueError(f"lengths must be positive and sum to len(obs)={N}, got sum {lengths.sum()}")
    act = np.zeros(N, dtype=np.int64) if act is None else np.asarray(act, dtype=np.int64)
    if act.shape != (N,):
        raise ValueError(f"act must have shape ({N},), got {act.shape}")
    bounds = episode_bounds(lengths)
    inside = np.ones(N, dtype=bool)
    inside[bounds[1:] - 1] = False
    if np.any(act[inside] < 0):
        t = int(np.flatnonzero(inside & (act < 0))[0])
        raise MissingActionError(t, f"act[{t}] = {act[t]} inside an episode; -1 is allowed only on an "
                                 "episode's last step")
    A = int(n_actions) if n_actions is not None else (int(act.max()) + 1 if N and act.max() >= 0 else 1)
    if N and act.max() >= A:
        raise ValueError(f"action index {int(act.max())} >= n_actions={A}")
    tr = np.flatnonzero(inside)
    order = np.argsort(act[tr], kind="stable")
    tr_sorted = tr[order]
    cuts = np.searchsorted(act[tr_sorted], np.arange(A + 1))
    by_action = [tr_sorted[cuts[a]:cuts[a + 1]] for a in range(A)]
    return TraceData(obs=obs, act=act, starts=bounds[:-1].copy(), lengths=lengths, n_actions=A,
                     by_action=by_action)


# --------------------------------------------------------------------------------------------
# Scaled forward-backward kernels
# --------------------------------------------------------------------------------------------
@numba.njit(cache=True, nogil=True)
def _forward(pi, T, B, act, starts, lengths, alpha, c):  # pragma: no cover - numba
    """Fill alpha (N, K) with filtered posteriors and c (N,) with P(o_t | o_<t); return log L.

    Returns -inf (and zero rows) once an observation has probability 0.
    """
    K = pi.shape[0]
    ll = 0.0
    tmp = np.empty(K)
    for e in range(starts.shape[0]):
        s0 = starts[e]
        n = lengths[e]
        tot = 0.0
        for j in range(K):
            v = pi[j] * B[s0, j]
            alpha[s0, j] = v
            tot += v
        for t in range(s0, s0 + n):
            if t > s0:
                a = act[t - 1]
                for j in range(K):
                    tmp[j] = 0.0
                for i in range(K):
                    ai = alpha[t - 1, i]
                    if ai != 0.0:
                        for j in range(K):
                            tmp[j] += ai * T[a, i, j]
                tot = 0.0
                for j in range(K):
                    v = tmp[j] * B[t, j]
                    alpha[t, j] = v
                    tot += v
            c[t] = tot
            if tot <= 0.0:
                # Impossible observation: the whole trace has likelihood 0.
                for tt in range(t, alpha.shape[0]):
                    c[tt] = 0.0
                    for j in range(K):
                        alpha[tt, j] = 0.0
                return -np.inf
            inv = 1.0 / tot
            for j in range(K):
                alpha[t, j] *= inv
            ll += math.log(tot)
    return ll


# Reassociation lets LLVM vectorise the dot-product reduction; no inf/nan assumptions are made.
_FAST = {"reassoc", "contract", "nsz", "arcp"}


@numba.njit(cache=True, nogil=True, fastmath=_FAST)
def _backward(T, B, act, starts, lengths, c, alpha, beta, G, need_G):  # pragma: no cover - numba
    """Fill beta (N, K) with beta_hat and, if need_G, add to G[a] the sum over transitions
    t -> t+1 with act[t] = a of outer(alpha_hat[t], W[t+1]), W[t] = B[t] beta_hat[t] / c[t].

    B is overwritten by W on every non-first step of an episode.  The G update shares the
    loop over (i, j) with the beta recursion, so it costs one extra FMA per entry and no
    (N, K) temporaries; it is also deterministic, unlike a multi-threaded BLAS reduction.
    """
    K = T.shape[1]
    for e in range(starts.shape[0]):
        s0 = starts[e]
        last = s0 + lengths[e] - 1
        for j in range(K):
            beta[last, j] = 1.0
        for t in range(last - 1, s0 - 1, -1):
            inv = 1.0 / c[t + 1]
            w = B[t + 1]
            for j in range(K):
                w[j] = w[j] * beta[t + 1, j] * inv
            a = act[t]
            for i in range(K):
                Ti = T[a, i]
                acc = 0.0
                for j in range(K):
                    acc += Ti[j] * w[j]
                beta[t, i] = acc
                if need_G:
                    ai = alpha[t, i]
                    Gi = G[a, i]
                    for j in range(K):
                        Gi[j] += ai * w[j]


@dataclass
class FBStats:
    """Sufficient statistics of one forward-backward pass.

    loglik  log P(obs | model) (nats)
    gamma   (N, K) posterior state probabilities P(s_t | all obs)
    G       (A, K, K) d log L / d T[a, i, j];  expected transition counts are ``T * G``
    start   (K,) sum of gamma over episode starts
    """

    loglik: float
    gamma: np.ndarray
    G: np.ndarray
    start: np.ndarray


def forward_backward(T: np.ndarray, pi: np.ndarray, B: np.ndarray, data: TraceData,
                     need_G: bool = True) -> FBStats:
    """One scaled forward-backward pass. ``B`` (N, K) is P(o_t | s) and is overwritten."""
    N, K = B.shape
    T = np.ascontiguousarray(T, dtype=float)
    alpha = np.empty((N, K))
    c = np.empty(N)
    ll = _forward(np.ascontiguousarray(pi, dtype=float), T, B, data.act, data.starts, data.lengths,
                  alpha, c)
    if not np.isfinite(ll):
        return FBStats(loglik=-np.inf, gamma=np.zeros((N, K)), G=np.zeros_like(T), start=np.zeros(K))
    beta = np.empty((N, K))
    G = np.zeros_like(T)
    _backward(T, B, data.act, data.starts, data.lengths, c, alpha, beta, G, need_G)
    beta *= alpha  # gamma, in place: saves an (N, K) buffer
    start = beta[data.starts].sum(axis=0)
    return FBStats(loglik=float(ll), gamma=beta, G=G, start=start)


# --------------------------------------------------------------------------------------------
# The learner
# --------------------------------------------------------------------------------------------
@dataclass
class BWResult:
    """Output of :func:`baum_welch`.

    model       the best restart's POMDP (discrete emissions copied into ``model.E``)
    emission    the best restart's emission object
    history     log-likelihood (nats) before each M-step of the best restart; history[i] is the
                likelihood of the parameters after i updates
    histories   one history per restart
    best        index of the best restart
    converged   whether the best restart met ``tol`` before ``max_iter``
    """

    model: POMDP
    emission: Emission
    history: np.ndarray
    histories: list[np.ndarray] = field(default_factory=list)
    best: int = 0
    converged: bool = False


def random_model(rng: np.random.Generator, k: int, n_actions: int, emission: Emission,
                 obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, Emission]:
    """Random (T, pi, emission): rows drawn uniformly on [1e-3, 1 + 1e-3) and normalised."""
    T = rng.random((n_actions, k, k)) + 1e-3
    T /= T.sum(axis=2, keepdims=True)
    pi = np.full(k, 1.0 / k)
    return T, pi, emission.random(rng, k, obs)


def _experienced(T: np.ndarray, gamma: np.ndarray, data: TraceData, min_count: float) -> np.ndarray:
    """Expected number of times each (a, s) was taken, thresholded: (A, K) bool."""
    A, K = T.shape[0], T.shape[1]
    cnt = np.zeros((A, K))
    for a, idx in enumerate(data.by_action):
        if idx.size:
            cnt[a] = gamma[idx].sum(axis=0)
    return cnt > min_count


def _to_pomdp(T: np.ndarray, pi: np.ndarray, emission: Emission, exp: np.ndarray) -> POMDP:
    T = np.where(exp[:, :, None], T, 0.0)
    E = emission.E if isinstance(emission, DiscreteEmission) else np.zeros((T.shape[1], 0))
    return POMDP(T=T, E=E.copy(), pi=pi.copy(), experienced=exp)


def _em_step(T, pi, emission, data, fit_transitions, fit_emissions, fit_pi):
    B = emission.likelihood(data.obs)
    st = forward_backward(T, pi, B, data, need_G=fit_transitions)
    if not np.isfinite(st.loglik):
        raise FloatingPointError("the trace has probability 0 under the current parameters")
    if fit_transitions:
        xi = T * st.G
        tot = xi.sum(axis=2, keepdims=True)
        # Rows with no expected visits keep their old values (they do not affect the likelihood).
        T = np.where(tot > 0, xi / np.where(tot > 0, tot, 1.0), T)
    if fit_emissions:
        emission = emission.reestimate(st.gamma, data.obs)
    if fit_pi:
        pi = st.start / st.start.sum()
    return T, pi, emission, st



def default_emission(k: int, data: TraceData, init: POMDP | None, n_obs: int | None) -> Emission:
    """The emission family to start from: ``init``'s table, else uniform over the symbols seen."""
    if init is not None:
        return DiscreteEmission(np.asarray(init.E, dtype=float))
    n_o = int(n_obs) if n_obs is not None else int(np.max(data.obs)) + 1
    return DiscreteEmission(np.full((k, n_o), 1.0 / n_o))


def baum_welch(obs: np.ndarray, act: np.ndarray | None, lengths: np.ndarray | None, k: int, *,
               n_actions: int | None = None, n_obs: int | None = None, n_restarts: int = 1,
               tol: float = 1e-4, max_iter: int = 100, seed: int = 0,
               init: POMDP | None = None, emission: Emission | None = None,
               fit_transitions: bool = True, fit_emissions: bool = True, fit_pi: bool = True,
               min_count: float = 1e-8) -> BWResult:
    """Fit an action-conditioned POMDP with k states by EM.

    obs, act, lengths  the trace (see module docstring); ``act=None`` fits an HMM
    n_restarts         random initialisations (seeded by ``seed``); the best final likelihood wins.
                       With ``init`` given, restart 0 starts from it and later ones are random.
    tol                stop when an iteration improves log L by less than ``tol`` nats
    emission           the emission family / initial emission (default: discrete, random)
    fit_*              which parameter groups are re-estimated (Chapter 4 fixes the emissions)
    min_count          (a, s) rows whose expected count is <= this are returned empty/unexperienced
    """
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    data = prepare(obs, act, lengths, n_actions)
    A = data.n_actions
    rng = np.random.default_rng(seed)
    if emission is None:
        emission = default_emission(k, data, init, n_obs)
    best: tuple | None = None
    histories: list[np.ndarray] = []
    for r in range(max(1, n_restarts)):
        T, pi, em = random_model(rng, k, A, emission, data.obs)
        if r == 0 and init is not None:
            T = np.array(init.T, dtype=float)
            empty = T.sum(axis=2) == 0
            T[empty] = 1.0 / k  # an empty row would stay empty under EM; start it uniform
            pi = np.array(init.pi, dtype=float)
            em = emission
        elif not fit_emissions:
            em = emission  # fixed emissions are given, not drawn
        if not fit_pi and init is not None:
            pi = np.array(init.pi, dtype=float)
        hist: list[float] = []
        converged = False
        st = None
        for _ in range(max_iter):
            T, pi, em, st = _em_step(T, pi, em, data, fit_transitions, fit_emissions, fit_pi)
            hist.append(st.loglik)
            if len(hist) > 1 and hist[-1] - hist[-2] < tol:
                converged = True
                break
        # Likelihood of the final parameters (one more E-step), so the history ends at the
        # returned model.
        st = forward_backward(T, pi, em.likelihood(data.obs), data, need_G=False)
        hist.append(st.loglik)
        h = np.array(hist)
        histories.append(h)
        if best is None or h[-1] > best[0]:
            best = (h[-1], r, T, pi, em, st.gamma, converged)
    _, r, T, pi, em, gamma, converged = best
    exp = _experienced(T, gamma, data, min_count)
    return BWResult(model=_to_pomdp(T, pi, em, exp), emission=em, history=histories[r],
                    histories=histories, best=r, converged=converged)


# --------------------------------------------------------------------------------------------
# Evaluation: likelihood and Viterbi
# --------------------------------------------------------------------------------------------
def _model_arrays(model: POMDP, emission: Emission | None):
    em = emission if emission is not None else DiscreteEmission(np.asarray(model.E, dtype=float))
    return np.ascontiguousarray(model.T, dtype=float), np.asarray(model.pi, dtype=float), em


def log_likelihood(model: POMDP, obs: np.ndarray, act: np.ndarray | None,
                   lengths: np.ndarray | None, emission: Emission | None = None) -> float:
    """log P(obs | model, actions) in nats; -inf if the trace is impossible under the model."""
    T, pi, em = _model_arrays(model, emission)
    data = prepare(obs, act, lengths, T.shape[0])
    B = em.likelihood(data.obs)
    alpha = np.empty_like(B)
    c = np.empty(B.shape[0])
    return float(_forward(pi, T, B, data.act, data.starts, data.lengths, alpha, c))


@numba.njit(cache=True, nogil=True)
def _viterbi(logpi, logT, logB, act, starts, lengths, out):  # pragma: no cover - numba
    N, K = logB.shape
    back = np.empty((N, K), dtype=np.int32)
    delta = np.empty(K)
    new = np.empty(K)
    total = 0.0
    for e in range(starts.shape[0]):
        s0 = starts[e]
        n = lengths[e]
        for j in range(K):
            delta[j] = logpi[j] + logB[s0, j]
        for t in range(s0 + 1, s0 + n):
            a = act[t - 1]
            for j in range(K):
                bi = 0
                bv = -np.inf
                for i in range(K):
                    v = delta[i] + logT[a, i, j]
                    if v > bv:  # strict: ties go to the lowest index
                        bv = v
                        bi = i
                new[j] = bv + logB[t, j]
                back[t, j] = bi
            for j in range(K):
                delta[j] = new[j]
        bj = 0
        bv = delta[0]
        for j in range(1, K):
            if delta[j] > bv:
                bv = delta[j]
                bj = j
        total += bv
        out[s0 + n - 1] = bj
        for t in range(s0 + n - 1, s0, -1):
            bj = back[t, bj]
            out[t - 1] = bj
    return total


def viterbi(model: POMDP, obs: np.ndarray, act: np.ndarray | None, lengths: np.ndarray | None,
            emission: Emission | None = None, return_logprob: bool = False):
    """Most likely state sequence, shape (N,) int64 (ties to the lowest state index).

    With ``return_logprob`` also returns the joint log-probability of that path (nats).
    """
    T, pi, em = _model_arrays(model, emission)
    data = prepare(obs, act, lengths, T.shape[0])
    with np.errstate(divide="ignore"):
        logT = np.log(T)
        logpi = np.log(pi)
        logB = np.log(em.likelihood(data.obs))
    out = np.empty(data.n_steps, dtype=np.int64)
    lp = _viterbi(logpi, logT, logB, data.act, data.starts, data.lengths, out)
    return (out, float(lp)) if return_logprob else out


# --------------------------------------------------------------------------------------------
# The estimator
# --------------------------------------------------------------------------------------------
class BaumWelch(Learner):
    """Baum-Welch (EM) for an action-conditioned POMDP (thesis 4.2) as an estimator.

    Parameters
    ----------
    n_states : int
        Number of hidden states K.
    n_restarts : int
        Random initialisations (seeded by ``seed``); the best final likelihood wins.
    tol : float
        Stop when an iteration improves log L by less than this many nats.
    max_iter : int
        Iterations per restart.
    seed : int
        Seed of the random initialisations.

    After ``fit``: ``model_``; ``labels_`` (N,) the Viterbi state of every step; ``history_`` the
    log-likelihood (nats) after 0, 1, ... updates of the best restart; ``histories_`` one per restart;
    ``best_restart_``; ``n_iter_`` (updates of the best restart); ``converged_``.
    """

    _parameter_constraints = {
        "n_states": [Interval(int, 1, None)],
        "n_restarts": [Interval(int, 1, None)],
        "tol": [Interval(float, 0.0, None)],
        "max_iter": [Interval(int, 1, None)],
        "seed": [Interval(int, 0, None)],
    }

    def __init__(self, n_states: int = 4, *, n_restarts: int = 5, tol: float = 1e-4, max_iter: int = 200,
                 seed: int = 0) -> None:
        self.n_states = n_states
        self.n_restarts = n_restarts
        self.tol = tol
        self.max_iter = max_iter
        self.seed = seed

    def _run(self, trace: Trace) -> BWResult:
        return baum_welch(trace.obs, trace.act, trace.lengths, self.n_states, n_actions=trace.n_actions,
                          n_obs=trace.n_obs, n_restarts=self.n_restarts, tol=self.tol, max_iter=self.max_iter,
                          seed=self.seed)

    def _fit(self, trace: Trace) -> None:
        res = self._run(trace)
        self.model_ = res.model
        self.labels_ = viterbi(res.model, trace.obs, trace.act, trace.lengths)
        self.history_ = res.history
        self.histories_ = res.histories
        self.best_restart_ = res.best
        self.n_iter_ = len(res.history) - 1
        self.converged_ = bool(getattr(res, "converged", False))
