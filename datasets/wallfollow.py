"""Wall-following robot simulator (thesis Chapter 6: Mr. Spoon).

A differential-drive robot (frame as in 6.3: origin halfway between the wheels, y forward, x along
the axle) follows the inner contour of a closed polygonal room keeping the wall on its right, with
the memoryless rule WALLFOLLOW (Algorithm 2) and the four commands of Table 6.1. It has

* IR1 pointing forward, IR2 pointing right *in front of* the right wheel, IR3 pointing right
  *behind* it; IR2/IR3 are measured from the right wheel (as in the thesis). Readings in cm, noise
  std growing linearly with distance from ``ir_noise_min_cm`` to ``ir_noise_max_cm`` (2-5 cm), range
  limited to ``ir_max_range_m`` (a saturated reading returns the maximum range).
* an 8-direction compass (45 degree bins). It reads the *local magnetic field*: the heading plus a
  stationary smooth distortion field (Gaussian "metal" bumps near the walls, seeded per world by
  ``World.field_seed``, peak amplitude ``compass_distortion_deg``), plus optional small noise. It is
  highly repeatable at a place but is not the true heading. Symbols: N=0, NE=1, E=2, ..., NW=7
  (compass bearings, clockwise), as in Fig. 6.4.
* no odometry. Wheel-speed noise (relative std per wheel per step) and slip (a random loss of
  travel per step) are parameters.

The wall-following oscillation is not scripted anywhere: it is the limit cycle of the bang-bang
rule acting on noisy side readings.

Ground truth per control step: the pose (x, y, heading) and the arc-length position of the robot
along the *traced contour*, a reference curve at the nominal centre-to-wall distance
(D_w + half axle) inside the polygon (room corners rounded by a fillet of radius
D_f + ir1_forward - that distance, where the robot starts its hard-left turn; circular arcs around
protruding corners), the robot's nearest point on it. The fillets keep that projection continuous:
with mitred corners the robot, which cuts each room corner by 10-20 cm, was recorded as jumping
up to 34 cm of arc in one 1.3 cm step. Truth is returned separately from the readings and must
only reach the truth table.

Units: the world and poses are in metres and radians (heading counter-clockwise from +x = east);
IR readings handed to WALLFOLLOW are in centimetres, as in the thesis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "COMMANDS", "SPEEDS", "WORLDS", "Reading", "RobotParams", "SimResult", "SpeedSet", "World",
    "WallFollowEnv", "compass_symbol", "simulate", "wallfollow", "world_from_dict",
]

#: The four low-level commands, in a fixed order (action index = position).
COMMANDS: tuple[str, ...] = ("TurnRight", "TurnLeft", "TurnHardLeft", "MoveStraight")


def wallfollow(ir1: float, ir2: float, ir3: float, d_w: float = 15.0, d_f: float = 40.0) -> str:
    """Algorithm 2 WALLFOLLOW: the command for IR readings (cm) and distances D_w, D_f (cm)."""
    if ir1 < d_f:
        return "TurnHardLeft"
    d = (ir2 + ir3) / 2.0
    if d > d_w:
        return "TurnRight" if ir2 > ir3 else "MoveStraight"
    return "MoveStraight" if ir2 > ir3 else "TurnLeft"


@dataclass(frozen=True)
class SpeedSet:
    """One column of Table 6.1: translational velocity (m/s), control period (s), omega (deg/s)."""

    name: str
    v: float
    dt: float
    omega_deg: dict[str, float]


SPEEDS: dict[str, SpeedSet] = {
    # Table 6.1, first column: 9 cm/s, 290 ms control step (Palm Pilot, section 6.6)
    "v9": SpeedSet("v9", 0.09, 0.290,
                   {"TurnRight": -14.0, "TurnLeft": 14.0, "TurnHardLeft": 35.0, "MoveStraight": 0.0}),
    # Table 6.1, second column: 13 cm/s, 100 ms control step (iPAQ, section 6.8)
    "v13": SpeedSet("v13", 0.13, 0.100,
                    {"TurnRight": -24.0, "TurnLeft": 24.0, "TurnHardLeft": 60.0, "MoveStraight": 0.0}),
}


@dataclass(frozen=True)
class World:
    """A closed polygonal room. ``vertices`` (V, 2) in metres, counter-clockwise, not repeated."""

    name: str
    vertices: tuple[tuple[float, float], ...]
    field_seed: int = 0
    field_sources_per_m: float = 1.0   # density of distortion sources ("metal") along the walls

    def array(self) -> np.ndarray:
        v = np.asarray(self.vertices, dtype=float)
        # the robot keeps the wall on its right, i.e. travels counter-clockwise: orient CCW
        area = 0.5 * np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1])
        return v if area > 0 else v[::-1].copy()


def world_from_dict(d: dict | World | str) -> World:
    """A World from a config table ``{name, vertices = [[x, y], ...], field_seed}`` or a built-in name."""
    if isinstance(d, World):
        return d
    if isinstance(d, str):
        if d not in WORLDS:
            raise ValueError(f"unknown world '{d}', known: {sorted(WORLDS)}")
        return WORLDS[d]
    if "vertices" not in d:
        raise ValueError("world table needs 'vertices' = [[x, y], ...] in metres")
    unknown = sorted(set(d) - _WORLD_KEYS)
    if unknown:
        raise ValueError(f"unknown key '{unknown[0]}' (allowed: {', '.join(sorted(_WORLD_KEYS - {'name'}))})")
    verts = tuple((float(x), float(y)) for x, y in d["vertices"])
    if len(verts) < 3:
        raise ValueError("world polygon needs at least 3 vertices")
    seed = d.get("field_seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"field_seed must be an int >= 0, got {seed!r}")
    density = d.get("field_sources_per_m", 1.0)
    if isinstance(density, bool) or not isinstance(density, int | float) or not density > 0:
        raise ValueError(f"field_sources_per_m must be a number > 0, got {density!r}")
    return World(str(d.get("name", "world")), verts, seed, float(density))


_WORLD_KEYS = {"name", "vertices", "field_seed", "field_sources_per_m"}


# Two office-like rooms (corridor walls closed off with cardboard, as in Figs. 6.3 and 6.9):
# several convex and concave corners, a 45-degree cut and a slightly irregular stretch.
WORLDS: dict[str, World] = {
    "office5": World("office5", (
        (0.0, 0.0), (2.4, 0.0), (2.4, 0.5), (3.4, 0.5), (3.85, 0.62), (4.3, 0.58), (4.7, 0.85),
        (4.7, 2.3), (3.3, 3.7), (3.3, 4.4), (1.3, 4.4), (1.3, 3.2), (0.0, 3.2),
    ), field_seed=5),
    "office3": World("office3", (
        (0.0, 0.0), (1.3, 0.0), (1.7, 0.4), (2.2, 0.4), (2.9, 0.95), (2.9, 2.0), (2.45, 2.25),
        (1.9, 2.9), (0.85, 2.9), (0.85, 2.25), (0.0, 2.25),
    ), field_seed=3),
}


@dataclass(frozen=True)
class RobotParams:
    """Robot geometry (m) and sensor/actuator noise. Defaults model Mr. Spoon (Fig. 6.2)."""

    axle: float = 0.12               # wheel separation
    radius: float = 0.08             # body radius used for collision checks
    ir1_forward: float = 0.07        # IR1 position ahead of the axle centre
    ir_side_offset: float = 0.06     # IR2/IR3 readings are measured from the right wheel
    ir2_forward: float = 0.05        # IR2 ahead of the right wheel
    ir3_forward: float = -0.05       # IR3 behind the right wheel
    ir_max_range_m: float = 0.80
    ir_half_beam_deg: float = 6.0    # the reading is the nearest return over a narrow cone
    ir_noise_min_cm: float = 2.0
    ir_noise_max_cm: float = 5.0
    compass_distortion_deg: float = 25.0
    compass_noise_deg: float = 2.0
    wheel_noise: float = 0.03        # relative std of each wheel's speed per control step
    slip: float = 0.02               # std of the (one-sided) fraction of travel lost per step


@dataclass(frozen=True)
class Reading:
    """What the robot perceives at one control step (IR in cm, compass symbol 0..7)."""

    ir1: float
    ir2: float
    ir3: float
    compass: int
    field_deg: float  # the compass's continuous field direction (bearing, deg) before binning


def compass_symbol(bearing_deg: np.ndarray | float) -> np.ndarray | int:
    """8-direction symbol (N=0, NE=1, ..., NW=7) of a compass bearing in degrees (clockwise from N)."""
    s = np.mod(np.round(np.asarray(bearing_deg) / 45.0), 8).astype(int)
    return int(s) if s.ndim == 0 else s


# --- geometry -----------------------------------------------------------------------------

def _edges(poly: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = poly
    b = np.roll(poly, -1, axis=0)
    return a, b


def _ray_cast(p: np.ndarray, d: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance from point p (2,) along unit direction d (2,) to the first wall segment a->b (E, 2)."""
    e = b - a
    w = a - p
    den = d[0] * e[:, 1] - d[1] * e[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[:, 0] * e[:, 1] - w[:, 1] * e[:, 0]) / den
        u = (w[:, 0] * d[1] - w[:, 1] * d[0]) / den
    ok = (np.abs(den) > 1e-12) & (t >= 0) & (u >= 0) & (u <= 1)
    return float(t[ok].min()) if ok.any() else math.inf


