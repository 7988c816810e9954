"""Fuzzed ingest: damaged, hostile and wrong MCAP logs through the reader layer and the ingest.

``python -m bench.reliability.fuzz_ingest`` runs at least 10,000 cases and writes
``bench/reliability/out/fuzz_ingest.json``; ``tests/test_fuzz_ingest.py`` runs a few hundred of the
same cases in CI (``run_cases(..., per_kind=...)`` in-process).

The cases start from small valid logs (:func:`bases`: zstd, lz4 and uncompressed chunks, a file
without chunks, one without CRCs, a ROS 2 CDR robot log, a protobuf log), each with its mapping,
and are generated deterministically from ``(kind, index)``:

``random_bytes``       random bytes, bare or after the MCAP magic (and a Header record)
``truncate_boundary``  a valid file cut at every record boundary (top-level and inside chunks)
``truncate_inside``    cut inside records (every byte offset of the smallest logs, random elsewhere)
``bitflip``            1-3 flipped bits anywhere
``splice``             1-64 bytes inserted, deleted or zeroed at one place (everything after shifts)
``huge_length``        a record, inner-record, string or size field set to a huge value
``wrong_schema``       valid MCAP with wrong schemas or encodings (CDR bytes in a JSON channel, a
                       ROS 2 schema of another type, a garbage ros2msg / protobuf schema, an unknown
                       encoding, a missing schema or channel, values of the wrong type)
``out_of_order``       valid MCAP with log times going backwards on a topic, or files of a folder
                       that overlap; and shuffled topics that stay in order per topic (must be ok)
``oversize``           a multi-MB string in an integer field, a huge label, int >= 2**63, log time
                       >= 2**63, a period grid over 2**50 ns, 10^5-deep JSON, 1e999, a 1 MB topic name

Each case is read four ways: the record stream (``iter_blocks``) strict and recover, and the whole
``ingest`` strict and recover.  The oracle:

* every exception must be an ``InputError`` (in practice an ``McapInputError``), its message one line
  of at most 1000 characters; anything else is a failure ("traceback"), and so is output on stderr;
* strict record stream on damaged bytes: the clear error, or -- when the damage left every record
  valid -- ok, and then every message outside the damaged records equals the original and no
  message of a CRC-protected chunk changed (``ok_undetectable`` counts a changed message in a record
  nothing protects);
* recover record stream, truncations: exactly the messages of the records complete before the cut,
  then a prefix of the cut chunk's messages (for an uncompressed chunk exactly its complete ones);
* recover record stream, flips, splices and huge lengths: every message of every record the damage
  did not touch, in order (``exact``), plus at most the damaged records' own messages (unchanged
  ones only from a CRC-protected chunk; ``changed_unprotected`` when one changed where no CRC
  covers it); a message of an untouched record missing is a failure;
* recover ingest on a stream that kept every message must give the intact log's trace;
* wrong / out-of-order / oversize cases expect the clear error (a named few may be ok);
* no hangs: each case runs in a worker process and is killed after ``TIMEOUT_S``;
* bounded memory: workers run with ``RLIMIT_AS`` = ``MEMORY_LIMIT_MB`` (address space, so a
  MemoryError is a failure), and their peak RSS is recorded.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import platform
import random
import resource
import select
import struct
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

OUT = Path(__file__).resolve().parent / "out" / "fuzz_ingest.json"
MAGIC = b"\x89MCAP0\r\n"
MEMORY_LIMIT_MB = 1024
TIMEOUT_S = 20.0
MAX_ERROR_CHARS = 1000
KINDS = ("random_bytes", "truncate_boundary", "truncate_inside", "bitflip", "splice", "huge_length", "wrong_schema",
         "out_of_order", "oversize")
# cases per kind for the full run (truncate_boundary enumerates every boundary; truncate_inside every
# byte offset of the two smallest logs, plus 1000 random cuts of any)
FULL = {"random_bytes": 1000, "truncate_inside": -1000, "bitflip": 3000, "splice": 1000, "huge_length": 1200,
        "wrong_schema": 600, "out_of_order": 300, "oversize": 300}


# --- the valid logs the cases start from ----------------------------------------------------------

@dataclass
class Rec:
    """A top-level record of a valid log: byte range, opcode, and its messages (indices)."""

    start: int
    end: int
    op: int
    protected: bool               # a chunk with a CRC over its records
    msgs: list[int] = field(default_factory=list)
    inner_ends: list[int] = field(default_factory=list)  # uncompressed chunk: file offset where each message ends
    inner_bounds: list[int] = field(default_factory=list)  # uncompressed chunk: file offsets of inner record starts


@dataclass
class Base:
    name: str
    data: bytes
    mapping: dict[str, Any]
    messages: list[tuple[int, int, bytes]]
    records: list[Rec]


def _discrete_log(compression: str = "zstd", chunk_size: int = 1024 * 1024, use_chunking: bool = True,
                  n: int = 24) -> bytes:
    from statemerge.datasets.mcap_writer import (
        ACTION_SCHEMA,
        EPISODE_SCHEMA,
        PERCEPT_SCHEMA,
        REWARD_SCHEMA,
        McapLogWriter,
    )

    w = McapLogWriter(compression=compression, chunk_size=chunk_size, use_chunking=use_chunking)
    w.json_channel("/episode", EPISODE_SCHEMA)
    w.json_channel("/percept", PERCEPT_SCHEMA)
    w.json_channel("/action", ACTION_SCHEMA)
    w.json_channel("/reward", REWARD_SCHEMA)
    for k in range(n):
        t = 10**9 + k * 10**8
        if k % 8 == 0:
            w.write("/episode", t, {"episode": k // 8})
        w.write("/percept", t, {"symbol": (k * 7) % 4})
        if k % 8 == 7:
            w.write("/reward", t, {"reward": 1.0})
        w.write("/action", t, {"label": None if k % 8 == 7 else ("left", "right")[k % 2]})
    return w.finish()


DISCRETE = {"action": {"topic": "/action", "field": "label", "labels": ["left", "right"]},
            "obs": {"topic": "/percept", "field": "symbol", "n": 4},
            "reward": {"topic": "/reward", "field": "reward", "optional": True},
            "episode": {"topic": "/episode"}}


def _no_crc_log() -> bytes:
    from mcap.writer import CompressionType, Writer

    buf = io.BytesIO()
    w = Writer(buf, compression=CompressionType.NONE, enable_crcs=False, chunk_size=600)
    w.start(library="fuzz")
    aid = w.register_channel("/action", "json", w.register_schema("statemerge/Action", "jsonschema", b"{}"))
    pid = w.register_channel("/percept", "json", w.register_schema("statemerge/Percept", "jsonschema", b"{}"))
    for k in range(24):
        t = 10**9 + k * 10**8
        w.add_message(pid, t, json.dumps({"symbol": k % 4}).encode(), t)
        w.add_message(aid, t, json.dumps({"label": ("left", "right")[k % 2]}).encode(), t)
    w.finish()
    return buf.getvalue()


ROBOT = {"action": {"topic": "/cmd", "twist": {"forward": [0.3, 0.0], "left": [0.0, 1.0], "right": [0.0, -1.0]}},
         "obs": {"topic": "/mag", "fields": ["magnetic_field.x", "magnetic_field.y"], "heading": "atan2",
                 "compass": 8},
         "continuous": {"ir": {"topic": "/ir", "field": "range"}}}


def _robot_log(compression: str = "zstd") -> bytes:
    from statemerge.datasets.mcap_writer import McapLogWriter

    w = McapLogWriter(compression=compression, chunk_size=1500)
    w.ros2_channel("/ir", "sensor_msgs/msg/Range")
    w.ros2_channel("/mag", "sensor_msgs/msg/MagneticField")
    w.ros2_channel("/cmd", "geometry_msgs/msg/Twist")
    cmds = [(0.3, 0.0), (0.0, 1.0), (0.0, -1.0)]
    for k in range(24):
        t = 10**9 + k * 5 * 10**7
        w.write("/ir", t, {"range": 0.2 + 0.01 * k})
        if k % 2 == 0:
            a = k / 5
            w.write("/mag", t + 1, {"magnetic_field": {"x": math.cos(a), "y": math.sin(a)}})
        if k % 3 == 2:
            lin, ang = cmds[k % 3]
            w.write("/cmd", t + 2, {"linear": {"x": lin}, "angular": {"z": ang}})
    return w.finish()


PROTO = {"action": {"topic": "/cmd", "field": "value"}, "obs": {"topic": "/bump", "field": "value", "n": 2},
         "continuous": {"sonar": {"topic": "/sonar", "field": "value"}}}


def _protobuf_log() -> bytes:
    from google.protobuf.wrappers_pb2 import DoubleValue, Int32Value, StringValue
    from mcap_protobuf.writer import Writer as PbWriter

    buf = io.BytesIO()
    w = PbWriter(buf)
    for k in range(16):
        t = 10**9 + k * 10**8
        w.write_message("/bump", Int32Value(value=k % 2), log_time=t, publish_time=t)
        w.write_message("/sonar", DoubleValue(value=0.1 * k), log_time=t, publish_time=t)
        w.write_message("/cmd", StringValue(value=["go", "turn"][k % 2]), log_time=t, publish_time=t)
    w.finish()
    return buf.getvalue()


def _records_of(data: bytes) -> tuple[list[tuple[int, int, bytes]], list[Rec]]:
    """Messages and top-level records of a valid log, read with mcap's own StreamReader (an
    independent computation, not statemerge's reader)."""
    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    f = io.BytesIO(data)
    msgs: list[tuple[int, int, bytes]] = []
    recs: list[Rec] = []
    pos = 8
    for rec in StreamReader(f, emit_chunks=True).records:
        end = f.tell()
        op = data[pos]
        r = Rec(pos, end, op, protected=False)
        if type(rec) is Chunk:
            r.protected = rec.uncompressed_crc != 0
            inner = [x for x in breakup_chunk(rec) if type(x) is Message]
            if rec.compression == "":
                (clen,) = struct.unpack_from("<I", data, pos + 9 + 28)
                base = pos + 9 + 32 + clen + 8
                p = 0
                while p < len(rec.data):
                    iop, ilen = struct.unpack_from("<BQ", rec.data, p)
                    r.inner_bounds.append(base + p)
                    if iop == 0x05:
                        r.inner_ends.append(base + p + 9 + ilen)
                    p += 9 + ilen
            for m in inner:
                r.msgs.append(len(msgs))
                msgs.append((m.channel_id, m.log_time, bytes(m.data)))
        elif type(rec) is Message:
            r.msgs.append(len(msgs))
            msgs.append((rec.channel_id, rec.log_time, bytes(rec.data)))
        recs.append(r)
        pos = end
    recs.append(Rec(pos, pos + 8, -1, False))  # the closing magic
    return msgs, recs


