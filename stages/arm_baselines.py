"""Evaluation stage: the baselines of thesis 7.6 in closed loop in the simulated arm.

* 8 open-loop circles, r = 0, 10, ..., 70 mm every revolution (cost r);
* 8 threshold controllers, Theta = 5, 10, ..., 40 px: b (rest) if the last revolution's mean H
  > Theta, else a (the circle of ``radius_mm``; cost 50);
* references beyond the thesis's 16: random actions (a with probability 1/2) and the exploration
  schedule replayed open loop.

Same runs as ``arm_eval`` (``revolutions`` from rest, one arm per seed, common random numbers).
"""

from __future__ import annotations

from typing import Any

import pyarrow as pa

from statemerge.datasets.pendulum import (
    IntegrationError,
    OpenLoop,
    RandomActions,
    ScheduleActions,
    Threshold,
    closed_loop_path,
    closed_loop_rows,
    explore_schedule,
    integration_param_error,
    run_closed_loop,
    sim_params,
    sim_settings,
)
from statemerge.pipeline import Param, ParamError, Table, stage
from statemerge.schemas.arm import ARM_EVAL, ARM_PATH

PATH_REVOLUTIONS = 200


def _check_numbers(v: list) -> None:
    if not all(isinstance(x, int | float) and not isinstance(x, bool) and x >= 0 for x in v):
        raise ValueError("must be a list of numbers >= 0")


def _check_seeds(v: list) -> None:
    if not v or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in v):
        raise ValueError("seeds must be a non-empty list of integers >= 0")


@stage(
    name="arm_baselines",
    kind="evaluation",
    params=[
        *sim_params(),
        Param("revolutions", int, default=1000, ge=1, le=100_000, doc="revolutions per run (thesis: 1000)"),
        Param("seeds", list, default=[101, 102, 103, 104, 105], check=_check_seeds,
              doc="one arm per seed; the same seeds as arm_eval"),
        Param("open_loop_mm", list, default=[0, 10, 20, 30, 40, 50, 60, 70], check=_check_numbers,
              doc="radii of the open-loop circles, mm"),
        Param("thresholds_px", list, default=[5, 10, 15, 20, 25, 30, 35, 40], check=_check_numbers,
              doc="thresholds Theta of the threshold controllers, px"),
        Param("references", bool, default=True, doc="also run random actions and the replayed exploration schedule"),
        Param("schedule", str, default="a^4 b^k a^k b^10", doc="the exploration pattern (for the reference)"),
        Param("k_range", list, default=[1, 10], doc="[k_first, k_last] of the pattern"),
    ],
    outputs={"rows": Table(ARM_EVAL), "path": Table(ARM_PATH)},
    example=lambda: ({}, {"revolutions": 5, "seeds": [1], "open_loop_mm": [0, 50], "thresholds_px": [20]}),
)
def arm_baselines(*, revolutions: int, seeds: list, open_loop_mm: list, thresholds_px: list, references: bool,
                  schedule: str, k_range: list, **sim: Any) -> dict:
    """Open-loop circles and threshold controllers (thesis 7.6) in closed loop in the simulated arm."""
    st = sim_settings("arm_baselines", sim)
    r_a = st.arm.radius_a_m
    ctrls: list[Any] = [OpenLoop(name=f"open loop r={r:g}", kind="open_loop", param=float(r), radius_m=r / 1e3)
                        for r in open_loop_mm]
    ctrls += [Threshold(name=f"threshold {t:g} px", kind="threshold", param=float(t), theta_px=float(t), radius_m=r_a)
              for t in thresholds_px]
    if references:
        try:
            labels = explore_schedule(revolutions, schedule, range(int(k_range[0]), int(k_range[1]) + 1))
        except (ValueError, IndexError, TypeError) as e:
            raise ParamError(f"stage 'arm_baselines': parameter 'schedule' / 'k_range': {e}") from None
        ctrls += [RandomActions(name="random a/b", kind="reference", p_a=0.5, radius_m=r_a, seed=0),
                  ScheduleActions(name="exploration schedule", kind="reference", labels=tuple(labels), radius_m=r_a)]
    if not ctrls:
        raise ParamError("stage 'arm_baselines': no controller to run (empty open_loop_mm and thresholds_px)")
    try:
        res = run_closed_loop(ctrls, seeds, revolutions, arm=st.arm, camera=st.camera, timing=st.timing, dt=st.dt)
    except IntegrationError as e:
        raise integration_param_error("arm_baselines", e, st.dt) from None
    return {"rows": pa.table(closed_loop_rows(res), schema=ARM_EVAL.arrow),
            "path": pa.table(closed_loop_path(res, PATH_REVOLUTIONS), schema=ARM_PATH.arrow)}
