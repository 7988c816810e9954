"""Learner stage: Baum-Welch (EM) for an action-conditioned POMDP (thesis 4.2).

Input: a TRACE table. Outputs: the learned model (MODEL; its observation/action labels follow
``stages/_shared.py``), the log-likelihood history of every restart (LEARNING_HISTORY), and the Viterbi
state of every step (STATE_LABELS). A thin adapter over :class:`statemerge.algorithms.baum_welch.BaumWelch`.
"""

from __future__ import annotations

from typing import Any

import polars as pl

from statemerge.algorithms.baum_welch import BaumWelch
from statemerge.pipeline import Input, Table, stage
from statemerge.schemas.model import LEARNING_HISTORY, MODEL, STATE_LABELS
from statemerge.schemas.trace import TRACE
from statemerge.stages._shared import (
    estimator_kwargs,
    example_trace,
    history_frame,
    model_table,
    params_of,
    read_trace,
    state_labels,
)

RENAME = {"n_states": "k"}


@stage(
    name="baum_welch",
    kind="learner",
    inputs={"trace": Input(TRACE)},
    params=params_of(BaumWelch, rename=RENAME),
    outputs={"model": Table(MODEL), "history": Table(LEARNING_HISTORY), "labels": Table(STATE_LABELS)},
    example=lambda: ({"trace": example_trace()}, {"k": 2, "n_restarts": 2, "max_iter": 10}),
)
def baum_welch_stage(trace: pl.DataFrame, **params: Any) -> dict[str, Any]:
    """Baum-Welch (EM) for an action-conditioned POMDP with k states, n seeded random restarts."""
    rows = read_trace(trace)
    est = BaumWelch(**estimator_kwargs(params, rename=RENAME)).fit(rows.trace)
    return {"model": model_table(est.model_), "history": history_frame(est.histories_, est.best_restart_),
            "labels": state_labels(rows, est.labels_)}
