"""Learner stage: the loop period of a compass trace by Algorithm 3 (thesis 6.5), with the D(l) curve.

Reads the TRACE only (the ``obs`` column = compass symbols N=0..NW=7). The first ``train_steps``
steps (0 = all) are searched; the direction counter C bounds the search to [N/(n+1), N/n].
Outputs the D(l) curve (schema ``period_curve``; the period is the lag with ``best = true``), a JSON
summary and a plot like Fig. 6.5.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import polars as pl

from statemerge.algorithms.period import period_search as search
from statemerge.pipeline import Figure, Input, InputError, Json, Param, Table, stage
from statemerge.schemas.perimeter import PERIOD_CURVE
from statemerge.schemas.trace import TRACE
from statemerge.stages._perimeter import compass_obs, example_compass_trace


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
    example=lambda: ({"trace": example_compass_trace()}, {}),
)
def period_search(trace: pl.DataFrame, *, train_steps: int, n_dirs: int, partial: bool) -> dict[str, Any]:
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
