"""Self-localization along a contour with a learned ring HMM, and its metrics (thesis 6.6, 6.8).

Belief tracking starts from a uniform belief and resets to uniform on an observation of zero
probability (the filter of :mod:`statemerge.algorithms.filtering`). Metrics against ground truth:

* each learned state is mapped to the circular mean arc length (m) of the training steps it labels;
* per-step position error = circular distance along the perimeter between the mapped arc of the
  most likely state and the true arc (reported in cm);
* time to localize = the first step after which the error stays under a tolerance;
* the median error after localization, in two readings: over the steps from the time to localize
  on (one late excursion restarts that clock and can leave only the last few steps), and over
  every step from the first fix (the first step under the tolerance) on;
* the number of resets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from statemerge.algorithms.filtering import filter_beliefs
from statemerge.algorithms.pomdp import POMDP

__all__ = ["LocalizationResult", "arc_distance", "localize", "state_arc_map", "time_to_localize"]


def state_arc_map(labels: np.ndarray, arc_m: np.ndarray, n_states: int, perimeter_m: float) -> np.ndarray:
    """Circular mean arc position (m, in [0, P)) of the training steps of each state, shape (n_states,).

    A state without steps gets NaN.
    """
    ang = 2.0 * np.pi * np.asarray(arc_m, dtype=float) / perimeter_m
    labels = np.asarray(labels, dtype=np.int64)
    cx = np.bincount(labels, weights=np.cos(ang), minlength=n_states)
    cy = np.bincount(labels, weights=np.sin(ang), minlength=n_states)
    cnt = np.bincount(labels, minlength=n_states)
    out = np.mod(np.arctan2(cy, cx), 2.0 * np.pi) * perimeter_m / (2.0 * np.pi)
    return np.where(cnt > 0, out, np.nan)


def arc_distance(a: np.ndarray, b: np.ndarray, perimeter_m: float) -> np.ndarray:
    """Circular distance (m) along a closed contour of length ``perimeter_m``."""
    d = np.abs(np.asarray(a) - np.asarray(b)) % perimeter_m
    return np.minimum(d, perimeter_m - d)


def time_to_localize(err: np.ndarray, tol: float) -> int | None:
    """First step t such that err[t:] < tol throughout; None if the last error is not under tol."""
    err = np.asarray(err)
    bad = np.flatnonzero(~(err < tol))
    if bad.size == 0:
        return 0
    t = int(bad[-1]) + 1
    return t if t < len(err) else None


@dataclass
class LocalizationResult:
    """Per-step most likely state, its mapped arc (m), the error (cm), resets, and summaries."""

    states: np.ndarray
    est_arc_m: np.ndarray
    err_cm: np.ndarray
    reset: np.ndarray
    n_resets: int
    t_localize: int | None
    median_err_after_cm: float
    mean_err_after_cm: float
    t_first: int | None = None              # first step with the error under the tolerance
    median_err_first_cm: float = float("nan")   # median over steps t_first.. (NaN if never under it)


def localize(model: POMDP, obs: np.ndarray, true_arc_m: np.ndarray, state_arc_m: np.ndarray,
             perimeter_m: float, tol_cm: float) -> LocalizationResult:
    """Track the belief over one test trace ``obs`` (N,) from uniform and score it against the truth.

    ``state_arc_m`` (K,) from :func:`state_arc_map`. The median/mean error "after localization" are
    over steps from the time to localize on (NaN if it never localizes); ``median_err_first_cm`` is
    over the steps from the first fix on.
    """
    fr = filter_beliefs(model, None, np.asarray(obs, dtype=np.int64), reset="uniform")
    est = state_arc_m[fr.states]
    err = 100.0 * arc_distance(est, true_arc_m, perimeter_m)
    tl = time_to_localize(err, tol_cm)
    after = err[tl:] if tl is not None else np.array([])
    under = err < tol_cm
    tf = int(np.argmax(under)) if under.any() else None
    return LocalizationResult(
        states=fr.states, est_arc_m=est, err_cm=err, reset=fr.reset, n_resets=fr.n_resets, t_localize=tl,
        median_err_after_cm=float(np.median(after)) if after.size else float("nan"),
        mean_err_after_cm=float(np.mean(after)) if after.size else float("nan"),
        t_first=tf, median_err_first_cm=float(np.median(err[tf:])) if tf is not None else float("nan"),
    )
