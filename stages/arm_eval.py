"""Evaluation stage: the learned arm policies in closed loop in the simulator (thesis 7.6).

For every planned alpha of the policy table, the controller computes the features of the live
frames of the last revolution with the features stage's recipe (``spec``), classifies them with
the quantizer's codebook (no refitting) and applies that state's action (a: the support circles
at ``radius_mm``; b: rest).  Each runs ``revolutions`` revolutions from rest for every seed of
``seeds``; every seed is one arm whose noise, jitter and delays are the same for every controller
(common random numbers with the baselines stage, which uses the same seeds).  Rows: ARM_EVAL
(mean H, mean cost = radius in mm, per controller and seed); ``path``: the first 200 revolutions
of the first seed (Fig. 7.10).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa

from statemerge.algorithms.features import FeatureSpec
from statemerge.algorithms.quantize import Codebook, KMeansQuantizer
from statemerge.datasets.pendulum import (
    ClusterPolicy,
    IntegrationError,
    IntervalPolicy,
    closed_loop_path,
    closed_loop_rows,
    integration_param_error,
    run_closed_loop,
    sim_params,
    sim_settings,
)
from statemerge.pipeline import Input, InputError, Param, ParamError, Table, stage
from statemerge.schemas.arm import ARM_EVAL, ARM_PATH, ARM_POLICY
from statemerge.schemas.codebook import CODEBOOK
from statemerge.schemas.features import FEATURE_SPEC

PATH_REVOLUTIONS = 200


def _check_seeds(v: list) -> None:
    if not v or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in v):
        raise ValueError("seeds must be a non-empty list of integers >= 0")


def _example() -> tuple[dict[str, Any], dict[str, Any]]:
    spec = FeatureSpec(("dx", "dy"), 20, 0, 1, ("H_mean",))
    H = np.array([[1.0], [8.0], [15.0], [22.0], [28.0], [2.0], [20.0], [27.0]])
    cb = KMeansQuantizer(3, n_init=2).fit(H, ["H_mean"]).codebook_
    d = spec.to_dict()
    spec_t = pl.DataFrame({k: [d[k]] for k in ("components", "n_frames", "window", "stride", "stats", "norm_name",
                                               "columns")})
    pol = pl.DataFrame({"alpha": [0.5] * 3, "state": [0, 1, 2], "action": ["a", "a", "b"],
                        "h_state": [1.5, 17.0, 27.5], "gain": [8.0] * 3, "V": [0.0, 1.0, 2.0], "s0": [0] * 3,
                        "iterations": [2] * 3, "lo": [None] * 3, "hi": [None] * 3},
                       schema_overrides={"state": pl.Int32, "s0": pl.Int32, "iterations": pl.Int32,
                                         "lo": pl.Float64, "hi": pl.Float64})
    return ({"policy": pol, "codebook": cb.to_table(), "spec": spec_t},
            {"revolutions": 6, "seeds": [1, 2]})


def spec_from_table(spec: pl.DataFrame) -> FeatureSpec:
    if spec.height != 1:
        raise InputError(f"spec: expected one row (a feature recipe), got {spec.height}")
    return FeatureSpec.from_dict(spec.row(0, named=True))


@stage(
    name="arm_eval",
    kind="evaluation",
    inputs={"policy": Input(ARM_POLICY),
            "codebook": Input(CODEBOOK, optional=True, doc="the quantizer's codebook (not needed for interval states)"),
            "spec": Input(FEATURE_SPEC)},
    params=[
        *sim_params(),
        Param("revolutions", int, default=1000, ge=1, le=100_000, doc="revolutions per run (thesis: 1000)"),
        Param("seeds", list, default=[101, 102, 103, 104, 105], check=_check_seeds,
              doc="one arm per seed (noise, jitter, delays); the same seeds as the baselines"),
        Param("alphas", list, default=[], doc="planned alphas to run (empty: every alpha of the policy table)"),
    ],
    outputs={"rows": Table(ARM_EVAL), "path": Table(ARM_PATH)},
    example=_example,
)
def arm_eval(policy: pl.DataFrame, codebook: pl.DataFrame | None, spec: pl.DataFrame, *, revolutions: int,
             seeds: list, alphas: list, **sim: Any) -> dict:
    """Closed-loop runs of the learned policies (features -> codebook -> action) in the simulated arm."""
    st = sim_settings("arm_eval", sim)
    recipe = spec_from_table(spec)
    intervals = "lo" in policy.columns and policy["lo"].null_count() == 0 and policy.height > 0
    if intervals and recipe.norm_name + "_mean" not in recipe.stats:
        raise InputError(f"spec: interval states need the {recipe.norm_name}_mean feature, the recipe has "
                         f"{list(recipe.stats)}")
    cb = None
    if not intervals:
        if codebook is None:
            raise InputError("codebook: a policy over k-means states needs the quantizer's codebook")
        try:
            cb = Codebook.from_table(codebook)
        except ValueError as e:
            raise InputError(f"codebook: {e}") from None
    have = sorted(set(policy["alpha"].to_list()))
    run = have if not alphas else [float(a) for a in alphas]
    missing = [a for a in run if a not in have]
    if missing:
        raise ParamError(f"stage 'arm_eval': parameter 'alphas': the policy table has no alpha {missing[0]:g} "
                         f"(it has {have})")
    ctrls: list[Any] = []
    for a in run:
        p = policy.filter(pl.col("alpha") == a).sort("state")
        if cb is None:
            iv = tuple((float(lo), float(hi), st.arm.radius_a_m if ac == "a" else 0.0)
                       for lo, hi, ac in zip(p["lo"].to_list(), p["hi"].to_list(), p["action"].to_list()))
            ctrls.append(IntervalPolicy(name=f"learned alpha={a:g}", kind="learned", alpha=a, intervals=iv))
            continue
        act = dict(zip(p["state"].to_list(), p["action"].to_list()))
        radius = tuple(st.arm.radius_a_m if act.get(s, "b") == "a" else 0.0 for s in range(cb.n_symbols))
        try:
            ctrls.append(ClusterPolicy(name=f"learned alpha={a:g}", kind="learned", alpha=a, spec=recipe,
                                       codebook=cb, radius_of_state=radius))
        except ValueError as e:
            raise InputError(f"codebook/spec: {e}") from None
    try:
        res = run_closed_loop(ctrls, seeds, revolutions, arm=st.arm, camera=st.camera, timing=st.timing, dt=st.dt)
    except IntegrationError as e:
        raise integration_param_error("arm_eval", e, st.dt) from None
    return {"rows": pa.table(closed_loop_rows(res), schema=ARM_EVAL.arrow),
            "path": pa.table(closed_loop_path(res, PATH_REVOLUTIONS), schema=ARM_PATH.arrow)}
