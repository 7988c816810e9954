"""The MCAP reader layer: every MCAP byte statemerge reads goes through here.

Record framing, damage and recovery live in :mod:`statemerge.datasets.mcap_records` (bounded
reads; recover mode keeps every intact chunk) and the error family in
:mod:`statemerge.datasets.mcap_errors`; this module re-exports both.  Decoding uses mcap's decoder
factories (ROS 2 CDR via ``mcap_ros2.decoder.DecoderFactory``, protobuf via
``mcap_protobuf.decoder.DecoderFactory``, and :class:`JsonDecoderFactory` for ``json`` channels),
and every failure becomes one :class:`McapInputError` line naming the file, the topic and the
message's position: ``byte offset N`` for a top-level record, ``message i of n in the chunk at byte
offset N`` for a message inside a (compressed) chunk.  Log times are quoted in seconds and ns.

Inputs (:func:`resolve_source`): one ``.mcap`` file, a folder of ``.mcap`` files (read in name
order), or a ROS 2 bag folder (``metadata.yaml`` + the ``.mcap`` files it lists).  Special files
(devices, FIFOs, sockets) are refused with a one-line error, never opened blocking.

A folder's files are one timeline unless the mapping says ``episode = { per_file = true }``: a file
whose messages on a topic start before the previous file's end on that topic (two runs whose
clocks overlap, or a clock that restarts) is an :class:`OverlappingFilesError` naming both files,
never a silently interleaved trace.
"""

from __future__ import annotations

import contextlib
import io
import json
import operator
import re
import stat
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from struct import error as struct_error
from typing import Any

import numpy as np
from mcap.decoder import DecoderFactory
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, McapRecord, Message, MessageIndex, Schema
from mcap.serialization import stringify_record

from statemerge.datasets.mcap_errors import (
    BadLogTimeError,
    BadReadingError,
    BadSourceError,
    CorruptMcapError,
    EmptyMcapError,
    McapInputError,
    MissingFieldError,
    MissingTopicError,
    NotMcapError,
    OverlappingFilesError,
    TimeBackwardsError,
    TooManyStepsError,
    TruncatedMcapError,
    UndecodableMessageError,
    UnknownActionError,
    exc_text,
    fmt_ns,
    name,
    one_line,
    shorten,
)
from statemerge.datasets.mcap_records import MAGIC, Block, Damage, iter_blocks, open_log, read_summary

__all__ = [
    "McapInputError", "EmptyMcapError", "NotMcapError", "TruncatedMcapError", "CorruptMcapError",
    "BadSourceError", "MissingTopicError", "UndecodableMessageError", "MissingFieldError",
    "TimeBackwardsError", "OverlappingFilesError", "BadLogTimeError", "BadReadingError", "UnknownActionError",
    "TooManyStepsError", "MAGIC",
    "McapSource", "Damage", "Block", "TopicData", "JsonDecoderFactory",
    "resolve_source", "iter_blocks", "iter_records", "read_streamed", "read_indexed",
    "collect_topics", "make_getter", "decoder_factories", "decoder_for", "iter_decoded", "summary_message_count",
    "field_names",
]

I64_MAX = 2**63 - 1


# --- inputs -------------------------------------------------------------------------------------

@dataclass(frozen=True)
class McapSource:
    """What a log path resolved to: ``kind`` is "file", "folder" or "ros2bag"."""

    root: Path
    kind: str
    files: tuple[Path, ...]
    bag_message_counts: dict[str, int] = field(default_factory=dict, compare=False)  # ROS 2 bag only


