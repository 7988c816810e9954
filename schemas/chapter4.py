"""Chapter 4 artifacts: the learners' convergence traces and the report's per-run figures.

CONVERGENCE: one row per learned quantity per iteration of one learning run (every iterate, from the
initial parameters at iteration 0), long format:

  learner    "bw" or "sga"
  iteration  number of updates applied (0 = the initialisation)
  kind       "loglik"  log P(trace | parameters), nats (a, i, j null)
             "T"       P(s_j | s_i, a)                     (a = action, i, j = states)
             "mean"    Gaussian mean of column j in state i (the readings' units)
             "var"     its variance (units squared)
             "R"       the utility of state i used by the policy check
             "Q"       Q(s_i, a) after the value iteration of the policy check (utility units)
  a, i, j    int32, nullable, as above
  value      float64
  label      the action label ("T", "Q") or the column name ("mean", "var"); else null

Learned states are numbered as the learner numbers them: the discrete learners of 4.3 are given the
true emissions, which anchor state i to percept i + 1; Gaussian states are matched to the true ones
by the report (nearest means), never by the learner.

RUNS: one row per (part, setting, run, metric) of the report, long format: part ("bw_vs_sga",
"policy", "gaussian"), setting (e.g. "hmm eta=0.03", "pomdp obs 20%", "50 cases kmeans"), seed,
metric (e.g. "loglik_gap_at_bw_convergence", "policy_first_correct"), value.
"""

from __future__ import annotations

import pyarrow as pa

from statemerge.pipeline.schema import TableSchema

CONVERGENCE = TableSchema(
    name="chapter4_convergence",
    fields=(
        pa.field("learner", pa.string(), False),
        pa.field("iteration", pa.int32(), False),
        pa.field("kind", pa.string(), False),
        pa.field("a", pa.int32(), True),
        pa.field("i", pa.int32(), True),
        pa.field("j", pa.int32(), True),
        pa.field("value", pa.float64(), False),
        pa.field("label", pa.string(), True),
    ),
    doc="Per-iteration log-likelihood, transitions, means, utilities and Q-values of a Chapter 4 learning run.",
)

RUNS = TableSchema(
    name="chapter4_runs",
    fields=(
        pa.field("part", pa.string(), False),
        pa.field("setting", pa.string(), False),
        pa.field("seed", pa.int32(), False),
        pa.field("metric", pa.string(), False),
        pa.field("value", pa.float64(), True),
    ),
    doc="Per-run figures of the Chapter 4 report (null = not reached, e.g. a policy never correct).",
)
