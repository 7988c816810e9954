"""Toy source, transform and gathering stages for framework tests."""

from __future__ import annotations

import os
import time
from pathlib import Path

import polars as pl
import pyarrow as pa

from statemerge.pipeline import FILE, Input, Item, Json, Param, Table, TableSchema, Text, stage
from toyproj.helpers import noisy_counts

COUNTS = TableSchema("toy_counts", (pa.field("i", pa.int64(), False), pa.field("v", pa.int64(), False)))
SECRET = TableSchema("toy_truth", (pa.field("i", pa.int64(), False),), truth=True)
TOTAL = TableSchema("toy_total", (pa.field("total", pa.int64(), False),))


@stage(name="toy_source", kind="source",
       params=[Param("n", int, default=5, ge=1, le=10_000), Param("seed", int, default=0, ge=0)],
       outputs={"counts": Table(COUNTS), "truth": Table(SECRET)},
       example=lambda: ({}, {"n": 4}))
def toy_source(*, n: int, seed: int) -> dict:
    """Seeded random counts."""
    v = noisy_counts(n, seed)
    return {"counts": pl.DataFrame({"i": range(n), "v": v}), "truth": pl.DataFrame({"i": range(n)})}


@stage(name="toy_scale", kind="transform", inputs={"counts": Input(COUNTS)},
       params=[Param("factor", int, default=2, ge=0), Param("sleep_s", float, default=0.0, ge=0.0),
               Param("fail", bool, default=False)],
       outputs={"counts": Table(COUNTS)},
       example=lambda: ({"counts": pl.DataFrame({"i": [0, 1], "v": [3, 4]})}, {}))
def toy_scale(counts: pl.DataFrame, *, factor: int, sleep_s: float, fail: bool) -> dict:
    """Multiply v by factor (optionally slowly, for kill tests)."""
    if sleep_s:
        marker = os.environ.get("TOY_MARKER")
        if marker:
            open(marker, "w").close()
        time.sleep(sleep_s)
    if fail:
        raise RuntimeError("told to fail")
    return {"counts": counts.with_columns(pl.col("v") * factor)}


@stage(name="toy_sum", kind="report", inputs={"parts": Input(COUNTS, many=True)},
       outputs={"total": Table(TOTAL), "coords": Json(), "note": Text()},
       example=lambda: ({"parts": [Item({"seed": 0}, pl.DataFrame({"i": [0], "v": [5]}))]}, {}))
def toy_sum(parts: list[Item]) -> dict:
    """Sum every gathered part."""
    total = sum(int(p.value["v"].sum()) for p in parts)
    return {"total": pl.DataFrame({"total": [total]}), "coords": [p.coords for p in parts],
            "note": f"{len(parts)} parts, total {total}\n"}


@stage(name="toy_file", kind="transform", inputs={"data": Input(FILE)}, outputs={"size": Table(TOTAL)},
       example=lambda: ({"data": b"\x89MCAP0\r\n" + b"\x00" * 8}, {}))  # a FILE example is published as MCAP
def toy_file(data: Path) -> dict:
    """The size of an external file or folder entry, in bytes."""
    return {"size": pl.DataFrame({"total": [data.stat().st_size]})}
