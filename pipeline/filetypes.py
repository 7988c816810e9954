"""Naming a file by its first bytes: for ``pipeline show`` and for errors about a file of the wrong kind."""

from __future__ import annotations

import json
import struct
from pathlib import Path

__all__ = ["sniff", "describe_file"]

_MAGIC: tuple[tuple[bytes, str], ...] = (
    (b"\x89MCAP", "an MCAP log"),
    (b"\x89PNG\r\n\x1a\n", "a PNG image"),
    (b"PAR1", "a Parquet file"),
    (b"#ROSBAG", "a ROS 1 bag"),
    (b"SQLite format", "an SQLite database"),
    (b"\x1f\x8b", "a gzip file"),
    (b"PK\x03\x04", "a zip archive"),
    (b"%PDF", "a PDF document"),
    (b"\xff\xd8\xff", "a JPEG image"),
    (b"GIF8", "a GIF image"),
    (b"\x7fELF", "an executable (ELF)"),
    (b"\x28\xb5\x2f\xfd", "a zstd file"),
)


def sniff(head: bytes) -> str:
    """What the first bytes of a file look like, e.g. ``"a PNG image"``, ``"text"``, ``"binary data"``."""
    for magic, name in _MAGIC:
        if head.startswith(magic):
            return name
    if not head:
        return "an empty file"
    stripped = head.lstrip()
    if stripped.startswith((b"{", b"[")):
        return "JSON text"
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError as exc:  # a multi-byte character cut at the end of ``head`` is still text
        if exc.start < len(head) - 3:
            return "binary data"
        text = head[: exc.start].decode("utf-8")
    if all(ch.isprintable() or ch in "\t\r\n" for ch in text):
        return "text"
    return "binary data"


def describe_file(path: Path, limit: int = 60) -> str:
    """One short phrase about a file's content: kind, size in pixels for images, first line for text."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(4096)
    except OSError as exc:
        return f"unreadable: {exc.strerror or exc}"
    kind = sniff(head)
    if kind == "a PNG image" and len(head) >= 24 and head[12:16] == b"IHDR":
        w, h = struct.unpack(">II", head[16:24])
        return f"PNG image, {w}x{h} px"
    if kind == "JSON text":
        try:
            value = json.loads(path.read_text())
        except (OSError, ValueError):
            return "JSON text"
        if isinstance(value, list):
            return f"JSON, a list of {len(value)} items"
        if isinstance(value, dict):
            return f"JSON, a table of {len(value)} keys"
        return "JSON, one value"
    if kind == "text":
        first = next((ln.strip() for ln in head.decode("utf-8", "replace").splitlines() if ln.strip()), "")
        first = first if len(first) <= limit else first[: limit - 3] + "..."
        return f"text: {first}" if first else "text (blank)"
    return kind[2:] if kind.startswith("a ") else kind[3:] if kind.startswith("an ") else kind
