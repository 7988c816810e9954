"""Learner stage: State Merging by Trajectory Clustering (thesis 5.2, Algorithm 1).

Input: a TRACE. Outputs: the state label of every step (STATE_LABELS) and the POMDP counted from those
labels (MODEL; observation/action labels follow ``stages/_shared.py``). A thin adapter over
:class:`statemerge.algorithms.smtc.SMTC`.
"""

from __future__ import annotations

from typing import Any

import polars as pl

from statemerge.algorithms.smtc import SMTC
from statemerge.pipeline import Input, Table, stage
from statemerge.schemas.model import MODEL, STATE_LABELS
from statemerge.schemas.trace import TRACE
from statemerge.stages._shared import (
    estimator_kwargs,
    example_trace,
    fit,
    model_table,
    params_of,
    read_trace,
    state_labels,
)

RENAME = {"n_states": "k"}


@stage(
    name="smtc",
    kind="learner",
    inputs={"trace": Input(TRACE)},
    params=params_of(SMTC, rename=RENAME),
    outputs={"labels": Table(STATE_LABELS), "model": Table(MODEL)},
    example=lambda: ({"trace": example_trace()}, {"k": 3}),
)
def smtc_stage(trace: pl.DataFrame, **params: Any) -> dict[str, Any]:
    """SMTC: cluster the steps by trajectory similarity (max spanning tree, K-1 cuts), then count."""
    rows = read_trace(trace)
    est = fit(SMTC(**estimator_kwargs(params, rename=RENAME)), rows, stage="smtc", rename=RENAME)
    return {"labels": state_labels(rows, est.labels_), "model": model_table(est.model_)}
