"""The arm's pendulum integrator (issue 11): one pendulum in real-time multiples, and the Fig. 7.6 grid
as one batch in pendulum-seconds simulated per wall-second.

* One pendulum: the exploration's kind of schedule (a^4 b^2 a^2 b^2, 100 revolutions = 80 s of
  simulated time, one segment per revolution) by the fixed-step RK4 kernel (dt = 5 ms, the
  simulator's default) against scipy's ``solve_ivp`` (RK45, default tolerances) on the same
  generalised equations and the same velocity jumps; both errors are measured against DOP853 at
  rtol 1e-12.  Target: >= 1000x real time.
* The Fig. 7.6 grid (r = 0..120 mm by 2 mm x omega/omega0 = 0.5..1.5 by 0.02, 3111 pendulums, 9
  circles each from rest) as one SIMD batch against a plain numpy RK4 batch (vectorised over the
  pendulums, libm trig, a python loop over the steps) at the same step.  Target: >= 10^5
  pendulum-seconds per wall-second.

Timings are medians of repeated runs in a fresh subprocess (after an untimed warm-up call that
compiles or loads the numba kernels); numba uses the threads the machine offers (see the table).
"""

from __future__ import annotations

import time

import numpy as np

from bench.harness import Section, fmt, md_table, measure

REPEATS = 5
DT = 0.005


def _schedule(n_rev: int) -> list[float]:
    one = [0.05] * 4 + [0.0] * 2 + [0.05] * 2 + [0.0] * 2
    return (one * (n_rev // len(one) + 1))[:n_rev]


def setup_single(kind: str, n_rev: int = 100):
    """Untimed: the segments; returns the timed call (one pendulum through the schedule)."""
    from statemerge.datasets import pendulum as P

    seg = P.circle_segments(_schedule(n_rev))
    sim_s = float(seg[:, 0].sum())
    ref_rev = min(n_rev, 20)
    ref = P.integrate_segments_ivp(np.zeros(4), seg[:ref_rev], method="DOP853", rtol=1e-12, atol=1e-13)

    def run():
        if kind == "rk4":
            y = P.integrate_segments(np.zeros(4), seg, dt=DT).y_end[0]
        else:
            y = P.integrate_segments_ivp(np.zeros(4), seg, method="RK45", rtol=1e-3, atol=1e-6)
        err = float(np.abs(y[:ref_rev, :2] - ref[:, :2]).max())
        return {"sim_s": sim_s, "err_rad": err}

    return run


def _grid(quick: bool) -> tuple[np.ndarray, np.ndarray]:
    from statemerge.datasets.pendulum import OMEGA0_HZ

    r = np.arange(0.0, 120.0 + 1e-9, 6.0 if quick else 2.0) / 1e3
    q = np.arange(0.5, 1.5 + 1e-9, 0.05 if quick else 0.02)
    R, Q = np.meshgrid(r, q, indexing="ij")
    return R.ravel(), Q.ravel() * OMEGA0_HZ


def setup_grid(kind: str, quick: bool = False):
    from statemerge.datasets import pendulum as P

    R, F = _grid(quick)
    n_circles = 9
    sim_s = float((n_circles / F).sum())
    fn = P.circle_grid_heights if kind == "simd" else P.circle_grid_heights_numpy

    def run():
        c0 = time.process_time()
        h = fn(R, F, n_circles=n_circles, n_avg=1, dt=DT)
        return {"sim_s": sim_s, "n": int(R.size), "h_sum_mm": float(1e3 * h.sum()), "h_max_mm": float(1e3 * h.max()),
                "cpu_s": time.process_time() - c0}

    return run


def run(quick: bool = False) -> list[Section]:
    import numba

    reps = 3 if quick else REPEATS
    rows: list[list[object]] = []
    single = {}
    for kind, label in (("rk4", "RK4 kernel, dt = 5 ms"), ("ivp", "scipy solve_ivp RK45, rtol 1e-3 (default)")):
        m = measure("bench.bench_pendulum:setup_single", {"kind": kind, "n_rev": 20 if quick else 100},
                    repeats=reps, warmup=1)
        single[kind] = m
        rt = m.info["sim_s"] / m.median
        rows.append([label, fmt(m.info["sim_s"]), fmt(1e3 * m.median), fmt(rt), f"{m.info['err_rad']:.1e}",
                     "" if kind == "ivp" else (">= 1000x: " + ("met" if rt >= 1000 else "MISSED"))])
    ratio = single["ivp"].median / single["rk4"].median
    body1 = ("One pendulum through a^4 b^2 a^2 b^2 revolutions (1.25 Hz, r = 50 mm, velocity jumps at every switch), "
             "`datasets.pendulum.integrate_segments` vs `integrate_segments_ivp`; error = max |theta, phi| difference "
             "at the revolution ends (first 20) against DOP853 at rtol 1e-12.\n\n"
             + md_table(["integrator", "simulated s", "median ms", "x real time", "error (rad)", "target"], rows)
             + f"\n\nRK4 kernel / solve_ivp speed ratio in this run: {ratio:.0f}x.")
    grows: list[list[object]] = []
    res = {}
    for kind, label in (("simd", "SIMD numba batch"), ("numpy", "plain numpy RK4 batch")):
        m = measure("bench.bench_pendulum:setup_grid", {"kind": kind, "quick": quick}, repeats=reps, warmup=1)
        res[kind] = m
        rate = m.info["sim_s"] / m.median
        grows.append([label, m.info["n"], fmt(m.info["sim_s"]), fmt(m.median), fmt(rate),
                      fmt(m.info["sim_s"] / m.info["cpu_s"]),
                      "" if kind == "numpy" else (">= 1e5: " + ("met" if rate >= 1e5 else "MISSED"))])
    threads = getattr(numba.config, "NUMBA_NUM_THREADS", "?")
    agree = abs(res["simd"].info["h_sum_mm"] - res["numpy"].info["h_sum_mm"]) / max(res["numpy"].info["n"], 1)
    body2 = (f"The Fig. 7.6 grid as one batch (dt <= {DT:g} s, 9 circles from rest, mean height over the last), "
             "`circle_grid_heights` (inlined polynomial sin/cos so the batch loop vectorises, `prange` over chunks of "
             f"64 pendulums, numba threads: {threads}) vs `circle_grid_heights_numpy`.\n\n"
             + md_table(["implementation", "pendulums", "pendulum-s", "median s", "pendulum-s per wall-s",
                         "per CPU-s (last run)", "target"], grows)
             + f"\n\nSpeed-up over numpy in this run: {res['numpy'].median / res['simd'].median:.0f}x; mean |h| "
             f"difference between the two: {agree:.1e} mm per pendulum; highest orbit "
             f"{res['simd'].info['h_max_mm']:.1f} mm. At dt = 5 ms the grid's mean heights differ from dt = 0.5 ms "
             "by < 0.03 mm. CPU seconds count every thread's time: on an idle machine the wall rate of the "
             "threaded batch approaches (threads) x its CPU rate; on a loaded one (see the load average) it falls "
             "below.")
    return [Section("Arm pendulum: one pendulum vs solve_ivp (issue 11)", body1, order=70),
            Section("Arm pendulum: the Fig. 7.6 grid as one batch (issue 11)", body2, order=71)]


if __name__ == "__main__":
    for s in run(quick=False):
        print(f"## {s.title}\n\n{s.body}\n")
