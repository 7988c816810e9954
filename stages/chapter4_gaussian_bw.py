"""Learner stage: Baum-Welch with Gaussian emissions on continuous observations (thesis 4.4).

The emission family is the shared learner's :class:`~statemerge.algorithms.baum_welch.GaussianEmission`
(diagonal covariance) over the trace's float ``columns`` (default: the reward and the two readings of
``chapter4_gaussian_world``). With ``variance > 0`` every variance is fixed at that value (thesis 4.4:
the true variance, 1), so BW learns the means and the transitions; ``variance = 0`` learns the
variances too. The initial means are drawn uniformly in the readings' bounding box (``init="random"``)
or are k-means centres (``init="kmeans"``, the remedy 4.4 cites), seeded; the initial transitions are
random, the initial distribution uniform and fixed. Runs exactly ``iterations`` iterations and
records, for each iterate: log-likelihood, transitions, means, variances, the learned utility
(the mean of ``utility_column`` in each state) and the Q-values of ``vi_steps`` steps of value
iteration with discount ``gamma`` (thesis: 20 steps, 0.7). Output: CONVERGENCE.
"""

from __future__ import annotations

import math

import numpy as np
import polars as pl

from statemerge.algorithms.baum_welch import GaussianEmission, baum_welch
from statemerge.algorithms.value_iteration import value_iteration_q
from statemerge.pipeline import Input, Param, ParamError, Table, stage
from statemerge.schemas.chapter4 import CONVERGENCE
from statemerge.schemas.trace import TRACE
from statemerge.stages._shared import read_trace

_COLS = ("learner", "iteration", "kind", "a", "i", "j", "value", "label")
_POLARS = {"learner": pl.String, "iteration": pl.Int32, "kind": pl.String, "a": pl.Int32, "i": pl.Int32,
           "j": pl.Int32, "value": pl.Float64, "label": pl.String}


def _example_trace() -> pl.DataFrame:
    rng = np.random.default_rng(0)
    s = np.array([0, 0, 1, 1, 0, 1, 1, 0, 0, 1, 0, 1])
    x = np.array([[10.0, 5.0], [5.0, 10.0]])[s] + rng.standard_normal((12, 2))
    act = ["a1", "a2", "a1", "a2", "a2", "a1", "a2", "a1", "a2", "a2", "a2", None]
    return pl.DataFrame({"episode": [0] * 12, "step": list(range(12)), "t_ns": [i * 10**9 for i in range(12)],
                         "action": act, "obs": [None] * 12, "reward": s.astype(float), "x1": x[:, 0], "x2": x[:, 1]},
                        schema={"episode": pl.Int32, "step": pl.Int32, "t_ns": pl.Int64, "action": pl.String,
                                "obs": pl.Int32, "reward": pl.Float64, "x1": pl.Float64, "x2": pl.Float64})


def _check_columns(v: list) -> list:
    if not v or not all(isinstance(c, str) and c for c in v) or len(set(v)) != len(v):
        raise ValueError(f"must be a non-empty list of distinct column names, got {v!r}")
    return list(v)


@stage(
    name="chapter4_gaussian_bw",
    kind="learner",
    inputs={"trace": Input(TRACE)},
    params=[
        Param("columns", list, default=["reward", "x1", "x2"], check=_check_columns,
              doc="float columns of the trace that the Gaussian emissions model (thesis 4.4: reward, x1, x2)"),
        Param("variance", float, default=1.0, ge=0.0,
              doc="fixed variance of every column in every state (thesis: the true one, 1); 0 = learned"),
        Param("init", str, default="random", choices=("random", "kmeans"),
              doc="initial means: uniform in the readings' bounding box, or k-means centres (seeded)"),
        Param("k", int, default=2, ge=1, doc="number of hidden states"),
        Param("iterations", int, default=30, ge=1, doc="BW iterations (no early stop; thesis: 10 shown)"),
        Param("seed", int, default=0, ge=0, doc="seed of the initial means and transitions"),
        Param("utility_column", str, default="reward",
              doc="column whose learned mean is a state's utility for the policy check ('' = no check)"),
        Param("gamma", float, default=0.7, ge=0.0, le=1.0, doc="discount of the policy check (thesis 4.4: 0.7)"),
        Param("vi_steps", int, default=20, ge=1, doc="value-iteration steps of the policy check (thesis: 20)"),
    ],
    outputs={"convergence": Table(CONVERGENCE)},
    example=lambda: ({"trace": _example_trace()}, {"iterations": 4, "init": "kmeans"}),
)
def chapter4_gaussian_bw(trace: pl.DataFrame, *, columns: list, variance: float, init: str, k: int,
                         iterations: int, seed: int, utility_column: str, gamma: float, vi_steps: int) -> dict:
    """Baum-Welch with diagonal Gaussian emissions (variance fixed or learned) on continuous columns."""
    if utility_column and utility_column not in columns:
        raise ParamError(f"stage 'chapter4_gaussian_bw': parameter 'utility_column' must be one of columns "
                         f"{columns} or '', got {utility_column!r}")
    ta = read_trace(trace, columns=columns)
    A = max(1, ta.n_actions)
    u = columns.index(utility_column) if utility_column else -1
    rows: dict[str, list] = {c: [] for c in _COLS}

    def add(it: int, kind: str, a: int | None, i: int | None, j: int | None, value: float,
            label: str | None = None) -> None:
        for c, v in zip(_COLS, ("bw", it, kind, a, i, j, float(value), label)):
            rows[c].append(v)

    def record(restart: int, it: int, T: np.ndarray, pi: np.ndarray, em: object, loglik: float) -> None:
        assert isinstance(em, GaussianEmission)
        add(it, "loglik", None, None, None, loglik)
        for a in range(T.shape[0]):
            for i in range(k):
                for j in range(k):
                    add(it, "T", a, i, j, T[a, i, j], ta.action_labels[a] if ta.action_labels else None)
        for i in range(k):
            for j, col in enumerate(columns):
                add(it, "mean", None, i, j, em.means[i, j], col)
                add(it, "var", None, i, j, em.var[i, j], col)
        if u >= 0:
            R = em.means[:, u]
            for i in range(k):
                add(it, "R", None, i, None, R[i], utility_column)
            Q = value_iteration_q(T, R, gamma, vi_steps)
            for i in range(k):
                for a in range(T.shape[0]):
                    add(it, "Q", a, i, None, Q[i, a], ta.action_labels[a] if ta.action_labels else None)

    family = GaussianEmission.from_data(ta.obs, k, variance=variance if variance > 0 else None, init=init)
    # Its own stream: the source samples with default_rng(seed), which must not be reused here.
    bw_seed = int(np.random.SeedSequence(seed, spawn_key=(4, 4)).generate_state(1)[0])
    baum_welch(ta.obs, ta.act, ta.lengths, k, n_actions=A, emission=family, fit_pi=False, max_iter=iterations,
               tol=-math.inf, seed=bw_seed, callback=record)
    return {"convergence": pl.DataFrame(rows, schema=_POLARS)}