def _special(p: Path) -> str | None:
    """What ``p`` is when it is neither a regular file nor a folder (None otherwise)."""
    try:
        mode = p.stat().st_mode
    except OSError:
        return None
    for test, what in ((stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return what
    return None


def resolve_source(path: str | Path) -> McapSource:
    """Resolve an .mcap file, a folder of .mcap files or a ROS 2 bag folder (metadata.yaml)."""
    p = Path(path)
    if not p.exists():
        raise BadSourceError(f"{p}: no such file or folder")
    what = _special(p)
    if what is not None:
        raise BadSourceError(f"{p}: is {what}, not a regular file; a log must be an .mcap file, a folder of "
                             f".mcap files or a ROS 2 bag folder")
    if p.is_file():
        if p.name == "metadata.yaml":
            return resolve_source(p.parent)
        return McapSource(p, "file", (p,))
    meta = p / "metadata.yaml"
    if meta.is_file():
        return _resolve_bag(p, meta)
    try:
        files = tuple(sorted(q for q in p.iterdir() if q.suffix == ".mcap" and q.is_file()))
    except OSError as exc:
        raise BadSourceError(f"{p}: cannot list the folder ({exc.strerror or type(exc).__name__})") from None
    if not files:
        raise BadSourceError(f"{p}: folder holds no .mcap files and no ROS 2 metadata.yaml")
    return McapSource(p, "folder", files)


def _resolve_bag(folder: Path, meta: Path) -> McapSource:
    import yaml

    try:
        if meta.stat().st_size > 16 * 2**20:
            raise ValueError(f"{meta.stat().st_size} bytes, too large for bag metadata")
        doc = yaml.safe_load(meta.read_text())
        info = doc["rosbag2_bagfile_information"]
        if not isinstance(info, dict):
            raise TypeError("rosbag2_bagfile_information is not a mapping")
    except Exception as exc:  # noqa: BLE001 - any YAML/shape problem is the same user error
        raise BadSourceError(f"{meta}: not a ROS 2 bag metadata file ({exc_text(exc)})") from None
    storage = info.get("storage_identifier", "")
    if storage != "mcap":
        raise BadSourceError(f"{meta}: ROS 2 bag storage is {shorten(storage)}, only 'mcap' is supported")
    if info.get("compression_mode"):
        raise BadSourceError(f"{meta}: compressed ROS 2 bags (compression_mode "
                             f"{shorten(info['compression_mode'])}) are not supported; decompress with "
                             f"ros2 bag convert")
    rel = info.get("relative_file_paths") or [f.get("path") for f in info.get("files", []) or []
                                               if isinstance(f, dict)]
    if not isinstance(rel, list):
        raise BadSourceError(f"{meta}: relative_file_paths must be a list of file names, got {shorten(rel)}")
    files = []
    for r in rel:
        if not isinstance(r, str) or not r:
            raise BadSourceError(f"{meta}: relative_file_paths holds {shorten(r)}, not a file name")
        f = folder / r
        what = _special(f)
        if what is not None:
            raise BadSourceError(f"{meta}: lists {shorten(r)}, which is {what}, not a regular file")
        if not f.is_file():
            raise BadSourceError(f"{meta}: lists {shorten(r)} but {f} does not exist")
        files.append(f)
    counts: dict[str, int] = {}
    for t in info.get("topics_with_message_count", []) or []:
        try:
            counts[t["topic_metadata"]["name"]] = int(t["message_count"])
        except (KeyError, TypeError, ValueError):
            continue
    return McapSource(folder, "ros2bag", tuple(files), counts)


# --- records ------------------------------------------------------------------------------------

def iter_records(path: str | Path, **kw: Any) -> Iterator[tuple[int, McapRecord]]:
    """Every record in file order as ``(byte_offset, record)``, going into chunks (the Chunk
    record itself is not yielded; its inner records carry the chunk's offset)."""
    for blk in iter_blocks(path, **kw):
        for r in blk.records:
            yield blk.offset, r


def read_streamed(path: str | Path) -> list[dict[str, Any]]:
    """The conformance suite's streamed-read form: stringified records, MessageIndex left out."""
    return [stringify_record(r) for _, r in iter_records(path, validate_crcs=True)
            if type(r) is not MessageIndex]


def read_indexed(path: str | Path) -> dict[str, list[dict[str, Any]]]:
    """The conformance suite's indexed-read form, through mcap's SeekingReader (summary + index)."""
    path = Path(path)
    f, size = open_log(path)
    try:
        with f:
            f.seek(0)
            reader = SeekingReader(f, validate_crcs=True)
            summary = reader.get_summary()
            messages = [stringify_record(m) for _, _, m in reader.iter_messages(log_time_order=True)]
    except (McapError, struct_error, ValueError) as exc:
        # mcap 1.6.0 on a truncated file: RecordLengthLimitExceeded (the "footer" is garbage)
        raise CorruptMcapError(f"{path}: the summary/index of this {size}-byte file cannot be read "
                               f"({exc_text(exc)}); read it in file order instead "
                               f"(recover = true keeps every intact record)") from None
    if summary is None:
        return {"schemas": [], "channels": [], "messages": messages, "statistics": []}
    return {
        "schemas": [stringify_record(summary.schemas[k]) for k in sorted(summary.schemas)],
        "channels": [stringify_record(summary.channels[k]) for k in sorted(summary.channels)],
        "messages": messages,
        "statistics": [] if summary.statistics is None else [stringify_record(summary.statistics)],
    }


def summary_message_count(path: str | Path) -> int | None:
    """Total message count from the file's intact Statistics record, or None."""
    try:
        f, size = open_log(Path(path))
    except McapInputError:
        return None
    with f:
        s = read_summary(f, size)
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


def decoder_for(factories: list[DecoderFactory], message_encoding: str,
                schema: Schema | None) -> Callable[[bytes], Any] | None:
    """The first factory's decoder for a channel, or None.  A schema the factory cannot parse raises
    ``ValueError`` whose text includes what the parser printed: the vendored ROS 2 message parser
    prints its own ``Error processing ...`` line to stderr before raising, which is captured here so
    that the user sees one line (ours), not two."""
    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            for fac in factories:
                dec = fac.decoder_for(message_encoding, schema)
                if dec is not None:
                    return dec
    except Exception as exc:  # noqa: BLE001 - any parser failure is one bad-schema error
        said = one_line(captured.getvalue(), 120)
        raise ValueError(exc_text(exc) + (f" (the parser said: {said})" if said else "")) from None
    return None


_PART = re.compile(r"([^.\[\]]+)|\[(\d+)\]")


def make_getter(path: str, sample: Any) -> Callable[[Any], Any]:
    """A fast accessor for a dotted field path (``magnetic_field.x``, ``ranges[3]``), chosen for
    the decoded type of ``sample`` (dicts from JSON, attribute objects from CDR/protobuf)."""
    parts: list[str | int] = []
    for key, idx in _PART.findall(path):
        parts.append(int(idx) if idx else key)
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


def field_names(msg: Any) -> list[str]:
    """The field names of a decoded message (dict keys, ROS 2 slots, protobuf fields)."""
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
    """The messages of one topic, in file order.

    t_ns:       log times, ns (int64)
    offsets:    byte offset of each message's record (of its chunk, for a message inside a chunk)
    in_chunk:   1-based position of the message among its chunk's messages, 0 for a top-level record
    chunk_msgs: (file index, chunk offset) -> number of messages in that chunk
    files:      the source's files; ``file_idx[k]`` indexes it
    values:     one list per wanted field, in message order
    """

    topic: str
    t_ns: np.ndarray
    offsets: np.ndarray
    files: list[str]
    file_idx: np.ndarray
    values: dict[str, list[Any]]
    schema: str
    encoding: str
    in_chunk: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int32))
    chunk_msgs: dict[tuple[int, int], int] = field(default_factory=dict)

    def position(self, k: int) -> str:
        """Where message ``k`` is: ``byte offset N`` or ``message i of n in the chunk at byte offset N``."""
        off = int(self.offsets[k])
        j = int(self.in_chunk[k]) if self.in_chunk.size else 0
        if j == 0:
            return f"byte offset {off}"
        n = self.chunk_msgs.get((int(self.file_idx[k]), off))
        return f"message {j}{f' of {n}' if n else ''} in the chunk at byte offset {off}"

    def where(self, k: int) -> str:
        """``FILE: topic 'T': message at log time ... (POSITION)`` for error messages."""
        return (f"{self.files[self.file_idx[k]]}: topic {name(self.topic)}: message at log time "
                f"{fmt_ns(int(self.t_ns[k]))} ({self.position(k)})")


