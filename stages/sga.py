"""Learner stage: steepest gradient ascent in likelihood (thesis 4.1), projected onto the simplex.

Same input, params and outputs as ``baum_welch`` (MODEL, LEARNING_HISTORY, STATE_LABELS by Viterbi), plus
the learning rate ``eta``. A thin adapter over :class:`statemerge.algorithms.sga.SGA`.
"""

from __future__ import annotations

from typing import Any

import polars as pl

from statemerge.algorithms.sga import SGA
from statemerge.pipeline import Input, Table, stage
from statemerge.schemas.model import LEARNING_HISTORY, MODEL, STATE_LABELS
from statemerge.schemas.trace import TRACE
from statemerge.stages._shared import (
    GAUSSIAN_COLUMNS,
    estimator_kwargs,
    example_trace,
    fit,
    gaussian_columns,
    likelihood_outputs,
    params_of,
    read_trace,
)

RENAME = {"n_states": "k"}


@stage(
    name="sga",
    kind="learner",
    inputs={"trace": Input(TRACE)},
    params=[*params_of(SGA, rename=RENAME), GAUSSIAN_COLUMNS],
    outputs={"model": Table(MODEL), "history": Table(LEARNING_HISTORY), "labels": Table(STATE_LABELS)},
    example=lambda: ({"trace": example_trace()}, {"k": 2, "n_restarts": 2, "max_iter": 10, "eta": 0.05}),
)
def sga_stage(trace: pl.DataFrame, **params: Any) -> dict[str, Any]:
    """Steepest gradient ascent in log-likelihood with k states, projected onto the simplex."""
    columns = gaussian_columns("sga", params)
    rows = read_trace(trace, columns=columns)
    est = fit(SGA(**estimator_kwargs(params, rename=RENAME, drop=("columns",))), rows, stage="sga", rename=RENAME)
    return likelihood_outputs(rows, est, columns)
