"""Transform stage: trajectory features of per-step frames (delay embedding, summary statistics).

Generic over any trace whose control step holds F frames of C components as columns
``<component>_00 .. <component>_<F-1>`` (the ingest mapping's ``frames`` entry makes them, e.g.
20 camera frames of a revolution as ``dx_*``, ``dy_*``).  Params choose the features
(statemerge.algorithms.features): a delay embedding of ``window`` frames ``stride`` apart, and
``stats`` such as ``H_mean`` (mean frame norm, H = |(dx, dy)|, the thesis's substitute for
height) or ``dx_max``.  Outputs the trace with the feature columns added (the frame columns
dropped unless ``keep_frames``) and the recipe (``spec``) a closed-loop controller applies to live
frames.
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from statemerge.algorithms.features import FeatureSpec
from statemerge.pipeline import Input, InputError, Param, ParamError, Table, stage
from statemerge.schemas.features import FEATURE_SPEC
from statemerge.schemas.trace import TRACE

_REQUIRED = [f.name for f in TRACE.fields]


def frame_columns(names: list[str], components: list[str]) -> tuple[dict[str, list[str]], int]:
    """The frame columns of each component, in frame order, and F; raises InputError if they disagree."""
    cols: dict[str, list[str]] = {}
    for c in components:
        pat = re.compile(rf"^{re.escape(c)}_(\d+)$")
        found = sorted(((int(m.group(1)), n) for n in names if (m := pat.match(n))), key=lambda p: p[0])
        if not found:
            raise InputError(f"trace: no frame columns '{c}_00', '{c}_01', ... for component '{c}' "
                             f"(columns: {names})")
        idx = [i for i, _ in found]
        if idx != list(range(len(idx))):
            raise InputError(f"trace: frame columns of '{c}' must be numbered 0..F-1, found {idx}")
        cols[c] = [n for _, n in found]
    sizes = {c: len(v) for c, v in cols.items()}
    if len(set(sizes.values())) != 1:
        raise InputError(f"trace: components have different numbers of frame columns: {sizes}")
    return cols, next(iter(sizes.values()))


def trace_frames(trace: pa.Table, components: list[str]) -> tuple[np.ndarray, list[str]]:
    """(N, F, C) float array of the trace's frame columns (rows in table order) and their names."""
    cols, F = frame_columns(trace.column_names, components)
    arr = np.stack([np.stack([trace.column(n).to_numpy(zero_copy_only=False).astype(float) for n in cols[c]], axis=1)
                    for c in components], axis=2)
    return arr, [n for c in components for n in cols[c]]


def _example() -> tuple[dict[str, Any], dict[str, Any]]:
    rng = np.random.default_rng(0)
    n, F = 6, 4
    cols: dict[str, Any] = {"episode": pa.array([0, 0, 0, 1, 1, 1], pa.int32()),
                            "step": pa.array([0, 1, 2, 0, 1, 2], pa.int32()),
                            "t_ns": pa.array(np.arange(n, dtype=np.int64) * 10**8),
                            "action": pa.array(["a", "b", None, "a", "a", None]).dictionary_encode(),
                            "obs": pa.nulls(n, pa.int32()), "reward": pa.nulls(n, pa.float64())}
    for c in ("dx", "dy"):
        for i in range(F):
            cols[f"{c}_{i:02d}"] = pa.array(rng.normal(0, 10, n))
    return {"trace": pa.table(cols)}, {"window": 6, "stats": ["H_mean", "H_max"]}


@stage(
    name="features",
    kind="transform",
    inputs={"trace": Input(TRACE, as_arrow=True, doc="a trace with per-step frame columns <component>_<i>")},
    params=[
        Param("components", list, default=["dx", "dy"], doc="frame components (column prefixes), in order"),
        Param("window", int, default=0, ge=0, doc="frames in the delay embedding (0: none)"),
        Param("stride", int, default=1, ge=1, doc="frames between embedded frames (the delay)"),
        Param("stats", list, default=["H_mean"],
              doc="summary statistics <quantity>_<stat> over a step's frames; quantity: a component or norm_name; "
                  "stat: mean, min, max, std, median, range, first, last"),
        Param("norm_name", str, default="H", doc="the quantity name of the frame norm |(components)|"),
        Param("keep_frames", bool, default=False, doc="keep the input's frame columns in the output"),
    ],
    outputs={"trace": Table(TRACE), "spec": Table(FEATURE_SPEC)},
    example=_example,
)
def features(trace: pa.Table, *, components: list, window: int, stride: int, stats: list, norm_name: str,
             keep_frames: bool) -> dict:
    """Delay embedding and summary statistics of per-step frames (thesis 7.3-7.5), generic over sensors."""
    if not components or not all(isinstance(c, str) and c for c in components) or len(set(components)) < len(
            components):
        raise ParamError(f"stage 'features': parameter 'components' must be a list of distinct names, "
                         f"got {components!r}")
    if not all(isinstance(s, str) for s in stats):
        raise ParamError(f"stage 'features': parameter 'stats' must be a list of names, got {stats!r}")
    if trace.num_rows == 0:
        raise InputError("trace: the table has no rows")
    order = pc.sort_indices(trace, [("episode", "ascending"), ("step", "ascending")])
    trace = trace.take(order)
    X, frame_names = trace_frames(trace, list(components))
    try:
        spec = FeatureSpec(tuple(components), X.shape[1], window, stride, tuple(stats), norm_name)
    except ValueError as e:
        raise ParamError(f"stage 'features': {e}") from None
    names = spec.columns()
    clash = sorted(set(names) & (set(trace.column_names) - set(frame_names)))
    if clash:
        raise ParamError(f"stage 'features': feature column {clash[0]!r} already exists in the trace")
    try:
        F, info = spec.transform(X, trace.column("episode").to_numpy())
    except ValueError as e:
        raise InputError(f"trace: {e}") from None
    keep = [n for n in trace.column_names if keep_frames or n not in frame_names]
    out = trace.select(keep)
    for j, n in enumerate(names):
        out = out.append_column(n, pa.array(F[:, j]))
    d = spec.to_dict()
    spec_table = pa.table({k: [d[k]] for k in ("components", "n_frames", "window", "stride", "stats", "norm_name",
                                                 "columns")})
    return {"trace": out, "spec": spec_table, "_meta": {"features": len(names), **info}}
