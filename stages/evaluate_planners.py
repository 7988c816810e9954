"""Evaluation stage: the four planners of thesis 3.3 run closed loop in a true benchmark world.

Input: one or more learned models (MODEL tables; the input gathers, so one artifact can score the 7 SMTC
variants of a (world, trial) together). Each model's observation/action labels are matched to the world's
percept numbers / action labels (see algorithms/evaluation.py). Output: ROWS, one row per
(model, planner), with ``learner`` = the ``learner`` param formatted with the model's sweep coordinates
(e.g. ``"smtc_{variant}"`` -> ``smtc_cbf``). Ties in every planner's argmax are broken at random (seeded by
``seed``) unless ``ties = "lowest"``.
"""

from __future__ import annotations

from typing import Any

from statemerge.algorithms.pomdp import from_table, to_table
from statemerge.datasets.benchmark_worlds import make_world
from statemerge.pipeline import Input, Item, Param, ParamError, Table, stage
from statemerge.schemas.benchmark import ROWS
from statemerge.schemas.model import MODEL
from statemerge.stages._benchmark import planner_params, score_models


def learner_name(template: str, coords: dict[str, Any]) -> str:
    """``template`` formatted with the sweep coordinates of the model (``{variant}`` etc.)."""
    try:
        return template.format(**coords)
    except (KeyError, IndexError, ValueError) as exc:
        raise ParamError(f"learner name {template!r} cannot be formatted with coordinates {coords}: {exc}") from None


def _example() -> tuple[dict[str, Any], dict[str, Any]]:
    m = to_table(make_world("harder4_al").model)
    return {"model": [Item({"variant": "c"}, m)]}, {"world": "harder4_al", "learner": "smtc_{variant}"}


@stage(
    name="evaluate_planners",
    kind="evaluation",
    inputs={"model": Input(MODEL, many=True, doc="learned model(s)")},
    params=[Param("learner", str, default="learner", doc="learner name; may use the model's coordinates, "
                                                          "e.g. 'smtc_{variant}'"),
            Param("trial", int, default=0, ge=0, doc="trial index written to the rows"), *planner_params()],
    outputs={"rows": Table(ROWS)},
    example=_example,
)
def evaluate_planners(model: list[Item], *, learner: str, world: str, trial: int, planners: list[str],
                      q_method: str, depth_limit: int, seed: int, rollouts: int, ties: str) -> dict[str, Any]:
    """Score AP, MLS, Voting and QMDP with each given model in the true world (mean over start states)."""
    models = [(learner_name(learner, it.coords), from_table(it.value)) for it in model]
    return {"rows": score_models(models, world=world, trial=trial, planners=planners, q_method=q_method,
                                 depth_limit=depth_limit, seed=seed, rollouts=rollouts, ties=ties)}
