"""Learner stage: Baum-Welch (EM) for an action-conditioned POMDP (thesis 4.2).

Input: a TRACE table. Outputs: the learned model (MODEL; its observation/action labels follow
``stages/_shared.py``), the log-likelihood history of every restart (LEARNING_HISTORY), and the Viterbi
state of every step (STATE_LABELS). A thin adapter over :class:`statemerge.algorithms.baum_welch.BaumWelch`.

``emission = "gaussian"`` learns diagonal Gaussian emissions over the trace's float ``columns`` instead
of the discrete ``obs`` symbols (thesis 4.4): variances fixed at ``fixed_variance`` when it is > 0,
initial means drawn in the readings' bounding box or by k-means (``init``). The model table then has no
"E" rows (O = 0) but "mean" and "var" rows (i = state, j = column index, p = value, label = column name).
"""

from __future__ import annotations

from typing import Any

import polars as pl

from statemerge.algorithms.baum_welch import BaumWelch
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
    name="baum_welch",
    kind="learner",
    inputs={"trace": Input(TRACE)},
    params=[*params_of(BaumWelch, rename=RENAME), GAUSSIAN_COLUMNS],
    outputs={"model": Table(MODEL), "history": Table(LEARNING_HISTORY), "labels": Table(STATE_LABELS)},
    example=lambda: ({"trace": example_trace()}, {"k": 2, "n_restarts": 2, "max_iter": 10}),
)
def baum_welch_stage(trace: pl.DataFrame, **params: Any) -> dict[str, Any]:
    """Baum-Welch (EM) for an action-conditioned POMDP with k states, n seeded random restarts."""
    columns = gaussian_columns("baum_welch", params)
    rows = read_trace(trace, columns=columns)
    est = fit(BaumWelch(**estimator_kwargs(params, rename=RENAME, drop=("columns",))), rows, stage="baum_welch",
              rename=RENAME)
    return likelihood_outputs(rows, est, columns)
