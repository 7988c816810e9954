"""The wall-following source stage: MCAP log -> ingest round trip, truth kept out of the log, config."""

import tomllib
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from statemerge.datasets.mapping import ingest_source
from statemerge.datasets.mcap_io import resolve_source
from statemerge.datasets.wallfollow import COMMANDS, WORLDS, simulate
from statemerge.stages.wallfollow_sim import WALLFOLLOW_MAPPING, wallfollow_sim

CONFIG = tomllib.loads((Path(__file__).resolve().parents[1] / "experiments" / "perimeter.toml").read_text())
PARAMS = dict(world="office3", worlds=CONFIG["worlds"]["wallfollow"], speed="v13", steps=250, seed=3,
              start_arc_m=1.0, d_w_cm=15.0, d_f_cm=40.0, compass_distortion_deg=25.0, compass_noise_deg=2.0,
              wheel_noise=0.03, slip=0.02)


def test_config_mapping_and_worlds_match_the_code():
    assert CONFIG["sources"]["wallfollow"] == WALLFOLLOW_MAPPING
    for name, w in CONFIG["worlds"]["wallfollow"].items():
        assert [tuple(v) for v in w["vertices"]] == list(WORLDS[name].vertices)
        assert w["field_seed"] == WORLDS[name].field_seed


def test_log_round_trip_through_ingest(tmp_path):
    out = wallfollow_sim.func(**PARAMS)
    p = tmp_path / "run.mcap"
    p.write_bytes(out["log"])
    res = ingest_source(resolve_source(p), CONFIG["sources"]["wallfollow"])
    sim = simulate("office3", 250, seed=3, speed="v13", start_arc_m=1.0)
    tr = res.trace
    assert np.array_equal(tr.column("obs").to_numpy(), sim.compass)
    assert tr.column("action").to_pylist() == [COMMANDS[c] for c in sim.command]
    for k in range(3):
        assert np.allclose(tr.column(f"ir{k + 1}").to_numpy(), sim.ir[:, k] / 100.0, atol=1e-6)
    truth = out["truth"]
    assert np.array_equal(truth["t_ns"].to_numpy(), tr.column("t_ns").to_numpy())
    assert np.allclose(truth["arc_m"].to_numpy(), sim.arc_m)
    assert abs(truth["arc_m"][0] - 1.0) < 1e-6          # starts at start_arc_m


def test_log_is_deterministic_and_holds_no_truth(tmp_path):
    a = wallfollow_sim.func(**PARAMS)["log"]
    b = wallfollow_sim.func(**PARAMS)["log"]
    assert a == b
    p = tmp_path / "run.mcap"
    p.write_bytes(a)
    with open(p, "rb") as f:
        summary = make_reader(f).get_summary()
    topics = sorted(c.topic for c in summary.channels.values())
    assert topics == ["/action", "/cmd_vel", "/imu/mag", "/ir/front", "/ir/right_front", "/ir/right_rear"]
    schemas = {s.name for s in summary.schemas.values()}
    assert {"sensor_msgs/msg/Range", "sensor_msgs/msg/MagneticField", "geometry_msgs/msg/Twist"} <= schemas
