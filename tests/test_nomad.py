"""The infrared grid robot's simulator: geometry against closed-form distances, blocked moves, the worlds' states
and aliasing, bad world configs, and the MCAP log through ingest."""

from __future__ import annotations

import math
import textwrap
import tomllib
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from statemerge.datasets.mapping import ingest_source
from statemerge.datasets.mcap_io import resolve_source
from statemerge.datasets.nomad import (
    ACTIONS,
    FORWARD,
    IR_TOPICS,
    LEFT,
    NOMAD_MAPPING,
    WORLDS,
    NomadSim,
    RobotParams,
    WorldError,
    explore,
    ray_cast,
    world_from_dict,
)
from statemerge.pipeline.cli import main
from statemerge.stages.nomad_sim import nomad_sim

REPO = Path(__file__).resolve().parents[1]
CONFIG = tomllib.loads((REPO / "experiments" / "nomad.toml").read_text())
A = world_from_dict("A", WORLDS["A"])
B = world_from_dict("B", WORLDS["B"])
EXACT = RobotParams().noise_free()


def readings(world, poses, robot=EXACT):
    sim = NomadSim(world, len(poses), 0, robot)
    p = np.asarray(poses, dtype=float)
    sim.place(p[:, 0], p[:, 1], p[:, 2])
    return sim.read()


def rectangle_reading(x, y, heading_deg, w, h, r=9.0, rng=36.0):
    """Closed form for an empty w x h rectangle: per sensor, the distance from the centre along the ray to the
    nearest side, minus the ring radius, capped at the range."""
    out = []
    for i in range(16):
        phi = math.radians(heading_deg + 22.5 * i)
        c, s = math.cos(phi), math.sin(phi)
        t = min([(w - x) / c if c > 1e-12 else math.inf, -x / c if c < -1e-12 else math.inf,
                 (h - y) / s if s > 1e-12 else math.inf, -y / s if s < -1e-12 else math.inf])
        out.append(min(t - r, rng))
    return np.array(out)


def test_config_worlds_and_mapping_match_the_code():
    assert {k: {kk: vv for kk, vv in v.items() if kk != "description"}
            for k, v in CONFIG["worlds"]["nomad"].items()} == WORLDS
    assert CONFIG["sources"]["nomad"] == NOMAD_MAPPING


def test_readings_at_known_poses_match_the_closed_form():
    box = world_from_dict("box", {"vertices": [[0, 0], [80, 0], [80, 60], [0, 60]], "start": [40, 30, 0]})
    rng = np.random.default_rng(3)
    poses = np.column_stack([rng.uniform(12, 68, 20), rng.uniform(12, 48, 20), rng.uniform(0, 360, 20)])
    got = readings(box, poses)
    want = np.array([rectangle_reading(x, y, h, 80, 60) for x, y, h in poses])
    np.testing.assert_allclose(got, want, atol=1e-9)
    # World A at the start, facing east: front saturated (66 in away), back, left and right walls 16 in away
    r = readings(A, [[25, 25, 0]])[0]
    assert r[0] == 36.0 and r[4] == pytest.approx(16.0) and r[8] == pytest.approx(16.0) and r[12] == pytest.approx(16)
    # the chamfer x + y = 138: from (75, 25) the 45-degree ray meets it (138 - 100) / sqrt(2) in from the centre
    r = readings(A, [[75, 25, 0]])[0]
    assert r[2] == pytest.approx(38 / math.sqrt(2) - 9.0)
    assert readings(A, [[25, 25, 180]])[0][14] == pytest.approx(25 * math.sqrt(2) - 9.0)  # unchamfered corner


def test_ray_cast_is_the_per_ray_loop_vectorised():
    rng = np.random.default_rng(0)
    origin = rng.uniform(5, 70, size=(4, 7, 2))
    angle = rng.uniform(0, 2 * math.pi, size=(4, 7))
    got = ray_cast(origin, angle, B.seg_a, B.seg_b)
    for i in range(4):
        for j in range(7):
            best = math.inf
            d = (math.cos(angle[i, j]), math.sin(angle[i, j]))
            for a, b in zip(B.seg_a, B.seg_b):      # solve origin + t d = a + u (b - a)
                e = b - a
                den = d[0] * e[1] - d[1] * e[0]
                if abs(den) < 1e-12:
                    continue
                w = a - origin[i, j]
                t = (w[0] * e[1] - w[1] * e[0]) / den
                u = (w[0] * d[1] - w[1] * d[0]) / den
                if t >= 0 and 0 <= u <= 1:
                    best = min(best, t)
            assert got[i, j] == pytest.approx(best)


