"""Evaluation stage: the four planners of thesis 3.3 run closed loop in a true benchmark world.

Input: one or more learned models (MODEL tables; the input gathers, so one artifact can score the 7 SMTC
variants of a (world, trial) together). Each model's observation/action labels are matched to the world's
percept numbers / action labels (see algorithms/evaluation.py). Output: ROWS, one row per
(model, planner), with ``learner`` = the ``learner`` param formatted with the model's sweep coordinates
(e.g. ``"smtc_{variant}"`` -> ``smtc_cbf``).
"""

from __future__ import annotations

import polars as pl

from statemerge.algorithms.evaluation import evaluate_model
from statemerge.algorithms.planners import PLANNERS
from statemerge.algorithms.pomdp import from_table
from statemerge.datasets.benchmark_worlds import WORLD_NAMES, make_world
from statemerge.pipeline import Input, Item, Param, ParamError, Table, stage
from statemerge.schemas.benchmark import ROWS
from statemerge.schemas.model import MODEL


def _check_planners(value: list) -> None:
    bad = [p for p in value if p not in PLANNERS]
    if bad or not value:
        raise ValueError(f"planners must be a non-empty list drawn from {list(PLANNERS)}")


def learner_name(template: str, coords: dict) -> str:
    """``template`` formatted with the sweep coordinates of the model (``{variant}`` etc.)."""
    try:
        return template.format(**coords)
    except (KeyError, IndexError, ValueError) as exc:
        raise ParamError(f"learner name {template!r} cannot be formatted with coordinates {coords}: {exc}") from None


def score_models(models: list[tuple[str, object]], *, world: str, trial: int, planners: list[str], q_method: str,
                 depth_limit: int, seed: int, rollouts: int) -> pl.DataFrame:
    """ROWS for (learner name, POMDP) pairs scored in ``world``."""
    w = make_world(world)
    rows: dict[str, list] = {"world": [], "learner": [], "planner": [], "trial": [], "reward": []}
    for name, model in models:
        got = evaluate_model(w.model, w.goal, str(w.goal_percept), model, planners=tuple(planners),
                             q_method=q_method, depth_limit=depth_limit, seed=seed, rollouts=rollouts,
                             ties="lowest")
        for p in planners:
            rows["world"].append(world)
            rows["learner"].append(name)
            rows["planner"].append(p)
            rows["trial"].append(trial)
            rows["reward"].append(got[p])
    return pl.DataFrame(rows, schema={"world": pl.String, "learner": pl.String, "planner": pl.String,
                                      "trial": pl.Int32, "reward": pl.Float64})


def _example() -> tuple[dict, dict]:
    from statemerge.algorithms.pomdp import to_table

    m = to_table(make_world("harder4_al").model)
    return {"model": [Item({"variant": "c"}, m)]}, {"world": "harder4_al", "learner": "smtc_{variant}"}


PARAMS = [
    Param("world", str, default="easy4_na", choices=WORLD_NAMES, doc="the true world the planners act in"),
    Param("trial", int, default=0, ge=0, doc="trial index written to the rows"),
    Param("planners", list, default=list(PLANNERS), check=_check_planners),
    Param("q_method", str, default="qlearning", choices=("qlearning", "value_iteration"),
          doc="Q of the underlying MDP: thesis Q-learning (eta 0.1, gamma 0.9, 1000 sweeps) or exact"),
    Param("depth_limit", int, default=6, ge=1, doc="AP's iterative-deepening depth limit (6: Table 5.5)"),
    Param("seed", int, default=0, ge=0, doc="seeds Q-learning and AP's random actions"),
    Param("rollouts", int, default=1, ge=1,
          doc="runs per start state (repeated only when a run used a random action)"),
]


@stage(
    name="evaluate_planners",
    kind="evaluation",
    inputs={"model": Input(MODEL, many=True, doc="learned model(s)")},
    params=[Param("learner", str, default="learner", doc="learner name; may use the model's coordinates, "
                                                          "e.g. 'smtc_{variant}'"), *PARAMS],
    outputs={"rows": Table(ROWS)},
    example=_example,
)
def evaluate_planners(model: list[Item], *, learner: str, world: str, trial: int, planners: list, q_method: str,
                      depth_limit: int, seed: int, rollouts: int) -> dict:
    """Score AP, MLS, Voting and QMDP with each given model in the true world (mean over start states)."""
    models = [(learner_name(learner, it.coords), from_table(it.value)) for it in model]
    return {"rows": score_models(models, world=world, trial=trial, planners=planners, q_method=q_method,
                                 depth_limit=depth_limit, seed=seed, rollouts=rollouts)}
