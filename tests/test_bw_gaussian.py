"""Gaussian emissions in the shared Baum-Welch learner: brute force, monotone EM, hmmlearn peer, stage."""

from __future__ import annotations

import itertools
import math

import numpy as np
import polars as pl
import pytest

from statemerge.algorithms.baum_welch import (
    GaussianEmission,
    _emission_matrix,
    baum_welch,
    forward_backward,
    log_likelihood,
    prepare,
    viterbi,
)
from statemerge.algorithms.pomdp import POMDP
from statemerge.algorithms.sga import sga
from statemerge.pipeline import InputError, ParamError


def _logpdf(x: np.ndarray, mu: np.ndarray, var: np.ndarray) -> float:
    """log N(x; mu, diag(var)), written out independently of the module."""
    return float(sum(-0.5 * math.log(2 * math.pi * v) - 0.5 * (a - m) ** 2 / v for a, m, v in zip(x, mu, var)))


def _logsumexp(v: list[float]) -> float:
    m = max(v)
    return m + math.log(sum(math.exp(a - m) for a in v)) if m > -math.inf else -math.inf


def _paths(T, pi, means, var, x, act, lengths):
    """(episode start, path, log joint probability) of every state sequence of every episode."""
    K = len(pi)
    s0 = 0
    for L in lengths:
        for seq in itertools.product(range(K), repeat=int(L)):
            lp = math.log(pi[seq[0]]) + _logpdf(x[s0], means[seq[0]], var[seq[0]])
            for t in range(1, L):
                lp += math.log(T[act[s0 + t - 1], seq[t - 1], seq[t]]) + _logpdf(x[s0 + t], means[seq[t]], var[seq[t]])
            yield s0, seq, lp
        s0 += int(L)


def _random_case(rng, K, A, D, lengths, scale=1.0):
    T = rng.random((A, K, K)) + 0.05
    T /= T.sum(axis=2, keepdims=True)
    pi = rng.random(K) + 0.1
    pi /= pi.sum()
    means = rng.normal(0, 2, (K, D)) * scale
    var = rng.uniform(0.3, 2.0, (K, D)) * scale**2
    N = int(sum(lengths))
    x = rng.normal(0, 2.5, (N, D)) * scale
    act = rng.integers(0, A, N)
    act[np.cumsum(lengths) - 1] = -1
    return T, pi, means, var, x, act


