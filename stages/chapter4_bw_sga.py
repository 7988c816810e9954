"""Learner stage: Baum-Welch against steepest gradient ascent on a two-state trace (thesis 4.3).

Both learners start from the same seeded random transition matrix, are given the true emissions
(``P(o1 | s1) = P(o2 | s2) = 1 - obs_noise``, held fixed, as in 4.3) and a uniform, fixed initial
distribution, and learn only the transitions for exactly ``iterations`` iterations (no early stop, so
every run has the same length). After every iteration (and at iteration 0) both record their
log-likelihood and transition probabilities; with two or more actions they also record the Q-values
of ``vi_steps`` steps of value iteration on the learned transitions with the state utilities
``utility`` (thesis: 100 steps, 0 for s1 and 100 for s2), from which the report reads the policy.
Output: CONVERGENCE (schemas/chapter4.py).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import polars as pl

from statemerge.algorithms.baum_welch import DiscreteEmission, baum_welch, random_model
from statemerge.algorithms.pomdp import POMDP
from statemerge.algorithms.sga import sga
from statemerge.algorithms.value_iteration import value_iteration_q
from statemerge.datasets.chapter4 import given_emission
from statemerge.pipeline import Input, InputError, Param, Table, stage
from statemerge.schemas.chapter4 import CONVERGENCE
from statemerge.schemas.trace import TRACE
from statemerge.stages._shared import read_trace

_COLS = ("learner", "iteration", "kind", "a", "i", "j", "value", "label")
_POLARS = {"learner": pl.String, "iteration": pl.Int32, "kind": pl.String, "a": pl.Int32, "i": pl.Int32,
           "j": pl.Int32, "value": pl.Float64, "label": pl.String}


def _example_trace() -> pl.DataFrame:
    obs = [1, 2, 1, 2, 2, 1, 1, 2, 1, 2]
    act = ["a2", "a2", "a2", "a1", "a2", "a1", "a2", "a2", "a2", None]
    return pl.DataFrame({"episode": [0] * 10, "step": list(range(10)), "t_ns": [i * 10**9 for i in range(10)],
                         "action": act, "obs": obs, "reward": [None] * 10},
                        schema={"episode": pl.Int32, "step": pl.Int32, "t_ns": pl.Int64, "action": pl.String,
                                "obs": pl.Int32, "reward": pl.Float64})


def _check_utility(v: list) -> list:
    if len(v) != 2 or not all(isinstance(x, int | float) and math.isfinite(x) for x in v):
        raise ValueError(f"must be a list of 2 finite numbers (utility of s1, s2), got {v!r}")
    return [float(x) for x in v]


class _Recorder:
    """Collects CONVERGENCE rows from the learners' per-iteration callbacks."""

    def __init__(self, action_labels: tuple[str, ...], utility: np.ndarray, gamma: float, vi_steps: int) -> None:
        self.rows: dict[str, list] = {c: [] for c in _COLS}
        self.labels = action_labels
        self.utility = utility
        self.gamma = gamma
        self.vi_steps = vi_steps

    def add(self, learner: str, it: int, kind: str, a: int | None, i: int | None, j: int | None, value: float,
            label: str | None = None) -> None:
        for c, v in zip(_COLS, (learner, it, kind, a, i, j, float(value), label)):
            self.rows[c].append(v)

    def callback(self, learner: str):
        def record(restart: int, it: int, T: np.ndarray, pi: np.ndarray, em: object, loglik: float) -> None:
            self.add(learner, it, "loglik", None, None, None, loglik)
            A, K, _ = T.shape
            for a in range(A):
                for i in range(K):
                    for j in range(K):
                        self.add(learner, it, "T", a, i, j, T[a, i, j], self.labels[a])
            if A > 1:
                if it == 0:
                    for i in range(K):
                        self.add(learner, it, "R", None, i, None, self.utility[i])
                Q = value_iteration_q(T, self.utility, self.gamma, self.vi_steps)
                for i in range(K):
                    for a in range(A):
                        self.add(learner, it, "Q", a, i, None, Q[i, a], self.labels[a])
        return record

    def frame(self) -> pl.DataFrame:
        return pl.DataFrame(self.rows, schema=_POLARS)


@stage(
    name="chapter4_bw_sga",
    kind="learner",
    inputs={"trace": Input(TRACE)},
    params=[
        Param("obs_noise", float, default=0.01, ge=0.0, lt=0.5,
              doc="the given (true) emissions: P(o1 | s1) = P(o2 | s2) = 1 - obs_noise; percepts 1, 2"),
        Param("eta", float, default=0.03, gt=0.0, doc="SGA learning rate (thesis 4.1; gradient averaged over cases)"),
        Param("iterations", int, default=300, ge=1, doc="iterations of each learner (no early stop)"),
        Param("seed", int, default=0, ge=0, doc="seed of the common random initial transitions"),
        Param("utility", list, default=[0.0, 100.0], check=_check_utility,
              doc="utility of s1 and s2 for the policy check (thesis 4.3: 0 and 100)"),
        Param("gamma", float, default=0.9, ge=0.0, le=1.0,
              doc="discount of the policy check's value iteration (4.3 gives none; our choice)"),
        Param("vi_steps", int, default=100, ge=1, doc="value-iteration steps after every iteration (thesis: 100)"),
    ],
    outputs={"convergence": Table(CONVERGENCE)},
    example=lambda: ({"trace": _example_trace()}, {"iterations": 5}),
)
def chapter4_bw_sga(trace: pl.DataFrame, *, obs_noise: float, eta: float, iterations: int, seed: int,
                    utility: list, gamma: float, vi_steps: int) -> dict:
    """BW and SGA from the same random transitions, with the true emissions fixed (thesis 4.3)."""
    ta = read_trace(trace)
    if not set(ta.obs_labels) <= {"1", "2"}:
        raise InputError(f"trace: column 'obs' must hold the percepts 1 and 2 of a two-state world, got "
                         f"{list(ta.obs_labels)}")
    if ta.n_actions < 1:
        raise InputError("trace: column 'action' has no action; a two-state world needs one per transition")
    E = given_emission(obs_noise)[:, [int(o) - 1 for o in ta.obs_labels]]
    em = DiscreteEmission(E)
    A, K = ta.n_actions, 2
    # Its own stream: the source samples with default_rng(seed), which must not be reused here.
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(4, 3)))
    T0, pi, _ = random_model(rng, K, A, em, ta.obs)
    init = POMDP(T=T0, E=E, pi=pi)
    rec = _Recorder(ta.action_labels, np.asarray(utility, dtype=float), gamma, vi_steps)
    common: dict[str, Any] = dict(n_actions=A, init=init, emission=em, fit_emissions=False, fit_pi=False,
                                  max_iter=iterations)
    try:
        baum_welch(ta.obs, ta.act, ta.lengths, K, tol=-math.inf, callback=rec.callback("bw"), **common)
    except FloatingPointError:
        raise InputError(f"trace: impossible under the given emissions (obs_noise={obs_noise}): a percept "
                         "that no state can emit") from None
    sga(ta.obs, ta.act, ta.lengths, K, eta=eta, tol=-1.0, callback=rec.callback("sga"), **common)
    return {"convergence": rec.frame()}
