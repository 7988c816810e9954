"""SMTC (cbf variant): the fast suffix-array Kruskal against the reference N x N Algorithm 1.

Issue 5 target: N = 10^6 steps (3 actions, 12 symbols, a random-exploration trace of a 50-state world)
in <= 10 s and <= 2 GB peak RSS on 2 cores; the speed-up over the reference at N = 3000; and a cost
curve over N = 10^3 .. 10^6.  Every figure is measured by ``run()`` (``make bench``).

World: 50 states, each with a fixed percept (states spread over the 12 symbols, so percepts are
aliased), deterministic random transitions per action; the trace is one episode of uniformly random
actions (deterministic worlds give the longest trajectory matches, the hardest case for SMTC).
K = 50 (the true number of states).
"""

from __future__ import annotations

import numpy as np

WORLD_STATES = 50
N_ACTIONS = 3
N_SYMBOLS = 12
K = 50
REPEATS = 5
TARGET_N = 10**6
CURVE = [10**3, 10**4, 10**5, 10**6]
QUICK_CURVE = [10**3, 10**4]
REF_N = 3000


def exploration_trace(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """obs, act, lengths of an n-step random walk in the seeded 50-state deterministic world."""
    rng = np.random.default_rng(seed)
    T = rng.integers(0, WORLD_STATES, (N_ACTIONS, WORLD_STATES))
    E = np.arange(WORLD_STATES) % N_SYMBOLS
    rng.shuffle(E)
    act = rng.integers(0, N_ACTIONS, n)
    s = np.empty(n, dtype=np.int64)
    s[0] = rng.integers(WORLD_STATES)
    for t in range(1, n):
        s[t] = T[act[t - 1], s[t - 1]]
    act[-1] = -1
    return E[s], act, np.array([n])


def setup(n: int, method: str = "fast", variant: str = "cbf", k: int = K, seed: int = 0):
    """A callable clustering the n-step trace once (trace generation untimed)."""
    from statemerge.algorithms import smtc
    from statemerge.algorithms.smtc_fast import fast_cluster

    obs, act, lengths = exploration_trace(n, seed)

    def run_fast():
        tm: dict = {}
        labels = fast_cluster(obs, act, lengths, k, variant, timings=tm)
        tm["n_clusters"] = int(labels.max()) + 1
        tm["labels_sha"] = _digest(labels)
        return tm

    def run_ref():
        labels = smtc.cluster(obs, act, lengths, k, variant, method="reference")
        return {"n_clusters": int(labels.max()) + 1, "labels_sha": _digest(labels)}

    return run_fast if method == "fast" else run_ref


def _digest(labels: np.ndarray) -> str:
    import hashlib

    return hashlib.sha256(np.ascontiguousarray(labels, dtype=np.int64).tobytes()).hexdigest()[:16]


def run(quick: bool = False):
    from bench.harness import Section, fmt, md_table, measure

    curve = QUICK_CURVE if quick else CURVE
    rows = []
    results = {}
    for n in curve:
        m = measure("bench.bench_smtc:setup", {"n": n}, repeats=REPEATS, warmup=1)
        results[n] = m
        rows.append([f"{n:.0e}".replace("e+0", "e"), fmt(m.median), fmt(m.min), fmt(m.max),
                     f"{m.peak_rss_mib:.0f}", f"{m.info.get('n_candidates', 0):,}",
                     fmt(m.median / n * 1e6) + " us"])
    # growth exponent between consecutive sizes: log(t2/t1) / log(n2/n1)
    growth = []
    for a, b in zip(curve[:-1], curve[1:]):
        e = np.log(results[b].median / results[a].median) / np.log(b / a)
        growth.append(f"{a:.0e}->{b:.0e}: {e:.2f}".replace("e+0", "e"))
    ref = measure("bench.bench_smtc:setup", {"n": REF_N, "method": "reference"}, repeats=REPEATS, warmup=1)
    fast = measure("bench.bench_smtc:setup", {"n": REF_N}, repeats=REPEATS, warmup=1)
    same = ref.info["labels_sha"] == fast.info["labels_sha"]
    body_target = ""
    if not quick:
        t = results[TARGET_N]
        ok_t = t.median <= 10.0
        ok_m = t.peak_rss_mib <= 2048
        phases = ["suffix_array", "lcp_tree", "candidates", "kruskal"]
        tot = sum(t.info[p] for p in phases)
        prof = md_table(["phase", "seconds (last run)", "share"],
                        [[p, fmt(t.info[p]), f"{100 * t.info[p] / tot:.0f}%"] for p in phases])
        body_target = f"""
**Target N = 10^6, cbf, K = {K}:** median {fmt(t.median)} s (target <= 10 s: {"met" if ok_t else "**missed**"}),
peak RSS {t.peak_rss_mib:.0f} MiB (target <= 2048 MiB: {"met" if ok_m else "**missed**"}),
{t.info['n_candidates']:,} candidate edges (the reference would hold {TARGET_N * (TARGET_N - 1) // 2:.2e} pairs).

Where the time goes at N = 10^6 (phases of `smtc_fast.fast_cluster`):

{prof}
"""
    body = f"""
SMTC, variant cbf, K = {K}, on one random-exploration episode of a seeded {WORLD_STATES}-state deterministic
world ({N_ACTIONS} actions, {N_SYMBOLS} symbols, aliased percepts; `bench/bench_smtc.py`). Fast = suffix array of
the backward percept/action strings + LCP-interval tree + the provably sufficient candidate edges +
Kruskal by levels (`algorithms/smtc_fast.py`); it returns the reference's exact partition
(checked by the hypothesis property test `tests/test_smtc_fast.py`). Median of {REPEATS} runs after a
warm-up, each size in its own subprocess (peak RSS includes the trace and the interpreter).
{body_target}
**Speed-up over the reference at N = {REF_N}:** reference (full N x N Algorithm 1 matrix + Kruskal over all
{REF_N * (REF_N - 1) // 2:,} pairs) {fmt(ref.median)} s, {ref.peak_rss_mib:.0f} MiB; fast {fmt(fast.median)} s,
{fast.peak_rss_mib:.0f} MiB: **{ref.median / fast.median:.0f}x** faster;
identical labels: {"yes" if same else "**NO**"}.

Cost curve (fast, cbf):

{md_table(["N", "median s", "min s", "max s", "peak RSS MiB", "candidate edges", "per step"], rows)}

Growth exponent of the median time (1 = linear): {", ".join(growth)}.
"""
    return Section(title="SMTC: fast (suffix array + Kruskal) vs reference Algorithm 1", body=body, order=20)
