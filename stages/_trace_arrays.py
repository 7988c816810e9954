"""TRACE table -> the learners' arrays (obs, act, lengths): the ONE shared conversion.

Every learner, evaluator and planner stage converts a trace with :func:`trace_to_arrays`, so they all
agree on the indexing:

* rows are taken in (episode, step) order; ``lengths`` are the episode lengths in that order, and
  ``episode`` / ``step`` give each array position's row (use them for STATE_LABELS outputs);
* observation index = position of the symbol in the sorted unique values of the trace's ``obs``
  column; ``obs_labels`` = their ``str()`` (the model's ``obs_labels``);
* action index = position of the label in the sorted unique non-null labels of ``action``;
  ``action_labels`` = those labels (the model's ``action_labels``); a null action (no action taken,
  e.g. the goal step ending an episode) is -1.

Evaluators map a world percept/action to model indices through these labels; a percept missing from
``obs_labels`` is an impossible observation for the model (belief reset).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import polars as pl

from statemerge.pipeline import InputError

__all__ = ["TraceArrays", "trace_to_arrays", "trace_to_readings", "check_actions", "obs_index", "action_index"]


@dataclass(frozen=True)
class TraceArrays:
    """obs (N,) int64 (or (N, D) float64 readings, :func:`trace_to_readings`), act (N,) int64 (-1 = none),
    lengths (E,) int64, labels, and row keys."""

    obs: np.ndarray
    act: np.ndarray
    lengths: np.ndarray
    obs_labels: tuple[str, ...]
    action_labels: tuple[str, ...]
    episode: np.ndarray
    step: np.ndarray

    @property
    def n_obs(self) -> int:
        return len(self.obs_labels)

    @property
    def n_actions(self) -> int:
        return len(self.action_labels)


def trace_to_arrays(trace: pl.DataFrame) -> TraceArrays:
    """Convert a TRACE table (polars DataFrame or pyarrow Table) to :class:`TraceArrays`."""
    if not isinstance(trace, pl.DataFrame):
        trace = pl.from_arrow(trace)
    for col in ("episode", "step", "action", "obs"):
        if col not in trace.columns:
            raise InputError(f"trace: missing column '{col}'")
    if trace.height == 0:
        raise InputError("trace: the table has no rows")
    df = trace.select(
        pl.col("episode").cast(pl.Int64),
        pl.col("step").cast(pl.Int64),
        pl.col("action").cast(pl.String),
        pl.col("obs").cast(pl.Int64),
    ).sort(["episode", "step"], maintain_order=True)
    if df["obs"].null_count():
        first = int(df["obs"].is_null().arg_max())
        raise InputError(f"trace: column 'obs' is null at row {first} (episode {df['episode'][first]}, "
                         f"step {df['step'][first]}); discrete learners need an observation symbol per step")
    obs_raw = df["obs"].to_numpy()
    obs_values, obs = np.unique(obs_raw, return_inverse=True)
    act, labels, lengths = _actions_and_lengths(df)
    return TraceArrays(obs=obs.astype(np.int64), act=act, lengths=lengths,
                       obs_labels=tuple(str(v) for v in obs_values), action_labels=tuple(labels),
                       episode=df["episode"].to_numpy(), step=df["step"].to_numpy())


def _actions_and_lengths(df: pl.DataFrame) -> tuple[np.ndarray, list[str], np.ndarray]:
    """(act (N,) int64 with -1 = none, sorted action labels, episode lengths) of a sorted trace."""
    labels = sorted(df["action"].drop_nulls().unique().to_list())
    index = {lab: i for i, lab in enumerate(labels)}
    act = np.array([-1 if a is None else index[a] for a in df["action"].to_list()], dtype=np.int64)
    episode = df["episode"].to_numpy()
    change = np.flatnonzero(np.diff(episode) != 0) + 1
    bounds = np.concatenate([[0], change, [episode.size]])
    return act, labels, np.diff(bounds).astype(np.int64)


def trace_to_readings(trace: pl.DataFrame, columns: list[str] | tuple[str, ...]) -> TraceArrays:
    """A TRACE's continuous observations as :class:`TraceArrays` with ``obs`` (N, D) float64.

    ``columns`` name float columns of the trace (its extra columns, or ``reward``), in the order of
    ``obs``'s columns; ``obs_labels`` = the column names.  Rows, actions and episodes as
    :func:`trace_to_arrays`.  A missing column or a null / non-finite value is an InputError.
    """
    if not isinstance(trace, pl.DataFrame):
        trace = pl.from_arrow(trace)
    if not columns:
        raise InputError("trace: no observation columns were named (expected at least one float column)")
    for col in ("episode", "step", "action", *columns):
        if col not in trace.columns:
            have = [c for c in trace.columns if c not in ("episode", "step", "t_ns", "action", "obs")]
            raise InputError(f"trace: missing column '{col}' (float columns present: {have})")
    if trace.height == 0:
        raise InputError("trace: the table has no rows")
    df = trace.select(
        pl.col("episode").cast(pl.Int64),
        pl.col("step").cast(pl.Int64),
        pl.col("action").cast(pl.String),
        *[pl.col(c).cast(pl.Float64) for c in columns],
    ).sort(["episode", "step"], maintain_order=True)
    x = np.column_stack([df[c].to_numpy().astype(np.float64) for c in columns]) if df.height else np.empty((0, 0))
    bad = ~np.isfinite(x).all(axis=1)
    if bad.any():
        r = int(np.flatnonzero(bad)[0])
        col = columns[int(np.flatnonzero(~np.isfinite(x[r]))[0])]
        raise InputError(f"trace: column '{col}' is null or not finite at row {r} (episode {df['episode'][r]}, "
                         f"step {df['step'][r]}); continuous learners need a reading per step")
    act, labels, lengths = _actions_and_lengths(df)
    return TraceArrays(obs=np.ascontiguousarray(x), act=act, lengths=lengths, obs_labels=tuple(columns),
                       action_labels=tuple(labels), episode=df["episode"].to_numpy(), step=df["step"].to_numpy())


def check_actions(ta: TraceArrays) -> None:
    """InputError (one line) unless every step but an episode's last has an action."""
    inside = np.ones(ta.act.shape[0], dtype=bool)
    inside[np.cumsum(ta.lengths) - 1] = False
    bad = np.flatnonzero(inside & (ta.act < 0))
    if bad.size:
        t = int(bad[0])
        raise InputError(f"trace: no action at episode {ta.episode[t]}, step {ta.step[t]} (only an episode's last "
                         "step may lack one)")


def obs_index(obs_labels, symbol) -> int:
    """Model observation index of a world percept symbol, -1 if the model never saw it."""
    try:
        return list(obs_labels).index(str(symbol))
    except ValueError:
        return -1


def action_index(action_labels, label) -> int:
    """Model action index of an action label, -1 if the model never saw it."""
    try:
        return list(action_labels).index(str(label))
    except ValueError:
        return -1
