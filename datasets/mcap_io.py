"""The MCAP reader layer: every MCAP byte statemerge reads goes through here.

It wraps PyPI ``mcap`` 1.6.0 (``StreamReader``, ``SeekingReader``) and its decoder factories
(ROS 2 CDR via ``mcap_ros2.decoder.DecoderFactory``, protobuf via
``mcap_protobuf.decoder.DecoderFactory``, and :class:`JsonDecoderFactory` for ``json`` channels),
and turns every failure into one :class:`McapInputError` line naming the file, the topic (when
there is one) and the byte offset or log time.

Inputs (:func:`resolve_source`): one ``.mcap`` file, a folder of ``.mcap`` files (read in name
order), or a ROS 2 bag folder (``metadata.yaml`` + the ``.mcap`` files it lists).

Damage.  mcap 1.6.0 fails in several ways on a damaged file: on a truncated file the seeking
reader raises ``RecordLengthLimitExceeded`` (it reads the "footer" from whatever bytes end the
file) and the streaming reader raises a bare ``struct.error`` (or ``EndOfFile``) after yielding
the records before the damage.  This layer reads in file order with the streaming reader, keeps
the offset of every record, and on any failure inspects the bytes at the failing offset itself
to say what happened (truncated / corrupt).  In *recover* mode it keeps every record before the
damage -- including the complete records inside a cut-off chunk, salvaged by decompressing the
bytes that are there -- and describes what was lost in a :class:`Damage` value (the ingest
stage writes it into its report; ``mcap recover`` reports a lossy recovery the same way).
"""

from __future__ import annotations

import io
import json
import operator
import re
import struct
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.decoder import DecoderFactory
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Footer, McapRecord, Message, MessageIndex, Schema
from mcap.serialization import stringify_record
from mcap.stream_reader import StreamReader, breakup_chunk

from statemerge.pipeline.errors import InputError

__all__ = [
    "McapInputError", "EmptyMcapError", "NotMcapError", "TruncatedMcapError", "CorruptMcapError",
    "BadSourceError", "MissingTopicError", "UndecodableMessageError", "MissingFieldError",
    "TimeBackwardsError", "BadReadingError", "UnknownActionError",
    "McapSource", "Damage", "TopicData", "JsonDecoderFactory",
    "resolve_source", "iter_blocks", "iter_records", "read_streamed", "read_indexed",
    "collect_topics", "make_getter", "decoder_factories", "iter_decoded", "summary_message_count",
]

MAGIC = b"\x89MCAP0\r\n"
_RECORD_LIMIT = 4 * 2**30  # mcap's default record_size_limit


# --- errors -------------------------------------------------------------------------------------

class McapInputError(InputError):
    """Root of every bad-log error (exit status 2, one line)."""


class EmptyMcapError(McapInputError):
    """The file has no bytes."""


class NotMcapError(McapInputError):
    """The file does not start with the MCAP magic (garbage bytes or another format)."""


class TruncatedMcapError(McapInputError):
    """The file ends inside a record (or before the closing magic)."""


class CorruptMcapError(McapInputError):
    """A record is malformed: impossible length, bad CRC, undecompressible chunk, ..."""


class BadSourceError(McapInputError):
    """The path is neither an .mcap file, a folder of them, nor a usable ROS 2 bag."""


class MissingTopicError(McapInputError):
    """A topic the mapping needs has no messages in the log."""


class UndecodableMessageError(McapInputError):
    """A message's bytes cannot be decoded with its channel's encoding and schema."""


class MissingFieldError(McapInputError):
    """A decoded message lacks the field the mapping names."""


class TimeBackwardsError(McapInputError):
    """Log times on one topic decrease in file order."""


class BadReadingError(McapInputError):
    """A reading is NaN or infinite (or not a number)."""


class UnknownActionError(McapInputError):
    """An action label (or command) is not in the mapping's list."""


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


# --- inputs -------------------------------------------------------------------------------------

