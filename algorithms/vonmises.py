"""Von Mises emission estimation for compass symbols (thesis 6.7).

Angles are in radians; a compass symbol o (0..n_bins-1) stands for the angle o * 2 pi / n_bins
(theta_j = o_j pi / 4 for 8 directions). Estimators:

* preferred direction mu: the angle of the centroid of the unit vectors (atan2(ybar, xbar));
* kappa: the ML equation I1(k)/I0(k) = A, A = the centroid length; approximated by Dobson's formula
  (1.28 - 0.53 A^2) tan(pi A / 2) (within 3.52 % of the ML estimate as the thesis quotes; we measure
  that this holds for A <= 0.988, i.e. kappa <~ 40, and the error reaches 4.4 % at A = 0.999 -- the
  exact root is available as ``exact_kappa``), optionally corrected by
  Best and Fisher's factor (n-1)^3 / (n^3 + n), both as written in the thesis;
* a common kappa for all states from the residuals rotated by each state's own mu.
"""

from __future__ import annotations

import numpy as np
from scipy import optimize, special

__all__ = ["best_fisher", "discretize", "dobson_kappa", "fit_common", "fit_common_angles", "mean_direction", "ml_kappa",
           "symbol_angles", "vonmises_emissions"]

#: A is clipped below 1 so that a perfectly concentrated sample gives a huge but finite kappa.
_A_MAX = 1.0 - 1e-9


def symbol_angles(obs: np.ndarray, n_bins: int = 8) -> np.ndarray:
    """Angle (rad) of each symbol: o * 2 pi / n_bins."""
    return np.asarray(obs, dtype=float) * (2.0 * np.pi / n_bins)


def mean_direction(theta: np.ndarray) -> tuple[float, float]:
    """(mu, A): the direction (rad, in (-pi, pi]) and length of the centroid of unit vectors."""
    theta = np.asarray(theta, dtype=float)
    x, y = np.cos(theta).mean(), np.sin(theta).mean()
    return float(np.arctan2(y, x)), float(np.hypot(x, y))


def dobson_kappa(A: float | np.ndarray) -> float | np.ndarray:
    """Dobson's approximation of the ML concentration from the mean resultant length A in [0, 1)."""
    A = np.minimum(np.asarray(A, dtype=float), _A_MAX)
    k = (1.28 - 0.53 * A ** 2) * np.tan(np.pi * A / 2.0)
    return float(k) if k.ndim == 0 else k


def ml_kappa(A: float) -> float:
    """The exact ML concentration: the root of I1(k)/I0(k) = A (scaled Bessel functions)."""
    A = float(min(A, _A_MAX))
    if A <= 0:
        return 0.0
    f = lambda k: special.i1e(k) / special.i0e(k) - A
    hi = 1.0
    while f(hi) < 0:
        hi *= 2.0
    return float(optimize.brentq(f, 0.0, hi, xtol=1e-12, rtol=1e-14))


def best_fisher(kappa: float, n: int) -> float:
    """Best-Fisher bias correction of a kappa estimated from n samples: (n-1)^3 / (n^3 + n) * kappa."""
    return float(kappa * (n - 1) ** 3 / (n ** 3 + n))


def fit_common(obs: np.ndarray, labels: np.ndarray, n_states: int, n_bins: int = 8,
               correct: bool = True, exact_kappa: bool = False) -> tuple[np.ndarray, float]:
    """:func:`fit_common_angles` of compass symbols (angle o * 2 pi / n_bins)."""
    return fit_common_angles(symbol_angles(obs, n_bins), labels, n_states, correct, exact_kappa)


def fit_common_angles(theta: np.ndarray, labels: np.ndarray, n_states: int, correct: bool = True,
                      exact_kappa: bool = False) -> tuple[np.ndarray, float]:
    """Per-state preferred directions mu (n_states,) and the common concentration kappa.

    ``labels[t]`` is the state of step t. mu_i is the centroid angle of state i's samples (0 for a
    state without samples); kappa comes from the centroid of all samples rotated by their state's
    mu (Dobson's approximation, or the exact ML root with ``exact_kappa``), Best-Fisher corrected
    with n = the total number of samples when ``correct``.
    """
    th = np.asarray(theta, dtype=float)
    labels = np.asarray(labels, dtype=np.int64)
    cx = np.bincount(labels, weights=np.cos(th), minlength=n_states)
    cy = np.bincount(labels, weights=np.sin(th), minlength=n_states)
    mu = np.arctan2(cy, cx)  # atan2 of the sums = atan2 of the means
    # rotate each sample by its state's mu: the residual angle theta - mu
    res = th - mu[labels]
    _, A = mean_direction(res)
    kappa = ml_kappa(A) if exact_kappa else float(dobson_kappa(A))
    if correct:
        kappa = best_fisher(kappa, len(th))
    return mu, max(kappa, 0.0)


def discretize(mu: np.ndarray, kappa: float, n_bins: int = 8, exact: bool = False,
               n_nodes: int = 32) -> np.ndarray:
    """Emission table E (len(mu), n_bins) of von Mises(mu_i, kappa) over the compass bins.

    Default (thesis): the pdf at each bin centre, normalised per row. ``exact``: the integral of the
    pdf over each bin [c - w/2, c + w/2] (Gauss-Legendre with ``n_nodes`` nodes per bin; the
    integrand is smooth so this is exact to rounding), normalised per row.
    """
    mu = np.atleast_1d(np.asarray(mu, dtype=float))
    w = 2.0 * np.pi / n_bins
    centres = np.arange(n_bins) * w
    if not exact:
        # exp(kappa (cos - 1)) avoids overflow for large kappa; the constant cancels on normalising
        P = np.exp(kappa * (np.cos(centres[None, :] - mu[:, None]) - 1.0))
    else:
        x, wt = np.polynomial.legendre.leggauss(n_nodes)
        ang = centres[:, None] + 0.5 * w * x[None, :]        # (n_bins, n_nodes)
        f = np.exp(kappa * (np.cos(ang[None] - mu[:, None, None]) - 1.0))
        P = 0.5 * w * (f * wt[None, None, :]).sum(-1)
    return P / P.sum(axis=1, keepdims=True)


def vonmises_emissions(obs: np.ndarray, labels: np.ndarray, n_states: int, n_bins: int = 8,
                       exact: bool = False, correct: bool = True) -> tuple[np.ndarray, np.ndarray, float]:
    """(E, mu, kappa): the discretised von Mises emission table of a labelled compass trace."""
    mu, kappa = fit_common(obs, labels, n_states, n_bins, correct=correct)
    return discretize(mu, kappa, n_bins, exact=exact), mu, kappa
