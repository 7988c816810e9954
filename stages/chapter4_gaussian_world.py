"""Source stage: a trace of the two-state POMDP with continuous observations of thesis 4.4, as MCAP.

Per step the log holds ``/sensors`` (JSON ``{"x1", "x2"}``: Gaussian readings with means (10, 5) in s1
and (5, 10) in s2), ``/reward`` (0 in s1, 1 in s2) and ``/action`` (uniformly random a1/a2; a1 keeps the
state, a2 switches it, each succeeding with probability ``success``). Read back by ``ingest`` with
``mapping = "@sources.chapter4_gaussian"`` into a trace with float columns ``x1``, ``x2`` and the
``reward`` column. The true states go only to the ``truth`` table, with the world's ``success`` and
``variance`` as constant columns.
"""

from __future__ import annotations

import numpy as np
import polars as pl

from statemerge.datasets.chapter4 import gaussian_trace_mcap, gaussian_world, sample_gaussian
from statemerge.pipeline import Mcap, Param, Table, stage
from statemerge.schemas.trace import TRUTH


@stage(
    name="chapter4_gaussian_world",
    kind="source",
    params=[
        Param("steps", int, default=50, ge=2, le=1_000_000, doc="cases logged (thesis: 50)"),
        Param("success", float, default=0.9, ge=0.0, le=1.0, doc="probability that an action succeeds (thesis: 0.9)"),
        Param("variance", float, default=1.0, gt=0.0, doc="variance of x1 and x2 in both states (thesis: 1)"),
        Param("seed", int, default=0, ge=0),
        Param("period_ms", int, default=1000, ge=1, doc="control period of the log, ms"),
    ],
    outputs={"log": Mcap(), "truth": Table(TRUTH)},
    example=lambda: ({}, {"steps": 12}),
)
def chapter4_gaussian_world(*, steps: int, success: float, variance: float, seed: int, period_ms: int) -> dict:
    """Logical sampling of the thesis 4.4 POMDP (reward + two Gaussian readings, random actions) as MCAP."""
    world = gaussian_world(success, variance)
    tr = sample_gaussian(world, steps=steps, seed=seed)
    assert tr.readings is not None and tr.reward is not None
    t_ns = np.arange(steps, dtype=np.int64) * int(period_ms) * 1_000_000
    labels = [None if a < 0 else world.action_labels[int(a)] for a in tr.act]
    log = gaussian_trace_mcap(t_ns, labels, tr.readings, tr.reward,
                              metadata={"simulator": "chapter4_gaussian_world", "seed": str(seed),
                                        "steps": str(steps), "success": repr(success), "variance": repr(variance)})
    truth = pl.DataFrame({"episode": np.zeros(steps, dtype=np.int32), "step": np.arange(steps, dtype=np.int32),
                          "t_ns": t_ns, "state": tr.states.astype(np.int32),
                          "success": np.full(steps, float(success)), "variance": np.full(steps, float(variance))})
    return {"log": log, "truth": truth}