@dataclass(frozen=True)
class McapSource:
    """What a log path resolved to: ``kind`` is "file", "folder" or "ros2bag"."""

    root: Path
    kind: str
    files: tuple[Path, ...]
    bag_message_counts: dict[str, int] = field(default_factory=dict, compare=False)  # ROS 2 bag only


def resolve_source(path: str | Path) -> McapSource:
    """Resolve an .mcap file, a folder of .mcap files or a ROS 2 bag folder (metadata.yaml)."""
    p = Path(path)
    if not p.exists():
        raise BadSourceError(f"{p}: no such file or folder")
    if p.is_file():
        if p.name == "metadata.yaml":
            return resolve_source(p.parent)
        return McapSource(p, "file", (p,))
    meta = p / "metadata.yaml"
    if meta.is_file():
        return _resolve_bag(p, meta)
    files = tuple(sorted(q for q in p.iterdir() if q.is_file() and q.suffix == ".mcap"))
    if not files:
        raise BadSourceError(f"{p}: folder holds no .mcap files and no ROS 2 metadata.yaml")
    return McapSource(p, "folder", files)


def _resolve_bag(folder: Path, meta: Path) -> McapSource:
    import yaml

    try:
        doc = yaml.safe_load(meta.read_text())
        info = doc["rosbag2_bagfile_information"]
    except Exception as exc:  # noqa: BLE001 - any YAML/shape problem is the same user error
        raise BadSourceError(f"{meta}: not a ROS 2 bag metadata file ({_one_line(exc)})") from None
    storage = info.get("storage_identifier", "")
    if storage != "mcap":
        raise BadSourceError(f"{meta}: ROS 2 bag storage is '{storage}', only 'mcap' is supported")
    if info.get("compression_mode"):
        raise BadSourceError(f"{meta}: compressed ROS 2 bags (compression_mode "
                             f"'{info['compression_mode']}') are not supported; decompress with ros2 bag convert")
    rel = info.get("relative_file_paths") or [f["path"] for f in info.get("files", [])]
    files = []
    for r in rel:
        f = folder / r
        if not f.is_file():
            raise BadSourceError(f"{meta}: lists '{r}' but {f} does not exist")
        files.append(f)
    counts: dict[str, int] = {}
    for t in info.get("topics_with_message_count", []) or []:
        try:
            counts[t["topic_metadata"]["name"]] = int(t["message_count"])
        except (KeyError, TypeError, ValueError):
            continue
    return McapSource(folder, "ros2bag", tuple(files), counts)


# --- record stream with offsets and damage handling ----------------------------------------------

@dataclass
class Damage:
    """Where and how a file is damaged, and what reading it lost (recover mode).

    offset:            byte offset of the first record that could not be read
    kind:              "truncated" or "corrupt"
    detail:            one-line description
    bytes_lost:        bytes from ``offset`` to the end of the file not read as whole records
    salvaged_messages: messages recovered from inside a cut-off chunk (already counted as kept)
    messages_lost:     exact count when the file's statistics (or bag metadata) survive, else None
    """

    file: str
    offset: int
    kind: str
    detail: str
    bytes_lost: int
    salvaged_messages: int = 0
    messages_lost: int | None = None

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)

    def error(self) -> McapInputError:
        cls = TruncatedMcapError if self.kind == "truncated" else CorruptMcapError
        return cls(f"{self.file}: {self.detail} (rerun with recover = true to keep the messages before "
                   f"byte offset {self.offset})")


def _describe_head(head: bytes) -> str:
    if head.startswith(b"PAR1"):
        return "it looks like a Parquet file"
    if head.startswith(b"#ROSBAG"):
        return "it looks like a ROS 1 bag"
    if head.startswith(b"SQLite format"):
        return "it looks like an SQLite database (a ROS 2 sqlite3 bag?)"
    if head.startswith(b"\x1f\x8b"):
        return "it looks like a gzip file"
    if head.startswith((b"{", b"[")):
        return "it looks like JSON text"
    if head and all(32 <= b < 127 or b in (9, 10, 13) for b in head):
        return "it looks like text"
    return "garbage bytes"


