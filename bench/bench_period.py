"""Period search (thesis Algorithm 3, LEARNDISCRETEHMM's search) on compass traces.

Issue 6 target: N = 1500 in <= 50 ms (the thesis needed 39 s in Matlab 5.3 on a 500 MHz Pentium III
for the whole HMM build; that number is the thesis's, quoted, not measured here), and a figure for
N = 10^5. The N = 1500 traces are simulated wall-following runs (datasets/wallfollow.py, the thesis
settings: office5 at 9 cm/s / 290 ms, office3 at 13 cm/s / 100 ms, 1400 steps). The N = 10^5 traces
are synthetic compass loops (one counter-clockwise revolution per loop, run lengths drawn at random,
5 % flicker): many short loops (period 424, the thesis's L, n = 235) and the worst case of the
bounded search, few long loops (period 28,571, n = 3, 8,334 candidate periods).
"""

from __future__ import annotations

import numpy as np

from bench.harness import Section, fmt, md_table, measure

REPEATS = 7


def synthetic_loops(period: int, n: int, seed: int = 0, flicker: float = 0.05) -> np.ndarray:
    """(n,) compass symbols: a loop of ``period`` steps through N, NW, W, ..., NE, repeated, with flicker."""
    rng = np.random.default_rng(seed)
    w = rng.uniform(0.5, 1.5, 8)
    lens = np.floor(w / w.sum() * period).astype(int)
    lens[-1] += period - lens.sum()
    base = np.repeat((-np.arange(8)) % 8, lens)
    o = np.resize(base, n)
    f = rng.random(n) < flicker
    o[f] = (o[f] + rng.choice([-1, 1], int(f.sum()))) % 8
    return o.astype(np.int64)


def setup(kind: str, n: int, period: int = 0, world: str = "office5", speed: str = "v9"):
    """Untimed: make the trace; returns the timed call (the whole search incl. the counter)."""
    from statemerge.algorithms.period import period_search

    if kind == "sim":
        from statemerge.datasets.wallfollow import simulate

        r = simulate(world, n, seed=1, speed=speed)
        obs = r.compass
        true = r.mean_loop_period(0, n)
    else:
        obs = synthetic_loops(period, n)
        true = float(period)

    def run():
        res = period_search(obs)
        return {"L": res.period, "true": true, "n": res.n_loops, "lags": len(res.lags), "C": res.count}

    return run


CASES = [
    ("simulated office5, v9 (thesis 6.6)", {"kind": "sim", "n": 1500, "world": "office5", "speed": "v9"}),
    ("simulated office3, v13 (thesis 6.8)", {"kind": "sim", "n": 1400, "world": "office3", "speed": "v13"}),
    ("synthetic, period 424", {"kind": "syn", "n": 10**5, "period": 424}),
    ("synthetic, period 28571 (3.5 loops)", {"kind": "syn", "n": 10**5, "period": 28571}),
]


def run(quick: bool = False) -> Section:
    rows = []
    for label, kw in CASES:
        if quick and kw["n"] > 10**4 and kw.get("period", 0) > 10**4:
            continue
        m = measure("bench.bench_period:setup", kw, repeats=3 if quick else REPEATS, warmup=1)
        i = m.info
        target = "<= 50 ms: " + ("met" if m.median <= 0.05 else "MISSED") if kw["n"] <= 2000 else ""
        rows.append([label, kw["n"], i["C"], i["n"], i["lags"], i["L"], fmt(i["true"], 4),
                     f"{100 * (i['L'] / i['true'] - 1):+.2f} %", fmt(1e3 * m.median), target])
    body = (
        "`algorithms.period.period_search` (direction counter, bounds N/(n+1)..N/n, D(l) of Algorithm 3 for "
        "every candidate l, argmin), median of the runs in a fresh subprocess (`python -m bench.run_all`).\n"
        "The true period of a simulated run is its mean steps per loop from the ground-truth arc length.\n\n"
        + md_table(["trace", "N", "C", "n loops", "candidates", "L found", "true period", "L error",
                    "median ms", "target"], rows)
        + "\n\nFor comparison (thesis 6.6, quoted): building the HMM from 1,500 observations took 39 s in Matlab "
        "5.3 on a 500 MHz Pentium III."
    )
    return Section("Period search (thesis Algorithm 3)", body, order=60)


if __name__ == "__main__":
    print(run(quick=False).body)
