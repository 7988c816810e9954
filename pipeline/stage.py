"""The stage contract: declared inputs, params and outputs around a pure function.

A stage module defines its stage with the :func:`stage` decorator; importing the
module registers it in the process-wide :data:`REGISTRY`.  The framework then does
all I/O: it loads the declared inputs, validates the params, calls the function,
validates what it returns against the declared outputs and writes the artifact.
"""

from __future__ import annotations

import inspect
import io
import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from statemerge.pipeline.errors import ConfigError, SchemaError, shorten
from statemerge.pipeline.params import Param, validate_params
from statemerge.pipeline.schema import TableSchema, validate_table

__all__ = [
    "KINDS", "FileKind", "MCAP", "FILE", "Input", "Item", "Output", "Table", "Mcap", "Figure", "Json", "Text",
    "StageDef", "stage", "REGISTRY", "get_stage",
]

#: Stage kinds. Only ``evaluation`` and ``report`` stages may read ground truth.
KINDS = ("source", "transform", "learner", "evaluation", "report")
_TRUTH_READERS = ("evaluation", "report")


@dataclass(frozen=True)
class FileKind:
    """A file artifact (not a table): ``mcap`` files or any ``file``/folder."""

    name: str
    suffix: str


MCAP = FileKind("mcap", ".mcap")
FILE = FileKind("file", "")


@dataclass(frozen=True)
class Input:
    """A declared input slot: a table schema or a file kind; ``many`` gathers a sweep."""

    type: TableSchema | FileKind
    many: bool = False
    as_arrow: bool = False
    optional: bool = False
    doc: str = ""

    @property
    def type_name(self) -> str:
        return self.type.name


@dataclass(frozen=True)
class Item:
    """One gathered input: the sweep coordinates of its producer and the loaded value."""

    coords: dict[str, Any]
    value: Any


# ---------------------------------------------------------------- outputs

@dataclass(frozen=True, kw_only=True)
class Output:
    """Base of the output kinds; ``encode`` turns the returned value into file bytes."""

    suffix: str = ""
    doc: str = ""

    @property
    def type_name(self) -> str:
        raise NotImplementedError

    def encode(self, value: Any, where: str) -> tuple[bytes, dict[str, Any]]:
        raise NotImplementedError


@dataclass(frozen=True, kw_only=True)
class Table(Output):
    """A Parquet table of a declared schema (return a polars DataFrame or pyarrow Table)."""

    schema: TableSchema = field(kw_only=False)
    suffix: str = ".parquet"

    @property
    def type_name(self) -> str:
        return self.schema.name

    def encode(self, value: Any, where: str) -> tuple[bytes, dict[str, Any]]:
        import pyarrow.parquet as pq

        table = validate_table(value, self.schema, where)
        buf = io.BytesIO()
        pq.write_table(table, buf, compression="zstd")
        return buf.getvalue(), {"rows": table.num_rows, "schema": self.schema.name,
                                "columns": table.column_names}


@dataclass(frozen=True, kw_only=True)
class Mcap(Output):
    """An MCAP file (return its bytes)."""

    suffix: str = ".mcap"

    @property
    def type_name(self) -> str:
        return MCAP.name

    def encode(self, value: Any, where: str) -> tuple[bytes, dict[str, Any]]:
        if not isinstance(value, bytes | bytearray) or not bytes(value[:8]) == b"\x89MCAP0\r\n":
            raise SchemaError(f"{where}: expected the bytes of an MCAP file, got {type(value).__name__}")
        return bytes(value), {}


@dataclass(frozen=True, kw_only=True)
class Figure(Output):
    """A PNG figure (return PNG bytes or a matplotlib Figure; saved with fixed metadata)."""

    suffix: str = ".png"
    dpi: int = 100

    @property
    def type_name(self) -> str:
        return "png"

    def encode(self, value: Any, where: str) -> tuple[bytes, dict[str, Any]]:
        if hasattr(value, "savefig"):
            buf = io.BytesIO()
            value.savefig(buf, format="png", dpi=self.dpi, metadata={"Software": None})
            import matplotlib.pyplot as plt

            plt.close(value)
            value = buf.getvalue()
        if not isinstance(value, bytes | bytearray) or not bytes(value[:8]) == b"\x89PNG\r\n\x1a\n":
            raise SchemaError(f"{where}: expected PNG bytes or a matplotlib Figure, got {type(value).__name__}")
        return bytes(value), {}


