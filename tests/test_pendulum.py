"""The arm's dynamics (datasets/pendulum.py) against independent formulations.

* energy is conserved with delta = 0 and the support at rest (the printed gravity term is not);
* the (theta, phi) equations agree with Cartesian dynamics of the bob under the rod constraint
  while the support circles (the printed phi'' without 1/l does not);
* the small-oscillation period is 1/omega0; RK4 agrees with solve_ivp at 4th order;
* the generalised support acceleration reproduces the appendix's circling form;
* the support-velocity jump keeps the bob's absolute velocity; the SIMD grid kernel equals numpy.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from statemerge.datasets import pendulum as P

L, G = 0.215, 9.81


def _jac(y: np.ndarray) -> np.ndarray:
    """d(bob relative position)/d(theta, phi), shape (3, 2)."""
    th, ph = y[0], y[1]
    return L * np.array([[math.cos(th) * math.cos(ph), -math.sin(th) * math.sin(ph)],
                         [0.0, math.cos(ph)],
                         [math.sin(th) * math.cos(ph), math.cos(th) * math.sin(ph)]])


def _printed_rhs(t: float, y: np.ndarray, r: float, w: float, delta: float = 0.0,
                 fix_gravity: bool = False, fix_l: bool = False) -> np.ndarray:
    """The canonical equations as printed in 7.2 / Appendix A (for showing the tests catch them)."""
    th, ph, thd, phd = y
    grav = (G / L) * math.sin(th) / math.cos(ph) if fix_gravity else \
        G * math.sin(th) * math.cos(th) / (L * math.cos(ph) ** 2)
    thdd = 2 * thd * phd * math.tan(ph) + r * w * w * math.cos(w * t) * math.cos(th) / (L * math.cos(ph)) \
        - grav - delta * thd
    force = r * w * w * (math.cos(w * t) * math.sin(th) * math.sin(ph) - math.sin(w * t) * math.cos(ph))
    phdd = -thd ** 2 * math.cos(ph) * math.sin(ph) - (force / L if fix_l else force) \
        - (G / L) * math.cos(th) * math.sin(ph) - delta * phd
    return np.array([thd, phd, thdd, phdd])


Y0 = np.array([0.7, -0.4, 1.5, 2.0])


def test_energy_is_conserved_without_damping_and_the_printed_gravity_term_is_not() -> None:
    arm = P.ArmParams(delta=0.0)
    seg = np.array([[0.05, 0.0, 0.0, 0.0, P.HOLD]] * 60)  # 3 s at rest, sampled every 50 ms
    y = P.integrate_segments(Y0, seg, dt=0.002, arm=arm).y_end[0]
    e = P.energy(np.vstack([Y0, y]), L, G)
    assert np.ptp(e) / abs(e[0]) < 1e-7
    sol = solve_ivp(_printed_rhs, (0, 3.0), Y0, args=(0.0, 0.0), rtol=1e-10, atol=1e-12, dense_output=True)
    e_printed = P.energy(sol.sol(np.linspace(0, 3, 61)).T, L, G)
    assert np.ptp(e_printed) / abs(e_printed[0]) > 1e-2


def _cartesian(T: float, r: float, w: float, q0: np.ndarray, v0: np.ndarray, ts: np.ndarray) -> np.ndarray:
    """Bob relative to the support under the rod constraint: q'' = -p'' + g - lam q (delta = 0)."""
    grav = np.array([0.0, 0.0, -G])

    def f(t: float, s: np.ndarray) -> np.ndarray:
        q, v = s[:3], s[3:]
        pdd = -r * w * w * np.array([math.cos(w * t), math.sin(w * t), 0.0])
        force = grav - pdd
        lam = (q @ force + v @ v) / (q @ q)
        return np.concatenate([v, force - lam * q])

    sol = solve_ivp(f, (0, T), np.concatenate([q0, v0]), method="DOP853", rtol=1e-12, atol=1e-13, t_eval=ts)
    return sol.y[:3].T


def test_equations_agree_with_cartesian_dynamics_while_the_support_circles() -> None:
    r, w = 0.05, 2 * math.pi * 1.25
    arm = P.ArmParams(delta=0.0)
    n, T = 40, 2.0
    seg = np.array([[T / n, r, w, w * T / n * k, P.MOVE] for k in range(n)])
    # start moving with the support (no velocity jump): relative rest
    y = P.integrate_segments(Y0 * [1, 1, 0, 0], seg, dt=0.001, arm=arm, v_support=[[0.0, r * w]]).y_end[0]
    ts = T / n * np.arange(1, n + 1)
    q = _cartesian(T, r, w, P.bob_position(Y0 * [1, 1, 0, 0], L), np.zeros(3), ts)
    assert np.abs(P.bob_position(y, L) - q).max() < 1e-5  # metres
    # the printed phi'' (no 1/l on the forcing term) is far off; adding the 1/l (and the gravity fix) matches
    for fix_l, ok in ((False, False), (True, True)):
        sol = solve_ivp(_printed_rhs, (0, T), Y0 * [1, 1, 0, 0], args=(r, w, 0.0, True, fix_l), rtol=1e-11,
                        atol=1e-12, t_eval=ts)
        err = np.abs(P.bob_position(sol.y.T, L) - q).max()
        assert (err < 1e-5) == ok, (fix_l, err)


def test_small_oscillation_period_is_one_over_omega0() -> None:
    arm = P.ArmParams(delta=0.0)
    dt_s = 0.001
    seg = np.array([[dt_s, 0.0, 0.0, 0.0, P.HOLD]] * 5000)
    for y0 in ([0.01, 0.0, 0.0, 0.0], [0.0, 0.01, 0.0, 0.0]):
        y = P.integrate_segments(np.array(y0), seg, dt=dt_s, arm=arm).y_end[0]
        x = y[:, 0] if y0[0] else y[:, 1]
        i = np.flatnonzero((x[:-1] > 0) & (x[1:] <= 0))
        t = dt_s * (i + 1 + x[i] / (x[i] - x[i + 1]))  # linear interpolation of the downward zero crossings
        period = np.mean(np.diff(t))
        assert abs(period * P.OMEGA0_HZ - 1.0) < 1e-4
    assert abs(P.OMEGA0_HZ - 1.075067) < 1e-6


def test_rk4_agrees_with_solve_ivp_at_fourth_order() -> None:
    seg = P.circle_segments([0.05, 0.05, 0.05, 0.0, 0.05, 0.0], split=8)  # starts, stops: velocity jumps
    ref = P.integrate_segments_ivp(np.zeros(4), seg, method="DOP853", rtol=1e-12, atol=1e-13)
    e1 = np.abs(P.integrate_segments(np.zeros(4), seg, dt=0.005).y_end[0] - ref).max()
    e2 = np.abs(P.integrate_segments(np.zeros(4), seg, dt=0.0025).y_end[0] - ref).max()
    assert e1 < 2e-5
    assert 10 < e1 / e2 < 24  # 2^4 = 16


def test_generalised_acceleration_reproduces_the_appendix_equations() -> None:
    rng = np.random.default_rng(0)
    r, w = 0.05, 2 * math.pi * 1.25
    for _ in range(50):
        y = rng.uniform([-1, -1, -5, -5], [1, 1, 5, 5])
        t = rng.uniform(0, 3)
        acc = lambda s: (-r * w * w * math.cos(w * s), -r * w * w * math.sin(w * s))  # noqa: E731
        assert np.allclose(P.rhs(t, y, acc, L, G, 1.6), P.appendix_rhs(t, y, r, w, L, G, 1.6), rtol=1e-12, atol=1e-12)
    # and the kernel's circle segment is that same motion: one revolution against solve_ivp of the appendix form
    seg = P.circle_segments([r])
    y_k = P.integrate_segments(np.zeros(4), seg, dt=0.001, v_support=[[0.0, r * w]]).y_end[0, -1]
    # the segment's circle is the appendix's shifted by (-r, 0): same acceleration
    sol = solve_ivp(P.appendix_rhs, (0, 0.8), np.zeros(4), args=(r, w, L, G, 1.6), rtol=1e-12, atol=1e-13)
    assert np.abs(y_k - sol.y[:, -1]).max() < 1e-7


def test_support_velocity_jump_keeps_the_bobs_absolute_velocity() -> None:
    y = np.array([0.4, -0.3, 1.0, -2.0])
    dv = np.array([0.1, -0.3])
    y2 = P.kick(y, dv[0], dv[1], L)
    rel_before = _jac(y) @ y[2:]
    rel_after = _jac(y2) @ y2[2:]
    change = rel_after - rel_before + np.array([dv[0], dv[1], 0.0])
    u = P.bob_position(y, L) / L
    # only the radial component (taken by the rod's impulsive tension) of the absolute velocity changes
    assert np.allclose(change - (change @ u) * u, 0.0, atol=1e-12)


def test_simd_grid_kernel_equals_plain_numpy_rk4() -> None:
    r = np.array([[0.0, 0.03, 0.12], [0.05, 0.08, 0.1]])
    f = np.array([[0.6, 1.0, 1.4], [1.25, 0.9, 1.1]])
    a = P.circle_grid_heights(r, f, n_circles=3, dt=0.005)
    b = P.circle_grid_heights_numpy(r, f, n_circles=3, dt=0.005)
    assert a.shape == r.shape
    assert np.abs(a - b).max() < 1e-9
    assert a[0, 0] == 0.0 and np.all(a.ravel()[1:] > 0)


def test_a_diverging_step_raises() -> None:
    with pytest.raises(P.IntegrationError, match="diverged"):
        P.integrate_segments(np.zeros(4), P.circle_segments([0.05] * 3), dt=0.8)
    with pytest.raises(P.IntegrationError, match="diverged"):
        P.circle_grid_heights(np.array([0.05]), np.array([1.25]), n_circles=3, dt=0.8)
