"""Source mappings: round trip, a foreign ROS 2 log by config alone, alignment, every bad input."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from mcap_ros2.writer import Writer as Ros2Writer

from statemerge.datasets.mapping import MappingError, ingest_source, validate_mapping
from statemerge.datasets.mcap_io import (
    BadReadingError,
    McapInputError,
    MissingFieldError,
    MissingTopicError,
    TimeBackwardsError,
    TruncatedMcapError,
    UndecodableMessageError,
    UnknownActionError,
    resolve_source,
)
from statemerge.datasets.mcap_writer import (
    ACTION_SCHEMA,
    DISCRETE_MAPPING,
    PERCEPT_SCHEMA,
    ROS2_DEFINITIONS,
    McapLogWriter,
    discrete_trace_mcap,
)
from statemerge.schemas.trace import TRACE, summarize_trace


class TinySim:
    """A fake discrete simulator: 3 states in a ring, 2 actions, noisy percept, episodes end in state 2."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def run(self, steps: int, period_ns: int = 50_000_000):
        ep, t, act, obs, rew, state = [], [], [], [], [], []
        s, e = 0, 0
        for k in range(steps):
            ep.append(e)
            t.append(10**9 + k * period_ns)
            state.append(s)
            obs.append(int((s + (self.rng.random() < 0.2)) % 3))
            if s == 2:
                act.append(None)
                rew.append(1.0)
                s, e = 0, e + 1
                continue
            a = ["left", "right"][int(self.rng.integers(2))]
            act.append(a)
            rew.append(None)
            s = (s + (1 if a == "right" else -1)) % 3
        return ep, t, act, obs, rew, state


def _ingest(path: Path, mapping: dict, **kw):
    return ingest_source(resolve_source(path), mapping, **kw)


def _write(tmp: Path, data: bytes, name: str = "log.mcap") -> Path:
    p = tmp / name
    p.write_bytes(data)
    return p


def test_round_trip_equals_the_simulated_trace(tmp_path: Path) -> None:
    ep, t, act, obs, rew, state = TinySim(3).run(60)
    p = _write(tmp_path, discrete_trace_mcap(ep, t, act, obs, rew, state=state, percept_lead_ns=2_000_000))
    res = _ingest(p, DISCRETE_MAPPING)
    tr = res.trace.to_pydict()
    steps = [k - ep.index(e) for k, e in enumerate(ep)]
    assert tr["episode"] == ep and tr["step"] == steps and tr["t_ns"] == t
    assert tr["action"] == act and tr["obs"] == obs and tr["reward"] == rew
    assert res.truth.column("state").to_pylist() == state
    assert "state" not in res.trace.column_names  # truth never enters the trace
    assert res.trace.schema.field("action").type == TRACE.arrow.field("action").type
    assert res.report["steps"] == 60 and res.report["episodes"] == max(ep) + 1
    assert res.report["topics_mapped"]["/action"]["messages"] == 60
    s = summarize_trace(res.trace)
    assert s["steps"] == 60 and s["episodes"] == max(ep) + 1
    assert s["actions"]["null"] == act.count(None) and s["actions"]["left"] == act.count("left")
    assert s["time_span_s"]["duration"] == pytest.approx((t[-1] - t[0]) / 1e9)
    # same log -> same bytes -> same table
    again = _ingest(_write(tmp_path, discrete_trace_mcap(ep, t, act, obs, rew, state=state,
                                                          percept_lead_ns=2_000_000), "b.mcap"), DISCRETE_MAPPING)
    assert again.trace.equals(res.trace)


ROBOT_TOML = """
[sources.lab_robot]
description = "a lab robot's ROS 2 log: IR range at 20 Hz, magnetometer at 10 Hz, drive commands at 4 Hz"

[sources.lab_robot.action]
topic = "/base/cmd_vel"
twist = { forward = [0.3, 0.0], left = [0.0, 1.0], right = [0.0, -1.0] }
max_distance = 0.15

[sources.lab_robot.obs]
topic = "/sensors/mag"
fields = ["magnetic_field.x", "magnetic_field.y"]
heading = "atan2"
compass = 8

[sources.lab_robot.continuous]
ir_front = { topic = "/sensors/ir_front", field = "range" }
mag_y = { topic = "/sensors/mag", field = "magnetic_field.y", scale = 1e6 }
"""