def _check_magic(path: Path) -> int:
    size = path.stat().st_size
    if size == 0:
        raise EmptyMcapError(f"{path}: empty file (0 bytes), not an MCAP log")
    with open(path, "rb") as f:
        head = f.read(64)
    if head[:8] != MAGIC:
        if len(head) < 8 and MAGIC.startswith(head):
            raise TruncatedMcapError(f"{path}: truncated MCAP: the file is {size} bytes and ends "
                                     f"inside the 8-byte magic at byte offset 0")
        raise NotMcapError(f"{path}: not an MCAP file: the first bytes {head[:8]!r} at byte offset 0 are "
                           f"not the MCAP magic ({_describe_head(head)})")
    return size


def _diagnose(path: Path, offset: int, size: int, exc: BaseException, after_footer: bool) -> Damage:
    """Classify the failure of the record starting at ``offset`` from the bytes there."""
    lost = size - offset
    if after_footer:
        return Damage(str(path), offset, "truncated" if lost < 8 else "corrupt",
                      f"{'truncated' if lost < 8 else 'corrupt'} MCAP: the footer is not followed by the "
                      f"closing magic at byte offset {offset}", lost)
    with open(path, "rb") as f:
        f.seek(offset)
        hdr = f.read(9)
    if not hdr:
        return Damage(str(path), offset, "truncated",
                      f"truncated MCAP: the file ends at byte offset {size} after a complete record, without "
                      f"the data end, summary and footer", lost)
    if len(hdr) < 9:
        return Damage(str(path), offset, "truncated",
                      f"truncated MCAP: the file ends at byte offset {size}, inside the record header "
                      f"that starts at byte offset {offset}", lost)
    opcode, length = struct.unpack("<BQ", hdr)
    try:
        name = Opcode(opcode).name
    except ValueError:
        name = None
    if name is not None and offset + 9 + length > size and length <= _RECORD_LIMIT:
        return Damage(str(path), offset, "truncated",
                      f"truncated MCAP: the {name} record at byte offset {offset} claims {length} bytes but "
                      f"the file ends {size - offset - 9} bytes later", lost)
    if name is None or length > size:
        return Damage(str(path), offset, "corrupt",
                      f"corrupt MCAP: invalid record at byte offset {offset} (opcode 0x{opcode:02x}, "
                      f"length {length})", lost)
    return Damage(str(path), offset, "corrupt",
                  f"corrupt MCAP: the {name} record at byte offset {offset} cannot be read "
                  f"({type(exc).__name__}: {_one_line(exc) or 'no detail'})", lost)


def _salvage_chunk(path: Path, offset: int) -> list[McapRecord]:
    """The complete Schema/Channel/Message records inside a cut-off Chunk at ``offset``."""
    with open(path, "rb") as f:
        f.seek(offset)
        buf = f.read()
    try:
        pos = 9
        _start, _end, usize, _crc = struct.unpack_from("<QQQI", buf, pos)
        pos += 28
        (clen,) = struct.unpack_from("<I", buf, pos)
        pos += 4
        compression = buf[pos:pos + clen].decode()
        pos += clen
        pos += 8  # records length
        data = buf[pos:]
        if compression == "zstd":
            import zstandard

            data = zstandard.ZstdDecompressor().decompressobj().decompress(data)
        elif compression == "lz4":
            import lz4.frame

            data = lz4.frame.LZ4FrameDecompressor().decompress(data)
        elif compression:
            return []
    except Exception:  # noqa: BLE001 - a chunk too damaged to salvage just yields nothing
        return []
    out: list[McapRecord] = []
    stream = ReadDataStream(io.BytesIO(data))
    p = 0
    n = len(data)
    while p + 9 <= n:
        op, length = struct.unpack_from("<BQ", data, p)
        if p + 9 + length > n:
            break
        stream = ReadDataStream(io.BytesIO(data[p + 9:p + 9 + length]))
        try:
            if op == Opcode.MESSAGE:
                out.append(Message.read(stream, length))
            elif op == Opcode.CHANNEL:
                out.append(Channel.read(stream))
            elif op == Opcode.SCHEMA:
                out.append(Schema.read(stream))
        except Exception:  # noqa: BLE001 - stop at the first unreadable inner record
            break
        p += 9 + length
    return out