@dataclass(frozen=True, kw_only=True)
class Json(Output):
    """A JSON document (return a JSON-serialisable value; written with sorted keys)."""

    suffix: str = ".json"

    @property
    def type_name(self) -> str:
        return "json"

    def encode(self, value: Any, where: str) -> tuple[bytes, dict[str, Any]]:
        try:
            text = json.dumps(value, sort_keys=True, indent=1, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise SchemaError(f"{where}: value is not JSON-serialisable: {exc}") from None
        return text.encode() + b"\n", {}


@dataclass(frozen=True, kw_only=True)
class Text(Output):
    """A text file, e.g. Markdown (return a str)."""

    suffix: str = ".md"

    @property
    def type_name(self) -> str:
        return "text"

    def encode(self, value: Any, where: str) -> tuple[bytes, dict[str, Any]]:
        if not isinstance(value, str):
            raise SchemaError(f"{where}: expected str, got {type(value).__name__}")
        return value.encode(), {}


# ---------------------------------------------------------------- stage definitions

@dataclass
class StageDef:
    """A registered stage. ``func(**inputs, **params) -> {output: value}`` is pure."""

    name: str
    kind: str
    func: Callable[..., Mapping[str, Any]]
    inputs: dict[str, Input]
    params: tuple[Param, ...]
    outputs: dict[str, Output]
    doc: str = ""
    example: Callable[[], tuple[dict[str, Any], dict[str, Any]]] | None = None
    module: str = ""
    _code_version: str | None = field(default=None, repr=False)

    def validate_params(self, given: Mapping[str, Any]) -> dict[str, Any]:
        return validate_params(self.name, self.params, given)

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "kind": self.kind,
            "doc": self.doc,
            "module": self.module,
            "inputs": {k: {"type": v.type_name, "many": v.many, "optional": v.optional}
                       for k, v in self.inputs.items()},
            "params": [p.describe() for p in self.params],
            "outputs": {k: v.type_name for k, v in self.outputs.items()},
        }


REGISTRY: dict[str, StageDef] = {}


def stage(
    *,
    name: str,
    kind: str,
    inputs: Mapping[str, Input] | None = None,
    params: Sequence[Param] = (),
    outputs: Mapping[str, Output],
    example: Callable[[], tuple[dict[str, Any], dict[str, Any]]] | None = None,
) -> Callable[[Callable[..., Mapping[str, Any]]], StageDef]:
    """Declare and register a stage (see docs/writing-stages.md)."""

    def wrap(func: Callable[..., Mapping[str, Any]]) -> StageDef:
        if kind not in KINDS:
            raise TypeError(f"stage {name!r}: kind must be one of {KINDS}, got {kind!r}")
        ins = dict(inputs or {})
        for slot, inp in ins.items():
            if isinstance(inp.type, TableSchema) and inp.type.truth and kind not in _TRUTH_READERS:
                # Ground truth is for evaluation only: structural, not a convention.
                raise TypeError(f"stage {name!r} (kind {kind!r}) may not read ground-truth schema "
                                f"{inp.type.name!r} (input {slot!r}); only {_TRUTH_READERS} stages may")
        clash = set(ins) & {p.name for p in params}
        if clash:
            raise TypeError(f"stage {name!r}: names used both as input and param: {sorted(clash)}")
        for p in params:  # defaults must be valid: fail at import, not at run time
            p.validate(p.default, name)
        _check_signature(name, func, set(ins), [p.name for p in params])
        sd = StageDef(name=name, kind=kind, func=func, inputs=ins, params=tuple(params), outputs=dict(outputs),
                      doc=(func.__doc__ or "").strip().split("\n")[0], example=example, module=func.__module__)
        if name in REGISTRY and REGISTRY[name].module != sd.module:
            raise TypeError(f"stage {name!r} registered twice ({REGISTRY[name].module} and {sd.module})")
        REGISTRY[name] = sd
        return sd

    return wrap


def _check_signature(name: str, func: Callable[..., Any], inputs: set[str], params: list[str]) -> None:
    """The function's arguments are exactly the declared inputs and params (checked when ``@stage`` runs).

    A ``**kwargs`` argument may collect the rest: then every named argument must still be declared.
    """
    sig = inspect.signature(func)
    named = {n for n, p in sig.parameters.items()
             if p.kind not in (inspect.Parameter.VAR_KEYWORD, inspect.Parameter.VAR_POSITIONAL)}
    var_kw = any(p.kind == inspect.Parameter.VAR_KEYWORD for p in sig.parameters.values())
    dupes = sorted({p for p in params if params.count(p) > 1})
    if dupes:
        raise TypeError(f"stage {name!r}: parameter {dupes[0]!r} is declared twice")
    declared = inputs | set(params)
    unknown = sorted(named - declared)
    if unknown:
        raise TypeError(f"stage {name!r}: function argument {unknown[0]!r} is neither a declared input nor a param "
                        f"(declared: {', '.join(sorted(declared)) or 'none'})")
    missing = sorted(declared - named)
    if missing and not var_kw:
        raise TypeError(f"stage {name!r}: declared {'input' if missing[0] in inputs else 'param'} {missing[0]!r} "
                        f"is not an argument of {func.__name__}()")


def get_stage(name: str) -> StageDef:
    try:
        return REGISTRY[name]
    except KeyError:
        import difflib

        close = difflib.get_close_matches(str(name), sorted(REGISTRY), n=3)
        hint = (f"did you mean {', '.join(repr(c) for c in close)}?" if close
                else f"{len(REGISTRY)} stages are registered; `pipeline stages` lists them")
        raise ConfigError(f"unknown stage '{shorten(name, 60)}' ({hint})") from None