def _nearest_wall_point(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    e = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, e) / np.einsum("ij,ij->i", e, e), 0.0, 1.0)
    q = a + t[:, None] * e
    return q[int(((q - p) ** 2).sum(axis=1).argmin())]


def _dist_to_walls(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(_nearest_wall_point(p, a, b) - p))


def reference_contour(poly: np.ndarray, offset: float, arc_step: float = 0.02,
                      corner_radius: float = 0.0) -> np.ndarray:
    """The traced contour: the CCW polygon offset inward by ``offset`` m, as a closed polyline (M, 2).

    Protruding corners (right turns) get a circular arc of radius ``offset`` around the vertex. Room
    corners (left turns) are mitred when ``corner_radius`` is 0, else rounded by a fillet of that
    radius (m) tangent to both offset edges (its tangent length clipped to half of each adjacent
    straight stretch). Arcs are sampled every ~``arc_step`` m. The first point is where the straight
    offset of edge 0 begins, so arc length 0 is near vertex 0.

    Why fillets: the nearest-point projection onto a mitred corner is discontinuous -- a point
    inside the corner at distance a from both offset lines jumps by 2 a of arc as it crosses the
    bisector -- and the robot, which turns when its front reading drops under D_f, cuts every room
    corner by 10-20 cm. A fillet of radius R makes the projection continuous for every point within
    R of it on the room side, and follows the path the robot actually traces through the corner.
    """
    V = len(poly)
    u = np.roll(poly, -1, axis=0) - poly
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    n = np.stack([-u[:, 1], u[:, 0]], axis=1)  # inward (left) normals of a CCW polygon
    # corner j joins edge j-1 to edge j at vertex j: its entry point on edge j-1's offset line and
    # its exit point on edge j's (the mitre point for a room corner), without fillets
    entry, exit_, concave = np.empty((V, 2)), np.empty((V, 2)), np.zeros(V, dtype=bool)
    for j in range(V):
        i = (j - 1) % V
        cross = u[i, 0] * u[j, 1] - u[i, 1] * u[j, 0]
        if cross >= 0:
            concave[j] = True
            entry[j] = exit_[j] = poly[j] + offset * (n[i] + n[j]) / (1.0 + float(n[i] @ n[j]))
        else:
            entry[j], exit_[j] = poly[j] + offset * n[i], poly[j] + offset * n[j]
    straight = np.einsum("ij,ij->i", np.roll(entry, -1, axis=0) - exit_, u)  # edge i: corner i -> i+1
    corners: list[list[np.ndarray]] = []
    for j in range(V):
        i = (j - 1) % V
        v = poly[j]
        if concave[j]:
            theta = math.atan2(u[i, 0] * u[j, 1] - u[i, 1] * u[j, 0], float(u[i] @ u[j]))  # left turn, >= 0
            tan_h = math.tan(theta / 2.0)
            t = min(corner_radius * tan_h, 0.5 * straight[i], 0.5 * straight[j])
            if corner_radius <= 0.0 or tan_h < 1e-9 or t <= 0.0:
                corners.append([entry[j]])
                continue
            r = t / tan_h
            start = entry[j] - t * u[i]
            c = start + r * n[i]
            a0 = math.atan2(-n[i, 1], -n[i, 0])
            k = max(2, int(math.ceil(theta * r / arc_step)) + 1)
            corners.append([c + r * np.array([math.cos(a), math.sin(a)]) for a in np.linspace(a0, a0 + theta, k)])
        else:  # right turn: the robot swings around the protruding corner
            a0 = math.atan2(n[i, 1], n[i, 0])
            a1 = math.atan2(n[j, 1], n[j, 0])
            da = (a1 - a0 + math.pi) % (2 * math.pi) - math.pi  # negative (clockwise)
            k = max(2, int(math.ceil(abs(da) * offset / arc_step)) + 1)
            corners.append([v + offset * np.array([math.cos(a), math.sin(a)]) for a in np.linspace(a0, a0 + da, k)])
    # start where edge 0's straight offset begins (the exit of corner 0); corner 0 closes the loop
    pts = [corners[0][-1]] + [p for cr in corners[1:] for p in cr] + corners[0][:-1]
    return np.array(pts)


