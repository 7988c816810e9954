"""Learner stage (baseline): the uninformed model -- uniform T, E and pi with the trace's sizes and labels.

A thin adapter over :class:`statemerge.algorithms.baselines.Uninformed`. Evaluated like any learned model (the
same goal percept, every planner), it shows the score of a model that learned nothing: under random ties its
planners act at random.
"""

from __future__ import annotations

from typing import Any

import polars as pl

from statemerge.algorithms.baselines import Uninformed
from statemerge.pipeline import Input, Table, stage
from statemerge.schemas.model import MODEL
from statemerge.schemas.trace import TRACE
from statemerge.stages._shared import estimator_kwargs, example_trace, fit, model_table, params_of, read_trace

RENAME = {"n_states": "k"}


@stage(
    name="uninformed",
    kind="learner",
    inputs={"trace": Input(TRACE)},
    params=params_of(Uninformed, rename=RENAME),
    outputs={"model": Table(MODEL)},
    example=lambda: ({"trace": example_trace()}, {"k": 3}),
)
def uninformed_stage(trace: pl.DataFrame, **params: Any) -> dict[str, Any]:
    """Uniform T, E and pi over k states (the trace gives only the labels)."""
    rows = read_trace(trace)
    est = fit(Uninformed(**estimator_kwargs(params, rename=RENAME)), rows, stage="uninformed", rename=RENAME)
    return {"model": model_table(est.model_)}
