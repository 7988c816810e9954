"""Learner stage: Baum-Welch (EM) for an action-conditioned POMDP (thesis 4.2).

Input: a TRACE table. Outputs: the learned model (MODEL, via ``algorithms.pomdp.to_table``; its
observation/action labels follow ``stages/_trace_arrays.py``), the log-likelihood history of
every restart (LEARNING_HISTORY), and the Viterbi state of every step (STATE_LABELS).

``emission = "gaussian"`` learns diagonal Gaussian emissions over the trace's float ``columns``
instead of the discrete ``obs`` symbols (thesis 4.4): variances fixed at ``fixed_variance`` when it
is > 0, initial means drawn in the readings' bounding box or by k-means (``init``). The model table
then has no "E" rows (O = 0) but "mean" and "var" rows (i = state, j = column index, p = value,
label = column name).
"""

from __future__ import annotations

import polars as pl
import pyarrow as pa

from statemerge.algorithms.baum_welch import (
    DiscreteEmission,
    GaussianEmission,
    MissingActionError,
    baum_welch,
    prepare,
    viterbi,
)
from statemerge.algorithms.pomdp import to_table
from statemerge.pipeline import Input, InputError, Param, ParamError, Table, TableSchema, stage
from statemerge.schemas.model import MODEL, STATE_LABELS
from statemerge.schemas.trace import TRACE
from statemerge.stages._trace_arrays import check_actions, trace_to_arrays, trace_to_readings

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
    if isinstance(res.emission, DiscreteEmission):
        model.obs_labels = list(ta.obs_labels)
        states = viterbi(model, ta.obs, ta.act, ta.lengths)
        table = to_table(model)
    else:
        states = viterbi(model, ta.obs, ta.act, ta.lengths, emission=res.emission)
        table = _with_gaussian_rows(to_table(model), res.emission, ta.obs_labels)
    return {"model": table, "history": history_frame(res.histories, res.best), "labels": labels_frame(ta, states)}


def _with_gaussian_rows(table: pa.Table, em: GaussianEmission, columns) -> pa.Table:
    """MODEL rows "mean" and "var" (i = state, j = column index, label = column name) appended."""
    rows: dict[str, list] = {"kind": [], "a": [], "i": [], "j": [], "p": [], "label": []}
    for kind, arr in (("mean", em.means), ("var", em.var)):
        for i in range(arr.shape[0]):
            for j, col in enumerate(columns):
                for c, v in zip(rows, (kind, None, i, j, float(arr[i, j]), str(col))):
                    rows[c].append(v)
    return pa.concat_tables([table, pa.table(rows, schema=table.schema)])


def _check_emission_params(emission: str, columns: list, fixed_variance: float, init: str) -> None:
    if emission == "gaussian":
        if not columns or not all(isinstance(c, str) and c for c in columns) or len(set(columns)) != len(columns):
            raise ParamError("stage 'baum_welch': parameter 'columns' must name the trace's float columns for "
                             f"emission = 'gaussian' (a non-empty list of distinct names), got {columns!r}")
        return
    for name, value, default in (("columns", columns, []), ("fixed_variance", fixed_variance, 0.0),
                                 ("init", init, "random")):
        if value != default:
            raise ParamError(f"stage 'baum_welch': parameter '{name}' applies to emission = 'gaussian' only, got "
                             f"{value!r} with emission = {emission!r}")

@stage(
    name="baum_welch",
    kind="learner",
    inputs={"trace": Input(TRACE)},
    params=[*COMMON_PARAMS,
            Param("emission", str, default="discrete", choices=("discrete", "gaussian"),
                  doc="emission family: categorical over the obs symbols, or diagonal Gaussian over columns"),
            Param("columns", list, default=[], doc="gaussian: the trace's float columns (e.g. [\"ir1\", \"ir2\"])"),
            Param("fixed_variance", float, default=0.0, ge=0.0,
                  doc="gaussian: > 0 fixes every variance at this value (units squared); 0 learns them"),
            Param("init", str, default="random", choices=("random", "kmeans"),
                  doc="gaussian: initial means uniform in the readings' bounding box, or k-means centres"),
            ],
    outputs={"model": Table(MODEL), "history": Table(LEARNING_HISTORY), "labels": Table(STATE_LABELS)},
    example=lambda: ({"trace": example_trace()}, {"k": 2, "n_restarts": 2, "max_iter": 10}),
)
def baum_welch_stage(trace: pl.DataFrame, *, k: int, n_restarts: int, tol: float, max_iter: int,
                     seed: int, emission: str = "discrete", columns: list | None = None, fixed_variance: float = 0.0,
                     init: str = "random") -> dict:
    """Baum-Welch (EM) for an action-conditioned POMDP with k states, n seeded random restarts."""
    columns = list(columns or [])
    _check_emission_params(emission, columns, fixed_variance, init)
    if emission == "gaussian":
        ta = trace_to_readings(trace, columns)
        check_actions(ta)
        family = GaussianEmission.from_data(ta.obs, k, variance=fixed_variance if fixed_variance > 0 else None,
                                            init=init)
        res = baum_welch(ta.obs, ta.act, ta.lengths, k, n_actions=max(1, len(ta.action_labels)), emission=family,
                         n_restarts=n_restarts, tol=tol, max_iter=max_iter, seed=seed)
        return fitted_outputs(ta, res)
    ta = trace_to_arrays(trace)
    check_trace(ta)
    res = baum_welch(ta.obs, ta.act, ta.lengths, k, n_actions=max(1, len(ta.action_labels)), n_obs=len(ta.obs_labels),
                     n_restarts=n_restarts, tol=tol, max_iter=max_iter, seed=seed)
    return fitted_outputs(ta, res)