def test_world_a_aliasing_as_in_the_thesis():
    r = readings(A, [[50, 25, 0], [50, 25, 180], [50, 25, 90], [50, 25, 270]])
    np.testing.assert_allclose(r[0], r[1], atol=1e-9)
    np.testing.assert_allclose(r[2], r[3], atol=1e-9)
    assert np.abs(r[0] - r[2]).max() > 5
    # the feature tells the left position from the right one at every pair of headings
    left = readings(A, [[25, 25, h] for h in (0, 90, 180, 270)])
    right = readings(A, [[75, 25, h] for h in (0, 90, 180, 270)])
    assert min(np.abs(a - b).max() for a in left for b in right) > 5


def test_grids_of_the_two_worlds():
    assert A.n_states == 12 and B.n_states == 28
    assert sorted({(x, y) for x, y, _ in A.states}) == [(25, 25), (50, 25), (75, 25)]
    assert A.labels[A.goal_state] == "(25,25,0)" and A.start_state == A.goal_state
    assert len({(x, y) for x, y, _ in B.states}) == 7
    # the noise-free successor table: forward from (25,25,0) reaches (50,25,0); facing north is blocked
    s = A.labels.index("(25,25,0)")
    assert A.labels[A.next_state[FORWARD, s]] == "(50,25,0)"
    n = A.labels.index("(25,25,90)")
    assert A.next_state[FORWARD, n] == n and A.labels[A.next_state[LEFT, s]] == "(25,25,90)"


def test_a_blocked_move_returns_the_robot_to_its_start():
    sim = NomadSim(A, 3, seed=5)                       # with the default actuation noise
    sim.place([25, 75, 25], [25, 25, 25], [90, 0, 0])  # north into the wall, east into the wall, free
    x0, y0, h0 = sim.x.copy(), sim.y.copy(), sim.heading.copy()
    blocked = sim.step([FORWARD, FORWARD, FORWARD])
    assert blocked.tolist() == [True, True, False]
    assert sim.x[:2].tolist() == x0[:2].tolist() and sim.y[:2].tolist() == y0[:2].tolist()
    assert sim.heading.tolist() == h0.tolist()
    assert abs(sim.x[2] - 50.0) < 0.1 and sim.states()[2] == A.labels.index("(50,25,0)")
    # a path that crosses a thin obstacle is blocked even though the end point is free
    w = world_from_dict("post", {"vertices": [[0, 0], [50, 0], [50, 80], [0, 80]], "start": [25, 25, 90],
                                 "obstacles": [[[24, 36], [26, 36], [26, 37], [24, 37]]]})
    s = NomadSim(w, 1, robot=EXACT)
    assert s.step([FORWARD]).tolist() == [True] and s.y[0] == 25.0


def test_actuation_noise_and_drift():
    sim = NomadSim(A, 2000, seed=1)
    sim.step(np.full(2000, LEFT))
    assert np.std(sim.heading - 90.0) == pytest.approx(0.1, rel=0.1)
    run = explore(A, 200, seed=0)
    assert run.state.tolist() == A.state_of(run.x_in, run.y_in, run.heading_deg)[0].tolist()
    assert 0 < run.pos_err_in.max() < 5                # drift accumulates, but stays near the grid
    assert np.array_equal(run.ir, explore(A, 200, seed=0).ir)


@pytest.mark.parametrize("table, needle", [
    ({"vertices": [[0, 0], [50, 50], [50, 0], [0, 50]], "start": [25, 10, 0]}, "not simple"),
    ({"vertices": [[0, 0], [60, 0], [60, 60], [60, 0], [0, 60]], "start": [20, 20, 0]}, "not simple"),
    ({"vertices": [[0, 0], [100, 0]], "start": [25, 25, 0]}, "not closed"),
    ({"vertices": [[0, 0], [50, 0], [100, 0]], "start": [25, 25, 0]}, "not closed"),
    ({"vertices": [[0, 0], [100, 0], [100, 50], [0, 50]], "start": [5, 25, 0]}, "inside a wall"),
    ({"vertices": [[0, 0], [100, 0], [100, 50], [0, 50]], "start": [150, 25, 0]}, "inside a wall"),
    ({"vertices": [[0, 0], [100, 0], [100, 50], [0, 50]], "start": [25, 25, 0], "goal": [30, 25, 0]},
     "not a pose reachable"),
    ({"vertices": [[0, 0], [100, 0], [100, 50], [0, 50]], "start": [25, 25]}, "expected [x_in, y_in, heading_deg]"),
    ({"vertices": [[0, 0], [100, 0], [100, 50], [0, 50]], "start": [25, 25, 0], "walls": []}, "not a known key"),
])
def test_bad_worlds_get_a_one_line_error(table, needle):
    with pytest.raises(WorldError) as exc:
        world_from_dict("bad", table)
    msg = str(exc.value)
    assert needle in msg and msg.startswith("worlds.bad") and "\n" not in msg