def collect_topics(source: McapSource, wanted: dict[str, list[str]], *, recover: bool = False,
                   check_time: bool = True, per_file: bool = False
                   ) -> tuple[dict[str, TopicData], dict[str, int], list[Damage]]:
    """Read the fields ``wanted[topic]`` of every message of the wanted topics.

    Returns (data by topic, message count of every topic in the log, damages).  Topics missing
    from the log are simply absent from the result (the mapping names the field that needs them).
    Decoding uses one decoder per channel, built once; other topics are counted, not decoded.
    ``check_time``: log times must not decrease on a topic, within a file, and across the files
    of a folder unless ``per_file`` (each file its own timeline).
    """
    acc: dict[str, dict[str, Any]] = {
        t: {"t": [], "off": [], "j": [], "fi": [], "vals": {f: [] for f in fs}, "schema": "", "enc": ""}
        for t, fs in wanted.items()
    }
    counts: dict[str, int] = {}
    damages: list[Damage] = []
    files: list[str] = [str(p) for p in source.files]
    chunk_msgs: dict[tuple[int, int], int] = {}
    for fi, path in enumerate(source.files):
        n_damage = len(damages)
        kept = _collect_file(path, fi, wanted, acc, counts, damages, recover, chunk_msgs)
        mine = damages[n_damage:]
        unknown = [d for d in mine if d.messages_lost is None]
        if len(unknown) == 1 and source.kind == "ros2bag" and len(source.files) == 1 and source.bag_message_counts:
            known = sum(d.messages_lost or 0 for d in mine)
            unknown[0].messages_lost = max(0, sum(source.bag_message_counts.values()) - kept - known)
    out: dict[str, TopicData] = {}
    for t, a in acc.items():
        if not a["t"]:
            continue
        td = TopicData(t, _times(a["t"], t, files, a), np.asarray(a["off"], dtype=np.int64), files,
                       np.asarray(a["fi"], dtype=np.int32), a["vals"], a["schema"], a["enc"],
                       np.asarray(a["j"], dtype=np.int32), chunk_msgs)
        if check_time:
            _check_monotone(td, across_files=not per_file)
        out[t] = td
    return out, counts, damages


