"""Source stage: an exploration run of the under-actuated arm (thesis 7.6), logged as a robot-style MCAP.

The arm (datasets/pendulum.py) starts with the ball at rest; the camera first records one
revolution of the resting ball (the pre-roll), then the schedule's revolutions run back to back.

Topics (log times in ns; shared writer conventions, datasets/mcap_writer.py):

* ``/camera/blobs`` (JSON ``statemerge/BlobPair``), one message per frame at its capture time
  (25 Hz with jitter, rare stalls and lost frames, all visible in the log times): ``dx``, ``dy`` the
  pixel difference ball centroid - patch centroid, and both blobs (``u``, ``v`` in px, ``pixels``);
* ``/action`` (JSON ``{"label": "a" | "b" | null}``) at the start of every revolution; a final
  ``null`` after the last one, so that its frames are the last step's percept;
* ``/arm/command`` (JSON ``{"radius_mm", "omega_hz"}``), the support circle of that revolution.

With the mapping :data:`ARM_MAPPING` (``[sources.arm]`` in experiments/arm.toml) the ingest gives
one trace row per control step: row k holds the frames logged since the previous command (row 0:
the resting ball) as ``dx_00..dx_19``, ``dy_00..dy_19`` and the action of revolution k.
Ground truth (theta, phi and their rates at the step's time, the true height l + z: at that time,
averaged over the integrator steps of the previous revolution and over its frames) goes to the
``truth`` table only.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import polars as pl

from statemerge.datasets.mcap_writer import ACTION_SCHEMA, ACTION_TOPIC, McapLogWriter
from statemerge.datasets.pendulum import (
    ArmEnv,
    ArmParams,
    CameraParams,
    IntegrationError,
    Revolution,
    TimingParams,
    explore_schedule,
    integration_param_error,
    sim_params,
    sim_settings,
)
from statemerge.pipeline import Mcap, Param, ParamError, Table, stage
from statemerge.schemas.trace import TRUTH

CAMERA_TOPIC = "/camera/blobs"
COMMAND_TOPIC = "/arm/command"
_NUM = {"type": "number"}
_BLOB = {"type": "object", "properties": {"u": _NUM, "v": _NUM, "pixels": _NUM}, "required": ["u", "v", "pixels"]}
BLOB_SCHEMA = ("statemerge/BlobPair", {
    "$schema": "https://json-schema.org/draft/2020-12/schema", "title": "statemerge/BlobPair", "type": "object",
    "properties": {"dx": _NUM, "dy": _NUM, "ball": _BLOB, "patch": _BLOB}, "required": ["dx", "dy"]})
COMMAND_SCHEMA = ("statemerge/ArmCommand", {
    "$schema": "https://json-schema.org/draft/2020-12/schema", "title": "statemerge/ArmCommand", "type": "object",
    "properties": {"radius_mm": _NUM, "omega_hz": _NUM}, "required": ["radius_mm", "omega_hz"]})

#: The ingest mapping of these logs (the same table is ``[sources.arm]`` in experiments/arm.toml).
ARM_MAPPING: dict[str, Any] = {
    "action": {"topic": ACTION_TOPIC, "field": "label", "labels": ["a", "b"]},
    "frames": {"camera": {"topic": CAMERA_TOPIC, "fields": {"dx": "dx", "dy": "dy"}, "per_step": 20}},
}

def arm_log(revs: list[Revolution], radii: list[float], labels: list[str], omega_hz: float, meta: dict[str, str]
            ) -> bytes:
    """MCAP bytes of one arm run: ``revs[0]`` is the pre-roll, ``revs[i + 1]`` revolution i (B = 1)."""
    w = McapLogWriter()
    w.metadata("statemerge", meta)
    w.json_channel(CAMERA_TOPIC, BLOB_SCHEMA)
    w.json_channel(ACTION_TOPIC, ACTION_SCHEMA)
    w.json_channel(COMMAND_TOPIC, COMMAND_SCHEMA)
    for i, rev in enumerate(revs):
        if i > 0:  # the command of revolution i - 1, logged at its start
            t = int(rev.t_start_ns[0])
            w.write(ACTION_TOPIC, t, {"label": labels[i - 1]})
            w.write(COMMAND_TOPIC, t, {"radius_mm": 1e3 * radii[i - 1], "omega_hz": omega_hz})
        b = rev.blobs
        for j in np.flatnonzero(rev.valid[0]):
            w.write(CAMERA_TOPIC, int(rev.t_ns[0, j]), {
                "dx": float(rev.dx[0, j]), "dy": float(rev.dy[0, j]),
                "ball": {"u": float(b["ball_u"][0, j]), "v": float(b["ball_v"][0, j]),
                         "pixels": float(b["ball_px"][0, j])},
                "patch": {"u": float(b["patch_u"][0, j]), "v": float(b["patch_v"][0, j]),
                          "pixels": float(b["patch_px"][0, j])}})
    w.write(ACTION_TOPIC, int(revs[-1].t_end_ns[0]), {"label": None})
    return w.finish()


def arm_truth(revs: list[Revolution], y_final: np.ndarray, l_m: float) -> pl.DataFrame:
    """TRUTH rows, one per control step (len(revs) rows: the commands and the final null).

    Step k is at the end of ``revs[k]``: the state there is the start state of ``revs[k + 1]`` (for
    the last step, ``y_final``); the mean heights are those of ``revs[k]``, the revolution whose
    frames are the step's percept."""
    n = len(revs)
    y = np.array([[float(r.truth[k][0]) for k in ("theta_rad", "phi_rad", "theta_dot", "phi_dot")]
                  for r in revs[1:]] + [list(np.asarray(y_final, dtype=float).ravel())]).reshape(n, 4)
    h = l_m * (1.0 - np.cos(y[:, 0]) * np.cos(y[:, 1]))
    return pl.DataFrame({
        "episode": np.zeros(n, dtype=np.int32), "step": np.arange(n, dtype=np.int32),
        "t_ns": np.asarray([int(r.t_end_ns[0]) for r in revs], dtype=np.int64),
        "state": pl.Series([None] * n, dtype=pl.Int32),
        "theta_rad": y[:, 0], "phi_rad": y[:, 1], "theta_dot": y[:, 2], "phi_dot": y[:, 3], "h_mm": 1e3 * h,
        "h_mean_mm": np.asarray([1e3 * float(r.truth["h_mean_m"][0]) for r in revs]),
        "h_frames_mm": np.asarray([1e3 * float(np.mean(r.truth["h_frames_m"][0])) for r in revs]),
    })


