"""Regression tests for the ingest defects of issue 9 (D1-D6, D13, overlapping folders, recover,
message positions).  Each failed on the base commit f782c54; they use only the API that existed
there (ingest_source, resolve_source, iter_records / iter_blocks and the McapInputError family)."""

from __future__ import annotations

import io
import json
import os
import struct
import subprocess
import sys
import tracemalloc
from pathlib import Path

import pytest
from mcap.records import Message
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from conftest import run_cli
from statemerge.datasets.mapping import ingest_source
from statemerge.datasets.mcap_io import McapInputError, iter_blocks, iter_records, resolve_source
from statemerge.datasets.mcap_writer import ACTION_SCHEMA, PERCEPT_SCHEMA, McapLogWriter

MAP = {"action": {"topic": "/action", "field": "label"}, "obs": {"topic": "/percept", "field": "symbol"}}


def _write(tmp: Path, data: bytes, name: str = "log.mcap") -> Path:
    p = tmp / name
    p.write_bytes(data)
    return p


def _ingest(path: Path, mapping: dict = MAP, **kw):
    return ingest_source(resolve_source(path), mapping, **kw)


def _one_line_error(exc: BaseException, limit: int = 1000) -> str:
    msg = str(exc)
    assert isinstance(exc, McapInputError) and "\n" not in msg and len(msg) <= limit, msg[:300]
    return msg


def _log(times: list[int], symbols: list | None = None, labels: list | None = None, **w_kw) -> bytes:
    w = McapLogWriter(**w_kw)
    w.json_channel("/percept", PERCEPT_SCHEMA)
    w.json_channel("/action", ACTION_SCHEMA)
    for k, t in enumerate(times):
        w.write("/percept", t, {"symbol": (symbols or [1] * len(times))[k]})
        w.write("/action", t, {"label": (labels or ["go"] * len(times))[k]})
    return w.finish()


# --- D1, D2: values beyond int64 ------------------------------------------------------------------

def test_d1_log_time_beyond_int64_is_a_clear_error(tmp_path: Path) -> None:
    p = _write(tmp_path, _log([10, 20, 2**63]))
    with pytest.raises(McapInputError) as ei:  # was: OverflowError in collect_topics (exit 1)
        _ingest(p)
    msg = _one_line_error(ei.value)
    assert "9223372036854775808 ns" in msg and "int64" in msg and str(p) in msg


def test_d2_integer_symbol_beyond_int64_is_a_clear_error(tmp_path: Path) -> None:
    p = _write(tmp_path, _log([10, 20, 30], symbols=[0, 2**63, 1]))
    with pytest.raises(McapInputError) as ei:  # was: OverflowError in mapping.py (exit 1)
        _ingest(p)
    msg = _one_line_error(ei.value)
    assert "symbol 9223372036854775808" in msg and "topic '/percept'" in msg
    # the same through the truth column (int32) and a bounded integer component
    p = _write(tmp_path, _log([10, 20, 30], symbols=[0, -1, 1]), "neg.mcap")
    with pytest.raises(McapInputError, match=r"has symbol -1, not in 0\.\.2147483647"):
        _ingest(p)


# --- D3: period grid bounded by the log, not the time span ------------------------------------------

def test_d3_period_grid_is_bounded_by_the_messages_logged(tmp_path: Path) -> None:
    m = {**MAP, "control": {"period_ms": 100}}
    p = _write(tmp_path, _log([0, 10**9, 2**44]))  # 3 messages per topic, a 4.9-hour span at 100 ms
    with pytest.raises(McapInputError) as ei:  # was: a 176,000-step trace (2**50 ns: 11 million, 1.5 GB)
        _ingest(p, m)
    msg = _one_line_error(ei.value)
    assert "control.period_ms = 100" in msg and "175922 steps for 6 logged messages" in msg
    assert "17592.186044416 s (17592186044416 ns)" in msg
    p = _write(tmp_path, _log([0, 10**9, 2**62]), "far.mcap")  # was: MemoryError asking for 86 GiB at 2**60
    with pytest.raises(McapInputError, match="steps for 6 logged messages"):
        _ingest(p, m)
    # a span the log fills is fine: 1 s at 100 ms
    assert _ingest(_write(tmp_path, _log([0, 5 * 10**8, 10**9]), "ok.mcap"), m).trace.num_rows == 11


# --- D4: one huge string -------------------------------------------------------------------------