@cache
def bases() -> tuple[Base, ...]:
    specs: list[tuple[str, Callable[[], bytes], dict[str, Any]]] = [
        ("zstd", lambda: _discrete_log("zstd", chunk_size=700), DISCRETE),
        ("lz4", lambda: _discrete_log("lz4", chunk_size=700), DISCRETE),
        ("none", lambda: _discrete_log("none", chunk_size=700), DISCRETE),
        ("unchunked", lambda: _discrete_log(use_chunking=False, n=16), DISCRETE),
        ("no_crc", _no_crc_log, {"action": {"topic": "/action", "field": "label"},
                                 "obs": {"topic": "/percept", "field": "symbol"}}),
        ("ros2", _robot_log, ROBOT),
        ("protobuf", _protobuf_log, PROTO),
    ]
    out = []
    for name, make, mapping in specs:
        data = make()
        msgs, recs = _records_of(data)
        out.append(Base(name, data, mapping, msgs, recs))
    return tuple(out)


# --- cases ----------------------------------------------------------------------------------------

@dataclass
class Case:
    kind: str
    index: int
    data: bytes | list[bytes]                 # one file, or the files of a folder
    base: Base | None = None
    mapping: dict[str, Any] | None = None
    cut: int | None = None                    # truncations: the file's new length
    touched: list[int] = field(default_factory=list)  # offsets whose bytes changed
    expect_error: bool = False                # strict ingest must fail with the clear error
    label: str = ""


