"""The source mapping's schema: one declarative table of its fields, and one walker that checks it.

A mapping (the ``[sources.NAME]`` table, see :mod:`statemerge.datasets.mapping`) is checked against
:data:`MAPPING`: each table lists its keys with their types, bounds and defaults, plus a few
declarative rules between keys (``exactly_one``, ``at_most_one``, ``needs``, ``only_with``,
``excludes``); a ``finish`` hook per table derives the normalised form the ingest reads (e.g. an
observation component's ``kind`` and number of symbols ``n``) and checks what depends on values
(a twist command has as many numbers as ``fields``).  :func:`validate_mapping` walks it.

Every error is one :class:`MappingError` line naming the field path, what was expected and what
was found, e.g. ``mapping.obs.compass: expected an integer >= 2, got 1``.  It is a ``ValueError``
too, so that ``Param(check=)`` reports it as a parameter error of the ingest stage.

No schema library: the spec is about 100 lines of tables here, jsonschema would add a dependency
and give multi-line messages with JSON pointers instead of our field paths.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from statemerge.pipeline.errors import ParamError, shorten

__all__ = ["MappingError", "validate_mapping", "check_mapping", "MAPPING", "RESERVED_COLUMNS", "MAX_SYMBOLS"]

RESERVED_COLUMNS = frozenset({"episode", "step", "t_ns", "action", "obs", "reward"})
MAX_SYMBOLS = 2**31 - 1  # the trace's obs column is int32
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class MappingError(ParamError, ValueError):
    """The source mapping is malformed (one line naming the field path, expected and got)."""


def _fail(path: str, expected: str, got: Any = None, *, given: bool = True) -> MappingError:
    tail = f", got {_got(got)}" if given else ""
    return MappingError(f"{path}: {expected}{tail}")


def _got(v: Any) -> str:
    kind = {bool: "boolean", int: "integer", float: "number", str: "string", list: "list",
            dict: "table"}.get(type(v), type(v).__name__)
    return f"{kind} {shorten(v, 60)}" if not isinstance(v, dict) else f"a table with keys {shorten(sorted(v), 60)}"


# --- value types ------------------------------------------------------------------------------

class Type:
    """A value type: ``check(value, path)`` returns the normalised value or raises MappingError."""

    expected = "a value"

    def check(self, v: Any, path: str) -> Any:
        raise NotImplementedError


class Str(Type):
    expected = "a non-empty string"

    def __init__(self, choices: Sequence[str] | None = None) -> None:
        self.choices = choices
        if choices:
            self.expected = "one of " + ", ".join(repr(c) for c in choices)

    def check(self, v: Any, path: str) -> str:
        if not isinstance(v, str) or not v or (self.choices and v not in self.choices):
            raise _fail(path, f"expected {self.expected}", v)
        return v


class Bool(Type):
    expected = "true or false"

    def check(self, v: Any, path: str) -> bool:
        if not isinstance(v, bool):
            raise _fail(path, f"expected {self.expected}", v)
        return v


class Num(Type):
    """A finite number (float), optionally > gt."""

    def __init__(self, gt: float | None = None) -> None:
        self.gt = gt
        self.expected = "a finite number" + (f" > {gt:g}" if gt is not None else "")

    def check(self, v: Any, path: str) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or \
                (self.gt is not None and not v > self.gt):
            raise _fail(path, f"expected {self.expected}", v)
        return float(v)


class Int(Type):
    def __init__(self, ge: int, le: int = MAX_SYMBOLS) -> None:
        self.ge, self.le = ge, le
        self.expected = f"an integer >= {ge}" + (f" and <= {le}" if le != MAX_SYMBOLS else "")

    def check(self, v: Any, path: str) -> int:
        if isinstance(v, bool) or not isinstance(v, int) or not self.ge <= v <= self.le:
            raise _fail(path, f"expected {self.expected}", v)
        return v


class List(Type):
    """A non-empty list of ``item`` values; ``length`` fixes its length, ``unique`` / ``increasing``."""

    def __init__(self, item: Type, *, length: int | None = None, unique: bool = False,
                 increasing: bool = False) -> None:
        self.item, self.length, self.unique, self.increasing = item, length, unique, increasing
        what = "strings" if isinstance(item, Str) else "numbers"
        n = f"{length} " if length else "a non-empty list of "
        self.expected = (f"a list of {n}{what}" if length else f"{n}{what}") + \
            (" without duplicates" if unique else "") + (", strictly increasing" if increasing else "")

    def check(self, v: Any, path: str) -> list[Any]:
        if not isinstance(v, list) or not v or (self.length is not None and len(v) != self.length):
            raise _fail(path, f"expected {self.expected}", v)
        out = []
        for x in v:
            try:
                out.append(self.item.check(x, path))
            except MappingError:
                raise _fail(path, f"expected {self.expected}", v) from None
        if self.unique and len(set(out)) != len(out):
            raise _fail(path, f"expected {self.expected}", v)
        if self.increasing and any(b <= a for a, b in zip(out, out[1:])):
            raise _fail(path, f"expected {self.expected}", v)
        return out


@dataclass
class Key:
    """One key of a table: its type, whether it is required, its default (None: absent), a doc."""

    type: Type | Table | MapOf | OneOrList
    required: bool = False
    default: Any = None
    doc: str = ""


# --- rules between keys -----------------------------------------------------------------------

Rule = Callable[[dict[str, Any], str], None]


def exactly_one(*keys: str) -> Rule:
    def rule(d: dict[str, Any], path: str) -> None:
        if sum(k in d for k in keys) != 1:
            raise _fail(path, f"expected exactly one of {', '.join(keys)}", d)
    return rule


def at_most_one(*keys: str) -> Rule:
    def rule(d: dict[str, Any], path: str) -> None:
        given = [k for k in keys if k in d]
        if len(given) > 1:
            raise _fail(path, f"expected at most one of {', '.join(keys)}, got {', '.join(given)}", given=False)
    return rule


def needs(key: str, other: str, what: str = "") -> Rule:
    """``key`` needs ``other`` (``what`` says why or how)."""
    def rule(d: dict[str, Any], path: str) -> None:
        if key in d and other not in d:
            raise _fail(f"{path}.{key}", f"needs {other}{' ' + what if what else ''} beside it", given=False)
    return rule


def only_with(key: str, other: str) -> Rule:
    def rule(d: dict[str, Any], path: str) -> None:
        if key in d and other not in d:
            raise _fail(f"{path}.{key}", f"only applies with {other}", d[key])
    return rule


def excludes(key: str, other: str, why: str) -> Rule:
    def rule(d: dict[str, Any], path: str) -> None:
        if key in d and other in d:
            raise _fail(f"{path}.{key}", why, d[key])
    return rule


def required_unless(key: str, other: str, what: str) -> Rule:
    def rule(d: dict[str, Any], path: str) -> None:
        if key not in d and other not in d:
            raise _fail(f"{path}.{key}", f"required ({what})", given=False)
    return rule


# --- containers -------------------------------------------------------------------------------

@dataclass
class Table:
    """A table with known keys; ``rules`` run on the raw table, ``finish(normalised, raw, path)``
    derives the normalised form."""

    keys: dict[str, Key]
    rules: list[Rule] = field(default_factory=list)
    finish: Callable[[dict[str, Any], dict[str, Any], str], dict[str, Any]] | None = None
    doc: str = ""

    def check(self, v: Any, path: str) -> dict[str, Any]:
        if not isinstance(v, dict):
            raise _fail(path, "expected a table", v)
        unknown = sorted(set(v) - set(self.keys))
        if unknown:
            raise _fail(f"{path}.{unknown[0]}", f"not a known key (expected one of: {', '.join(sorted(self.keys))})",
                        v[unknown[0]])
        for rule in self.rules:
            rule(v, path)
        out: dict[str, Any] = {}
        for k, spec in self.keys.items():
            if k in v:
                out[k] = spec.type.check(v[k], f"{path}.{k}")
            elif spec.required:
                raise _fail(f"{path}.{k}", f"required{' (' + spec.doc + ')' if spec.doc else ''}", given=False)
            elif spec.default is not None:
                out[k] = spec.default
        return self.finish(out, v, path) if self.finish else out


@dataclass
class MapOf:
    """A table of user-named entries (column names, command labels), each of type ``value``."""

    value: Type | Table
    names: Callable[[str, str], None] | None = None  # checks a name: (name, path)
    non_empty: bool = False

    def check(self, v: Any, path: str) -> dict[str, Any]:
        if not isinstance(v, dict) or (self.non_empty and not v):
            raise _fail(path, "expected a table" + (" with at least one entry" if self.non_empty else ""), v)
        out = {}
        for k, x in v.items():
            if self.names:
                self.names(k, f"{path}.{k}")
            out[k] = self.value.check(x, f"{path}.{k}")
        return out


@dataclass
class OneOrList:
    """One table, or a non-empty list of them (normalised to a list)."""

    item: Table

    def check(self, v: Any, path: str) -> list[dict[str, Any]]:
        if isinstance(v, list):
            if not v:
                raise _fail(path, "expected a table or a non-empty list of tables", v)
            return [self.item.check(x, f"{path}[{i}]") for i, x in enumerate(v)]
        return [self.item.check(v, path)]


# --- the mapping --------------------------------------------------------------------------------

def _column_name(reserved: frozenset[str]) -> Callable[[str, str], None]:
    def check(n: str, path: str) -> None:
        if not _NAME.match(n) or n in reserved:
            raise _fail(path, f"expected a column name (letters, digits, _; not {', '.join(sorted(reserved))})", n)
    return check


def _topic_keys(field_required: bool = True) -> dict[str, Key]:
    return {"topic": Key(Str(), required=True, doc="the MCAP topic"),
            "field": Key(Str(), required=field_required, doc="dotted field path in the decoded message"),
            "optional": Key(Bool(), default=False)}


def _finish_action(out: dict[str, Any], raw: dict[str, Any], path: str) -> dict[str, Any]:
    if out["optional"]:
        raise _fail(f"{path}.optional", "must be false: the action topic defines the trace", True)
    if "twist" in out:
        fields = out.setdefault("fields", ["linear.x", "angular.z"])
        for lab, vec in out["twist"].items():
            if len(vec) != len(fields):
                raise _fail(f"{path}.twist.{lab}", f"expected a list of {len(fields)} numbers (for fields "
                                                   f"{', '.join(fields)})", raw["twist"][lab])
        out["labels"] = list(out["twist"])
    return out


def _finish_component(out: dict[str, Any], raw: dict[str, Any], path: str) -> dict[str, Any]:
    given_n = out.get("n")
    if "symbols" in out:
        out["kind"], out["n"], why = "symbols", len(out["symbols"]), "the number of symbols"
    elif "bins" in out:
        out["kind"], out["n"], why = "bins", len(out["bins"]) + 1, "the number of bin edges + 1"
    elif "compass" in out:
        out["kind"], out["n"], why = "compass", out.pop("compass"), "the number of compass sectors"
        out.setdefault("offset_deg", 0.0)
    else:
        out["kind"] = "int"
    if given_n is not None and given_n != out["n"]:
        raise _fail(f"{path}.n", f"expected {out['n']} ({why}) or no n", given_n)
    out.pop("heading", None)
    return out


_TOPIC_ENTRY = Table(_topic_keys())

_COMPONENT = Table(
    {**_topic_keys(field_required=False),
     "symbols": Key(List(Str(), unique=True), doc="string symbols, in order"),
     "bins": Key(List(Num(), increasing=True), doc="bin edges (np.digitize)"),
     "compass": Key(Int(ge=2), doc="number of heading sectors"),
     "offset_deg": Key(Num(), doc="angle of sector 0's centre, degrees"),
     "heading": Key(Str(choices=("atan2",)), doc="how fields [x, y] give a heading"),
     "fields": Key(List(Str(), length=2, unique=True), doc="[x, y] for heading = 'atan2'"),
     "n": Key(Int(ge=1), doc="number of values of an integer symbol")},
    rules=[at_most_one("symbols", "bins", "compass"), required_unless("field", "fields", "the message field"),
           excludes("field", "fields", "expected either field or fields = [x, y], not both"),
           needs("heading", "fields", "= [x, y]"), needs("fields", "heading", "= 'atan2'"),
           needs("heading", "compass", "= N (the number of sectors)"), only_with("offset_deg", "compass")],
    finish=_finish_component)

_EPISODE = Table(
    {"topic": Key(Str(), doc="each message (or each change of its field) starts an episode"),
     "field": Key(Str()), "optional": Key(Bool(), default=False),
     "per_file": Key(Bool(), default=False, doc="each file of a folder is its own run (clocks may restart)")},
    rules=[only_with("field", "topic"), only_with("optional", "topic")])

def _finish_frames(out: dict[str, Any], raw: dict[str, Any], path: str) -> dict[str, Any]:
    """The frame columns ``<prefix>_00 .. <prefix>_<F-1>`` per field, plus ``<name>_frames``."""
    F = out["per_step"]
    width = max(2, len(str(F - 1)))
    name = path.rsplit(".", 1)[-1]
    out["columns"] = [f"{p}_{i:0{width}d}" for p in out["fields"] for i in range(F)] + [f"{name}_frames"]
    return out


_FRAMES = Table(
    {"topic": Key(Str(), required=True, doc="the MCAP topic of the frames"),
     "fields": Key(MapOf(Str(), names=_column_name(RESERVED_COLUMNS), non_empty=True), required=True,
                   doc="column prefix = message field"),
     "per_step": Key(Int(ge=1, le=100_000), required=True, doc="frames per control step"),
     "window": Key(Str(choices=("before", "after")), default="before"),
     "missing": Key(Str(choices=("nan", "error")), default="nan"),
     "extra": Key(Str(choices=("last", "first", "error")), default="last"),
     "optional": Key(Bool(), default=False)},
    finish=_finish_frames)

MAPPING = Table(
    {"description": Key(Str()),
     "action": Key(Table(
         {**_topic_keys(field_required=False),
          "labels": Key(List(Str(), unique=True), doc="allowed labels, in dictionary order"),
          "twist": Key(MapOf(List(Num()), non_empty=True), doc="label = [v1, v2, ...] commands"),
          "fields": Key(List(Str(), unique=True)), "max_distance": Key(Num(gt=0))},
         rules=[required_unless("field", "twist", "the label field, or twist = {...} commands"),
                excludes("labels", "twist", "is implied by action.twist (its keys, in order)"),
                excludes("field", "twist", "expected either field or twist, not both"),
                only_with("fields", "twist"), only_with("max_distance", "twist")],
         finish=_finish_action), required=True, doc="which topic and field is the action"),
     "control": Key(Table({"topic": Key(Str()), "period_ms": Key(Num(gt=0))},
                          rules=[exactly_one("topic", "period_ms")])),
     "obs": Key(OneOrList(_COMPONENT)),
     "continuous": Key(MapOf(Table({**_topic_keys(), "scale": Key(Num(), default=1.0),
                                    "clip": Key(List(Num(), length=2))}),
                             names=_column_name(RESERVED_COLUMNS))),
     "reward": Key(_TOPIC_ENTRY),
     "episode": Key(_EPISODE),
     "truth": Key(MapOf(_TOPIC_ENTRY, names=_column_name(frozenset({"episode", "step", "t_ns"})))),
     "frames": Key(MapOf(_FRAMES, names=_column_name(RESERVED_COLUMNS)))},
    doc="a [sources.NAME] table")


def validate_mapping(mapping: Any) -> dict[str, Any]:
    """Check a mapping and return its normalised form; raises MappingError naming the bad field."""
    m = MAPPING.check(mapping, "mapping")
    out: dict[str, Any] = {"action": m["action"]}
    out["control"] = m.get("control") or {"topic": m["action"]["topic"]}
    obs = m.get("obs", [])
    if len(obs) > 1:
        total = 1
        for i, c in enumerate(obs):
            if "n" not in c:
                raise _fail(f"mapping.obs[{i}].n", "required when components are combined (the number of values)",
                            given=False)
            total *= c["n"]
        if total > MAX_SYMBOLS:
            raise _fail("mapping.obs", f"expected components whose numbers of values multiply to at most "
                                       f"{MAX_SYMBOLS} (the int32 obs column)", total)
    out["obs"] = obs
    for name, e in m.get("continuous", {}).items():
        if "clip" in e and e["clip"][1] < e["clip"][0]:
            raise _fail(f"mapping.continuous.{name}.clip", "expected [lo, hi] with lo <= hi", e["clip"])
    out["continuous"] = m.get("continuous", {})
    out["reward"] = m.get("reward")
    ep = m.get("episode")
    if ep is not None and not ep.get("topic") and not ep["per_file"]:
        ep = None
    out["episode"] = ep
    out["truth"] = m.get("truth", {})
    out["frames"] = m.get("frames", {})
    taken = set(out["continuous"])
    for name, e in out["frames"].items():
        clash = sorted(set(e["columns"]) & (taken | RESERVED_COLUMNS))
        if clash:
            raise _fail(f"mapping.frames.{name}", f"expected columns no other entry makes; {clash[0]!r} is taken",
                        given=False)
        taken |= set(e["columns"])
    return out


def check_mapping(mapping: Any) -> None:
    """The ``check=`` hook of the ingest stage's ``mapping`` param."""
    validate_mapping(mapping)
