"""Baum-Welch (EM) for action-conditioned POMDPs (thesis 4.2), plus likelihood and Viterbi.

Model: ``T[a, s, s2] = P(s2 | s, a)`` (A, K, K), emissions behind the :class:`Emission`
interface (:class:`DiscreteEmission` ``E[s, o]`` over symbols, :class:`GaussianEmission` with
diagonal covariance over continuous readings), ``pi`` (K,).  Traces follow
``algorithms/pomdp.py``: flat ``obs`` ((N,) int symbols, or (N, D) float readings for the
Gaussian family), ``act`` (N,) with -1 only on an episode's final step, ``lengths`` (E,).
The transition t -> t+1 uses ``act[t]``.

Forward-backward is the scaled (Rabiner) form: ``alpha_hat[t] = P(s_t | o_<=t)``,
``c[t] = P(o_t | o_<t)``, ``log L = sum log c``.  The time recursions run in numba (they are
inherently sequential, and a per-step numpy loop costs ~5 us/step in interpreter overhead);
the backward pass also accumulates ``G[a] = sum_{t: act[t]=a} outer(alpha_hat[t], W[t+1])``
with ``W[t] = B[t] * beta_hat[t] / c[t]``, so that ``xi_sum[a] = T[a] * G[a]`` and
``G[a] = d log L / d T[a]`` (which SGA reuses).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numba
import numpy as np

from statemerge.algorithms._validation import Interval, Options
from statemerge.algorithms.base import Learner
from statemerge.algorithms.pomdp import POMDP, episode_bounds
from statemerge.algorithms.trace import Trace, TraceError, as_trace

__all__ = [
    "BaumWelch",
    "Emission",
    "DiscreteEmission",
    "GaussianEmission",
    "IterationCallback",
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


@dataclass
class GaussianEmission:
    """Gaussian emissions with diagonal covariance; ``obs`` is (N, D) float (readings in their units).

    means           (K, D) state means, in the units of the readings
    var             (K, D) variances, in those units squared
    fixed_variance  the M-step (and SGA) leave ``var`` as it is and learn only the means (thesis 4.4)
    init            how :meth:`random` draws initial means for a restart: ``"random"`` (uniform in
                    the readings' bounding box) or ``"kmeans"`` (scikit-learn's KMeans centres,
                    seeded from the restart's generator; the remedy of thesis 4.4)
    min_var         floor of a re-estimated variance (units squared): a state that collapses onto
                    one reading would otherwise get an unbounded likelihood

    Besides the :class:`Emission` methods it has ``log_likelihood`` and ``scaled_likelihood``: the
    learners use the latter, so that readings far from every mean (tiny densities) do not underflow.
    """

    means: np.ndarray
    var: np.ndarray
    fixed_variance: bool = False
    init: str = "random"
    min_var: float = 1e-6

    def __post_init__(self) -> None:
        self.means = np.atleast_2d(np.asarray(self.means, dtype=float))
        self.var = np.broadcast_to(np.asarray(self.var, dtype=float), self.means.shape).copy()
        if self.init not in ("random", "kmeans"):
            raise ValueError(f"GaussianEmission: init must be 'random' or 'kmeans', got {self.init!r}")
        if not (np.all(np.isfinite(self.means)) and np.all(np.isfinite(self.var)) and np.all(self.var > 0)):
            raise ValueError("GaussianEmission: means must be finite and variances finite and > 0")

    @classmethod
    def from_data(cls, obs: np.ndarray, k: int, *, variance: float | None = None, init: str = "random",
                  min_var: float = 1e-6) -> GaussianEmission:
        """The family for k states over readings ``obs`` (N, D): every mean at the readings' mean,
        variance fixed at ``variance`` if given, else the readings' variance (learned)."""
        x = _as_readings(obs)
        var = np.full(x.shape[1], float(variance)) if variance is not None else _column_var(x, min_var)
        return cls(np.tile(x.mean(axis=0), (k, 1)), np.tile(var, (k, 1)), fixed_variance=variance is not None,
                   init=init, min_var=min_var)

    @property
    def n_states(self) -> int:
        return int(self.means.shape[0])

    @property
    def n_dims(self) -> int:
        return int(self.means.shape[1])

    def _check_obs(self, obs: np.ndarray) -> np.ndarray:
        x = _as_readings(obs)
        if x.shape[1] != self.n_dims:
            raise ValueError(f"GaussianEmission: obs must have {self.n_dims} columns, got {x.shape[1]}")
        return x

    def log_likelihood(self, obs: np.ndarray) -> np.ndarray:
        """log p(o_t | s) (a density, nats), shape (N, K)."""
        x = self._check_obs(obs)
        out = np.empty((x.shape[0], self.n_states))
        _gauss_logpdf(x, self.means, 1.0 / self.var, self._log_norm(), out)
        return out

    def likelihood(self, obs: np.ndarray) -> np.ndarray:
        return np.exp(self.log_likelihood(obs))

    def scaled_likelihood(self, obs: np.ndarray) -> tuple[np.ndarray, float]:
        """(B, log_scale): ``B[t, s] = p(o_t | s) / exp(m_t)`` with m_t the row's largest log
        density, and ``log_scale = sum_t m_t``; log L = forward log L of B + log_scale."""
        x = self._check_obs(obs)
        B = np.empty((x.shape[0], self.n_states))
        scale = _gauss_scaled(x, self.means, 1.0 / self.var, self._log_norm(), B)
        return B, float(scale)

    def _log_norm(self) -> np.ndarray:
        return -0.5 * (self.n_dims * math.log(2.0 * math.pi) + np.log(self.var).sum(axis=1))

    def reestimate(self, gamma: np.ndarray, obs: np.ndarray) -> GaussianEmission:
        x = self._check_obs(obs)
        n = gamma.sum(axis=0)
        have = n > 0
        # A state with no posterior mass keeps its old parameters (it cannot affect the likelihood).
        means = np.where(have[:, None], (gamma.T @ x) / np.where(have, n, 1.0)[:, None], self.means)
        var = self.var
        if not self.fixed_variance:
            sq = np.zeros_like(means)
            _weighted_sq_dev(x, gamma, means, sq)
            var = np.where(have[:, None], np.maximum(sq / np.where(have, n, 1.0)[:, None], self.min_var), var)
        return GaussianEmission(means, var, self.fixed_variance, self.init, self.min_var)

    def ascend(self, gamma: np.ndarray, obs: np.ndarray, step: float) -> GaussianEmission:
        """One steepest-ascent step of size ``step`` along d log L / d(means, var) (SGA, thesis 4.1);
        variances are floored at ``min_var``."""
        x = self._check_obs(obs)
        n = gamma.sum(axis=0)[:, None]
        g_mean = ((gamma.T @ x) - n * self.means) / self.var
        means = self.means + step * g_mean
        var = self.var
        if not self.fixed_variance:
            sq = np.zeros_like(self.means)
            _weighted_sq_dev(x, gamma, self.means, sq)
            g_var = 0.5 * (sq / self.var**2 - n / self.var)
            var = np.maximum(self.var + step * g_var, self.min_var)
        return GaussianEmission(means, var, self.fixed_variance, self.init, self.min_var)

    def random(self, rng: np.random.Generator, k: int, obs: np.ndarray) -> GaussianEmission:
        x = self._check_obs(obs)
        if self.init == "kmeans":
            from sklearn.cluster import KMeans
            from threadpoolctl import threadpool_limits

            seed = int(rng.integers(2**31 - 1))
            # One thread: OpenMP threads only cost here (small fits, and idle spinning on a busy machine).
            with threadpool_limits(1):
                means = KMeans(n_clusters=k, n_init=10, random_state=seed).fit(x).cluster_centers_
        else:
            lo, hi = x.min(axis=0), x.max(axis=0)
            means = lo + (hi - lo) * rng.random((k, x.shape[1]))
        if self.fixed_variance:
            var = self.var if k == self.n_states else np.tile(self.var.mean(axis=0), (k, 1))
        else:
            var = np.tile(_column_var(x, self.min_var), (k, 1))
        return GaussianEmission(means, var, self.fixed_variance, self.init, self.min_var)


def _as_readings(obs: np.ndarray) -> np.ndarray:
    x = np.asarray(obs, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise ValueError(f"continuous obs must have shape (N, D), got {x.shape}")
    return np.ascontiguousarray(x)


def _column_var(x: np.ndarray, floor: float) -> np.ndarray:
    return np.maximum(x.var(axis=0) if x.shape[0] > 1 else np.ones(x.shape[1]), floor)


@numba.njit(cache=True, nogil=True)
def _gauss_logpdf(x, means, inv_var, log_norm, out):  # pragma: no cover - numba
    """out[t, k] = log_norm[k] - 0.5 * sum_d (x[t, d] - means[k, d])^2 * inv_var[k, d]."""
    N, D = x.shape
    K = means.shape[0]
    for t in range(N):
        for k in range(K):
            acc = 0.0
            for d in range(D):
                z = x[t, d] - means[k, d]
                acc += z * z * inv_var[k, d]
            out[t, k] = log_norm[k] - 0.5 * acc


@numba.njit(cache=True, nogil=True)
def _gauss_scaled(x, means, inv_var, log_norm, out):  # pragma: no cover - numba
    """out[t] = exp(logpdf[t] - max_k logpdf[t]); returns sum_t max_k logpdf[t]."""
    N, D = x.shape
    K = means.shape[0]
    total = 0.0
    for t in range(N):
        m = -np.inf
        for k in range(K):
            acc = 0.0
            for d in range(D):
                z = x[t, d] - means[k, d]
                acc += z * z * inv_var[k, d]
            v = log_norm[k] - 0.5 * acc
            out[t, k] = v
            if v > m:
                m = v
        for k in range(K):
            out[t, k] = math.exp(out[t, k] - m)
        total += m
    return total


@numba.njit(cache=True, nogil=True)
def _weighted_sq_dev(x, gamma, means, out):  # pragma: no cover - numba
    """out[k, d] += sum_t gamma[t, k] * (x[t, d] - means[k, d])^2."""
    N, D = x.shape
    K = means.shape[0]
    for t in range(N):
        for k in range(K):
            g = gamma[t, k]
            if g != 0.0:
                for d in range(D):
                    z = x[t, d] - means[k, d]
                    out[k, d] += g * z * z


def _emission_matrix(em: Emission, obs: np.ndarray) -> tuple[np.ndarray, float]:
    """(B, log_scale) for the forward pass: P(o_t | s) up to a per-step factor whose logs sum to
    ``log_scale`` (0 for families without ``scaled_likelihood``, whose B is exact)."""
    scaled = getattr(em, "scaled_likelihood", None)
    if scaled is None:
        return em.likelihood(obs), 0.0
    B, log_scale = scaled(obs)
    return B, float(log_scale)


def _log_emission(em: Emission, obs: np.ndarray) -> np.ndarray:
    """log P(o_t | s), shape (N, K)."""
    log_lik = getattr(em, "log_likelihood", None)
    if log_lik is not None:
        return np.asarray(log_lik(obs))
    with np.errstate(divide="ignore"):
        return np.log(em.likelihood(obs))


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
@dataclass
class TraceData:
    """A validated trace: episode starts/lengths and transition indices grouped by action."""

    obs: np.ndarray  # (N,) int symbols, or (N, D) float readings (Gaussian family)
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
    """Validate a trace (by :class:`~statemerge.algorithms.trace.Trace`) and group its transitions by action.

    ``obs`` is (N,) symbols or (N, D) readings (every one finite).  ``act=None`` means an HMM
    (one action everywhere).  An action of -1 is allowed only on an episode's last step; a missing
    action inside an episode raises TraceError (the transition model would be undefined there).
    """
    trace = Trace(obs, act, lengths, n_actions=n_actions)
    obs, act, lengths, A = trace.obs, trace.act, trace.lengths, trace.n_actions
    bounds = episode_bounds(lengths)
    inside = trace.has_transition()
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
                     need_G: bool = True, log_scale: float = 0.0) -> FBStats:
    """One scaled forward-backward pass. ``B`` (N, K) is P(o_t | s) and is overwritten.

    ``log_scale``: B may be P(o_t | s) divided by per-step factors whose logs sum to this; it is
    added to the log-likelihood (see :func:`_emission_matrix`)."""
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
    return FBStats(loglik=float(ll) + log_scale, gamma=beta, G=G, start=start)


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
    B, log_scale = _emission_matrix(emission, data.obs)
    st = forward_backward(T, pi, B, data, need_G=fit_transitions, log_scale=log_scale)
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


#: ``callback(restart, iteration, T, pi, emission, loglik)``: the parameters after ``iteration``
#: updates of a restart and their log-likelihood (nats); iteration 0 is the initialisation.
IterationCallback = Callable[[int, int, np.ndarray, np.ndarray, Emission, float], None]


def baum_welch(obs: np.ndarray, act: np.ndarray | None, lengths: np.ndarray | None, k: int, *,
               n_actions: int | None = None, n_obs: int | None = None, n_restarts: int = 1,
               tol: float = 1e-4, max_iter: int = 100, seed: int = 0,
               init: POMDP | None = None, emission: Emission | None = None,
               fit_transitions: bool = True, fit_emissions: bool = True, fit_pi: bool = True,
               min_count: float = 1e-8, callback: IterationCallback | None = None) -> BWResult:
    """Fit an action-conditioned POMDP with k states by EM.

    obs, act, lengths  the trace (see module docstring); ``act=None`` fits an HMM
    n_restarts         random initialisations (seeded by ``seed``); the best final likelihood wins.
                       With ``init`` given, restart 0 starts from it and later ones are random.
    tol                stop when an iteration improves log L by less than ``tol`` nats
    emission           the emission family / initial emission (default: discrete, random); e.g.
                       ``GaussianEmission.from_data(obs, k)`` for (N, D) readings.  Restarts draw
                       from it with ``emission.random``; with ``init`` or ``fit_emissions=False``
                       it is used as given.
    fit_*              which parameter groups are re-estimated (Chapter 4 fixes the emissions)
    min_count          (a, s) rows whose expected count is <= this are returned empty/unexperienced
    callback           called with every iterate (see :data:`IterationCallback`)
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
        for it in range(max_iter):
            T_new, pi_new, em_new, st = _em_step(T, pi, em, data, fit_transitions, fit_emissions, fit_pi)
            if callback is not None:
                callback(r, it, T, pi, em, st.loglik)
            T, pi, em = T_new, pi_new, em_new
            hist.append(st.loglik)
            if len(hist) > 1 and hist[-1] - hist[-2] < tol:
                converged = True
                break
        # Likelihood of the final parameters (one more E-step), so the history ends at the
        # returned model.
        B, log_scale = _emission_matrix(em, data.obs)
        st = forward_backward(T, pi, B, data, need_G=False, log_scale=log_scale)
        hist.append(st.loglik)
        if callback is not None:
            callback(r, len(hist) - 1, T, pi, em, st.loglik)
        h = np.array(hist)
        histories.append(h)
        if best is None or h[-1] > best[0]:
            best = (h[-1], r, T, pi, em, st.gamma, converged)
    assert best is not None  # at least one restart ran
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
    B, log_scale = _emission_matrix(em, data.obs)
    alpha = np.empty_like(B)
    c = np.empty(B.shape[0])
    return float(_forward(pi, T, B, data.act, data.starts, data.lengths, alpha, c)) + log_scale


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
            emission: Emission | None = None, return_logprob: bool = False) -> np.ndarray | tuple[np.ndarray, float]:
    """Most likely state sequence, shape (N,) int64 (ties to the lowest state index).

    With ``return_logprob`` also returns the joint log-probability of that path (nats).
    """
    T, pi, em = _model_arrays(model, emission)
    data = prepare(obs, act, lengths, T.shape[0])
    with np.errstate(divide="ignore"):
        logT = np.log(T)
        logpi = np.log(pi)
    logB = np.ascontiguousarray(_log_emission(em, data.obs))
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
    emission : str
        "discrete": categorical over the observation symbols; "gaussian": diagonal Gaussian over a
        continuous trace's (N, D) readings (thesis 4.4).
    fixed_variance : float
        Gaussian: > 0 fixes every variance at this value (the readings' units squared); 0 learns them.
    init : str
        Gaussian: initial means uniform in the readings' bounding box ("random"), or k-means centres
        ("kmeans", the remedy of thesis 4.4).

    After ``fit``: ``model_``; ``emission_`` (the fitted emission family; for Gaussian emissions ``means``
    and ``var`` (K, D), and ``model_.E`` is empty); ``labels_`` (N,) the Viterbi state of every step;
    ``history_`` the log-likelihood (nats) after 0, 1, ... updates of the best restart; ``histories_`` one
    per restart; ``best_restart_``; ``n_iter_`` (updates of the best restart); ``converged_``.
    """

    _parameter_constraints = {
        "n_states": [Interval(int, 1, None)],
        "n_restarts": [Interval(int, 1, None)],
        "tol": [Interval(float, 0.0, None)],
        "max_iter": [Interval(int, 1, None)],
        "seed": [Interval(int, 0, None)],
        "emission": [Options(("discrete", "gaussian"))],
        "fixed_variance": [Interval(float, 0.0, None)],
        "init": [Options(("random", "kmeans"))],
    }

    emission_: Emission

    def __init__(self, n_states: int = 4, *, n_restarts: int = 5, tol: float = 1e-4, max_iter: int = 200,
                 seed: int = 0, emission: str = "discrete", fixed_variance: float = 0.0,
                 init: str = "random") -> None:
        self.n_states = n_states
        self.n_restarts = n_restarts
        self.tol = tol
        self.max_iter = max_iter
        self.seed = seed
        self.emission = emission
        self.fixed_variance = fixed_variance
        self.init = init

    def _family(self, trace: Trace) -> Emission | None:
        """The emission family to fit (None: discrete, the default of the learners)."""
        if self.emission == "discrete":
            if not trace.is_discrete:
                raise TraceError(f"{type(self).__name__}: emission 'discrete' needs observation symbols; this trace "
                                 "has continuous (N, D) observations (use emission='gaussian')")
            return None
        if trace.is_discrete:
            raise TraceError(f"{type(self).__name__}: emission 'gaussian' needs continuous (N, D) observations")
        return GaussianEmission.from_data(trace.obs, self.n_states, init=self.init,
                                          variance=self.fixed_variance if self.fixed_variance > 0 else None)

    def _run(self, trace: Trace) -> BWResult:
        return baum_welch(trace.obs, trace.act, trace.lengths, self.n_states, n_actions=trace.n_actions,
                          n_obs=trace.n_obs if trace.is_discrete else None, n_restarts=self.n_restarts, tol=self.tol,
                          max_iter=self.max_iter, seed=self.seed, emission=self._family(trace))

    def _fit(self, trace: Trace) -> None:
        res = self._run(trace)
        self.model_ = res.model
        self.emission_ = res.emission
        self.labels_ = viterbi(res.model, trace.obs, trace.act, trace.lengths, emission=res.emission)
        self.history_ = res.history
        self.histories_ = res.histories
        self.best_restart_ = res.best
        self.n_iter_ = len(res.history) - 1
        self.converged_ = bool(getattr(res, "converged", False))

    def score(self, trace: Any, act: Any = None, lengths: Any = None) -> float:
        """log P(observations | actions, model_) in nats (densities for Gaussian emissions); -inf if impossible."""
        self._check_is_fitted()
        tr = as_trace(trace, act, lengths)
        with np.errstate(divide="ignore", invalid="ignore"):
            ll = log_likelihood(self.model_, tr.obs, tr.act, tr.lengths, emission=self.emission_)
        return float(ll) if np.isfinite(ll) else -np.inf

    def predict_proba(self, trace: Any, act: Any = None, lengths: Any = None) -> np.ndarray:
        """Filtered beliefs (N, S); Gaussian emissions by the scaled forward pass (densities never vanish)."""
        if isinstance(getattr(self, "emission_", None), DiscreteEmission) or not hasattr(self, "emission_"):
            return super().predict_proba(trace, act, lengths)
        tr = as_trace(trace, act, lengths)
        T, pi, em = _model_arrays(self.model_, self.emission_)
        data = prepare(tr.obs, tr.act, tr.lengths, T.shape[0])
        B, _ = _emission_matrix(em, data.obs)
        alpha = np.empty_like(B)
        _forward(pi, T, B, data.act, data.starts, data.lengths, alpha, np.empty(B.shape[0]))
        return alpha

    def predict(self, trace: Any, act: Any = None, lengths: Any = None) -> np.ndarray:
        """The filtered most likely state of every step, shape (N,) int64 (ties to the lowest index)."""
        if isinstance(getattr(self, "emission_", None), DiscreteEmission) or not hasattr(self, "emission_"):
            return super().predict(trace, act, lengths)
        return np.argmax(self.predict_proba(trace, act, lengths), axis=1).astype(np.int64)
