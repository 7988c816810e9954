"""Learner stage: the ring HMM with L states of a compass trace (thesis 6.5-6.7).

Inputs: the TRACE (compass symbols in ``obs``) and the D(l) curve of ``period_search`` (L is the
lag marked ``best``). Step t of the first ``train_steps`` steps is labelled with state t mod L;
transitions are deterministic advance or stay/advance/skip; emissions are counted ("discrete",
Algorithm 3) or von Mises fits ("vonmises", 6.7: centroid directions, common kappa by Dobson's
approximation + Best-Fisher, discretised at bin centres or by exact bin integration).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import polars as pl

from statemerge.algorithms.pomdp import to_table
from statemerge.algorithms.ring_hmm import RingHMM
from statemerge.pipeline import Input, InputError, Json, Param, Table, stage
from statemerge.schemas.model import MODEL, STATE_LABELS
from statemerge.schemas.perimeter import PERIOD_CURVE
from statemerge.schemas.trace import TRACE
from statemerge.stages._perimeter import compass_obs, compass_trace, example_compass_trace
from statemerge.stages._shared import params_of


def _example() -> tuple[dict[str, Any], dict[str, Any]]:
    curve = pl.DataFrame({"lag": np.array([47, 48, 49], np.int32), "D": [0.5, 0.01, 0.5],
                          "best": [False, True, False]})
    return {"trace": example_compass_trace(), "curve": curve}, {"emission": "vonmises"}


@stage(
    name="ring_hmm",
    kind="learner",
    inputs={"trace": Input(TRACE), "curve": Input(PERIOD_CURVE)},
    params=[Param("train_steps", int, default=0, ge=0, doc="use the first N steps (0 = the whole trace)"),
            *params_of(RingHMM, exclude=("period", "n_obs"))],
    outputs={"model": Table(MODEL), "labels": Table(STATE_LABELS), "summary": Json()},
    example=_example,
)
def ring_hmm(trace: pl.DataFrame, curve: pl.DataFrame, *, train_steps: int, transition: str, p_stay: float,
             p_advance: float, p_skip: float, emission: str, exact_bins: bool) -> dict[str, Any]:
    """Ring HMM with L = argmin D(l) states; counted or von Mises emissions (thesis 6.5, 6.7)."""
    o = compass_obs(trace, train_steps, "stage 'ring_hmm', input 'trace'")
    best = curve.filter(pl.col("best"))
    if best.height != 1:
        raise InputError(f"stage 'ring_hmm', input 'curve': expected exactly one row with best = true, "
                         f"found {best.height}")
    L = int(best["lag"][0])
    if L > len(o):
        raise InputError(f"stage 'ring_hmm': period {L} exceeds the {len(o)} training steps")
    if transition == "stochastic" and p_stay + p_advance + p_skip <= 0:
        raise InputError("stage 'ring_hmm': p_stay + p_advance + p_skip must be > 0")
    est = RingHMM(L, transition=transition, p_stay=p_stay, p_advance=p_advance, p_skip=p_skip, emission=emission,
                  exact_bins=exact_bins).fit(compass_trace(o))
    n = len(o)
    labels = pl.DataFrame({"episode": np.zeros(n, np.int32), "step": np.arange(n, dtype=np.int32),
                           "state": est.labels_.astype(np.int32)})
    summary: dict[str, Any] = {"period": L, "n_train": n, "emission": emission, "transition": transition,
                               "zero_emission_entries": int((est.model_.E == 0).sum())}
    if emission == "vonmises":
        summary["kappa"] = float(est.kappa_)
    return {"model": to_table(est.model_), "labels": labels, "summary": summary}
