"""Learner stage: Baum-Welch (EM) for an action-conditioned POMDP (thesis 4.2).

Input: a TRACE table. Outputs: the learned model (MODEL, via ``algorithms.pomdp.to_table``; its
observation/action labels follow ``stages/_trace_arrays.py``), the log-likelihood history of
every restart (LEARNING_HISTORY), and the Viterbi state of every step (STATE_LABELS).
"""

from __future__ import annotations

import polars as pl
import pyarrow as pa

from statemerge.algorithms.baum_welch import MissingActionError, baum_welch, prepare, viterbi
from statemerge.algorithms.pomdp import to_table
from statemerge.pipeline import Input, InputError, Param, Table, TableSchema, stage
from statemerge.schemas.model import MODEL, STATE_LABELS
from statemerge.schemas.trace import TRACE
from statemerge.stages._trace_arrays import trace_to_arrays

#: Per-iteration log-likelihood of an iterative learner (BW, SGA).
LEARNING_HISTORY = TableSchema(
    name="learning_history",
    fields=(
        pa.field("restart", pa.int32(), False),
        pa.field("iteration", pa.int32(), False),
        pa.field("loglik", pa.float64(), False),
        pa.field("best", pa.bool_(), False),
    ),
    doc="log P(trace | parameters after `iteration` updates), nats, per restart; best marks the returned one.",
)


def history_frame(histories: list, best: int) -> pl.DataFrame:
    """LEARNING_HISTORY rows from one history array per restart."""
    rows: dict[str, list] = {"restart": [], "iteration": [], "loglik": [], "best": []}
    for r, h in enumerate(histories):
        for i, ll in enumerate(h):
            rows["restart"].append(r)
            rows["iteration"].append(i)
            rows["loglik"].append(float(ll))
            rows["best"].append(r == best)
    return pl.DataFrame(rows, schema={"restart": pl.Int32, "iteration": pl.Int32, "loglik": pl.Float64,
                                      "best": pl.Boolean})


def labels_frame(ta, states) -> pl.DataFrame:
    """STATE_LABELS rows (episode, step, state) in the order of the TraceArrays ``ta``."""
    return pl.DataFrame({"episode": ta.episode, "step": ta.step, "state": states},
                        schema={"episode": pl.Int32, "step": pl.Int32, "state": pl.Int32}, strict=False)


def check_trace(ta) -> None:
    """InputError (one line) unless every step but an episode's last has an action."""
    try:
        prepare(ta.obs, ta.act, ta.lengths, max(1, len(ta.action_labels)))
    except MissingActionError as exc:
        raise InputError(f"trace: no action at episode {ta.episode[exc.t]}, step {ta.step[exc.t]} (only an "
                         "episode's last step may lack one)") from None


def example_trace() -> pl.DataFrame:
    """A small two-episode TRACE for the stage contract checks."""
    obs = [0, 1, 1, 2, 0, 1, 2, 2, 0, 1, 0, 0, 1, 2, 2]
    act = ["a1", "a2", "a1", "a1", "a2", "a1", "a2", None, "a1", "a1", "a2", "a2", "a1", "a2", None]
    ep = [0] * 8 + [1] * 7
    step = list(range(8)) + list(range(7))
    return pl.DataFrame({"episode": ep, "step": step, "t_ns": [i * 10**9 for i in range(15)],
                         "action": act, "obs": obs, "reward": [None] * 15},
                        schema={"episode": pl.Int32, "step": pl.Int32, "t_ns": pl.Int64,
                                "action": pl.String, "obs": pl.Int32, "reward": pl.Float64})


COMMON_PARAMS = [
    Param("k", int, default=4, ge=1, doc="number of hidden states K (the thesis gives the true number)"),
    Param("n_restarts", int, default=5, ge=1, doc="random initialisations; the best final likelihood wins"),
    Param("tol", float, default=1e-4, ge=0.0, doc="stop when an iteration gains less than this (nats)"),
    Param("max_iter", int, default=200, ge=1, doc="iterations per restart"),
    Param("seed", int, default=0, ge=0, doc="seed of the random initialisations"),
]



def fitted_outputs(ta, res) -> dict:
    """The outputs of a likelihood learner (BW, SGA): the labelled model, its history, Viterbi labels."""
    model = res.model
    model.action_labels = list(ta.action_labels)
    model.obs_labels = list(ta.obs_labels)
    states = viterbi(model, ta.obs, ta.act, ta.lengths)
    return {"model": to_table(model), "history": history_frame(res.histories, res.best),
            "labels": labels_frame(ta, states)}

@stage(
    name="baum_welch",
    kind="learner",
    inputs={"trace": Input(TRACE)},
    params=COMMON_PARAMS,
    outputs={"model": Table(MODEL), "history": Table(LEARNING_HISTORY), "labels": Table(STATE_LABELS)},
    example=lambda: ({"trace": example_trace()}, {"k": 2, "n_restarts": 2, "max_iter": 10}),
)
def baum_welch_stage(trace: pl.DataFrame, *, k: int, n_restarts: int, tol: float, max_iter: int,
                     seed: int) -> dict:
    """Baum-Welch (EM) for an action-conditioned POMDP with k states, n seeded random restarts."""
    ta = trace_to_arrays(trace)
    check_trace(ta)
    res = baum_welch(ta.obs, ta.act, ta.lengths, k, n_actions=max(1, len(ta.action_labels)), n_obs=len(ta.obs_labels),
                     n_restarts=n_restarts, tol=tol, max_iter=max_iter, seed=seed)
    return fitted_outputs(ta, res)
