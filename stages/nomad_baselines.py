"""Evaluation stage: the baselines of Table 5.6 in the infrared grid robot's closed loop (thesis 5.4).

Four kinds of rows, each with the same protocol as ``nomad_evaluate`` (same start states, action budget,
reward, planners with random tie-breaking):

* ``true``: the planners given the fully observable model of the world (one state per grid pose,
  noise-free transitions, each state emitting its own label; the robot observes its true grid pose) -- the
  thesis's last row, the ceiling of planning.
* ``uninformed``: :class:`~statemerge.algorithms.baselines.Uninformed` fitted on the quantized training trace
  (uniform T, E, pi over ``k`` states, the trace's labels), observed through the codebook like a learned
  model. Its planners act at random; a learned cell that does not beat it shows no learning.
* ``percept_as_state``: :class:`~statemerge.algorithms.baselines.PerceptAsState`, one state per k-means symbol
  with transitions counted from the trace -- a model with no hidden state at all. Where a learner does not
  beat it, it has learned no hidden state. (With as many symbols used as the learners' K, SMTC's K-1 cuts of
  its spanning tree are exactly the edges between different symbols, so SMTC c/cb/cf/cbf learn this model.)
* ``random``: uniformly random actions, ``random_runs`` runs from every start state (planner "Random", runs
  0..random_runs-1). The thesis pooled 55 random runs, 5 for each of its 11 rows: 11 per trial over 5 trials.
"""

from __future__ import annotations

from typing import Any

import polars as pl

from statemerge.algorithms.baselines import PerceptAsState, Uninformed
from statemerge.algorithms.quantize import Codebook
from statemerge.datasets.nomad import ROBOT_PARAMS, WORLD_PARAMS, load_world, robot_from_params
from statemerge.datasets.nomad_eval import (
    PROTOCOL_PARAMS,
    example_codebook,
    random_runs,
    runs_frame,
    score_learned,
    score_model,
    state_observer,
    true_model,
)
from statemerge.pipeline import Input, InputError, Param, Table, stage
from statemerge.schemas.codebook import CODEBOOK
from statemerge.schemas.nomad import RUNS
from statemerge.schemas.trace import TRACE
from statemerge.stages._shared import read_trace


def _example() -> tuple[dict[str, Any], dict[str, Any]]:
    from statemerge.datasets.nomad import ACTIONS, WORLDS, explore, world_from_dict

    w = world_from_dict("A", WORLDS["A"])
    run = explore(w, 30, seed=0)
    cols = [f"ir{i:02d}" for i in range(16)]
    q = example_codebook(run.ir, 4)
    trace = pl.DataFrame({"episode": [0] * 30, "step": list(range(30)), "t_ns": [i * 10**9 for i in range(30)],
                          "action": [ACTIONS[a] for a in run.action], "obs": q.transform(run.ir), "reward": [None] * 30,
                          **{c: run.ir[:, i] for i, c in enumerate(cols)}},
                         schema_overrides={"episode": pl.Int32, "step": pl.Int32, "obs": pl.Int32,
                                           "reward": pl.Float64})
    return ({"trace": trace, "codebook": q.to_table()},
            {"k": 3, "random_runs": 2, "planners": ["AP", "QMDP"], "max_actions": 4})


@stage(
    name="nomad_baselines",
    kind="evaluation",
    inputs={"trace": Input(TRACE, doc="the quantized training trace (labels of the uninformed model)"),
            "codebook": Input(CODEBOOK, doc="its k-means codebook")},
    params=[*WORLD_PARAMS, *PROTOCOL_PARAMS,
            Param("k", int, default=12, ge=1, doc="states of the uninformed model (the learners' K)"),
            Param("random_runs", int, default=11, ge=1, doc="random-action runs from every start state"),
            *ROBOT_PARAMS],
    outputs={"runs": Table(RUNS)},
    example=_example,
)
def nomad_baselines(trace: pl.DataFrame, codebook: pl.DataFrame, *, world: str, worlds: dict[str, Any], k: int,
                    **params: Any) -> dict[str, Any]:
    """Rows "true" (fully observable model), "uninformed" (uniform model), "percept_as_state" (no hidden state)
    and "random" (random actions)."""
    n_random = params.pop("random_runs")
    robot = robot_from_params(params)
    w = load_world(world, worlds, robot)
    try:
        cb = Codebook.from_table(codebook)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    trial, gamma, offset = params["trial"], params["gamma"], params["reward_offset"]
    tm = true_model(w)
    got = score_model(w, tm, state_observer(w, tm), w.goal_state, planners=params["planners"], seed=params["seed"],
                      max_actions=params["max_actions"], q_method=params["q_method"],
                      depth_limit=params["depth_limit"], gamma=gamma, robot=robot)
    parts = [runs_frame(w, "true", p, trial, 0, got[p], gamma, offset) for p in params["planners"]]
    rows = read_trace(trace)
    parts.append(score_learned(w, "uninformed", Uninformed(k).fit(rows.trace).model_, cb, params))
    parts.append(score_learned(w, "percept_as_state", PerceptAsState().fit(rows.trace).model_, cb, params))
    rand = random_runs(w, n_random, seed=params["seed"], max_actions=params["max_actions"], robot=robot)
    parts += [runs_frame(w, "random", "Random", trial, r, rand[r], gamma, offset) for r in range(n_random)]
    return {"runs": pl.concat(parts)}
