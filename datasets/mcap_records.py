"""MCAP records in file order: bounded reads, exact damage reports, and recovery of every intact chunk.

Framing.  Every record is read by its own length: the 9-byte header (opcode, u64 length) must fit in
the file, the body is read whole, and its fields are parsed with mcap's record readers over a
stream that refuses to read past the body (:class:`_Body`).  mcap 1.6.0's ``StreamReader`` instead
trusts every inner length field: a huge one asks the OS for gigabytes, a short one reads into the
next record, and an inner record of a chunk that runs past the chunk's end is cut short silently.
Here each of those is damage with a byte offset.  Chunks are decompressed in bounded pieces (never
trusting the declared size for an allocation), their CRC is checked, and their inner records are
framed the same way; an inner record that runs past the chunk's records is damage (strict: an
error; recover: recorded as loss).

Damage (strict mode raises the first as a :class:`~statemerge.datasets.mcap_errors.McapInputError`;
``recover=True`` records each in a :class:`Damage` and carries on):

* the file ends early: inside the magic, a record header, a record, or before the closing magic;
* a record with an invalid opcode (0x00) or a length the file cannot hold;
* a record whose fields do not fit its length (or hold invalid UTF-8);
* a chunk that cannot be decompressed, decompresses to a size other than its header says, fails
  its CRC, or holds an inner record that runs past its records;
* a data-section or summary CRC mismatch, or Statistics that count other messages / chunks than
  the file holds (the traces of a record damaged in a way nothing else detects).

Recovery.  After damage the reader resumes at the next intact record: the next chunk of the
summary's chunk index when the summary survives (its CRC checks), otherwise the first later offset
where a record parses and validates (a chunk: decompresses to its size, CRC and inner framing
exact; another record: parses, and so does the record after it).  The complete records inside a
cut-off chunk are salvaged.  When the damaged part held Schema / Channel records, the summary's
copies are used so that later chunks still decode; messages whose channel is known nowhere are
counted as lost.  Each damage is reported once, with the byte range it spans and, where the file
says (MessageIndex records, the chunk index, Statistics), exactly how many messages it lost.

Special files (a FIFO, ``/dev/zero``, a socket) are refused before any read: the file is opened
non-blocking and must be a regular file.
"""

from __future__ import annotations

import io
import os
import stat
import struct
import zlib
from collections import deque
from collections.abc import Callable, Generator, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, NamedTuple

import numpy as np
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from statemerge.datasets.mcap_errors import (
    BadSourceError,
    CorruptMcapError,
    EmptyMcapError,
    McapInputError,
    NotMcapError,
    TruncatedMcapError,
    name,
    shorten,
)

__all__ = ["MAGIC", "Damage", "Block", "iter_blocks", "open_log", "read_summary", "Summary", "describe_head"]

MAGIC = b"\x89MCAP0\r\n"
RECORD_LIMIT = 4 * 2**30  # mcap's default record_size_limit: a longer record is not a plausible truncation
_PIECE = 1 << 20  # decompression output is produced (and bounded) in pieces of this many bytes
_CHUNK_FIXED = 8 + 8 + 8 + 4 + 4 + 8  # chunk fields besides the compression string and the records
_FOOTER_RECORD = 9 + 20

_READERS: dict[int, Callable[[Any], McapRecord]] = {
    Opcode.ATTACHMENT: Attachment.read, Opcode.ATTACHMENT_INDEX: AttachmentIndex.read,
    Opcode.CHANNEL: Channel.read, Opcode.CHUNK: Chunk.read, Opcode.CHUNK_INDEX: ChunkIndex.read,
    Opcode.DATA_END: DataEnd.read, Opcode.FOOTER: Footer.read, Opcode.HEADER: Header.read,
    Opcode.MESSAGE_INDEX: MessageIndex.read, Opcode.METADATA: Metadata.read,
    Opcode.METADATA_INDEX: MetadataIndex.read, Opcode.SCHEMA: Schema.read, Opcode.STATISTICS: Statistics.read,
    Opcode.SUMMARY_OFFSET: SummaryOffset.read,
}
_INNER = (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE)
_DATA_RECORDS = (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE, Opcode.METADATA, Opcode.HEADER)
_KNOWN = frozenset(int(op) for op in Opcode)
_BAD_CHUNK = -1  # _Walk.recent: a chunk whose records could not all be read
_RESYNC_OPS = np.asarray(sorted(int(op) for op in Opcode if op != Opcode.HEADER), dtype=np.uint8)


def _opname(op: int) -> str:
    try:
        return Opcode(op).name
    except ValueError:
        return f"0x{op:02x}"


