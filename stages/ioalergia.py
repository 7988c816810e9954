"""Learner stage (public peer): AALpy's IOAlergia, a passive MDP learner, on the same trace, as a POMDP.

A thin adapter over :class:`statemerge.algorithms.baselines.IOAlergia` (needs the optional extra
``pip install statemerge[peers]``; ``make install`` installs it). Each episode is one IOAlergia sequence.
"""

from __future__ import annotations

from typing import Any

import polars as pl

from statemerge.algorithms.baselines import IOAlergia
from statemerge.pipeline import Input, Table, stage
from statemerge.schemas.model import MODEL, STATE_LABELS
from statemerge.schemas.trace import TRACE
from statemerge.stages._shared import example_trace, fit, model_table, params_of, read_trace, state_labels


@stage(
    name="ioalergia",
    kind="learner",
    inputs={"trace": Input(TRACE)},
    params=params_of(IOAlergia),
    outputs={"labels": Table(STATE_LABELS), "model": Table(MODEL)},
    example=lambda: ({"trace": example_trace()}, {}),
)
def ioalergia_stage(trace: pl.DataFrame, **params: Any) -> dict[str, Any]:
    """IOAlergia (AALpy) merges the prefix tree of the trace's episodes into an MDP; one state per MDP state."""
    rows = read_trace(trace)
    est = fit(IOAlergia(**params), rows, stage="ioalergia")
    return {"labels": state_labels(rows, est.labels_), "model": model_table(est.model_)}