def _boundaries(b: Base) -> list[int]:
    out = set()
    for r in b.records:
        out.add(r.start)
        out.add(r.end)
        out.update(r.inner_bounds)
        out.update(r.inner_ends)
    return sorted(x for x in out if 0 < x < len(b.data))


def _every_offset() -> list[tuple[int, int]]:
    bs = bases()
    small = sorted(range(len(bs)), key=lambda k: len(bs[k].data))[:2]
    return [(bi, c) for bi in small for c in range(1, len(bs[bi].data))]


def boundary_cases() -> list[tuple[int, int]]:
    """(base index, cut) for every record boundary of every base."""
    return [(bi, c) for bi, b in enumerate(bases()) for c in _boundaries(b)]


def make_case(kind: str, i: int) -> Case:
    rng = random.Random(f"{kind}/{i}")
    bs = bases()
    if kind == "truncate_boundary":
        allc = boundary_cases()
        bi, cut = allc[i % len(allc)]
        b = bs[bi]
        return Case(kind, i, b.data[:cut], b, b.mapping, cut=cut, label=f"{b.name}@{cut}")
    if kind == "truncate_inside":
        # every byte offset of the two smallest logs first, then random offsets of any
        offsets = _every_offset()
        if i < len(offsets):
            bi, cut = offsets[i]
        else:
            bi = rng.randrange(len(bs))
            cut = rng.randrange(1, len(bs[bi].data))
        b = bs[bi]
        return Case(kind, i, b.data[:cut], b, b.mapping, cut=cut, label=f"{b.name}@{cut}")
    if kind == "bitflip":
        b = bs[i % len(bs)]
        d = bytearray(b.data)
        touched = []
        for _ in range(rng.choice((1, 1, 1, 2, 3))):
            o = rng.randrange(8, len(d))  # past the magic (a damaged magic is simply "not MCAP")
            d[o] ^= 1 << rng.randrange(8)
            touched.append(o)
        return Case(kind, i, bytes(d), b, b.mapping, touched=touched, label=f"{b.name}:{touched}")
    if kind == "splice":
        b = bs[i % len(bs)]
        o = rng.randrange(8, len(b.data))
        k = rng.choice((1, 2, 8, 9, 17, 64))
        how = rng.randrange(3)
        if how == 0:
            data = b.data[:o] + bytes(rng.getrandbits(8) for _ in range(k)) + b.data[o:]
        elif how == 1:
            data = b.data[:o] + b.data[o + k:]
        else:
            data = b.data[:o] + bytes(min(k, len(b.data) - o)) + b.data[o + k:]
        touched = list(range(o, min(o + k, len(b.data)))) if how else [o]
        return Case(kind, i, data, b, b.mapping, touched=touched,
                    label=f"{b.name}:{('insert', 'delete', 'zero')[how]} {k} at {o}")
    if kind == "huge_length":
        return _huge_length(i, rng)
    if kind == "random_bytes":
        n = rng.choice((0, 1, 7, 8, 9, 17, 64, 512, 4096))
        body = bytes(rng.getrandbits(8) for _ in range(n))
        form = rng.randrange(3)
        data = body if form == 0 else MAGIC + body if form == 1 else bs[0].data[:bs[0].records[0].end] + body
        return Case(kind, i, data, None, DISCRETE, label=f"form{form}/{n}")
    if kind == "wrong_schema":
        return _wrong_schema(i, rng)
    if kind == "out_of_order":
        return _out_of_order(i, rng)
    if kind == "oversize":
        return _oversize(i, rng)
    raise ValueError(kind)