# --- damage ---------------------------------------------------------------------------------------

@dataclass
class Damage:
    """One damaged part of a file, and what reading it lost (recover mode).

    offset:            byte offset where the damage starts (the damaged record)
    kind:              "truncated" (the file ends early) or "corrupt"
    detail:            one-line description
    bytes_lost:        bytes from ``offset`` not read as intact records (to ``resumed_at`` or the end)
    resumed_at:        byte offset where reading resumed, or None (nothing intact after the damage)
    salvaged_messages: messages kept from inside the damaged chunk (complete records before the cut)
    messages_lost:     exact count where the file says (MessageIndex, chunk index, Statistics), else None
    """

    file: str
    offset: int
    kind: str
    detail: str
    bytes_lost: int
    salvaged_messages: int = 0
    messages_lost: int | None = None
    resumed_at: int | None = None

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)

    def error(self) -> McapInputError:
        cls = TruncatedMcapError if self.kind == "truncated" else CorruptMcapError
        return cls(f"{self.file}: {self.detail} (recover = true skips the damaged part, keeps every intact record "
                   f"and records the loss)")


class Block(NamedTuple):
    """Records read together: a chunk's inner records, or one top-level record.

    offset: byte offset of the top-level record (the chunk, for inner records)
    chunk:  True for the inner records of a chunk
    """

    offset: int
    records: list[McapRecord]
    chunk: bool = False


class _Overrun(Exception):
    """A field runs past the end of its record."""


class _Body:
    """mcap's ``ReadDataStream`` interface over one record's bytes, refusing to read past its end."""

    __slots__ = ("_buf", "_pos", "_start", "_end")

    def __init__(self, buf: bytes, start: int = 0, end: int | None = None) -> None:
        self._buf, self._pos, self._start = buf, start, start
        self._end = len(buf) if end is None else end

    @property
    def count(self) -> int:
        return self._pos - self._start

    def read(self, n: int) -> bytes:
        if n < 0 or self._pos + n > self._end:
            raise _Overrun(f"a field of {n} bytes at record offset {self._pos - self._start} runs past the "
                           f"record's {self._end - self._start} bytes")
        out = self._buf[self._pos:self._pos + n]
        self._pos += n
        return out

    def read1(self) -> int:
        return self.read(1)[0]

    def read2(self) -> int:
        v: int = struct.unpack("<H", self.read(2))[0]
        return v

    def read4(self) -> int:
        v: int = struct.unpack("<I", self.read(4))[0]
        return v

    def read8(self) -> int:
        v: int = struct.unpack("<Q", self.read(8))[0]
        return v

    def read_prefixed_string(self) -> str:
        return str(self.read(self.read4()), "utf-8")


_PARSE_ERRORS = (_Overrun, UnicodeDecodeError, ValueError, struct.error, OverflowError)


def _parse_counted(op: int, buf: bytes, start: int, length: int) -> tuple[McapRecord | None, int]:
    """(the record of opcode ``op`` whose body is ``buf[start:start+length]``, bytes its fields use);
    the record is None for an unknown opcode.  Bytes beyond the fields are padding."""
    if op == Opcode.MESSAGE:
        if length < 22:
            raise _Overrun(f"a message record needs at least 22 bytes, this one has {length}")
        cid, seq, log_time, pub = struct.unpack_from("<HIQQ", buf, start)
        return Message(channel_id=cid, sequence=seq, log_time=log_time, publish_time=pub,
                       data=buf[start + 22:start + length]), length
    if op == Opcode.MESSAGE_INDEX:  # the commonest record after Message: parsed in one call
        if length < 6:
            raise _Overrun(f"a message index record needs at least 6 bytes, this one has {length}")
        cid, n = struct.unpack_from("<HI", buf, start)
        if 6 + n > length or n % 16:
            raise _Overrun(f"its {n} bytes of entries do not fit the record's {length} bytes in 16-byte entries")
        return MessageIndex(cid, list(struct.iter_unpack("<QQ", buf[start + 6:start + 6 + n]))), 6 + n
    reader = _READERS.get(op)
    if reader is None:
        return None, length
    body = _Body(buf, start, start + length)
    return reader(body), body.count


def _parse(op: int, buf: bytes, start: int, length: int) -> McapRecord | None:
    """The record of opcode ``op`` whose body is ``buf[start:start+length]`` (None: unknown opcode)."""
    return _parse_counted(op, buf, start, length)[0]


# --- opening ----------------------------------------------------------------------------------------

