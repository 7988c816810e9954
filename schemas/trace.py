"""The canonical trace: one row per control step (what learners may read).

At step t the robot perceives o_t, then takes a_t (the thesis's O[t], A[t]).

Columns:
  episode  int32    episode index, 0-based; learners never count a transition across episodes
  step     int32    step index inside the episode, 0-based
  t_ns     int64    log time of the control step, nanoseconds
  action   dictionary<int32, string>, nullable; null = no action taken (the episode ended here)
  obs      int32, nullable: the discrete observation symbol (null when the source has none)
  reward   float64, nullable
  <name>   float64: any further columns are named continuous observations (e.g. ``ir1`` in metres)
"""

from __future__ import annotations

import pyarrow as pa

from statemerge.pipeline.schema import TableSchema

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