def _times(ts: list[int], topic: str, files: list[str], a: dict[str, Any]) -> np.ndarray:
    try:
        return np.asarray(ts, dtype=np.int64)
    except OverflowError:
        k = next(i for i, t in enumerate(ts) if t > I64_MAX)
        td = TopicData(topic, np.zeros(len(ts), dtype=np.int64), np.asarray(a["off"], dtype=np.int64), files,
                       np.asarray(a["fi"], dtype=np.int32), {}, "", "", np.asarray(a["j"], dtype=np.int32))
        raise BadLogTimeError(f"{td.files[td.file_idx[k]]}: topic {name(topic)}: the message at {td.position(k)} "
                              f"has log time {ts[k]} ns, beyond the trace's int64 nanoseconds (2**63 ns is in the "
                              f"year 2262): a damaged or wrong clock") from None


def _collect_file(path: Path, fi: int, wanted: dict[str, list[str]], acc: dict[str, dict[str, Any]],
                  counts: dict[str, int], damages: list[Damage], recover: bool,
                  chunk_msgs: dict[tuple[int, int], int]) -> int:
    factories = decoder_factories()
    schemas: dict[int, Schema] = {}
    # channel id -> [topic, decoder, getters|None, t, off, j, fi, value lists, schema, enc, count]
    plan: dict[int, list[Any]] = {}
    skip: dict[int, str] = {}
    orphans: dict[int, int] = {}
    first_orphan: int | None = None
    kept = 0
    n_damage = len(damages)
    for blk in iter_blocks(path, recover=recover, damages=damages):
        off = blk.offset
        j = 0
        records: list[Any] = blk.records  # dispatched on type(rec) below: one cast per block, not per record
        for rec in records:
            typ = type(rec)
            if typ is Message:
                kept += 1
                j += blk.chunk
                cid = rec.channel_id
                p = plan.get(cid)
                if p is None:
                    if cid in skip:
                        counts[skip[cid]] = counts.get(skip[cid], 0) + 1
                        continue
                    if not recover:
                        raise CorruptMcapError(f"{path}: the message at {_pos(blk, j)} (log time "
                                               f"{fmt_ns(rec.log_time)}) refers to channel id {cid}, which has no "
                                               f"Channel record")
                    orphans[cid] = orphans.get(cid, 0) + 1
                    first_orphan = off if first_orphan is None else first_orphan
                    continue
                p[10] += 1
                try:
                    msg = p[1](rec.data)
                except Exception as exc:  # noqa: BLE001 - any decoder failure is one user error
                    raise UndecodableMessageError(
                        f"{path}: topic {name(p[0])}: message at log time {fmt_ns(rec.log_time)} "
                        f"({_pos(blk, j)}) cannot be decoded as {name(p[8]) if p[8] else 'schemaless'} "
                        f"({name(p[9])}): {exc_text(exc)}") from None
                getters = p[2]
                if getters is None:
                    getters = p[2] = _getters_for(path, p, msg, rec, blk, j)
                try:
                    for g, lst in getters:
                        lst.append(g(msg))
                except (KeyError, AttributeError, IndexError, TypeError):
                    _raise_missing(path, p, msg, rec, blk, j)
                p[3].append(rec.log_time)
                p[4].append(off)
                p[5].append(j)
                p[6].append(fi)
            elif typ is Schema:
                schemas.setdefault(rec.id, rec)
            elif typ is Channel:
                if rec.id in plan or rec.id in skip:
                    continue
                if rec.topic not in wanted:
                    skip[rec.id] = rec.topic
                    continue
                _plan_channel(path, rec, off, schemas, factories, acc, plan)
        if blk.chunk and j:
            chunk_msgs[(fi, off)] = j
    for pl in plan.values():
        counts[pl[0]] = counts.get(pl[0], 0) + pl[10]
    if orphans:
        n = sum(orphans.values())
        ids = ", ".join(str(c) for c in sorted(orphans)[:8]) + (", ..." if len(orphans) > 8 else "")
        how = ("their Channel record was in a damaged part of the file" if len(damages) > n_damage
               else "the file holds no Channel record for them")
        damages.append(Damage(str(path), int(first_orphan or 0), "corrupt",
                              f"{n} messages on channel id {ids} were skipped: {how}", 0, messages_lost=n))
    return kept


