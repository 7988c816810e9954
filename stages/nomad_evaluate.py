"""Evaluation stage: learned models drive the infrared grid robot in closed loop (thesis 5.4, Table 5.6).

Inputs: one or more learned models (MODEL tables; the input gathers, so one artifact scores the 7 SMTC
variants of a trial) and the training trace's k-means codebook (CODEBOOK). The robot is placed at every grid
state of the world in turn (a batch, one robot per start state); each step every live IR vector is quantized
with the training codebook (no refitting), the belief over the model's states is updated
(``BeliefFilter(model, reset="condition")``) and the planner (AP, MLS, Voting, QMDP; ties broken at random)
picks the next action, until the robot reaches the goal pose or has taken ``max_actions`` actions.

The goal percept of a learned model is the codebook symbol of the (noise-free) reading at the goal pose --
the percept the goal produced in training (the thesis's goal-as-percept rule of 5.3).

Output: RUNS (schemas/nomad.py), one row per (model, planner, start state), reward
``gamma ** (actions + reward_offset)``; ``learner`` = the ``learner`` param formatted with the model's sweep
coordinates (``"smtc_{variant}"`` -> ``smtc_cbf``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import polars as pl

from statemerge.algorithms.pomdp import POMDP, from_table
from statemerge.algorithms.quantize import Codebook
from statemerge.datasets.nomad import ROBOT_PARAMS, WORLD_PARAMS, load_world, robot_from_params
from statemerge.datasets.nomad_eval import PROTOCOL_PARAMS, example_codebook, score_learned
from statemerge.pipeline import Input, InputError, Item, Param, ParamError, Table, stage
from statemerge.schemas.codebook import CODEBOOK
from statemerge.schemas.model import MODEL
from statemerge.schemas.nomad import RUNS


def read_codebook(table: pl.DataFrame) -> Codebook:
    try:
        return Codebook.from_table(table)
    except ValueError as exc:
        raise InputError(str(exc)) from None


def learner_name(template: str, coords: dict[str, Any]) -> str:
    try:
        return template.format(**coords)
    except (KeyError, IndexError, ValueError) as exc:
        raise ParamError(f"learner name {template!r} cannot be formatted with coordinates {coords}: {exc}") from None


def _example() -> tuple[dict[str, Any], dict[str, Any]]:
    from statemerge.algorithms.pomdp import to_table
    from statemerge.datasets.nomad import WORLDS, explore, world_from_dict

    w = world_from_dict("A", WORLDS["A"])
    run = explore(w, 30, seed=0)
    q = example_codebook(run.ir, 4)
    S, O = 3, 4
    m = POMDP(T=np.full((3, S, S), 1.0 / S), E=np.full((S, O), 1.0 / O), pi=np.full(S, 1.0 / S),
              action_labels=["forward", "turn_left", "turn_right"], obs_labels=["0", "1", "2", "3"])
    return ({"model": [Item({"variant": "c"}, to_table(m))], "codebook": q.to_table()},
            {"learner": "smtc_{variant}", "planners": ["QMDP"], "max_actions": 3})


@stage(
    name="nomad_evaluate",
    kind="evaluation",
    inputs={"model": Input(MODEL, many=True, doc="learned model(s)"),
            "codebook": Input(CODEBOOK, doc="the k-means codebook of the training trace")},
    params=[Param("learner", str, default="learner", doc="learner name; may use the model's coordinates, "
                                                          "e.g. 'smtc_{variant}'"),
            *WORLD_PARAMS, *PROTOCOL_PARAMS, *ROBOT_PARAMS],
    outputs={"runs": Table(RUNS)},
    example=_example,
)
def nomad_evaluate(model: list[Item], codebook: pl.DataFrame, *, learner: str, world: str, worlds: dict[str, Any],
                   **params: Any) -> dict[str, Any]:
    """Closed loop in the simulator: live IR -> codebook symbol -> belief on the learned model -> planner."""
    w = load_world(world, worlds, robot_from_params(params))
    cb = read_codebook(codebook)
    parts = [score_learned(w, learner_name(learner, it.coords), from_table(it.value), cb, params) for it in model]
    return {"runs": pl.concat(parts)}