def iter_blocks(path: str | Path, *, recover: bool = False, validate_crcs: bool = True,
                damages: list[Damage] | None = None) -> Iterator[tuple[int, list[McapRecord]]]:
    """Yield ``(byte_offset, records)`` in file order: one list per Chunk (its inner records) and a
    one-element list per top-level record.

    Strict mode raises a :class:`McapInputError` at the first damage.  With ``recover=True`` the
    iteration stops there instead, after yielding the complete records of a cut-off chunk, and a
    :class:`Damage` is appended to ``damages``.
    """
    path = Path(path)
    size = _check_magic(path)
    with open(path, "rb") as f:
        records = StreamReader(f, emit_chunks=True, validate_crcs=validate_crcs).records
        end = len(MAGIC)
        after_footer = False
        while True:
            start = end
            try:
                rec = next(records)
            except StopIteration:
                return
            except Exception as exc:  # noqa: BLE001 - mcap raises struct.error, EndOfFile, McapError, ...
                dmg = _diagnose(path, start, size, exc, after_footer)
                if not recover:
                    raise dmg.error() from None
                if dmg.kind == "truncated" and not after_footer:
                    salvaged = _salvage_chunk_if_chunk(path, start)
                    if salvaged:
                        dmg.salvaged_messages = sum(type(r) is Message for r in salvaged)
                        yield start, salvaged
                if damages is not None:
                    damages.append(dmg)
                return
            end = f.tell()
            if type(rec) is Chunk:
                try:
                    inner = breakup_chunk(rec, validate_crc=validate_crcs)
                except Exception as exc:  # noqa: BLE001 - bad CRC, bad compression, bad inner record
                    dmg = Damage(str(path), start, "corrupt",
                                 f"corrupt MCAP: the chunk at byte offset {start} cannot be read "
                                 f"({type(exc).__name__}: {_one_line(exc) or 'no detail'})", size - start)
                    if not recover:
                        raise dmg.error() from None
                    if damages is not None:
                        damages.append(dmg)
                    return
                yield start, inner
            else:
                if type(rec) is Footer:
                    after_footer = True
                yield start, [rec]


def _salvage_chunk_if_chunk(path: Path, offset: int) -> list[McapRecord]:
    with open(path, "rb") as f:
        f.seek(offset)
        op = f.read(1)
    if op and op[0] == Opcode.CHUNK:
        return _salvage_chunk(path, offset)
    return []


def iter_records(path: str | Path, **kw: Any) -> Iterator[tuple[int, McapRecord]]:
    """Every record in file order as ``(byte_offset, record)``, going into chunks (the Chunk
    record itself is not yielded; its inner records carry the chunk's offset)."""
    for off, recs in iter_blocks(path, **kw):
        for r in recs:
            yield off, r


def read_streamed(path: str | Path) -> list[dict[str, Any]]:
    """The conformance suite's streamed-read form: stringified records, MessageIndex left out."""
    return [stringify_record(r) for _, r in iter_records(path, validate_crcs=True)
            if type(r) is not MessageIndex]


