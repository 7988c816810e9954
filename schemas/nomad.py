"""Result tables of the infrared grid robot (thesis 5.4, Table 5.6; 4.4.1).

RUNS: one row per closed-loop run from one start state.
  world    string  the world (e.g. "A")
  learner  string  "smtc_cbf", "bfmm", "baum_welch", "sga", "oracle", "percept_as_state", "uninformed", "true",
                   "random"
  planner  string  "AP", "MLS", "Voting", "QMDP", or "Random" (random actions)
  trial    int32   the trial (exploration trace, quantizer, learner and evaluation seeds), 0-based
  run      int32   the repetition inside a trial (random actions: 0..runs-1; a planner: 0)
  start    int32   the start state (grid pose index of the world, sorted by x, y, heading)
  actions  int32   actions the robot took to reach the goal; null if it did not within the budget
  reward   float64 gamma ** (actions + reward_offset), 0 if the goal was not reached

TABLE_56: one row per (learner, planner) cell of Table 5.6, over the trials' scores (a score = the mean reward
over the start states of one run): n, mean, sd (sample), z against the pooled random runs (thesis 5.4's
formula), better (z > 1.96), the thesis's mean / sd / z (null where the thesis has no such cell), and
efficiency = mean / the oracle-label model's mean for the same planner.

POSE_LABELS: one row per true grid pose of a quantized trace (repeatability and aliasing, thesis 4.4.1).
  symbols  int32   the number of k-means symbols of the quantization
  run      int32   which run (exploration seed) of the analysis, 0-based in sweep order
  state    int32   grid pose index; pose: its label "(x,y,heading)"; x_in, y_in, heading_deg
  visits   int32   steps of the trace at that pose
  n_labels int32   distinct k-means labels seen there (repeatable: 1)
  labels   string  those labels, "3,7" (most frequent first)
  top_share float64 the share of the visits that got the most frequent label
  poses_of_top int32 how many poses share this pose's most frequent label (aliasing)
"""

from __future__ import annotations

import pyarrow as pa

from statemerge.pipeline.schema import TableSchema

RUNS = TableSchema(
    name="nomad_runs",
    fields=(
        pa.field("world", pa.string(), False),
        pa.field("learner", pa.string(), False),
        pa.field("planner", pa.string(), False),
        pa.field("trial", pa.int32(), False),
        pa.field("run", pa.int32(), False),
        pa.field("start", pa.int32(), False),
        pa.field("actions", pa.int32(), True),
        pa.field("reward", pa.float64(), False),
    ),
    doc="Closed-loop runs of the infrared grid robot: actions to the goal and reward per start state.",
)

TABLE_56 = TableSchema(
    name="nomad_table_5_6",
    fields=(
        pa.field("learner", pa.string(), False),
        pa.field("planner", pa.string(), False),
        pa.field("n", pa.int32(), False),
        pa.field("mean", pa.float64(), False),
        pa.field("sd", pa.float64(), False),
        pa.field("z", pa.float64(), True),
        pa.field("better", pa.bool_(), True),
        pa.field("thesis_mean", pa.float64(), True),
        pa.field("thesis_sd", pa.float64(), True),
        pa.field("thesis_z", pa.float64(), True),
        pa.field("efficiency", pa.float64(), True),
    ),
    doc="Table 5.6 cells: mean +- sd / z over trials, the thesis's values beside ours, efficiency vs the oracle.",
)

POSE_LABELS = TableSchema(
    name="nomad_pose_labels",
    fields=(
        pa.field("symbols", pa.int32(), False),
        pa.field("run", pa.int32(), False),
        pa.field("state", pa.int32(), False),
        pa.field("pose", pa.string(), False),
        pa.field("x_in", pa.float64(), False),
        pa.field("y_in", pa.float64(), False),
        pa.field("heading_deg", pa.float64(), False),
        pa.field("visits", pa.int32(), False),
        pa.field("n_labels", pa.int32(), False),
        pa.field("labels", pa.string(), False),
        pa.field("top_share", pa.float64(), False),
        pa.field("poses_of_top", pa.int32(), False),
    ),
    doc="k-means labels per true pose of a trace: repeatability (labels per pose) and aliasing (poses per label).",
)
