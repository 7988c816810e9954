"""Benchmark result tables (issue 4): one row per (world, learner, planner, trial), and their summary.

ROWS columns: world (e.g. "easy4_na"), learner ("smtc_cbf", "bfmm", "baum_welch", "sga", "oracle",
"true", "random", "random_exact"), planner ("AP", "MLS", "Voting", "QMDP", or "Random" for the random
baseline), trial (0-based; -1 for exact values), reward (mean over start states of 0.9^steps, 0..1).

TABLE_ROWS: the rows gathered by the report, with the exploration ``protocol`` of the trace they were learned
from (null for baselines that use no trace: the true model, random actions).

SUMMARY: one row per (protocol, world, learner, planner): n trials, mean, sd (sample), the 95% CI of the
mean, the random baseline used (mean_random, simulated; random_exact), z of thesis 5.4 against random and
against the uninformed model's cell (same world and planner), better (significantly better than random at
5%), better_uninformed, bold (better than both), the thesis's published value for comparison (null where the
thesis has none), and efficiency = mean / the oracle's mean for the same world and planner.

EXPLORATION: per exploration trace (world, trial): steps, episodes and goal visits. Computed from the
simulator's state sequence, so it is ground truth (``truth=True``: only evaluation and report stages read it).
"""

from __future__ import annotations

import pyarrow as pa

from statemerge.pipeline.schema import TableSchema

ROWS = TableSchema(
    name="benchmark_rows",
    fields=(
        pa.field("world", pa.string(), False),
        pa.field("learner", pa.string(), False),
        pa.field("planner", pa.string(), False),
        pa.field("trial", pa.int32(), False),
        pa.field("reward", pa.float64(), False),
    ),
    doc="Closed-loop reward per (world, learner, planner, trial), averaged over start states.",
)

TABLE_ROWS = TableSchema(
    name="benchmark_table_rows",
    fields=(*ROWS.fields, pa.field("protocol", pa.string(), True)),
    doc="Benchmark rows gathered by the report, with the exploration protocol (null: uses no trace).",
)

SUMMARY = TableSchema(
    name="benchmark_summary",
    fields=(
        pa.field("protocol", pa.string(), True),
        pa.field("world", pa.string(), False),
        pa.field("learner", pa.string(), False),
        pa.field("planner", pa.string(), False),
        pa.field("n", pa.int32(), False),
        pa.field("mean", pa.float64(), False),
        pa.field("sd", pa.float64(), False),
        pa.field("ci_low", pa.float64(), False),
        pa.field("ci_high", pa.float64(), False),
        pa.field("mean_random", pa.float64(), True),
        pa.field("random_exact", pa.float64(), True),
        pa.field("z", pa.float64(), True),
        pa.field("better", pa.bool_(), True),
        pa.field("z_uninformed", pa.float64(), True),
        pa.field("better_uninformed", pa.bool_(), True),
        pa.field("bold", pa.bool_(), True),
        pa.field("thesis", pa.float64(), True),
        pa.field("efficiency", pa.float64(), True),
    ),
    doc="Per-cell statistics of the benchmark rows, with the thesis's value beside ours.",
)

EXPLORATION = TableSchema(
    name="benchmark_exploration",
    fields=(
        pa.field("world", pa.string(), False),
        pa.field("trial", pa.int32(), False),
        pa.field("steps", pa.int32(), False),
        pa.field("episodes", pa.int32(), False),
        pa.field("goal_visits", pa.int32(), False),
    ),
    doc="Goal visits, steps and logged episodes of one exploration trace (from the true states).",
    truth=True,
)