def run_arm(labels: list[str], *, seed: int, arm: ArmParams, camera: CameraParams, timing: TimingParams, dt: float,
            method: str) -> tuple[list[Revolution], list[float], np.ndarray]:
    """Simulate the pre-roll and one revolution per label; returns the revolutions, the radii (m) and
    the final state."""
    env = ArmEnv([seed], arm=arm, camera=camera, timing=timing, dt=dt, method=method)
    revs = [env.preroll]
    radii = [arm.radius_a_m if a == "a" else 0.0 for a in labels]
    for r in radii:
        revs.append(env.step(r))
    return revs, radii, env.y[0].copy()


@stage(
    name="arm_sim",
    kind="source",
    params=[
        Param("revolutions", int, default=1000, ge=1, le=100_000, doc="revolutions logged (one control step each)"),
        Param("schedule", str, default="a^4 b^k a^k b^10",
              doc="exploration pattern, one pass per k in k_range, repeated and cut at `revolutions`"),
        Param("k_range", list, default=[1, 10], doc="[k_first, k_last] of the pattern's k"),
        *sim_params(),
        Param("method", str, default="rk4", choices=("rk4", "solve_ivp"), doc="integrator (solve_ivp: cross-check)"),
        Param("seed", int, default=0, ge=0, doc="noise, jitter and delay seed"),
    ],
    outputs={"log": Mcap(), "truth": Table(TRUTH)},
    example=lambda: ({}, {"revolutions": 6, "schedule": "a^2 b^k", "k_range": [1, 2], "seed": 1}),
)
def arm_sim(*, revolutions: int, schedule: str, k_range: list, method: str, seed: int, **sim: Any) -> dict:
    """Exploration run of the camera-observed spherical-pendulum arm (thesis 7.6): blob MCAP log + truth."""
    name = "stage 'arm_sim'"
    if (len(k_range) != 2 or not all(isinstance(k, int) and not isinstance(k, bool) for k in k_range)
            or not 0 <= k_range[0] <= k_range[1]):
        raise ParamError(f"{name}: parameter 'k_range' must be [k_first, k_last] with 0 <= k_first <= k_last, "
                         f"got {k_range!r}")
    try:
        labels = explore_schedule(revolutions, schedule, range(k_range[0], k_range[1] + 1))
    except ValueError as e:
        raise ParamError(f"{name}: parameter 'schedule': {e}") from None
    st = sim_settings("arm_sim", sim)
    try:
        revs, radii, y_final = run_arm(labels, seed=seed, arm=st.arm, camera=st.camera, timing=st.timing, dt=st.dt,
                                       method=method)
    except IntegrationError as e:
        raise integration_param_error("arm_sim", e, st.dt) from None
    meta = {"simulator": "arm", "seed": str(seed), "revolutions": str(revolutions), "schedule": schedule,
            "k_range": str(k_range), "frames_per_revolution": str(revs[0].dx.shape[1])}
    return {"log": arm_log(revs, radii, labels, st.arm.omega_hz, meta), "truth": arm_truth(revs, y_final, st.arm.l_m)}