def read_indexed(path: str | Path) -> dict[str, list[dict[str, Any]]]:
    """The conformance suite's indexed-read form, through mcap's SeekingReader (summary + index)."""
    path = Path(path)
    size = _check_magic(path)
    try:
        with open(path, "rb") as f:
            reader = SeekingReader(f, validate_crcs=True)
            summary = reader.get_summary()
            messages = [stringify_record(m) for _, _, m in reader.iter_messages(log_time_order=True)]
    except (McapError, struct.error, ValueError) as exc:
        # mcap 1.6.0 on a truncated file: RecordLengthLimitExceeded (the "footer" is garbage)
        raise CorruptMcapError(f"{path}: the summary/index of this {size}-byte file cannot be read "
                               f"({type(exc).__name__}: {_one_line(exc)}); read it in file order instead "
                               f"(recover = true keeps the undamaged prefix)") from None
    if summary is None:
        return {"schemas": [], "channels": [], "messages": messages, "statistics": []}
    return {
        "schemas": [stringify_record(summary.schemas[k]) for k in sorted(summary.schemas)],
        "channels": [stringify_record(summary.channels[k]) for k in sorted(summary.channels)],
        "messages": messages,
        "statistics": [] if summary.statistics is None else [stringify_record(summary.statistics)],
    }


def summary_message_count(path: str | Path) -> int | None:
    """Total message count from the file's Statistics record, or None when unreadable."""
    try:
        with open(path, "rb") as f:
            s = SeekingReader(f).get_summary()
    except Exception:  # noqa: BLE001 - a damaged summary just means "unknown"
        return None
    if s is None or s.statistics is None:
        return None
    return int(s.statistics.message_count)


# --- decoding -----------------------------------------------------------------------------------

class JsonDecoderFactory(DecoderFactory):
    """Decodes ``json`` message encoding (any schema encoding: jsonschema or none) to dicts."""

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Callable[[bytes], Any] | None:
        if message_encoding != "json":
            return None
        return json.loads


def decoder_factories() -> list[DecoderFactory]:
    """Fresh factories per file: mcap_ros2/mcap_protobuf cache decoders by schema id."""
    from mcap_protobuf.decoder import DecoderFactory as ProtobufFactory
    from mcap_ros2.decoder import DecoderFactory as Ros2Factory

    return [JsonDecoderFactory(), Ros2Factory(), ProtobufFactory()]


_PART = re.compile(r"([^.\[\]]+)|\[(\d+)\]")


def make_getter(path: str, sample: Any) -> Callable[[Any], Any]:
    """A fast accessor for a dotted field path (``magnetic_field.x``, ``ranges[3]``), chosen for
    the decoded type of ``sample`` (dicts from JSON, attribute objects from CDR/protobuf)."""
    parts: list[str | int] = []
    for name, idx in _PART.findall(path):
        parts.append(int(idx) if idx else name)
    if isinstance(sample, dict):
        if len(parts) == 1:
            return operator.itemgetter(parts[0])

        def get_item(m: Any, parts: list[str | int] = parts) -> Any:
            for p in parts:
                m = m[p]
            return m
        return get_item
    if all(isinstance(p, str) for p in parts):
        return operator.attrgetter(".".join(parts))  # type: ignore[arg-type]

    def get_mixed(m: Any, parts: list[str | int] = parts) -> Any:
        for p in parts:
            m = m[p] if isinstance(p, int) else getattr(m, p)
        return m
    return get_mixed


def _field_names(msg: Any) -> list[str]:
    if isinstance(msg, dict):
        return sorted(msg)
    slots = getattr(msg, "__slots__", None)
    if slots:
        return list(slots)
    desc = getattr(msg, "DESCRIPTOR", None)
    if desc is not None:
        return [f.name for f in desc.fields]
    return sorted(k for k in vars(msg)) if hasattr(msg, "__dict__") else []


# --- collecting the topics a mapping needs ------------------------------------------------------

@dataclass
class TopicData:
    """The messages of one topic: log times (ns, int64), byte offsets, and one list per field."""

    topic: str
    t_ns: np.ndarray
    offsets: np.ndarray
    files: list[str]          # file of each message run: files[file_idx[k]]
    file_idx: np.ndarray
    values: dict[str, list[Any]]
    schema: str
    encoding: str


