"""The canonical trace: one row per control step (what learners may read).

At step t the robot perceives o_t, then takes a_t (the thesis's O[t], A[t]).

Columns:
  episode  int32    episode index, 0-based; learners never count a transition across episodes
  step     int32    step index inside the episode, 0-based
  t_ns     int64    log time of the control step, nanoseconds
  action   dictionary<int32, string>, nullable; null = no action taken (the episode ended here)
  obs      int32, nullable: the discrete observation symbol (null when the source has none)
  reward   float64, nullable: the reward received during step t (logged in [t_ns[t], t_ns[t+1])); null if none
  <name>   float64: any further columns are named continuous observations (e.g. ``ir1`` in metres)

Written by the ``ingest`` stage from an MCAP log through a source mapping
(statemerge.datasets.mapping); the action dictionary is the mapping's label list when it has one,
else the sorted labels seen.  ``summarize_trace`` is what ``pipeline show`` prints for it.
"""

from __future__ import annotations

from typing import Any

import pyarrow as pa
import pyarrow.compute as pc

from statemerge.pipeline.schema import TableSchema

_REQUIRED = ("episode", "step", "t_ns", "action", "obs", "reward")


def summarize_trace(table: Any) -> dict[str, Any]:
    """What ``pipeline show`` prints for a trace: step and episode counts, time span, action
    histogram, observation summary (symbol histogram; min/mean/max of continuous columns), rewards.
    (The topics mapped are in the ingest artifact's report/manifest meta.)"""
    if not isinstance(table, pa.Table):
        table = table.to_arrow()
    n = table.num_rows
    out: dict[str, Any] = {"steps": n}
    if n == 0:
        out["episodes"] = 0
        return out
    ep = table.column("episode")
    out["episodes"] = len(pc.unique(ep))
    lengths = pc.value_counts(ep).field("counts")
    out["episode_length"] = {"min": pc.min(lengths).as_py(), "max": pc.max(lengths).as_py(),
                             "mean": round(pc.mean(lengths).as_py(), 3)}
    t = table.column("t_ns")
    t0, t1 = pc.min(t).as_py(), pc.max(t).as_py()
    out["time_span_s"] = {"start": t0 / 1e9, "end": t1 / 1e9, "duration": (t1 - t0) / 1e9}

    def hist(col: pa.ChunkedArray) -> dict[str, int]:
        vc = pc.value_counts(col)
        pairs = sorted(zip(vc.field("values").to_pylist(), vc.field("counts").to_pylist()),
                       key=lambda p: (p[0] is None, p[0] if p[0] is not None else 0))
        return {("null" if v is None else str(v)): int(c) for v, c in pairs}

    out["actions"] = hist(table.column("action").cast(pa.string()))
    obs = table.column("obs")
    if obs.null_count < n:
        out["obs_symbols"] = len(pc.unique(obs.drop_null()))
        h = hist(obs)
        out["obs"] = h if len(h) <= 32 else {"(histogram)": f"{len(h)} symbols"}
    cont = {}
    for name in table.column_names:
        if name in _REQUIRED:
            continue
        c = table.column(name)
        cont[name] = {"min": pc.min(c).as_py(), "mean": pc.mean(c).as_py(), "max": pc.max(c).as_py()}
    if cont:
        out["continuous"] = cont
    r = table.column("reward")
    if r.null_count < n:
        out["reward"] = {"steps_with_reward": n - r.null_count, "sum": pc.sum(r).as_py()}
    return out


TRACE = TableSchema(
    name="trace",
    fields=(
        pa.field("episode", pa.int32(), False),
        pa.field("step", pa.int32(), False),
        pa.field("t_ns", pa.int64(), False),
        pa.field("action", pa.dictionary(pa.int32(), pa.string()), True),
        pa.field("obs", pa.int32(), True),
        pa.field("reward", pa.float64(), True),
    ),
    extra=pa.float64(),
    doc="Observable trace, one row per control step.",
    summary=summarize_trace,
)

TRUTH = TableSchema(
    name="truth",
    fields=(
        pa.field("episode", pa.int32(), False),
        pa.field("step", pa.int32(), False),
        pa.field("t_ns", pa.int64(), False),
        pa.field("state", pa.int32(), True),
    ),
    extra=pa.float64(),
    truth=True,
    doc="Simulator ground truth per control step (true state index and/or pose columns such as "
        "x_m, y_m, theta_rad, arc_m). Evaluation stages only.",
)