def _robot_log(path: Path, n_cmd: int = 12) -> dict:
    """A ROS 2 CDR log written with mcap-ros2-support's own Writer (no statemerge code)."""
    cmds = {"forward": (0.3, 0.0), "left": (0.0, 1.0), "right": (0.0, -1.0)}
    plan = ["forward", "left", "forward", "right"] * (n_cmd // 4)
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        sr = w.register_msgdef("sensor_msgs/msg/Range", ROS2_DEFINITIONS["sensor_msgs/msg/Range"])
        sm = w.register_msgdef("sensor_msgs/msg/MagneticField", ROS2_DEFINITIONS["sensor_msgs/msg/MagneticField"])
        st = w.register_msgdef("geometry_msgs/msg/Twist", ROS2_DEFINITIONS["geometry_msgs/msg/Twist"])
        t0 = 5_000_000_000
        events = []
        for k in range(n_cmd * 5):  # 20 Hz
            events.append((t0 + k * 50_000_000, 0, "/sensors/ir_front", sr, {"range": 0.2 + 0.01 * k}))
        for k in range(n_cmd * 5 // 2):  # 10 Hz, heading rotating by 10 degrees per sample
            a = math.radians(10 * k)
            events.append((t0 + k * 100_000_000 + 1, 1, "/sensors/mag", sm,
                           {"magnetic_field": {"x": 2e-5 * math.cos(a), "y": 2e-5 * math.sin(a)}}))
        for k, lab in enumerate(plan):  # 4 Hz, a little noise on the command
            lin, ang = cmds[lab]
            events.append((t0 + 20_000_000 + k * 250_000_000, 2, "/base/cmd_vel", st,
                           {"linear": {"x": lin + 0.01}, "angular": {"z": ang - 0.02}}))
        for t, _, topic, schema, msg in sorted(events, key=lambda e: (e[0], e[1])):
            w.write_message(topic, schema, msg, log_time=t, publish_time=t)
        w.finish()
    return {"plan": plan, "t0": t0}


def test_foreign_ros2_log_by_config_alone(tmp_path: Path) -> None:
    p = tmp_path / "robot.mcap"
    info = _robot_log(p)
    mapping = tomllib.loads(ROBOT_TOML)["sources"]["lab_robot"]
    res = _ingest(p, mapping)
    tr = res.trace.to_pydict()
    n = len(info["plan"])
    t_cmd = [info["t0"] + 20_000_000 + k * 250_000_000 for k in range(n)]
    assert tr["t_ns"] == t_cmd and tr["action"] == info["plan"] and tr["episode"] == [0] * n
    # sample-and-hold: IR sample k is at t0 + 50 ms k, so the one held at a command is floor((t - t0) / 50 ms)
    ir_idx = [(t - info["t0"]) // 50_000_000 for t in t_cmd]
    assert tr["ir_front"] == pytest.approx([np.float32(0.2 + 0.01 * i) for i in ir_idx])
    mag_idx = [(t - info["t0"] - 1) // 100_000_000 for t in t_cmd]
    assert tr["obs"] == [int(np.floor(10 * i / 45 + 0.5)) % 8 for i in mag_idx]
    assert tr["mag_y"] == pytest.approx([2e-5 * math.sin(math.radians(10 * i)) * 1e6 for i in mag_idx])
    rep = res.report["topics_mapped"]
    assert rep["/base/cmd_vel"]["schema"] == "geometry_msgs/msg/Twist" and rep["/base/cmd_vel"]["encoding"] == "cdr"
    assert sorted(rep["/sensors/mag"]["roles"]) == ["continuous.mag_y", "obs"]
    assert res.report["message_counts"] == {"/base/cmd_vel": n, "/sensors/ir_front": n * 5, "/sensors/mag": n * 5 // 2}
    # nearest within a tolerance instead of hold: the IR sample after the command is 30 ms away, before 20 ms
    ir_only = {"action": mapping["action"], "continuous": {"ir_front": mapping["continuous"]["ir_front"]}}
    near = _ingest(p, ir_only, align="nearest", tolerance_ms=25).trace.column("ir_front").to_pylist()
    assert near == pytest.approx(tr["ir_front"])
    with pytest.raises(McapInputError, match=r"control step at log time 5.020000000 s \(5020000000 ns\): topic "
                                             r"'/sensors/ir_front' "
                                             r"\(mapping field 'continuous.ir_front'\) has no message within 10 ms "
                                             r"\(nearest is 20 ms away\)"):
        _ingest(p, ir_only, align="nearest", tolerance_ms=10)
    # the magnetometer (10 Hz) is 30 ms from some commands: nearest picks the later sample there
    mag_near = _ingest(p, mapping, align="nearest", tolerance_ms=60).trace.column("mag_y").to_pylist()
    assert mag_near != pytest.approx(tr["mag_y"])


def test_ros2_bag_folder_and_per_file_episodes(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    bag.mkdir()
    _robot_log(bag / "bag_0.mcap")
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n"
                                       "  relative_file_paths: [bag_0.mcap]\n")
    mapping = tomllib.loads(ROBOT_TOML)["sources"]["lab_robot"]
    assert _ingest(bag, mapping).report["source"]["kind"] == "ros2bag"
    runs = tmp_path / "runs"
    runs.mkdir()
    sim = TinySim(1)
    parts = []
    for i in range(3):
        ep, t, act, obs, rew, state = sim.run(7)
        parts.append((act, obs))
        # every file restarts its clock at the same times: fine with per-file episodes
        (runs / f"run{i}.mcap").write_bytes(discrete_trace_mcap([0] * 7, t, act, obs))
    m = {**DISCRETE_MAPPING, "episode": {"per_file": True}}
    m.pop("truth")
    tr = _ingest(runs, m).trace.to_pydict()
    assert tr["episode"] == [0] * 7 + [1] * 7 + [2] * 7 and tr["step"] == list(range(7)) * 3
    assert tr["action"] == sum((a for a, _ in parts), []) and tr["obs"] == sum((o for _, o in parts), [])


def test_mapping_validation_names_the_field() -> None:
    """Every error: one line naming the field path, what was expected and what was found."""
    a = {"topic": "/a", "field": "l"}
    cases = [
        ({}, "mapping.action: required (which topic and field is the action)"),
        ([1], "mapping: expected a table, got list [1]"),
        ({"action": {"topic": "/a"}}, "mapping.action.field: required (the label field, or twist"),
        ({"action": {"topic": "/a", "feild": "x"}},
         "mapping.action.feild: not a known key (expected one of: field, fields, labels, max_distance, optional, "
         "topic, twist), got string 'x'"),
        ({"action": {"topic": 3, "field": "x"}}, "mapping.action.topic: expected a non-empty string, got integer 3"),
        ({"action": {"topic": "/a", "twist": {"go": [1.0]}}},
         "mapping.action.twist.go: expected a list of 2 numbers (for fields linear.x, angular.z), got list [1.0]"),
        ({"action": {**a, "optional": True}}, "mapping.action.optional: must be false"),
        ({"action": a, "obs": {"topic": "/o", "field": "s", "bins": [1, 0]}},
         "mapping.obs.bins: expected a non-empty list of numbers, strictly increasing, got list [1, 0]"),
        ({"action": a, "obs": [{"topic": "/o", "field": "s"}, {"topic": "/p", "field": "s", "n": 2}]},
         "mapping.obs[0].n: required when components are combined"),
        ({"action": a, "obs": [{"topic": "/o", "field": "s", "n": 2**20}, {"topic": "/p", "field": "s", "n": 2**20}]},
         "mapping.obs: expected components whose numbers of values multiply to at most 2147483647"),
        ({"action": a, "obs": {"topic": "/o", "field": "s", "symbols": ["x", "y"], "n": 3}},
         "mapping.obs.n: expected 2 (the number of symbols) or no n, got integer 3"),
        ({"action": a, "continuous": {"obs": {"topic": "/o", "field": "x"}}},
         "mapping.continuous.obs: expected a column name"),
        ({"action": a, "continuous": {"x": {"topic": "/o", "field": "x", "clip": [2, 1]}}},
         "mapping.continuous.x.clip: expected [lo, hi] with lo <= hi, got list [2.0, 1.0]"),
        ({"action": a, "control": {"topic": "/a", "period_ms": 10}},
         "mapping.control: expected exactly one of topic, period_ms, got a table with keys ['period_ms', 'topic']"),
        ({"action": a, "control": {"period_ms": float("nan")}},
         "mapping.control.period_ms: expected a finite number > 0, got number nan"),
        ({"action": a, "obs": {"topic": "/o", "field": "h", "compass": 1}},
         "mapping.obs.compass: expected an integer >= 2, got integer 1"),
        ({"action": a, "obs": {"topic": "/o", "field": "h", "compass": True}},
         "mapping.obs.compass: expected an integer >= 2, got boolean True"),
        ({"action": a, "episode": {"field": "e"}}, "mapping.episode.field: only applies with topic"),
        ({"action": a, "obs": {"topic": "/o", "field": "s", "symbols": ["x" * 5000]}, "reward": 3},
         "mapping.reward: expected a table, got integer 3"),
        ({"action": a, "truth": {"t_ns": {"topic": "/t", "field": "x"}}}, "mapping.truth.t_ns: expected a column name"),
    ]
    for m, text in cases:
        with pytest.raises(MappingError) as ei:
            validate_mapping(m)
        msg = str(ei.value)
        assert text in msg and "\n" not in msg and len(msg) < 300, (m, msg)
        assert isinstance(ei.value, ValueError)  # so Param(check=) reports it as a parameter error
    validate_mapping(DISCRETE_MAPPING)
    validate_mapping(tomllib.loads(ROBOT_TOML)["sources"]["lab_robot"])


def test_heading_typo_blames_heading_with_balanced_quotes() -> None:
    """The `heading` typo: the error names obs.heading (not obs.fields), and survives the stage's
    parameter wrapping with its quotes balanced."""
    from statemerge.pipeline.params import Param

    m = tomllib.loads(ROBOT_TOML)["sources"]["lab_robot"]
    m["obs"]["heading"] = "atan"
    with pytest.raises(MappingError, match=r"^mapping.obs.heading: expected one of 'atan2', got string 'atan'$"):
        validate_mapping(m)
    from statemerge.datasets.mapping import check_mapping
    from statemerge.pipeline.errors import ParamError

    with pytest.raises(ParamError) as ei:
        Param("mapping", dict, default={}, check=check_mapping).validate(m, "ingest")
    msg = str(ei.value)
    # the reason quotes the bad value itself, so the wrapper adds no second "(got ...)"
    assert msg == "stage 'ingest': parameter 'mapping': mapping.obs.heading: expected one of 'atan2', got string 'atan'"
    assert msg.count("'") % 2 == 0, msg
    # and a heading given without the fields it reads blames the heading too
    m["obs"] = {"topic": "/m", "field": "yaw", "heading": "atan2", "compass": 8}
    with pytest.raises(MappingError, match=r"mapping.obs.heading: needs fields = \[x, y\] beside it"):
        validate_mapping(m)


# --- bad inputs -------------------------------------------------------------------------------

def _small_log(**over) -> bytes:
    w = McapLogWriter()
    w.json_channel("/percept", PERCEPT_SCHEMA)
    w.json_channel("/action", ACTION_SCHEMA)
    w.ros2_channel("/ir", "sensor_msgs/msg/Range")
    for k in range(6):
        t = over.get("times", list(range(10, 70, 10)))[k] * 1_000_000
        w.write("/percept", t, {"symbol": over.get("symbols", [0, 1, 2, 1, 0, 1])[k]})
        w.write("/ir", t, {"range": over.get("ranges", [0.5] * 6)[k]})
        w.write("/action", t, {"label": over.get("labels", ["go", "stop"] * 3)[k]})
    return w.finish()


MAP = {"action": {"topic": "/action", "field": "label", "labels": ["go", "stop"]},
       "obs": {"topic": "/percept", "field": "symbol"},
       "continuous": {"ir": {"topic": "/ir", "field": "range"}}}


def test_good_small_log(tmp_path: Path) -> None:
    tr = _ingest(_write(tmp_path, _small_log()), MAP).trace.to_pydict()
    assert tr["action"] == ["go", "stop"] * 3 and tr["obs"] == [0, 1, 2, 1, 0, 1]
    assert tr["ir"] == pytest.approx([0.5] * 6) and tr["reward"] == [None] * 6


def test_missing_topic(tmp_path: Path) -> None:
    p = _write(tmp_path, _small_log())
    m = {**MAP, "continuous": {"ir": {"topic": "/ir_front", "field": "range"}}}
    with pytest.raises(MissingTopicError) as ei:
        _ingest(p, m)
    assert str(ei.value) == (f"{p}: topic '/ir_front' (mapping field 'continuous.ir.topic') has no messages in "
                             f"the log; topics present: '/action' (6 msgs), '/ir' (6 msgs), '/percept' (6 msgs)")
    m = {**MAP, "continuous": {"ir": {"topic": "/ir_front", "field": "range", "optional": True}}}
    assert "ir" not in _ingest(p, m).trace.column_names


def test_missing_field(tmp_path: Path) -> None:
    p = _write(tmp_path, _small_log())
    with pytest.raises(MissingFieldError, match=r"topic '/ir': field 'rnage' not found in the "
                                                r"'sensor_msgs/msg/Range' message at log time 0.010000000 s "
                                                r"\(10000000 ns\) \(message 2 of 18 in the chunk at byte offset "
                                                r"\d+\); its fields"):
        _ingest(p, {**MAP, "continuous": {"ir": {"topic": "/ir", "field": "rnage"}}})


def test_undecodable_message(tmp_path: Path) -> None:
    w = McapLogWriter()
    w.json_channel("/action", ACTION_SCHEMA)
    w.json_channel("/percept", PERCEPT_SCHEMA)
    w.write("/percept", 5, {"symbol": 1})
    w.write("/action", 5, {"label": "go"})
    w.write_raw("/action", 7, b"{not json")
    p = _write(tmp_path, w.finish())
    with pytest.raises(UndecodableMessageError) as ei:
        _ingest(p, MAP | {"continuous": {}})
    msg = str(ei.value)
    assert msg.startswith(f"{p}: topic '/action': message at log time 0.000000007 s (7 ns) (message 3 of 3 in the "
                          f"chunk at byte offset ")
    assert "cannot be decoded as 'statemerge/Action' ('json'): JSONDecodeError" in msg and "\n" not in msg
    # a CDR message too short for its schema
    w = McapLogWriter()
    w.ros2_channel("/cmd", "geometry_msgs/msg/Twist")
    w.json_channel("/action", ACTION_SCHEMA)
    w.write("/action", 5, {"label": "go"})
    w.write_raw("/cmd", 9, b"\x00\x01\x00\x00\x01")
    p = _write(tmp_path, w.finish(), "cdr.mcap")
    with pytest.raises(UndecodableMessageError, match=r"topic '/cmd': message at log time 0.000000009 s \(9 ns\) "
                                                      r".* cannot be decoded as 'geometry_msgs/msg/Twist' \('cdr'\)"):
        _ingest(p, {"action": {"topic": "/action", "field": "label"},
                    "continuous": {"vx": {"topic": "/cmd", "field": "linear.x"}}})


def test_time_going_backwards(tmp_path: Path) -> None:
    p = _write(tmp_path, _small_log(times=[10, 20, 30, 25, 40, 50]))
    with pytest.raises(TimeBackwardsError) as ei:
        _ingest(p, MAP)
    # readable times, and the message's place inside the chunk (not just the chunk's offset)
    assert "log time goes backwards at message 12 of 18 in the chunk at byte offset 35" in str(ei.value)
    assert "0.025000000 s (25000000 ns) after 0.030000000 s (30000000 ns) (at message 9 of 18" in str(ei.value)
    assert str(p) in str(ei.value)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_nan_or_inf_reading(tmp_path: Path, bad: float) -> None:
    p = _write(tmp_path, _small_log(ranges=[0.5, 0.5, 0.5, 0.5, bad, 0.5]))
    with pytest.raises(BadReadingError) as ei:
        _ingest(p, MAP)
    assert f"{p}: topic '/ir': message at log time 0.050000000 s (50000000 ns) (message 14 of 18 in" in str(ei.value)
    assert f"field 'range' (continuous.ir) is {bad}, not a finite reading" in str(ei.value)
    if bad > 0:  # clip turns +inf (a range sensor's "nothing seen") into the maximum
        m = {**MAP, "continuous": {"ir": {"topic": "/ir", "field": "range", "clip": [0.0, 2.0]}}}
        assert _ingest(p, m).trace.column("ir").to_pylist()[4] == 2.0


def test_unknown_action_label(tmp_path: Path) -> None:
    p = _write(tmp_path, _small_log(labels=["go", "stop", "go", "jump", "go", "stop"]))
    with pytest.raises(UnknownActionError) as ei:
        _ingest(p, MAP)
    assert f"{p}: topic '/action': message at log time 0.040000000 s (40000000 ns) (message 12 of 18" in str(ei.value)
    assert "unknown action label 'jump' in field 'label'; known labels: ['go', 'stop']" in str(ei.value)
    # without a labels list every label is accepted, in sorted dictionary order
    m = {**MAP, "action": {"topic": "/action", "field": "label"}}
    tr = _ingest(p, m).trace
    assert tr.column("action").chunk(0).dictionary.to_pylist() == ["go", "jump", "stop"]


def test_twist_too_far_from_any_command(tmp_path: Path) -> None:
    p = tmp_path / "robot.mcap"
    _robot_log(p)
    m = tomllib.loads(ROBOT_TOML)["sources"]["lab_robot"]
    m["action"]["max_distance"] = 0.01
    with pytest.raises(UnknownActionError, match=r"topic '/base/cmd_vel': message at log time 5.020000000 s .*"
                                                 r"nearest named command 'forward' is 0.0224 away"):
        _ingest(p, m)


def test_symbol_outside_range_and_sensor_missing_at_step(tmp_path: Path) -> None:
    p = _write(tmp_path, _small_log(symbols=[0, 1, 2, 1, 7, 1]))
    with pytest.raises(BadReadingError, match=r"field 'symbol' \(obs\) has symbol 7, not in 0..2"):
        _ingest(p, {**MAP, "obs": {"topic": "/percept", "field": "symbol", "n": 3}})
    w = McapLogWriter()
    w.json_channel("/action", ACTION_SCHEMA)
    w.json_channel("/percept", PERCEPT_SCHEMA)
    w.write("/action", 10, {"label": "go"})
    w.write("/percept", 20, {"symbol": 0})
    w.write("/action", 30, {"label": "go"})
    p = _write(tmp_path, w.finish(), "late.mcap")
    with pytest.raises(McapInputError, match=r"control step at log time 0.000000010 s \(10 ns\): topic '/percept' "
                                             r"\(mapping field 'obs'\) has no message at or before this step \(its "
                                             r"first message is at 0.000000020 s \(20 ns\)\)"):
        _ingest(p, MAP | {"continuous": {}})


def test_recover_keeps_the_prefix_of_the_trace(tmp_path: Path) -> None:
    ep, t, act, obs, rew, state = TinySim(5).run(300)
    data = discrete_trace_mcap(ep, t, act, obs, rew, state=state, compression="none")
    full = _ingest(_write(tmp_path, data, "full.mcap"), DISCRETE_MAPPING)
    p = _write(tmp_path, data[: len(data) // 3], "cut.mcap")
    with pytest.raises(TruncatedMcapError, match="recover = true"):
        _ingest(p, DISCRETE_MAPPING)
    res = _ingest(p, DISCRETE_MAPPING, recover=True)
    k = res.trace.num_rows
    assert 0 < k < 300
    assert res.trace.equals(full.trace.slice(0, k))
    lost = res.report["lost"]
    assert len(lost) == 1 and lost[0]["kind"] == "truncated" and lost[0]["bytes_lost"] > 0
    assert lost[0]["messages_lost"] is None  # the summary went with the tail


def test_protobuf_log_with_combined_obs_and_period_steps(tmp_path: Path) -> None:
    """Protobuf channels (well-known wrapper types), a 2-component observation, a fixed control period."""
    from google.protobuf.wrappers_pb2 import DoubleValue, Int32Value, StringValue
    from mcap_protobuf.writer import Writer as PbWriter

    p = tmp_path / "pb.mcap"
    with open(p, "wb") as f:
        w = PbWriter(f)
        for k in range(10):
            t = 10**9 + k * 100_000_000
            w.write_message("/bump", Int32Value(value=k % 2), log_time=t, publish_time=t)
            w.write_message("/light", StringValue(value=["dark", "dim", "bright"][k % 3]), log_time=t, publish_time=t)
            w.write_message("/sonar", DoubleValue(value=0.1 * k), log_time=t, publish_time=t)
            if k % 2 == 0:  # the command is logged at 5 Hz only, the control period is 100 ms
                w.write_message("/cmd", StringValue(value=["go", "turn"][k // 2 % 2]), log_time=t, publish_time=t)
        w.finish()
    m = {"action": {"topic": "/cmd", "field": "value"}, "control": {"period_ms": 100},
         "obs": [{"topic": "/bump", "field": "value", "n": 2},
                 {"topic": "/light", "field": "value", "symbols": ["dark", "dim", "bright"]}],
         "continuous": {"sonar": {"topic": "/sonar", "field": "value", "bins_unused": 1}}}
    with pytest.raises(MappingError, match="mapping.continuous.sonar.bins_unused: not a known key"):
        validate_mapping(m)
    m["continuous"]["sonar"].pop("bins_unused")
    res = _ingest(p, m)
    tr = res.trace.to_pydict()
    assert len(tr["t_ns"]) == 9  # 1.0 s .. 1.8 s: from the first to the last command
    assert tr["action"] == [["go", "turn"][k // 2 % 2] for k in range(9)]  # held between commands
    assert tr["obs"] == [k % 2 + 2 * (k % 3) for k in range(9)]  # mixed radix: bump + 2 * light
    assert tr["sonar"] == pytest.approx([0.1 * k for k in range(9)])
    assert res.report["topics_mapped"]["/sonar"]["encoding"] == "protobuf"
    assert res.report["topics_mapped"]["/sonar"]["schema"] == "google.protobuf.DoubleValue"


def test_recover_counts_lost_messages_when_the_summary_survives(tmp_path: Path) -> None:
    w = McapLogWriter(compression="none", chunk_size=2000)
    w.json_channel("/percept", PERCEPT_SCHEMA)
    w.json_channel("/action", ACTION_SCHEMA)
    for k in range(200):
        w.write("/percept", 1000 * k, {"symbol": k % 3})
        w.write("/action", 1000 * k, {"label": "go"})
    data = bytearray(w.finish())
    p = _write(tmp_path, bytes(data), "ok.mcap")
    from statemerge.datasets.mcap_io import iter_blocks

    chunk_offsets = [blk.offset for blk in iter_blocks(p) if blk.chunk]
    assert len(chunk_offsets) > 4
    data[chunk_offsets[3] + 9 + 40 + 100] ^= 0x55  # a flipped byte in the 4th chunk's records
    p = _write(tmp_path, bytes(data), "flipped.mcap")
    with pytest.raises(McapInputError, match=f"the chunk at byte offset {chunk_offsets[3]} cannot be read"):
        _ingest(p, MAP | {"continuous": {}, "action": {"topic": "/action", "field": "label"}})
    res = _ingest(p, MAP | {"continuous": {}, "action": {"topic": "/action", "field": "label"}}, recover=True)
    (lost,) = res.report["lost"]
    kept = sum(res.report["message_counts"].values())
    assert lost["kind"] == "corrupt" and lost["messages_lost"] == 400 - kept > 0
    assert res.trace.num_rows == res.report["message_counts"]["/action"]
