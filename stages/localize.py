"""Evaluation stage: self-localization with a learned ring HMM against ground truth (thesis 6.6, 6.8).

Inputs: the model, the training labels (state of each training step), the training run's truth,
and a test trace with its truth. Each learned state is mapped to the circular mean arc length of
the training steps it labels; the test trace is tracked from a uniform belief (reset to uniform on
an impossible observation) for every section start in ``sections`` (offsets from ``test_start``,
each section running to the end of the trace). Per section: resets, time to localize (first step
after which the error stays under ``tol_cm``; ``t_first``: the first step under it), median/mean
error after localization, and the learned period against the true mean loop period of the
training steps.

Two readings of "the median error after localization" are reported, side by side:
``median_err_*`` is over the steps from ``t_localize`` on (the issue's definition: one late
excursion over the tolerance restarts that clock, so the median may cover only the last few
steps of a section); ``median_first_*`` is over every step from the first fix ``t_first`` on, so
later excursions count as errors instead of shortening the window. With a uniform belief the
reported state is state 0, so ``t_first`` is 0 whenever the section happens to start there.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import polars as pl

from statemerge.algorithms.localization import arc_distance, state_arc_map
from statemerge.algorithms.localization import localize as track
from statemerge.algorithms.pomdp import from_table
from statemerge.pipeline import Figure, Input, InputError, Param, Table, stage
from statemerge.schemas.model import MODEL, STATE_LABELS
from statemerge.schemas.perimeter import LOCALIZATION_METRICS, LOCALIZATION_STEPS
from statemerge.schemas.trace import TRACE, TRUTH
from statemerge.stages._perimeter import example_localize_inputs


def _truth_arrays(truth: pl.DataFrame, where: str) -> tuple[np.ndarray, np.ndarray, float]:
    for col in ("arc_m", "unwrapped_arc_m", "perimeter_m"):
        if col not in truth.columns:
            raise InputError(f"{where}: truth needs column '{col}' (a wallfollow_sim truth table)")
    t = truth.sort("step")
    return t["arc_m"].to_numpy(), t["unwrapped_arc_m"].to_numpy(), float(t["perimeter_m"][0])


def _example() -> tuple[dict[str, Any], dict[str, Any]]:
    return example_localize_inputs(), {"test_start": 144, "sections": [0, 20]}


@stage(
    name="localize",
    kind="evaluation",
    inputs={"model": Input(MODEL), "labels": Input(STATE_LABELS), "train_truth": Input(TRUTH),
            "test_trace": Input(TRACE), "test_truth": Input(TRUTH)},
    params=[
        Param("case", str, default="a", doc="name of the test case in the tables (a, b, c, ...)"),
        Param("test_start", int, default=0, ge=0, doc="first step of the test part of test_trace"),
        Param("sections", list, default=[0], doc="section starts (offsets from test_start), thesis 6.8: 0,100,300,800"),
        Param("tol_cm", float, default=30.0, gt=0.0, doc="error tolerance (cm) defining 'localized'"),
    ],
    outputs={"metrics": Table(LOCALIZATION_METRICS), "steps": Table(LOCALIZATION_STEPS), "plot": Figure()},
    example=_example,
)
def localize(model: pl.DataFrame, labels: pl.DataFrame, train_truth: pl.DataFrame, test_trace: pl.DataFrame,
             test_truth: pl.DataFrame, *, case: str, test_start: int, sections: list, tol_cm: float) -> dict:
    """Localization along the perimeter from a uniform belief: error (cm), time to localize, resets."""
    where = "stage 'localize'"
    hmm = from_table(model)
    K = hmm.n_states
    lab = labels.sort("step")["state"].to_numpy().astype(np.int64)
    arc_tr, unw_tr, perim = _truth_arrays(train_truth, f"{where}, input 'train_truth'")
    if len(arc_tr) < len(lab):
        raise InputError(f"{where}: train_truth has {len(arc_tr)} steps, labels {len(lab)}")
    smap = state_arc_map(lab, arc_tr[:len(lab)], K, perim)
    n_tr = len(lab)
    true_period = (n_tr - 1) * perim / (unw_tr[n_tr - 1] - unw_tr[0])
    step_cm = 100.0 * (unw_tr[n_tr - 1] - unw_tr[0]) / (n_tr - 1)
    obs = test_trace.sort("step")["obs"].to_numpy().astype(np.int64)
    arc_te, _, perim_te = _truth_arrays(test_truth, f"{where}, input 'test_truth'")
    if abs(perim_te - perim) > 1e-9 or len(arc_te) != len(obs):
        raise InputError(f"{where}: test_truth does not match the test trace / the training world")
    if not all(isinstance(s, int) and s >= 0 for s in sections):
        raise InputError(f"{where}: sections must be non-negative integers, got {sections!r}")
    rows, steps = [], []
    for s0 in sections:
        a = test_start + s0
        if a >= len(obs):
            raise InputError(f"{where}: section start {a} is past the end of the test trace ({len(obs)} steps)")
        lr = track(hmm, obs[a:], arc_te[a:], smap, perim, tol_cm)
        n = len(obs) - a
        true_state = np.argmin(arc_distance(smap[None, :], arc_te[a:, None], perim), axis=1)
        t_first = lr.t_first
        med_first = None if t_first is None else lr.median_err_first_cm
        rows.append({"case": case, "section": s0, "n_steps": n, "period": K, "true_period": true_period,
                     "period_err_pct": 100.0 * (K / true_period - 1.0), "step_cm": step_cm,
                     "resets": lr.n_resets, "t_localize": lr.t_localize,
                     "t_first": t_first,
                     "median_err_cm": None if lr.t_localize is None else lr.median_err_after_cm,
                     "mean_err_cm": None if lr.t_localize is None else lr.mean_err_after_cm,
                     "median_err_steps": None if lr.t_localize is None else lr.median_err_after_cm / step_cm,
                     "median_first_cm": med_first,
                     "median_first_steps": None if med_first is None else med_first / step_cm,
                     "frac_under_tol": float(np.mean(lr.err_cm < tol_cm))})
        steps.append(pl.DataFrame({"case": [case] * n, "section": np.full(n, s0, np.int32),
                                   "step": np.arange(a, len(obs), dtype=np.int32),
                                   "state": lr.states.astype(np.int32), "true_state": true_state.astype(np.int32),
                                   "est_arc_m": lr.est_arc_m, "true_arc_m": arc_te[a:], "err_cm": lr.err_cm,
                                   "reset": lr.reset}))
    metrics = pl.DataFrame(rows, schema={"case": pl.String, "section": pl.Int32, "n_steps": pl.Int32,
                                         "period": pl.Int32, "true_period": pl.Float64,
                                         "period_err_pct": pl.Float64, "step_cm": pl.Float64,
                                         "resets": pl.Int32, "t_localize": pl.Int32, "t_first": pl.Int32,
                                         "median_err_cm": pl.Float64, "mean_err_cm": pl.Float64,
                                         "median_err_steps": pl.Float64, "median_first_cm": pl.Float64,
                                         "median_first_steps": pl.Float64, "frac_under_tol": pl.Float64})
    steps_df = pl.concat(steps)
    return {"metrics": metrics, "steps": steps_df, "plot": state_plot(steps_df, f"test case {case}")}


def state_plot(steps: pl.DataFrame, title: str):
    """Most likely state (solid) vs the true state (dashed) per section, like Figs. 6.6, 6.12-6.15."""
    from matplotlib.figure import Figure as MplFigure

    secs = steps["section"].unique(maintain_order=True).to_list()
    fig = MplFigure(figsize=(7, 2.2 * len(secs) + 0.4))
    for i, s in enumerate(secs):
        d = steps.filter(pl.col("section") == s)
        ax = fig.add_subplot(len(secs), 1, i + 1)
        x = np.arange(d.height)
        ax.plot(x, d["state"].to_numpy(), lw=1, label="most likely state")
        ax.plot(x, d["true_state"].to_numpy(), "--", lw=1, label="true state")
        r = d["reset"].to_numpy()
        if r.any():
            ax.plot(x[r], d["state"].to_numpy()[r], "rx", ms=4, label="reset")
        ax.set_ylabel("state")
        ax.set_title(f"{title}, section from step {s}", fontsize=9)
        if i == 0:
            ax.legend(fontsize=7, loc="upper right")
    ax.set_xlabel("step")
    fig.tight_layout()
    return fig
