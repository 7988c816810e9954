"""Learner stage: State Merging by Trajectory Clustering (thesis 5.2, Algorithm 1).

Input: a TRACE.  Outputs: the state label of every step (STATE_LABELS) and the POMDP counted from those
labels (MODEL; observation/action labels follow ``stages/_trace_arrays.py``).
"""

from __future__ import annotations

import polars as pl

from statemerge.algorithms.counting import estimate_by_counting
from statemerge.algorithms.pomdp import to_table
from statemerge.algorithms.smtc import VARIANTS, cluster
from statemerge.pipeline import Input, Param, Table, stage
from statemerge.schemas.model import MODEL, STATE_LABELS
from statemerge.schemas.trace import TRACE
from statemerge.stages._trace_arrays import TraceArrays, trace_to_arrays


def labels_frame(ta: TraceArrays, states) -> pl.DataFrame:
    """STATE_LABELS rows (episode, step, state) in (episode, step) order."""
    return pl.DataFrame({"episode": ta.episode, "step": ta.step, "state": states},
                        schema={"episode": pl.Int32, "step": pl.Int32, "state": pl.Int32})


def counted_model(ta: TraceArrays, states, n_states: int, smoothing: float):
    """MODEL table counted from the labels, with the trace's observation/action labels."""
    model = estimate_by_counting(states, ta.obs, ta.act, ta.lengths, n_states, ta.n_obs, max(ta.n_actions, 1),
                                 smoothing=smoothing)
    model.obs_labels = list(ta.obs_labels)
    model.action_labels = list(ta.action_labels)
    return to_table(model)


def example_trace() -> pl.DataFrame:
    """A small two-episode TRACE for the stage contract checks."""
    obs = [0, 1, 1, 2, 0, 1, 2, 2, 0, 1, 0, 0, 1, 2, 2]
    act = ["a1", "a2", "a1", "a1", "a2", "a1", "a2", None, "a1", "a1", "a2", "a2", "a1", "a2", None]
    return pl.DataFrame({"episode": [0] * 8 + [1] * 7, "step": list(range(8)) + list(range(7)),
                         "t_ns": [i * 10**9 for i in range(15)], "action": act, "obs": obs,
                         "reward": [None] * 15},
                        schema={"episode": pl.Int32, "step": pl.Int32, "t_ns": pl.Int64, "action": pl.String,
                                "obs": pl.Int32, "reward": pl.Float64})


SMOOTHING = Param("smoothing", float, default=0.0, ge=0.0,
                  doc="pseudo-count added to every T/E/pi entry (0: unseen state-action rows stay empty)")


@stage(
    name="smtc",
    kind="learner",
    inputs={"trace": Input(TRACE)},
    params=[
        Param("k", int, default=4, ge=1, doc="number of states K (the thesis gives the true number)"),
        Param("variant", str, default="cbf", choices=VARIANTS,
              doc="similarity: c(urrent), b(ackward), f(orward) match lengths, summed"),
        Param("method", str, default="fast", choices=("fast", "reference"),
              doc="fast: O(N log N) suffix-array Kruskal; reference: full N x N matrix (same result)"),
        SMOOTHING,
    ],
    outputs={"labels": Table(STATE_LABELS), "model": Table(MODEL)},
    example=lambda: ({"trace": example_trace()}, {"k": 3}),
)
def smtc_stage(trace: pl.DataFrame, *, k: int, variant: str, method: str, smoothing: float) -> dict:
    """SMTC: cluster the steps by trajectory similarity (max spanning tree, K-1 cuts), then count."""
    ta = trace_to_arrays(trace)
    states = cluster(ta.obs, ta.act, ta.lengths, k, variant=variant, method=method)
    return {"labels": labels_frame(ta, states), "model": counted_model(ta, states, k, smoothing)}
