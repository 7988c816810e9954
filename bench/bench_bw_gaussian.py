"""Baum-Welch with Gaussian emissions: time per iteration against hmmlearn's GaussianHMM (target <= 1.0x).

Data: one sequence of a random 12-state HMM with diagonal Gaussian emissions in D = 3 dimensions
(seeded; `exploration_trace`). Both learners fit the same HMM (a single action) with diagonal
covariance, learning the initial distribution, the transitions, the means and the variances, from the
same random initial parameters. hmmlearn 0.3.3 runs ``implementation="scaling"`` (its faster one) with
``covars_prior=0`` (the M-step our learner computes). One "iteration" is an E-step plus M-step;
median of ``REPEATS`` consecutive iterations, each configuration in its own subprocess.
"""

from __future__ import annotations

import time

import numpy as np

from bench.harness import Section, fmt, md_table, measure

D = 3
REPEATS = 5
FULL = [(10**5, 12), (10**6, 12)]
QUICK = [(10**4, 12)]


def exploration_trace(n: int, k: int, seed: int = 0) -> np.ndarray:
    """Readings (n, D) of a random k-state HMM: sticky transitions, means 3 sd apart, unit-ish variances."""
    rng = np.random.default_rng(seed)
    T = np.full((k, k), 0.2 / k) + 0.8 * np.eye(k)[rng.permutation(k)]
    s = np.empty(n, dtype=np.int64)
    s[0] = rng.integers(k)
    u = rng.random(n)
    cdf = np.cumsum(T, axis=1)
    for t in range(1, n):  # setup only (untimed)
        s[t] = min(int(np.searchsorted(cdf[s[t - 1]], u[t])), k - 1)
    means = rng.normal(0.0, 3.0, (k, D))
    sd = rng.uniform(0.5, 1.5, (k, D))
    return means[s] + sd[s] * rng.standard_normal((n, D))


def _initial(x: np.ndarray, k: int, seed: int):
    rng = np.random.default_rng(seed + 1)
    T = rng.random((k, k)) + 1e-3
    T /= T.sum(axis=1, keepdims=True)
    pi = np.full(k, 1.0 / k)
    means = x[rng.choice(len(x), k, replace=False)]
    var = np.tile(x.var(axis=0), (k, 1))
    return T, pi, means, var


def setup_ours(n: int, k: int, seed: int = 0, profile: bool = False):
    """One EM iteration of statemerge's Gaussian BW per call (state carried across calls)."""
    from statemerge.algorithms import baum_welch as bw

    x = exploration_trace(n, k, seed)
    T, pi, means, var = _initial(x, k, seed)
    data = bw.prepare(x, None, None)
    state = {"T": T[None], "pi": pi, "em": bw.GaussianEmission(means, var)}

    def step():
        state["T"], state["pi"], state["em"], st = bw._em_step(state["T"], state["pi"], state["em"], data,
                                                                True, True, True)
        return {"loglik": st.loglik}

    def profiled():
        # The same work as bw._em_step, phase by phase.
        T, pi, em = state["T"], state["pi"], state["em"]
        t0 = time.perf_counter()
        B, log_scale = bw._emission_matrix(em, x)
        t1 = time.perf_counter()
        alpha = np.empty_like(B)
        c = np.empty(n)
        bw._forward(pi, T, B, data.act, data.starts, data.lengths, alpha, c)
        t2 = time.perf_counter()
        beta = np.empty_like(B)
        G = np.zeros_like(T)
        bw._backward(T, B, data.act, data.starts, data.lengths, c, alpha, beta, G, True)
        t3 = time.perf_counter()
        beta *= alpha
        em2 = em.reestimate(beta, x)
        t4 = time.perf_counter()
        xi = T * G
        state["T"] = xi / xi.sum(axis=2, keepdims=True)
        state["em"] = em2
        t5 = time.perf_counter()
        return {"Gaussian densities (numba, scaled)": t1 - t0, "forward (numba)": t2 - t1,
                "backward + expected transitions (numba)": t3 - t2,
                "posteriors + Gaussian M-step": t4 - t3, "transition M-step": t5 - t4}

    return profiled if profile else step


def setup_hmmlearn(n: int, k: int, seed: int = 0):
    """One EM iteration of hmmlearn's GaussianHMM (diag, scaling) per call, same data and start."""
    from hmmlearn.hmm import GaussianHMM

    x = exploration_trace(n, k, seed)
    T, pi, means, var = _initial(x, k, seed)
    L = np.array([n])
    h = GaussianHMM(n_components=k, covariance_type="diag", implementation="scaling", init_params="",
                    params="stmc", covars_prior=0.0)
    h.startprob_, h.transmat_, h.means_, h.covars_ = pi, T, means, var
    h._check()

    def step():
        stats, lp = h._do_estep(x, L)
        h._do_mstep(stats)
        return {"loglik": float(lp)}

    return step


def run(quick: bool = False) -> Section:
    configs = QUICK if quick else FULL
    rows, prof_rows, verdicts = [], [], []
    prof = None
    for n, k in configs:
        ours = measure("bench.bench_bw_gaussian:setup_ours", {"n": n, "k": k}, repeats=REPEATS, warmup=1)
        base = measure("bench.bench_bw_gaussian:setup_hmmlearn", {"n": n, "k": k}, repeats=REPEATS, warmup=1)
        prof = measure("bench.bench_bw_gaussian:setup_ours", {"n": n, "k": k, "profile": True}, repeats=1, warmup=1)
        ratio = ours.median / base.median
        ok = ratio <= 1.0
        verdicts.append(ok)
        rel = abs(ours.info.get("loglik", np.nan) - base.info.get("loglik", np.nan)) / abs(base.info.get("loglik", 1.0))
        rows.append([f"{n:.0e}".replace("e+0", "e"), k, D, fmt(ours.median), fmt(base.median), f"{ratio:.2f}x",
                     "yes" if ok else "**no**", f"{ours.peak_rss_mib:.0f}", f"{base.peak_rss_mib:.0f}", f"{rel:.1e}"])
        tot = sum(prof.info.values())
        prof_rows.append([f"{n:.0e}".replace("e+0", "e"), k]
                         + [f"{fmt(v)} ({100 * v / tot:.0f}%)" for v in prof.info.values()])
    phases = list(prof.info.keys()) if prof else []
    body = f"""
Target (issue 15): time per iteration <= 1.0x hmmlearn 0.3.3 `GaussianHMM(covariance_type="diag",
implementation="scaling")` on the same data, measured in this run. Both fit the same {D}-dimensional
HMM (one action; start, transitions, means and variances learned) from the same random initial
parameters; median of {REPEATS} consecutive EM iterations (E-step + M-step) after a warm-up; each
measurement in its own subprocess (peak RSS includes the trace and the interpreter). The last column
compares the log-likelihoods of the last timed iteration (same start, same number of iterations).
Data: `bench/bench_bw_gaussian.py` (a random sticky 12-state HMM).

{md_table(["N", "K", "D", "ours s/iter", "hmmlearn s/iter", "ours / hmmlearn", "<= 1.0x",
           "ours peak RSS MiB", "hmmlearn peak RSS MiB", "relative log L difference"], rows)}

Target met in {sum(verdicts)}/{len(verdicts)} configurations.

Where our iteration's time goes (one profiled iteration after a warm-up, same code path as
`baum_welch._em_step`):

{md_table(["N", "K"] + phases, prof_rows)}
"""
    return Section(title="Baum-Welch with Gaussian emissions per iteration vs hmmlearn", body=body, order=31)