def _huge_length(i: int, rng: random.Random) -> Case:
    bs = bases()
    b = bs[i % len(bs)]
    d = bytearray(b.data)
    huge = rng.choice((2**32 - 1, 2**32, 2**40, 2**62, 2**64 - 1, len(d) * 4, len(d) + rng.randrange(1, 64)))
    rec = rng.choice([r for r in b.records if r.op > 0])
    where = rng.randrange(4)
    if where == 0 or (where in (1, 2) and rec.op not in (0x06, 0x03, 0x04, 0x01)):
        o = rec.start + 1  # the record's own length
        struct.pack_into("<Q", d, o, huge % 2**64)
        touched = list(range(o, o + 8))
    elif where == 1 and rec.op == 0x06:
        fields = {"uncompressed_size": rec.start + 9 + 16, "compression_length": rec.start + 9 + 28}
        name, o = rng.choice(sorted(fields.items()))
        if name == "compression_length":
            struct.pack_into("<I", d, o, huge % 2**32)
            touched = list(range(o, o + 4))
        else:
            struct.pack_into("<Q", d, o, huge % 2**64)
            touched = list(range(o, o + 8))
    elif where == 2:  # a string length prefix (schema / channel / header) or a chunk's records length
        if rec.op == 0x06:
            (clen,) = struct.unpack_from("<I", d, rec.start + 9 + 28)
            o = rec.start + 9 + 32 + clen
            struct.pack_into("<Q", d, o, huge % 2**64)
            touched = list(range(o, o + 8))
        else:
            o = rec.start + 9 + (4 if rec.op == 0x01 else 2 if rec.op == 0x03 else 4)
            struct.pack_into("<I", d, o, huge % 2**32)
            touched = list(range(o, o + 4))
    else:  # an inner record's length inside an uncompressed chunk
        inner = [r for r in b.records if r.inner_bounds]
        if not inner:
            o = rec.start + 1
            struct.pack_into("<Q", d, o, huge % 2**64)
        else:
            r = rng.choice(inner)
            o = rng.choice(r.inner_bounds) + 1
            struct.pack_into("<Q", d, o, huge % 2**64)
        touched = list(range(o, o + 8))
    return Case("huge_length", i, bytes(d), b, b.mapping, touched=touched, label=f"{b.name}:{o}={huge}")


def _writer() -> tuple[Any, io.BytesIO]:
    from mcap.writer import Writer

    buf = io.BytesIO()
    w = Writer(buf)
    w.start(library="fuzz")
    return w, buf


def _wrong_schema(i: int, rng: random.Random) -> Case:
    from statemerge.datasets.mcap_writer import ROS2_DEFINITIONS

    variant = i % 10
    w, buf = _writer()
    act = w.register_channel("/action", "json", w.register_schema("A", "jsonschema", b"{}"))
    mapping: dict[str, Any] = {"action": {"topic": "/action", "field": "label"},
                               "continuous": {"x": {"topic": "/x", "field": "range"}}}
    expect = True
    ts = [10**9 + k * 10**8 for k in range(8)]
    bad_at = rng.randrange(len(ts))
    payload_cdr = b"\x00\x01\x00\x00" + bytes(rng.getrandbits(8) for _ in range(rng.randrange(0, 40)))
    if variant == 0:  # CDR bytes in a JSON channel
        ch = w.register_channel("/x", "json", 0)
        data = [b'{"range": 0.5}' if k != bad_at else payload_cdr for k in range(len(ts))]
    elif variant == 1:  # a ROS 2 schema of another type: decodes to garbage or fails (both may happen)
        twist = ROS2_DEFINITIONS["geometry_msgs/msg/Twist"].encode()
        sid = w.register_schema("sensor_msgs/msg/Range", "ros2msg", twist)
        ch = w.register_channel("/x", "cdr", sid)
        data = [payload_cdr for _ in ts]
        expect = False
    elif variant == 2:  # garbage ros2msg schema text
        text = rng.choice(["int32[ bad\n", "float64 x y z\n", "Foo/Bar baz\n", "uint8 x\n" + "\x00\xff" * 8,
                           "".join(chr(rng.randrange(32, 127)) for _ in range(60))])
        ch = w.register_channel("/x", "cdr", w.register_schema("pkg/msg/T", "ros2msg", text.encode("latin-1")))
        data = [payload_cdr for _ in ts]
    elif variant == 3:  # garbage protobuf schema
        sid = w.register_schema("pkg.T", "protobuf", bytes(rng.getrandbits(8) for _ in range(rng.randrange(1, 80))))
        ch = w.register_channel("/x", "protobuf", sid)
        data = [b"\x08\x01" for _ in ts]
    elif variant == 4:  # an encoding nobody decodes
        ch = w.register_channel("/x", rng.choice(["flatbuffer", "cbor", "", "ros1", "JSON"]), 0)
        data = [b"{}" for _ in ts]
    elif variant == 5:  # schema encoding and message encoding disagree
        ch = w.register_channel("/x", "cdr", w.register_schema("T", "jsonschema", b"{}"))
        data = [payload_cdr for _ in ts]
    elif variant == 6:  # a channel whose schema id has no Schema record
        ch = w.register_channel("/x", "cdr", 9)
        data = [payload_cdr for _ in ts]
    elif variant == 7:  # messages on a channel id nobody defined
        ch = 777
        data = [b'{"range": 0.5}' for _ in ts]
    elif variant == 8:  # values of the wrong type
        ch = w.register_channel("/x", "json", 0)
        bad = rng.choice(['"0.5"', "true", "null", "[1, 2]", '{"a": 1}', '"nan"'])
        data = [b'{"range": 0.5}' if k != bad_at else f'{{"range": {bad}}}'.encode() for k in range(len(ts))]
    else:  # an action label of the wrong type
        ch = w.register_channel("/x", "json", 0)
        data = [b'{"range": 0.5}' for _ in ts]
    for k, t in enumerate(ts):
        w.add_message(ch, t, data[k], t)
        label = "go" if not (variant == 9 and k == bad_at) else rng.choice([3, 2.5, True, ["go"], {"x": 1}])
        w.add_message(act, t, json.dumps({"label": label}).encode(), t)
    w.finish()
    return Case("wrong_schema", i, buf.getvalue(), None, mapping, expect_error=expect, label=f"variant{variant}")


