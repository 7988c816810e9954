"""The under-actuated arm of thesis Chapter 7: a damped spherical pendulum with a moving support,
an uncalibrated overhead camera, and a closed-loop environment (one control step = one revolution).

**Dynamics** (thesis 7.2 and Appendix A, Aston's parametrisation; the two errors of the printed
canonical equations corrected as in issue 11).  The bob relative to the support (metres, z up, the
support plane is z = 0)::

    x = l sin(theta) cos(phi),   y = l sin(phi),   z = -l cos(theta) cos(phi)

and with the support's horizontal acceleration (a_x, a_y) in m/s^2 (``accelerations``)::

    theta'' = 2 theta' phi' tan(phi) - (a_x cos(theta) + g sin(theta)) / (l cos(phi)) - delta theta'
    phi''   = -theta'^2 cos(phi) sin(phi) + (a_x sin(theta) sin(phi) - a_y cos(phi)) / l
              - (g / l) cos(theta) sin(phi) - delta phi'

For the appendix's support circle, a = -r w^2 (cos wt, sin wt), this is term by term the corrected
appendix form (:func:`appendix_rhs`).  The damping -delta theta', -delta phi' is the thesis's.
Units: angles rad, rates rad/s, l and r in m, g in m/s^2, delta in 1/s, omega in rad/s inside
the kernels (the public parameters give the circling frequency in Hz).

**Support motion.** A revolution of action ``a`` moves the attachment point once round a circle of
radius r through its rest point (the origin), counter-clockwise starting in +y, at the circling
frequency; action ``b`` holds it at the rest point.  Motion is a list of *segments* (duration,
radius, angular rate, start angle, moving) with the support at ``r (cos psi - 1, sin psi)``; a
position-controlled servo changes the support velocity abruptly between segments (start and stop
of a circle, a stall), so the bob's absolute velocity is kept and its velocity relative to the
support jumps by minus the support's velocity change (projected on the sphere; the rod's impulsive
tension takes the radial part): :func:`kick`.  That is the time integral of a delta in (a_x, a_y),
so rest, circling and switching between them are exact.  The ball starts at rest.

**Integration.** Fixed-step RK4 (``dt`` s, each segment split into equal steps <= dt), vectorised
over a batch of pendulums in numba kernels; :func:`integrate_segments_ivp` runs the same segments
through scipy's ``solve_ivp`` as a cross-check.  A step that diverges (non-finite state, rates
beyond 1e3 rad/s: an energy blow-up) or reaches the parametrisation's singularity (|cos phi| < 1e-6,
the ball level with the support plane along y) raises :class:`IntegrationError`.

**Camera** (:class:`CameraParams`): overhead pinhole camera 1380 mm above the support plane,
160 x 120 px, with a focal length, principal point, offset, tilt and yaw the learner never sees.
The observation of a frame is the pixel difference (dx, dy) between the centroids of the ball
blob and of the attachment-point patch, with centroid noise and the bias of misclassifying about
10 % of the ball's pixels (its specular highlight) as patch pixels.  H = |(dx, dy)|.

**Timing** (:class:`TimingParams`): the control loop runs at the frame rate (25 Hz, 20 frames per
800 ms revolution).  A frame is captured ``capture_lead_ms`` before each control tick, +- the
jitter; rarely the loop stalls (a longer delay), and the arm holds still for that time; rarely a
frame is lost (no message).  The command of a revolution is logged at its start; the frames of a
revolution are the ones captured between its command and the next one.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numba import njit, prange

__all__ = [
    "ArmParams", "CameraParams", "TimingParams", "IntegrationError", "ArmEnv", "Revolution",
    "accelerations", "appendix_rhs", "rhs", "energy", "kick", "height_m", "bob_position",
    "integrate_segments", "integrate_segments_ivp", "circle_segments", "circle_grid_heights",
    "circle_grid_heights_numpy", "frames_per_revolution", "explore_schedule", "parse_schedule",
    "OMEGA0_HZ", "MOVE", "HOLD",
]

MOVE = 1.0
HOLD = 0.0
_RATE_MAX = 1.0e3      # rad/s: beyond this the integration has blown up
_COS_MIN = 1.0e-6      # |cos phi| below this is the coordinate singularity


class IntegrationError(ValueError):
    """The RK4 integration diverged or reached the coordinate singularity; ``param`` names the
    parameter most likely at fault (``dt`` for a divergence)."""

    def __init__(self, msg: str, param: str = "dt") -> None:
        super().__init__(msg)
        self.param = param


@dataclass(frozen=True)
class ArmParams:
    """The pendulum and the actions (thesis 7.2 and 7.6).

    l_m: link length (m); g: gravity (m/s^2); delta: damping (1/s); omega_hz: circling frequency of
    action a (Hz; one revolution = 1/omega_hz s); radius_a_m: circle radius of action a (m).
    """

    l_m: float = 0.215
    g: float = 9.81
    delta: float = 1.6
    omega_hz: float = 1.25
    radius_a_m: float = 0.050

    def check(self) -> None:
        for name in ("l_m", "g", "omega_hz"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        for name in ("delta", "radius_a_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")

    @property
    def period_s(self) -> float:
        return 1.0 / self.omega_hz


#: Natural frequency of the pendulum (Hz), thesis 7.2: (1/2 pi) sqrt(g / l) for l = 215 mm.
OMEGA0_HZ = math.sqrt(9.81 / 0.215) / (2.0 * math.pi)


# ------------------------------------------------------------------------------------------------
# Equations of motion
# ------------------------------------------------------------------------------------------------

# Inlined polynomial sin/cos (Cody-Waite reduction to [-pi/4, pi/4], Taylor to x^15 / x^16, error
# < 2e-16 over the range that matters): unlike libm calls they vectorise across the batch.

_S = (-1.0 / 6, 1.0 / 120, -1.0 / 5040, 1.0 / 362880, -1.0 / 39916800, 1.0 / 6227020800, -1.0 / 1307674368000)
_C = (-0.5, 1.0 / 24, -1.0 / 720, 1.0 / 40320, -1.0 / 3628800, 1.0 / 479001600, -1.0 / 87178291200,
      1.0 / 20922789888000)
_S3, _S5, _S7, _S9, _S11, _S13, _S15 = _S
_C2, _C4, _C6, _C8, _C10, _C12, _C14, _C16 = _C
_TWO_OVER_PI = 2.0 / math.pi
# fast-math flags without nnan / ninf: NaN and inf keep their meaning, which the divergence checks need
_FAST = {"contract", "arcp", "nsz", "afn", "reassoc"}
_PIO2_HI = 1.5707963267341256e+00
_PIO2_LO = 6.077100506506192e-11


@njit(cache=True, fastmath=_FAST, inline="always")
def _sincos(x: float) -> tuple[float, float]:  # pragma: no cover - numba
    q = math.floor(x * _TWO_OVER_PI + 0.5)
    r = (x - q * _PIO2_HI) - q * _PIO2_LO
    z = r * r
    s = r + r * z * (_S3 + z * (_S5 + z * (_S7 + z * (_S9 + z * (_S11 + z * (_S13 + z * _S15))))))
    c = 1.0 + z * (_C2 + z * (_C4 + z * (_C6 + z * (_C8 + z * (_C10 + z * (_C12 + z * (_C14 + z * _C16)))))))
    qi = np.int64(q) & 3
    swap = qi & 1
    ss = 1.0 - 2.0 * ((qi >> 1) & 1)
    sc = 1.0 - 2.0 * (((qi + 1) >> 1) & 1)
    sn = ss * (c if swap else s)
    cs = sc * (s if swap else c)
    return sn, cs


@njit(cache=True, fastmath=_FAST, inline="always")
def _accel_fast(th: float, ph: float, thd: float, phd: float, ax: float, ay: float, il: float, g: float,
                delta: float) -> tuple[float, float, float, float]:  # pragma: no cover - numba
    """(theta'', phi'', cos theta cos phi, cos phi) at the given state."""
    sth, cth = _sincos(th)
    sph, cph = _sincos(ph)
    icph = 1.0 / cph
    thdd = 2.0 * thd * phd * sph * icph - (ax * cth + g * sth) * icph * il - delta * thd
    phdd = -thd * thd * cph * sph + (ax * sth * sph - ay * cph) * il - g * il * cth * sph - delta * phd
    return thdd, phdd, cth * cph, cph



def accelerations(th: Any, ph: Any, thd: Any, phd: Any, ax: Any, ay: Any, l: float = 0.215, g: float = 9.81,
                  delta: float = 1.6) -> tuple[Any, Any]:
    """(theta'', phi'') in rad/s^2 for the support acceleration (ax, ay) in m/s^2 (numpy broadcasting)."""
    sth, cth, sph, cph = np.sin(th), np.cos(th), np.sin(ph), np.cos(ph)
    thdd = 2.0 * thd * phd * sph / cph - (ax * cth + g * sth) / (l * cph) - delta * thd
    phdd = -thd * thd * cph * sph + (ax * sth * sph - ay * cph) / l - g / l * cth * sph - delta * phd
    return thdd, phdd


def rhs(t: float, y: np.ndarray, support_accel: Callable[[float], tuple[float, float]], l: float = 0.215,
        g: float = 9.81, delta: float = 1.6) -> np.ndarray:
    """d/dt of y = (theta, phi, theta', phi') for any support acceleration ``support_accel(t) -> (ax, ay)``
    (the generalised form; solve_ivp signature once the extra arguments are bound)."""
    ax, ay = support_accel(t)
    thdd, phdd = accelerations(y[0], y[1], y[2], y[3], ax, ay, l, g, delta)
    return np.array([y[2], y[3], thdd, phdd])


def appendix_rhs(t: float, y: np.ndarray, r: float, omega: float, l: float = 0.215, g: float = 9.81,
                 delta: float = 1.6) -> np.ndarray:
    """The corrected canonical equations of Appendix A for the support on x = r cos wt, y = r sin wt
    (omega in rad/s), written exactly as in issue 11 (a reference for the tests, not used by the kernels)."""
    th, ph, thd, phd = y
    w2 = r * omega * omega
    thdd = (2 * thd * phd * math.tan(ph) + (w2 / l) * math.cos(omega * t) * math.cos(th) / math.cos(ph)
            - (g / l) * math.sin(th) / math.cos(ph) - delta * thd)
    phdd = (-thd ** 2 * math.cos(ph) * math.sin(ph)
            - (w2 / l) * (math.cos(omega * t) * math.sin(th) * math.sin(ph) - math.sin(omega * t) * math.cos(ph))
            - (g / l) * math.cos(th) * math.sin(ph) - delta * phd)
    return np.array([thd, phd, thdd, phdd])


def energy(y: np.ndarray, l: float = 0.215, g: float = 9.81) -> np.ndarray:
    """Mechanical energy per unit mass (J/kg) relative to the support, y (..., 4): kinetic
    l^2 (phi'^2 + theta'^2 cos^2 phi) / 2 plus potential g z.  Conserved with delta = 0 and the support at rest."""
    y = np.asarray(y, dtype=float)
    th, ph, thd, phd = y[..., 0], y[..., 1], y[..., 2], y[..., 3]
    return 0.5 * l * l * (phd ** 2 + (thd * np.cos(ph)) ** 2) - g * l * np.cos(th) * np.cos(ph)


def height_m(y: np.ndarray, l: float = 0.215) -> np.ndarray:
    """The thesis's true height h = l + z (m) of the bob above its resting point, y (..., 4)."""
    y = np.asarray(y, dtype=float)
    return l * (1.0 - np.cos(y[..., 0]) * np.cos(y[..., 1]))


