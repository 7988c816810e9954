"""Wall-following simulator: WALLFOLLOW decisions, sensors, compass, closed loop, determinism."""

import math

import numpy as np
import pytest

from statemerge.datasets.wallfollow import (
    COMMANDS,
    RobotParams,
    WallFollowEnv,
    World,
    compass_symbol,
    project_arc,
    reference_contour,
    simulate,
    wallfollow,
)


@pytest.mark.parametrize("ir, expected", [
    ((39.9, 15.0, 15.0), "TurnHardLeft"),    # obstacle ahead beats everything
    ((10.0, 80.0, 10.0), "TurnHardLeft"),
    ((40.0, 30.0, 20.0), "TurnRight"),       # IR1 == D_f is not < D_f; too far, angled away
    ((80.0, 20.0, 18.0), "TurnRight"),
    ((80.0, 18.0, 20.0), "MoveStraight"),    # too far but already angled towards the wall
    ((80.0, 14.0, 12.0), "MoveStraight"),    # too close but already angled away
    ((80.0, 12.0, 14.0), "TurnLeft"),        # too close, angled towards the wall
    ((80.0, 16.0, 14.0), "MoveStraight"),    # d == D_w exactly: the "else" branch (d <= D_w)
    ((80.0, 15.0, 15.0), "TurnLeft"),        # d == D_w and IR2 == IR3
])
def test_wallfollow_decisions(ir, expected):
    assert wallfollow(*ir, d_w=15.0, d_f=40.0) == expected


def test_wallfollow_uses_given_thresholds():
    assert wallfollow(50.0, 30.0, 30.0, d_w=15.0, d_f=60.0) == "TurnHardLeft"
    assert wallfollow(80.0, 30.0, 28.0, d_w=35.0, d_f=40.0) == "MoveStraight"


def test_compass_bins():
    assert compass_symbol(0.0) == 0
    assert compass_symbol(22.4) == 0
    assert compass_symbol(22.6) == 1
    assert compass_symbol(90.0) == 2
    assert compass_symbol(337.4) == 7
    assert compass_symbol(337.6) == 0
    assert list(compass_symbol(np.array([180.0, 225.0, -45.0]))) == [4, 5, 7]


SQUARE = World("square", ((0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0)), field_seed=1)


def test_reference_contour_square_and_protrusion():
    c = reference_contour(SQUARE.array(), 0.2)
    _, perim = project_arc(c[:1], c)
    assert perim == pytest.approx(4 * 1.6)
    # an L-shaped room: the protruding corner is rounded with a quarter circle of radius 0.2
    L_room = np.array([(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)], float)
    c = reference_contour(L_room, 0.2, arc_step=0.001)
    _, perim = project_arc(c[:1], c)
    straight = 1.6 + 0.6 + 0.8 + 0.8 + 0.6 + 1.6  # offset edges between mitres / arc ends
    assert perim == pytest.approx(straight + 0.5 * math.pi * 0.2, abs=1e-4)


def test_filleted_room_corners_and_continuous_projection():
    # square room, offset 0.2: each 90-degree room corner becomes a quarter circle of radius r
    r = 0.1
    c = reference_contour(SQUARE.array(), 0.2, arc_step=0.001, corner_radius=r)
    _, perim = project_arc(c[:1], c)
    assert perim == pytest.approx(4 * (1.6 - 2 * r) + 2 * math.pi * r, abs=1e-4)
    # the tangent length is clipped to half of each straight stretch
    c = reference_contour(SQUARE.array(), 0.2, arc_step=0.001, corner_radius=5.0)
    _, perim = project_arc(c[:1], c)
    assert perim == pytest.approx(2 * math.pi * 0.8, abs=1e-3)
    # a path that cuts the room corner whose mitre is at (1.8, 0.2), as the robot does: 12 cm inside
    # the offset lines, rounded with radius 0.2 (18 cm from both lines on the bisector), 1 cm apart
    ds = 0.01
    ang = np.arange(-np.pi / 2, 0.0, ds / 0.2)
    path = np.concatenate([
        np.stack([np.arange(1.0, 1.48, ds), np.full(48, 0.32)], axis=1),
        np.stack([1.48 + 0.2 * np.cos(ang), 0.52 + 0.2 * np.sin(ang)], axis=1),
        np.stack([np.full(48, 1.68), np.arange(0.52, 1.0, ds)], axis=1),
    ])
    mitred = reference_contour(SQUARE.array(), 0.2)
    round_ = reference_contour(SQUARE.array(), 0.2, corner_radius=0.26)
    jump = {}
    for name, cont in (("mitred", mitred), ("round", round_)):
        arc, p = project_arc(path, cont)
        d = (np.diff(arc) + p / 2) % p - p / 2
        assert np.all(d >= -1e-9)                       # never backwards
        jump[name] = d.max()
    assert jump["mitred"] > 0.3                         # the defect: a jump of 2 x 18 cm in one 1 cm move
    assert jump["round"] < 5 * ds                      # continuous (faster inside the fillet: ratio of radii)