def describe_head(head: bytes) -> str:
    """What the first bytes of a non-MCAP file look like (for the error message)."""
    if head.startswith(b"PAR1"):
        return "it looks like a Parquet file"
    if head.startswith(b"#ROSBAG"):
        return "it looks like a ROS 1 bag"
    if head.startswith(b"SQLite format"):
        return "it looks like an SQLite database (a ROS 2 sqlite3 bag?)"
    if head.startswith(b"\x1f\x8b"):
        return "it looks like a gzip file"
    if head.startswith(b"\x89PNG"):
        return "it looks like a PNG image"
    if head.startswith(b"PK\x03\x04"):
        return "it looks like a zip archive"
    if head.startswith((b"{", b"[")):
        return "it looks like JSON text"
    if head and all(32 <= b < 127 or b in (9, 10, 13) for b in head):
        return "it looks like text"
    return "it is not a format statemerge recognises"


def _kind_of(mode: int) -> str:
    for test, what in ((stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"), (stat.S_ISDIR, "a folder")):
        if test(mode):
            return what
    return "not a regular file"


def open_log(path: Path) -> tuple[BinaryIO, int]:
    """Open a log file for reading: (binary file, size). Refuses special files without blocking on
    them (a FIFO is opened non-blocking), an empty file, and a file without the MCAP magic."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except IsADirectoryError:
        raise BadSourceError(f"{path}: is a folder, expected an .mcap file") from None
    except OSError as exc:
        raise BadSourceError(f"{path}: cannot be opened ({exc.strerror or type(exc).__name__})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise BadSourceError(f"{path}: is {_kind_of(st.st_mode)}, not a regular file; an MCAP log must be a "
                                 f"regular .mcap file (or a folder of them)")
        f = os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise
    size = st.st_size
    try:
        if size == 0:
            raise EmptyMcapError(f"{path}: empty file (0 bytes), not an MCAP log")
        head = f.read(64)
        if head[:8] != MAGIC:
            if len(head) < 8 and MAGIC.startswith(head):
                raise TruncatedMcapError(f"{path}: truncated MCAP: the file is {size} bytes and ends inside the "
                                         f"8-byte magic at byte offset 0")
            raise NotMcapError(f"{path}: not an MCAP file: the first bytes {shorten(head[:8])} at byte offset 0 "
                               f"are not the MCAP magic ({describe_head(head)})")
    except BaseException:
        f.close()
        raise
    return f, size


# --- decompression and chunks ---------------------------------------------------------------------

def _decompress(comp: str, data: bytes, usize: int, partial: bool) -> tuple[bytes, str | None]:
    """(records bytes, problem or None). Output is produced in bounded pieces and never exceeds
    ``usize`` (+1 piece to detect a lie); with ``partial`` a cut-off stream yields what it can."""
    if comp == "":
        if not partial and len(data) != usize:
            return data, f"its records are {len(data)} bytes but its header says {usize} (uncompressed)"
        return data, None
    out: list[bytes] = []
    total = 0
    try:
        if comp == "zstd":
            import zstandard

            reader = zstandard.ZstdDecompressor().stream_reader(io.BytesIO(data))
            while total <= usize:
                piece = reader.read(min(_PIECE, usize + 1 - total))
                if not piece:
                    break
                out.append(piece)
                total += len(piece)
        elif comp == "lz4":
            import lz4.frame

            dec = lz4.frame.LZ4FrameDecompressor()
            piece = dec.decompress(data, max_length=min(_PIECE, usize + 1))
            while True:
                out.append(piece)
                total += len(piece)
                if dec.eof or total > usize or (not piece and dec.needs_input):
                    break
                piece = dec.decompress(b"", max_length=min(_PIECE, usize + 1 - total))
                if not piece:
                    break
        else:
            return b"", f"its compression {name(comp)} is not supported (only zstd, lz4 or none)"
    except Exception as exc:  # noqa: BLE001 - zstd/lz4 raise their own error types on bad input
        if partial:
            return b"".join(out), None
        return b"", f"it cannot be decompressed as {comp} ({type(exc).__name__}: {shorten(str(exc), 80)})"
    got = b"".join(out)
    if not partial and total != usize:
        more = "more than" if total > usize else f"{total} bytes, not"
        return b"", f"it decompresses to {more} the {usize} bytes its header says"
    return got, None


@dataclass
class _ChunkResult:
    records: list[McapRecord]
    problem: str | None = None
    cut: int = 0          # uncompressed offset of the first record not kept (for counting the loss)
    crc_failed: bool = False


def _chunk_records(ch: Chunk, validate_crc: bool, partial: bool = False) -> _ChunkResult:
    """The inner records of a chunk, framed by their lengths, and the first problem found."""
    data, problem = _decompress(ch.compression, ch.data, ch.uncompressed_size, partial)
    if problem is not None:
        return _ChunkResult([], problem)
    if validate_crc and not partial and ch.uncompressed_crc != 0:
        crc = zlib.crc32(data)
        if crc != ch.uncompressed_crc:
            return _ChunkResult([], f"its CRC does not match (stored 0x{ch.uncompressed_crc:08x}, computed "
                                    f"0x{crc:08x})", crc_failed=True)
    out: list[McapRecord] = []
    p, n, k = 0, len(data), 0
    while p < n:
        k += 1
        if p + 9 > n:
            return _ChunkResult(out, None if partial else
                                f"its records end inside the header of inner record {k} (uncompressed offset {p})",
                                p)
        op, length = struct.unpack_from("<BQ", data, p)
        if p + 9 + length > n:
            return _ChunkResult(out, None if partial else
                                f"inner record {k} ({_opname(op)}, uncompressed offset {p}) claims {length} bytes "
                                f"but the chunk's records end {n - p - 9} bytes later", p)
        if op == 0:
            return _ChunkResult(out, f"inner record {k} at uncompressed offset {p} has the invalid opcode 0x00", p)
        if op in _INNER:
            try:
                rec = _parse(op, data, p + 9, length)
            except _PARSE_ERRORS as exc:
                return _ChunkResult(out, f"inner record {k} ({_opname(op)}, uncompressed offset {p}) is malformed: "
                                         f"{shorten(str(exc), 120)}", p)
            assert rec is not None
            out.append(rec)
        p += 9 + length
    return _ChunkResult(out, None, p)


# --- the summary --------------------------------------------------------------------------------------

@dataclass
class Summary:
    """What a file's intact summary section says (read from the end, CRC checked where it has one)."""

    start: int
    verified: bool = False  # the footer holds a summary CRC and it matched
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunk_indexes: list[ChunkIndex] = field(default_factory=list)
    statistics: Statistics | None = None


def _read_at(f: BinaryIO, pos: int, n: int) -> bytes:
    f.seek(pos)
    return f.read(n)


def read_summary(f: BinaryIO, size: int) -> Summary | None:
    """The summary section, or None when the footer, the closing magic or the summary is damaged."""
    if size < 8 + _FOOTER_RECORD + 8 or _read_at(f, size - 8, 8) != MAGIC:
        return None
    fpos = size - 8 - _FOOTER_RECORD
    hdr = _read_at(f, fpos, _FOOTER_RECORD)
    op, length = struct.unpack_from("<BQ", hdr)
    if op != Opcode.FOOTER or length != 20:
        return None
    start, _offsets_start, crc = struct.unpack_from("<QQI", hdr, 9)
    if start == 0 or not 8 < start <= fpos:
        return None
    sec = _read_at(f, start, fpos - start)
    if crc != 0 and zlib.crc32(hdr[:-4], zlib.crc32(sec)) != crc:
        return None
    s = Summary(start, verified=crc != 0)
    p = 0
    while p < len(sec):
        if p + 9 > len(sec):
            return None
        op, length = struct.unpack_from("<BQ", sec, p)
        if p + 9 + length > len(sec) or op == 0:
            return None
        try:
            rec = _parse(op, sec, p + 9, length)
        except _PARSE_ERRORS:
            return None
        if type(rec) is Schema:
            s.schemas[rec.id] = rec
        elif type(rec) is Channel:
            s.channels[rec.id] = rec
        elif type(rec) is ChunkIndex:
            s.chunk_indexes.append(rec)
        elif type(rec) is Statistics:
            s.statistics = rec
        p += 9 + length
    return s


# --- the walk -------------------------------------------------------------------------------------

class _Walk:
    """One pass over a file in record order (see the module docstring)."""

    def __init__(self, path: Path, f: BinaryIO, size: int, recover: bool, validate_crcs: bool,
                 damages: list[Damage]) -> None:
        self.path, self.f, self.size = path, f, size
        self.recover, self.validate = recover, validate_crcs
        self.damages = damages
        self.first_damage = len(damages)
        self.channels: set[int] = set()
        self.messages = 0  # messages yielded
        self.chunks = 0
        self._summary: Summary | None | bool = False  # False: not read yet
        self._summary_yielded = False
        self._pending: tuple[Damage, int, int] | None = None  # chunk damage awaiting its MessageIndex counts
        self.resume: int | None = None  # where _damage says reading goes on (None: nothing intact follows)
        self._no_data_until = 0  # resync: no Message/Schema/Channel record before this offset (a damaged chunk)

    # helpers ------------------------------------------------------------------------------------
    def read_at(self, pos: int, n: int) -> bytes:
        return _read_at(self.f, pos, n)

    def summary(self) -> Summary | None:
        if self._summary is False:
            self._summary = read_summary(self.f, self.size)
        return self._summary  # type: ignore[return-value]

    @property
    def damaged(self) -> bool:
        return len(self.damages) > self.first_damage

    def _damage(self, offset: int, kind: str, detail: str, *, scan_from: int | None = None,
                resume: int | None = None, salvaged: int = 0, lost: int | None = None,
                bytes_lost: int | None = None) -> Iterator[Block]:
        """Raise (strict) or record (recover) one damage.  Recover mode then yields the summary's
        schemas and channels (once per file, so that later chunks still decode) and sets
        ``self.resume``: ``resume`` if given, else the next intact record at or after ``scan_from``
        (None: nothing intact follows).  ``bytes_lost`` overrides the skipped span for damage that
        skips nothing (a CRC or count mismatch)."""
        dmg = Damage(str(self.path), offset, kind, detail, 0, salvaged_messages=salvaged, messages_lost=lost)
        if not self.recover:
            raise dmg.error()
        self.damages.append(dmg)
        s = self.summary()
        if s is not None and not self._summary_yielded:
            self._summary_yielded = True
            recs: list[McapRecord] = [*s.schemas.values(), *s.channels.values()]
            self.channels.update(s.channels)
            if recs:
                yield Block(s.start, recs)
        if resume is None and scan_from is not None:
            resume = self._next_intact(scan_from)
        dmg.resumed_at = resume
        end = resume if resume is not None else self.size
        dmg.bytes_lost = bytes_lost if bytes_lost is not None else end - offset
        self.resume = resume

    def _next_intact(self, start: int) -> int | None:
        s = self.summary()
        if s is not None and s.chunk_indexes:
            later = sorted(ci.chunk_start_offset for ci in s.chunk_indexes if ci.chunk_start_offset >= start)
            for off in later:
                if self._intact_at(off):
                    return off
            return s.start if s.start >= start else None
        return self._scan(start)

    def _scan(self, start: int) -> int | None:
        """The first offset >= start where an intact record begins (numpy pre-filter, then parse)."""
        p = start
        while p + 9 <= self.size:
            buf = self.read_at(p, _PIECE + 8)
            arr = np.frombuffer(buf, dtype=np.uint8)
            m = arr.size - 8
            if m <= 0:
                break
            # plausible header: a known opcode and a length below 2**32 (its top four bytes zero)
            ok = np.isin(arr[:m], _RESYNC_OPS)
            for j in (5, 6, 7, 8):
                ok &= arr[j:j + m] == 0
            for i in np.flatnonzero(ok):
                if self._intact_at(p + int(i)):
                    return p + int(i)
            p += m
        return None

    def _parses_at(self, pos: int) -> tuple[McapRecord | None, int] | None:
        hdr = self.read_at(pos, 9)
        if len(hdr) < 9:
            return None
        op, length = struct.unpack("<BQ", hdr)
        end = pos + 9 + length
        if op == 0 or end > self.size:
            return None
        try:
            return _parse(op, self.read_at(pos + 9, length), 0, length), end
        except _PARSE_ERRORS:
            return None

    def _intact_at(self, pos: int) -> bool:
        got = self._parses_at(pos)
        if got is None:
            return False
        rec, end = got
        if type(rec) is Chunk:
            res = _chunk_records(rec, True)
            return res.problem is None and bool(res.records)
        if type(rec) is Footer:
            return self.read_at(end, 8) == MAGIC
        if type(rec) is Message and rec.channel_id not in self.channels:
            return False
        if pos < self._no_data_until and type(rec) in (Message, Schema, Channel):
            return False  # the inner records of a damaged chunk: not to be read around its CRC
        if rec is None:
            return False
        nxt = self._parses_at(end)
        return nxt is not None and nxt[0] is not None

    def _count_index(self, mi: MessageIndex) -> None:
        """A MessageIndex after a damaged chunk: count the messages the damage lost."""
        if self._pending is None:
            return
        dmg, _chunk_off, cut = self._pending
        n = sum(1 for _t, off in mi.records if off >= cut)
        dmg.messages_lost = (dmg.messages_lost or 0) + n

    # the walk -----------------------------------------------------------------------------------
    def _scan_start(self, pos: int) -> int:
        """Where to look for the next intact record after framing damage at ``pos``.

        The records just before ``pos`` may be what is wrong (bytes deleted or inserted, a length
        field too long or too short), hiding the next intact record inside them.  Walking back over
        the records that end where the next begins: after one whose fields end before its length
        (padding), look from the end of its fields; inside a Message, Schema, Channel, Metadata or
        Header, from its data; an unknown opcode (skipped, as the spec says) may be garbage itself,
        so look from inside it and go on back.  Never look inside an intact chunk (its inner
        records are valid records too) or an attachment (it may hold a whole file); inside a
        damaged chunk only for records that are not data (see ``_no_data_until``)."""
        start_at = pos + 1
        expect = pos
        for start, fields_end, end, op in reversed(self.recent):
            if end != expect:
                break
            if fields_end < end and op != _BAD_CHUNK:
                return min(start_at, fields_end)
            if op in (Opcode.CHUNK, Opcode.ATTACHMENT):
                return min(start_at, end)
            if op == _BAD_CHUNK:
                self._no_data_until = max(self._no_data_until, end)
                return start + 1
            if op in _DATA_RECORDS:
                return start + 9
            start_at = start + 1
            if op in _KNOWN:
                break
            expect = start  # an unknown opcode: the record before it may be the damaged one
        return start_at

    def blocks(self) -> Iterator[Block]:
        pos = len(MAGIC)
        crc: int | None = zlib.crc32(MAGIC) if self.validate else None
        size = self.size
        # (start, end of fields, end, opcode) of the last few records read, for _scan_start
        self.recent: deque[tuple[int, int, int, int]] = deque(maxlen=4)
        s = self.summary()
        # a CRC-checked chunk index tells a chunk whose opcode or length field is damaged (an unknown
        # opcode would otherwise be skipped silently, as the spec says); an unchecked one is not trusted
        index = {ci.chunk_start_offset: ci for ci in s.chunk_indexes} if s is not None and s.verified else {}
        while True:
            if pos >= size:
                yield from self._damage(pos, "truncated", f"truncated MCAP: the file ends at byte offset {size} "
                                        f"after a complete record, without the data end, summary and footer")
                return
            hdr = self.read_at(pos, 9)
            if len(hdr) < 9:
                yield from self._damage(pos, "truncated", f"truncated MCAP: the file ends at byte offset {size}, "
                                        f"inside the record header that starts at byte offset {pos}")
                return
            op, length = struct.unpack("<BQ", hdr)
            end = pos + 9 + length
            ci = index.get(pos)
            if ci is not None and op != Opcode.CHUNK:
                yield from self._indexed_chunk(pos, op, length, ci)
            elif op == 0 or (end > size and op != Opcode.CHUNK):
                if op != 0 and length <= RECORD_LIMIT:
                    yield from self._damage(pos, "truncated", f"truncated MCAP: the {_opname(op)} record at byte "
                                            f"offset {pos} claims {length} bytes but the file ends "
                                            f"{size - pos - 9} bytes later", scan_from=self._scan_start(pos))
                else:
                    yield from self._damage(pos, "corrupt", f"corrupt MCAP: invalid record at byte offset {pos} "
                                            f"(opcode 0x{op:02x}, length {length})", scan_from=self._scan_start(pos))
            elif end > size:  # a chunk the file cannot hold: cut off (or its length field is wrong)
                yield from self._cut_chunk(pos, length)
            else:
                body = self.read_at(pos + 9, length)
                if crc is not None and op != Opcode.DATA_END:
                    crc = zlib.crc32(body, zlib.crc32(hdr, crc))
                try:
                    rec, used = _parse_counted(op, body, 0, length)
                except _PARSE_ERRORS as exc:
                    yield from self._damage(pos, "corrupt", f"corrupt MCAP: the {_opname(op)} record at byte "
                                            f"offset {pos} is malformed: {shorten(str(exc), 120)}",
                                            scan_from=self._scan_start(pos))
                else:
                    self.recent.append((pos, pos + 9 + used, end, op))
                    step = yield from self._record(pos, end, rec, crc)
                    if step == "done":
                        return
                    if step == "next":
                        pos = end
                        continue
            if self.resume is None:
                return
            pos, crc, self.resume = self.resume, None, None

    def _record(self, pos: int, end: int, rec: McapRecord | None,
                crc: int | None) -> Generator[Block, None, str]:
        """Yield one parsed top-level record (a chunk's inner records).  Returns "next" (go on after
        it), "done" (the footer) or "jump" (damage: go on at ``self.resume``, or stop if None)."""
        typ = type(rec)
        if typ is Chunk:
            self.chunks += 1
            self._pending = None
            res = _chunk_records(rec, self.validate)  # type: ignore[arg-type]
            if res.records:
                self._note(res.records)
                yield Block(pos, res.records, True)
            if res.problem is not None:
                kept = sum(type(r) is Message for r in res.records)
                yield from self._damage(pos, "corrupt", f"corrupt MCAP: the chunk at byte offset {pos} cannot "
                                        f"be read: {res.problem}", salvaged=kept, resume=end)
                self._pending = (self.damages[-1], pos, res.cut)
                self.recent[-1] = (pos, end, end, _BAD_CHUNK)
            return "next"
        if rec is None:
            return "next"  # an unknown opcode: skipped, as the MCAP spec requires
        if typ is Channel:
            self.channels.add(rec.id)  # type: ignore[attr-defined]
        elif typ is Message:
            self.messages += 1
        elif typ is MessageIndex:
            self._count_index(rec)  # type: ignore[arg-type]
        elif typ is DataEnd:
            self._pending = None
            dc = rec.data_section_crc  # type: ignore[attr-defined]
            if crc is not None and dc != 0 and dc != crc and not self.damaged:
                yield Block(pos, [rec])
                yield from self._damage(pos, "corrupt", f"corrupt MCAP: the data section's CRC does not "
                                        f"match (stored 0x{dc:08x}, computed 0x{crc:08x}): a byte before "
                                        f"offset {pos} changed inside a record that parses",
                                        resume=end, lost=0, bytes_lost=0)
                return "next"
        elif typ is Statistics and not self.damaged:
            yield from self._check_statistics(pos, rec)  # type: ignore[arg-type]
        elif typ is Footer:
            tail = self.read_at(end, 8)
            if tail != MAGIC and end + 8 < self.size:  # not the file's end: a damaged record posing as a footer
                yield from self._damage(pos, "corrupt", f"corrupt MCAP: a FOOTER record at byte offset {pos} is "
                                        f"not followed by the closing magic, {self.size - end} bytes before the "
                                        f"end of the file", scan_from=self._scan_start(pos))
                return "jump"
            yield Block(pos, [rec])
            yield from self._footer(pos, end, rec)  # type: ignore[arg-type]
            return "done"
        yield Block(pos, [rec])
        return "next"

    def _indexed_chunk(self, pos: int, op: int, length: int, ci: ChunkIndex) -> Iterator[Block]:
        """The chunk index lists a chunk at ``pos`` but the record there is not that chunk (its opcode
        or length field is damaged): read it as the index says."""
        yield from self._damage(pos, "corrupt", f"corrupt MCAP: the record at byte offset {pos} has opcode "
                                f"0x{op:02x} and length {length}, but the chunk index lists a CHUNK of "
                                f"{ci.chunk_length - 9} bytes there", resume=pos + ci.chunk_length)
        dmg = self.damages[-1]
        self._pending = None
        try:
            body = self.read_at(pos + 9, ci.chunk_length - 9)
            rec = _parse(Opcode.CHUNK, body, 0, len(body))
            res = _chunk_records(rec, self.validate)  # type: ignore[arg-type]
        except _PARSE_ERRORS:
            res = _ChunkResult([], "unreadable")
        if res.problem is None and res.records:
            self.chunks += 1
            self._note(res.records)
            dmg.salvaged_messages = sum(type(r) is Message for r in res.records)
            dmg.messages_lost = 0
            dmg.detail += "; read as that chunk, it is intact"
            yield Block(pos, res.records, True)
        else:
            self._pending = (dmg, pos, 0)

    def _note(self, recs: list[McapRecord]) -> None:
        for r in recs:
            t = type(r)
            if t is Message:
                self.messages += 1
            elif t is Channel:
                self.channels.add(r.id)  # type: ignore[attr-defined]

    def _cut_chunk(self, pos: int, length: int) -> Iterator[Block]:
        """A chunk whose length runs past the end of the file: salvage its complete records.  If the
        chunk's own fields say its records end inside the file, only the length field is wrong: the
        chunk is read (and checked) whole, and reading resumes after it."""
        avail = self.read_at(pos + 9, self.size - pos - 9)
        inner_end: int | None = None
        res = _ChunkResult([])
        try:
            t0, t1, usize, ccrc, clen = struct.unpack_from("<QQQII", avail)
            comp = avail[32:32 + clen].decode()
            (dlen,) = struct.unpack_from("<Q", avail, 32 + clen)
            start = 32 + clen + 8
            inner_end = pos + 9 + start + dlen
            ch = Chunk(compression=comp, data=avail[start:start + dlen], message_start_time=t0, message_end_time=t1,
                       uncompressed_crc=ccrc, uncompressed_size=usize)
            res = _chunk_records(ch, self.validate, partial=inner_end > self.size)
        except (struct.error, UnicodeDecodeError, ValueError):
            inner_end = None
        if res.problem is not None:
            res = _ChunkResult([])
        if res.records:
            self._note(res.records)
            yield Block(pos, res.records, True)
        kept = sum(type(r) is Message for r in res.records)
        if inner_end is not None and inner_end <= self.size:
            yield from self._damage(pos, "corrupt", f"corrupt MCAP: the CHUNK record at byte offset {pos} claims "
                                    f"{length} bytes, more than the file holds, though its records end at byte "
                                    f"offset {inner_end}", scan_from=inner_end, salvaged=kept)
        elif inner_end is not None and length <= RECORD_LIMIT:
            # the file really ends inside this chunk: nothing intact can follow
            yield from self._damage(pos, "truncated", f"truncated MCAP: the CHUNK record at byte offset {pos} claims "
                                    f"{length} bytes but the file ends {self.size - pos - 9} bytes later",
                                    salvaged=kept)
        else:
            what = "truncated" if length <= RECORD_LIMIT else "corrupt"
            yield from self._damage(pos, what, f"{what} MCAP: the CHUNK record at byte offset {pos} claims {length} "
                                    f"bytes but the file ends {self.size - pos - 9} bytes later, inside its header",
                                    scan_from=pos + 1)

    def _check_statistics(self, pos: int, st: Statistics) -> Iterator[Block]:
        if st.message_count != self.messages or st.chunk_count != self.chunks:
            lost = st.message_count - self.messages
            yield from self._damage(pos, "corrupt", f"corrupt MCAP: the Statistics record at byte offset {pos} "
                                    f"counts {st.message_count} messages in {st.chunk_count} chunks, but the data "
                                    f"section holds {self.messages} messages in {self.chunks} chunks",
                                    lost=max(lost, 0), bytes_lost=0)

    def _footer(self, pos: int, end: int, footer: Footer) -> Iterator[Block]:
        tail = self.read_at(end, 8)
        if tail != MAGIC:
            kind = "truncated" if len(tail) < 8 and MAGIC.startswith(tail) else "corrupt"
            yield from self._damage(end, kind, f"{kind} MCAP: the footer is not followed by the closing magic at "
                                    f"byte offset {end}", lost=0)
            return
        if footer.summary_crc != 0 and footer.summary_start != 0:
            if not 8 < footer.summary_start <= pos:
                yield from self._damage(pos, "corrupt", f"corrupt MCAP: the footer at byte offset {pos} points to a "
                                        f"summary at byte offset {footer.summary_start}, outside the file's records",
                                        lost=0, bytes_lost=0)
                return
            sec = self.read_at(footer.summary_start, pos + 9 + 16 - footer.summary_start)
            if zlib.crc32(sec) != footer.summary_crc:
                yield from self._damage(footer.summary_start, "corrupt", f"corrupt MCAP: the summary section at "
                                        f"byte offset {footer.summary_start} does not match its CRC (the messages "
                                        f"are not affected)", lost=0, bytes_lost=0)

    def finish(self) -> None:
        """Assign the Statistics' remainder to the one damage whose loss is otherwise unknown."""
        mine = self.damages[self.first_damage:]
        if not mine:
            return
        s = self.summary()
        unknown = [d for d in mine if d.messages_lost is None]
        if s is None or s.statistics is None or len(unknown) != 1:
            return
        known = sum(d.messages_lost or 0 for d in mine)
        unknown[0].messages_lost = max(0, s.statistics.message_count - self.messages - known)


def iter_blocks(path: str | Path, *, recover: bool = False, validate_crcs: bool = True,
                damages: list[Damage] | None = None) -> Iterator[Block]:
    """Every record of an MCAP file in file order, as :class:`Block` values (one per chunk, holding
    its inner records, and one per top-level record).

    Strict mode raises a :class:`McapInputError` at the first damage.  With ``recover=True`` each
    damage is appended to ``damages`` and reading resumes at the next intact record.
    """
    path = Path(path)
    out = damages if damages is not None else []
    f, size = open_log(path)
    with f:
        walk = _Walk(path, f, size, recover, validate_crcs, out)
        yield from walk.blocks()
        walk.finish()
