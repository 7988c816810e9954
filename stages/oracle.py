"""Evaluation stage: the oracle model, counted from the TRUE state of every step (the data ceiling).

The same counting as the learners' (:class:`statemerge.algorithms.counting.Counting`), applied to the
simulator's truth table instead of learned labels: the best model any learner could extract from this
trace. Learner efficiency = learned reward / oracle reward.
"""

from __future__ import annotations

from typing import Any

import polars as pl

from statemerge.algorithms.counting import Counting
from statemerge.pipeline import Input, Table, stage
from statemerge.schemas.model import MODEL
from statemerge.schemas.trace import TRACE, TRUTH
from statemerge.stages._shared import align_states, example_trace, fit, model_table, params_of, read_trace

RENAME = {"n_states": "k"}


def _example() -> tuple[dict[str, Any], dict[str, Any]]:
    truth = pl.DataFrame({"episode": [0] * 8 + [1] * 7, "step": list(range(8)) + list(range(7)),
                          "t_ns": [i * 10**9 for i in range(15)],
                          "state": [0, 1, 1, 2, 0, 1, 2, 3, 0, 1, 0, 0, 1, 2, 3]})
    return {"trace": example_trace(), "truth": truth}, {}


@stage(
    name="oracle",
    kind="evaluation",
    inputs={"trace": Input(TRACE), "truth": Input(TRUTH)},
    params=params_of(Counting, rename=RENAME, docs={"n_states": "number of true states (null: max true state + 1)"}),
    outputs={"model": Table(MODEL)},
    example=_example,
)
def oracle_stage(trace: pl.DataFrame, truth: pl.DataFrame, *, k: int | None, smoothing: float) -> dict[str, Any]:
    """Counting on the true state labels from the truth table (evaluation only)."""
    rows = read_trace(trace)
    states = align_states(rows, truth, "state", "truth")
    est = fit(Counting(k, smoothing=smoothing), rows, states, stage="oracle", rename=RENAME)
    return {"model": model_table(est.model_)}
