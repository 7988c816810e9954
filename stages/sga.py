"""Learner stage: steepest gradient ascent in likelihood (thesis 4.1), projected onto the simplex.

Same input and outputs as ``baum_welch`` (MODEL, LEARNING_HISTORY, STATE_LABELS by Viterbi).
"""

from __future__ import annotations

import polars as pl

from statemerge.algorithms.sga import sga
from statemerge.pipeline import Input, Param, Table, stage
from statemerge.schemas.model import MODEL, STATE_LABELS
from statemerge.schemas.trace import TRACE
from statemerge.stages._trace_arrays import trace_to_arrays
from statemerge.stages.baum_welch import (
    COMMON_PARAMS,
    LEARNING_HISTORY,
    check_trace,
    example_trace,
    fitted_outputs,
)


@stage(
    name="sga",
    kind="learner",
    inputs={"trace": Input(TRACE)},
    params=[*COMMON_PARAMS,
            Param("eta", float, default=0.1, gt=0.0, doc="learning rate of 4.1 (gradient averaged over cases)")],
    outputs={"model": Table(MODEL), "history": Table(LEARNING_HISTORY), "labels": Table(STATE_LABELS)},
    example=lambda: ({"trace": example_trace()}, {"k": 2, "n_restarts": 2, "max_iter": 10, "eta": 0.05}),
)
def sga_stage(trace: pl.DataFrame, *, k: int, n_restarts: int, tol: float, max_iter: int, seed: int,
              eta: float) -> dict:
    """Steepest gradient ascent in log-likelihood with k states, projected onto the simplex."""
    ta = trace_to_arrays(trace)
    check_trace(ta)
    res = sga(ta.obs, ta.act, ta.lengths, k, eta=eta, n_actions=max(1, len(ta.action_labels)),
              n_obs=len(ta.obs_labels), n_restarts=n_restarts, tol=tol, max_iter=max_iter, seed=seed)
    return fitted_outputs(ta, res)