def collect_topics(source: McapSource, wanted: dict[str, list[str]], *, recover: bool = False,
                   check_time: bool = True) -> tuple[dict[str, TopicData], dict[str, int], list[Damage]]:
    """Read the fields ``wanted[topic]`` of every message of the wanted topics.

    Returns (data by topic, message count of every topic in the log, damages).  Topics missing
    from the log are simply absent from the result (the mapping names the field that needs them).
    Decoding uses one decoder per channel, built once; other topics are counted, not decoded.
    """
    acc: dict[str, dict[str, Any]] = {
        t: {"t": [], "off": [], "fi": [], "vals": {f: [] for f in fs}, "schema": "", "enc": ""}
        for t, fs in wanted.items()
    }
    counts: dict[str, int] = {}
    damages: list[Damage] = []
    files: list[str] = [str(p) for p in source.files]
    for fi, path in enumerate(source.files):
        n_damage = len(damages)
        kept = _collect_file(path, fi, wanted, acc, counts, damages, recover)
        if len(damages) > n_damage:
            dmg = damages[-1]
            total = summary_message_count(path)
            if total is None and source.kind == "ros2bag" and len(source.files) == 1 and source.bag_message_counts:
                total = sum(source.bag_message_counts.values())
            if total is not None:
                dmg.messages_lost = max(0, total - kept)
    out: dict[str, TopicData] = {}
    for t, a in acc.items():
        if not a["t"]:
            continue
        td = TopicData(t, np.asarray(a["t"], dtype=np.int64), np.asarray(a["off"], dtype=np.int64), files,
                       np.asarray(a["fi"], dtype=np.int32), a["vals"], a["schema"], a["enc"])
        if check_time:
            _check_monotone(td)
        out[t] = td
    return out, counts, damages


def _collect_file(path: Path, fi: int, wanted: dict[str, list[str]], acc: dict[str, dict[str, Any]],
                  counts: dict[str, int], damages: list[Damage], recover: bool) -> int:
    factories = decoder_factories()
    schemas: dict[int, Schema] = {}
    # channel id -> (topic, decoder, getters|None, t list, off list, fi list, value lists, schema, enc)
    plan: dict[int, list[Any]] = {}
    skip: dict[int, str] = {}
    local_counts: dict[int, int] = {}
    kept = 0
    for off, recs in iter_blocks(path, recover=recover, damages=damages):
        for rec in recs:
            typ = type(rec)
            if typ is Message:
                kept += 1
                cid = rec.channel_id
                p = plan.get(cid)
                if p is None:
                    local_counts[cid] = local_counts.get(cid, 0) + 1
                    if cid not in skip:
                        raise CorruptMcapError(f"{path}: message at byte offset {off} (log time {rec.log_time} ns) "
                                               f"refers to channel id {cid}, which has no Channel record")
                    continue
                p[9] += 1
                try:
                    msg = p[1](rec.data)
                except Exception as exc:  # noqa: BLE001 - any decoder failure is one user error
                    raise UndecodableMessageError(
                        f"{path}: topic '{p[0]}': message at log time {rec.log_time} ns (byte offset {off}) "
                        f"cannot be decoded as {p[7] or 'schemaless'} ({p[8]}): "
                        f"{type(exc).__name__}: {_one_line(exc)}") from None
                getters = p[2]
                if getters is None:
                    getters = p[2] = _getters_for(path, p, msg, rec, off)
                try:
                    for g, lst in getters:
                        lst.append(g(msg))
                except (KeyError, AttributeError, IndexError, TypeError):
                    _raise_missing(path, p, msg, rec, off)
                p[3].append(rec.log_time)
                p[4].append(off)
                p[5].append(fi)
            elif typ is Schema:
                schemas[rec.id] = rec
            elif typ is Channel:
                if rec.id in plan or rec.id in skip:
                    continue
                if rec.topic not in wanted:
                    skip[rec.id] = rec.topic
                    continue
                schema = schemas.get(rec.schema_id) if rec.schema_id else None
                if rec.schema_id and schema is None:
                    raise CorruptMcapError(f"{path}: topic '{rec.topic}': channel at byte offset {off} refers to "
                                           f"schema id {rec.schema_id}, which has no Schema record")
                dec = None
                try:
                    for fac in factories:
                        dec = fac.decoder_for(rec.message_encoding, schema)
                        if dec is not None:
                            break
                except Exception as exc:  # noqa: BLE001 - a schema the decoder cannot parse
                    raise UndecodableMessageError(
                        f"{path}: topic '{rec.topic}': schema '{schema.name if schema else ''}' "
                        f"({schema.encoding if schema else 'none'}) at byte offset {off} cannot be parsed: "
                        f"{type(exc).__name__}: {_one_line(exc)}") from None
                if dec is None:
                    raise UndecodableMessageError(
                        f"{path}: topic '{rec.topic}': no decoder for message encoding "
                        f"'{rec.message_encoding}' with schema encoding "
                        f"'{schema.encoding if schema else ''}' (channel at byte offset {off}); supported: "
                        f"json, cdr (ros2msg), protobuf")
                a = acc[rec.topic]
                a["schema"] = schema.name if schema else ""
                a["enc"] = rec.message_encoding
                plan[rec.id] = [rec.topic, dec, None, a["t"], a["off"], a["fi"], a["vals"],
                                a["schema"], rec.message_encoding, 0]
    for cid, n in local_counts.items():
        t = skip.get(cid, str(cid))
        counts[t] = counts.get(t, 0) + n
    for p in plan.values():
        counts[p[0]] = counts.get(p[0], 0) + p[9]
    return kept


