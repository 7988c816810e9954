"""Learner stage (baseline): one state per percept seen, transitions counted -- a model with no hidden state.

A thin adapter over :class:`statemerge.algorithms.baselines.PerceptAsState`. Where a state-aggregation learner
beats it, the learner has found hidden state the percepts alone do not give.
"""

from __future__ import annotations

from typing import Any

import polars as pl

from statemerge.algorithms.baselines import PerceptAsState
from statemerge.pipeline import Input, Table, stage
from statemerge.schemas.model import MODEL, STATE_LABELS
from statemerge.schemas.trace import TRACE
from statemerge.stages._shared import example_trace, fit, model_table, params_of, read_trace, state_labels


@stage(
    name="percept_as_state",
    kind="learner",
    inputs={"trace": Input(TRACE)},
    params=params_of(PerceptAsState),
    outputs={"labels": Table(STATE_LABELS), "model": Table(MODEL)},
    example=lambda: ({"trace": example_trace()}, {}),
)
def percept_as_state_stage(trace: pl.DataFrame, **params: Any) -> dict[str, Any]:
    """State = percept; T, E and pi counted from the trace."""
    rows = read_trace(trace)
    est = fit(PerceptAsState(**params), rows, stage="percept_as_state")
    return {"labels": state_labels(rows, est.labels_), "model": model_table(est.model_)}
