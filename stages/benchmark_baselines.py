"""Baselines of the benchmark tables: the true model's planners (Table 5.5) and random actions.

* ``benchmark_true_model`` (source): the true POMDP of a world as a MODEL table.
* ``true_model_baseline`` (evaluation): the four planners given the true model, ``trials`` times (the
  trials differ only in the seed of Q-learning, of the random ties and of AP's random actions), as ROWS with
  learner ``learner`` (default "true"; e.g. "true_lowest" for a run with ``ties = "lowest"``).
* ``random_baseline`` (evaluation): uniformly random actions. ROWS with learner "random" (simulated: each
  trial = one run from every start state, averaged, as for a learner) and one row with learner
  "random_exact", trial -1 (the expectation, by solving the linear system of the random walk).
"""

from __future__ import annotations

import numpy as np
import polars as pl

from statemerge.algorithms.evaluation import random_baseline_exact, random_baseline_sim
from statemerge.algorithms.pomdp import to_table
from statemerge.datasets.benchmark_worlds import WORLD_NAMES, make_world
from statemerge.pipeline import Param, Table, stage
from statemerge.schemas.benchmark import ROWS
from statemerge.schemas.model import MODEL
from statemerge.stages._benchmark import ROW_SCHEMA as _ROW_SCHEMA
from statemerge.stages._benchmark import WORLD as _WORLD
from statemerge.stages._benchmark import planner_params, score_models


@stage(name="benchmark_true_model", kind="source", params=[_WORLD], outputs={"model": Table(MODEL)},
       example=lambda: ({}, {"world": "gold6_na"}))
def benchmark_true_model(*, world: str) -> dict:
    """The true POMDP of a benchmark world (labels: percepts "1".."P", actions "a1"..)."""
    return {"model": to_table(make_world(world).model)}


@stage(
    name="true_model_baseline",
    kind="evaluation",
    params=[Param("learner", str, default="true", doc="learner name written to the rows"), *planner_params(),
            Param("trials", int, default=10, ge=1, doc="trials (seeds seed..seed+trials-1)")],
    outputs={"rows": Table(ROWS)},
    example=lambda: ({}, {"world": "hard4_al", "trials": 2}),
)
def true_model_baseline(*, learner: str, world: str, planners: list, q_method: str, depth_limit: int, seed: int,
                        rollouts: int, ties: str, trials: int) -> dict:
    """The four planners with the true POMDP (thesis Table 5.5), as rows of trials 0..trials-1."""
    m = make_world(world).model
    parts = [score_models([(learner, m)], world=world, trial=k, planners=planners, q_method=q_method,
                          depth_limit=depth_limit, seed=seed + k, rollouts=rollouts, ties=ties)
             for k in range(trials)]
    return {"rows": pl.concat(parts)}


@stage(
    name="random_baseline",
    kind="evaluation",
    params=[_WORLD, Param("trials", int, default=10, ge=1, doc="simulated trials"),
            Param("seed", int, default=0, ge=0),
            Param("moves_only", bool, default=False,
                  doc="Gold worlds: choose only among the two moves (the thesis's random agent seems to)")],
    outputs={"rows": Table(ROWS)},
    example=lambda: ({}, {"world": "easy4_na", "trials": 3}),
)
def random_baseline(*, world: str, trials: int, seed: int, moves_only: bool) -> dict:
    """Random actions: exact expectation (linear system) and ``trials`` simulated trials."""
    w = make_world(world)
    acts = [0, 1] if moves_only else None
    exact = random_baseline_exact(w.model, w.goal, actions=acts)
    # a stream per world, so that worlds sharing a transition diagram (NA/AL) get independent samples
    world_seed = int(np.random.SeedSequence([seed, WORLD_NAMES.index(world)]).generate_state(1)[0])
    sim = random_baseline_sim(w.model, w.goal, seed=world_seed, rollouts=trials, actions=acts)
    name = "random_moves" if moves_only else "random"
    rows = pl.DataFrame({
        "world": [world] * (trials + 1),
        "learner": [name] * trials + [name + "_exact"],
        "planner": ["Random"] * (trials + 1),
        "trial": list(range(trials)) + [-1],
        "reward": list(np.asarray(sim, dtype=float)) + [exact],
    }, schema=_ROW_SCHEMA)
    return {"rows": rows}
