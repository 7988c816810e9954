"""Trace -> arrays conversion and the smtc / bfmm / estimate / oracle stages."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest

from statemerge.algorithms.pomdp import from_table
from statemerge.pipeline import InputError
from statemerge.stages._shared import read_trace
from statemerge.stages.bfmm import bfmm_stage
from statemerge.stages.estimate import estimate_stage
from statemerge.stages.oracle import oracle_stage
from statemerge.stages.smtc import smtc_stage

SCHEMA = {"episode": pl.Int32, "step": pl.Int32, "t_ns": pl.Int64, "action": pl.String, "obs": pl.Int32,
          "reward": pl.Float64}


def ring_trace(n_states: int = 4, n: int = 120, seed: int = 0):
    """A fully observable ring (percept = 10 * state + 5), two episodes, rows shuffled; and its truth."""
    rng = np.random.default_rng(seed)
    acts = rng.integers(0, 2, n)
    s = np.empty(n, dtype=np.int64)
    s[0] = 0
    for t in range(1, n):
        s[t] = (s[t - 1] + (1 if acts[t - 1] == 0 else -1)) % n_states
    half = n // 2
    episode = np.r_[np.zeros(half, int), np.ones(n - half, int)]
    step = np.r_[np.arange(half), np.arange(n - half)]
    labels = ["right" if a == 0 else "left" for a in acts]
    labels[half - 1] = None
    labels[-1] = None
    df = pl.DataFrame({"episode": episode, "step": step, "t_ns": np.arange(n) * 10**9, "action": labels,
                       "obs": 10 * s + 5, "reward": [None] * n}, schema=SCHEMA)
    truth = pl.DataFrame({"episode": episode, "step": step, "t_ns": np.arange(n) * 10**9, "state": s})
    order = rng.permutation(n)
    return df[order], truth[order], s


def test_read_trace_conventions():
    df, _, s = ring_trace()
    rows = read_trace(df)
    ta = rows.trace
    assert ta.action_labels == ("left", "right")  # sorted labels
    assert ta.obs_labels == ("5", "15", "25", "35")  # sorted numeric symbols, as str
    assert ta.lengths.tolist() == [60, 60]
    assert np.array_equal(ta.obs, s)  # rows back in (episode, step) order
    assert ta.act[59] == -1 and ta.act[-1] == -1 and set(ta.act[:59]) <= {0, 1}
    assert rows.episode[60] == 1 and rows.step[60] == 0
    with pytest.raises(InputError, match="obs"):
        read_trace(df.with_columns(pl.lit(None, dtype=pl.Int32).alias("obs")))
    srt = df.sort(["episode", "step"])
    bad = srt.with_columns(srt["action"].scatter(3, None))
    with pytest.raises(InputError, match="no action at episode 0, step 3"):
        read_trace(bad)


@pytest.mark.parametrize("which", ["smtc", "bfmm"])
def test_learners_recover_fully_observable_ring(which):
    df, truth, s = ring_trace()
    if which == "smtc":
        out = smtc_stage.func(df, k=4, variant="cbf", method="fast", smoothing=0.0)
    else:
        out = bfmm_stage.func(df, k=4, online_m=None, smoothing=0.0)
    model = from_table(out["model"])
    model.check()
    oracle = from_table(oracle_stage.func(df, truth, k=None, smoothing=0.0)["model"])
    # learned states are the true ones up to a relabelling; compare through the percepts
    perm = np.argmax(model.E, axis=1)
    operm = np.argmax(oracle.E, axis=1)
    inv = np.empty(4, dtype=int)
    inv[operm] = np.arange(4)
    p = inv[perm]  # learned state -> true state
    assert sorted(p.tolist()) == [0, 1, 2, 3]
    assert np.allclose(model.T, oracle.T[:, p][:, :, p])
    assert model.action_labels == ["left", "right"] and model.obs_labels == ["5", "15", "25", "35"]
    labels = out["labels"].sort(["episode", "step"])
    assert labels.height == 120
    est = from_table(estimate_stage.func(df, out["labels"], k=None, smoothing=0.0)["model"])
    assert np.allclose(est.T, model.T) and np.allclose(est.E, model.E)


def test_oracle_counts_true_states():
    df, truth, s = ring_trace()
    m = from_table(oracle_stage.func(df, truth, k=None, smoothing=0.0)["model"])
    assert np.allclose(m.E, np.eye(4))
    # in the ring "right" (index 1) moves s -> s+1
    assert np.allclose(m.T[1], np.roll(np.eye(4), 1, axis=1))
    with pytest.raises(InputError, match="truth"):
        oracle_stage.func(df, truth.head(10), k=None, smoothing=0.0)


def test_params_checked_against_the_data_are_one_line_input_errors() -> None:
    """k larger than the trace (issue 9: smtc.k=100000 on a 600-step trace ended in MemoryError) is an
    InputError naming the stage and its own param, for every learner stage; a huge steps is a param error."""
    from statemerge.pipeline import ParamError
    from statemerge.stages.baum_welch import baum_welch_stage
    from statemerge.stages.benchmark_world import benchmark_world
    from statemerge.stages.sga import sga_stage

    df, _, _ = ring_trace()
    for sd, params in ((smtc_stage, {"k": 100_000}), (bfmm_stage, {"k": 100_000}),
                       (baum_welch_stage, {"k": 100_000, "n_restarts": 1}), (sga_stage, {"k": 100_000})):
        with pytest.raises(InputError, match=rf"^stage '{sd.name}': \w+: parameter 'k' = 100000 "
                                             r"exceeds the number of steps in the trace \(120\)"):
            sd.func(df, **sd.validate_params(params))
    with pytest.raises(ParamError, match="parameter 'steps' must be int >= 1 <= 1000000, got 1000000000000"):
        benchmark_world.validate_params({"steps": 10**12})
