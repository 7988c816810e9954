"""Report stage: the simulated arm's dynamics, thesis 7.2 (Figs. 7.3-7.6), from the equations alone.

* Fig. 7.3: five circles of the support (r = 50 mm, 1.25 Hz) then 1.6 s of rest, seen from above
  (solid: circling, dotted: rest) and the height l + z over time;
* Fig. 7.4: the long-run attractor: 40 s more of circling after the first five circles;
* Fig. 7.5: r = 120 mm for 8 s: the ball overshoots the level it settles into;
* Fig. 7.6: the mean steady-orbit height (l + z, mm) over the circle after ``settle`` circles from
  rest, against r and omega / omega0 (omega0 = sqrt(g / l) / 2 pi), as a heatmap; the whole grid
  is one SIMD batch (datasets.pendulum.circle_grid_heights).

Every run starts with the ball at rest; the support starts circling with a velocity jump (the
ball keeps its absolute velocity).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pyarrow as pa

from statemerge.datasets.pendulum import (
    ArmParams,
    IntegrationError,
    bob_position,
    circle_grid_heights,
    circle_segments,
    integrate_segments,
    integration_param_error,
)
from statemerge.pipeline import Figure, Param, ParamError, Table, Text, stage
from statemerge.schemas.arm import ARM_GRID

_SPLIT = 80  # samples per revolution in the trajectory figures


def _grid_axis(v: list, name: str) -> np.ndarray:
    if len(v) != 3 or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in v) or v[2] <= 0 \
            or v[1] < v[0]:
        raise ParamError(f"stage 'arm_dynamics': parameter '{name}' must be [start, stop, step] with step > 0 and "
                         f"stop >= start, got {v!r}")
    n = int(math.floor((v[1] - v[0]) / v[2] + 1e-9)) + 1
    return v[0] + v[2] * np.arange(n)


def _trajectory(schedule_m: list[float], arm: ArmParams, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Times (s), bob position in the fixed frame (n, 3) and moving flag of a revolution schedule."""
    seg = circle_segments(schedule_m, arm, split=_SPLIT)
    res = integrate_segments(np.zeros(4), seg, dt=dt, arm=arm)
    y = res.y_end[0]
    w = 2 * math.pi * arm.omega_hz
    psi = seg[:, 3] + np.where(seg[:, 4] > 0.5, w * seg[:, 0], 0.0)
    r = seg[:, 1]
    sup = np.stack([r * (np.cos(psi) - 1), r * np.sin(psi), np.zeros_like(r)], axis=1)
    t = np.cumsum(seg[:, 0])
    pos = sup + bob_position(y, arm.l_m)
    return np.r_[0.0, t], np.vstack([[0.0, 0.0, -arm.l_m], pos]), np.r_[seg[0, 4] > 0.5, seg[:, 4] > 0.5]