def bob_position(y: np.ndarray, l: float = 0.215) -> np.ndarray:
    """Bob position relative to the support (m), shape (..., 3)."""
    y = np.asarray(y, dtype=float)
    th, ph = y[..., 0], y[..., 1]
    return np.stack([l * np.sin(th) * np.cos(ph), l * np.sin(ph), -l * np.cos(th) * np.cos(ph)], axis=-1)


@njit(cache=True, inline="always")
def _kick(y: np.ndarray, dvx: float, dvy: float, l: float) -> None:  # pragma: no cover - numba
    sth = math.sin(y[0])
    cth = math.cos(y[0])
    sph = math.sin(y[1])
    cph = math.cos(y[1])
    y[2] += -dvx * cth / (l * cph)
    y[3] += (dvx * sth * sph - dvy * cph) / l


def kick(y: np.ndarray, dvx: float, dvy: float, l: float = 0.215) -> np.ndarray:
    """The state just after the support velocity jumps by (dvx, dvy) m/s (bob's absolute velocity kept)."""
    out = np.array(y, dtype=float)
    _kick(out, float(dvx), float(dvy), float(l))
    return out


# ------------------------------------------------------------------------------------------------
# Segments and the RK4 kernels
# ------------------------------------------------------------------------------------------------
# A segment row: [duration s, radius m, angular rate rad/s, start angle rad, moving (1) / holding (0)].
# Support position r (cos psi - 1, sin psi); velocity r w (-sin psi, cos psi) while moving, else 0.

@njit(cache=True, inline="always")
def _rk4_segment(y: np.ndarray, T: float, dt: float, r: float, w: float, psi0: float, l: float, g: float,
                 delta: float) -> tuple[float, int, int]:  # pragma: no cover - numba
    """Advance y in place over T seconds; returns (sum of heights at the step ends, steps, status)."""
    if T <= 0.0:
        return 0.0, 0, 0
    n = int(math.ceil(T / dt - 1e-9))
    if n < 1:
        n = 1
    h = T / n
    h2 = 0.5 * h
    A = r * w * w
    il = 1.0 / l
    th, ph, thd, phd = y[0], y[1], y[2], y[3]
    hs = 0.0
    for k in range(n):
        p0 = psi0 + w * h * k
        s0, c0 = _sincos(p0)
        s1, c1 = _sincos(p0 + w * h2)
        s2, c2 = _sincos(p0 + w * h)
        a1, b1, _, _ = _accel_fast(th, ph, thd, phd, -A * c0, -A * s0, il, g, delta)
        a2, b2, _, _ = _accel_fast(th + h2 * thd, ph + h2 * phd, thd + h2 * a1, phd + h2 * b1, -A * c1, -A * s1, il,
                                   g, delta)
        a3, b3, _, _ = _accel_fast(th + h2 * thd + h2 * h2 * a1, ph + h2 * phd + h2 * h2 * b1, thd + h2 * a2,
                                   phd + h2 * b2, -A * c1, -A * s1, il, g, delta)
        a4, b4, _, _ = _accel_fast(th + h * thd + h * h2 * a2, ph + h * phd + h * h2 * b2, thd + h * a3,
                                   phd + h * b3, -A * c2, -A * s2, il, g, delta)
        th = th + h * (thd + h / 6.0 * (a1 + a2 + a3))
        ph = ph + h * (phd + h / 6.0 * (b1 + b2 + b3))
        thd = thd + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        phd = phd + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        sph, cph = _sincos(ph)
        sth, cth = _sincos(th)
        if not (abs(thd) < _RATE_MAX and abs(phd) < _RATE_MAX):
            y[0], y[1], y[2], y[3] = th, ph, thd, phd
            return hs, k + 1, 1
        if not abs(cph) > _COS_MIN:
            y[0], y[1], y[2], y[3] = th, ph, thd, phd
            return hs, k + 1, 2
        hs += l * (1.0 - cth * cph)
    y[0], y[1], y[2], y[3] = th, ph, thd, phd
    return hs, n, 0


