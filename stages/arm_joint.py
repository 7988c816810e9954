"""Learner stage (stretch, the thesis's open problem at the end of 7.6): state boundaries chosen together
with the policy instead of fixing them by k-means first.

States are intervals of the 1-D height feature (``H_mean``).  Starting from the k-means boundaries
(midpoints between the sorted centres of a seeded ``KMeansQuantizer`` with ``n_states`` clusters,
the fixed clustering of ``arm_plan``), coordinate ascent moves one boundary at a time over candidate
values (quantiles of the feature) and keeps a move when the policy-iteration policy of the counted
MDP scores higher.  The score is cross-validated by default: the trace's transitions are split into
``folds`` contiguous blocks, the policy is planned on the other blocks' counts and its average
reward from s0 is evaluated on the held-out block's counts (the in-sample gain would reward
boundaries that only fit noise).  Output: ARM_POLICY with the intervals in ``lo`` / ``hi``; the
evaluation stage runs it as ARMPOLICY (intervals of the live mean H).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa

from statemerge.algorithms.avg_reward import joint_boundaries
from statemerge.algorithms.quantize import KMeansQuantizer
from statemerge.pipeline import Input, InputError, Param, ParamError, Table, stage
from statemerge.schemas.arm import ARM_POLICY
from statemerge.schemas.trace import TRACE


def _example() -> tuple[dict[str, Any], dict[str, Any]]:
    rng = np.random.default_rng(0)
    n = 60
    h = np.clip(np.cumsum(rng.normal(0, 3, n)) % 30, 0, None)
    act = ["a" if x < 15 else "b" for x in h[:-1]] + [None]
    df = pl.DataFrame({"episode": [0] * n, "step": list(range(n)), "t_ns": list(range(n)), "action": act,
                       "obs": [None] * n, "reward": [None] * n, "H_mean": h},
                      schema_overrides={"episode": pl.Int32, "step": pl.Int32, "obs": pl.Int32, "reward": pl.Float64})
    return {"trace": df}, {"n_states": 4, "alphas": [0.5], "candidates": 8, "sweeps": 1}


@stage(
    name="arm_joint",
    kind="learner",
    inputs={"trace": Input(TRACE, doc="a trace with the height column (e.g. the features stage's H_mean)")},
    params=[
        Param("height", str, default="H_mean", doc="the 1-D feature whose intervals are the states"),
        Param("costs", dict, default={"a": 50.0, "b": 0.0}, doc="cost C of each action label"),
        Param("n_states", int, default=10, ge=2, doc="number of intervals (k-means clusters at the start)"),
        Param("seed", int, default=0, ge=0, doc="seed of the initial k-means"),
        Param("alphas", list, default=[0.5], doc="cost multipliers to plan for"),
        Param("candidates", int, default=60, ge=2, doc="candidate boundary values: quantiles 1 %..99 % of the feature"),
        Param("criterion", str, default="cv", choices=("cv", "in_sample"),
              doc="score of a set of boundaries: cross-validated gain or the in-sample gain"),
        Param("folds", int, default=2, ge=2, doc="contiguous blocks of transitions for criterion = cv"),
        Param("sweeps", int, default=4, ge=1, doc="coordinate-ascent sweeps over the boundaries"),
    ],
    outputs={"policy": Table(ARM_POLICY)},
    example=_example,
)
def arm_joint(trace: pl.DataFrame, *, height: str, costs: dict, n_states: int, seed: int, alphas: list,
              candidates: int, criterion: str, folds: int, sweeps: int) -> dict:
    """Interval states chosen together with the average-reward policy (stretch of thesis 7.6)."""
    for col in ("episode", "step", "action", height):
        if col not in trace.columns:
            raise InputError(f"trace: missing column '{col}'")
    df = trace.sort(["episode", "step"])
    if df["episode"].n_unique() != 1:
        raise InputError("trace: arm_joint needs one episode (one exploration run)")
    h = df[height].cast(pl.Float64).to_numpy()
    if not np.all(np.isfinite(h)):
        raise InputError(f"trace: column '{height}' must be finite")
    labels = sorted(df["action"].cast(pl.String).drop_nulls().unique().to_list())
    missing = [a for a in labels if a not in costs]
    if missing:
        raise ParamError(f"stage 'arm_joint': parameter 'costs' has no cost for action {missing[0]!r}")
    idx = {a: i for i, a in enumerate(labels)}
    act = np.array([-1 if a is None else idx[a] for a in df["action"].cast(pl.String).to_list()], dtype=np.int64)
    if n_states > h.size:
        raise ParamError(f"stage 'arm_joint': parameter 'n_states' = {n_states} exceeds the steps ({h.size})")
    cost = np.array([float(costs[a]) for a in labels])
    c = np.sort(KMeansQuantizer(n_states, n_init=10, seed=seed).fit(h[:, None]).codebook_.centers[:, 0])
    init = 0.5 * (c[1:] + c[:-1])
    cand = np.quantile(h, np.linspace(0.01, 0.99, candidates))
    fold_of = np.minimum((np.arange(h.size - 1) * folds) // max(h.size - 1, 1), folds - 1) if criterion == "cv" \
        else None
    rows: dict[str, list[Any]] = {k: [] for k in ARM_POLICY.arrow.names}
    meta: dict[str, Any] = {}
    for alpha in alphas:
        m, res, score, done = joint_boundaries(h, act, cost, float(alpha), init, candidates=cand, folds=fold_of,
                                               sweeps=sweeps, seed=seed)
        edges = np.r_[-np.inf, m.bounds, np.inf]
        for s in range(m.bounds.size + 1):
            own = h[m.states == s]
            rows["alpha"].append(float(alpha))
            rows["state"].append(s)
            rows["action"].append(labels[int(res.policy[s])])
            rows["h_state"].append(float(own.mean()) if own.size else None)
            rows["gain"].append(res.gain_s0)
            rows["V"].append(float(res.V[s]))
            rows["s0"].append(m.s0)
            rows["iterations"].append(res.iterations)
            rows["lo"].append(float(edges[s]))
            rows["hi"].append(float(edges[s + 1]))
        meta[f"alpha={float(alpha):g}"] = {"score": score, "sweeps": done, "bounds": [float(b) for b in m.bounds]}
    return {"policy": pa.table(rows, schema=ARM_POLICY.arrow), "_meta": meta}
