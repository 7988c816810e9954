"""One root error type with specific subclasses (the mcap library's pattern).

Exit statuses used by the CLI: ``UsageError`` and its subclasses -> 2 (bad
usage, config, parameters or input data); ``StageFailed`` -> 1.
"""

from __future__ import annotations

__all__ = [
    "StatemergeError",
    "UsageError",
    "ConfigError",
    "ParamError",
    "InputError",
    "SchemaError",
    "StoreError",
    "StageFailed",
    "shorten",
]


class StatemergeError(Exception):
    """Root of every error statemerge raises on purpose."""

    exit_code = 1


class UsageError(StatemergeError):
    """The user gave something wrong: exit status 2, one line, no traceback."""

    exit_code = 2


class ConfigError(UsageError):
    """The experiment config (pipeline.toml) is malformed."""


class ParamError(UsageError):
    """A stage parameter is unknown, of the wrong type or out of range."""


class InputError(UsageError):
    """An input file or table is malformed (bad MCAP, NaN readings, ...)."""


class SchemaError(StatemergeError):
    """A table does not match its declared schema (a stage bug: exit 1)."""


class StoreError(StatemergeError):
    """The artifact store is unreadable or inconsistent."""


class StageFailed(StatemergeError):
    """A stage raised an unexpected exception; wraps it once, with context."""

    def __init__(self, stage: str, node: str, cause: str, tb: str = "") -> None:
        self.stage, self.node, self.cause, self.tb = stage, node, cause, tb
        super().__init__(f"stage '{stage}' ({node}) failed: {cause}")

    def __reduce__(self):  # picklable across worker processes
        return (type(self), (self.stage, self.node, self.cause, self.tb))


def shorten(value: object, limit: int = 60) -> str:
    """``repr(value)`` for quoting in a one-line error, cut to about ``limit`` characters.

    A long value keeps its start and says how long it was, e.g. ``'7777...' (2097152 chars)``, so an
    error about a 2 MB string is still one short line. Newlines inside the value are escaped by repr.
    """
    if isinstance(value, str | bytes | bytearray) and len(value) > limit:
        return f"{value[:limit]!r}... ({len(value)} {'chars' if isinstance(value, str) else 'bytes'})"
    text = repr(value)
    if len(text) > limit:
        return f"{text[:limit]}... ({len(text)} chars of repr)"
    return text
