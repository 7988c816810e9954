"""Schemas of the perimeter experiment (thesis Chapter 6): the D(l) curve of the period search, and the
localization metrics and per-step traces of the ``localize`` stage; the report's summary over noise seeds."""

from __future__ import annotations

import pyarrow as pa

from statemerge.pipeline.schema import TableSchema

PERIOD_CURVE = TableSchema(
    name="period_curve",
    fields=(
        pa.field("lag", pa.int32(), False),
        pa.field("D", pa.float64(), False),
        pa.field("best", pa.bool_(), False),
    ),
    doc="Trajectory mismatch D(l) of Algorithm 3 for each candidate period l; best marks L = argmin D.",
)

LOCALIZATION_METRICS = TableSchema(
    name="localization_metrics",
    fields=(
        pa.field("case", pa.string(), False),
        pa.field("section", pa.int32(), False),
        pa.field("n_steps", pa.int32(), False),
        pa.field("period", pa.int32(), False),
        pa.field("true_period", pa.float64(), False),
        pa.field("period_err_pct", pa.float64(), False),
        pa.field("step_cm", pa.float64(), False),
        pa.field("resets", pa.int32(), False),
        pa.field("t_localize", pa.int32(), True),
        pa.field("t_first", pa.int32(), True),
        pa.field("median_err_cm", pa.float64(), True),
        pa.field("mean_err_cm", pa.float64(), True),
        pa.field("median_err_steps", pa.float64(), True),
        pa.field("median_first_cm", pa.float64(), True),
        pa.field("median_first_steps", pa.float64(), True),
        pa.field("frac_under_tol", pa.float64(), False),
    ),
    doc="Localization metrics per test section: errors from t_localize on (median_err_*) and from the "
        "first fix t_first on (median_first_*); null if it never localized / never got under the tolerance.",
)

LOCALIZATION_STEPS = TableSchema(
    name="localization_steps",
    fields=(
        pa.field("case", pa.string(), False),
        pa.field("section", pa.int32(), False),
        pa.field("step", pa.int32(), False),
        pa.field("state", pa.int32(), False),
        pa.field("true_state", pa.int32(), False),
        pa.field("est_arc_m", pa.float64(), False),
        pa.field("true_arc_m", pa.float64(), False),
        pa.field("err_cm", pa.float64(), False),
        pa.field("reset", pa.bool_(), False),
    ),
    doc="Per-step most likely state, the state nearest to the true position, and the error.",
)

PERIMETER_SUMMARY = TableSchema(
    name="perimeter_summary",
    fields=(
        pa.field("setting", pa.string(), False),
        pa.field("emission", pa.string(), False),
        pa.field("seed", pa.int32(), False),
        *LOCALIZATION_METRICS.fields,
    ),
    doc="Every localization metrics row of the perimeter sweep with its coordinates (setting, emission, noise "
        "seed; case and section are metrics columns).",
)
