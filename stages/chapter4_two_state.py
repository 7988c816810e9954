"""Source stage: a trace of a two-state world of thesis 4.3 (HMM or two-action POMDP), logged as MCAP.

Logical sampling (datasets/chapter4.py) with uniformly random actions; the log uses the shared
discrete-trace conventions (``/percept`` symbol 1 or 2, ``/action`` "a1"/"a2", a null action on the last
step) and is read back by ``ingest`` with ``mapping = "@sources.chapter4_discrete"``. The true state of
every step goes only to the separate ``truth`` table (schema TRUTH, 0-based index), with the true model's
``trans_noise`` and ``obs_noise`` as constant columns (what evaluators rebuild the true model from).
"""

from __future__ import annotations

import numpy as np
import polars as pl

from statemerge.datasets.chapter4 import TWO_STATE_WORLDS, sample_two_state, two_state_model
from statemerge.datasets.mcap_writer import discrete_trace_mcap
from statemerge.pipeline import Mcap, Param, Table, stage
from statemerge.schemas.trace import TRUTH


@stage(
    name="chapter4_two_state",
    kind="source",
    params=[
        Param("world", str, default="hmm", choices=TWO_STATE_WORLDS,
              doc="hmm: the state alternates; pomdp: a1 keeps the state, a2 switches it (thesis 4.3)"),
        Param("steps", int, default=500, ge=2, le=1_000_000, doc="steps logged (thesis: 500 cases)"),
        Param("trans_noise", float, default=0.01, ge=0.0, le=1.0,
              doc="probability that a transition goes the other way than intended (thesis: 0.01)"),
        Param("obs_noise", float, default=0.01, ge=0.0, le=1.0,
              doc="1 - P(o1 | s1) = 1 - P(o2 | s2) (thesis: 0.01 and 0.2)"),
        Param("seed", int, default=0, ge=0),
        Param("period_ms", int, default=1000, ge=1, doc="control period of the log, ms"),
    ],
    outputs={"log": Mcap(), "truth": Table(TRUTH)},
    example=lambda: ({}, {"world": "pomdp", "steps": 20}),
)
def chapter4_two_state(*, world: str, steps: int, trans_noise: float, obs_noise: float, seed: int,
                       period_ms: int) -> dict:
    """Logical sampling of a two-state HMM/POMDP of thesis 4.3 (random actions) as an MCAP log."""
    model = two_state_model(world, trans_noise, obs_noise)
    tr = sample_two_state(model, steps=steps, seed=seed)
    t_ns = np.arange(steps, dtype=np.int64) * int(period_ms) * 1_000_000
    labels = [None if a < 0 else model.action_labels[int(a)] for a in tr.act]
    assert tr.obs is not None
    log = discrete_trace_mcap([0] * steps, t_ns.tolist(), labels, tr.obs.tolist(),
                              metadata={"simulator": "chapter4_two_state", "world": world, "seed": str(seed),
                                        "steps": str(steps), "trans_noise": repr(trans_noise),
                                        "obs_noise": repr(obs_noise)})
    truth = pl.DataFrame({"episode": np.zeros(steps, dtype=np.int32), "step": np.arange(steps, dtype=np.int32),
                          "t_ns": t_ns, "state": tr.states.astype(np.int32),
                          "trans_noise": np.full(steps, float(trans_noise)),
                          "obs_noise": np.full(steps, float(obs_noise))})
    return {"log": log, "truth": truth}
