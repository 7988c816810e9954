"""The infrared grid robot (thesis 4.4.1 and 5.4): a Nomad-150-like simulator, trace source and closed-loop env.

The thesis used Nomadic Technologies' commercial Nomad 150 simulator; this module replaces it.

* **The robot** is a disc of radius ``radius_in`` with a ring of ``n_ir`` = 16 infrared range sensors on its
  surface at equally spaced headings (sensor 0 points forward, the others counter-clockwise every 22.5 deg).
  A sensor reads the distance (inches) from its position on the ring along its ray to the first wall,
  plus Gaussian noise of sd ``ir_noise_in``, clipped to [0, ``ir_range_in``]; beyond ``ir_range_in`` = 36 in
  it saturates (reads exactly 36, no noise; the MCAP log writes +inf there, as ROS REP 117 asks).
  Readings are ray-cast against every wall segment, for all 16 rays of every robot of a batch in one call:
  compiled loops (numba) by default, or the same computation as broadcast ``(robots, rays, walls)`` numpy
  arrays (``backend="numpy"``, the reference the tests compare with).
* **Actions** (:data:`ACTIONS`): ``forward`` 25 in, ``turn_left`` / ``turn_right`` 90 deg in place. A forward
  move whose swept disc would touch a wall is not completed: the robot backs up to where it started (its
  pose is unchanged). Actuation noise: the distance travelled gets N(0, ``trans_noise_in``) (0.01 in), each
  rotation N(0, ``rot_noise_deg``) (0.1 deg), so the pose drifts from the grid and the drift accumulates.
* **Worlds** are polygons in config (``[worlds.nomad.NAME]``, see :func:`world_from_dict`): the boundary of
  the open space in inches, optional obstacle polygons inside it, the start pose and the goal pose. The
  discrete states are the grid poses reachable from the start by noise-free actions (:attr:`NomadWorld.states`:
  World A of 5.4 has 3 positions x 4 headings = 12, World B of 4.4.1 has 7 x 4 = 28); a robot's true state
  is the nearest grid pose (:meth:`NomadWorld.state_of`).
* **Closed loop**: :class:`NomadSim` is also the environment of the closed-loop evaluation
  (datasets/nomad_eval.py): a batch of robots stepped together, one per start state.

Units: inches and degrees in every parameter, config value and table (the thesis's units); headings are
counter-clockwise from +x (east). Truth (poses, states) never enters the log: simulator stages write it to
a truth table.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numba
import numpy as np

from statemerge.datasets.mcap_writer import ACTION_SCHEMA, ACTION_TOPIC, McapLogWriter
from statemerge.pipeline.errors import ParamError
from statemerge.pipeline.params import Param

__all__ = [
    "ACTIONS", "RobotParams", "WorldError", "NomadWorld", "world_from_dict", "NomadSim", "Exploration", "explore",
    "ray_cast", "swept_clearance", "WORLDS", "IR_TOPICS", "NOMAD_MAPPING", "nomad_log", "IN_PER_M",
    "step_times_ns", "check_worlds", "load_world", "ROBOT_PARAMS", "WORLD_PARAMS", "robot_from_params",
    "noise_free_reading",
]

#: The three actions of 4.4.1 / 5.4, in a fixed order (action index = position; sorted, as the trace
#: conversion of the learner stages orders labels).
ACTIONS: tuple[str, ...] = ("forward", "turn_left", "turn_right")
FORWARD, LEFT, RIGHT = 0, 1, 2
_MAX_STATES = 20_000     # bound on the reachable grid (bounded memory for any config)
IN_PER_M = 1.0 / 0.0254  # inches per metre (ROS messages are in SI units)

#: The two worlds of the thesis as config tables (the same tables are ``[worlds.nomad]`` in
#: experiments/nomad.toml; a test checks that they agree). Figures 4.5 and 5.2 are missing from the text:
#: the shapes are ours, built to the sizes and properties the text gives.
WORLDS: dict[str, dict[str, Any]] = {
    # 5.4: 100 x 50 in open space, start (25, 25) facing east, 3 positions x 4 headings. The 12-in
    # chamfer in the upper-right corner is out of IR reach (36 in from the 9-in ring: 45 in from the centre)
    # at (50, 25), so (50, 25, 0) reads as (50, 25, 180) and (50, 25, 90) as (50, 25, 270), but it tells the
    # left and right positions apart.
    "A": {"vertices": [[0.0, 0.0], [100.0, 0.0], [100.0, 38.0], [88.0, 50.0], [0.0, 50.0]],
          "start": [25.0, 25.0, 0.0], "goal": [25.0, 25.0, 0.0]},
    # 4.4.1: 75 in wide and 100 in long; seven 25-in cells open (a C-shaped corridor), 7 x 4 = 28 poses.
    "B": {"vertices": [[0.0, 0.0], [75.0, 0.0], [75.0, 25.0], [25.0, 25.0], [25.0, 75.0], [50.0, 75.0],
                       [50.0, 100.0], [0.0, 100.0]],
          "start": [12.5, 12.5, 0.0], "goal": [12.5, 12.5, 0.0]},
}

#: One ``sensor_msgs/msg/Range`` channel per IR sensor, as a ROS driver of a ranger ring publishes them.
IR_TOPICS: tuple[str, ...] = tuple(f"/ir/{i:02d}" for i in range(16))

#: The ingest mapping of :func:`nomad_log` logs (``[sources.nomad]`` in experiments/nomad.toml): the 16 ranges
#: as continuous columns ir00..ir15 in inches (saturated +inf readings clipped to the 36-in range), no
#: discrete observation (the ``quantize`` stage makes it).
NOMAD_MAPPING: dict[str, Any] = {
    "action": {"topic": ACTION_TOPIC, "field": "label", "labels": list(ACTIONS)},
    "continuous": {f"ir{i:02d}": {"topic": t, "field": "range", "scale": IN_PER_M, "clip": [0.0, 0.9144]}
                   for i, t in enumerate(IR_TOPICS)},
}
_T0_NS = 1_000_000_000
_PERIOD_NS = 1_000_000_000   # one action per second
_SENSOR_LEAD_NS = 2_000_000  # the ring is read 2 ms before the action is logged


class WorldError(ParamError, ValueError):
    """A world config that cannot be simulated (one line naming the field; exit status 2). A ValueError too,
    so that ``Param(check=)`` reports it as a parameter error of the stage."""


@dataclass(frozen=True)
class RobotParams:
    """The robot and its noise. Inches and degrees.

    radius_in: body radius (the IR ring sits on the body surface); 9 in (an 18-in body, our choice).
    n_ir: number of IR sensors, equally spaced, sensor 0 forward, counter-clockwise.
    ir_range_in: the IR range; readings saturate beyond it (36 in, thesis 4.4.1).
    ir_noise_in: sd of the Gaussian IR noise ("low noise and high repeatability"; 0.1 in, our choice).
    step_in / turn_deg: the forward move and the turn of the actions (25 in, 90 deg, thesis 5.4).
    trans_noise_in / rot_noise_deg: sd of the actuation noise per translation / rotation (0.01 in, 0.1 deg).
    """

    radius_in: float = 9.0
    n_ir: int = 16
    ir_range_in: float = 36.0
    ir_noise_in: float = 0.1
    step_in: float = 25.0
    turn_deg: float = 90.0
    trans_noise_in: float = 0.01
    rot_noise_deg: float = 0.1

    def __post_init__(self) -> None:
        for name in ("radius_in", "ir_range_in", "step_in", "turn_deg"):
            if not getattr(self, name) > 0:
                raise WorldError(f"robot: {name} must be > 0, got {getattr(self, name)}")
        for name in ("ir_noise_in", "trans_noise_in", "rot_noise_deg"):
            if not getattr(self, name) >= 0:
                raise WorldError(f"robot: {name} must be >= 0, got {getattr(self, name)}")
        if self.n_ir < 1:
            raise WorldError(f"robot: n_ir must be >= 1, got {self.n_ir}")
        n = 360.0 / self.turn_deg
        if abs(n - round(n)) > 1e-9:
            raise WorldError(f"robot: turn_deg must divide 360 (the headings form a finite set), got {self.turn_deg}")

    @property
    def n_headings(self) -> int:
        return int(round(360.0 / self.turn_deg))

    def noise_free(self) -> RobotParams:
        """The same robot without any noise (nominal moves, exact readings)."""
        return RobotParams(self.radius_in, self.n_ir, self.ir_range_in, 0.0, self.step_in, self.turn_deg, 0.0, 0.0)


# --- geometry (vectorised) ------------------------------------------------------------------------

def _cross(ax: np.ndarray, ay: np.ndarray, bx: np.ndarray, by: np.ndarray) -> np.ndarray:
    return ax * by - ay * bx


def ray_cast(origin: np.ndarray, angle: np.ndarray, seg_a: np.ndarray, seg_b: np.ndarray) -> np.ndarray:
    """Distance along each ray to the first wall segment: ``origin`` (..., 2), ``angle`` (...) radians,
    walls ``seg_a``/``seg_b`` (E, 2) -> (...) distances (``inf`` where a ray hits nothing)."""
    dx, dy = np.cos(angle)[..., None], np.sin(angle)[..., None]
    ex, ey = (seg_b - seg_a)[:, 0], (seg_b - seg_a)[:, 1]
    wx = seg_a[:, 0] - origin[..., 0:1]
    wy = seg_a[:, 1] - origin[..., 1:2]
    den = _cross(dx, dy, ex, ey)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _cross(wx, wy, ex, ey) / den
        u = _cross(wx, wy, dx, dy) / den
    ok = (np.abs(den) > 1e-12) & (t >= 0.0) & (u >= -1e-12) & (u <= 1.0 + 1e-12)
    return np.where(ok, t, np.inf).min(axis=-1)


def _point_segment_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from points ``p`` (..., 2) to segments ``a``-``b`` (broadcast, (..., 2))."""
    e = b - a
    ee = np.einsum("...i,...i->...", e, e)
    t = np.clip(np.einsum("...i,...i->...", p - a, e) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
    q = a + t[..., None] * e
    return np.sqrt(np.einsum("...i,...i->...", p - q, p - q))


def swept_clearance(p0: np.ndarray, p1: np.ndarray, seg_a: np.ndarray, seg_b: np.ndarray) -> np.ndarray:
    """Smallest distance between each path segment ``p0``-``p1`` (B, 2) and the walls (E, 2) -> (B,).

    A disc of radius r moving from p0 to p1 touches a wall iff this is < r.
    """
    P0, P1 = p0[:, None, :], p1[:, None, :]
    A, Bw = seg_a[None], seg_b[None]
    d = np.minimum.reduce([
        _point_segment_dist(P0, A, Bw), _point_segment_dist(P1, A, Bw),
        _point_segment_dist(A, P0, P1), _point_segment_dist(Bw, P0, P1),
    ])
    # proper crossings (the endpoint distances miss them)
    r = P1 - P0
    s = Bw - A
    den = _cross(r[..., 0], r[..., 1], s[..., 0], s[..., 1])
    w = A - P0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _cross(w[..., 0], w[..., 1], s[..., 0], s[..., 1]) / den
        u = _cross(w[..., 0], w[..., 1], r[..., 0], r[..., 1]) / den
    crosses = (np.abs(den) > 1e-12) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    return np.where(crosses, 0.0, d).min(axis=1)


def _inside(points: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """Even-odd point-in-polygon for points (N, 2) and a ring (V, 2) -> (N,) bool."""
    a = ring
    b = np.roll(ring, -1, axis=0)
    px, py = points[:, 0:1], points[:, 1:2]
    cond = (a[:, 1] > py) != (b[:, 1] > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = a[:, 0] + (py - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return (np.sum(cond & (px < xint), axis=1) % 2) == 1


def _segments_touch(p: np.ndarray, q: np.ndarray, r: np.ndarray, s: np.ndarray, eps: float = 1e-9) -> bool:
    """Whether closed segments p-q and r-s share a point."""
    d = float(_point_segment_dist(p, r, s))
    d = min(d, float(_point_segment_dist(q, r, s)), float(_point_segment_dist(r, p, q)),
            float(_point_segment_dist(s, p, q)))
    if d <= eps:
        return True
    u, v = q - p, s - r
    den = float(_cross(u[0], u[1], v[0], v[1]))
    if abs(den) < 1e-15:
        return False
    w = r - p
    t = float(_cross(w[0], w[1], v[0], v[1])) / den
    k = float(_cross(w[0], w[1], u[0], u[1])) / den
    return 0.0 <= t <= 1.0 and 0.0 <= k <= 1.0


def _fmt(p: Sequence[float]) -> str:
    return "(" + ", ".join(f"{float(v):g}" for v in p) + ")"


def _ring(value: Any, where: str) -> np.ndarray:
    """A validated closed ring (V, 2) from a vertex list (closure implicit, or the first vertex repeated)."""
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise WorldError(f"{where}: expected a list of [x, y] vertices in inches, got {value!r}") from None
    if v.ndim != 2 or v.shape[1] != 2:
        raise WorldError(f"{where}: expected a list of [x, y] vertices in inches, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise WorldError(f"{where}: vertices must be finite numbers")
    if len(v) >= 2 and np.array_equal(v[0], v[-1]):
        v = v[:-1]                                 # explicitly closed: the first vertex repeated
    distinct = np.unique(v, axis=0) if len(v) else v
    flat = len(distinct) >= 2 and np.linalg.matrix_rank(distinct - distinct[0], tol=1e-9) < 2
    if len(distinct) < 3 or flat:
        raise WorldError(f"{where}: the polygon is not closed: it needs at least 3 vertices not on one line, "
                         f"got {len(distinct)} distinct vertices" + (" on one line" if flat else ""))
    V = len(v)
    for k in range(V):
        if np.array_equal(v[k], v[(k + 1) % V]):
            raise WorldError(f"{where}: the polygon is not simple: vertex {k} {_fmt(v[k])} is repeated")
    for k in range(V):                             # adjacent edges meet at vertex k and may not fold back
        u, w = v[k] - v[k - 1], v[(k + 1) % V] - v[k]
        if abs(float(_cross(u[0], u[1], w[0], w[1]))) <= 1e-12 * float(u @ u + w @ w) and float(u @ w) < 0:
            raise WorldError(f"{where}: the polygon is not simple: its edges fold back on each other at vertex {k} "
                             f"{_fmt(v[k])}")
    for i in range(V):
        for j in range(i + 2, V):
            if i == 0 and j == V - 1:
                continue                           # adjacent through vertex 0
            p, q, r, s = v[i], v[(i + 1) % V], v[j], v[(j + 1) % V]
            if _segments_touch(p, q, r, s):
                raise WorldError(f"{where}: the polygon is not simple: edge {i} {_fmt(p)}-{_fmt(q)} meets edge {j} "
                                 f"{_fmt(r)}-{_fmt(s)}")
    area = 0.5 * float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]))
    return v if area > 0 else v[::-1].copy()       # counter-clockwise


def _pose(value: Any, where: str) -> tuple[float, float, float]:
    try:
        x, y, h = (float(c) for c in value)
    except (TypeError, ValueError):
        raise WorldError(f"{where}: expected [x_in, y_in, heading_deg], got {value!r}") from None
    if not all(math.isfinite(c) for c in (x, y, h)):
        raise WorldError(f"{where}: expected finite [x_in, y_in, heading_deg], got {value!r}")
    return x, y, h % 360.0


@dataclass(frozen=True)
class NomadWorld:
    """A validated world: the open space (boundary ring + obstacle rings, inches), start and goal poses, and the
    discrete grid of poses reachable from the start (``states`` (S, 3): x_in, y_in, heading_deg; ``labels``)."""

    name: str
    boundary: np.ndarray
    obstacles: tuple[np.ndarray, ...]
    start: tuple[float, float, float]
    goal: tuple[float, float, float]
    robot: RobotParams
    seg_a: np.ndarray = field(repr=False)
    seg_b: np.ndarray = field(repr=False)
    states: np.ndarray = field(repr=False)
    next_state: np.ndarray = field(repr=False)    # (A, S) successor of each state under noise-free actions
    start_state: int = 0
    goal_state: int = 0

    @property
    def n_states(self) -> int:
        return int(self.states.shape[0])

    @property
    def labels(self) -> list[str]:
        return [f"({x:g},{y:g},{h:g})" for x, y, h in self.states]

    def free(self, xy: np.ndarray) -> np.ndarray:
        """Whether points (N, 2) are in the open space (inside the boundary, outside every obstacle)."""
        ok = _inside(xy, self.boundary)
        for ob in self.obstacles:
            ok &= ~_inside(xy, ob)
        return ok

    def clearance(self, xy: np.ndarray) -> np.ndarray:
        """Distance (in) from points (N, 2) to the nearest wall."""
        return _point_segment_dist(xy[:, None, :], self.seg_a[None], self.seg_b[None]).min(axis=1)

    @cached_property
    def _grid(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(positions (P, 2), headings (H,), state index (P, H), -1 where that pose is not reachable)."""
        pos, pi = np.unique(self.states[:, :2], axis=0, return_inverse=True)
        heads, hi = np.unique(self.states[:, 2], return_inverse=True)
        table = np.full((len(pos), len(heads)), -1, dtype=np.int64)
        table[pi.ravel(), hi.ravel()] = np.arange(self.n_states)
        return pos, heads, table

    def state_of(self, x: np.ndarray, y: np.ndarray, heading_deg: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(state index, position error in, heading error deg) of poses: the nearest grid pose, (N,) each
        (state -1 if that nearest position and heading is not a reachable pose)."""
        x = np.ascontiguousarray(np.atleast_1d(np.asarray(x, dtype=float)))
        y = np.ascontiguousarray(np.atleast_1d(np.asarray(y, dtype=float)))
        h = np.ascontiguousarray(np.atleast_1d(np.asarray(heading_deg, dtype=float)))
        pos, heads, table = self._grid
        idx = np.empty(len(x), dtype=np.int64)
        perr = np.empty(len(x))
        herr = np.empty(len(x))
        _nearest_pose(x, y, h, pos[:, 0].copy(), pos[:, 1].copy(), heads, table, idx, perr, herr)
        return idx, perr, herr


def _nominal_step(world_segs: tuple[np.ndarray, np.ndarray], robot: RobotParams, x: float, y: float, h: float,
                  a: int) -> tuple[float, float, float]:
    if a == FORWARD:
        r = math.radians(h)
        nx, ny = x + robot.step_in * math.cos(r), y + robot.step_in * math.sin(r)
        c = swept_clearance(np.array([[x, y]]), np.array([[nx, ny]]), *world_segs)[0]
        if c < robot.radius_in:
            return x, y, h
        return round(nx, 6) + 0.0, round(ny, 6) + 0.0, h
    turn = robot.turn_deg if a == LEFT else -robot.turn_deg
    return x, y, round((h + turn) % 360.0, 6) % 360.0


def world_from_dict(name: str, d: dict[str, Any], robot: RobotParams | None = None,
                    where: str | None = None, *, geometry_only: bool = False) -> NomadWorld:
    """A world from its config table; bad config -> one-line :class:`WorldError` naming the field.

    Keys: ``vertices`` = [[x, y], ...] (in) the boundary of the open space (closed implicitly, or with the
    first vertex repeated; either orientation); ``obstacles`` = [[[x, y], ...], ...] polygons inside it
    (optional); ``start`` = [x, y, heading_deg]; ``goal`` = [x, y, heading_deg] (default: the start).
    ``geometry_only``: check the polygons and that start and goal lie in the open space, but not the robot's
    clearance there nor the grid (which depend on the robot); the returned world has no states.
    """
    robot = robot or RobotParams()
    where = where or f"worlds.{name}"
    if not isinstance(d, dict):
        raise WorldError(f"{where}: expected a table with vertices, start and goal, got {type(d).__name__}")
    bad = sorted(set(d) - {"vertices", "obstacles", "start", "goal", "description"})
    if bad:
        raise WorldError(f"{where}.{bad[0]}: not a known key (allowed: description, goal, obstacles, start, vertices)")
    if "vertices" not in d:
        raise WorldError(f"{where}.vertices: required (the boundary of the open space, [[x, y], ...] in inches)")
    if "start" not in d:
        raise WorldError(f"{where}.start: required ([x_in, y_in, heading_deg])")
    boundary = _ring(d["vertices"], f"{where}.vertices")
    obstacles = tuple(_ring(o, f"{where}.obstacles[{i}]") for i, o in enumerate(d.get("obstacles") or []))
    rings = [boundary, *obstacles]
    for i, ob in enumerate(obstacles):
        if not _inside(ob[:1], boundary)[0]:
            raise WorldError(f"{where}.obstacles[{i}]: the obstacle is not inside the boundary")
    for i in range(len(rings)):                      # rings may not touch each other
        for j in range(i + 1, len(rings)):
            ri, rj = rings[i], rings[j]
            for a in range(len(ri)):
                for b in range(len(rj)):
                    if _segments_touch(ri[a], ri[(a + 1) % len(ri)], rj[b], rj[(b + 1) % len(rj)]):
                        wi = "vertices" if i == 0 else f"obstacles[{i - 1}]"
                        raise WorldError(f"{where}: the polygon is not simple: {wi} edge {a} meets "
                                         f"obstacles[{j - 1}] edge {b}")
    seg_a = np.concatenate([r for r in rings])
    seg_b = np.concatenate([np.roll(r, -1, axis=0) for r in rings])
    start = _pose(d["start"], f"{where}.start")
    goal = _pose(d.get("goal", d["start"]), f"{where}.goal")
    probe = NomadWorld(name, boundary, obstacles, start, goal, robot, seg_a, seg_b, np.zeros((0, 3)),
                       np.zeros((3, 0), dtype=np.int64))
    for key, p in (("start", start), ("goal", goal)):
        xy = np.array([[p[0], p[1]]])
        if not probe.free(xy)[0]:
            raise WorldError(f"{where}.{key}: {_fmt(p[:2])} is inside a wall (outside the open space)")
        if geometry_only:
            continue
        c = float(probe.clearance(xy)[0])
        if c < robot.radius_in:
            raise WorldError(f"{where}.{key}: the robot (radius {robot.radius_in:g} in) at {_fmt(p[:2])} is inside a "
                             f"wall: the nearest wall is {c:g} in away")
    if geometry_only:
        return probe
    # the reachable grid: breadth first over noise-free actions from the start
    segs = (seg_a, seg_b)
    s0 = (round(start[0], 6) + 0.0, round(start[1], 6) + 0.0, round(start[2], 6) % 360.0)
    index = {s0: 0}
    order = [s0]
    edges: list[list[int]] = []
    i = 0
    while i < len(order):
        x, y, h = order[i]
        row = []
        for a in range(len(ACTIONS)):
            nxt = _nominal_step(segs, robot, x, y, h, a)
            if nxt not in index:
                if len(order) >= _MAX_STATES:
                    raise WorldError(f"{where}: more than {_MAX_STATES} grid poses are reachable; the world is too "
                                     f"large for a {robot.step_in:g}-in grid")
                index[nxt] = len(order)
                order.append(nxt)
            row.append(index[nxt])
        edges.append(row)
        i += 1
    # states sorted by (x, y, heading) so that their numbering does not depend on the search order
    perm = sorted(range(len(order)), key=lambda k: order[k])
    rank = np.empty(len(order), dtype=np.int64)
    rank[perm] = np.arange(len(order))
    states = np.array([order[k] for k in perm], dtype=float)
    nxt_arr = np.empty((len(ACTIONS), len(order)), dtype=np.int64)
    for k, row in enumerate(edges):
        for a, t in enumerate(row):
            nxt_arr[a, rank[k]] = rank[t]
    g = (round(goal[0], 6) + 0.0, round(goal[1], 6) + 0.0, round(goal[2], 6) % 360.0)
    if g not in index:
        raise WorldError(f"{where}.goal: {_fmt(goal)} is not a pose reachable from the start "
                         f"{_fmt(start)} by {robot.step_in:g}-in moves and {robot.turn_deg:g}-deg turns")
    return NomadWorld(name, boundary, obstacles, start, goal, robot, seg_a, seg_b, states, nxt_arr,
                      int(rank[0]), int(rank[index[g]]))


def check_worlds(value: dict[str, Any]) -> None:
    """Validate the geometry of every world of a ``worlds`` table; one line naming the field. (The robot's
    clearance at the start and the grid are checked by :func:`load_world`, which knows the robot.)"""
    for name, w in value.items():
        world_from_dict(str(name), w, geometry_only=True)


def load_world(world: str, worlds: dict[str, Any], robot: RobotParams) -> NomadWorld:
    """The world named ``world`` in the config table ``worlds`` (empty: the built-in :data:`WORLDS`), validated
    for ``robot`` (its radius decides whether the start is inside a wall)."""
    table = worlds if worlds else WORLDS
    if world not in table:
        raise WorldError(f"parameter 'world' names no world of 'worlds', got {world!r} (known: {sorted(table)})")
    try:
        return world_from_dict(world, table[world], robot)
    except WorldError as exc:
        raise WorldError(f"parameter 'worlds': {exc}") from None


def _robot_param_list() -> list[Param]:
    d = RobotParams()
    return [
        Param("radius_in", float, default=d.radius_in, gt=0.0, doc="body radius, in (the IR ring is on the body)"),
        Param("ir_range_in", float, default=d.ir_range_in, gt=0.0, doc="IR range, in; readings saturate beyond it"),
        Param("ir_noise_in", float, default=d.ir_noise_in, ge=0.0, doc="sd of the IR noise, in"),
        Param("trans_noise_in", float, default=d.trans_noise_in, ge=0.0,
              doc="sd of the actuation noise per translation, in"),
        Param("rot_noise_deg", float, default=d.rot_noise_deg, ge=0.0,
              doc="sd of the actuation noise per rotation, deg"),
    ]


#: Stage parameters of the robot (shared by the nomad stages) and of the world.
ROBOT_PARAMS: list[Param] = _robot_param_list()
WORLD_PARAMS: list[Param] = [
    Param("world", str, default="A", doc="world name: a key of `worlds` (or a built-in world, A or B)"),
    Param("worlds", dict, default={}, check=check_worlds,
          doc="world polygons {name = {vertices = [[x, y], ...] (in), obstacles, start = [x, y, deg], goal}}, "
              'usually "@worlds.nomad"'),
]


def robot_from_params(params: dict[str, Any]) -> RobotParams:
    """RobotParams from the validated :data:`ROBOT_PARAMS` of a stage (other keys are ignored)."""
    return RobotParams(**{p.name: params[p.name] for p in ROBOT_PARAMS})


# --- the simulator (a batch of robots) --------------------------------------------------------------

@numba.njit(cache=True)
def _nearest_pose(x, y, h, px, py, heads, table, idx, perr, herr):  # pragma: no cover - numba
    """Nearest grid position (Euclidean) and nearest grid heading (circular) of each pose."""
    for i in range(x.shape[0]):
        best, k = math.inf, 0
        for p in range(px.shape[0]):
            d = (x[i] - px[p]) ** 2 + (y[i] - py[p]) ** 2
            if d < best:
                best, k = d, p
        hb, j = math.inf, 0
        for q in range(heads.shape[0]):
            dh = abs((h[i] - heads[q] + 180.0) % 360.0 - 180.0)
            if dh < hb:
                hb, j = dh, q
        idx[i] = table[k, j]
        perr[i] = math.sqrt(best)
        herr[i] = hb


@numba.njit(cache=True)
def _cast_kernel(x, y, h_deg, ring_c, ring_s, radius, ax, ay, ex, ey, noise, rng_in, raw, out):  # pragma: no cover
    """Ray-cast every sensor of every robot against every wall (numba; ``ray_cast`` is the numpy form).

    raw: write the noise-free distance (inf: no wall); else the reading: distance + noise clipped to
    [0, rng_in], exactly rng_in when the distance is at or beyond it.
    """
    n = x.shape[0]
    R = ring_c.shape[0]
    E = ax.shape[0]
    for i in range(n):
        hr = h_deg[i] * (math.pi / 180.0)
        ch = math.cos(hr)
        sh = math.sin(hr)
        for r in range(R):
            dx = ch * ring_c[r] - sh * ring_s[r]
            dy = sh * ring_c[r] + ch * ring_s[r]
            ox = x[i] + radius * dx
            oy = y[i] + radius * dy
            best = math.inf
            for e in range(E):
                den = dx * ey[e] - dy * ex[e]
                if abs(den) <= 1e-12:
                    continue
                wx = ax[e] - ox
                wy = ay[e] - oy
                t = (wx * ey[e] - wy * ex[e]) / den
                if t < 0.0 or t >= best:
                    continue
                u = (wx * dy - wy * dx) / den
                if u >= -1e-12 and u <= 1.0 + 1e-12:
                    best = t
            if raw:
                out[i, r] = best
            elif best >= rng_in:
                out[i, r] = rng_in
            else:
                out[i, r] = min(max(best + noise[i, r], 0.0), rng_in)


@numba.njit(cache=True)
def _pt_seg(px, py, ax, ay, bx, by):  # pragma: no cover - numba
    ex = bx - ax
    ey = by - ay
    ee = ex * ex + ey * ey
    t = ((px - ax) * ex + (py - ay) * ey) / ee if ee > 0.0 else 0.0
    t = min(max(t, 0.0), 1.0)
    qx = ax + t * ex - px
    qy = ay + t * ey - py
    return math.sqrt(qx * qx + qy * qy)


@numba.njit(cache=True)
def _step_kernel(x, y, h, act, trans, rot, turn, radius, ax, ay, bx, by, blocked):  # pragma: no cover - numba
    """Apply the actions in place (numba): forward moves whose swept disc would touch a wall are not made."""
    for i in range(x.shape[0]):
        a = act[i]
        if a == 0:
            hr = h[i] * (math.pi / 180.0)
            x0 = x[i]
            y0 = y[i]
            x1 = x0 + trans[i] * math.cos(hr)
            y1 = y0 + trans[i] * math.sin(hr)
            clear = math.inf
            for e in range(ax.shape[0]):
                d = min(_pt_seg(x0, y0, ax[e], ay[e], bx[e], by[e]), _pt_seg(x1, y1, ax[e], ay[e], bx[e], by[e]),
                        _pt_seg(ax[e], ay[e], x0, y0, x1, y1), _pt_seg(bx[e], by[e], x0, y0, x1, y1))
                rx = x1 - x0
                ry = y1 - y0
                sx = bx[e] - ax[e]
                sy = by[e] - ay[e]
                den = rx * sy - ry * sx
                if abs(den) > 1e-12:
                    wx = ax[e] - x0
                    wy = ay[e] - y0
                    t = (wx * sy - wy * sx) / den
                    u = (wx * ry - wy * rx) / den
                    if t >= 0.0 and t <= 1.0 and u >= 0.0 and u <= 1.0:
                        d = 0.0
                clear = min(clear, d)
            if clear < radius:
                blocked[i] = True          # the robot backs up to where it started
            else:
                x[i] = x1
                y[i] = y1
        elif a == 1:
            h[i] = (h[i] + turn + rot[i]) % 360.0
        elif a == 2:
            h[i] = (h[i] - turn + rot[i]) % 360.0


class NomadSim:
    """``n`` robots in one world, stepped together. Poses: ``x``, ``y`` (in), ``heading`` (deg), arrays (n,).

    ``read()`` -> (n, n_ir) IR readings (in); ``step(actions (n,))`` -> blocked (n,) bool (an action of -1 leaves
    that robot where it is; every robot draws its noise either way, so the streams do not depend on which
    robots act). Deterministic given the seed. ``backend``: "numba" (compiled loops over robots, rays and
    walls) or "numpy" (the same computation as broadcast arrays, the reference; slower for few robots).
    """

    def __init__(self, world: NomadWorld, n: int = 1, seed: int | np.random.Generator | Sequence[int] = 0,
                 robot: RobotParams | None = None, backend: str = "numba") -> None:
        if backend not in ("numba", "numpy"):
            raise ValueError(f"backend must be 'numba' or 'numpy', got {backend!r}")
        self.world = world
        self.robot = robot or world.robot
        self.n = int(n)
        self.backend = backend
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self.x = np.full(self.n, world.start[0])
        self.y = np.full(self.n, world.start[1])
        self.heading = np.full(self.n, world.start[2])
        r = self.robot
        self._ring = np.arange(r.n_ir) * (2.0 * math.pi / r.n_ir)
        self._ring_c, self._ring_s = np.cos(self._ring), np.sin(self._ring)
        e = world.seg_b - world.seg_a
        self._walls = (np.ascontiguousarray(world.seg_a[:, 0]), np.ascontiguousarray(world.seg_a[:, 1]),
                       np.ascontiguousarray(e[:, 0]), np.ascontiguousarray(e[:, 1]),
                       np.ascontiguousarray(world.seg_b[:, 0]), np.ascontiguousarray(world.seg_b[:, 1]))

    def place(self, x: Any, y: Any, heading_deg: Any) -> None:
        """Put the robots at poses (scalars or (n,) arrays)."""
        self.x = np.broadcast_to(np.asarray(x, dtype=float), (self.n,)).copy()
        self.y = np.broadcast_to(np.asarray(y, dtype=float), (self.n,)).copy()
        self.heading = np.broadcast_to(np.asarray(heading_deg, dtype=float), (self.n,)).copy() % 360.0

    def place_states(self, states: np.ndarray) -> None:
        """Put robot i exactly at grid state ``states[i]``."""
        p = self.world.states[np.asarray(states, dtype=np.int64)]
        self.place(p[:, 0], p[:, 1], p[:, 2])

    def _cast(self, noise: np.ndarray | None) -> np.ndarray:
        r = self.robot
        out = np.empty((self.n, r.n_ir))
        ax, ay, ex, ey, _, _ = self._walls
        _cast_kernel(self.x, self.y, self.heading, self._ring_c, self._ring_s, r.radius_in, ax, ay, ex, ey,
                     out if noise is None else noise, r.ir_range_in, noise is None, out)
        return out

    def distances(self) -> np.ndarray:
        """Noise-free ray lengths (n, n_ir) from each sensor to the first wall (inches; inf: none)."""
        if self.backend == "numba":
            return self._cast(None)
        r = self.robot
        ang = np.radians(self.heading)[:, None] + self._ring[None, :]
        origin = np.stack([self.x[:, None] + r.radius_in * np.cos(ang),
                           self.y[:, None] + r.radius_in * np.sin(ang)], axis=-1)
        return ray_cast(origin, ang, self.world.seg_a, self.world.seg_b)

    def read(self) -> np.ndarray:
        """IR readings (n, n_ir) in inches: distance + noise clipped to [0, range]; exactly the range when saturated."""
        r = self.robot
        noise = self.rng.standard_normal((self.n, r.n_ir)) * r.ir_noise_in
        if self.backend == "numba":
            return self._cast(noise)
        d = self.distances()
        return np.where(d >= r.ir_range_in, r.ir_range_in, np.clip(d + noise, 0.0, r.ir_range_in))

    def step(self, actions: Any) -> np.ndarray:
        """Apply one action per robot (index into ACTIONS; -1 = stay). Returns which forward moves were blocked."""
        r = self.robot
        a = np.asarray(actions, dtype=np.int64)
        if a.shape != (self.n,):
            a = np.broadcast_to(a, (self.n,)).copy()
        z = self.rng.standard_normal((2, self.n))
        trans = r.step_in + z[0] * r.trans_noise_in
        rot = z[1] * r.rot_noise_deg
        blocked = np.zeros(self.n, dtype=bool)
        if self.backend == "numba":
            ax, ay, _, _, bx, by = self._walls
            _step_kernel(self.x, self.y, self.heading, a, trans, rot, r.turn_deg, r.radius_in, ax, ay, bx, by,
                         blocked)
            return blocked
        fwd = a == FORWARD
        if fwd.any():
            th = np.radians(self.heading[fwd])
            p0 = np.stack([self.x[fwd], self.y[fwd]], axis=1)
            p1 = p0 + trans[fwd, None] * np.stack([np.cos(th), np.sin(th)], axis=1)
            hit = swept_clearance(p0, p1, self.world.seg_a, self.world.seg_b) < r.radius_in
            ok = ~hit
            idx = np.flatnonzero(fwd)
            self.x[idx[ok]] = p1[ok, 0]
            self.y[idx[ok]] = p1[ok, 1]
            blocked[idx[hit]] = True               # the robot backs up to where it started
        turn = np.where(a == LEFT, r.turn_deg, np.where(a == RIGHT, -r.turn_deg, 0.0))
        turning = (a == LEFT) | (a == RIGHT)
        self.heading = np.where(turning, (self.heading + turn + rot) % 360.0, self.heading)
        return blocked

    def states(self) -> np.ndarray:
        """The true discrete state of each robot (nearest grid pose), (n,)."""
        return self.world.state_of(self.x, self.y, self.heading)[0]


# --- exploration traces ----------------------------------------------------------------------------

@dataclass
class Exploration:
    """A run of ``n`` steps: at step t the robot reads ``ir[t]`` (n_ir,) at pose (x_in, y_in, heading_deg)[t],
    then takes ``action[t]`` (index into ACTIONS); ``blocked[t]``: that action was a blocked forward move.
    Truth: ``state`` (nearest grid pose), ``pos_err_in`` / ``heading_err_deg`` its distance from it."""

    ir: np.ndarray
    action: np.ndarray
    blocked: np.ndarray
    x_in: np.ndarray
    y_in: np.ndarray
    heading_deg: np.ndarray
    state: np.ndarray
    pos_err_in: np.ndarray
    heading_err_deg: np.ndarray


def explore(world: NomadWorld, steps: int, seed: int = 0, robot: RobotParams | None = None) -> Exploration:
    """``steps`` uniformly random actions from the start pose (thesis 5.4). Deterministic given the seed:
    the simulator's noise and the action choices come from two independent streams of ``seed``."""
    sim_ss, act_ss = np.random.SeedSequence(seed).spawn(2)
    sim = NomadSim(world, 1, np.random.default_rng(sim_ss), robot)
    act_rng = np.random.default_rng(act_ss)
    n_ir = sim.robot.n_ir
    ir = np.empty((steps, n_ir))
    pose = np.empty((steps, 3))
    action = act_rng.integers(len(ACTIONS), size=steps)
    blocked = np.zeros(steps, dtype=bool)
    for t in range(steps):
        ir[t] = sim.read()[0]
        pose[t] = (sim.x[0], sim.y[0], sim.heading[0])
        blocked[t] = sim.step(action[t:t + 1])[0]
    st, pe, he = world.state_of(pose[:, 0], pose[:, 1], pose[:, 2])
    return Exploration(ir, action.astype(np.int64), blocked, pose[:, 0], pose[:, 1], pose[:, 2], st, pe, he)


# --- the MCAP log ----------------------------------------------------------------------------------

def nomad_log(run: Exploration, robot: RobotParams, metadata: dict[str, str] | None = None) -> bytes:
    """The observable part of a run as a robot-style MCAP log (datasets/mcap_writer.py conventions).

    Per step t (log time 1 s + t s): the 16 ``sensor_msgs/msg/Range`` messages ``/ir/00`` .. ``/ir/15``
    (frame ``ir_NN``; metres; INFRARED; ``range = +inf`` when nothing is within ``max_range``, ROS REP 117),
    2 ms before the ``/action`` JSON ``{"label": "forward" | "turn_left" | "turn_right"}``. Poses and states
    are truth: they are not logged.
    """
    if robot.n_ir != len(IR_TOPICS):
        raise ValueError(f"the log has {len(IR_TOPICS)} IR channels, the robot {robot.n_ir} sensors")
    w = McapLogWriter()
    w.metadata("statemerge", {"simulator": "nomad", **(metadata or {})})
    for name in IR_TOPICS:
        w.ros2_channel(name, "sensor_msgs/msg/Range")
    w.json_channel(ACTION_TOPIC, ACTION_SCHEMA)
    fov = math.radians(5.0)
    max_m = robot.ir_range_in / IN_PER_M
    sat = run.ir >= robot.ir_range_in
    metres = run.ir / IN_PER_M
    for t in range(run.ir.shape[0]):
        ts = _T0_NS + t * _PERIOD_NS
        tsens = ts - _SENSOR_LEAD_NS
        header = {"stamp": {"sec": tsens // 1_000_000_000, "nanosec": tsens % 1_000_000_000}}
        for i, topic in enumerate(IR_TOPICS):
            w.write(topic, tsens, {"header": {**header, "frame_id": f"ir_{i:02d}"}, "radiation_type": 1,
                                   "field_of_view": fov, "min_range": 0.0, "max_range": max_m,
                                   "range": math.inf if sat[t, i] else float(metres[t, i])})
        w.write(ACTION_TOPIC, ts, {"label": ACTIONS[int(run.action[t])]})
    return w.finish()


def step_times_ns(n: int) -> np.ndarray:
    """Log times (ns) of the control steps of a log of ``n`` steps."""
    return _T0_NS + np.arange(n, dtype=np.int64) * _PERIOD_NS


def noise_free_reading(world: NomadWorld, state: int, robot: RobotParams | None = None) -> np.ndarray:
    """The exact IR reading (n_ir,) at grid state ``state``."""
    sim = NomadSim(world, 1, 0, (robot or world.robot).noise_free())
    sim.place_states(np.array([state]))
    return sim.read()[0]