def test_d4_huge_string_in_an_integer_field_bounded_memory_short_error(tmp_path: Path) -> None:
    w = McapLogWriter()
    w.json_channel("/percept", PERCEPT_SCHEMA)
    w.json_channel("/action", ACTION_SCHEMA)
    for k in range(100):
        t = 10**9 + k * 10**8
        w.write_raw("/percept", t, (b'{"symbol":"' + b"7" * 2**20 + b'"}') if k == 50 else b'{"symbol":1}')
        w.write("/action", t, {"label": "go"})
    p = _write(tmp_path, w.finish())
    tracemalloc.start()
    try:
        with pytest.raises(McapInputError) as ei:
            _ingest(p)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    msg = _one_line_error(ei.value, limit=400)  # was: a 1 MB "one-line" error
    assert "must be an integer symbol, got '7777" in msg and "(1048576 chars)" in msg
    assert peak < 40 * 2**20, peak  # was: ~100 x 4 MB (a numpy unicode array of the list)
    # the same string where a float reading is expected is not converted to a number
    m = {"action": MAP["action"], "continuous": {"x": {"topic": "/percept", "field": "symbol"}}}
    with pytest.raises(McapInputError, match=r"is not a number: '7777.*\(1048576 chars\)"):
        _ingest(p, m)


# --- D5: the ROS 2 parser's own stderr line ------------------------------------------------------

def test_d5_damaged_ros2_schema_prints_nothing_but_our_error(tmp_path: Path, capfd: pytest.CaptureFixture) -> None:
    buf = io.BytesIO()
    w = Writer(buf)
    w.start(library="test")
    cmd = w.register_channel("/cmd", "cdr", w.register_schema("geometry_msgs/msg/Twist", "ros2msg",
                                                              b"float64 x\nint32[ bad\n"))
    act = w.register_channel("/action", "json", 0)
    w.add_message(cmd, 5, b"\x00\x01\x00\x00", 5)
    w.add_message(act, 5, b'{"label": "go"}', 5)
    w.finish()
    p = _write(tmp_path, buf.getvalue())
    m = {"action": MAP["action"], "continuous": {"vx": {"topic": "/cmd", "field": "linear.x"}}}
    capfd.readouterr()
    with pytest.raises(McapInputError) as ei:
        _ingest(p, m)
    out, err = capfd.readouterr()
    assert err == "" and out == ""  # was: "Error processing 'int32[ bad' of ..." on stderr before our line
    msg = _one_line_error(ei.value)
    assert "topic '/cmd': schema 'geometry_msgs/msg/Twist'" in msg and "cannot be parsed" in msg


# --- D6: special files -------------------------------------------------------------------------