def _rewrite(data: bytes, edit: Callable[[list[Any]], list[Any]]) -> bytes:
    """Re-write a log's Schema, Channel and Message records (unchunked) after ``edit``; schemas and
    channels are registered in their order, so they keep their ids."""
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader
    from mcap.writer import Writer

    seen: set[tuple[type, int]] = set()
    recs: list[Any] = []
    r: Any
    for r in StreamReader(io.BytesIO(data)).records:  # schemas and channels once (the summary repeats them)
        if type(r) is Message:
            recs.append(r)
        elif type(r) in (Schema, Channel) and (type(r), r.id) not in seen:
            seen.add((type(r), r.id))
            recs.append(r)
    recs = edit(recs)
    buf = io.BytesIO()
    w = Writer(buf, use_chunking=False)
    w.start(library="fuzz")
    for r in recs:
        if type(r) is Schema:
            assert w.register_schema(r.name, r.encoding, r.data) == r.id
        elif type(r) is Channel:
            assert w.register_channel(r.topic, r.message_encoding, r.schema_id, r.metadata) == r.id
        else:
            w.add_message(r.channel_id, r.log_time, r.data, r.publish_time, r.sequence)
    w.finish()
    return buf.getvalue()


def _out_of_order(i: int, rng: random.Random) -> Case:
    from mcap.records import Message

    variant = i % 3
    b = bases()[0]
    if variant == 0:  # two log times swapped on a mapped topic
        def swap(recs: list[Any]) -> list[Any]:
            msgs = [r for r in recs if type(r) is Message and r.channel_id == 3]  # /action
            a, c = sorted(rng.sample(range(len(msgs)), 2))
            msgs[a].log_time, msgs[c].log_time = msgs[c].log_time, msgs[a].log_time
            return recs
        return Case("out_of_order", i, _rewrite(b.data, swap), None, DISCRETE, expect_error=True, label="swap")
    if variant == 1:  # a folder of two runs whose clocks overlap
        shift = rng.randrange(0, 23) * 10**8  # the first file spans 2.3 s: every shift overlaps it
        other = _rewrite(b.data, lambda recs: [_shift(r, shift) for r in recs])
        return Case("out_of_order", i, [b.data, other], None, DISCRETE, expect_error=True, label=f"folder+{shift}")
    # messages shuffled across topics but in order on each topic: valid, must ingest as the original

    def edit(recs: list[Any]) -> list[Any]:
        head = [r for r in recs if type(r) is not Message]
        by_ch: dict[int, list[Any]] = {}
        for r in recs:
            if type(r) is Message:
                by_ch.setdefault(r.channel_id, []).append(r)
        queues = list(by_ch.values())
        out = []
        while any(queues):
            q = rng.choice([q for q in queues if q])
            out.append(q.pop(0))
        return head + out
    return Case("out_of_order", i, _rewrite(b.data, edit), b, DISCRETE, expect_error=False, label="interleaved")


def _shift(r: Any, dt: int) -> Any:
    if type(r).__name__ == "Message":
        r.log_time += dt
        r.publish_time += dt
    return r


def _oversize(i: int, rng: random.Random) -> Case:
    variant = i % 10
    w, buf = _writer()
    act = w.register_channel("/action", "json", w.register_schema("A", "jsonschema", b"{}"))
    per = w.register_channel("/percept", "json", w.register_schema("P", "jsonschema", b"{}"))
    mapping: dict[str, Any] = {"action": {"topic": "/action", "field": "label", "labels": ["go", "stop"]},
                               "obs": {"topic": "/percept", "field": "symbol"}}
    expect = True
    n = 12
    ts = [10**9 + k * 10**8 for k in range(n)]
    bad_at = rng.randrange(n)
    big = rng.choice((2**20, 2**21, 3 * 2**20))
    sym: list[bytes] = [b'{"symbol": 1}'] * n
    lab: list[bytes] = [b'{"label": "go"}'] * n
    if variant == 0:
        sym[bad_at] = b'{"symbol": "' + b"7" * big + b'"}'
    elif variant == 1:
        lab[bad_at] = b'{"label": "' + b"x" * big + b'"}'
    elif variant == 2:
        sym[bad_at] = f'{{"symbol": {2**63 + rng.randrange(2**40)}}}'.encode()
    elif variant == 3:
        ts[-1] = 2**63 + rng.randrange(2**62)
    elif variant == 4:
        ts[-1] = 2**rng.randrange(45, 63)
        mapping["control"] = {"period_ms": rng.choice([1, 10, 100])}
    elif variant == 5:
        depth = rng.choice((10**4, 10**5))
        sym[bad_at] = b'{"symbol": ' + b"[" * depth + b"]" * depth + b"}"
    elif variant == 6:
        sym[bad_at] = rng.choice([b'{"symbol": 1e999}', b'{"symbol": ' + b"9" * 5000 + b"}", b'{"symbol": -1}'])
    elif variant == 7:  # a mapped topic name that is not there, next to a 1 MB topic name that is
        w.add_message(w.register_channel("/" + "t" * 2**20, "json", 0), 1, b"{}", 1)
        mapping["continuous"] = {"x": {"topic": "/" + "x" * 5000, "field": "v"}}
    elif variant == 8:  # many distinct labels: ok
        mapping["action"] = {"topic": "/action", "field": "label"}
        lab = [json.dumps({"label": f"L{rng.getrandbits(64)}"}).encode() for _ in range(n)]
        expect = False
    else:  # an 8 MB message on a topic nobody maps: ok
        w.add_message(w.register_channel("/blob", "json", 0), 5, b'"' + b"z" * 8 * 2**20 + b'"', 5)
        expect = False
    for k, t in enumerate(ts):
        w.add_message(per, t, sym[k], t)
        w.add_message(act, t, lab[k], t)
    w.finish()
    return Case("oversize", i, buf.getvalue(), None, mapping, expect_error=expect, label=f"variant{variant}")