def _getters_for(path: Path, p: list[Any], msg: Any, rec: Message, off: int) -> list[tuple[Callable, list]]:
    out = []
    for fname, lst in p[6].items():
        g = make_getter(fname, msg)
        try:
            g(msg)
        except (KeyError, AttributeError, IndexError, TypeError):
            _raise_missing(path, p, msg, rec, off, fname)
        out.append((g, lst))
    return out


def _raise_missing(path: Path, p: list[Any], msg: Any, rec: Message, off: int, fname: str | None = None) -> None:
    if fname is None:
        for f in p[6]:
            try:
                make_getter(f, msg)(msg)
            except (KeyError, AttributeError, IndexError, TypeError):
                fname = f
                break
    raise MissingFieldError(f"{path}: topic '{p[0]}': field '{fname}' not found in the "
                            f"{p[7] or 'schemaless'} message at log time {rec.log_time} ns (byte offset {off}); "
                            f"its fields are {_field_names(msg)}")


def _check_monotone(td: TopicData) -> None:
    t = td.t_ns
    if t.size < 2:
        return
    # per file unless files continue each other (a split bag); a new file may restart its clock
    same_file = td.file_idx[1:] == td.file_idx[:-1]
    bad = np.flatnonzero((t[1:] < t[:-1]) & same_file)
    if bad.size:
        k = int(bad[0]) + 1
        raise TimeBackwardsError(f"{td.files[td.file_idx[k]]}: topic '{td.topic}': log time goes backwards at "
                                 f"byte offset {int(td.offsets[k])}: {int(t[k])} ns after {int(t[k - 1])} ns")


def iter_decoded(path: str | Path, topics: Iterable[str] | None = None,
                 recover: bool = False) -> Iterator[tuple[str, Message, Any]]:
    """``(topic, message, decoded)`` for every message in file order (a convenience for tools/tests)."""
    factories = decoder_factories()
    schemas: dict[int, Schema] = {}
    decs: dict[int, tuple[str, Callable[[bytes], Any]]] = {}
    want = None if topics is None else set(topics)
    for _off, rec in iter_records(path, recover=recover):
        if type(rec) is Schema:
            schemas[rec.id] = rec
        elif type(rec) is Channel and rec.id not in decs:
            schema = schemas.get(rec.schema_id)
            for fac in factories:
                d = fac.decoder_for(rec.message_encoding, schema)
                if d is not None:
                    decs[rec.id] = (rec.topic, d)
                    break
        elif type(rec) is Message and rec.channel_id in decs:
            topic, d = decs[rec.channel_id]
            if want is None or topic in want:
                yield topic, rec, d(rec.data)