@stage(
    name="arm_dynamics",
    kind="report",
    params=[
        Param("l_mm", float, default=215.0, gt=0.0, doc="link length l, mm"),
        Param("delta", float, default=1.6, ge=0.0, doc="damping, 1/s"),
        Param("g", float, default=9.81, gt=0.0, doc="gravity, m/s^2"),
        Param("omega_hz", float, default=1.25, gt=0.0, doc="circling frequency of Figs. 7.3-7.5"),
        Param("dt", float, default=0.005, gt=0.0, doc="RK4 step, s"),
        Param("grid_r_mm", list, default=[0.0, 120.0, 2.0], doc="Fig. 7.6 radii [start, stop, step], mm"),
        Param("grid_ratio", list, default=[0.5, 1.5, 0.02], doc="Fig. 7.6 omega/omega0 [start, stop, step]"),
        Param("settle", int, default=8, ge=0, doc="circles before the averaged one (thesis: 8)"),
        Param("attractor_s", float, default=40.0, gt=0.0, doc="Fig. 7.4: seconds of circling after the first five"),
    ],
    outputs={"grid": Table(ARM_GRID), "fig_7_6": Figure(), "fig_7_3": Figure(), "fig_7_4": Figure(),
             "fig_7_5": Figure(), "notes": Text(suffix=".md")},
    example=lambda: ({}, {"grid_r_mm": [0.0, 100.0, 50.0], "grid_ratio": [0.8, 1.2, 0.4], "settle": 1,
                                    "attractor_s": 1.0}),
)
def arm_dynamics(*, l_mm: float, delta: float, g: float, omega_hz: float, dt: float, grid_r_mm: list,
                 grid_ratio: list, settle: int, attractor_s: float) -> dict:
    """Figs. 7.3-7.6 of the simulated arm (trajectories, attractor, overshoot, height over r x omega)."""
    from matplotlib.figure import Figure as MplFigure

    arm = ArmParams(l_m=l_mm / 1e3, g=g, delta=delta, omega_hz=omega_hz)
    r_ax = _grid_axis(grid_r_mm, "grid_r_mm")
    q_ax = _grid_axis(grid_ratio, "grid_ratio")
    if r_ax.min() < 0 or q_ax.min() <= 0:
        raise ParamError("stage 'arm_dynamics': grid radii must be >= 0 and frequency ratios > 0")
    omega0 = math.sqrt(g / arm.l_m) / (2 * math.pi)
    R, Q = np.meshgrid(r_ax, q_ax, indexing="ij")
    try:
        h = circle_grid_heights(R / 1e3, Q * omega0, n_circles=settle + 1, n_avg=1, dt=dt, arm=arm) * 1e3
        t3, p3, m3 = _trajectory([0.05] * 5 + [0.0] * 2, arm, dt)
        t4, p4, _ = _trajectory([0.05] * (5 + max(1, int(round(attractor_s * omega_hz)))), arm, dt)
        t5, p5, _ = _trajectory([0.12] * int(round(8 * omega_hz)), arm, dt)
    except IntegrationError as e:
        raise integration_param_error("arm_dynamics", e, dt) from None
    grid = pa.table({"r_mm": R.ravel(), "omega_hz": (Q * omega0).ravel(), "omega_ratio": Q.ravel(),
                     "h_mm": h.ravel()}, schema=ARM_GRID.arrow)

    f6 = MplFigure(figsize=(6.4, 4.8))
    ax = f6.add_subplot(1, 1, 1)
    im = ax.pcolormesh(q_ax, r_ax, h, shading="nearest", cmap="viridis")
    f6.colorbar(im, ax=ax, label=f"mean height l + z after {settle} circles (mm)")
    ax.axvline(1.25 / omega0, color="w", ls="--", lw=0.8)
    ax.set_xlabel(rf"$\omega / \omega_0$  ($\omega_0$ = {omega0:.6f} Hz)")
    ax.set_ylabel("support circle radius r (mm)")
    ax.set_title("Fig. 7.6 (simulated): steady-orbit height")

    def top_and_height(fig: Any, t: np.ndarray, p: np.ndarray, moving: np.ndarray | None, title: str) -> None:
        a1 = fig.add_subplot(1, 2, 1)
        a2 = fig.add_subplot(1, 2, 2)
        if moving is None:
            a1.plot(1e3 * p[:, 0], 1e3 * p[:, 1], lw=0.6)
        else:
            last = int(np.flatnonzero(moving).max()) + 1 if moving.any() else 0
            a1.plot(1e3 * p[:last + 1, 0], 1e3 * p[:last + 1, 1], "-", lw=0.8, label="circling")
            a1.plot(1e3 * p[last:, 0], 1e3 * p[last:, 1], ":", lw=1.0, label="rest")
            a1.legend(fontsize=7)
        a1.set_aspect("equal")
        a1.set_xlabel("x (mm)")
        a1.set_ylabel("y (mm)")
        a1.set_title(title + ": seen from above", fontsize=9)
        a2.plot(t, 1e3 * (arm.l_m + p[:, 2]), lw=0.8)
        a2.set_xlabel("t (s)")
        a2.set_ylabel("height l + z (mm)")
        a2.set_title(title + ": height", fontsize=9)
        fig.tight_layout()

    f3 = MplFigure(figsize=(9, 4))
    top_and_height(f3, t3, p3, m3, "Fig. 7.3, r = 50 mm, 5 circles + 1.6 s rest")
    f4 = MplFigure(figsize=(9, 4))
    k5 = int(np.searchsorted(t4, 5 / omega_hz))
    top_and_height(f4, t4[k5:], p4[k5:], None, f"Fig. 7.4, {attractor_s:g} s after 5 circles")
    f5 = MplFigure(figsize=(9, 4))
    top_and_height(f5, t5, p5, None, "Fig. 7.5, r = 120 mm")

    i_best = np.unravel_index(int(np.argmax(h)), h.shape)
    q_near = int(np.argmin(np.abs(q_ax - 1.25 / omega0)))
    h5 = 1e3 * (arm.l_m + p5[:, 2])
    k_settle = int(np.searchsorted(t5, max(t5[-1] - 2 / omega_hz, 0)))
    notes = "\n".join([
        "# Arm dynamics (thesis 7.2), simulated", "",
        f"omega0 = {omega0:.6f} Hz; RK4 dt = {dt:g} s; Fig. 7.6 grid {len(r_ax)} x {len(q_ax)} "
        f"(r {r_ax[0]:g}..{r_ax[-1]:g} mm, omega/omega0 {q_ax[0]:g}..{q_ax[-1]:g}), mean height over circle "
        f"{settle + 1} from rest.", "",
        f"* highest orbit: {h[i_best]:.1f} mm at r = {r_ax[i_best[0]]:g} mm, omega/omega0 = {q_ax[i_best[1]]:.3g}",
        f"* at omega/omega0 = {q_ax[q_near]:.3g} (closest to 1.25 Hz): "
        + ", ".join(f"r={r_ax[i]:g}: {h[i, q_near]:.0f} mm" for i in range(0, len(r_ax), max(1, len(r_ax) // 7))),
        f"* Fig. 7.3: height after 5 circles {1e3 * (arm.l_m + p3[int(np.searchsorted(t3, 4.0)), 2]):.1f} mm, "
        f"after the 1.6 s rest {1e3 * (arm.l_m + p3[-1, 2]):.1f} mm",
        f"* Fig. 7.5 (r = 120 mm): peak height {h5.max():.1f} mm at t = {t5[int(np.argmax(h5))]:.2f} s; "
        f"mean over the last two circles {h5[k_settle:].mean():.1f} mm",
        f"* max height over the whole grid run stays below l: {np.nanmax(h):.1f} < {l_mm:g} mm", "",
    ])
    return {"grid": grid, "fig_7_6": f6, "fig_7_3": f3, "fig_7_4": f4, "fig_7_5": f5, "notes": notes}