# --- running one case ------------------------------------------------------------------------------

class Failure(Exception):
    """The case broke a promise (the detail says which)."""


def _classify(exc: BaseException) -> str:
    from statemerge.pipeline.errors import InputError

    if not isinstance(exc, InputError):
        raise Failure(f"traceback: {type(exc).__name__}: {str(exc)[:300]}")
    msg = str(exc)
    if "\n" in msg or len(msg) > MAX_ERROR_CHARS:
        raise Failure(f"{type(exc).__name__} message is not one short line ({len(msg)} chars, "
                      f"{msg.count(chr(10)) + 1} lines): {msg[:200]}")
    return type(exc).__name__


def _stream(path: Path, recover: bool) -> tuple[list[tuple[int, int, bytes]] | None, list[Any], str]:
    from mcap.records import Message

    from statemerge.datasets.mcap_io import iter_blocks

    damages: list[Any] = []
    try:
        # blk[1]: the block's records (a plain tuple before Block existed: the suite also runs on old code)
        msgs = [(r.channel_id, r.log_time, bytes(r.data)) for blk in iter_blocks(path, recover=recover,
                                                                                  damages=damages)
                for r in blk[1] if type(r) is Message]
    except Exception as exc:  # noqa: BLE001 - classified: the family, or a failure
        return None, damages, _classify(exc)
    return msgs, damages, "ok"


def _align(kept: list[tuple[int, int, bytes]], b: Base, damaged: set[int], strict: bool) -> str:
    """Check kept messages against the base: the messages of intact records, in order and unchanged;
    anything else only from the damaged records.  Returns "exact", "changed_unprotected" or
    "lost:N" (N messages of intact records missing).

    Extras (kept messages that are not the next intact ones) may number at most the damaged
    records' messages (+1 per record: a shortened record's tail can read as one more), and a
    changed message is allowed only when some damaged record has no CRC."""
    ref = b.messages
    intact = [k for r in b.records if r.start not in damaged for k in r.msgs]
    where = {ref[k]: n for n, k in enumerate(intact)}
    bad_recs = [r for r in b.records if r.start in damaged]
    bad_msgs = {ref[k] for r in bad_recs for k in r.msgs}
    j = 0
    extras: list[tuple[int, int, bytes]] = []
    for m in kept:
        n = where.get(m)
        if n is not None and n >= j:
            j = n + 1  # intact messages between were lost (counted below)
        else:
            extras.append(m)
    matched = len(kept) - len(extras)
    if len(extras) > len(bad_msgs) + len(bad_recs):
        raise Failure(f"{len(extras)} messages kept beyond the intact records' (the damaged records held "
                      f"{len(bad_msgs)})")
    changed = [m for m in extras if m not in bad_msgs]
    if changed and all(r.protected for r in bad_recs):
        raise Failure(f"a changed message kept from CRC-protected chunks at byte offsets {[r.start for r in bad_recs]}")
    lost = len(intact) - matched
    if lost:
        return f"lost:{lost}"
    return "changed_unprotected" if changed else "exact"


def _damaged_records(b: Base, touched: list[int]) -> set[int]:
    out = set()
    for o in touched:
        for r in b.records:
            if r.start <= o < r.end:
                out.add(r.start)
    return out


def _check_truncation(kept: list[tuple[int, int, bytes]], b: Base, cut: int) -> str:
    whole = [k for r in b.records if r.end <= cut for k in r.msgs]
    expect = [b.messages[k] for k in whole]
    if kept[:len(expect)] != expect:
        raise Failure(f"recover kept {len(kept)} messages, not the {len(expect)} of the records complete before "
                      f"the cut")
    rest = kept[len(expect):]
    r = next((r for r in b.records if r.start < cut < r.end), None)
    if rest:
        if r is None or r.op != 0x06:
            raise Failure(f"{len(rest)} messages kept beyond the complete records, outside a cut chunk")
        mine = [b.messages[k] for k in r.msgs]
        if rest != mine[:len(rest)]:
            raise Failure("messages salvaged from the cut chunk are not a prefix of its messages")
    if r is not None and r.op == 0x06 and r.inner_ends:
        complete = sum(e <= cut for e in r.inner_ends)
        if len(rest) != complete:
            raise Failure(f"salvaged {len(rest)} messages of the cut uncompressed chunk, {complete} were complete")
    return "exact"


def _ingest(paths: Path, mapping: dict[str, Any], recover: bool) -> tuple[Any, str]:
    from statemerge.datasets.mapping import ingest_source
    from statemerge.datasets.mcap_io import resolve_source

    try:
        res = ingest_source(resolve_source(paths), mapping, recover=recover)
    except Exception as exc:  # noqa: BLE001 - classified: the family, or a failure
        return None, _classify(exc)
    return res, "ok"


@cache
def _reference_trace(name: str) -> Any:
    b = next(x for x in bases() if x.name == name)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "ref.mcap"
        p.write_bytes(b.data)
        res, _ = _ingest(p, b.mapping, False)
    return res.trace


