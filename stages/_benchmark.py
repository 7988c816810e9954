"""Helpers shared by the benchmark evaluation stages (evaluate_planners, true_model_baseline): the planner
params, declared once, and the scoring of models into ROWS.

Kept apart from ``stages/_shared.py`` on purpose: code versions hash every module a stage imports, so the
learner stages (which import ``_shared``) do not depend on the planners, the evaluator or the worlds, and an
edit to the planners invalidates only evaluation artifacts.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import polars as pl

from statemerge.algorithms.evaluation import evaluate_model
from statemerge.algorithms.planners import PLANNERS, TIES
from statemerge.algorithms.pomdp import POMDP
from statemerge.datasets.benchmark_worlds import WORLD_NAMES, make_world
from statemerge.pipeline import Param

__all__ = ["planner_params", "score_models", "ROW_SCHEMA", "WORLD"]

ROW_SCHEMA = {"world": pl.String, "learner": pl.String, "planner": pl.String, "trial": pl.Int32,
              "reward": pl.Float64}

WORLD = Param("world", str, default="easy4_na", choices=WORLD_NAMES, doc="the true world the planners act in")


def _check_planners(value: list[Any]) -> None:
    bad = [p for p in value if p not in PLANNERS]
    if bad or not value:
        raise ValueError(f"planners must be a non-empty list drawn from {list(PLANNERS)}")


def planner_params() -> list[Param]:
    """The params of a closed-loop evaluation of the planners in a benchmark world."""
    return [
        WORLD,
        Param("planners", list, default=list(PLANNERS), check=_check_planners),
        Param("q_method", str, default="qlearning", choices=("qlearning", "value_iteration"),
              doc="Q of the underlying MDP: thesis Q-learning (eta 0.1, gamma 0.9, 1000 sweeps) or exact"),
        Param("depth_limit", int, default=6, ge=1,
              doc="AP's iterative-deepening depth limit (6 is FITTED: chosen because it reproduces Table 5.5)"),
        Param("seed", int, default=0, ge=0,
              doc="seeds Q-learning, the planners' random ties and AP's random actions"),
        Param("rollouts", int, default=1, ge=1,
              doc="runs per start state (repeated only when a run used a random action)"),
        Param("ties", str, default="random", choices=TIES,
              doc="how every planner's argmax breaks ties: uniformly at random (seeded) or the lowest index"),
    ]


def score_models(models: Sequence[tuple[str, POMDP]], *, world: str, trial: int, planners: Sequence[str],
                 q_method: str, depth_limit: int, seed: int, rollouts: int, ties: str) -> pl.DataFrame:
    """ROWS (world, learner, planner, trial, reward) for (learner name, POMDP) pairs scored in ``world``."""
    w = make_world(world)
    rows: dict[str, list[Any]] = {k: [] for k in ROW_SCHEMA}
    for name, model in models:
        got = evaluate_model(w.model, w.goal, str(w.goal_percept), model, planners=tuple(planners),
                             q_method=q_method, depth_limit=depth_limit, seed=seed, rollouts=rollouts, ties=ties)
        for p in planners:
            rows["world"].append(world)
            rows["learner"].append(name)
            rows["planner"].append(p)
            rows["trial"].append(trial)
            rows["reward"].append(got[p])
    return pl.DataFrame(rows, schema=ROW_SCHEMA)