def project_arc(xy: np.ndarray, contour: np.ndarray) -> tuple[np.ndarray, float]:
    """Arc-length position (m) of each point (N, 2) projected onto a closed polyline; and its length."""
    a = contour
    b = np.roll(contour, -1, axis=0)
    e = b - a
    seg = np.sqrt((e ** 2).sum(axis=1))
    cum = np.concatenate([[0.0], np.cumsum(seg)[:-1]])
    perim = float(seg.sum())
    out = np.empty(len(xy))
    ee = (e ** 2).sum(axis=1)
    for s in range(0, len(xy), 4096):  # chunked to bound memory: (chunk, M) arrays
        p = xy[s:s + 4096]
        t = np.clip(((p[:, None, :] - a[None]) * e[None]).sum(-1) / ee[None], 0.0, 1.0)
        q = a[None] + t[..., None] * e[None]
        d2 = ((q - p[:, None, :]) ** 2).sum(-1)
        k = d2.argmin(axis=1)
        out[s:s + 4096] = cum[k] + t[np.arange(len(p)), k] * seg[k]
    return np.mod(out, perim), perim


def _point_at_arc(contour: np.ndarray, s: float) -> tuple[np.ndarray, float]:
    """Point on the closed polyline at arc length s (m) and the tangent heading (rad)."""
    b = np.roll(contour, -1, axis=0)
    e = b - contour
    seg = np.sqrt((e ** 2).sum(axis=1))
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = s % cum[-1]
    k = int(np.searchsorted(cum, s, side="right") - 1)
    k = min(k, len(seg) - 1)
    p = contour[k] + (s - cum[k]) / seg[k] * e[k]
    return p, math.atan2(e[k, 1], e[k, 0])


