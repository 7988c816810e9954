"""What every stage shares: TRACE tables <-> the library's :class:`~statemerge.algorithms.trace.Trace`, the
label / model / history tables, stage params derived from an estimator's declared constraints, and a
small example trace for the contract checks. This is the one helper module of the stage layer; a stage
module imports it and the library, never another stage.

The trace conversion (:func:`read_trace`) fixes the indexing every learner, evaluator and planner stage
agrees on:

* rows are taken in (episode, step) order; the trace's ``lengths`` are the episode lengths in that order,
  and ``TraceRows.episode`` / ``TraceRows.step`` give each array position's row (for STATE_LABELS);
* observation index = position of the symbol in the sorted unique values of the ``obs`` column;
  ``obs_labels`` = their ``str()`` (the model's ``obs_labels``); or, with ``columns``, the continuous
  columns as ``(N, D)`` float observations;
* action index = position of the label in the sorted unique non-null labels of ``action``;
  ``action_labels`` = those labels (the model's ``action_labels``); a null action is -1, allowed only on
  an episode's last step.

Evaluators map a world percept/action to model indices through these labels; a percept missing from
``obs_labels`` is an impossible observation for the model (belief reset).
"""

from __future__ import annotations

import inspect
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa

from statemerge.algorithms._validation import Interval, InvalidParameterError, Options
from statemerge.algorithms.base import Estimator
from statemerge.algorithms.counting import estimate_by_counting
from statemerge.algorithms.pomdp import POMDP, to_table
from statemerge.algorithms.trace import Trace, TraceError
from statemerge.pipeline import InputError, Param, ParamError

__all__ = ["TraceRows", "read_trace", "fit", "state_labels", "model_table", "counted_model", "history_frame",
           "align_states", "example_trace", "params_of", "estimator_kwargs", "SMOOTHING", "GAUSSIAN_COLUMNS",
           "gaussian_columns", "likelihood_outputs"]


@dataclass(frozen=True)
class TraceRows:
    """A TRACE table as a library :class:`Trace` plus the (episode, step) key of each of its N steps."""

    trace: Trace
    episode: np.ndarray
    step: np.ndarray

    # the trace's arrays and labels, for stages that work on them directly
    @property
    def obs(self) -> np.ndarray:
        return self.trace.obs

    @property
    def act(self) -> np.ndarray:
        return self.trace.act

    @property
    def lengths(self) -> np.ndarray:
        return self.trace.lengths

    @property
    def obs_labels(self) -> tuple[str, ...]:
        return self.trace.obs_labels

    @property
    def action_labels(self) -> tuple[str, ...]:
        return self.trace.action_labels

    @property
    def n_actions(self) -> int:
        return self.trace.n_actions

    def where(self, t: int) -> str:
        return f"episode {int(self.episode[t])}, step {int(self.step[t])}"


