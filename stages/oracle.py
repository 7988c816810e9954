"""Evaluation stage: the oracle model, counted from the TRUE state of every step (the data ceiling).

The same counting as the learners' (``algorithms.counting``), applied to the simulator's truth table
instead of learned labels: the best model any learner could extract from this trace.  Learner
efficiency = learned reward / oracle reward.
"""

from __future__ import annotations

import polars as pl

from statemerge.pipeline import Input, Param, Table, stage
from statemerge.schemas.model import MODEL
from statemerge.schemas.trace import TRACE, TRUTH
from statemerge.stages._trace_arrays import trace_to_arrays
from statemerge.stages.estimate import align_states
from statemerge.stages.smtc import SMOOTHING, counted_model, example_trace


@stage(
    name="oracle",
    kind="evaluation",
    inputs={"trace": Input(TRACE), "truth": Input(TRUTH)},
    params=[Param("k", int, default=0, ge=0, doc="number of true states (0: max true state + 1)"), SMOOTHING],
    outputs={"model": Table(MODEL)},
    example=lambda: ({"trace": example_trace(),
                      "truth": pl.DataFrame({"episode": [0] * 8 + [1] * 7,
                                             "step": list(range(8)) + list(range(7)),
                                             "t_ns": [i * 10**9 for i in range(15)],
                                             "state": [0, 1, 1, 2, 0, 1, 2, 3, 0, 1, 0, 0, 1, 2, 3]})}, {}),
)
def oracle_stage(trace: pl.DataFrame, truth: pl.DataFrame, *, k: int, smoothing: float) -> dict:
    """Counting on the true state labels from the truth table (evaluation only)."""
    ta = trace_to_arrays(trace)
    states = align_states(ta, truth, "state", "truth")
    n_states = max(k, int(states.max()) + 1)
    return {"model": counted_model(ta, states, n_states, smoothing)}