def run_case(case: Case, workdir: Path) -> dict[str, Any]:
    """Outcomes of one case (``{"outcomes": [...], "failure": str | None}``)."""
    outcomes: list[str] = []
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            _run(case, workdir, outcomes)
        if err.getvalue().strip():
            raise Failure(f"printed to stderr: {err.getvalue().strip()[:200]}")
    except Failure as f:
        return {"outcomes": outcomes, "failure": str(f)}
    except Exception as exc:  # noqa: BLE001 - a bug in the harness or an unclassified error
        return {"outcomes": outcomes, "failure": f"traceback: {type(exc).__name__}: {str(exc)[:300]}"}
    return {"outcomes": outcomes, "failure": None}


def _run(case: Case, workdir: Path, outcomes: list[str]) -> None:
    for old in workdir.iterdir():
        if old.is_dir():
            for f in old.iterdir():
                f.unlink()
            old.rmdir()
        else:
            old.unlink()
    if isinstance(case.data, list):
        path = workdir / "runs"
        path.mkdir()
        for k, d in enumerate(case.data):
            (path / f"run{k}.mcap").write_bytes(d)
    else:
        path = workdir / "log.mcap"
        path.write_bytes(case.data)
    b = case.base
    mapping = case.mapping or DISCRETE
    if not isinstance(case.data, list):
        kept, _, strict = _stream(path, recover=False)
        if case.kind in ("truncate_boundary", "truncate_inside") and b is not None:
            if strict == "ok" and case.cut is not None and case.cut < len(b.data):
                raise Failure(f"strict read accepted a file cut at byte {case.cut} of {len(b.data)}")
        elif case.kind in ("bitflip", "splice", "huge_length") and b is not None and strict == "ok":
            assert kept is not None
            how = _align(kept, b, _damaged_records(b, case.touched), strict=True)
            if how.startswith("lost"):
                raise Failure(f"strict read accepted the damage and silently lost {how[5:]} messages")
            strict = "ok_undetectable" if how == "changed_unprotected" else "ok_unchanged"
        outcomes.append(f"strict:{strict}")
        kept, damages, rec = _stream(path, recover=True)
        if rec == "ok" and b is not None and case.kind in ("truncate_boundary", "truncate_inside", "bitflip",
                                                           "splice", "huge_length"):
            assert kept is not None
            if case.cut is not None:
                rec = _check_truncation(kept, b, case.cut)
            else:
                rec = _align(kept, b, _damaged_records(b, case.touched), strict=False)
                if rec.startswith("lost"):
                    raise Failure(f"recover lost {rec[5:]} messages of records the damage did not touch "
                                  f"(damage report: {[(d.offset, d.messages_lost) for d in damages]})")
            if kept == b.messages:
                res, how = _ingest(path, mapping, True)
                ref = _reference_trace(b.name)
                # (messages whose Channel record was lost with the damage are reported as lost)
                unharmed = how == "ok" and all(d["messages_lost"] == 0 for d in res.report["lost"])
                if unharmed and not res.trace.equals(ref):
                    raise Failure("recover kept every message but the trace differs from the intact log's")
        outcomes.append(f"recover:{rec}")
    _, strict_i = _ingest(path, mapping, False)
    if case.expect_error and strict_i == "ok":
        raise Failure(f"strict ingest accepted a bad log ({case.label})")
    if case.kind == "out_of_order" and not case.expect_error and b is not None:
        res, how = _ingest(path, mapping, False)
        if how != "ok" or not res.trace.equals(_reference_trace(b.name)):
            raise Failure(f"a log in order per topic did not ingest as the original ({how})")
    outcomes.append(f"ingest_strict:{strict_i}")
    _, rec_i = _ingest(path, mapping, True)
    outcomes.append(f"ingest_recover:{rec_i}")


def case_list(per_kind: dict[str, int] | None = None) -> list[tuple[str, int]]:
    """(kind, index) of every case of the full run (or ``per_kind`` cases of each kind)."""
    out = []
    for kind in KINDS:
        if per_kind is not None:
            n = per_kind.get(kind, 0)
        elif kind == "truncate_boundary":
            n = len(boundary_cases())
        elif kind == "truncate_inside":
            n = len(_every_offset()) - FULL[kind]
        else:
            n = FULL[kind]
        out += [(kind, i) for i in range(n)]
    return out


def run_cases(cases: list[tuple[str, int]]) -> list[dict[str, Any]]:
    """Run cases in this process (the CI test): no timeout or memory limit, same oracle."""
    out = []
    with tempfile.TemporaryDirectory() as d:
        for kind, i in cases:
            r = run_case(make_case(kind, i), Path(d))
            out.append({"kind": kind, "case": i, **r})
    return out


# --- the worker pool (full run) ----------------------------------------------------------------------