class _Field:
    """Stationary smooth compass distortion (deg) over the room: Gaussian bumps near the walls."""

    def __init__(self, poly: np.ndarray, seed: int, amplitude_deg: float, sources_per_m: float = 1.0):
        rng = np.random.default_rng(seed)
        a, b = _edges(poly)
        seg = np.linalg.norm(b - a, axis=1)
        n_sources = max(1, int(round(sources_per_m * seg.sum())))
        # "metal near walls": sources on the walls, uniformly along the perimeter
        k = rng.choice(len(seg), size=n_sources, p=seg / seg.sum())
        t = rng.uniform(0, 1, n_sources)
        self.c = a[k] + t[:, None] * (b[k] - a[k])
        self.w = rng.uniform(0.3, 0.9, n_sources)          # bump width (m)
        self.h = rng.choice([-1.0, 1.0], n_sources) * rng.uniform(0.4, 1.0, n_sources)
        lo, hi = poly.min(axis=0), poly.max(axis=0)
        gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], 60), np.linspace(lo[1], hi[1], 60))
        peak = np.abs(self._raw(np.stack([gx.ravel(), gy.ravel()], axis=1))).max()
        self.scale = amplitude_deg / peak if peak > 0 else 0.0

    def _raw(self, p: np.ndarray) -> np.ndarray:
        d2 = ((p[:, None, :] - self.c[None]) ** 2).sum(-1)
        return (self.h[None] * np.exp(-0.5 * d2 / self.w[None] ** 2)).sum(-1)

    def __call__(self, p: np.ndarray) -> float:
        return float(self.scale * self._raw(p[None])[0])


