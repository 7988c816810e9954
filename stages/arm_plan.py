"""Learner stage: average-reward policy iteration on the arm's k-means MDP (thesis 7.4), for a sweep
of cost multipliers alpha.

R(s, a) = mean H of the successors - alpha C(a) (ARM_STATES), T from the MODEL table; actions never
tried in a state during exploration are not available there (a state left by no transition at all
becomes absorbing, earning its own mean H).  Policy iteration is Puterman's (the multichain form,
which is the thesis's unichain iteration with V(s0) = 0 whenever the policy is unichain), started
from a seeded random policy; s0 is the initial state of the model (the cluster of the ball at rest).
R_hat is the policy's predicted average reward from s0.  Output: ARM_POLICY, per alpha and state.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa

from statemerge.algorithms.avg_reward import policy_iteration
from statemerge.algorithms.pomdp import from_table
from statemerge.pipeline import Input, InputError, Param, Table, stage
from statemerge.schemas.arm import ARM_POLICY, ARM_STATES
from statemerge.schemas.model import MODEL


def mdp_arrays(model: Any, states: pl.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                                              np.ndarray, list[str], int]:
    """(P (A, S, S), H (S, A) successor mean H, cost (A,), available (S, A), h_state (S,), labels, s0)."""
    m = from_table(model)
    labels = list(m.action_labels)
    S, A = m.n_states, m.n_actions
    H = np.full((S, A), np.nan)
    cost = np.zeros(A)
    h_state = np.full(S, np.nan)
    idx = {a: i for i, a in enumerate(labels)}
    for r in states.iter_rows(named=True):
        si, ai = int(r["state"]), idx.get(r["action"])
        if ai is None or not 0 <= si < S:
            raise InputError(f"states: row (state {si}, action {r['action']!r}) is not in the model")
        if r["h_next"] is not None:
            H[si, ai] = r["h_next"]
        cost[ai] = r["cost"]
        if r["h_state"] is not None:
            h_state[si] = r["h_state"]
    P = m.T.copy()
    assert m.experienced is not None
    av = m.experienced.T.copy()
    if np.any(av & np.isnan(H)):
        raise InputError("states: an experienced (state, action) has no successor height")
    for s in np.flatnonzero(~av.any(axis=1)):   # never left: absorbing, earning its own height
        av[s] = True
        P[:, s, :] = 0.0
        P[:, s, s] = 1.0
        H[s] = 0.0 if np.isnan(h_state[s]) else h_state[s]
    s0 = int(np.argmax(m.pi))
    return P, H, cost, av, h_state, labels, s0


def _example() -> tuple[dict[str, Any], dict[str, Any]]:
    from statemerge.algorithms.counting import estimate_by_counting
    from statemerge.algorithms.pomdp import to_table

    s = np.array([0, 1, 2, 2, 1, 0, 1, 2, 1, 0])
    act = np.array([0, 0, 1, 1, 1, 0, 0, 1, 1, -1])
    m = estimate_by_counting(s, s, act, np.array([10]), 3, 3, 2)
    m.action_labels = ["a", "b"]
    st = pl.DataFrame({"state": [0, 0, 1, 1, 2, 2], "action": ["a", "b"] * 3, "n_state": [3, 3, 4, 4, 3, 3],
                       "h_state": [2.0, 2.0, 15.0, 15.0, 25.0, 25.0], "n": [2, 0, 1, 2, 0, 3],
                       "h_next": [15.0, None, 25.0, 5.0, None, 18.0], "h_next_std": [0.0, None, 0.0, 1.0, None, 2.0],
                       "cost": [50.0, 0.0] * 3},
                      schema_overrides={"state": pl.Int32, "n_state": pl.Int32, "n": pl.Int32})
    return {"model": to_table(m), "states": st}, {"alphas": [0.0, 0.5]}


@stage(
    name="arm_plan",
    kind="learner",
    inputs={"model": Input(MODEL), "states": Input(ARM_STATES)},
    params=[
        Param("alphas", list, default=[0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0],
              doc="cost multipliers alpha to plan for"),
        Param("seed", int, default=0, ge=0, doc="seed of the random initial policy"),
    ],
    outputs={"policy": Table(ARM_POLICY)},
    example=_example,
)
def arm_plan(model: pl.DataFrame, states: pl.DataFrame, *, alphas: list, seed: int) -> dict:
    """Average-reward policy iteration (Puterman; V(s0) = 0) on the arm MDP for each alpha."""
    P, H, cost, av, h_state, labels, s0 = mdp_arrays(model, states)
    S = P.shape[1]
    rows: dict[str, list[Any]] = {k: [] for k in ("alpha", "state", "action", "h_state", "gain", "V", "s0",
                                                  "iterations", "lo", "hi")}
    for alpha in alphas:
        R = np.where(av, np.nan_to_num(H), 0.0) - float(alpha) * cost[None, :]
        res = policy_iteration(P, R, s0, available=av, seed=seed)
        for s in range(S):
            rows["alpha"].append(float(alpha))
            rows["state"].append(s)
            rows["action"].append(labels[int(res.policy[s])])
            rows["h_state"].append(None if np.isnan(h_state[s]) else float(h_state[s]))
            rows["gain"].append(res.gain_s0)
            rows["V"].append(float(res.V[s]))
            rows["s0"].append(s0)
            rows["iterations"].append(res.iterations)
            rows["lo"].append(None)
            rows["hi"].append(None)
    return {"policy": pa.table(rows, schema=ARM_POLICY.arrow)}
