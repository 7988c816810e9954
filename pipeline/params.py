"""Declared, typed stage parameters, validated in one place (scikit-learn style).

Every error names the stage, the parameter, the constraint and the value received,
e.g. ``stage 'smtc': parameter 'k' must be an int >= 1, got -3``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from statemerge.pipeline.errors import ParamError

__all__ = ["Param", "validate_params", "canonical_json"]

_TYPES: dict[type, str] = {int: "int", float: "float", bool: "bool", str: "str", list: "list", dict: "dict"}


@dataclass(frozen=True)
class Param:
    """One stage parameter.

    type:     int, float, bool, str, list or dict.
    default:  the value used when the config gives none (validated at declaration).
    choices:  allowed values (for str/int params).
    ge/gt/le/lt: numeric bounds.
    check:    optional callable(value) -> value (normalised), raising ValueError with a
              one-line reason; used for structured params such as an ingest mapping.
    """

    name: str
    type: type
    default: Any
    doc: str = ""
    choices: Sequence[Any] | None = None
    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    nullable: bool = False
    check: Callable[[Any], Any] | None = None

    def __post_init__(self) -> None:
        if self.type not in _TYPES:
            raise TypeError(f"Param {self.name!r}: unsupported type {self.type!r}")

    def constraint(self) -> str:
        parts = [_TYPES[self.type]]
        if self.choices is not None:
            parts = [f"one of {list(self.choices)}"]
        for op, v in ((">=", self.ge), (">", self.gt), ("<=", self.le), ("<", self.lt)):
            if v is not None:
                parts.append(f"{op} {v}")
        if self.nullable:
            parts.append("or null")
        return " ".join(parts)

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "type": _TYPES[self.type], "default": self.default,
                "constraint": self.constraint(), "doc": self.doc}

    def validate(self, value: Any, stage: str) -> Any:
        """Return the normalised value or raise ParamError."""

        def bad(reason: str | None = None) -> ParamError:
            msg = f"stage '{stage}': parameter '{self.name}' must be {self.constraint()}, got {value!r}"
            if reason:
                # a check's reason usually quotes the bad part itself ("..., got integer 1"); else add the value
                tail = "" if "got " in reason else f" (got {_short(value)})"
                msg = f"stage '{stage}': parameter '{self.name}': {reason}{tail}"
            return ParamError(msg)

        if value is None:
            if self.nullable:
                return None
            raise bad()
        t = self.type
        if t is bool:
            if not isinstance(value, bool):
                raise bad()
        elif t is int:
            if isinstance(value, bool) or not isinstance(value, int):
                if isinstance(value, float) and value.is_integer():
                    value = int(value)
                else:
                    raise bad()
        elif t is float:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise bad()
            value = float(value)
            if not math.isfinite(value):
                raise bad()
        elif t is str:
            if not isinstance(value, str):
                raise bad()
        elif t is list:
            if not isinstance(value, list | tuple):
                raise bad()
            value = list(value)
        elif t is dict:
            if not isinstance(value, Mapping):
                raise bad()
            value = dict(value)
        if t in (list, dict):
            at = _non_finite(value)
            if at is not None:  # nan/inf cannot be part of a cache key (canonical JSON has no nan)
                raise ParamError(f"stage '{stage}': parameter '{self.name}' must not hold nan or inf, "
                                 f"found {at[1]} at {self.name}{at[0]}")
        if self.choices is not None and value not in self.choices:
            raise bad()
        for op, lim in ((lambda x, y: x >= y, self.ge), (lambda x, y: x > y, self.gt),
                        (lambda x, y: x <= y, self.le), (lambda x, y: x < y, self.lt)):
            if lim is not None and not op(value, lim):
                raise bad()
        if self.check is not None:
            try:
                out = self.check(value)
            except (ValueError, TypeError, KeyError) as exc:
                # KeyError's str() adds quotes around the message; other messages keep their own quotes
                raise bad(str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)) from None
            if out is not None:
                value = out
        return value


def _non_finite(value: Any) -> tuple[str, float] | None:
    """(where, value) of the first nan/inf float nested in a list/dict param, else None."""
    todo: list[tuple[Any, str]] = [(value, "")]
    while todo:
        v, where = todo.pop(0)
        if isinstance(v, float) and not math.isfinite(v):
            return where, v
        if isinstance(v, Mapping):
            todo.extend((x, f"{where}.{k}") for k, x in v.items())
        elif isinstance(v, list | tuple):
            todo.extend((x, f"{where}[{i}]") for i, x in enumerate(v))
    return None


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def validate_params(stage: str, declared: Sequence[Param], given: Mapping[str, Any]) -> dict[str, Any]:
    """Fill defaults, reject unknown names, validate every value. Returns a new dict."""
    by_name = {p.name: p for p in declared}
    unknown = sorted(set(given) - set(by_name))
    if unknown:
        allowed = ", ".join(sorted(by_name)) or "none"
        raise ParamError(f"stage '{stage}': unknown parameter '{unknown[0]}' (allowed: {allowed}), "
                         f"got {unknown[0]}={_short(given[unknown[0]])}")
    out: dict[str, Any] = {}
    for p in declared:
        out[p.name] = p.validate(given[p.name] if p.name in given else p.default, stage)
    return out


def canonical_json(value: Any) -> str:
    """Canonical JSON used in cache keys: sorted keys, no spaces, floats by repr."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)