# --- the closed-loop environment ------------------------------------------------------------

@dataclass
class _State:
    x: float
    y: float
    theta: float


class WallFollowEnv:
    """Closed-loop environment: ``reset(seed)`` -> Reading; ``step(command=None)`` -> (Reading, truth).

    ``step()`` with no command runs WALLFOLLOW on the current readings (the exploration policy);
    a command name overrides it. The returned truth dict (x_m, y_m, theta_rad, arc_m, command, bumped)
    describes the pose at which the *returned* reading was taken. Deterministic given the seed.
    """

    def __init__(self, world: World | dict | str = "office5", speed: str | SpeedSet = "v9",
                 robot: RobotParams | None = None, d_w_cm: float = 15.0, d_f_cm: float = 40.0,
                 start_arc_m: float = 0.0):
        self.world = world_from_dict(world)
        self.speed = SPEEDS[speed] if isinstance(speed, str) else speed
        self.robot = robot or RobotParams()
        self.d_w_cm, self.d_f_cm = d_w_cm, d_f_cm
        self.start_arc_m = start_arc_m
        self.poly = self.world.array()
        self._a, self._b = _edges(self.poly)
        # nominal centre-to-wall distance: D_w measured from the right wheel + half the axle
        self.contour_offset = d_w_cm / 100.0 + self.robot.axle / 2.0
        # room corners of the contour are rounded where the robot starts turning: WALLFOLLOW turns
        # hard left once IR1 (ir1_forward ahead of the centre) reads < D_f, i.e. D_f + ir1_forward
        # from the front wall, which on a right-angle corner is this far before the mitre point
        self.corner_radius = max(0.0, d_f_cm / 100.0 + self.robot.ir1_forward - self.contour_offset)
        self.contour = reference_contour(self.poly, self.contour_offset, corner_radius=self.corner_radius)
        _, self.perimeter = project_arc(self.contour[:1], self.contour)
        self.field = _Field(self.poly, self.world.field_seed, self.robot.compass_distortion_deg,
                            self.world.field_sources_per_m)
        self._rng = np.random.default_rng(0)
        self._s = _State(0.0, 0.0, 0.0)
        self._reading: Reading | None = None

    # sensors ----------------------------------------------------------------
    def _ir(self, fwd: float, right: float, ang: float) -> float:
        """Noisy range (cm) of a sensor at (fwd, right) in the robot frame pointing at angle ang."""
        s, r = self._s, self.robot
        c, si = math.cos(s.theta), math.sin(s.theta)
        # forward = (c, si); right = (si, -c)
        p = np.array([s.x + fwd * c + right * si, s.y + fwd * si - right * c])
        hb = math.radians(r.ir_half_beam_deg)
        dist = min(_ray_cast(p, np.array([math.cos(s.theta + ang + k), math.sin(s.theta + ang + k)]),
                             self._a, self._b) for k in (-hb, 0.0, hb))
        if dist >= r.ir_max_range_m:
            return r.ir_max_range_m * 100.0  # saturated: no noise
        frac = dist / r.ir_max_range_m
        sd = r.ir_noise_min_cm + (r.ir_noise_max_cm - r.ir_noise_min_cm) * frac
        val = dist * 100.0 + sd * self._rng.standard_normal()
        return float(min(max(val, 0.0), r.ir_max_range_m * 100.0))

    def _sense(self) -> Reading:
        r, s = self.robot, self._s
        ir1 = self._ir(r.ir1_forward, 0.0, 0.0)
        ir2 = self._ir(r.ir2_forward, r.ir_side_offset, -math.pi / 2)
        ir3 = self._ir(r.ir3_forward, r.ir_side_offset, -math.pi / 2)
        heading_deg = math.degrees(s.theta) + self.field(np.array([s.x, s.y]))
        heading_deg += r.compass_noise_deg * self._rng.standard_normal()
        bearing = (90.0 - heading_deg) % 360.0
        return Reading(ir1, ir2, ir3, int(compass_symbol(bearing)), bearing)

    def _truth(self) -> dict:
        s = self._s
        arc, _ = project_arc(np.array([[s.x, s.y]]), self.contour)
        return {"x_m": s.x, "y_m": s.y, "theta_rad": s.theta, "arc_m": float(arc[0])}

    # API ----------------------------------------------------------------------
    def reset(self, seed: int = 0) -> tuple[Reading, dict]:
        """Place the robot on the traced contour at ``start_arc_m``, heading along it; first reading."""
        self._rng = np.random.default_rng(seed)
        p, heading = _point_at_arc(self.contour, self.start_arc_m)
        self._s = _State(float(p[0]), float(p[1]), heading)
        self._reading = self._sense()
        return self._reading, self._truth()

    def place(self, x: float, y: float, theta: float) -> Reading:
        """Put the robot at a pose (m, rad) and take a reading there (used by tests and demos)."""
        self._s = _State(float(x), float(y), float(theta))
        self._reading = self._sense()
        return self._reading

    def step(self, command: str | None = None) -> tuple[str, Reading, dict]:
        """Decide (WALLFOLLOW unless given), drive one control period, sense.

        Returns (command executed, new Reading, truth of the new pose incl. ``bumped``).
        """
        if self._reading is None:
            raise RuntimeError("call reset() first")
        rd = self._reading
        cmd = command or wallfollow(rd.ir1, rd.ir2, rd.ir3, self.d_w_cm, self.d_f_cm)
        bumped = self._drive(cmd)
        self._reading = self._sense()
        t = self._truth()
        t["bumped"] = bumped
        return cmd, self._reading, t

    def _drive(self, cmd: str) -> bool:
        """Integrate the unicycle motion for one control period with wheel noise and slip."""
        r, sp, s = self.robot, self.speed, self._s
        v = sp.v
        w = math.radians(sp.omega_deg[cmd])
        v_l = v - w * r.axle / 2.0
        v_r = v + w * r.axle / 2.0
        loss = 1.0 - min(abs(r.slip * self._rng.standard_normal()), 0.9)
        v_l *= (1.0 + r.wheel_noise * self._rng.standard_normal()) * loss
        v_r *= (1.0 + r.wheel_noise * self._rng.standard_normal()) * loss
        v_eff = (v_l + v_r) / 2.0
        w_eff = (v_r - v_l) / r.axle
        n_sub = 4
        h = sp.dt / n_sub
        bumped = False
        for _ in range(n_sub):
            th = s.theta
            if abs(w_eff) > 1e-9:
                nx = s.x + v_eff / w_eff * (math.sin(th + w_eff * h) - math.sin(th))
                ny = s.y - v_eff / w_eff * (math.cos(th + w_eff * h) - math.cos(th))
            else:
                nx = s.x + v_eff * h * math.cos(th)
                ny = s.y + v_eff * h * math.sin(th)
            s.theta = th + w_eff * h
            # a wall blocks the motion into it: the body slides along the wall (rotation still happens)
            new = np.array([nx, ny])
            if _dist_to_walls(new, self._a, self._b) < r.radius:
                bumped = True
                cur = np.array([s.x, s.y])
                q = _nearest_wall_point(cur, self._a, self._b)
                nrm = cur - q
                nrm /= max(np.linalg.norm(nrm), 1e-12)
                disp = new - cur
                new = cur + disp - min(0.0, float(disp @ nrm)) * nrm
                if _dist_to_walls(new, self._a, self._b) < r.radius:
                    new = cur
            s.x, s.y = float(new[0]), float(new[1])
        s.theta = (s.theta + math.pi) % (2 * math.pi) - math.pi
        return bumped