def _segments_impl(y: np.ndarray, vs: np.ndarray, seg: np.ndarray, dt: float, l: float, g: float, delta: float,
                     y_end: np.ndarray, hsum: np.ndarray, nsteps: np.ndarray,
                     status: np.ndarray) -> None:  # pragma: no cover - numba
    B = seg.shape[0]
    S = seg.shape[1]
    for b in prange(B):
        yy = y[b].copy()
        for k in range(S):
            T = seg[b, k, 0]
            r = seg[b, k, 1]
            w = seg[b, k, 2] if seg[b, k, 4] > 0.5 else 0.0
            psi0 = seg[b, k, 3]
            vx = -r * w * math.sin(psi0)
            vy = r * w * math.cos(psi0)
            _kick(yy, vx - vs[b, 0], vy - vs[b, 1], l)
            hs, n, st = _rk4_segment(yy, T, dt, r, w, psi0, l, g, delta)
            pe = psi0 + w * T
            vs[b, 0] = -r * w * math.sin(pe)
            vs[b, 1] = r * w * math.cos(pe)
            y_end[b, k, 0] = yy[0]
            y_end[b, k, 1] = yy[1]
            y_end[b, k, 2] = yy[2]
            y_end[b, k, 3] = yy[3]
            hsum[b, k] = hs
            nsteps[b, k] = n
            if st != 0:
                status[b] = st
                for k2 in range(k + 1, S):
                    y_end[b, k2, :] = np.nan
                break
        y[b, 0] = yy[0]
        y[b, 1] = yy[1]
        y[b, 2] = yy[2]
        y[b, 3] = yy[3]


# a parallel version for batches and a serial one for a few pendulums (a parallel launch can cost
# milliseconds on a busy machine, more than a revolution of one pendulum)
_segments_parallel = njit(cache=True, parallel=True)(_segments_impl)
_segments_serial = njit(cache=True)(_segments_impl)
_PARALLEL_MIN = 16


def _status_error(status: np.ndarray, dt: float) -> None:
    if np.any(status == 1):
        raise IntegrationError(f"the RK4 integration diverged (non-finite state or rates beyond {_RATE_MAX:g} "
                               f"rad/s, an energy blow-up) with dt = {dt:g} s; use a smaller step", "dt")
    if np.any(status == 2):
        raise IntegrationError(f"the ball reached the parametrisation's singularity (|cos phi| < {_COS_MIN:g}: "
                               f"level with the support plane, where it would hit the arm) with dt = {dt:g} s; "
                               "use a smaller step or a gentler forcing", "dt")


@dataclass
class SegmentResult:
    """State at the end of every segment (B, S, 4), the support velocity after the last one (B, 2),
    the sum and number of the integrator-step heights per segment (B, S)."""

    y_end: np.ndarray
    v_support: np.ndarray
    h_sum: np.ndarray
    n_steps: np.ndarray


def integrate_segments(y0: np.ndarray, segments: np.ndarray, *, dt: float = 0.005, arm: ArmParams | None = None,
                       v_support: np.ndarray | None = None) -> SegmentResult:
    """Fixed-step RK4 over support segments, for a batch.

    y0 (B, 4) or (4,); segments (B, S, 5) or (S, 5) rows [duration s, radius m, rate rad/s, start angle rad,
    moving]; v_support (B, 2) the support velocity before the first segment (default 0: at rest).
    The velocity jump between segments is applied as :func:`kick`.  Raises IntegrationError on divergence.
    """
    arm = arm or ArmParams()
    if not (math.isfinite(dt) and dt > 0):
        raise IntegrationError(f"dt must be a finite number > 0, got {dt!r}", "dt")
    y = np.array(y0, dtype=np.float64, ndmin=2, copy=True)
    seg = np.asarray(segments, dtype=np.float64)
    if seg.ndim == 2:
        seg = np.broadcast_to(seg, (y.shape[0], *seg.shape))
    seg = np.ascontiguousarray(seg)
    B, S = seg.shape[0], seg.shape[1]
    vs = np.zeros((B, 2)) if v_support is None else np.array(v_support, dtype=np.float64, ndmin=2, copy=True)
    y_end = np.empty((B, S, 4))
    hsum = np.zeros((B, S))
    nst = np.zeros((B, S), dtype=np.int64)
    status = np.zeros(B, dtype=np.int64)
    kernel = _segments_parallel if B >= _PARALLEL_MIN else _segments_serial
    kernel(y, vs, seg, float(dt), arm.l_m, arm.g, arm.delta, y_end, hsum, nst, status)
    _status_error(status, dt)
    return SegmentResult(y_end, vs, hsum, nst)


def integrate_segments_ivp(y0: np.ndarray, segments: np.ndarray, *, arm: ArmParams | None = None,
                           method: str = "RK45", rtol: float = 1e-9, atol: float = 1e-11,
                           v_support: Sequence[float] = (0.0, 0.0)) -> np.ndarray:
    """The same segments for one pendulum through scipy's ``solve_ivp`` (the generalised rhs with the
    circle's acceleration); returns the state at the end of every segment, (S, 4)."""
    from scipy.integrate import solve_ivp

    arm = arm or ArmParams()
    y = np.array(y0, dtype=float)
    vs = np.array(v_support, dtype=float)
    out = []
    for T, r, w, psi0, moving in np.asarray(segments, dtype=float):
        w = w if moving > 0.5 else 0.0
        v = np.array([-r * w * math.sin(psi0), r * w * math.cos(psi0)])
        y = kick(y, v[0] - vs[0], v[1] - vs[1], arm.l_m)
        if T > 0:
            def acc(t: float, r: float = r, w: float = w, psi0: float = psi0) -> tuple[float, float]:
                return -r * w * w * math.cos(psi0 + w * t), -r * w * w * math.sin(psi0 + w * t)

            sol = solve_ivp(rhs, (0.0, T), y, method=method, rtol=rtol, atol=atol, args=(acc, arm.l_m, arm.g,
                                                                                         arm.delta))
            if not sol.success:
                raise IntegrationError(f"solve_ivp failed: {sol.message}", "dt")
            y = sol.y[:, -1]
        pe = psi0 + w * T
        vs = np.array([-r * w * math.sin(pe), r * w * math.cos(pe)])
        out.append(y.copy())
    return np.asarray(out)


def circle_segments(schedule: Sequence[float], arm: ArmParams | None = None, split: int = 1) -> np.ndarray:
    """Segments (S, 5) for a revolution schedule: radius (m) per revolution, 0 = rest; each revolution
    is split into ``split`` equal segments (for sampling)."""
    arm = arm or ArmParams()
    w = 2.0 * math.pi * arm.omega_hz
    T = arm.period_s / split
    rows = []
    for r in schedule:
        for j in range(split):
            rows.append([T, float(r), w, w * T * j, MOVE if r > 0 else HOLD])
    return np.asarray(rows, dtype=np.float64).reshape(-1, 5)


# ------------------------------------------------------------------------------------------------
# Fig. 7.6: the (r, omega) grid as one batch, SIMD over pendulums
# ------------------------------------------------------------------------------------------------
_CHUNK = 64


