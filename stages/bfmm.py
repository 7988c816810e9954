"""Learner stage: Best-First Model Merging (thesis 5.1), off-line or on-line with m candidate states.

Input: a TRACE.  Outputs: STATE_LABELS and the counted MODEL (labels per ``stages/_trace_arrays.py``).
"""

from __future__ import annotations

import polars as pl

from statemerge.algorithms.bfmm import merge
from statemerge.pipeline import Input, Param, Table, stage
from statemerge.schemas.model import MODEL, STATE_LABELS
from statemerge.schemas.trace import TRACE
from statemerge.stages._trace_arrays import trace_to_arrays
from statemerge.stages.smtc import SMOOTHING, counted_model, example_trace, labels_frame


@stage(
    name="bfmm",
    kind="learner",
    inputs={"trace": Input(TRACE)},
    params=[
        Param("k", int, default=4, ge=1, doc="number of states K (the thesis gives the true number)"),
        Param("online_m", int, default=0, ge=0,
              doc="0: merge among all N initial states; m >= 2: on-line variant with m candidate states"),
        SMOOTHING,
    ],
    outputs={"labels": Table(STATE_LABELS), "model": Table(MODEL)},
    example=lambda: ({"trace": example_trace()}, {"k": 3}),
)
def bfmm_stage(trace: pl.DataFrame, *, k: int, online_m: int, smoothing: float) -> dict:
    """BFMM: greedily merge the pair of states that lowers the Viterbi log-likelihood least, then count."""
    ta = trace_to_arrays(trace)
    if online_m == 1:
        raise ValueError("online_m must be 0 (off) or >= 2")
    states = merge(ta.obs, ta.act, ta.lengths, k, n_obs=ta.n_obs, n_actions=max(ta.n_actions, 1),
                   online_m=online_m or None)
    return {"labels": labels_frame(ta, states), "model": counted_model(ta, states, k, smoothing)}