@dataclass
class SimResult:
    """A simulated run of ``n`` control steps. Readings/commands are observable; the rest is truth.

    Arrays have shape (n,): ``ir`` (n, 3) cm, ``compass`` int 0..7, ``field_deg`` (compass field
    bearing before binning), ``command`` int index into COMMANDS (the command taken *after*
    perceiving step t), ``t_ns`` log time; truth: ``x_m, y_m, theta_rad, arc_m`` (arc position on
    the traced contour, m, in [0, perimeter_m)), ``unwrapped_arc_m`` and ``bumped``.
    """

    world: str
    speed: str
    dt: float
    perimeter_m: float
    t_ns: np.ndarray
    ir: np.ndarray
    compass: np.ndarray
    field_deg: np.ndarray
    command: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    theta_rad: np.ndarray
    arc_m: np.ndarray
    bumped: np.ndarray
    unwrapped_arc_m: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def mean_loop_period(self, start: int = 0, stop: int | None = None) -> float:
        """True mean number of steps per loop over steps [start, stop) (from the truth arc)."""
        u = self.unwrapped_arc_m[start:stop]
        return (len(u) - 1) * self.perimeter_m / (u[-1] - u[0])


def _unwrap(arc: np.ndarray, perim: float) -> np.ndarray:
    d = np.diff(arc)
    d = (d + perim / 2) % perim - perim / 2
    return np.concatenate([[arc[0]], arc[0] + np.cumsum(d)])


