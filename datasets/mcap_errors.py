"""The bad-log error family and the text helpers every bad-log message goes through.

Every error is one line of bounded length: values quoted from the log (labels, topic names,
decoder messages) are shortened with :func:`statemerge.pipeline.errors.shorten`, and the root class
collapses whitespace and caps the whole message at :data:`MAX_MESSAGE` characters, so a damaged or
hostile log can never produce a multi-line or megabyte-long error.
"""

from __future__ import annotations

from statemerge.pipeline.errors import InputError, shorten

__all__ = [
    "McapInputError", "EmptyMcapError", "NotMcapError", "TruncatedMcapError", "CorruptMcapError",
    "BadSourceError", "MissingTopicError", "UndecodableMessageError", "MissingFieldError",
    "TimeBackwardsError", "BadReadingError", "UnknownActionError", "OverlappingFilesError", "TooManyStepsError",
    "BadLogTimeError",
    "MAX_MESSAGE", "one_line", "exc_text", "name", "fmt_ns", "shorten",
]

MAX_MESSAGE = 1000  # characters; an error longer than this is elided in the middle


def one_line(text: object, limit: int = MAX_MESSAGE) -> str:
    """``text`` on one line (whitespace runs collapsed), elided in the middle beyond ``limit`` chars."""
    s = " ".join(str(text).split())
    if len(s) > limit:
        keep = (limit - 5) // 2
        s = f"{s[:keep]} ... {s[-keep:]}"
    return s


def exc_text(exc: BaseException, limit: int = 160) -> str:
    """``TypeName: message`` of a third-party exception (a decoder's), one line, at most ``limit`` chars."""
    return f"{type(exc).__name__}: {one_line(exc, limit) or 'no detail'}"


def name(text: str, limit: int = 80) -> str:
    """A topic, schema or encoding name read from a log, quoted and shortened (logs may hold anything)."""
    return repr(text) if len(text) <= limit else shorten(text, limit)


def fmt_ns(t: int) -> str:
    """A log time readable by people: ``12.500000000 s (12500000000 ns)``."""
    t = int(t)
    sign = "-" if t < 0 else ""
    a = abs(t)
    return f"{sign}{a // 1_000_000_000}.{a % 1_000_000_000:09d} s ({t} ns)"


class McapInputError(InputError):
    """Root of every bad-log error (exit status 2, one line of bounded length)."""

    def __init__(self, message: object = "") -> None:
        super().__init__(one_line(message))


class EmptyMcapError(McapInputError):
    """The file has no bytes."""


class NotMcapError(McapInputError):
    """The file does not start with the MCAP magic (garbage bytes or another format)."""


class TruncatedMcapError(McapInputError):
    """The file ends inside a record (or before the closing magic)."""


class CorruptMcapError(McapInputError):
    """A record is malformed: impossible length, bad CRC, undecompressible chunk, an inner record
    running past its chunk, statistics that do not match the records, ..."""


class BadSourceError(McapInputError):
    """The path is neither an .mcap file, a folder of them, nor a usable ROS 2 bag (or is not a
    regular file: a device, a FIFO, a socket)."""


class MissingTopicError(McapInputError):
    """A topic the mapping needs has no messages in the log."""


class UndecodableMessageError(McapInputError):
    """A message's bytes cannot be decoded with its channel's encoding and schema."""


class MissingFieldError(McapInputError):
    """A decoded message lacks the field the mapping names."""


class TimeBackwardsError(McapInputError):
    """Log times on one topic decrease in file order."""


class BadLogTimeError(McapInputError):
    """A log time beyond the trace's int64 nanoseconds (2**63 ns is in the year 2262): MCAP's u64
    allows it, but it can only be a damaged or wrong clock."""


class OverlappingFilesError(TimeBackwardsError):
    """Two files of a folder overlap in time (or a later one restarts its clock) and the mapping
    reads them as one timeline (no ``episode = { per_file = true }``)."""


class BadReadingError(McapInputError):
    """A reading is NaN or infinite (or not a number, or out of range)."""


class UnknownActionError(McapInputError):
    """An action label (or command) is not in the mapping's list."""


class TooManyStepsError(McapInputError):
    """``control.period_ms`` would make far more steps than the log has messages (a time span
    that does not fit the log, e.g. one message at a wrong, huge log time)."""
