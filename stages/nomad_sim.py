"""Source stage: a random-action run of the infrared grid robot (thesis 4.4.1, 5.4), logged as a robot-style MCAP.

The log (datasets/nomad.py :func:`~statemerge.datasets.nomad.nomad_log`): one ``sensor_msgs/msg/Range`` channel
per IR sensor, ``/ir/00`` .. ``/ir/15`` (metres, +inf beyond range), and the ``/action`` JSON channel. Read it
back with the ingest mapping ``[sources.nomad]`` (ir00..ir15 in inches). The pose and the discrete state go
to the ``truth`` table only (TRUTH: ``state`` = the nearest grid pose, ``x_in``, ``y_in``, ``heading_deg``, and
the drift from that grid pose, ``pos_err_in`` and ``heading_err_deg``).

Worlds are polygons in config: ``worlds = "@worlds.nomad"`` (a table of ``{vertices, obstacles, start, goal}``,
inches and degrees) and ``world = "A"`` picks one; without ``worlds`` the built-in Worlds A and B are used.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import polars as pl

from statemerge.datasets.nomad import (
    ROBOT_PARAMS,
    WORLD_PARAMS,
    explore,
    load_world,
    nomad_log,
    robot_from_params,
    step_times_ns,
)
from statemerge.pipeline import Mcap, Param, Table, stage
from statemerge.schemas.trace import TRUTH


@stage(
    name="nomad_sim",
    kind="source",
    params=[*WORLD_PARAMS,
            Param("steps", int, default=200, ge=1, le=200_000, doc="random-action steps (200 in 5.4, 500 in 4.4.1)"),
            Param("seed", int, default=0, ge=0, doc="seed of the simulator's noise and of the action choices"),
            *ROBOT_PARAMS],
    outputs={"log": Mcap(), "truth": Table(TRUTH)},
    example=lambda: ({}, {"world": "A", "steps": 12, "seed": 1}),
)
def nomad_sim(*, world: str, worlds: dict[str, Any], steps: int, seed: int, **robot: Any) -> dict[str, Any]:
    """Random actions of the 16-IR grid robot from the world's start pose: Range-per-sensor MCAP + truth."""
    rp = robot_from_params(robot)
    w = load_world(world, worlds, rp)
    run = explore(w, steps, seed=seed, robot=rp)
    truth = pl.DataFrame({
        "episode": np.zeros(steps, dtype=np.int32), "step": np.arange(steps, dtype=np.int32),
        "t_ns": step_times_ns(steps), "state": run.state.astype(np.int32),
        "x_in": run.x_in, "y_in": run.y_in, "heading_deg": run.heading_deg,
        "pos_err_in": run.pos_err_in, "heading_err_deg": run.heading_err_deg,
    })
    meta = {"world": world, "seed": str(seed), "steps": str(steps)}
    return {"log": nomad_log(run, rp, meta), "truth": truth}