def read_trace(table: Any, *, columns: Sequence[str] | None = None, what: str = "trace") -> TraceRows:
    """A TRACE table (polars DataFrame or pyarrow Table) as :class:`TraceRows`; bad data -> one-line InputError.

    ``columns``: take these continuous columns as ``(N, D)`` observations instead of the ``obs`` symbols
    (``obs_labels`` = the column names).
    """
    df = table if isinstance(table, pl.DataFrame) else pl.from_arrow(table)
    assert isinstance(df, pl.DataFrame)
    need = ("episode", "step", "action") + (() if columns else ("obs",))
    for col in (*need, *(columns or ())):
        if col not in df.columns:
            raise InputError(f"{what}: missing column '{col}'")
    if df.height == 0:
        raise InputError(f"{what}: the table has no rows")
    keep = [pl.col("episode").cast(pl.Int64), pl.col("step").cast(pl.Int64), pl.col("action").cast(pl.String)]
    keep += [pl.col(c).cast(pl.Float64) for c in columns] if columns else [pl.col("obs").cast(pl.Int64)]
    df = df.select(keep).sort(["episode", "step"], maintain_order=True)
    episode = df["episode"].to_numpy()
    step = df["step"].to_numpy()
    if columns:
        X = df.select(list(columns)).to_numpy()
        bad = ~np.isfinite(X)
        if bad.any():
            t, c = map(int, np.argwhere(bad)[0])
            raise InputError(f"{what}: column '{columns[c]}' is null or not finite at episode {episode[t]}, "
                             f"step {step[t]}; continuous observations must be finite")
        obs: np.ndarray = X
        obs_labels: tuple[str, ...] = tuple(columns)
    else:
        if df["obs"].null_count():
            t = int(df["obs"].is_null().arg_max() or 0)
            raise InputError(f"{what}: column 'obs' is null at row {t} (episode {episode[t]}, step {step[t]}); "
                             "discrete learners need an observation symbol per step")
        values, obs = np.unique(df["obs"].to_numpy(), return_inverse=True)
        obs_labels = tuple(str(v) for v in values)
    labels = sorted(df["action"].drop_nulls().unique().to_list())
    index = {lab: i for i, lab in enumerate(labels)}
    act = np.array([-1 if a is None else index[a] for a in df["action"].to_list()], dtype=np.int64)
    change = np.flatnonzero(np.diff(episode) != 0) + 1
    lengths = np.diff(np.concatenate([[0], change, [episode.size]])).astype(np.int64)
    try:
        tr = Trace(obs, act, lengths, obs_labels=obs_labels, action_labels=labels)
    except TraceError as exc:
        if exc.index is not None:
            t = exc.index
            if exc.problem:
                raise InputError(f"{what}: {exc.problem} at episode {episode[t]}, step {step[t]} "
                                 f"({exc.rule})") from None
            raise InputError(f"{what}: at episode {episode[t]}, step {step[t]}: "
                             f"{str(exc).removeprefix('trace: ')}") from None
        raise InputError(f"{what}: {str(exc).removeprefix('trace: ')}") from None
    return TraceRows(trace=tr, episode=episode, step=step)


def fit(est: Any, rows: TraceRows, *args: Any, stage: str, rename: Mapping[str, str] | None = None) -> Any:
    """``est.fit(rows.trace, *args)``, with the library's errors turned into the stage's one-line exit-2 errors.

    A parameter the data cannot support (more states than steps, say) or a bad value surfaces as
    ``stage 'NAME': ...`` naming the stage's own param (``rename`` maps estimator names to stage names) and,
    for a bad step, its episode and step.
    """
    try:
        return est.fit(rows.trace, *args)
    except (TraceError, InvalidParameterError) as exc:
        msg = str(exc)
        for a, b in (rename or {}).items():
            msg = msg.replace(f"parameter '{a}'", f"parameter '{b}'")
        if isinstance(exc, TraceError) and exc.index is not None and exc.problem:
            msg = f"{exc.problem} at {rows.where(exc.index)} ({exc.rule})"
        err = ParamError if isinstance(exc, InvalidParameterError) else InputError
        raise err(f"stage '{stage}': {msg}") from None


def state_labels(rows: TraceRows, states: np.ndarray) -> pl.DataFrame:
    """STATE_LABELS rows (episode, step, state) in (episode, step) order."""
    return pl.DataFrame({"episode": rows.episode, "step": rows.step, "state": states},
                        schema={"episode": pl.Int32, "step": pl.Int32, "state": pl.Int32}, strict=False)


def model_table(model: POMDP, emission: Any = None, columns: Sequence[str] = ()) -> pa.Table:
    """The MODEL table of a POMDP (see schemas/model.py).

    With a Gaussian ``emission`` (``means``/``var`` (K, D)), the rows "mean" and "var" are appended
    (i = state, j = column index, p = value, label = the column name from ``columns``).
    """
    table = to_table(model)
    if emission is None or not hasattr(emission, "means"):
        return table
    rows: dict[str, list[Any]] = {"kind": [], "a": [], "i": [], "j": [], "p": [], "label": []}
    for kind, arr in (("mean", emission.means), ("var", emission.var)):
        for i in range(arr.shape[0]):
            for j, col in enumerate(columns):
                for c, v in zip(rows, (kind, None, i, j, float(arr[i, j]), str(col))):
                    rows[c].append(v)
    return pa.concat_tables([table, pa.table(rows, schema=table.schema)])