def _pos(blk: Block, j: int) -> str:
    """Where message ``j`` (1-based) of a block is, for an error message."""
    if not blk.chunk:
        return f"byte offset {blk.offset}"
    n = sum(type(r) is Message for r in blk.records)
    return f"message {j} of {n} in the chunk at byte offset {blk.offset}"


def _plan_channel(path: Path, rec: Channel, off: int, schemas: dict[int, Schema], factories: list[DecoderFactory],
                  acc: dict[str, dict[str, Any]], plan: dict[int, list[Any]]) -> None:
    schema = schemas.get(rec.schema_id) if rec.schema_id else None
    if rec.schema_id and schema is None:
        raise CorruptMcapError(f"{path}: topic {name(rec.topic)}: the channel at byte offset {off} refers to "
                               f"schema id {rec.schema_id}, which has no Schema record")
    sname = name(schema.name) if schema else "''"
    senc = name(schema.encoding) if schema else "none"
    try:
        dec = decoder_for(factories, rec.message_encoding, schema)
    except ValueError as exc:
        raise UndecodableMessageError(f"{path}: topic {name(rec.topic)}: schema {sname} ({senc}) at byte offset "
                                      f"{off} cannot be parsed: {exc}") from None
    if dec is None:
        raise UndecodableMessageError(
            f"{path}: topic {name(rec.topic)}: no decoder for message encoding {name(rec.message_encoding)} "
            f"with schema encoding {senc} (channel at byte offset {off}); supported: json, cdr (ros2msg), protobuf")
    a = acc[rec.topic]
    a["schema"] = schema.name if schema else ""
    a["enc"] = rec.message_encoding
    plan[rec.id] = [rec.topic, dec, None, a["t"], a["off"], a["j"], a["fi"], a["vals"], a["schema"],
                    rec.message_encoding, 0]


