"""The recipe of a ``features`` stage run, as a one-row table (so a closed-loop controller can compute
the same features from live frames as the stage did from the logged trace).

Columns: components (the frame components, in order, e.g. ["dx", "dy"]), n_frames (frames per
step), window and stride of the delay embedding, stats (``<quantity>_<stat>`` names), norm_name (the
quantity name of the frame norm, e.g. "H") and columns (the feature column names, in order).
See statemerge.algorithms.features.FeatureSpec.
"""

from __future__ import annotations

import pyarrow as pa

from statemerge.pipeline.schema import TableSchema

FEATURE_SPEC = TableSchema(
    name="feature_spec",
    fields=(
        pa.field("components", pa.list_(pa.string()), False),
        pa.field("n_frames", pa.int32(), False),
        pa.field("window", pa.int32(), False),
        pa.field("stride", pa.int32(), False),
        pa.field("stats", pa.list_(pa.string()), False),
        pa.field("norm_name", pa.string(), False),
        pa.field("columns", pa.list_(pa.string()), False),
    ),
    doc="One row: how the features stage computed its feature columns from per-step frames.",
)
