"""Learner stage: the loop period of a compass trace by Algorithm 3 (thesis 6.5), with the D(l) curve.

Reads the TRACE only (the ``obs`` column = compass symbols N=0..NW=7). The first ``train_steps``
steps (0 = all) are searched; the direction counter C bounds the search to [N/(n+1), N/n].
Outputs the D(l) curve (schema ``period_curve``; the period is the lag with ``best = true``), a JSON
summary and a plot like Fig. 6.5.
"""

from __future__ import annotations

import numpy as np
import polars as pl
import pyarrow as pa

from statemerge.algorithms.period import period_search as search
from statemerge.pipeline import Figure, Input, InputError, Json, Param, Table, TableSchema, stage
from statemerge.schemas.trace import TRACE

PERIOD_CURVE = TableSchema(
    name="period_curve",
    fields=(
        pa.field("lag", pa.int32(), False),
        pa.field("D", pa.float64(), False),
        pa.field("best", pa.bool_(), False),
    ),
    doc="Trajectory mismatch D(l) of Algorithm 3 for each candidate period l; best marks L = argmin D.",
)


def compass_obs(trace: pl.DataFrame, train_steps: int, where: str) -> np.ndarray:
    """The first ``train_steps`` compass symbols (0 = all) of a one-episode trace, shape (N,)."""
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


def _example():
    rng = np.random.default_rng(0)
    base = np.repeat((-np.arange(8)) % 8, 6)  # one CCW loop of 48 steps
    o = np.resize(base, 48 * 4 + 10)
    o[rng.random(len(o)) < 0.03] = 0
    n = len(o)
    trace = pl.DataFrame({"episode": np.zeros(n, np.int32), "step": np.arange(n, dtype=np.int32),
                          "t_ns": np.arange(n, dtype=np.int64) * 100_000_000,
                          "action": ["MoveStraight"] * n, "obs": o.astype(np.int32),
                          "reward": pl.Series([None] * n, dtype=pl.Float64)})
    return {"trace": trace}, {}


@stage(
    name="period_search",
    kind="learner",
    inputs={"trace": Input(TRACE)},
    params=[
        Param("train_steps", int, default=0, ge=0, doc="use the first N steps (0 = the whole trace)"),
        Param("n_dirs", int, default=8, ge=2, doc="compass directions"),
        Param("partial", bool, default=False,
              doc="also compare the incomplete last repetition (default: Algorithm 3 as written, n full rows)"),
    ],
    outputs={"curve": Table(PERIOD_CURVE), "summary": Json(), "plot": Figure()},
    example=_example,
)
def period_search(trace: pl.DataFrame, *, train_steps: int, n_dirs: int, partial: bool) -> dict:
    """Loop period L = argmin D(l) of a compass trace (Algorithm 3), bounded by the direction counter."""
    o = compass_obs(trace, train_steps, "stage 'period_search', input 'trace'")
    try:
        res = search(o, n_dirs=n_dirs, partial=partial)
    except ValueError as e:
        raise InputError(f"stage 'period_search', input 'trace': {e}") from None
    curve = pl.DataFrame({"lag": res.lags.astype(np.int32), "D": res.D, "best": res.lags == res.period})
    summary = {"N": int(len(o)), "C": res.count, "n_loops": res.n_loops, "L_min": res.l_min, "L_max": res.l_max,
               "period": res.period, "D_min": float(res.D.min()), "naive_8N_over_C": 8 * len(o) / res.count}

    from matplotlib.figure import Figure as MplFigure

    fig = MplFigure(figsize=(6, 3.5))
    ax = fig.add_subplot()
    ax.plot(res.lags, res.D, lw=1)
    ax.axvline(res.period, color="C3", ls="--", lw=0.8)
    ax.set_xlabel("period l (steps)")
    ax.set_ylabel("mismatch D(l)")
    ax.set_title(f"D(l) over [{res.l_min}, {res.l_max}]; minimum at L = {res.period}  (cf. Fig. 6.5)")
    fig.tight_layout()
    return {"curve": curve, "summary": summary, "plot": fig}
