"""Source stage: a run of the wall-following robot (thesis Chapter 6), logged as a robot-style MCAP.

Topics (shared writer conventions, datasets/mcap_writer.py), log times in ns from 1 s, one message
per control step each:

* ``/ir/front``, ``/ir/right_front``, ``/ir/right_rear``: ``sensor_msgs/msg/Range`` (IR1, IR2, IR3;
  metres, INFRARED, saturated at ``max_range``), logged 2 ms before the step's command;
* ``/imu/mag``: ``sensor_msgs/msg/MagneticField``; the horizontal field (20 uT) in a frame where
  ``atan2(y, x)`` is the compass reading (bearing, clockwise from north), so the ingest mapping
  ``heading = "atan2", compass = 8`` yields the 8-direction symbol N=0, NE=1, ..., NW=7;
* ``/cmd_vel``: ``geometry_msgs/msg/Twist``, the nominal command (linear.x m/s, angular.z rad/s);
* ``/action``: JSON ``{"label": "TurnRight" | "TurnLeft" | "TurnHardLeft" | "MoveStraight"}``.

Ground truth (pose, arc-length position on the traced contour, and the contour's length
``perimeter_m``) goes only to the ``truth`` table (schema TRUTH), never into the log.
Worlds are polygons from the config: ``worlds = "@worlds.wallfollow"`` (a table of ``{vertices, field_seed}``)
and ``world = "office5"`` picks one; without ``worlds`` the built-in polygons are used.
"""

from __future__ import annotations

import math

import numpy as np
import polars as pl

from statemerge.datasets.mcap_writer import ACTION_SCHEMA, ACTION_TOPIC, McapLogWriter
from statemerge.datasets.wallfollow import COMMANDS, SPEEDS, WORLDS, RobotParams, simulate, world_from_dict
from statemerge.pipeline import Mcap, Param, ParamError, Table, stage
from statemerge.schemas.trace import TRUTH

IR_TOPICS = ("/ir/front", "/ir/right_front", "/ir/right_rear")
MAG_TOPIC = "/imu/mag"
CMD_TOPIC = "/cmd_vel"
_T0_NS = 1_000_000_000
_SENSOR_LEAD_NS = 2_000_000
_FIELD_T = 2.0e-5  # horizontal magnetic field strength, tesla

#: The ingest mapping of these logs (the same table is ``[sources.wallfollow]`` in experiments/perimeter.toml).
WALLFOLLOW_MAPPING = {
    "action": {"topic": ACTION_TOPIC, "field": "label", "labels": list(COMMANDS)},
    "obs": {"topic": MAG_TOPIC, "fields": ["magnetic_field.x", "magnetic_field.y"], "heading": "atan2",
            "compass": 8},
    "continuous": {"ir1": {"topic": IR_TOPICS[0], "field": "range"},
                   "ir2": {"topic": IR_TOPICS[1], "field": "range"},
                   "ir3": {"topic": IR_TOPICS[2], "field": "range"}},
}


def _check_worlds(v: dict) -> None:
    for name, w in v.items():
        try:
            world_from_dict({"name": name, **w})
        except (TypeError, ValueError) as e:
            raise ParamError(f"worlds.{name}: {e}") from None


def wallfollow_log(res, robot: RobotParams, seed: int) -> bytes:
    """The observable part of a :class:`SimResult` as MCAP bytes."""
    w = McapLogWriter()
    w.metadata("statemerge", {"simulator": "wallfollow", "world": res.world, "speed": res.speed,
                              "seed": str(seed), "steps": str(len(res.t_ns))})
    for topic in IR_TOPICS:
        w.ros2_channel(topic, "sensor_msgs/msg/Range")
    w.ros2_channel(MAG_TOPIC, "sensor_msgs/msg/MagneticField")
    w.ros2_channel(CMD_TOPIC, "geometry_msgs/msg/Twist")
    w.json_channel(ACTION_TOPIC, ACTION_SCHEMA)
    sp = SPEEDS[res.speed]
    fov = 2.0 * math.radians(robot.ir_half_beam_deg)
    zero9 = [0.0] * 9
    for t in range(len(res.t_ns)):
        ts = _T0_NS + int(res.t_ns[t])
        tsens = ts - _SENSOR_LEAD_NS
        for k, topic in enumerate(IR_TOPICS):
            w.write(topic, tsens, {"radiation_type": 1, "field_of_view": fov, "min_range": 0.0,
                                   "max_range": robot.ir_max_range_m, "range": float(res.ir[t, k]) / 100.0})
        b = math.radians(float(res.field_deg[t]))
        w.write(MAG_TOPIC, tsens, {"magnetic_field": {"x": _FIELD_T * math.cos(b), "y": _FIELD_T * math.sin(b),
                                                      "z": 0.0},
                                   "magnetic_field_covariance": zero9})
        cmd = COMMANDS[int(res.command[t])]
        w.write(CMD_TOPIC, ts, {"linear": {"x": sp.v, "y": 0.0, "z": 0.0},
                                "angular": {"x": 0.0, "y": 0.0, "z": math.radians(sp.omega_deg[cmd])}})
        w.write(ACTION_TOPIC, ts, {"label": cmd})
    return w.finish()


