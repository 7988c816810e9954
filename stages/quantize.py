"""Transform stages: k-means quantization of continuous trace columns into observation symbols.

``quantize`` fits a codebook (scikit-learn KMeans, :class:`statemerge.algorithms.quantize.KMeansQuantizer`)
on chosen continuous columns of a TRACE and writes the trace with ``obs`` = the symbol of each step, plus
the codebook as an artifact of its own (CODEBOOK). ``apply_codebook`` maps another trace through a stored
codebook without refitting (a test trace, or the readings a closed-loop evaluation sees live). Any trace
with continuous columns can be quantized: the IR ring of the infrared grid robot, the wall-follower's
ranges, the arm's delay-embedding features.

``columns`` lists column names or shell-style patterns (``"ir*"``), matched against the trace's extra
columns in the trace's column order. The trace's own ``obs`` column, if it had symbols, is replaced; the
manifest warns about it.
"""

from __future__ import annotations

import fnmatch
import warnings
from typing import Any

import numpy as np
import polars as pl

from statemerge.algorithms.quantize import Codebook, KMeansQuantizer
from statemerge.pipeline import Input, InputError, Param, Table, stage
from statemerge.schemas.codebook import CODEBOOK
from statemerge.schemas.trace import TRACE
from statemerge.stages._shared import estimator_kwargs, params_of

_BASE = ("episode", "step", "t_ns", "action", "obs", "reward")


def _check_columns(value: list[Any]) -> None:
    if not value or not all(isinstance(v, str) and v for v in value):
        raise ValueError("columns must be a non-empty list of column names or patterns")


def select_columns(trace: pl.DataFrame, patterns: list[str]) -> list[str]:
    """The trace's continuous columns matching ``patterns``, in the trace's column order."""
    extra = [c for c in trace.columns if c not in _BASE]
    chosen = [c for c in extra if any(fnmatch.fnmatchcase(c, p) for p in patterns)]
    missing = [p for p in patterns if not any(fnmatch.fnmatchcase(c, p) for c in extra)]
    if missing:
        raise InputError(f"trace: no continuous column matches '{missing[0]}' (columns: {', '.join(extra) or 'none'})")
    return chosen


def readings(trace: pl.DataFrame, columns: list[str]) -> np.ndarray:
    """The (N, D) float readings of ``columns``; nulls or non-finite values -> one-line InputError."""
    X = trace.select([pl.col(c).cast(pl.Float64) for c in columns]).to_numpy()
    bad = ~np.isfinite(X)
    if bad.any():
        t, c = map(int, np.argwhere(bad)[0])
        raise InputError(f"trace: column '{columns[c]}' is null or not finite at row {t} (episode "
                         f"{trace['episode'][t]}, step {trace['step'][t]}); quantize needs finite readings")
    return X


def with_symbols(trace: pl.DataFrame, symbols: np.ndarray) -> pl.DataFrame:
    """The trace with ``obs`` = symbols (warns, into the manifest, if it replaced existing symbols)."""
    if "obs" in trace.columns and trace["obs"].null_count() < trace.height:
        warnings.warn("the trace's own 'obs' symbols were replaced by the quantized ones", stacklevel=2)
    return trace.with_columns(pl.Series("obs", symbols, dtype=pl.Int32))


def _example_trace() -> pl.DataFrame:
    rng = np.random.default_rng(0)
    n = 24
    centre = np.repeat([[5.0, 30.0], [30.0, 5.0], [18.0, 18.0]], n // 3, axis=0)
    x = centre + rng.normal(0, 0.5, size=(n, 2))
    return pl.DataFrame({"episode": [0] * n, "step": list(range(n)), "t_ns": [i * 10**9 for i in range(n)],
                         "action": ["fwd"] * (n - 1) + [None], "obs": [None] * n, "reward": [None] * n,
                         "ir00": x[:, 0], "ir01": x[:, 1]},
                        schema={"episode": pl.Int32, "step": pl.Int32, "t_ns": pl.Int64, "action": pl.String,
                                "obs": pl.Int32, "reward": pl.Float64, "ir00": pl.Float64, "ir01": pl.Float64})


COLUMNS = Param("columns", list, default=["ir*"], check=_check_columns,
                doc="continuous columns to quantize: names or shell patterns, e.g. ['ir*']")


@stage(
    name="quantize",
    kind="transform",
    inputs={"trace": Input(TRACE)},
    params=[COLUMNS, *params_of(KMeansQuantizer)],
    outputs={"trace": Table(TRACE), "codebook": Table(CODEBOOK)},
    example=lambda: ({"trace": _example_trace()}, {"n_symbols": 3, "n_init": 2}),
)
def quantize(trace: pl.DataFrame, *, columns: list[str], **params: Any) -> dict[str, Any]:
    """Fit a k-means codebook on continuous columns and replace ``obs`` by the symbol of each step."""
    cols = select_columns(trace, columns)
    X = readings(trace, cols)
    if params["n_symbols"] > X.shape[0]:
        raise InputError(f"stage 'quantize': parameter 'n_symbols' = {params['n_symbols']} exceeds the number of "
                         f"steps in the trace ({X.shape[0]})")
    q = KMeansQuantizer(**estimator_kwargs(params)).fit(X, cols)
    if q.n_distinct_ < q.n_symbols:
        warnings.warn(f"only {q.n_distinct_} distinct readings for {q.n_symbols} symbols; some symbols are never used",
                      stacklevel=1)
    return {"trace": with_symbols(trace, q.labels_), "codebook": q.codebook_.to_table()}


@stage(
    name="apply_codebook",
    kind="transform",
    inputs={"trace": Input(TRACE), "codebook": Input(CODEBOOK)},
    outputs={"trace": Table(TRACE)},
    example=lambda: ({"trace": _example_trace(),
                      "codebook": KMeansQuantizer(3, n_init=2).fit(readings(_example_trace(), ["ir00", "ir01"]),
                                                                   ["ir00", "ir01"]).codebook_.to_table()}, {}),
)
def apply_codebook(trace: pl.DataFrame, codebook: pl.DataFrame) -> dict[str, Any]:
    """Map a trace's continuous columns through a stored codebook (no refitting); ``obs`` = the symbols."""
    try:
        cb = Codebook.from_table(codebook)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    missing = [c for c in cb.columns if c not in trace.columns]
    if missing:
        raise InputError(f"trace: no column '{missing[0]}', which the codebook was fitted on")
    return {"trace": with_symbols(trace, cb.transform(readings(trace, list(cb.columns))))}