def _getters_for(path: Path, p: list[Any], msg: Any, rec: Message, blk: Block,
                 j: int) -> list[tuple[Callable[[Any], Any], list[Any]]]:
    out = []
    for fname, lst in p[7].items():
        g = make_getter(fname, msg)
        try:
            g(msg)
        except (KeyError, AttributeError, IndexError, TypeError):
            _raise_missing(path, p, msg, rec, blk, j, fname)
        out.append((g, lst))
    return out


def _raise_missing(path: Path, p: list[Any], msg: Any, rec: Message, blk: Block, j: int,
                   fname: str | None = None) -> None:
    if fname is None:
        for f in p[7]:
            try:
                make_getter(f, msg)(msg)
            except (KeyError, AttributeError, IndexError, TypeError):
                fname = f
                break
    fields = field_names(msg)
    shown = ", ".join(repr(f) if len(f) <= 40 else shorten(f, 40) for f in fields[:20])
    more = f", ... ({len(fields)} fields)" if len(fields) > 20 else ""
    raise MissingFieldError(f"{path}: topic {name(p[0])}: field '{fname}' not found in the "
                            f"{name(p[8]) if p[8] else 'schemaless'} message at log time {fmt_ns(rec.log_time)} "
                            f"({_pos(blk, j)}); its fields are [{shown}{more}]")


def _check_monotone(td: TopicData, across_files: bool) -> None:
    t = td.t_ns
    if t.size < 2:
        return
    back = t[1:] < t[:-1]
    same_file = td.file_idx[1:] == td.file_idx[:-1]
    bad = np.flatnonzero(back & same_file)
    if bad.size:
        k = int(bad[0]) + 1
        raise TimeBackwardsError(f"{td.files[td.file_idx[k]]}: topic {name(td.topic)}: log time goes backwards at "
                                 f"{td.position(k)}: {fmt_ns(int(t[k]))} after {fmt_ns(int(t[k - 1]))} "
                                 f"(at {td.position(k - 1)})")
    if across_files:
        bad = np.flatnonzero(back & ~same_file)
        if bad.size:
            k = int(bad[0]) + 1
            a, b = td.files[td.file_idx[k - 1]], td.files[td.file_idx[k]]
            raise OverlappingFilesError(
                f"{b}: topic {name(td.topic)} starts at {fmt_ns(int(t[k]))}, before the previous file {a} ends "
                f"it at {fmt_ns(int(t[k - 1]))}: the two files overlap in time or the clock restarts, so they "
                f"cannot be one timeline; set episode = {{ per_file = true }} in the mapping to read each file "
                f"as its own run")


def iter_decoded(path: str | Path, topics: Iterable[str] | None = None,
                 recover: bool = False) -> Iterator[tuple[str, Message, Any]]:
    """``(topic, message, decoded)`` for every message in file order (a convenience for tools/tests)."""
    factories = decoder_factories()
    schemas: dict[int, Schema] = {}
    decs: dict[int, tuple[str, Callable[[bytes], Any]]] = {}
    want = None if topics is None else set(topics)
    for _off, record in iter_records(path, recover=recover):
        rec: Any = record
        if type(rec) is Schema:
            schemas[rec.id] = rec
        elif type(rec) is Channel and rec.id not in decs:
            d = decoder_for(factories, rec.message_encoding, schemas.get(rec.schema_id))
            if d is not None:
                decs[rec.id] = (rec.topic, d)
        elif type(rec) is Message and rec.channel_id in decs:
            topic, d = decs[rec.channel_id]
            if want is None or topic in want:
                yield topic, rec, d(rec.data)