def counted_model(rows: TraceRows, states: np.ndarray, n_states: int, smoothing: float) -> pa.Table:
    """MODEL table counted from state labels, with the trace's observation/action labels."""
    tr = rows.trace
    model = estimate_by_counting(states, tr.obs, tr.act, tr.lengths, n_states, tr.n_obs, tr.n_actions,
                                 smoothing=smoothing)
    model.obs_labels = list(tr.obs_labels)
    model.action_labels = list(tr.action_labels)
    return to_table(model)


def history_frame(histories: Sequence[np.ndarray], best: int) -> pl.DataFrame:
    """LEARNING_HISTORY rows (restart, iteration, loglik, best) from one history array per restart."""
    rows: dict[str, list[Any]] = {"restart": [], "iteration": [], "loglik": [], "best": []}
    for r, h in enumerate(histories):
        for i, ll in enumerate(h):
            rows["restart"].append(r)
            rows["iteration"].append(i)
            rows["loglik"].append(float(ll))
            rows["best"].append(r == best)
    return pl.DataFrame(rows, schema={"restart": pl.Int32, "iteration": pl.Int32, "loglik": pl.Float64,
                                      "best": pl.Boolean})


def align_states(rows: TraceRows, labels: pl.DataFrame, column: str, what: str) -> np.ndarray:
    """The ``column`` of ``labels`` (keyed by episode, step) for every step of the trace, int64 (N,)."""
    keys = pl.DataFrame({"episode": rows.episode, "step": rows.step}, schema={"episode": pl.Int64, "step": pl.Int64})
    lab = labels.select(pl.col("episode").cast(pl.Int64), pl.col("step").cast(pl.Int64),
                        pl.col(column).cast(pl.Int64).alias("_s"))
    joined = keys.join(lab, on=["episode", "step"], how="left", maintain_order="left")
    if joined["_s"].null_count():
        i = int(joined["_s"].is_null().arg_max() or 0)
        raise InputError(f"{what}: no '{column}' for {rows.where(i)} of the trace")
    states = joined["_s"].to_numpy()
    if states.min() < 0:
        raise InputError(f"{what}: negative state label {int(states.min())}")
    return states


def example_trace() -> pl.DataFrame:
    """A small two-episode TRACE for the stage contract checks."""
    obs = [0, 1, 1, 2, 0, 1, 2, 2, 0, 1, 0, 0, 1, 2, 2]
    act = ["a1", "a2", "a1", "a1", "a2", "a1", "a2", None, "a1", "a1", "a2", "a2", "a1", "a2", None]
    return pl.DataFrame({"episode": [0] * 8 + [1] * 7, "step": list(range(8)) + list(range(7)),
                         "t_ns": [i * 10**9 for i in range(15)], "action": act, "obs": obs,
                         "reward": [None] * 15},
                        schema={"episode": pl.Int32, "step": pl.Int32, "t_ns": pl.Int64, "action": pl.String,
                                "obs": pl.Int32, "reward": pl.Float64})


# -- stage params from an estimator's declarations --------------------------------------------------------

_PARAM_TYPES = {int: int, float: float, bool: bool, str: str}


def _param_docs(cls: type) -> dict[str, str]:
    """``name : type`` entries of the numpydoc "Parameters" section of ``cls``'s docstring."""
    doc = inspect.getdoc(cls) or ""
    m = re.search(r"Parameters\n-+\n(.*?)(?:\n\n\S|\Z)", doc, flags=re.S)
    out: dict[str, str] = {}
    if not m:
        return out
    name = None
    for line in m.group(1).splitlines():
        head = re.match(r"(\w+) : ", line)
        if head:
            name = head.group(1)
            out[name] = ""
        elif name and line.strip():
            out[name] = (out[name] + " " + line.strip()).strip()
    return out