@njit(cache=True, fastmath=_FAST, parallel=True)
def _grid_kernel(r: np.ndarray, w: np.ndarray, n_per_circle: int, n_circles: int, n_avg: int, l: float, g: float,
                 delta: float, out: np.ndarray, final: np.ndarray,
                 extremes: np.ndarray) -> None:  # pragma: no cover - numba
    B = r.size
    n_chunks = (B + _CHUNK - 1) // _CHUNK
    il = 1.0 / l
    for ci in prange(n_chunks):
        lo = ci * _CHUNK
        m = min(B, lo + _CHUNK) - lo
        th = np.zeros(m)
        ph = np.zeros(m)
        thd = np.zeros(m)
        phd = np.empty(m)
        A = np.empty(m)
        c = np.ones(m)
        s = np.zeros(m)
        cr = np.empty(m)
        sr = np.empty(m)
        dt = np.empty(m)
        hsum = np.zeros(m)
        rmax = np.zeros(m)
        cmin = np.ones(m)
        for j in range(m):
            b = lo + j
            phd[j] = -r[b] * w[b] * il  # the support starts circling: velocity (0, r w) from rest
            A[j] = r[b] * w[b] * w[b]
            dt[j] = 2.0 * math.pi / w[b] / n_per_circle
            cr[j] = math.cos(0.5 * w[b] * dt[j])
            sr[j] = math.sin(0.5 * w[b] * dt[j])
        n_total = n_per_circle * n_circles
        n_first_avg = n_total - n_avg * n_per_circle
        for k in range(n_total):
            # weight of a step's height in the average: the heights at the start of the last n_avg circles' steps
            wk = l if k >= n_first_avg else 0.0
            for j in range(m):
                h = dt[j]
                h2 = 0.5 * h
                c0 = c[j]
                s0 = s[j]
                c1 = c0 * cr[j] - s0 * sr[j]
                s1 = s0 * cr[j] + c0 * sr[j]
                c2 = c1 * cr[j] - s1 * sr[j]
                s2 = s1 * cr[j] + c1 * sr[j]
                a = A[j]
                x0 = th[j]
                y0 = ph[j]
                u0 = thd[j]
                v0 = phd[j]
                # cc = cos theta cos phi and cy = cos phi at the step's start state
                a1, b1, cc, cy = _accel_fast(x0, y0, u0, v0, -a * c0, -a * s0, il, g, delta)
                a2, b2, _, _ = _accel_fast(x0 + h2 * u0, y0 + h2 * v0, u0 + h2 * a1, v0 + h2 * b1, -a * c1, -a * s1,
                                           il, g, delta)
                a3, b3, _, _ = _accel_fast(x0 + h2 * u0 + h2 * h2 * a1, y0 + h2 * v0 + h2 * h2 * b1, u0 + h2 * a2,
                                           v0 + h2 * b2, -a * c1, -a * s1, il, g, delta)
                a4, b4, _, _ = _accel_fast(x0 + h * u0 + h * h2 * a2, y0 + h * v0 + h * h2 * b2, u0 + h * a3,
                                           v0 + h * b3, -a * c2, -a * s2, il, g, delta)
                x1 = x0 + h * (u0 + h / 6.0 * (a1 + a2 + a3))
                y1 = y0 + h * (v0 + h / 6.0 * (b1 + b2 + b3))
                u1 = u0 + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
                v1 = v0 + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                th[j] = x1
                ph[j] = y1
                thd[j] = u1
                phd[j] = v1
                c[j] = c2
                s[j] = s2
                hsum[j] += wk * (1.0 - cc)
                # running extremes, branch-free (keeps the loop vectorisable); checked after the kernel
                rmax[j] = max(rmax[j], max(abs(u1), abs(v1)))
                cmin[j] = min(cmin[j], abs(cy))
        for j in range(m):
            out[lo + j] = hsum[j] / (n_avg * n_per_circle)
            final[lo + j, 0] = th[j]
            final[lo + j, 1] = ph[j]
            final[lo + j, 2] = thd[j]
            final[lo + j, 3] = phd[j]
            extremes[lo + j, 0] = rmax[j]
            extremes[lo + j, 1] = cmin[j]


def _grid_steps(omega_hz: np.ndarray, dt: float) -> int:
    return max(1, int(math.ceil(1.0 / float(np.min(omega_hz)) / dt - 1e-9)))


def circle_grid_heights(radius_m: np.ndarray, omega_hz: np.ndarray, *, n_circles: int = 9, n_avg: int = 1,
                        dt: float = 0.005, arm: ArmParams | None = None) -> np.ndarray:
    """Mean true height (m) over the last ``n_avg`` of ``n_circles`` support circles, from rest, for
    every (radius, frequency) pair (flat arrays of one shape), in one SIMD batch (Fig. 7.6).

    Every pendulum takes the same number of RK4 steps per circle, ceil(longest period / dt), so each
    step is <= dt; the mean is over the integrator steps (as in the thesis: the state at each step's start).
    """
    arm = arm or ArmParams()
    r = np.ascontiguousarray(radius_m, dtype=np.float64).ravel()
    f = np.ascontiguousarray(omega_hz, dtype=np.float64).ravel()
    if r.shape != f.shape:
        raise ValueError(f"radius_m and omega_hz must have one shape, got {np.shape(radius_m)}, {np.shape(omega_hz)}")
    if not (math.isfinite(dt) and dt > 0):
        raise IntegrationError(f"dt must be a finite number > 0, got {dt!r}", "dt")
    if np.any(f <= 0) or np.any(r < 0):
        raise ValueError("omega_hz must be > 0 and radius_m >= 0")
    if not 1 <= n_avg <= n_circles:
        raise ValueError(f"need 1 <= n_avg <= n_circles, got {n_avg}, {n_circles}")
    out = np.empty(r.size)
    final = np.empty((r.size, 4))
    extremes = np.empty((r.size, 2))
    _grid_kernel(r, 2.0 * np.pi * f, _grid_steps(f, dt), int(n_circles), int(n_avg), arm.l_m, arm.g, arm.delta,
                 out, final, extremes)
    status = np.where(~np.isfinite(final).all(axis=1) | ~np.isfinite(out) | ~(extremes[:, 0] < _RATE_MAX), 1,
                      np.where(~(extremes[:, 1] > _COS_MIN), 2, 0))
    _status_error(status, dt)
    return out.reshape(np.shape(radius_m))


def circle_grid_heights_numpy(radius_m: np.ndarray, omega_hz: np.ndarray, *, n_circles: int = 9, n_avg: int = 1,
                              dt: float = 0.005, arm: ArmParams | None = None) -> np.ndarray:
    """The same computation as :func:`circle_grid_heights` in plain numpy (vectorised over the batch,
    libm trig, a python loop over the steps): the reference and the benchmark's baseline."""
    arm = arm or ArmParams()
    r = np.asarray(radius_m, dtype=np.float64).ravel()
    w = 2.0 * np.pi * np.asarray(omega_hz, dtype=np.float64).ravel()
    n = _grid_steps(w / (2 * np.pi), dt)
    h = 2.0 * np.pi / w / n
    l, g, d = arm.l_m, arm.g, arm.delta
    y = np.zeros((4, r.size))
    y[3] = -r * w / l
    A = r * w * w
    hsum = np.zeros(r.size)

    def f(y: np.ndarray, t: np.ndarray) -> np.ndarray:
        a, b = accelerations(y[0], y[1], y[2], y[3], -A * np.cos(w * t), -A * np.sin(w * t), l, g, d)
        return np.stack([y[2], y[3], a, b])

    total = n * n_circles
    for k in range(total):
        t = k * h
        if k >= total - n_avg * n:  # the height at the start of each step of the averaged circles
            hsum += l * (1.0 - np.cos(y[0]) * np.cos(y[1]))
        k1 = f(y, t)
        k2 = f(y + 0.5 * h * k1, t + 0.5 * h)
        k3 = f(y + 0.5 * h * k2, t + 0.5 * h)
        k4 = f(y + h * k3, t + h)
        y = y + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    if not np.all(np.isfinite(y)):
        raise IntegrationError(f"the RK4 integration diverged with dt = {dt:g} s", "dt")
    return (hsum / (n_avg * n)).reshape(np.shape(radius_m))


