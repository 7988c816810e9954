"""Learner stage: Best-First Model Merging (thesis 5.1), off-line or on-line with m candidate states.

Input: a TRACE. Outputs: STATE_LABELS and the counted MODEL. A thin adapter over
:class:`statemerge.algorithms.bfmm.BFMM`.
"""

from __future__ import annotations

from typing import Any

import polars as pl

from statemerge.algorithms.bfmm import BFMM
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
    name="bfmm",
    kind="learner",
    inputs={"trace": Input(TRACE)},
    params=params_of(BFMM, rename=RENAME),
    outputs={"labels": Table(STATE_LABELS), "model": Table(MODEL)},
    example=lambda: ({"trace": example_trace()}, {"k": 3}),
)
def bfmm_stage(trace: pl.DataFrame, **params: Any) -> dict[str, Any]:
    """BFMM: greedily merge the pair of states that lowers the Viterbi log-likelihood least, then count."""
    rows = read_trace(trace)
    est = fit(BFMM(**estimator_kwargs(params, rename=RENAME)), rows, stage="bfmm", rename=RENAME)
    return {"labels": state_labels(rows, est.labels_), "model": model_table(est.model_)}
