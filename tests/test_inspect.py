"""``pipeline inspect``: topics, counts, rates, fields and a mapping skeleton that ingests the log."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest
from test_ingest_mapping import _robot_log

from conftest import run_cli
from statemerge.datasets.inspect import flatten, inspect_log, mapping_skeleton
from statemerge.datasets.mapping import ingest_source, validate_mapping
from statemerge.datasets.mcap_io import McapInputError, resolve_source
from statemerge.datasets.mcap_writer import DISCRETE_MAPPING, discrete_trace_mcap


def _demo(n: int = 40, compression: str = "zstd") -> tuple[bytes, dict]:
    ep = [k // 10 for k in range(n)]
    t = [10**9 + 10**8 * k for k in range(n)]
    act = [None if k % 10 == 9 else ("left", "right")[k % 2] for k in range(n)]
    obs = [(k * 7) % 4 for k in range(n)]
    rew = [1.0 if a is None else None for a in act]
    data = discrete_trace_mcap(ep, t, act, obs, rew, state=[k % 5 for k in range(n)], compression=compression)
    return data, {"t": t, "act": act, "obs": obs, "ep": ep}


def test_topics_counts_rates_fields(tmp_path: Path) -> None:
    data, truth = _demo()
    p = tmp_path / "demo.mcap"
    p.write_bytes(data)
    info = inspect_log(p)
    topics = {t["topic"]: t for t in info["topics"]}
    assert sorted(topics) == ["/action", "/episode", "/percept", "/reward", "/truth/state"]
    a = topics["/action"]
    assert a["messages"] == 40 and a["message_encoding"] == "json" and a["schema"] == "statemerge/Action"
    assert a["schema_encoding"] == "jsonschema" and a["rate_hz"] == pytest.approx(10.0)
    assert a["fields"]["label"]["type"] == "mixed" or a["fields"]["label"]["type"] == "str"
    assert set(a["fields"]["label"]["distinct"]) == {"left", "right", None}
    sym = topics["/percept"]["fields"]["symbol"]
    assert sym["type"] == "int" and (sym["min"], sym["max"]) == (0, 3)
    assert info["messages"] == 40 * 3 + 4 + 4 and info["duration_s"] == pytest.approx(3.9)
    assert info["start_ns"] == truth["t"][0] and not info["damaged"]


def test_skeleton_is_valid_toml_that_ingests_the_log(tmp_path: Path) -> None:
    data, truth = _demo()
    p = tmp_path / "demo.mcap"
    p.write_bytes(data)
    text = mapping_skeleton(inspect_log(p), "demo")
    m = tomllib.loads(text)["sources"]["demo"]
    validate_mapping(m)
    assert m["action"] == {"topic": "/action", "field": "label", "labels": ["left", "right"]}
    assert m["obs"] == {"topic": "/percept", "field": "symbol"} and m["episode"] == {"topic": "/episode"}
    got = ingest_source(resolve_source(p), m)
    ref = ingest_source(resolve_source(p), DISCRETE_MAPPING)
    assert got.trace.equals(ref.trace) and got.truth.equals(ref.truth)


def test_ros2_log_skeleton_guesses_twist_compass_and_range(tmp_path: Path) -> None:
    p = tmp_path / "robot.mcap"
    _robot_log(p)
    info = inspect_log(p)
    topics = {t["topic"]: t for t in info["topics"]}
    mag = topics["/sensors/mag"]
    assert mag["schema"] == "sensor_msgs/msg/MagneticField" and mag["schema_encoding"] == "ros2msg"
    assert {"magnetic_field.x", "magnetic_field.y", "header.stamp.sec"} <= set(mag["fields"])  # nested, dotted
    assert topics["/sensors/ir_front"]["rate_hz"] == pytest.approx(20.0)
    m = tomllib.loads(mapping_skeleton(info, "robot"))["sources"]["robot"]
    assert m["action"]["topic"] == "/base/cmd_vel" and "twist" in m["action"]
    assert m["obs"]["heading"] == "atan2" and m["obs"]["fields"] == ["magnetic_field.x", "magnetic_field.y"]
    assert m["continuous"] == {"sensors_ir_front": {"topic": "/sensors/ir_front", "field": "range"}}
    tr = ingest_source(resolve_source(p), m).trace
    assert tr.num_rows == 12 and set(tr.column("action").to_pylist()) <= {"forward", "left", "right"}


def test_flatten_dicts_lists_and_nesting() -> None:
    msg = {"a": {"b": 1, "c": [1.0, 2.0]}, "pts": [{"x": 1}, {"x": 2}], "s": "x"}
    assert flatten(msg) == [("a.b", 1), ("a.c", [1.0, 2.0]), ("pts[0].x", 1), ("s", "x")]


def test_damaged_file_shows_what_is_readable(tmp_path: Path) -> None:
    data, _ = _demo(400, compression="none")
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[: len(data) // 2])
    info = inspect_log(p)
    assert info["damaged"] and info["files"][0]["damage"][0]["kind"] == "truncated"
    assert 0 < info["messages"] < 400 * 3 + 80
    p.write_bytes(b"PAR1" + bytes(60))
    with pytest.raises(McapInputError, match="nothing readable: .*looks like a Parquet file"):
        inspect_log(p)


def test_cli_outside_a_project_text_json_folder_bag(tmp_path: Path) -> None:
    data, _ = _demo()
    runs = tmp_path / "runs"
    runs.mkdir()
    (runs / "a.mcap").write_bytes(data)
    (runs / "b.mcap").write_bytes(data)
    p = run_cli(tmp_path, "inspect", "runs")  # no pipeline.toml here: the command still exists
    assert "/action" in p.stdout and "80 msgs" in p.stdout and "mapping skeleton:" in p.stdout
    assert "a.mcap" in p.stdout and "b.mcap" in p.stdout
    doc = json.loads(run_cli(tmp_path, "inspect", "runs", "--json", "--samples", "5").stdout)
    assert doc["source"]["kind"] == "folder" and doc["source"]["files"] == 2 and doc["messages"] == 256
    assert doc["topics"][0]["decoded_samples"] == 5 and "[sources.runs]" in doc["mapping_skeleton"]
    # two copies of one run overlap in time: said, and the skeleton reads each file as a run
    assert "b.mcap overlaps a.mcap in time" in doc["notes"][0]
    m = tomllib.loads(doc["mapping_skeleton"])["sources"]["runs"]
    assert m["episode"] == {"topic": "/episode", "per_file": True}
    assert ingest_source(resolve_source(runs), m).trace.num_rows == 80
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "bag_0.mcap").write_bytes(data)
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n"
                                       "  relative_file_paths: [bag_0.mcap]\n")
    assert json.loads(run_cli(tmp_path, "inspect", "bag", "--json").stdout)["source"]["kind"] == "ros2bag"
    (tmp_path / "junk.mcap").write_bytes(b"hello world, not a log\n")
    p = run_cli(tmp_path, "inspect", "junk.mcap", check=False)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "looks like text" in p.stderr
