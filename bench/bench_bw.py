"""Baum-Welch time per iteration against hmmlearn's CategoricalHMM (issue 5 target: <= 1.0x).

Data: one random-exploration episode of a random 50-state, 3-action, 12-symbol world (seeded).
Ours learns the action-conditioned POMDP (T is 3 x K x K); hmmlearn 0.3.3 (``implementation=
"scaling"``, its faster one) fits an HMM to the same observation sequence without actions.
One "iteration" is an E-step plus M-step; both are timed per iteration from the same random
initial state, median of ``REPEATS`` consecutive iterations, each in its own subprocess.
"""

from __future__ import annotations

import time

import numba
import numpy as np

from bench.harness import Section, fmt, md_table, measure

N_SYMBOLS = 12
N_ACTIONS = 3
WORLD_STATES = 50
REPEATS = 5
FULL = [(10**5, 12), (10**5, 50), (10**6, 12), (10**6, 50)]
QUICK = [(10**4, 12), (10**4, 50)]
# hmmlearn 0.3.3 seconds per iteration as quoted in issue 5 (measured by its author on a similar
# machine); shown beside our own same-run measurement, never used in a ratio.
ISSUE_HMMLEARN = {(10**5, 12): 0.099, (10**5, 50): 1.11, (10**6, 12): 0.98, (10**6, 50): 11.6}


@numba.njit(cache=True)
def _walk(Tc, Ec, s0, ua, ut, uo, obs, act):  # pragma: no cover - numba
    A = Tc.shape[0]
    s = s0
    for t in range(obs.shape[0]):
        obs[t] = np.searchsorted(Ec[s], uo[t], side="right")
        a = min(int(ua[t] * A), A - 1)
        act[t] = a
        s = np.searchsorted(Tc[a, s], ut[t], side="right")