def test_ir_noise_grows_with_distance_and_range_is_limited():
    robot = RobotParams(compass_noise_deg=0.0)
    env = WallFollowEnv(SQUARE, "v9", robot)
    env.reset(seed=3)
    # facing the east wall (x = 2) from x = 1.5 - ir1_forward: IR1 sees 50 cm
    x0 = 2.0 - 0.5 - robot.ir1_forward
    near = np.array([env.place(x0, 1.0, 0.0).ir1 for _ in range(3000)])
    assert near.mean() == pytest.approx(50.0, abs=0.3)
    assert near.std() == pytest.approx(2.0 + 3.0 * 0.5 / 0.8, rel=0.08)
    x1 = 2.0 - 0.15 - robot.ir1_forward
    close = np.array([env.place(x1, 1.0, 0.0).ir1 for _ in range(3000)])
    assert close.std() < near.std()
    # beyond the limited range the reading saturates at the maximum
    far = env.place(0.3, 1.0, 0.0).ir1
    assert far == pytest.approx(80.0)


def test_side_sensors_are_measured_from_the_right_wheel():
    robot = RobotParams()
    env = WallFollowEnv(SQUARE, "v9", robot)
    env.reset(seed=0)
    # heading west (pi) along the north wall y = 2: the right side faces north
    y = 2.0 - 0.25 - robot.ir_side_offset
    r = np.array([[rd.ir2, rd.ir3] for rd in (env.place(1.0, y, math.pi) for _ in range(2000))])
    assert r.mean(axis=0) == pytest.approx([25.0, 25.0], abs=0.3)


def test_compass_is_repeatable_at_a_place_but_distorted():
    env = WallFollowEnv(SQUARE, "v9", RobotParams(compass_noise_deg=0.0, compass_distortion_deg=30.0))
    env.reset(0)
    f = [env.place(0.4, 0.4, 0.3).field_deg for _ in range(3)]
    assert f[0] == f[1] == f[2]
    bearings = np.array([env.place(x, 0.3, 0.0).field_deg for x in np.linspace(0.3, 1.7, 30)])
    dev = (bearings - 90.0 + 180.0) % 360.0 - 180.0   # heading east = bearing 90 without distortion
    assert np.abs(dev).max() > 3.0                      # spatially varying ...
    assert np.abs(dev).max() <= 30.0 + 1e-9             # ... bounded by the amplitude
    assert np.all(np.abs(np.diff(dev)) < 10.0)          # ... and smooth


@pytest.mark.parametrize("world, speed, steps", [("office3", "v9", 700), ("office5", "v13", 900)])
def test_closed_loop_follows_the_wall(world, speed, steps):
    r = simulate(world, steps, seed=4, speed=speed)
    assert r.bumped.sum() <= 2
    # it advances along the contour (counter-clockwise) at about v * dt per step
    adv = np.diff(r.unwrapped_arc_m).mean()
    v = {"v9": 0.09 * 0.29, "v13": 0.13 * 0.1}[speed]
    assert 0.8 * v < adv < 1.2 * v
    # the truth arc is continuous, also through the room corners the robot cuts (no jumps)
    assert np.diff(r.unwrapped_arc_m).max() < 4 * v
    # the oscillation emerges from the rule: corrections both ways are frequent
    cmds = np.bincount(r.command, minlength=4)
    assert cmds[COMMANDS.index("TurnLeft")] > 0.05 * steps
    assert cmds[COMMANDS.index("TurnRight")] > 0.05 * steps
    # side distance stays within a band around D_w (IR2/IR3 mostly < 40 cm)
    assert np.median(r.ir[:, 1:]) < 30.0


def test_simulation_is_deterministic_given_seed():
    a = simulate("office3", 300, seed=11, speed="v13")
    b = simulate("office3", 300, seed=11, speed="v13")
    c = simulate("office3", 300, seed=12, speed="v13")
    for name in ("ir", "compass", "command", "x_m", "arc_m"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.ir, c.ir)


def test_start_point_and_env_api():
    env = WallFollowEnv("office3", "v9", start_arc_m=2.0)
    rd, tr = env.reset(seed=1)
    assert tr["arc_m"] == pytest.approx(2.0, abs=1e-6)
    cmd, rd2, tr2 = env.step()
    assert cmd in COMMANDS
    assert 0 <= rd2.compass < 8
    cmd, _, _ = env.step("TurnHardLeft")
    assert cmd == "TurnHardLeft"
    with pytest.raises(RuntimeError):
        WallFollowEnv("office3").step()
