"""Helpers shared by the perimeter stages (period_search, ring_hmm, localize, perimeter_report): the compass
trace of a TRACE table and the small examples of the contract checks.

Kept apart from ``stages/_shared.py`` for the same reason as ``_benchmark.py``: code versions hash every module
a stage imports, so the other stages' cache keys do not depend on these helpers.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import polars as pl

from statemerge.algorithms.ring_hmm import COMPASS_LABELS
from statemerge.algorithms.trace import Trace
from statemerge.pipeline import InputError

__all__ = ["compass_obs", "compass_trace", "example_compass_trace", "example_localize_inputs"]


def compass_obs(trace: pl.DataFrame, train_steps: int, where: str) -> np.ndarray:
    """The first ``train_steps`` compass symbols (0 = all) of a one-episode trace, shape (N,).

    Symbols are taken as they are (0 = N .. 7 = NW, bearing order), not re-indexed: a sector the robot never
    saw must keep its place on the compass.
    """
    if trace["episode"].n_unique() > 1:
        raise InputError(f"{where}: the trace has {trace['episode'].n_unique()} episodes; "
                         "the period search takes one continuous run")
    obs = trace.sort("step")["obs"]
    if obs.null_count():
        raise InputError(f"{where}: column 'obs' has {obs.null_count()} nulls (needs a compass symbol per step)")
    o = obs.to_numpy().astype(np.int64)
    if train_steps:
        if train_steps > len(o):
            raise InputError(f"{where}: train_steps = {train_steps} but the trace has only {len(o)} steps")
        o = o[:train_steps]
    return o


def compass_trace(obs: np.ndarray, n_dirs: int = 8) -> Trace:
    """A one-action ("follow") library Trace of compass symbols 0..n_dirs-1."""
    if len(obs) and (obs.min() < 0 or obs.max() >= n_dirs):
        raise InputError(f"compass symbols must be in 0..{n_dirs - 1}, found {int(obs.min())}..{int(obs.max())}")
    n = len(obs)
    labels = COMPASS_LABELS if n_dirs == 8 else [str(i) for i in range(n_dirs)]
    return Trace(obs, np.r_[np.zeros(n - 1, np.int64), -1], [n], n_obs=n_dirs, obs_labels=labels,
                 action_labels=["follow"])


def example_compass_trace() -> pl.DataFrame:
    """A small one-episode TRACE: a counter-clockwise loop of 48 steps, 4 times and a bit, with 3% noise."""
    rng = np.random.default_rng(0)
    base = np.repeat((-np.arange(8)) % 8, 6)
    o = np.resize(base, 48 * 4 + 10)
    o[rng.random(len(o)) < 0.03] = 0
    n = len(o)
    return pl.DataFrame({"episode": np.zeros(n, np.int32), "step": np.arange(n, dtype=np.int32),
                         "t_ns": np.arange(n, dtype=np.int64) * 100_000_000,
                         "action": ["MoveStraight"] * n, "obs": o.astype(np.int32),
                         "reward": pl.Series([None] * n, dtype=pl.Float64)})


def example_localize_inputs() -> dict[str, Any]:
    """Inputs of ``localize``: a ring HMM of the example trace, its labels, and a matching truth table."""
    from statemerge.algorithms.pomdp import to_table
    from statemerge.algorithms.ring_hmm import RingHMM

    tr = example_compass_trace()
    n = tr.height
    o = tr["obs"].to_numpy().astype(np.int64)
    est = RingHMM(48, emission="vonmises").fit(compass_trace(o[:144]))
    arc = (np.arange(n) % 48) * 0.1
    truth = pl.DataFrame({"episode": np.zeros(n, np.int32), "step": np.arange(n, dtype=np.int32),
                          "t_ns": tr["t_ns"].to_numpy(), "state": pl.Series([None] * n, dtype=pl.Int32),
                          "arc_m": arc, "unwrapped_arc_m": np.arange(n) * 0.1, "perimeter_m": np.full(n, 4.8)})
    labels = pl.DataFrame({"episode": np.zeros(144, np.int32), "step": np.arange(144, dtype=np.int32),
                           "state": est.labels_.astype(np.int32)})
    return {"model": to_table(est.model_), "labels": labels, "train_truth": truth, "test_trace": tr,
            "test_truth": truth}
