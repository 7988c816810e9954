"""Transform stage: estimate a POMDP by counting from a trace and its state labels (thesis 5.2 step 5).

A thin adapter over :class:`statemerge.algorithms.counting.Counting`.
"""

from __future__ import annotations

from typing import Any

import polars as pl

from statemerge.algorithms.counting import Counting
from statemerge.pipeline import Input, Table, stage
from statemerge.schemas.model import MODEL, STATE_LABELS
from statemerge.schemas.trace import TRACE
from statemerge.stages._shared import align_states, example_trace, fit, model_table, params_of, read_trace

RENAME = {"n_states": "k"}


def _example() -> tuple[dict[str, Any], dict[str, Any]]:
    labels = pl.DataFrame({"episode": [0] * 8 + [1] * 7, "step": list(range(8)) + list(range(7)),
                           "state": [0, 1, 1, 2, 0, 1, 2, 2, 0, 1, 0, 0, 1, 2, 2]})
    return {"trace": example_trace(), "labels": labels}, {}


@stage(
    name="estimate",
    kind="transform",
    inputs={"trace": Input(TRACE), "labels": Input(STATE_LABELS)},
    params=params_of(Counting, rename=RENAME, docs={"n_states": "number of states (null: max label + 1)"}),
    outputs={"model": Table(MODEL)},
    example=_example,
)
def estimate_stage(trace: pl.DataFrame, labels: pl.DataFrame, *, k: int | None, smoothing: float) -> dict[str, Any]:
    """Count T per action, E and pi from state labels (unseen state-action rows stay empty)."""
    rows = read_trace(trace)
    states = align_states(rows, labels, "state", "labels")
    est = fit(Counting(k, smoothing=smoothing), rows, states, stage="estimate", rename=RENAME)
    return {"model": model_table(est.model_)}
