"""Declared parameter constraints, checked in one place (scikit-learn's ``_parameter_constraints``).

An estimator lists, per ``__init__`` parameter, the constraints a value may satisfy::

    _parameter_constraints = {"n_states": [Interval(int, 1, None)], "variant": [Options(VARIANTS)],
                              "seed": [Interval(int, 0, None), None]}

:func:`validate_parameter_constraints` raises :class:`InvalidParameterError` (a ``ValueError``) with one
line naming the estimator, the parameter, the constraint and the value, e.g.
``SGA: parameter 'eta' must be a float in (0, inf), got -1``. The pipeline's stage params are derived
from the same declarations (``statemerge.stages._shared.params_of``), so a bound is written once.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["InvalidParameterError", "Interval", "Options", "Check", "validate_parameter_constraints",
           "describe_constraints"]


class InvalidParameterError(ValueError, TypeError):
    """A parameter value that satisfies none of its declared constraints."""


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


@dataclass(frozen=True)
class Interval:
    """A number of ``type`` (int or float) between ``left`` and ``right`` (None = unbounded).

    ``closed``: which ends are included: "left" (default), "right", "both" or "neither". An int is
    accepted where a float is declared; a bool never counts as a number.
    """

    type: type
    left: float | None = None
    right: float | None = None
    closed: str = "left"

    def __post_init__(self) -> None:
        if self.type not in (int, float):
            raise TypeError(f"Interval type must be int or float, got {self.type!r}")
        if self.closed not in ("left", "right", "both", "neither"):
            raise ValueError(f"Interval closed must be left/right/both/neither, got {self.closed!r}")

    def is_satisfied_by(self, value: Any) -> bool:
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            return False
        if self.type is int and not isinstance(value, numbers.Integral):
            return False
        if isinstance(value, float) and not math.isfinite(value):
            return False
        value = float(value)
        lo_ok = self.left is None or (value >= self.left if self.closed in ("left", "both") else value > self.left)
        hi_ok = self.right is None or (value <= self.right if self.closed in ("right", "both") else value < self.right)
        return bool(lo_ok and hi_ok)

    def __str__(self) -> str:
        lo = "-inf" if self.left is None else f"{self.left:g}"
        hi = "inf" if self.right is None else f"{self.right:g}"
        lb = "[" if self.closed in ("left", "both") and self.left is not None else "("
        rb = "]" if self.closed in ("right", "both") and self.right is not None else ")"
        kind = "an int" if self.type is int else "a float"
        return f"{kind} in {lb}{lo}, {hi}{rb}"


@dataclass(frozen=True)
class Options:
    """One of a fixed set of values (strings, ints or bools)."""

    values: tuple[Any, ...]

    def __init__(self, values: Sequence[Any]) -> None:
        object.__setattr__(self, "values", tuple(values))

    def is_satisfied_by(self, value: Any) -> bool:
        return any(value == v and type(value) is type(v) for v in self.values)

    def __str__(self) -> str:
        return "one of " + ", ".join(repr(v) for v in self.values)


@dataclass(frozen=True)
class Check:
    """A value of ``type`` accepted by ``predicate``; ``text`` describes the constraint for errors."""

    type: type | tuple[type, ...]
    predicate: Callable[[Any], bool]
    text: str

    def is_satisfied_by(self, value: Any) -> bool:
        return isinstance(value, self.type) and not isinstance(value, bool) and bool(self.predicate(value))

    def __str__(self) -> str:
        return self.text


def _satisfies(constraint: Any, value: Any) -> bool:
    if constraint is None:
        return value is None
    if constraint is bool:
        return isinstance(value, bool | np.bool_)
    if isinstance(constraint, type):
        return isinstance(value, constraint) and not (constraint is not bool and isinstance(value, bool))
    return bool(constraint.is_satisfied_by(value))


def _describe(constraint: Any) -> str:
    if constraint is None:
        return "None"
    if constraint is bool:
        return "a bool"
    if isinstance(constraint, type):
        return f"an instance of {constraint.__name__}"
    return str(constraint)


def describe_constraints(constraints: Sequence[Any]) -> str:
    """The constraints of one parameter as one phrase ("an int in [1, inf) or None")."""
    return " or ".join(_describe(c) for c in constraints)


def validate_parameter_constraints(constraints: Mapping[str, Sequence[Any]], params: Mapping[str, Any],
                                   caller: str) -> None:
    """Raise InvalidParameterError for the first parameter whose value satisfies none of its constraints."""
    for name, value in params.items():
        allowed = constraints.get(name)
        if allowed is None:
            continue
        if not any(_satisfies(c, value) for c in allowed):
            raise InvalidParameterError(
                f"{caller}: parameter '{name}' must be {describe_constraints(allowed)}, got {_short(value)}")