# ------------------------------------------------------------------------------------------------
# Camera and timing
# ------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class CameraParams:
    """Overhead pinhole camera, uncalibrated (none of this is known to the learner).

    height_m: optical centre above the support plane (thesis: 1380 mm); width_px, height_px: image
    size (160 x 120); focal_px: focal length in pixels (**fitted**: chosen so that H spans about the
    thesis's 0-40 px range; the thesis does not give it); principal_px: principal point; offset_m:
    horizontal offset of the optical centre from the support's rest point; tilt_deg about an axis at
    tilt_azimuth_deg, then yaw_deg about the optical axis; noise_px: std of each centroid coordinate;
    misclass: fraction of ball pixels classified as patch pixels (thesis: usually < 10 %), varying per
    frame by +- misclass_spread (relative); highlight: offset of those pixels' centroid from the
    ball's centre, in ball radii, toward highlight_dir_deg in the image; ball_radius_m (thesis: 75 mm),
    patch_radius_m: the blobs' sizes.
    """

    height_m: float = 1.380
    width_px: int = 160
    height_px: int = 120
    focal_px: float = 280.0
    principal_px: tuple[float, float] = (81.2, 58.7)
    offset_m: tuple[float, float] = (0.021, -0.014)
    tilt_deg: float = 2.0
    tilt_azimuth_deg: float = 35.0
    yaw_deg: float = 12.0
    noise_px: float = 0.4
    misclass: float = 0.10
    misclass_spread: float = 0.3
    highlight: float = 0.35
    highlight_dir_deg: float = 225.0
    ball_radius_m: float = 0.075
    patch_radius_m: float = 0.060

    def check(self) -> None:
        for name in ("height_m", "focal_px", "ball_radius_m", "patch_radius_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        for name in ("noise_px", "misclass_spread", "highlight"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if not 0.0 <= self.misclass < 1.0:
            raise ValueError(f"misclass must be in [0, 1), got {self.misclass!r}")
        if self.width_px < 1 or self.height_px < 1:
            raise ValueError(f"image size must be >= 1 px, got {self.width_px} x {self.height_px}")

    def rotation(self) -> np.ndarray:
        """Rows: the image u axis, v axis and optical axis in world coordinates."""
        a = math.radians(self.tilt_azimuth_deg)
        t = math.radians(self.tilt_deg)
        k = np.array([math.cos(a), math.sin(a), 0.0])  # tilt axis (horizontal)
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        Rt = np.eye(3) + math.sin(t) * K + (1 - math.cos(t)) * K @ K
        yw = math.radians(self.yaw_deg)
        Rz = np.array([[math.cos(yw), -math.sin(yw), 0], [math.sin(yw), math.cos(yw), 0], [0, 0, 1]])
        nominal = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])  # u east, v south, looking down
        return nominal @ (Rt @ Rz).T

    def project(self, points: np.ndarray, R: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixel coordinates (u, v) and depth (m) of world points (..., 3); R: :meth:`rotation`, if known."""
        R = self.rotation() if R is None else R
        c = np.array([self.offset_m[0], self.offset_m[1], self.height_m])
        d = np.asarray(points, dtype=float) - c
        cam = d @ R.T
        depth = cam[..., 2]
        u = self.principal_px[0] + self.focal_px * cam[..., 0] / depth
        v = self.principal_px[1] + self.focal_px * cam[..., 1] / depth
        return u, v, depth

    def observe(self, ball: np.ndarray, patch: np.ndarray, noise: np.ndarray, mis: np.ndarray,
                R: np.ndarray | None = None) -> tuple[
            np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """(dx, dy) in pixels for ball and patch centres (..., 3) in world coordinates.

        noise (..., 4) standard normal draws (ball u, v, patch u, v); mis (...) uniform draws in [-1, 1]
        for the per-frame misclassified fraction.  Returns dx, dy, in_view (the ball blob lies in
        the image) and the blob details (centroids in px and pixel counts).
        """
        ub, vb, db = self.project(ball, R)
        up, vp, dp = self.project(patch, R)
        rb = self.focal_px * self.ball_radius_m / db            # ball radius in px
        n_b = math.pi * rb ** 2
        n_p = math.pi * (self.focal_px * self.patch_radius_m / dp) ** 2
        frac = np.clip(self.misclass * (1.0 + self.misclass_spread * mis), 0.0, 0.5)
        n_m = frac * n_b
        hd = math.radians(self.highlight_dir_deg)
        um = ub + self.highlight * rb * math.cos(hd)
        vm = vb + self.highlight * rb * math.sin(hd)
        # the misclassified pixels leave the ball blob and join the patch blob
        ub2 = (n_b * ub - n_m * um) / (n_b - n_m) + self.noise_px * noise[..., 0]
        vb2 = (n_b * vb - n_m * vm) / (n_b - n_m) + self.noise_px * noise[..., 1]
        up2 = (n_p * up + n_m * um) / (n_p + n_m) + self.noise_px * noise[..., 2]
        vp2 = (n_p * vp + n_m * vm) / (n_p + n_m) + self.noise_px * noise[..., 3]
        in_view = (ub >= 0) & (ub < self.width_px) & (vb >= 0) & (vb < self.height_px)
        blobs = {"ball_u": ub2, "ball_v": vb2, "ball_px": n_b - n_m, "patch_u": up2, "patch_v": vp2,
                 "patch_px": n_p + n_m}
        return ub2 - up2, vb2 - vp2, in_view, blobs


@dataclass(frozen=True)
class TimingParams:
    """The frame-driven control loop.

    frame_hz: camera and control rate (thesis 7.6: 25 Hz); jitter_ms: capture time +- (uniform;
    thesis: 40 +- 1 ms); capture_lead_ms: a frame is captured this long before its control tick
    (the image processing time); delay_prob: chance per tick that the loop stalls, delay_ms its
    range [lo, hi] (the arm holds still meanwhile); drop_prob: chance that a frame is lost.
    Delay and drop probabilities are not from the thesis ("rare"): chosen.
    """

    frame_hz: float = 25.0
    jitter_ms: float = 1.0
    capture_lead_ms: float = 2.0
    delay_prob: float = 0.002
    delay_ms: tuple[float, float] = (10.0, 60.0)
    drop_prob: float = 0.001

    def check(self, arm: ArmParams) -> None:
        if not (math.isfinite(self.frame_hz) and self.frame_hz > 0):
            raise ValueError(f"frame_hz must be a finite number > 0, got {self.frame_hz!r}")
        n = frames_per_revolution(self.frame_hz, arm.omega_hz)
        if n < 1:
            raise ValueError(f"frame_hz = {self.frame_hz:g} leaves no frame in a revolution of "
                             f"{1e3 * arm.period_s:g} ms (needs >= {arm.omega_hz:g} Hz)")
        tick_ms = 1e3 / self.frame_hz
        if not (0 <= self.jitter_ms < self.capture_lead_ms and self.capture_lead_ms + self.jitter_ms < tick_ms):
            raise ValueError(f"need 0 <= jitter_ms < capture_lead_ms and capture_lead_ms + jitter_ms < the tick "
                             f"({tick_ms:g} ms), got jitter {self.jitter_ms!r}, lead {self.capture_lead_ms!r}")
        for name in ("delay_prob", "drop_prob"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {v!r}")
        lo, hi = self.delay_ms
        if not (0 <= lo <= hi and math.isfinite(hi)):
            raise ValueError(f"delay_ms must be [lo, hi] with 0 <= lo <= hi, got {list(self.delay_ms)}")


def frames_per_revolution(frame_hz: float, omega_hz: float) -> int:
    """Control ticks (frames) in one revolution: floor(frame_hz / omega_hz)."""
    return int(math.floor(frame_hz / omega_hz + 1e-9))


# ------------------------------------------------------------------------------------------------
# Exploration schedules
# ------------------------------------------------------------------------------------------------

def parse_schedule(pattern: str, k_values: Sequence[int]) -> list[str]:
    """One pass of a schedule pattern such as ``"a^4 b^k a^k b^10"`` for each k in ``k_values``:
    a list of action letters.  Tokens are ``<action>^<count>`` or ``<action>^k`` (or a bare action)."""
    tokens = pattern.split()
    if not tokens:
        raise ValueError("the schedule pattern is empty")
    out: list[str] = []
    for k in k_values:
        for tok in tokens:
            name, _, cnt = tok.partition("^")
            if name not in ("a", "b"):
                raise ValueError(f"schedule token {tok!r}: the action must be 'a' or 'b'")
            if cnt == "":
                n = 1
            elif cnt == "k":
                n = int(k)
            elif cnt.isdigit():
                n = int(cnt)
            else:
                raise ValueError(f"schedule token {tok!r}: the count must be an integer or k")
            out += [name] * n
    if not out:
        raise ValueError(f"the schedule {pattern!r} for k in {list(k_values)} has no revolutions")
    return out


def explore_schedule(revolutions: int, pattern: str = "a^4 b^k a^k b^10", k_values: Sequence[int] = range(1, 11)
                     ) -> list[str]:
    """The exploration schedule of thesis 7.6: passes of ``pattern`` over k, repeated and cut at
    ``revolutions`` (the default pass is 250 revolutions, so 1000 is four passes)."""
    one = parse_schedule(pattern, k_values)
    reps = -(-int(revolutions) // len(one))
    return (one * reps)[: int(revolutions)]


# ------------------------------------------------------------------------------------------------
# The closed-loop environment
# ------------------------------------------------------------------------------------------------

@dataclass
class Revolution:
    """What B arms produced during one revolution (or the pre-roll).

    dx, dy: (B, F) pixels, NaN where the frame is lost; t_ns: (B, F) capture log times (int64 ns, -1
    where lost); valid: (B, F); t_start_ns / t_end_ns: (B,) the command times bounding the revolution;
    truth: dict of (B,) arrays at the start of the revolution (theta, phi, rates, h_m) plus
    ``h_mean_m`` (mean true height over the integrator steps) and per-frame ``h_frames_m`` (B, F);
    blobs: per-frame centroid details (B, F) each.
    """

    dx: np.ndarray
    dy: np.ndarray
    t_ns: np.ndarray
    valid: np.ndarray
    t_start_ns: np.ndarray
    t_end_ns: np.ndarray
    truth: dict[str, np.ndarray]
    blobs: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def H(self) -> np.ndarray:
        """Per-frame H = |(dx, dy)| (B, F), NaN where lost."""
        return np.hypot(self.dx, self.dy)

    def mean_H(self) -> np.ndarray:
        """Mean H over the valid frames of each arm (B,); NaN if none."""
        H = self.H
        n = self.valid.sum(axis=1)
        s = np.where(self.valid, H, 0.0).sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(n > 0, s / np.maximum(n, 1), np.nan)


_BLOCK = 64  # revolutions of random draws made at once per arm


class ArmEnv:
    """B independent arms in closed loop; :meth:`step` runs one revolution with a radius per arm.

    Each arm has its own random stream (``seeds[i]``), so an arm's noise, jitter and delays do not
    depend on the other arms in the batch: running several controllers with the same seed gives them
    common random numbers.  Time starts at ``t0_ns``; :meth:`reset` returns the pre-roll (one
    revolution of frames of the ball at rest) and every :meth:`step` the frames of that revolution.
    """

    def __init__(self, seeds: Sequence[int], *, arm: ArmParams | None = None, camera: CameraParams | None = None,
                 timing: TimingParams | None = None, dt: float = 0.005, t0_ns: int = 1_000_000_000,
                 method: str = "rk4") -> None:
        self.arm = arm or ArmParams()
        self.camera = camera or CameraParams()
        self.timing = timing or TimingParams()
        self.arm.check()
        self.camera.check()
        self.timing.check(self.arm)
        if not (math.isfinite(dt) and dt > 0):
            raise IntegrationError(f"dt must be a finite number > 0, got {dt!r}", "dt")
        if method not in ("rk4", "solve_ivp"):
            raise ValueError(f"method must be 'rk4' or 'solve_ivp', got {method!r}")
        self.dt, self.method = float(dt), method
        self._R = self.camera.rotation()
        self.seeds = [int(s) for s in seeds]
        self.B = len(self.seeds)
        self.F = frames_per_revolution(self.timing.frame_hz, self.arm.omega_hz)
        self.t0_ns = int(t0_ns)
        self.reset()

    # random draws, in blocks per arm -----------------------------------------------------------
    def _draw_block(self) -> None:
        F, nb = self.F, _BLOCK
        tm = self.timing
        keys = ("jit", "delay", "dropped", "noise", "mis")
        blk: dict[str, list[np.ndarray]] = {k: [] for k in keys}
        for g in self._rngs:
            blk["jit"].append(g.uniform(-tm.jitter_ms, tm.jitter_ms, (nb, F)) * 1e-3)
            stall = g.random((nb, F)) < tm.delay_prob
            dur = g.uniform(tm.delay_ms[0], tm.delay_ms[1], (nb, F)) * 1e-3
            blk["delay"].append(np.where(stall, dur, 0.0))
            blk["dropped"].append(g.random((nb, F)) < tm.drop_prob)
            blk["noise"].append(g.standard_normal((nb, F, 4)))
            blk["mis"].append(g.uniform(-1.0, 1.0, (nb, F)))
        self._blk = {k: np.stack(v, axis=1) for k, v in blk.items()}  # (nb, B, ...)
        self._blk_pos = 0

    def _draws(self) -> dict[str, np.ndarray]:
        if self._blk_pos >= _BLOCK:
            self._draw_block()
        out = {k: v[self._blk_pos] for k, v in self._blk.items()}
        self._blk_pos += 1
        return out

    def reset(self) -> Revolution:
        """Ball and support at rest; returns the pre-roll revolution (frames of the resting ball)."""
        self._rngs = [np.random.default_rng(s) for s in self.seeds]
        self._draw_block()
        self.y = np.zeros((self.B, 4))
        self.v_support = np.zeros((self.B, 2))
        self.t_ns = np.full(self.B, self.t0_ns, dtype=np.int64)
        self.revolutions = 0
        pre = self._revolution(np.zeros(self.B))
        self.preroll = pre
        return pre

    def step(self, radius_m: np.ndarray | float) -> Revolution:
        """One revolution with the support circling at ``radius_m`` (per arm, m; 0 = rest)."""
        r = np.broadcast_to(np.asarray(radius_m, dtype=float), (self.B,)).copy()
        if np.any(~np.isfinite(r)) or np.any(r < 0):
            raise ValueError(f"radius must be finite and >= 0, got {r[~(np.isfinite(r) & (r >= 0))][:3]}")
        rev = self._revolution(r)
        self.revolutions += 1
        return rev

    def _revolution(self, r: np.ndarray) -> Revolution:
        arm, tm, F, B = self.arm, self.timing, self.F, self.B
        d = self._draws()
        w = 2.0 * math.pi * arm.omega_hz
        tick = 1.0 / tm.frame_hz
        lead = tm.capture_lead_ms * 1e-3
        rem = arm.period_s - F * tick                      # >= 0: the last tick absorbs it
        moving = np.where(r > 0, MOVE, HOLD)[:, None]
        jit, delay = d["jit"], d["delay"]
        psi_j = (w * tick) * np.arange(F)[None, :]
        t_cap = tick - lead + jit                          # (B, F) from the tick's start to the capture
        t_rest = lead - jit
        t_rest[:, -1] += rem
        psi_cap = psi_j + w * t_cap
        psi_end = psi_cap + w * t_rest
        seg4 = np.empty((B, F, 3, 5))
        seg4[:, :, :, 1] = r[:, None, None]
        seg4[:, :, :, 2] = w
        seg4[:, :, 0, 0], seg4[:, :, 0, 3], seg4[:, :, 0, 4] = t_cap, psi_j, moving
        seg4[:, :, 1, 0], seg4[:, :, 1, 3], seg4[:, :, 1, 4] = t_rest, psi_cap, moving
        seg4[:, :, 2, 0], seg4[:, :, 2, 3], seg4[:, :, 2, 4] = delay, psi_end, HOLD
        seg = seg4.reshape(B, 3 * F, 5)
        tick_len = t_cap + t_rest + delay
        t_rel = np.cumsum(tick_len, axis=1) - tick_len + t_cap   # capture times from the revolution start
        clock = tick_len.sum(axis=1)
        y_start = self.y.copy()
        if self.method == "rk4":
            res = integrate_segments(self.y, seg, dt=self.dt, arm=arm, v_support=self.v_support)
            y_end, self.v_support = res.y_end, res.v_support
            h_mean = res.h_sum.sum(axis=1) / np.maximum(res.n_steps.sum(axis=1), 1)
        else:
            y_end = np.stack([integrate_segments_ivp(self.y[b], seg[b], arm=arm, v_support=self.v_support[b])
                              for b in range(B)])
            vs = np.zeros((B, 2))
            last = seg[:, -1]
            wl = np.where(last[:, 4] > 0.5, last[:, 2], 0.0)
            pe = last[:, 3] + wl * last[:, 0]
            vs[:, 0], vs[:, 1] = -last[:, 1] * wl * np.sin(pe), last[:, 1] * wl * np.cos(pe)
            self.v_support = vs
            h_mean = np.full(B, np.nan)
        self.y = y_end[:, -1].copy()
        y_cap = y_end[:, 0::3]                             # (B, F, 4) state at each capture
        sup = np.stack([r[:, None] * (np.cos(psi_cap) - 1.0), r[:, None] * np.sin(psi_cap),
                        np.zeros_like(psi_cap)], axis=-1)
        ball = sup + bob_position(y_cap, arm.l_m)
        dx, dy, in_view, blobs = self.camera.observe(ball, sup, d["noise"], d["mis"], self._R)
        valid = in_view & ~d["dropped"]
        t_start = self.t_ns.copy()
        t_cap_ns = t_start[:, None] + np.round(t_rel * 1e9).astype(np.int64)
        self.t_ns = t_start + np.round(clock * 1e9).astype(np.int64)
        truth = {"theta_rad": y_start[:, 0], "phi_rad": y_start[:, 1], "theta_dot": y_start[:, 2],
                 "phi_dot": y_start[:, 3], "h_m": height_m(y_start, arm.l_m), "h_mean_m": h_mean,
                 "h_frames_m": height_m(y_cap, arm.l_m)}
        return Revolution(np.where(valid, dx, np.nan), np.where(valid, dy, np.nan),
                          np.where(valid, t_cap_ns, -1), valid, t_start, self.t_ns.copy(), truth, blobs)


def with_overrides(obj: Any, values: dict[str, Any]) -> Any:
    """A copy of a params dataclass with some fields replaced (lists become tuples)."""
    return replace(obj, **{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})



# ------------------------------------------------------------------------------------------------
# Controllers and closed-loop evaluation
# ------------------------------------------------------------------------------------------------
# A controller chooses the support radius (m; 0 = rest, action b) of the next revolution for n arms
# from their last K revolutions of frames: ``frames`` maps "dx" / "dy" to (n, K, F) pixel arrays,
# oldest revolution first, NaN where a frame was lost.


def _mean_H(frames: dict[str, np.ndarray]) -> np.ndarray:
    """Mean H = |(dx, dy)| over the valid frames of the last revolution, (n,); NaN if none."""
    H = np.hypot(frames["dx"][:, -1], frames["dy"][:, -1])
    ok = ~np.isnan(H)
    with np.errstate(invalid="ignore"):
        return np.where(ok.any(axis=1), np.where(ok, H, 0.0).sum(axis=1) / np.maximum(ok.sum(axis=1), 1), np.nan)


@dataclass
class Controller:
    """Base: ``name``, ``kind`` (learned / open_loop / threshold / reference), the planned-for alpha
    and the parameter (r in mm, Theta in px) for the tables; ``history`` revolutions it looks at."""

    name: str
    kind: str
    alpha: float | None = None
    param: float | None = None
    history: int = 1

    def radii(self, frames: dict[str, np.ndarray], revolution: int) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError


@dataclass
class OpenLoop(Controller):
    """Circle at ``radius_m`` every revolution, ignoring the camera (cost r in mm)."""

    radius_m: float = 0.0

    def radii(self, frames: dict[str, np.ndarray], revolution: int) -> np.ndarray:
        return np.full(frames["dx"].shape[0], self.radius_m)


@dataclass
class Threshold(Controller):
    """b (rest) if the last revolution's mean H > theta_px, else a (circle of radius_m)."""

    theta_px: float = 0.0
    radius_m: float = 0.05

    def radii(self, frames: dict[str, np.ndarray], revolution: int) -> np.ndarray:
        H = _mean_H(frames)
        return np.where(H > self.theta_px, 0.0, self.radius_m)


@dataclass
class RandomActions(Controller):
    """a with probability p_a, else b, independently per revolution (seeded per arm slot)."""

    p_a: float = 0.5
    radius_m: float = 0.05
    seed: int = 0

    def radii(self, frames: dict[str, np.ndarray], revolution: int) -> np.ndarray:
        n = frames["dx"].shape[0]
        u = np.random.default_rng([self.seed, revolution]).random(n)
        return np.where(u < self.p_a, self.radius_m, 0.0)


@dataclass
class ScheduleActions(Controller):
    """A fixed action sequence (e.g. the exploration schedule), repeated: open loop."""

    labels: tuple[str, ...] = ("a",)
    radius_m: float = 0.05

    def radii(self, frames: dict[str, np.ndarray], revolution: int) -> np.ndarray:
        a = self.labels[revolution % len(self.labels)]
        return np.full(frames["dx"].shape[0], self.radius_m if a == "a" else 0.0)


@dataclass
class IntervalPolicy(Controller):
    """ARMPOLICY: the action of the interval [lo, hi) of H holding the last revolution's mean H;
    intervals = [(lo, hi, radius_m), ...] covering the real line."""

    intervals: tuple[tuple[float, float, float], ...] = ()

    def radii(self, frames: dict[str, np.ndarray], revolution: int) -> np.ndarray:
        H = np.nan_to_num(_mean_H(frames), nan=0.0)
        edges = np.array([hi for _, hi, _ in self.intervals[:-1]])
        act = np.array([r for _, _, r in self.intervals])
        return act[np.searchsorted(edges, H, side="right")]


@dataclass
class ClusterPolicy(Controller):
    """The learned controller: features of the live frames (the features stage's recipe), the nearest
    codebook centre (no refitting), and that state's action radius."""

    spec: Any = None          # statemerge.algorithms.features.FeatureSpec
    codebook: Any = None      # statemerge.algorithms.quantize.Codebook
    radius_of_state: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        self.history = self.spec.steps_needed()
        cols = self.spec.columns()
        missing = [c for c in self.codebook.columns if c not in cols]
        if missing:
            raise ValueError(f"the codebook's column {missing[0]!r} is not a feature of the recipe ({cols})")
        self._take = np.array([cols.index(c) for c in self.codebook.columns])
        if len(self.radius_of_state) < self.codebook.n_symbols:
            raise ValueError("radius_of_state needs an action for every codebook symbol")
        bad = [c for c in self.spec.components if c not in ("dx", "dy")]
        if bad:
            raise ValueError(f"the arm's camera gives components dx, dy; the recipe asks for {bad[0]!r}")

    def states(self, frames: dict[str, np.ndarray]) -> np.ndarray:
        X = np.stack([frames[c] for c in self.spec.components], axis=-1)   # (n, K, F, C)
        feats = self.spec.transform_last(X)
        return self.codebook.transform(feats[:, self._take])

    def radii(self, frames: dict[str, np.ndarray], revolution: int) -> np.ndarray:
        return np.asarray(self.radius_of_state, dtype=float)[self.states(frames)]


@dataclass
class ClosedLoopResult:
    """Per controller (rows) and seed (columns): mean H, mean cost (radius in mm), fraction of
    circling revolutions, sd of the per-revolution mean H; ``H`` (C, S, revolutions) the
    per-revolution mean H and ``radius_mm`` (C, S, revolutions) the commands."""

    controllers: list[Controller]
    seeds: list[int]
    H_mean: np.ndarray
    C_mean: np.ndarray
    a_frac: np.ndarray
    H_sd: np.ndarray
    H: np.ndarray
    radius_mm: np.ndarray


def run_closed_loop(controllers: Sequence[Controller], seeds: Sequence[int], revolutions: int, *,
                    arm: ArmParams | None = None, camera: CameraParams | None = None,
                    timing: TimingParams | None = None, dt: float = 0.005) -> ClosedLoopResult:
    """Run every controller with every seed for ``revolutions`` revolutions from rest, as one batch.

    Arm (c, s) uses seed ``seeds[s]`` whatever the controller, so controllers see common random
    numbers (the same noise, jitter and delays).  The cost of a revolution is its radius in mm
    (C(a) = 50, C(b) = 0 for the thesis's actions); H of a revolution is the mean over its valid frames.
    """
    ctrls, sds = list(controllers), [int(s) for s in seeds]
    C, S = len(ctrls), len(sds)
    env = ArmEnv([s for _ in ctrls for s in sds], arm=arm, camera=camera, timing=timing, dt=dt)
    K = max(c.history for c in ctrls)
    pre = env.preroll
    hist = {k: np.repeat(getattr(pre, k)[:, None, :], K, axis=1) for k in ("dx", "dy")}   # (B, K, F)
    H = np.zeros((C, S, revolutions))
    R = np.zeros((C, S, revolutions))
    # learned controllers sharing one recipe and codebook classify all their arms in one call
    shared: dict[tuple[int, int], list[int]] = {}
    for i, c in enumerate(ctrls):
        if isinstance(c, ClusterPolicy):
            shared.setdefault((id(c.spec), id(c.codebook)), []).append(i)
    alone = [i for i in range(C) if not any(i in g for g in shared.values())]
    for t in range(revolutions):
        radius = np.empty(C * S)
        for idx in shared.values():
            c0 = ctrls[idx[0]]
            assert isinstance(c0, ClusterPolicy)
            rows = np.concatenate([np.arange(i * S, (i + 1) * S) for i in idx])
            st = c0.states({k: v[rows, K - c0.history:] for k, v in hist.items()})
            for j, i in enumerate(idx):
                ci = ctrls[i]
                assert isinstance(ci, ClusterPolicy)
                radius[i * S:(i + 1) * S] = np.asarray(ci.radius_of_state, dtype=np.float64)[st[j * S:(j + 1) * S]]
        for i in alone:
            c = ctrls[i]
            sl = slice(i * S, (i + 1) * S)
            radius[sl] = c.radii({k: v[sl, K - c.history:] for k, v in hist.items()}, t)
        rev = env.step(radius)
        for k in ("dx", "dy"):
            hist[k] = np.concatenate([hist[k][:, 1:], getattr(rev, k)[:, None, :]], axis=1)
        H[:, :, t] = rev.mean_H().reshape(C, S)
        R[:, :, t] = (1e3 * radius).reshape(C, S)
    # a revolution whose frames were all lost has no H: it is left out of that arm's mean (never seen so far)
    with np.errstate(invalid="ignore"):
        return ClosedLoopResult(ctrls, sds, np.nanmean(H, axis=2), R.mean(axis=2), (R > 0).mean(axis=2),
                                np.nanstd(H, axis=2), H, R)


# ------------------------------------------------------------------------------------------------
# Stage parameters of the simulator (shared by every stage that runs the arm)
# ------------------------------------------------------------------------------------------------

def _check_camera(v: dict) -> None:
    import dataclasses

    known = {f.name for f in dataclasses.fields(CameraParams)}
    bad = sorted(set(v) - known)
    if bad:
        raise ValueError(f"unknown camera setting {bad[0]!r} (known: {sorted(known)})")
    try:
        with_overrides(CameraParams(), v).check()
    except (TypeError, ValueError) as e:
        raise ValueError(str(e)) from None


def sim_params() -> list[Any]:
    """The simulator's stage params (one declaration for every stage that runs the arm); the
    experiment shares one table of values, ``"*" = "@worlds.arm.NAME"``."""
    from statemerge.pipeline import Param

    return [
        Param("radius_mm", float, default=50.0, ge=0.0, doc="support circle radius r of action a, mm"),
        Param("omega_hz", float, default=1.25, gt=0.0, doc="circling frequency (1 revolution = 1/omega_hz s)"),
        Param("l_mm", float, default=215.0, gt=0.0, doc="link length l, mm"),
        Param("delta", float, default=1.6, ge=0.0, doc="damping coefficient delta, 1/s"),
        Param("g", float, default=9.81, gt=0.0, doc="gravity, m/s^2"),
        Param("dt", float, default=0.005, gt=0.0, doc="RK4 step, s (5 ms: mean-height error < 0.03 mm)"),
        Param("frame_hz", float, default=25.0, gt=0.0, doc="camera and control rate, Hz"),
        Param("jitter_ms", float, default=1.0, ge=0.0, doc="frame capture jitter, +- ms"),
        Param("delay_prob", float, default=0.002, ge=0.0, le=1.0, doc="chance per control tick of a stall"),
        Param("drop_prob", float, default=0.001, ge=0.0, le=1.0, doc="chance that a frame is lost"),
        Param("camera", dict, default={}, check=_check_camera,
              doc="overrides of the camera model (datasets.pendulum.CameraParams fields)"),
    ]


SIM_PARAM_NAMES = ("radius_mm", "omega_hz", "l_mm", "delta", "g", "dt", "frame_hz", "jitter_ms", "delay_prob",
                   "drop_prob", "camera")


@dataclass(frozen=True)
class SimSettings:
    arm: ArmParams
    camera: CameraParams
    timing: TimingParams
    dt: float


def sim_settings(stage: str, params: dict[str, Any]) -> SimSettings:
    """The simulator's settings from the stage params of :func:`sim_params`; a bad combination raises
    ParamError (one line naming the stage and parameter)."""
    from statemerge.pipeline import ParamError

    p = params
    arm = ArmParams(l_m=p["l_mm"] / 1e3, g=p["g"], delta=p["delta"], omega_hz=p["omega_hz"],
                    radius_a_m=p["radius_mm"] / 1e3)
    timing = TimingParams(frame_hz=p["frame_hz"], jitter_ms=p["jitter_ms"], delay_prob=p["delay_prob"],
                          drop_prob=p["drop_prob"])
    try:
        timing.check(arm)
    except ValueError as e:
        name = "frame_hz" if "frame" in str(e) and "leaves" in str(e) else "jitter_ms"
        raise ParamError(f"stage '{stage}': parameter '{name}': {e}") from None
    tick = 1.0 / timing.frame_hz
    if p["dt"] > tick:
        raise ParamError(f"stage '{stage}': parameter 'dt' = {p['dt']:g} s exceeds the frame interval {tick:g} s "
                         "(every frame is an integration boundary, so no step could be that long)")
    return SimSettings(arm, with_overrides(CameraParams(), p["camera"]), timing, float(p["dt"]))


def integration_param_error(stage: str, e: IntegrationError, dt: float) -> Exception:
    """The one-line ParamError of a diverged integration."""
    from statemerge.pipeline import ParamError

    return ParamError(f"stage '{stage}': parameter '{e.param}' = {dt:g}: {e}")


def closed_loop_rows(res: ClosedLoopResult) -> dict[str, list[Any]]:
    """ARM_EVAL columns (schemas/arm.py) of a closed-loop result, one row per (controller, seed)."""
    rows: dict[str, list[Any]] = {k: [] for k in ("controller", "kind", "alpha", "param", "seed", "revolutions",
                                                  "H_mean", "C_mean", "a_frac", "H_sd", "group")}
    for i, c in enumerate(res.controllers):
        for j, s in enumerate(res.seeds):
            rows["controller"].append(c.name)
            rows["kind"].append(c.kind)
            rows["alpha"].append(c.alpha)
            rows["param"].append(c.param)
            rows["seed"].append(s)
            rows["revolutions"].append(int(res.H.shape[2]))
            rows["H_mean"].append(float(res.H_mean[i, j]))
            rows["C_mean"].append(float(res.C_mean[i, j]))
            rows["a_frac"].append(float(res.a_frac[i, j]))
            rows["H_sd"].append(float(res.H_sd[i, j]))
            rows["group"].append(None)
    return rows


def closed_loop_path(res: ClosedLoopResult, revolutions: int) -> dict[str, list[Any]]:
    """ARM_PATH columns: the first ``revolutions`` revolutions of the first seed of every controller."""
    rows: dict[str, list[Any]] = {k: [] for k in ("controller", "seed", "revolution", "H", "radius_mm")}
    n = min(revolutions, res.H.shape[2])
    for i, c in enumerate(res.controllers):
        for t in range(n):
            rows["controller"].append(c.name)
            rows["seed"].append(res.seeds[0])
            rows["revolution"].append(t)
            h = float(res.H[i, 0, t])
            rows["H"].append(None if math.isnan(h) else h)
            rows["radius_mm"].append(float(res.radius_mm[i, 0, t]))
    return rows