@pytest.mark.parametrize("seed", range(5))
def test_likelihood_and_posteriors_match_brute_force(seed):
    rng = np.random.default_rng(seed)
    K, A, D = 2 + seed % 2, 2, 1 + seed % 2
    lengths = [3, 2, 4] if seed % 2 else [5, 1]
    T, pi, means, var, x, act = _random_case(rng, K, A, D, lengths)
    em = GaussianEmission(means, var)
    model = POMDP(T=T, E=np.zeros((K, 0)), pi=pi)
    paths = list(_paths(T, pi, means, var, x, act, lengths))
    per_episode: dict[int, list[float]] = {}
    for s0, _, lp in paths:
        per_episode.setdefault(s0, []).append(lp)
    ref = sum(_logsumexp(v) for v in per_episode.values())
    assert log_likelihood(model, x, act, lengths, emission=em) == pytest.approx(ref, rel=1e-12, abs=1e-10)
    # posteriors gamma_t(s) and expected transition counts sum_t xi_t(a, i, j)
    data = prepare(x, act, lengths, A)
    B, log_scale = _emission_matrix(em, x)
    st = forward_backward(T, pi, B, data, log_scale=log_scale)
    assert st.loglik == pytest.approx(ref, rel=1e-12, abs=1e-10)
    gamma = np.zeros((len(x), K))
    xi = np.zeros((A, K, K))
    for s0, seq, lp in paths:
        w = math.exp(lp - _logsumexp(per_episode[s0]))
        for t, s in enumerate(seq):
            gamma[s0 + t, s] += w
            if t + 1 < len(seq):
                xi[act[s0 + t], s, seq[t + 1]] += w
    np.testing.assert_allclose(st.gamma, gamma, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(T * st.G, xi, rtol=1e-10, atol=1e-12)


def test_far_readings_do_not_underflow():
    """Densities of ~exp(-1e6) per step: the per-step scaling keeps log L exact where exp() is 0."""
    rng = np.random.default_rng(7)
    K, A, D = 2, 1, 3
    lengths = [4, 3]
    T, pi, means, var, x, act = _random_case(rng, K, A, D, lengths)
    var = np.full((K, D), 1e-4)
    x = x + 40.0  # every reading ~40 sd-units of 0.01 away from every mean
    em = GaussianEmission(means, var)
    assert np.all(em.likelihood(x) == 0.0)
    ref = 0.0
    per_episode: dict[int, list[float]] = {}
    for s0, _, lp in _paths(T, pi, means, var, x, act, lengths):
        per_episode.setdefault(s0, []).append(lp)
    ref = sum(_logsumexp(v) for v in per_episode.values())
    got = log_likelihood(POMDP(T=T, E=np.zeros((K, 0)), pi=pi), x, act, lengths, emission=em)
    assert np.isfinite(got) and got == pytest.approx(ref, rel=1e-12)


def test_viterbi_matches_brute_force():
    rng = np.random.default_rng(3)
    K, A, D, lengths = 3, 2, 2, [4, 3]
    T, pi, means, var, x, act = _random_case(rng, K, A, D, lengths)
    best: dict[int, tuple[float, tuple]] = {}
    for s0, seq, lp in _paths(T, pi, means, var, x, act, lengths):
        if s0 not in best or lp > best[s0][0]:
            best[s0] = (lp, seq)
    path, lp = viterbi(POMDP(T=T, E=np.zeros((K, 0)), pi=pi), x, act, lengths,
                       emission=GaussianEmission(means, var), return_logprob=True)
    assert list(path) == [s for s0 in sorted(best) for s in best[s0][1]]
    assert lp == pytest.approx(sum(v[0] for v in best.values()), rel=1e-12)


def _two_cluster_trace(rng, N=300, A=2):
    s = np.zeros(N, dtype=int)
    act = rng.integers(0, A, N)
    for t in range(1, N):
        s[t] = s[t - 1] if (act[t - 1] == 0) == (rng.random() < 0.85) else 1 - s[t - 1]
    x = np.array([[0.0, 3.0], [2.0, 0.0]])[s] + rng.normal(0, 1.0, (N, 2))
    act[-1] = -1
    return x, act


@pytest.mark.parametrize("variance", [None, 1.0])
@pytest.mark.parametrize("init", ["random", "kmeans"])
def test_em_likelihood_never_decreases(variance, init):
    rng = np.random.default_rng(11)
    x, act = _two_cluster_trace(rng)
    family = GaussianEmission.from_data(x, 3, variance=variance, init=init)
    res = baum_welch(x, act, None, 3, emission=family, n_restarts=3, max_iter=40, tol=-np.inf, seed=2)
    for h in res.histories:
        assert np.all(np.diff(h) >= -1e-9 * np.abs(h[:-1])), np.diff(h).min()
    if variance is not None:
        np.testing.assert_array_equal(res.emission.var, np.full((3, 2), variance))


def test_fixed_variance_mstep_and_kmeans_start():
    rng = np.random.default_rng(5)
    x, act = _two_cluster_trace(rng, N=400)
    starts: list[np.ndarray] = []

    def first(restart, it, T, pi, em, ll):
        if it == 0:
            starts.append(em.means.copy())

    family = GaussianEmission.from_data(x, 2, variance=1.0, init="kmeans")
    res = baum_welch(x, act, None, 2, emission=family, max_iter=30, seed=0, callback=first)
    # k-means centres of two unit clusters 3.6 apart start near the true means, in some order
    m0 = starts[0][np.argsort(starts[0][:, 0])]
    np.testing.assert_allclose(m0, [[0.0, 3.0], [2.0, 0.0]], atol=0.4)
    again = baum_welch(x, act, None, 2, emission=family, max_iter=30, seed=0)
    np.testing.assert_array_equal(res.emission.means, again.emission.means)  # seeded
    lo, hi = x.min(axis=0), x.max(axis=0)
    rand = GaussianEmission.from_data(x, 2).random(np.random.default_rng(1), 4, x)
    assert np.all((rand.means >= lo) & (rand.means <= hi))


def test_sga_ascends_with_gaussian_emissions():
    rng = np.random.default_rng(2)
    x, act = _two_cluster_trace(rng, N=200)
    family = GaussianEmission.from_data(x, 2)
    res = sga(x, act, None, 2, eta=0.01, emission=family, max_iter=60, tol=-1.0, seed=1)
    assert np.all(np.diff(res.history) >= -1e-9) and res.history[-1] > res.history[0]


def test_bad_readings_are_rejected():
    x = np.array([[0.0, 1.0], [np.nan, 2.0], [1.0, 1.0]])
    with pytest.raises(ValueError, match=r"obs\[1\] is not finite"):
        prepare(x, None, None)
    em = GaussianEmission(np.zeros((2, 3)), np.ones((2, 3)))
    with pytest.raises(ValueError, match="3 columns"):
        em.likelihood(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="variances"):
        GaussianEmission(np.zeros((2, 1)), np.zeros((2, 1)))


# --- the peer: hmmlearn's GaussianHMM ------------------------------------------------------------
@pytest.mark.parametrize("fixed_variance", [False, True])
def test_matches_hmmlearn_gaussianhmm_per_iteration(fixed_variance):
    """One action, the same initial parameters: EM log-likelihoods agree to 1e-9 relative, per iteration."""
    hmm = pytest.importorskip("hmmlearn.hmm", reason="hmmlearn is in the [bench] extra that `make install` installs")
    rng = np.random.default_rng(0)
    N, K, D = 600, 3, 2
    x = np.concatenate([rng.normal(0, 1, (N // 2, D)), rng.normal(3, 1.5, (N // 2, D))])
    x = x[rng.permutation(N)]
    T0 = rng.random((K, K)) + 0.1
    T0 /= T0.sum(axis=1, keepdims=True)
    pi0 = rng.random(K) + 0.1
    pi0 /= pi0.sum()
    mu0 = rng.normal(1.5, 1.0, (K, D))
    var0 = rng.uniform(0.5, 2.0, (K, D))
    lengths = np.array([250, 350])
    h = hmm.GaussianHMM(n_components=K, covariance_type="diag", implementation="scaling", init_params="",
                        params="stm" if fixed_variance else "stmc", covars_prior=0.0)
    h.startprob_, h.transmat_, h.means_, h.covars_ = pi0.copy(), T0.copy(), mu0.copy(), var0.copy()
    h._check()
    theirs = []
    for _ in range(25):  # fit() = repeated (E-step, M-step); one iteration per pass
        stats, lp = h._do_estep(x, lengths)
        h._do_mstep(stats)
        theirs.append(lp)
    em = GaussianEmission(mu0, var0, fixed_variance=fixed_variance)
    ours = baum_welch(x, None, lengths, K, init=POMDP(T=T0[None], E=np.zeros((K, 0)), pi=pi0), emission=em,
                      max_iter=25, tol=-np.inf).history[:25]
    np.testing.assert_allclose(ours, theirs, rtol=1e-9, atol=0)
    assert theirs[-1] - theirs[0] > 100  # the runs did move


# --- the generic BW stage with emission = "gaussian" ---------------------------------------------
def _trace(x: np.ndarray, act: np.ndarray) -> pl.DataFrame:
    n = len(x)
    return pl.DataFrame({"episode": [0] * n, "step": list(range(n)), "t_ns": [i * 10**9 for i in range(n)],
                         "action": [None if a < 0 else f"a{a + 1}" for a in act], "obs": [None] * n,
                         "reward": [None] * n, "ir1": x[:, 0], "ir2": x[:, 1]},
                        schema={"episode": pl.Int32, "step": pl.Int32, "t_ns": pl.Int64, "action": pl.String,
                                "obs": pl.Int32, "reward": pl.Float64, "ir1": pl.Float64, "ir2": pl.Float64})


def test_baum_welch_stage_gaussian():
    from statemerge.stages.baum_welch import baum_welch_stage

    x, act = _two_cluster_trace(np.random.default_rng(4), N=150)
    params = {"k": 2, "n_restarts": 2, "tol": 1e-6, "max_iter": 60, "seed": 0, "emission": "gaussian",
              "columns": ["ir1", "ir2"], "fixed_variance": 0.0, "init": "kmeans"}
    out = baum_welch_stage.func(_trace(x, act), **params)
    model = pl.from_arrow(out["model"])
    means = model.filter(pl.col("kind") == "mean").sort(["i", "j"])
    assert means.height == 4 and set(means["label"]) == {"ir1", "ir2"}
    got = np.sort(means["p"].to_numpy().reshape(2, 2), axis=0)
    np.testing.assert_allclose(got, [[0.0, 0.0], [2.0, 3.0]], atol=0.4)
    assert model.filter(pl.col("kind") == "E").height == 0
    assert out["labels"].height == 150
    with pytest.raises(ParamError, match="'columns'"):
        baum_welch_stage.func(_trace(x, act), **{**params, "columns": []})
    with pytest.raises(ParamError, match="'init' applies to emission = 'gaussian' only"):
        baum_welch_stage.func(_trace(x, act), **{**params, "emission": "discrete", "columns": []})
    with pytest.raises(InputError, match="missing column 'ir3'"):
        baum_welch_stage.func(_trace(x, act), **{**params, "columns": ["ir1", "ir3"]})
    bad = _trace(x, act).with_columns(pl.when(pl.col("step") == 7).then(None).otherwise(pl.col("ir2")).alias("ir2"))
    with pytest.raises(InputError, match="column 'ir2' is null or not finite at episode 0, step 7"):
        baum_welch_stage.func(bad, **params)