def exploration_trace(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """obs, act (n,) of uniformly random actions in a random near-deterministic world."""
    rng = np.random.default_rng(seed)
    S, A, O = WORLD_STATES, N_ACTIONS, N_SYMBOLS
    T = np.full((A, S, S), 0.2 / S)
    T[np.arange(A)[:, None], np.arange(S)[None, :], rng.integers(0, S, (A, S))] += 0.8
    E = np.full((S, O), 0.3 / O)
    E[np.arange(S), rng.integers(0, O, S)] += 0.7
    Tc = np.cumsum(T, axis=2)
    Tc[..., -1] = 1.0
    Ec = np.cumsum(E, axis=1)
    Ec[:, -1] = 1.0
    obs = np.empty(n, dtype=np.int64)
    act = np.empty(n, dtype=np.int64)
    _walk(Tc, Ec, int(rng.integers(S)), rng.random(n), rng.random(n), rng.random(n), obs, act)
    act[-1] = -1
    return obs, act


def setup_ours(n: int, k: int, seed: int = 0, profile: bool = False):
    """One EM iteration of statemerge's BW per call (state carried across calls)."""
    from statemerge.algorithms import baum_welch as bw

    obs, act = exploration_trace(n, seed)
    data = bw.prepare(obs, act, None, N_ACTIONS)
    rng = np.random.default_rng(seed + 1)
    T, pi, em = bw.random_model(rng, k, N_ACTIONS, bw.DiscreteEmission(np.full((k, N_SYMBOLS), 1 / N_SYMBOLS)),
                                obs)
    state = {"T": T, "pi": pi, "em": em}

    def step():
        state["T"], state["pi"], state["em"], st = bw._em_step(state["T"], state["pi"], state["em"], data,
                                                                True, True, True)
        return {"loglik": st.loglik}

    def profiled():
        # The same work as bw._em_step, phase by phase.
        T, pi, em = state["T"], state["pi"], state["em"]
        ph = {}
        t0 = time.perf_counter()
        B = em.likelihood(obs)
        t1 = time.perf_counter()
        alpha = np.empty_like(B)
        c = np.empty(n)
        bw._forward(pi, T, B, data.act, data.starts, data.lengths, alpha, c)
        t2 = time.perf_counter()
        beta = np.empty_like(B)
        G = np.zeros_like(T)
        t3 = time.perf_counter()
        bw._backward(T, B, data.act, data.starts, data.lengths, c, alpha, beta, G, True)
        t4 = time.perf_counter()
        beta *= alpha
        em2 = em.reestimate(beta, obs)
        t5 = time.perf_counter()
        xi = T * G
        state["T"] = xi / xi.sum(axis=2, keepdims=True)
        state["em"] = em2
        t6 = time.perf_counter()
        ph.update({"emission likelihood B": t1 - t0, "forward (numba)": t2 - t1, "allocation": t3 - t2,
                   "backward + expected transitions (numba)": t4 - t3, "posteriors + emission M-step": t5 - t4,
                   "transition M-step": t6 - t5})
        return ph

    return profiled if profile else step


def setup_hmmlearn(n: int, k: int, seed: int = 0):
    """One EM iteration of hmmlearn's CategoricalHMM (scaling) per call, on obs only."""
    from hmmlearn.hmm import CategoricalHMM

    obs, _ = exploration_trace(n, seed)
    X = obs.reshape(-1, 1)
    L = np.array([n])
    h = CategoricalHMM(n_components=k, n_features=N_SYMBOLS, implementation="scaling", random_state=seed,
                       init_params="ste", params="ste")
    # fit() = _init + repeated (_do_estep, _do_mstep); we time one such iteration per call.
    h._init(X, L)
    h._check()

    def step():
        stats, lp = h._do_estep(X, L)
        h._do_mstep(stats)
        return {"loglik": float(lp)}

    return step


def run(quick: bool = False) -> Section:
    configs = QUICK if quick else FULL
    rows, prof_rows = [], []
    verdicts = []
    for n, k in configs:
        ours = measure("bench.bench_bw:setup_ours", {"n": n, "k": k}, repeats=REPEATS, warmup=1)
        base = measure("bench.bench_bw:setup_hmmlearn", {"n": n, "k": k}, repeats=REPEATS, warmup=0)
        prof = measure("bench.bench_bw:setup_ours", {"n": n, "k": k, "profile": True}, repeats=1, warmup=1)
        ratio = ours.median / base.median
        ok = ratio <= 1.0
        verdicts.append(ok)
        issue = ISSUE_HMMLEARN.get((n, k))
        rows.append([f"{n:.0e}".replace("e+0", "e"), k, fmt(ours.median), fmt(base.median), f"{ratio:.2f}x",
                     "yes" if ok else "**no**", f"{ours.peak_rss_mib:.0f}", f"{base.peak_rss_mib:.0f}",
                     fmt(issue) if issue else "-"])
        tot = sum(prof.info.values())
        prof_rows.append([f"{n:.0e}".replace("e+0", "e"), k]
                         + [f"{fmt(v)} ({100 * v / tot:.0f}%)" for v in prof.info.values()])
    phases = list(prof.info.keys())
    body = f"""
Target (issue 5): time per iteration <= 1.0x hmmlearn 0.3.3 `CategoricalHMM(implementation="scaling")`
on the same N and K, measured in this run. Ours learns {N_ACTIONS} action-conditioned transition
matrices; hmmlearn fits the same {N_SYMBOLS}-symbol observation sequence without actions. Median of
{REPEATS} consecutive EM iterations (E-step + M-step) from the same seeded random start; each
measurement in its own subprocess (peak RSS includes the trace and the interpreter). Trace: one
random-exploration episode of a random {WORLD_STATES}-state world (`bench/bench_bw.py`).

{md_table(["N", "K", "ours s/iter", "hmmlearn s/iter", "ours / hmmlearn", "<= 1.0x",
           "ours peak RSS MiB", "hmmlearn peak RSS MiB", "hmmlearn s/iter quoted in issue 5 (not ours)"],
          rows)}

Target met in {sum(verdicts)}/{len(verdicts)} configurations.

Where our iteration's time goes (one profiled iteration after a warm-up, same code path as
`baum_welch._em_step`):

{md_table(["N", "K"] + phases, prof_rows)}
"""
    return Section(title="Baum-Welch per iteration vs hmmlearn", body=body, order=30)