def _worker() -> None:
    """Read ``kind index`` lines on stdin, answer one JSON line each (with this process's peak RSS)."""
    limit = MEMORY_LIMIT_MB * 2**20
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    import statemerge.datasets.mapping  # noqa: F401  imports before the first case

    bases()
    with tempfile.TemporaryDirectory() as d:
        for line in sys.stdin:
            kind, i = line.split()
            try:
                case = make_case(kind, int(i))
                r = run_case(case, Path(d))
            except MemoryError:
                r = {"outcomes": [], "failure": f"MemoryError under RLIMIT_AS {MEMORY_LIMIT_MB} MB"}
            r["rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            sys.stdout.write(json.dumps(r) + "\n")
            sys.stdout.flush()


class _Pool:
    def __init__(self, n: int) -> None:
        self.n = n
        self.procs: list[subprocess.Popen[str] | None] = [None] * n
        self.peak_rss = 0.0
        self.restarts = 0

    def _start(self, k: int) -> subprocess.Popen[str]:
        p = subprocess.Popen([sys.executable, "-m", "bench.reliability.fuzz_ingest", "--worker"],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1,
                             cwd=Path(__file__).resolve().parents[2])
        self.procs[k] = p
        return p

    def run(self, cases: list[tuple[str, int]], progress: bool = True) -> list[dict[str, Any]]:
        results: list[dict[str, Any]] = []
        todo = list(reversed(cases))
        busy: dict[int, tuple[tuple[str, int], float]] = {}
        t0 = time.time()
        shown = 0
        while todo or busy:
            for k in range(self.n):
                if k not in busy and todo:
                    proc = self.procs[k] or self._start(k)
                    case = todo.pop()
                    assert proc.stdin is not None
                    proc.stdin.write(f"{case[0]} {case[1]}\n")
                    proc.stdin.flush()
                    busy[k] = (case, time.time())
            fds = {self.procs[k].stdout.fileno(): k for k in busy}  # type: ignore[union-attr]
            ready, _, _ = select.select(list(fds), [], [], 0.5)
            for fd in ready:
                k = fds[fd]
                answering = self.procs[k]
                assert answering is not None and answering.stdout is not None
                line = answering.stdout.readline()
                (kind, i), _ = busy.pop(k)
                if not line:  # the worker died (a crash, or killed by the OS)
                    results.append({"kind": kind, "case": i, "outcomes": [],
                                    "failure": f"worker died (exit {answering.wait()})"})
                    self.procs[k] = None
                    self.restarts += 1
                    continue
                r = json.loads(line)
                self.peak_rss = max(self.peak_rss, r.pop("rss_mb"))
                results.append({"kind": kind, "case": i, **r})
            now = time.time()
            for k, ((kind, i), started) in list(busy.items()):
                if now - started > TIMEOUT_S:
                    stuck = self.procs[k]
                    assert stuck is not None
                    stuck.kill()
                    stuck.wait()
                    self.procs[k] = None
                    self.restarts += 1
                    busy.pop(k)
                    results.append({"kind": kind, "case": i, "outcomes": [],
                                    "failure": f"hang: no answer within {TIMEOUT_S:g} s"})
            if progress and len(results) >= shown + 1000:
                shown = len(results) // 1000 * 1000
                print(f"  {len(results)}/{len(cases)} cases, {time.time() - t0:.0f} s", file=sys.stderr, flush=True)
        for done in self.procs:
            if done is not None:
                assert done.stdin is not None
                done.stdin.close()
                done.wait()
        return results


def summarize(results: list[dict[str, Any]], wall_s: float, peak_rss_mb: float, notes: list[str]) -> dict[str, Any]:
    cases: dict[str, dict[str, Any]] = {}
    for r in results:
        c = cases.setdefault(r["kind"], {"n": 0, "outcomes": Counter()})
        c["n"] += 1
        for o in r["outcomes"]:
            c["outcomes"][o] += 1
        if r["failure"]:
            c["outcomes"]["failure"] += 1
    return {
        "suite": "fuzz_ingest",
        "machine": f"{platform.node()} {platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}",
        "cases": {k: {"n": v["n"], "outcomes": dict(sorted(v["outcomes"].items()))} for k, v in cases.items()},
        "failures": [{"kind": r["kind"], "case": r["case"], "detail": r["failure"]} for r in results if r["failure"]],
        "peak_rss_mb": round(peak_rss_mb, 1),
        "memory_limit_mb": MEMORY_LIMIT_MB,
        "wall_s": round(wall_s, 1),
        "notes": notes,
    }


NOTES = [
    "Each case is read four ways; its outcomes are counted under strict:/recover: (the record stream) and "
    "ingest_strict:/ingest_recover: (the whole ingest): an error class name, or ok.",
    "strict:ok_unchanged: the damage left every message intact (a flip in padding, an index, the library name); "
    "strict:ok_undetectable: a message changed in a record no CRC covers (a top-level message, a chunk "
    "written without CRC) -- no reader can see that.",
    "recover:exact: every message of every undamaged record kept, in order, and nothing else changed; "
    "recover:changed_unprotected: the same, plus a changed message from a record no CRC covers "
    "(a message of an undamaged record lost is a failure).",
    f"Memory: each worker runs under RLIMIT_AS = {MEMORY_LIMIT_MB} MB (address space; the imports take about "
    "300 MB of it); peak_rss_mb is the largest peak RSS of any worker, imports included.",
    f"Hangs: a case with no answer within {TIMEOUT_S:g} s is killed and counted as a failure.",
]


def main() -> None:
    if "--worker" in sys.argv:
        _worker()
        return
    jobs = int(os.environ.get("FUZZ_JOBS", os.cpu_count() or 2))
    cases = case_list()
    print(f"fuzz_ingest: {len(cases)} cases on {jobs} workers", file=sys.stderr)
    t0 = time.time()
    pool = _Pool(jobs)
    results = pool.run(cases)
    wall = time.time() - t0
    doc = summarize(results, wall, pool.peak_rss, NOTES + [f"worker restarts (hangs or deaths): {pool.restarts}"])
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
    n_fail = len(doc["failures"])
    print(f"fuzz_ingest: {len(results)} cases, {n_fail} failures, peak RSS {doc['peak_rss_mb']} MB "
          f"(limit {MEMORY_LIMIT_MB} MB), {wall:.0f} s -> {OUT}", file=sys.stderr)
    sys.exit(1 if n_fail else 0)


if __name__ == "__main__":
    main()