@stage(
    name="wallfollow_sim",
    kind="source",
    params=[
        Param("world", str, default="office5", doc="world name: a key of `worlds` (or a built-in polygon)"),
        Param("worlds", dict, default={}, check=_check_worlds,
              doc='world polygons {name = {vertices = [[x, y], ...] (m), field_seed}}, '
                  'usually "@worlds.wallfollow"'),
        Param("speed", str, default="v9", choices=tuple(SPEEDS), doc="Table 6.1 column: v9 (290 ms) or v13 (100 ms)"),
        Param("steps", int, default=2000, ge=2, le=2_000_000, doc="control steps simulated"),
        Param("seed", int, default=0, ge=0, doc="noise seed of the run (the world's field has its own seed)"),
        Param("start_arc_m", float, default=0.0, ge=0.0, doc="start position along the traced contour, m"),
        Param("d_w_cm", float, default=15.0, gt=0.0, doc="D_w, desired distance to the wall (cm)"),
        Param("d_f_cm", float, default=40.0, gt=0.0, doc="D_f, obstacle distance ahead (cm)"),
        Param("compass_distortion_deg", float, default=25.0, ge=0.0, doc="peak field distortion, degrees"),
        Param("compass_noise_deg", float, default=2.0, ge=0.0, doc="compass noise std, degrees"),
        Param("wheel_noise", float, default=0.03, ge=0.0, doc="relative wheel-speed noise std per step"),
        Param("slip", float, default=0.02, ge=0.0, lt=1.0, doc="std of the fraction of travel lost per step"),
    ],
    outputs={"log": Mcap(), "truth": Table(TRUTH)},
    example=lambda: ({}, {"world": "office3", "speed": "v13", "steps": 30, "seed": 1}),
)
def wallfollow_sim(*, world: str, worlds: dict, speed: str, steps: int, seed: int, start_arc_m: float,
                   d_w_cm: float, d_f_cm: float, compass_distortion_deg: float, compass_noise_deg: float,
                   wheel_noise: float, slip: float) -> dict:
    """Wall-following robot run (WALLFOLLOW, Table 6.1) in a polygonal room: IR + compass MCAP log."""
    if world in worlds:
        w = world_from_dict({"name": world, **worlds[world]})
    elif world in WORLDS:
        w = WORLDS[world]
    else:
        raise ParamError(f"stage 'wallfollow_sim': parameter 'world' names no polygon of 'worlds' or the "
                         f"built-ins, got {world!r} (known: {sorted(set(worlds) | set(WORLDS))})")
    robot = RobotParams(compass_distortion_deg=compass_distortion_deg, compass_noise_deg=compass_noise_deg,
                        wheel_noise=wheel_noise, slip=slip)
    res = simulate(w, steps, seed=seed, speed=speed, start_arc_m=start_arc_m, robot=robot,
                   d_w_cm=d_w_cm, d_f_cm=d_f_cm)
    truth = pl.DataFrame({
        "episode": np.zeros(steps, dtype=np.int32), "step": np.arange(steps, dtype=np.int32),
        "t_ns": (_T0_NS + res.t_ns).astype(np.int64), "state": pl.Series([None] * steps, dtype=pl.Int32),
        "x_m": res.x_m, "y_m": res.y_m, "theta_rad": res.theta_rad, "arc_m": res.arc_m,
        "unwrapped_arc_m": res.unwrapped_arc_m, "perimeter_m": np.full(steps, res.perimeter_m),
    })
    return {"log": wallfollow_log(res, robot, seed), "truth": truth}