def params_of(cls: type[Estimator], *, rename: Mapping[str, str] | None = None, exclude: Sequence[str] = (),
              defaults: Mapping[str, Any] | None = None, docs: Mapping[str, str] | None = None) -> list[Param]:
    """Stage :class:`~statemerge.pipeline.Param` declarations of an estimator's ``__init__`` parameters.

    Types, bounds and choices come from ``cls._parameter_constraints``, defaults from the signature, docs
    from the class docstring, so a bound is declared once. ``rename`` maps estimator names to stage param
    names (e.g. ``{"n_states": "k"}``); an ``Interval(..) or None`` constraint becomes a nullable param.
    """
    rename = dict(rename or {})
    found = _param_docs(cls)
    found.update(docs or {})
    sig = inspect.signature(cls.__init__)
    out: list[Param] = []
    for name, p in sig.parameters.items():
        if name == "self" or name in exclude:
            continue
        cons = cls._parameter_constraints.get(name, [])
        default = (defaults or {}).get(name, p.default)
        kw: dict[str, Any] = {"nullable": None in cons}
        typ: type | None = None
        for c in cons:
            if isinstance(c, Interval):
                typ = c.type
                if c.left is not None:
                    kw["ge" if c.closed in ("left", "both") else "gt"] = c.left
                if c.right is not None:
                    kw["le" if c.closed in ("right", "both") else "lt"] = c.right
            elif isinstance(c, Options):
                typ = type(c.values[0])
                kw["choices"] = c.values
            elif c is bool:
                typ = bool
        if typ is None:
            typ = type(default) if default is not None else str
        out.append(Param(rename.get(name, name), _PARAM_TYPES.get(typ, typ), default=default,
                         doc=found.get(name, ""), **kw))
    return out


def estimator_kwargs(params: Mapping[str, Any], *, rename: Mapping[str, str] | None = None,
                     drop: Sequence[str] = ()) -> dict[str, Any]:
    """The estimator's keyword arguments from validated stage params (the inverse of ``params_of``'s rename)."""
    back = {v: k for k, v in (rename or {}).items()}
    return {back.get(k, k): v for k, v in params.items() if k not in drop}


#: the continuous columns of the likelihood learners (BW, SGA) with emission = "gaussian"
GAUSSIAN_COLUMNS = Param("columns", list, default=[],
                         doc="gaussian: the trace's float columns (e.g. [\"ir1\", \"ir2\"])")


def gaussian_columns(stage_name: str, params: dict[str, Any]) -> list[str] | None:
    """The continuous columns for Gaussian emissions (None for discrete); one-line ParamError if misused."""
    columns = list(params.get("columns") or [])
    emission = params.get("emission", "discrete")
    if emission == "gaussian":
        if not columns or not all(isinstance(c, str) and c for c in columns) or len(set(columns)) != len(columns):
            raise ParamError(f"stage '{stage_name}': parameter 'columns' must name the trace's float columns for "
                             f"emission = 'gaussian' (a non-empty list of distinct names), got {columns!r}")
        return columns
    for name, default in (("columns", []), ("fixed_variance", 0.0), ("init", "random")):
        if params.get(name, default) != default:
            raise ParamError(f"stage '{stage_name}': parameter '{name}' applies to emission = 'gaussian' only, got "
                             f"{params[name]!r} with emission = {emission!r}")
    return None


def likelihood_outputs(rows: TraceRows, est: Any, columns: list[str] | None) -> dict[str, Any]:
    """MODEL (with Gaussian mean/var rows), LEARNING_HISTORY and Viterbi STATE_LABELS of a fitted BW/SGA."""
    return {"model": model_table(est.model_, est.emission_ if columns else None, columns or ()),
            "history": history_frame(est.histories_, est.best_restart_), "labels": state_labels(rows, est.labels_)}


#: the counted model's pseudo-count, shared by the counting stages (estimate, oracle)
SMOOTHING = Param("smoothing", float, default=0.0, ge=0.0,
                  doc="pseudo-count added to every T/E/pi entry (0: unseen state-action rows stay empty)")
