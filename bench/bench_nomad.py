"""The infrared grid robot's simulator (issue 10): simulator steps per second, one robot and a batch of 100.

A step = one IR reading of the 16-sensor ring (ray-cast against every wall, noise, saturation) plus one
action (a forward move checked for collision with the swept disc, or a noisy turn) per robot, in World A,
with uniformly random actions. Ours is the default ``NomadSim`` (numba loops over robots, rays and walls);
the baseline, measured in the same run, is the same simulator with ``backend="numpy"`` (the computation as
broadcast ``(robots, rays, walls)`` arrays, the reference implementation the tests compare with). Each
implementation runs in its own subprocess; median of the runs.

Targets (our choice): >= 20,000 steps/s for one robot, i.e. <= 50 us a step, below the cost of the
controller attached to it (a belief update and a policy choice in Python take tens of microseconds), so the
closed loop is never simulator-bound; and >= 500,000 robot-steps/s for a batch of 100, so a Monte Carlo
evaluation of many robots in lockstep (the closed-loop evaluation runs one robot per start state as a batch)
costs well under a second per million robot-steps.
"""

from __future__ import annotations

import numpy as np

from bench.harness import Section, fmt, md_table, measure

REPEATS = 5
TARGET_ONE = 20_000
TARGET_BATCH = 500_000


def setup(backend: str, n: int, steps: int, seed: int = 0):
    """A callable running ``steps`` read + step iterations for ``n`` robots in World A."""
    from statemerge.datasets.nomad import WORLDS, NomadSim, world_from_dict

    world = world_from_dict("A", WORLDS["A"])
    actions = np.random.default_rng(seed).integers(3, size=(steps, n))

    def run():
        sim = NomadSim(world, n, seed=seed, backend=backend)
        blocked = 0
        total = 0.0
        for k in range(steps):
            total += float(sim.read()[0, 0])
            blocked += int(sim.step(actions[k]).sum())
        return {"robot_steps": n * steps, "blocked": blocked, "checksum": total}

    return run


def setup_closed_loop(seed: int = 0):
    """A callable scoring the fully observable model with the four planners from all 12 start states."""
    from statemerge.datasets.nomad import WORLDS, world_from_dict
    from statemerge.datasets.nomad_eval import score_model, state_observer, true_model

    world = world_from_dict("A", WORLDS["A"])
    model = true_model(world)

    def run():
        got = score_model(world, model, state_observer(world, model), world.goal_state,
                          planners=["AP", "MLS", "Voting", "QMDP"], seed=seed)
        return {"actions": int(sum(int(v.sum()) for v in got.values()))}

    return run


def run(quick: bool = False) -> Section:
    sizes = {  # (ours steps, baseline steps) per batch size
        1: (2000, 500) if quick else (20000, 3000),
        100: (200, 50) if quick else (2000, 400),
    }
    rows: list[list[object]] = []
    rates: dict[tuple[str, int], float] = {}
    for n, (s_ours, s_base) in sizes.items():
        for backend, steps in (("numba", s_ours), ("numpy", s_base)):
            m = measure("bench.bench_nomad:setup", {"backend": backend, "n": n, "steps": steps}, repeats=REPEATS,
                        warmup=1)
            rate = n * steps / m.median
            rates[(backend, n)] = rate
            rows.append([("ours (numba)" if backend == "numba" else "baseline (numpy broadcast)"), n, steps,
                         fmt(m.median), fmt(steps / m.median), fmt(rate), f"{m.peak_rss_mib:.0f}"])
    for row, (backend, n) in zip(rows, [(b, n) for n in sizes for b in ("numba", "numpy")]):
        row.append(f"{rates[('numba', n)] / rates[('numpy', n)]:.1f}x" if backend == "numba" else "1x")
    cl = measure("bench.bench_nomad:setup_closed_loop", {}, repeats=REPEATS, warmup=1)
    one, batch = rates[("numba", 1)], rates[("numba", 100)]

    def verdict(x: float, target: float) -> str:
        return "met" if x >= target else "**missed**"

    body = f"""
Targets (our choice, see bench/bench_nomad.py): >= {TARGET_ONE:,} steps/s for one robot (<= 50 us a step,
below the cost of the controller attached to it) and >= {TARGET_BATCH:,} robot-steps/s for a batch of 100.
A step: one 16-ray IR reading and one random action per robot in World A. Median of {REPEATS} runs, each
implementation in its own subprocess; the baseline is the same simulator with its numpy-broadcast geometry,
in the same run.

{md_table(["implementation", "robots", "steps", "s (median)", "steps/s", "robot-steps/s", "peak RSS MiB",
           "speed-up vs baseline"], rows)}

One robot: {fmt(one)} steps/s, target {verdict(one, TARGET_ONE)}. Batch of 100: {fmt(batch)} robot-steps/s,
target {verdict(batch, TARGET_BATCH)}.

Closed loop (the "True" row of Table 5.6: the four planners with the fully observable model, 12 start states
as one batch, Q-learning included): {fmt(cl.median)} s (median of {REPEATS}).
"""
    return Section(title="Infrared grid robot simulator (World A)", body=body, order=60)
