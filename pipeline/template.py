"""Sweep axes and the templating of node params.

An axis is a list of values or ``{range = [start, stop(, step)]}``. In params, ``"${axis}"``
is replaced by the axis value at an instance's coordinate (keeping its type when it is the
whole string), ``"${axis.field}"`` reads a field of a table value, ``"@a.b"`` is a table of the
config, and a ``"*"`` key splices a table into the surrounding one.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from typing import Any

from statemerge.pipeline.errors import ConfigError

__all__ = ["axis_values", "template_axes", "substitute", "TEMPLATE"]

TEMPLATE = re.compile(r"\$\{([A-Za-z_]\w*)((?:\.\w+)*)\}")

#: resolves an ``@a.b.c`` reference (without the ``@``) to a table of the config
Lookup = Callable[[str, str], Any]


def axis_values(where: str, spec: Any) -> list[Any]:
    """The values of one sweep axis."""
    if isinstance(spec, list):
        if not spec:
            raise ConfigError(f"{where}: an axis needs at least one value")
        return spec
    if isinstance(spec, Mapping) and set(spec) == {"range"}:
        r = spec["range"]
        if not (isinstance(r, list) and 2 <= len(r) <= 3 and all(isinstance(x, int) and not isinstance(x, bool)
                                                                 for x in r)):
            raise ConfigError(f"{where}: range must be [start, stop] or [start, stop, step] of ints, got {r!r}")
        if len(r) == 3 and r[2] == 0:
            raise ConfigError(f"{where}: range step must not be 0, got {r!r}")
        vals = list(range(*r))
        if not vals:
            raise ConfigError(f"{where}: range {r} is empty")
        return vals
    raise ConfigError(f"{where}: expected a list of values or {{range = [start, stop]}}, got {spec!r}")


def template_axes(value: Any) -> set[str]:
    """The axis names a params value uses through ``${axis...}``."""
    if isinstance(value, str):
        return {m.group(1) for m in TEMPLATE.finditer(value)}
    if isinstance(value, Mapping):
        return set().union(*(template_axes(v) for v in value.values())) if value else set()
    if isinstance(value, list):
        return set().union(*(template_axes(v) for v in value)) if value else set()
    return set()


def substitute(value: Any, coords: Mapping[str, Any], lookup: Lookup, where: str) -> Any:
    """``value`` with templates, ``@`` references and ``*`` splices resolved at ``coords``."""
    if isinstance(value, str):
        m = TEMPLATE.fullmatch(value)
        if m:
            return _field(coords[m.group(1)], m.group(2), where, value)
        if TEMPLATE.search(value):
            return TEMPLATE.sub(lambda mm: str(_field(coords[mm.group(1)], mm.group(2), where, value)), value)
        if value.startswith("@") and len(value) > 1:
            return lookup(value[1:], where)
        return value
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        if "*" in value:
            splice = substitute(value["*"], coords, lookup, where)
            if not isinstance(splice, Mapping):
                raise ConfigError(f"{where}: '*' must resolve to a table, got {splice!r}")
            out.update(splice)
        for k, v in value.items():
            if k != "*":
                out[k] = substitute(v, coords, lookup, f"{where}.{k}")
        return out
    if isinstance(value, list):
        return [substitute(v, coords, lookup, where) for v in value]
    return value


def _field(value: Any, path: str, where: str, text: str) -> Any:
    for part in [p for p in path.split(".") if p]:
        if not isinstance(value, Mapping) or part not in value:
            raise ConfigError(f"{where}: '{text}': the axis value {value!r} has no field '{part}'")
        value = value[part]
    return value