def test_bad_world_in_config_exits_2_with_one_line(tmp_path, capsys):
    (tmp_path / "pipeline.toml").write_text(textwrap.dedent("""
        [pipeline]
        registry = ["statemerge.registry"]
        [worlds.nomad.bowtie]
        vertices = [[0, 0], [50, 50], [50, 0], [0, 50]]
        start = [25, 10, 0]
        [experiments.bad.nodes.sim]
        stage = "nomad_sim"
        params = { world = "bowtie", worlds = "@worlds.nomad", steps = 5 }
        """))
    with pytest.raises(SystemExit) as exc:
        main(["--config", str(tmp_path / "pipeline.toml"), "--store", str(tmp_path / "s"), "run", "bad", "-q"])
    out = capsys.readouterr()
    assert exc.value.code == 2, out
    lines = [ln for ln in (out.out + out.err).splitlines() if ln.strip()]
    assert len(lines) == 1 and "worlds.bowtie.vertices: the polygon is not simple" in lines[0], lines
    assert not any((tmp_path / "s").glob("nomad_sim/*/manifest.json"))


def test_log_round_trips_through_ingest_and_holds_no_truth(tmp_path):
    params = dict(world="A", worlds=CONFIG["worlds"]["nomad"], steps=40, seed=3, radius_in=9.0, ir_range_in=36.0,
                  ir_noise_in=0.1, trans_noise_in=0.01, rot_noise_deg=0.1)
    out = nomad_sim.func(**params)
    assert out["log"] == nomad_sim.func(**params)["log"]
    p = tmp_path / "run.mcap"
    p.write_bytes(out["log"])
    with open(p, "rb") as f:
        summary = make_reader(f).get_summary()
    assert sorted(c.topic for c in summary.channels.values()) == sorted([*IR_TOPICS, "/action"])
    assert {s.name for s in summary.schemas.values()} == {"sensor_msgs/msg/Range", "statemerge/Action"}
    tr = ingest_source(resolve_source(p), CONFIG["sources"]["nomad"]).trace
    run = explore(world_from_dict("A", WORLDS["A"]), 40, seed=3)
    ir = np.column_stack([tr.column(f"ir{i:02d}").to_numpy() for i in range(16)])
    np.testing.assert_allclose(ir, run.ir, atol=1e-5)          # float32 metres in the log
    assert (ir[run.ir == 36.0] == 36.0).all()                  # +inf beyond range, clipped back to 36 in
    assert tr.column("action").to_pylist() == [ACTIONS[a] for a in run.action]
    assert out["truth"]["state"].to_list() == run.state.tolist()
    assert out["truth"]["t_ns"].to_list() == tr.column("t_ns").to_pylist()


def test_numba_and_numpy_backends_agree():
    rng = np.random.default_rng(2)
    poses = np.column_stack([rng.uniform(10, 40, 30), rng.uniform(10, 90, 30), rng.uniform(0, 360, 30)])
    fast, ref = NomadSim(B, 30, seed=9), NomadSim(B, 30, seed=9, backend="numpy")
    for sim in (fast, ref):
        sim.place(poses[:, 0], poses[:, 1], poses[:, 2])
    np.testing.assert_allclose(fast.distances(), ref.distances(), rtol=1e-12, atol=1e-9)
    for _ in range(20):
        acts = rng.integers(-1, 3, size=30)
        np.testing.assert_allclose(fast.read(), ref.read(), atol=1e-9)
        assert fast.step(acts).tolist() == ref.step(acts).tolist()
        np.testing.assert_allclose(np.column_stack([fast.x, fast.y, fast.heading]),
                                   np.column_stack([ref.x, ref.y, ref.heading]), atol=1e-9)
