"""A POMDP model stored as one long Parquet table.

Columns:
  kind   string: "T" (transition), "E" (emission), "pi" (initial), "R" (state reward),
         "X" (experienced flag of an (a, s) row; p = 1.0 or 0.0),
         "action" / "obs" (labels: i = index, label = text)
  a      int32, nullable: action index (T and X rows)
  i      int32: state index (T, E, pi, R, X) or label index
  j      int32, nullable: next state (T) or observation (E)
  p      float64, nullable: the probability / reward value
  label  string, nullable
Only non-zero T and E entries are stored; the shape rows ("shape", i=0..2, p = S, A, O) make
empty rows recoverable.
"""

from __future__ import annotations

import pyarrow as pa

from statemerge.pipeline.schema import TableSchema

MODEL = TableSchema(
    name="pomdp_model",
    fields=(
        pa.field("kind", pa.string(), False),
        pa.field("a", pa.int32(), True),
        pa.field("i", pa.int32(), False),
        pa.field("j", pa.int32(), True),
        pa.field("p", pa.float64(), True),
        pa.field("label", pa.string(), True),
    ),
    doc="A discrete POMDP (T per action, E, pi, optional R) in long format.",
)

STATE_LABELS = TableSchema(
    name="state_labels",
    fields=(
        pa.field("episode", pa.int32(), False),
        pa.field("step", pa.int32(), False),
        pa.field("state", pa.int32(), False),
    ),
    doc="The learned state label of every trace step (SMTC, BFMM, Viterbi of BW).",
)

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
