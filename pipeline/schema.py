"""Typed artifact declarations: Arrow table schemas and file kinds.

A :class:`TableSchema` names an Arrow schema.  ``extra`` allows further
columns of one Arrow type (used for the named continuous observation columns
of a trace).  ``truth=True`` marks ground truth: only stages of kind
``evaluation`` may take such an input (checked when a stage is declared).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import pyarrow as pa

from statemerge.pipeline.errors import SchemaError

__all__ = ["TableSchema", "validate_table"]


@dataclass(frozen=True)
class TableSchema:
    """A named Arrow schema for a Parquet artifact.

    name:     schema name shown in manifests and errors, e.g. ``"trace"``.
    fields:   the required columns, in order.
    extra:    Arrow type allowed for additional columns (None: no extra columns).
    truth:    ground truth; only evaluation stages may read it.
    summary:  optional ``f(table) -> dict`` used by ``pipeline show``.
    """

    name: str
    fields: tuple[pa.Field, ...]
    extra: pa.DataType | None = None
    truth: bool = False
    doc: str = ""
    summary: Callable[[pa.Table], dict[str, Any]] | None = field(default=None, compare=False)

    @property
    def arrow(self) -> pa.Schema:
        return pa.schema(list(self.fields))

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "truth": self.truth,
            "fields": [{"name": f.name, "type": str(f.type), "nullable": f.nullable} for f in self.fields],
            "extra": None if self.extra is None else str(self.extra),
        }


def validate_table(table: Any, schema: TableSchema, where: str) -> pa.Table:
    """Return ``table`` as a pyarrow Table conforming to ``schema``.

    Accepts a pyarrow Table or a polars DataFrame.  Columns are reordered to
    the declared order (extras after, sorted by name) and cast where the cast
    is lossless (e.g. large_string -> dictionary). Raises SchemaError naming
    ``where`` (stage/output), the column, the expected and the found type.
    """
    if not isinstance(table, pa.Table):
        to_arrow = getattr(table, "to_arrow", None)
        if to_arrow is None:
            raise SchemaError(f"{where}: expected a table for schema '{schema.name}', got {type(table).__name__}")
        table = to_arrow()
    names = table.column_names
    out_cols: list[pa.Array | pa.ChunkedArray] = []
    out_fields: list[pa.Field] = []
    for f in schema.fields:
        if f.name not in names:
            raise SchemaError(f"{where}: schema '{schema.name}' requires column '{f.name}' ({f.type}), "
                              f"found columns {names}")
        col = table.column(f.name)
        col = _cast(col, f.type, where, schema.name, f.name)
        if not f.nullable and col.null_count:
            raise SchemaError(f"{where}: column '{f.name}' of schema '{schema.name}' must not be null, "
                              f"found {col.null_count} nulls")
        out_cols.append(col)
        out_fields.append(pa.field(f.name, f.type, f.nullable))
    declared = {f.name for f in schema.fields}
    extras = sorted(n for n in names if n not in declared)
    if extras and schema.extra is None:
        raise SchemaError(f"{where}: schema '{schema.name}' allows no extra columns, found {extras}")
    for n in extras:
        col = _cast(table.column(n), schema.extra, where, schema.name, n)
        out_cols.append(col)
        out_fields.append(pa.field(n, schema.extra, True))
    return pa.Table.from_arrays(out_cols, schema=pa.schema(out_fields))


def _cast(col: pa.ChunkedArray, typ: pa.DataType, where: str, schema: str, name: str) -> pa.ChunkedArray:
    if col.type == typ:
        return col
    try:
        if pa.types.is_dictionary(col.type) and not pa.types.is_dictionary(typ):
            col = col.cast(col.type.value_type)
        return col.cast(typ, safe=True)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
        raise SchemaError(f"{where}: column '{name}' of schema '{schema}' must be {typ}, "
                          f"found {col.type} ({exc})") from None
