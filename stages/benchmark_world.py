"""Source stage: a random-exploration trace of one of the 14 benchmark worlds, logged as MCAP.

The log uses the shared writer's discrete-trace conventions (datasets/mcap_writer.py: /episode,
/percept with the percept number 1..P as ``symbol``, /action with the label "a1"..; a null label on the
goal step that ends an episode) and is read back by ``ingest`` with ``mapping = "@sources.benchmark"``.
The true state of every step goes only to the separate ``truth`` table (schema TRUTH, 0-based index), and
the trace's goal visits to ``exploration`` (schema EXPLORATION, ground truth as well).

``protocol`` (see ``datasets/benchmark_worlds.py``): ``"episodic"`` logs each restart after the goal as a new
episode; ``"single"`` logs the thesis's one sequence of ``steps`` observations, restarts unmarked.
"""

from __future__ import annotations

import numpy as np
import polars as pl

from statemerge.datasets.benchmark_worlds import PROTOCOLS, WORLD_NAMES, make_world, sample_exploration
from statemerge.datasets.mcap_writer import discrete_trace_mcap
from statemerge.pipeline import Mcap, Param, Table, stage
from statemerge.schemas.benchmark import EXPLORATION
from statemerge.schemas.trace import TRUTH


def trace_tables(world: str, steps: int, seed: int, restart: str, period_ms: int, protocol: str = "episodic"):
    """(episode, step, t_ns, action labels, obs, state) arrays of one exploration trace."""
    w = make_world(world)
    tr = sample_exploration(w, steps=steps, seed=seed, restart=restart, protocol=protocol)
    episode = np.repeat(np.arange(len(tr.lengths), dtype=np.int32), tr.lengths)
    starts = np.concatenate([[0], np.cumsum(tr.lengths)[:-1]])
    step = (np.arange(len(tr.obs)) - np.repeat(starts, tr.lengths)).astype(np.int32)
    t_ns = np.arange(len(tr.obs), dtype=np.int64) * int(period_ms) * 1_000_000
    labels = [None if a < 0 else w.model.action_labels[int(a)] for a in tr.act]
    return episode, step, t_ns, labels, tr.obs.astype(np.int32), tr.states.astype(np.int32)


@stage(
    name="benchmark_world",
    kind="source",
    params=[
        Param("world", str, default="easy4_na", choices=WORLD_NAMES, doc="benchmark world (thesis 5.3)"),
        Param("steps", int, default=200, ge=1, le=1_000_000, doc="steps logged (thesis: 200)"),
        Param("seed", int, default=0, ge=0),
        Param("restart", str, default="nongoal", choices=("nongoal", "uniform"),
              doc="where an episode starts after the goal: a uniformly random non-goal state, or any state"),
        Param("period_ms", int, default=1000, ge=1, doc="control period of the log, ms"),
        Param("protocol", str, default="episodic", choices=PROTOCOLS,
              doc="episodic: a restart after the goal starts a new logged episode; single: one sequence "
                  "(the thesis's), restarts unmarked"),
    ],
    outputs={"log": Mcap(), "truth": Table(TRUTH), "exploration": Table(EXPLORATION)},
    example=lambda: ({}, {"world": "hard4_al", "steps": 20}),
)
def benchmark_world(*, world: str, steps: int, seed: int, restart: str, period_ms: int, protocol: str) -> dict:
    """Random exploration of a benchmark world (uniform actions, restart after the goal) as an MCAP log."""
    episode, step, t_ns, labels, obs, state = trace_tables(world, steps, seed, restart, period_ms, protocol)
    log = discrete_trace_mcap(episode.tolist(), t_ns.tolist(), labels, obs.tolist(),
                              metadata={"simulator": "benchmark_world", "world": world, "seed": str(seed),
                                        "steps": str(steps), "restart": restart, "protocol": protocol})
    truth = pl.DataFrame({"episode": episode, "step": step, "t_ns": t_ns, "state": state})
    goal = make_world(world).goal
    exploration = pl.DataFrame({"world": [world], "trial": [seed], "steps": [steps],
                                "episodes": [int(episode.max()) + 1], "goal_visits": [int((state == goal).sum())]},
                               schema={"world": pl.String, "trial": pl.Int32, "steps": pl.Int32,
                                       "episodes": pl.Int32, "goal_visits": pl.Int32})
    return {"log": log, "truth": truth, "exploration": exploration}