def simulate(world: World | dict | str = "office5", n_steps: int = 2000, seed: int = 0,
             speed: str = "v9", start_arc_m: float = 0.0, robot: RobotParams | None = None,
             d_w_cm: float = 15.0, d_f_cm: float = 40.0) -> SimResult:
    """Run the closed loop for ``n_steps`` control steps from ``start_arc_m`` (deterministic in seed)."""
    env = WallFollowEnv(world, speed, robot, d_w_cm, d_f_cm, start_arc_m)
    rd, tr = env.reset(seed)
    ir = np.empty((n_steps, 3))
    comp = np.empty(n_steps, dtype=np.int32)
    fdeg = np.empty(n_steps)
    cmd = np.empty(n_steps, dtype=np.int32)
    pose = np.empty((n_steps, 4))
    bumped = np.zeros(n_steps, dtype=bool)
    for t in range(n_steps):
        ir[t] = (rd.ir1, rd.ir2, rd.ir3)
        comp[t] = rd.compass
        fdeg[t] = rd.field_deg
        pose[t] = (tr["x_m"], tr["y_m"], tr["theta_rad"], tr["arc_m"])
        # the command decided on this step's readings; the last step's move is simulated but unused
        c, rd, tr = env.step()
        cmd[t] = COMMANDS.index(c)
        if t + 1 < n_steps:
            bumped[t + 1] = tr["bumped"]
    dt = env.speed.dt
    t_ns = (np.arange(n_steps, dtype=np.int64) * int(round(dt * 1e9)))
    res = SimResult(env.world.name, env.speed.name, dt, env.perimeter, t_ns, ir, comp, fdeg, cmd,
                    pose[:, 0], pose[:, 1], pose[:, 2], pose[:, 3], bumped)
    res.unwrapped_arc_m = _unwrap(res.arc_m, env.perimeter)
    return res