@pytest.mark.parametrize("special", ["/dev/zero", "/dev/null", "fifo"])
def test_d6_special_files_are_refused_without_hanging(tmp_path: Path, special: str) -> None:
    if special == "fifo":
        path = tmp_path / "log.mcap"
        os.mkfifo(path)
    else:
        path = Path(special)
        if not path.exists():
            pytest.skip(f"{special} does not exist here")
    with pytest.raises(McapInputError) as ei:  # was: NotADirectoryError (exit 1)
        resolve_source(path)
    msg = _one_line_error(ei.value)
    assert str(path) in msg and "not a regular file" in msg
    # reading the file directly must not block on a FIFO nobody writes to (was: hangs in open())
    code = (f"from statemerge.datasets.mcap_io import iter_records, McapInputError\n"
            f"try:\n    list(iter_records({str(path)!r}))\nexcept McapInputError as e:\n    print('refused:', e)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and p.stdout.startswith("refused:") and "not a regular file" in p.stdout, p


def test_d6_special_file_through_the_cli_is_exit_2(tmp_path: Path) -> None:
    (tmp_path / "pipeline.toml").write_text(
        '[pipeline]\nregistry = ["statemerge.registry"]\n\n[experiments.x]\n\n[experiments.x.nodes.ingest]\n'
        'stage = "ingest"\ninputs = { log = "file:/dev/zero" }\n')
    p = run_cli(tmp_path, "run", "x", "--executor", "serial", check=False)
    assert p.returncode == 2, (p.stdout, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "/dev/zero: is a character device, not a regular file" in lines[0], p.stderr


# --- D13: a truncated inner record in a chunk without CRC -------------------------------------------

def _log_without_crcs(n: int = 100) -> bytes:
    buf = io.BytesIO()
    w = Writer(buf, compression=CompressionType.NONE, enable_crcs=False, chunk_size=100_000)
    w.start(library="test")
    sid = w.register_schema("statemerge/Action", "jsonschema", b"{}")
    aid = w.register_channel("/action", "json", sid)
    pid = w.register_channel("/percept", "json", w.register_schema("statemerge/Percept", "jsonschema", b"{}"))
    for k in range(n):
        t = 10**9 + k * 10**7
        w.add_message(pid, t, json.dumps({"symbol": k % 3}).encode(), t)
        w.add_message(aid, t, json.dumps({"label": "go"}).encode(), t)
    w.finish()
    return buf.getvalue()


def _inner_records(data: bytes, chunk_off: int) -> tuple[int, list[tuple[int, int, int]]]:
    """(file offset of the chunk's records, [(uncompressed offset, opcode, length)]) of an uncompressed chunk."""
    (clen,) = struct.unpack_from("<I", data, chunk_off + 9 + 28)
    base = chunk_off + 9 + 32 + clen + 8
    (rlen,) = struct.unpack_from("<Q", data, chunk_off + 9 + 32 + clen)
    out, p = [], 0
    while p < rlen:
        op, length = struct.unpack_from("<BQ", data, base + p)
        out.append((p, op, length))
        p += 9 + length
    return base, out


def test_d13_inner_record_past_its_chunk_strict_error_recover_loss(tmp_path: Path) -> None:
    data = bytearray(_log_without_crcs())
    chunk_off = next(blk[0] for blk in iter_blocks(_write(tmp_path, bytes(data), "ok.mcap")) if len(blk[1]) > 1)
    base, recs = _inner_records(bytes(data), chunk_off)
    msgs = [r for r in recs if r[1] == 0x05]
    p10, _, length = msgs[20]  # the 21st message: its length now runs past the chunk's records
    struct.pack_into("<Q", data, base + p10 + 1, length + 10**6)
    p = _write(tmp_path, bytes(data), "bad.mcap")
    with pytest.raises(McapInputError) as ei:  # was: exit 0, lost: [], 10 of 100 steps
        _ingest(p)
    msg = _one_line_error(ei.value)
    assert f"the chunk at byte offset {chunk_off} cannot be read: inner record 25 (MESSAGE, uncompressed offset " in msg
    assert f"claims {length + 10**6} bytes but the chunk's records end" in msg
    res = _ingest(p, recover=True)
    (lost,) = res.report["lost"]
    assert lost["kind"] == "corrupt" and lost["offset"] == chunk_off
    kept_msgs = 20  # the complete records before the bad one: 10 steps of (percept, action)
    assert lost["salvaged_messages"] == kept_msgs and res.trace.num_rows == 10
    assert lost["messages_lost"] == 200 - kept_msgs  # counted from the chunk's MessageIndex records


# --- a folder of runs whose clocks overlap --------------------------------------------------------

def test_folder_with_overlapping_clocks_is_an_error_naming_both_files(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    runs.mkdir()
    t = [10**9 + k * 10**8 for k in range(10)]
    (runs / "a.mcap").write_bytes(_log(t))
    (runs / "b.mcap").write_bytes(_log([x + 5 * 10**8 for x in t]))  # overlaps a's last half second
    with pytest.raises(McapInputError) as ei:  # was: one 20-step episode, interleaved, exit 0
        _ingest(runs)
    msg = _one_line_error(ei.value)
    assert str(runs / "a.mcap") in msg and str(runs / "b.mcap") in msg and "per_file = true" in msg
    (runs / "b.mcap").write_bytes(_log(t))  # a clock that restarts: same error
    with pytest.raises(McapInputError, match="overlap in time or the clock restarts"):
        _ingest(runs)
    res = _ingest(runs, {**MAP, "episode": {"per_file": True}})  # the documented way: each file a run
    assert res.trace.column("episode").to_pylist() == [0] * 10 + [1] * 10
    (runs / "b.mcap").write_bytes(_log([x + 10 * 10**8 for x in t]))  # a split log that continues: one timeline
    assert _ingest(runs).trace.column("episode").to_pylist() == [0] * 20


# --- recover keeps every intact chunk -------------------------------------------------------------

def _log_many_chunks(n: int = 300) -> bytes:
    w = McapLogWriter(compression="zstd", chunk_size=1500)
    w.json_channel("/percept", PERCEPT_SCHEMA)
    w.json_channel("/action", ACTION_SCHEMA)
    for k in range(n):
        t = 10**9 + k * 10**7
        w.write("/percept", t, {"symbol": k % 3})
        w.write("/action", t, {"label": ["go", "stop"][k % 2]})
    return w.finish()


def _chunk_messages(data: bytes) -> list[tuple[int, list[Message]]]:
    """(offset, messages) of every chunk, read with mcap's own reader (an independent computation)."""
    out = []
    f = io.BytesIO(data)
    pos = 8
    for rec in StreamReader(f, emit_chunks=True).records:
        if type(rec).__name__ == "Chunk":
            out.append((pos, [r for r in breakup_chunk(rec) if type(r) is Message]))
        pos = f.tell()
    return out


def test_recover_keeps_every_intact_chunk_after_damage_in_the_first(tmp_path: Path) -> None:
    data = bytearray(_log_many_chunks())
    chunks = _chunk_messages(bytes(data))
    assert len(chunks) > 5
    first_off, first_msgs = chunks[0]
    data[first_off + 9 + 60] ^= 0x40  # a flipped bit inside the first chunk's compressed records
    p = _write(tmp_path, bytes(data))
    with pytest.raises(McapInputError, match=f"the chunk at byte offset {first_off} cannot be read"):
        _ingest(p, {"action": MAP["action"]})
    damages: list = []
    kept = [(r.channel_id, r.log_time, r.data) for _, r in iter_records(p, recover=True, damages=damages)
            if type(r) is Message]
    expect = [(m.channel_id, m.log_time, m.data) for _, ms in chunks[1:] for m in ms]
    assert kept == expect  # every later chunk, exactly
    (d,) = damages  # one damage, reported once
    (length,) = struct.unpack_from("<Q", data, first_off + 1)
    assert d.offset == first_off and d.resumed_at == first_off + 9 + length  # its MessageIndex records follow
    assert d.messages_lost == len(first_msgs)  # counted from those MessageIndex records
    # the channels defined in the lost chunk come from the summary: later chunks still decode
    res = _ingest(p, {"action": MAP["action"]}, recover=True)
    assert res.trace.num_rows == 300 - len(first_msgs) // 2
    assert res.report["message_counts"] == {"/action": 300 - len(first_msgs) // 2,
                                            "/percept": 300 - len(first_msgs) // 2}


def test_recover_without_summary_scans_to_the_next_chunk(tmp_path: Path) -> None:
    full = _log_many_chunks()
    chunks = _chunk_messages(full)
    cut = chunks[-1][0] + 20  # truncated inside the last chunk's header: no summary, no chunk index
    k = 2
    off = chunks[k][0]

    def kept_and_damages(data: bytes) -> tuple[list, list]:
        p = _write(tmp_path, data)
        damages: list = []
        kept = [(r.channel_id, r.log_time, r.data) for _, r in iter_records(p, recover=True, damages=damages)
                if type(r) is Message]
        return kept, damages

    def msgs(skip: set[int]) -> list:
        return [(m.channel_id, m.log_time, m.data) for i, (_, ms) in enumerate(chunks[:-1]) if i not in skip
                for m in ms]

    # the third chunk's opcode zeroed: that chunk is lost, reading resumes at the record after it
    data = bytearray(full[:cut])
    data[off] = 0
    kept, damages = kept_and_damages(bytes(data))
    assert kept == msgs({k})
    assert [d.kind for d in damages] == ["corrupt", "truncated"]
    (length,) = struct.unpack_from("<Q", data, off + 1)
    assert damages[0].offset == off and damages[0].resumed_at == off + 9 + length
    assert damages[1].offset == chunks[-1][0] and damages[1].resumed_at is None
    # its length field garbage instead: its own fields say where its records end, so it is read (CRC checked) whole
    data = bytearray(full[:cut])
    data[off + 1:off + 9] = struct.pack("<Q", 2**61)
    kept, damages = kept_and_damages(bytes(data))
    assert kept == msgs(set())
    assert damages[0].offset == off and damages[0].salvaged_messages == len(chunks[k][1])


# --- per-message positions ------------------------------------------------------------------------

def test_message_position_is_exact_inside_a_compressed_chunk(tmp_path: Path) -> None:
    w = McapLogWriter(compression="zstd")
    w.json_channel("/percept", PERCEPT_SCHEMA)
    w.json_channel("/action", ACTION_SCHEMA)
    for k in range(30):
        w.write("/percept", 10 + k, {"symbol": 1})
        if k == 17:
            w.write_raw("/action", 10 + k, b'{"label": ')
        else:
            w.write("/action", 10 + k, {"label": "go"})
    data = w.finish()
    p = _write(tmp_path, data)
    with pytest.raises(McapInputError) as ei:
        _ingest(p)
    msg = _one_line_error(ei.value)
    import re

    m = re.search(r"\(message (\d+) of (\d+) in the chunk at byte offset (\d+)\)", msg)
    assert m, msg  # was: "(byte offset 35)", the compressed chunk's offset only
    j, n, off = (int(g) for g in m.groups())
    ((chunk_off, msgs),) = _chunk_messages(data)
    assert off == chunk_off and n == len(msgs) and msgs[j - 1].data == b'{"label": '
