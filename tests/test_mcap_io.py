"""The reader layer on damaged and odd inputs, and the shared writer's determinism."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
from mcap.exceptions import EndOfFile, RecordLengthLimitExceeded
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Message
from mcap.stream_reader import StreamReader

from statemerge.datasets.mcap_io import (
    BadSourceError,
    CorruptMcapError,
    EmptyMcapError,
    McapInputError,
    NotMcapError,
    TruncatedMcapError,
    iter_blocks,
    iter_decoded,
    iter_records,
    read_indexed,
    resolve_source,
)
from statemerge.datasets.mcap_writer import ACTION_SCHEMA, McapLogWriter
from statemerge.pipeline.errors import InputError


def _log(compression: str = "none", chunking: bool = True, n: int = 40, chunk_size: int = 400) -> bytes:
    w = McapLogWriter(compression=compression, use_chunking=chunking, chunk_size=chunk_size)
    w.ros2_channel("/range", "sensor_msgs/msg/Range")
    w.json_channel("/action", ACTION_SCHEMA)
    for k in range(n):
        w.write("/range", 1_000_000 * k, {"range": 0.01 * k})
        if k % 2 == 0:
            w.write("/action", 1_000_000 * k, {"label": f"a{k % 3}"})
    return w.finish()


def _messages(path: Path, recover: bool = False) -> list[tuple[int, int, bytes]]:
    return [(r.channel_id, r.log_time, r.data) for _, r in iter_records(path, recover=recover)
            if type(r) is Message]


def _message_ends(data: bytes) -> list[int]:
    """File offset just past each message record of an uncompressed log, in file order."""
    ends = []
    pos = 8
    while pos + 9 <= len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        if op == 0x05:
            ends.append(pos + 9 + length)
        elif op == 0x06:
            (clen,) = struct.unpack_from("<I", data, pos + 9 + 28)
            assert clen == 0, "test helper handles uncompressed chunks only"
            base = pos + 9 + 28 + 4 + 8
            (rlen,) = struct.unpack_from("<Q", data, pos + 9 + 28 + 4)
            p = 0
            while p < rlen:
                iop, ilen = struct.unpack_from("<BQ", data, base + p)
                if iop == 0x05:
                    ends.append(base + p + 9 + ilen)
                p += 9 + ilen
        elif op == 0x02:
            break
        pos += 9 + length
    return ends


def test_writer_is_deterministic_and_readable(tmp_path: Path) -> None:
    a, b = _log("zstd"), _log("zstd")
    assert a == b
    p = tmp_path / "a.mcap"
    p.write_bytes(a)
    got = list(iter_decoded(p))
    assert [t for t, _, _ in got[:3]] == ["/range", "/action", "/range"]
    assert got[0][2].range == pytest.approx(0.0) and got[2][2].range == pytest.approx(0.01)
    assert got[0][2].header.stamp.nanosec == 0 and got[2][2].header.stamp.nanosec == 1_000_000
    assert got[1][2] == {"label": "a0"}
    assert len(got) == 60


@pytest.mark.parametrize("content, cls, text", [
    (b"", EmptyMcapError, "empty file (0 bytes)"),
    (bytes(range(7, 200)), NotMcapError, "not a format statemerge recognises"),
    (b"\x89PNG\r\n\x1a\n" + bytes(40), NotMcapError, "looks like a PNG image"),
    (b"PAR1\x00\x00\x00\x00rest-of-a-parquet-file", NotMcapError, "looks like a Parquet file"),
    (b"episode,step,action\n0,0,forward\n", NotMcapError, "looks like text"),
    (b"\x89MCA", TruncatedMcapError, "ends inside the 8-byte magic"),
])
def test_not_an_mcap(tmp_path: Path, content: bytes, cls: type, text: str) -> None:
    p = tmp_path / "bad.mcap"
    p.write_bytes(content)
    with pytest.raises(cls) as ei:
        list(iter_records(p))
    msg = str(ei.value)
    assert isinstance(ei.value, InputError) and isinstance(ei.value, McapInputError)
    assert text in msg and str(p) in msg and "\n" not in msg
    if cls is NotMcapError:
        assert "byte offset 0" in msg and "not the MCAP magic" in msg
    with pytest.raises(cls):  # recover mode cannot invent a file
        list(iter_records(p, recover=True))


def test_mcap_library_behaviour_on_truncation(tmp_path: Path) -> None:
    """What mcap 1.6.0 itself does on a truncated file (the layer must handle both)."""
    data = _log("zstd")
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[: len(data) // 2])
    with open(p, "rb") as f, pytest.raises(RecordLengthLimitExceeded):
        list(SeekingReader(f).iter_messages())
    # the streaming reader: a bare struct.error when the cut falls inside a fixed-size field (here the
    # length of the record after the first chunk), after yielding the records before the damage
    second = [o for o, _ in iter_blocks_offsets(data, tmp_path)][2]
    p.write_bytes(data[: second + 4])
    got = []
    with open(p, "rb") as f, pytest.raises(struct.error):
        for r in StreamReader(f).records:
            got.append(r)
    assert any(type(r) is Message for r in got)
    # ... and mcap's EndOfFile when it falls inside a chunk's data
    p.write_bytes(data[: second - 20])
    with open(p, "rb") as f, pytest.raises(EndOfFile):
        list(StreamReader(f).records)
    # the layer turns each into one line
    for cut in (second + 4, second - 20):
        p.write_bytes(data[:cut])
        with pytest.raises(TruncatedMcapError, match=r"truncated MCAP: .*byte offset"):
            list(iter_records(p))


def test_truncated_strict_names_file_and_offset(tmp_path: Path) -> None:
    data = _log("zstd")
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(TruncatedMcapError) as ei:
        list(iter_records(p))
    msg = str(ei.value)
    assert msg.startswith(f"{p}: truncated MCAP: the CHUNK record at byte offset ")
    assert "recover = true" in msg and "\n" not in msg
    with pytest.raises(CorruptMcapError) as ei:  # the indexed path: RecordLengthLimitExceeded, wrapped
        read_indexed(p)
    assert "RecordLengthLimitExceeded" in str(ei.value) and str(p) in str(ei.value)


@pytest.mark.parametrize("chunking", [False, True], ids=["unchunked", "chunked"])
def test_recover_keeps_exactly_the_undamaged_prefix(tmp_path: Path, chunking: bool) -> None:
    data = _log("none", chunking=chunking)
    full = tmp_path / "full.mcap"
    full.write_bytes(data)
    all_msgs = _messages(full)
    ends = _message_ends(data)
    assert len(ends) == len(all_msgs) == 60
    p = tmp_path / "cut.mcap"
    for cut in range(9, ends[-1] + 40, 37):
        p.write_bytes(data[:cut])
        damages: list = []
        kept = [(r.channel_id, r.log_time, r.data) for blk in iter_blocks(p, recover=True, damages=damages)
                for r in blk.records if type(r) is Message]
        expect = sum(e <= cut for e in ends)
        assert kept == all_msgs[:expect], cut
        assert len(damages) == 1 and damages[0].kind == "truncated"
        assert damages[0].bytes_lost == cut - damages[0].offset >= 0


def test_recover_salvages_a_cut_zstd_chunk(tmp_path: Path) -> None:
    data = _log("zstd", n=6000, chunk_size=10_000_000)  # one chunk of several 128 KiB zstd blocks
    full = tmp_path / "full.mcap"
    full.write_bytes(data)
    all_msgs = _messages(full)
    off = next(o for o, is_chunk in iter_blocks_offsets(data, tmp_path) if is_chunk)
    (length,) = struct.unpack_from("<Q", data, off + 1)
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[: off + 9 + int(length * 0.6)])
    damages: list = []
    kept = [(r.channel_id, r.log_time, r.data) for blk in iter_blocks(p, recover=True, damages=damages)
            for r in blk.records if type(r) is Message]
    assert 0 < len(kept) < len(all_msgs)
    assert kept == all_msgs[: len(kept)]
    assert damages[0].salvaged_messages == len(kept)


def test_corrupt_middle_and_bad_crc(tmp_path: Path) -> None:
    data = bytearray(_log("none", chunking=False))
    ends = _message_ends(bytes(data))
    k = ends[10]
    bad = bytes(data[:k]) + b"\xee" * 9 + bytes(data[k:])  # garbage record header inserted
    p = tmp_path / "bad.mcap"
    p.write_bytes(bad)
    with pytest.raises(CorruptMcapError) as ei:
        list(iter_records(p))
    assert f"invalid record at byte offset {k} (opcode 0xee" in str(ei.value)
    damages: list = []
    kept = [(r.channel_id, r.log_time, r.data) for _, r in iter_records(p, recover=True, damages=damages)
            if type(r) is Message]
    assert kept == _messages(_write_tmp(tmp_path, _log("none", chunking=False)))  # resumed after the 9 bad bytes
    d, summary = damages
    assert d.kind == "corrupt" and d.offset == k and d.resumed_at == k + 9 and d.bytes_lost == 9
    # the 9 inserted bytes shift the summary away from where the footer points: its CRC fails, so the
    # Statistics cannot be trusted to count the loss (the messages themselves are all there)
    assert "summary section" in summary.detail and summary.bytes_lost == 0 and summary.messages_lost == 0
    assert d.messages_lost is None
    # a flipped byte inside a CRC-checked chunk
    data2 = bytearray(_log("none", chunking=True, chunk_size=10_000))
    off = next(o for o, is_chunk in iter_blocks_offsets(data2, tmp_path) if is_chunk)
    data2[off + 9 + 40 + 30] ^= 0xFF
    p.write_bytes(bytes(data2))
    with pytest.raises(CorruptMcapError) as ei:
        list(iter_records(p))
    assert f"the chunk at byte offset {off} cannot be read" in str(ei.value) and "crc" in str(ei.value).lower()


def _write_tmp(tmp: Path, data: bytes, name: str = "copy.mcap") -> Path:
    p = tmp / name
    p.write_bytes(data)
    return p


def iter_blocks_offsets(data: bytes | bytearray, tmp: Path):
    """(offset, is_chunk) of the top-level records of an intact log."""
    p = tmp / "intact.mcap"
    p.write_bytes(bytes(data))
    with open(p, "rb") as f:
        pos = 8
        for rec in StreamReader(f, emit_chunks=True).records:
            yield pos, type(rec) is Chunk
            pos = f.tell()


def test_sources_file_folder_bag(tmp_path: Path) -> None:
    (tmp_path / "logs").mkdir()
    for i in (1, 0):
        (tmp_path / "logs" / f"run{i}.mcap").write_bytes(_log())
    (tmp_path / "logs" / "notes.txt").write_text("x")
    src = resolve_source(tmp_path / "logs")
    assert src.kind == "folder" and [f.name for f in src.files] == ["run0.mcap", "run1.mcap"]
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "bag_0.mcap").write_bytes(_log())
    (bag / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n"
        "  relative_file_paths:\n    - bag_0.mcap\n  topics_with_message_count:\n"
        "    - topic_metadata: {name: /range, type: sensor_msgs/msg/Range, serialization_format: cdr}\n"
        "      message_count: 40\n  compression_format: ''\n  compression_mode: ''\n")
    src = resolve_source(bag)
    assert src.kind == "ros2bag" and src.files == (bag / "bag_0.mcap",) and src.bag_message_counts == {"/range": 40}
    assert resolve_source(bag / "metadata.yaml").kind == "ros2bag"
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  storage_identifier: sqlite3\n")
    with pytest.raises(BadSourceError, match="storage is 'sqlite3', only 'mcap'"):
        resolve_source(bag)
    with pytest.raises(BadSourceError, match="no such file"):
        resolve_source(tmp_path / "nope.mcap")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BadSourceError, match="holds no .mcap files"):
        resolve_source(tmp_path / "empty")


def test_channel_records_seen(tmp_path: Path) -> None:
    p = tmp_path / "a.mcap"
    p.write_bytes(_log("lz4"))
    topics = {r.topic for _, r in iter_records(p) if type(r) is Channel}
    assert topics == {"/range", "/action"}


def test_chunk_with_damaged_opcode_is_found_through_the_chunk_index(tmp_path: Path) -> None:
    """An unknown opcode is skipped (as the spec says), so a chunk whose opcode byte flipped to one
    would vanish silently; the CRC-checked chunk index says a chunk is there."""
    data = bytearray(_log("zstd", chunk_size=400))
    p = _write_tmp(tmp_path, bytes(data), "ok.mcap")
    all_msgs = _messages(p)
    off = [o for o, is_chunk in iter_blocks_offsets(data, tmp_path) if is_chunk][1]
    data[off] = 0x16  # CHUNK (0x06) with one bit flipped: an unknown opcode
    p = _write_tmp(tmp_path, bytes(data), "flipped.mcap")
    with pytest.raises(CorruptMcapError, match=f"the record at byte offset {off} has opcode 0x16 .* the chunk index "
                                               f"lists a CHUNK"):
        list(iter_records(p))
    damages: list = []
    assert _messages_with(p, damages) == all_msgs
    (d,) = damages
    assert d.offset == off and d.messages_lost == 0 and "read as that chunk, it is intact" in d.detail


def test_deleted_bytes_resync_walks_back_into_the_shortened_record(tmp_path: Path) -> None:
    """Bytes deleted inside the Header shift everything after it: the Header's length now runs
    into the first chunk, and reading resumes at that chunk (found from inside the Header)."""
    data = _log("zstd", chunk_size=400)
    p = _write_tmp(tmp_path, data, "ok.mcap")
    all_msgs = _messages(p)
    first_chunk = [o for o, is_chunk in iter_blocks_offsets(data, tmp_path) if is_chunk][0]
    cut = first_chunk - 3  # inside the Header's library string
    p = _write_tmp(tmp_path, data[:cut] + data[cut + 1:], "shifted.mcap")
    damages: list = []
    assert _messages_with(p, damages) == all_msgs
    assert damages[0].resumed_at == first_chunk - 1 and damages[0].messages_lost in (0, None)


def _messages_with(path: Path, damages: list) -> list[tuple[int, int, bytes]]:
    return [(r.channel_id, r.log_time, r.data) for _, r in iter_records(path, recover=True, damages=damages)
            if type(r) is Message]
