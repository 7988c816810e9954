"""Learner stage: the k-means MDP of the arm (thesis 7.4): transitions between clusters counted per
action, and the height statistics behind R(s, a) = mean H - alpha C(a).

Input: a trace whose ``obs`` is the cluster of each step (the ``quantize`` stage over feature
columns) and a height column (default ``H_mean``, the mean H of the step's frames).  Step k's
frames are the revolution before action k, so a transition s_k -a_k-> s_{k+1} earns the height of
step k + 1, the revolution during which a_k ran.  States are the quantizer's symbols (so the
codebook classifies live readings into these very states); the initial state distribution is
that of the episodes' first steps (the ball at rest).

Outputs: ``model`` (MODEL: T per action with the experienced flags, pi, identity emissions) and
``states`` (ARM_STATES: per state and action the visits, the mean H of the state's steps, the mean
and sd of the successors' H, and the cost C(a)).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import polars as pl

from statemerge.algorithms.avg_reward import mean_by_state_action
from statemerge.algorithms.counting import estimate_by_counting
from statemerge.algorithms.pomdp import to_table
from statemerge.pipeline import Input, InputError, Param, ParamError, Table, stage
from statemerge.schemas.arm import ARM_STATES
from statemerge.schemas.model import MODEL
from statemerge.schemas.trace import TRACE


def _check_costs(v: dict) -> None:
    if not v or not all(isinstance(k, str) and isinstance(c, int | float) and not isinstance(c, bool)
                        and np.isfinite(c) for k, c in v.items()):
        raise ValueError("costs must map every action label to a finite number, e.g. {a = 50.0, b = 0.0}")


def _example() -> tuple[dict[str, Any], dict[str, Any]]:
    rng = np.random.default_rng(0)
    n = 40
    obs = np.r_[0, rng.integers(0, 3, n - 1)]
    act = ["a" if o < 2 else "b" for o in obs[:-1]] + [None]
    df = pl.DataFrame({"episode": [0] * n, "step": list(range(n)), "t_ns": [i * 8 * 10**8 for i in range(n)],
                       "action": act, "obs": obs, "reward": [None] * n, "H_mean": 10.0 * obs + rng.normal(0, 1, n)},
                      schema_overrides={"episode": pl.Int32, "step": pl.Int32, "obs": pl.Int32, "reward": pl.Float64})
    return {"trace": df}, {}


@stage(
    name="arm_mdp",
    kind="learner",
    inputs={"trace": Input(TRACE, doc="quantized trace: obs = cluster of the step, plus the height column")},
    params=[
        Param("height", str, default="H_mean", doc="the column of the per-step height measure H (px)"),
        Param("costs", dict, default={"a": 50.0, "b": 0.0}, check=_check_costs,
              doc="cost C of each action label (thesis 7.6: the circle radius in mm)"),
    ],
    outputs={"model": Table(MODEL), "states": Table(ARM_STATES)},
    example=_example,
)
def arm_mdp(trace: pl.DataFrame, *, height: str, costs: dict) -> dict:
    """Count an MDP over k-means states (thesis 7.4): T per action, and mean H per state and action."""
    for col in ("episode", "step", "action", "obs", height):
        if col not in trace.columns:
            raise InputError(f"trace: missing column '{col}'")
    df = trace.sort(["episode", "step"])
    if df["obs"].null_count():
        raise InputError("trace: column 'obs' has nulls; quantize the trace first (obs = the cluster of each step)")
    s = df["obs"].cast(pl.Int64).to_numpy()
    h = df[height].cast(pl.Float64).to_numpy()
    if s.size == 0 or s.min() < 0:
        raise InputError("trace: needs at least one step and states >= 0")
    if not np.all(np.isfinite(h)):
        raise InputError(f"trace: column '{height}' must be finite")
    labels = sorted(df["action"].cast(pl.String).drop_nulls().unique().to_list())
    missing = [a for a in labels if a not in costs]
    if missing:
        raise ParamError(f"stage 'arm_mdp': parameter 'costs' has no cost for action {missing[0]!r} "
                         f"(actions in the trace: {labels})")
    index = {a: i for i, a in enumerate(labels)}
    act = np.array([-1 if a is None else index[a] for a in df["action"].cast(pl.String).to_list()], dtype=np.int64)
    ep = df["episode"].to_numpy()
    lengths = np.diff(np.r_[0, np.flatnonzero(np.diff(ep)) + 1, ep.size]).astype(np.int64)
    last = np.r_[np.flatnonzero(np.diff(ep)), ep.size - 1]
    if np.any(act[np.setdiff1d(np.arange(ep.size), last)] < 0):
        raise InputError("trace: a step inside an episode has no action")
    S, A = int(s.max()) + 1, len(labels)
    model = estimate_by_counting(s, s, act, lengths, S, S, A)
    model.action_labels = labels
    model.obs_labels = [str(i) for i in range(S)]
    t = np.setdiff1d(np.flatnonzero(act >= 0), last)
    h_next, n = mean_by_state_action(s[t], act[t], h[t + 1], S, A)
    sq, _ = mean_by_state_action(s[t], act[t], h[t + 1] ** 2, S, A)
    sd = np.sqrt(np.maximum(sq - h_next ** 2, 0.0))
    n_state = np.bincount(s, minlength=S)
    h_state = np.array([h[s == i].mean() if n_state[i] else np.nan for i in range(S)])
    rows: dict[str, list[Any]] = {k: [] for k in ("state", "action", "n_state", "h_state", "n", "h_next",
                                                  "h_next_std", "cost")}
    for i in range(S):
        for a, lab in enumerate(labels):
            rows["state"].append(i)
            rows["action"].append(lab)
            rows["n_state"].append(int(n_state[i]))
            rows["h_state"].append(None if np.isnan(h_state[i]) else float(h_state[i]))
            rows["n"].append(int(n[i, a]))
            rows["h_next"].append(None if n[i, a] == 0 else float(h_next[i, a]))
            rows["h_next_std"].append(None if n[i, a] == 0 else float(sd[i, a]))
            rows["cost"].append(float(costs[lab]))
    states = pl.DataFrame(rows, schema={"state": pl.Int32, "action": pl.String, "n_state": pl.Int32,
                                        "h_state": pl.Float64, "n": pl.Int32, "h_next": pl.Float64,
                                        "h_next_std": pl.Float64, "cost": pl.Float64})
    return {"model": to_table(model), "states": states,
            "_meta": {"states": S, "transitions": int(t.size), "unvisited_states": int((n_state == 0).sum()),
                      "unexperienced_state_actions": int((n == 0).sum())}}
