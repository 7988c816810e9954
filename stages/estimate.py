"""Transform stage: estimate a POMDP by counting from a trace and its state labels (thesis 5.2 step 5)."""

from __future__ import annotations

import numpy as np
import polars as pl

from statemerge.pipeline import Input, InputError, Param, Table, stage
from statemerge.schemas.model import MODEL, STATE_LABELS
from statemerge.schemas.trace import TRACE
from statemerge.stages._trace_arrays import TraceArrays, trace_to_arrays
from statemerge.stages.smtc import SMOOTHING, counted_model, example_trace


def align_states(ta: TraceArrays, labels: pl.DataFrame, column: str, what: str) -> np.ndarray:
    """The ``column`` of ``labels`` for every (episode, step) of the trace arrays, int64 (N,)."""
    keys = pl.DataFrame({"episode": ta.episode, "step": ta.step}, schema={"episode": pl.Int64, "step": pl.Int64})
    lab = labels.select(pl.col("episode").cast(pl.Int64), pl.col("step").cast(pl.Int64),
                        pl.col(column).cast(pl.Int64).alias("_s"))
    joined = keys.join(lab, on=["episode", "step"], how="left", maintain_order="left")
    if joined["_s"].null_count():
        i = int(joined["_s"].is_null().arg_max())
        raise InputError(f"{what}: no '{column}' for episode {ta.episode[i]}, step {ta.step[i]} of the trace")
    states = joined["_s"].to_numpy()
    if states.min() < 0:
        raise InputError(f"{what}: negative state label {int(states.min())}")
    return states


@stage(
    name="estimate",
    kind="transform",
    inputs={"trace": Input(TRACE), "labels": Input(STATE_LABELS)},
    params=[Param("k", int, default=0, ge=0, doc="number of states (0: max label + 1)"), SMOOTHING],
    outputs={"model": Table(MODEL)},
    example=lambda: ({"trace": example_trace(),
                      "labels": pl.DataFrame({"episode": [0] * 8 + [1] * 7,
                                              "step": list(range(8)) + list(range(7)),
                                              "state": [0, 1, 1, 2, 0, 1, 2, 2, 0, 1, 0, 0, 1, 2, 2]})}, {}),
)
def estimate_stage(trace: pl.DataFrame, labels: pl.DataFrame, *, k: int, smoothing: float) -> dict:
    """Count T per action, E and pi from state labels (unseen state-action rows stay empty)."""
    ta = trace_to_arrays(trace)
    states = align_states(ta, labels, "state", "labels")
    n_states = max(k, int(states.max()) + 1)
    return {"model": counted_model(ta, states, n_states, smoothing)}
