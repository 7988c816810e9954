"""The codebook of a quantizer (algorithms/quantize.py): one row per (symbol, column).

Columns:
  symbol  int32   observation symbol 0..K-1 (numbered by first appearance in the fitting data)
  column  string  the trace column (a continuous reading, e.g. ``ir03``) this coordinate belongs to
  center  float64 the symbol's centre in that column, in the reading's own units
  offset  float64 the column's offset in the clustering space (its mean under "standard" scaling, else 0)
  scale   float64 the column's scale in the clustering space (its sd under "standard" scaling, else 1)
A reading x maps to the symbol whose centre is nearest to it in ``(x - offset) / scale``.
"""

from __future__ import annotations

import pyarrow as pa

from statemerge.pipeline.schema import TableSchema

CODEBOOK = TableSchema(
    name="codebook",
    fields=(
        pa.field("symbol", pa.int32(), False),
        pa.field("column", pa.string(), False),
        pa.field("center", pa.float64(), False),
        pa.field("offset", pa.float64(), False),
        pa.field("scale", pa.float64(), False),
    ),
    doc="k-means codebook: centre of each observation symbol per continuous column, and the column scaling.",
)
