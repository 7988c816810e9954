"""Von Mises estimators against scipy.stats.vonmises fits; Dobson, Best-Fisher, discretisation."""

import numpy as np
import pytest
from scipy import stats

from statemerge.algorithms.vonmises import (
    best_fisher,
    discretize,
    dobson_kappa,
    fit_common,
    fit_common_angles,
    mean_direction,
    ml_kappa,
)


@pytest.mark.parametrize("kappa, loc", [(0.8, 2.0), (2.5, -1.0), (12.0, 0.3)])
def test_estimators_match_scipy_fit_on_large_samples(kappa, loc):
    x = stats.vonmises.rvs(kappa, loc=loc, size=100_000, random_state=np.random.default_rng(1))
    k_fit, loc_fit, _ = stats.vonmises.fit(x, fscale=1)
    mu, A = mean_direction(x)
    assert np.angle(np.exp(1j * (mu - loc_fit))) == pytest.approx(0.0, abs=1e-6)
    assert ml_kappa(A) == pytest.approx(k_fit, rel=1e-4)
    # Dobson's approximation is within 3.52 % of the ML estimate
    assert abs(dobson_kappa(A) / k_fit - 1.0) < 0.0352
    assert abs(k_fit / kappa - 1.0) < 0.05


def test_dobson_bound_over_the_range():
    # the quoted 3.52 % bound holds up to A ~ 0.988 (kappa ~ 40); above it the error grows (4.4 % at 0.999)
    A = np.linspace(0.01, 0.985, 196)
    ml = np.array([ml_kappa(a) for a in A])
    assert np.all(np.abs(dobson_kappa(A) / ml - 1.0) < 0.0352)
    assert abs(dobson_kappa(0.999) / ml_kappa(0.999) - 1.0) > 0.0352


def test_best_fisher_factor():
    assert best_fisher(10.0, 5) == pytest.approx(10.0 * 64 / 130)
    assert best_fisher(3.0, 10_000) == pytest.approx(3.0, rel=1e-3)


def test_common_kappa_from_rotated_residuals():
    rng = np.random.default_rng(2)
    locs = np.array([0.5, 2.0, -2.5, 3.1])
    labels = rng.integers(0, 4, 80_000)
    x = stats.vonmises.rvs(4.0, loc=locs[labels], random_state=rng)
    mu, kappa = fit_common_angles(x, labels, 4, correct=False, exact_kappa=True)
    assert np.allclose(np.angle(np.exp(1j * (mu - locs))), 0.0, atol=0.02)
    k_fit, _, _ = stats.vonmises.fit(np.angle(np.exp(1j * (x - mu[labels]))), fscale=1)
    assert kappa == pytest.approx(k_fit, rel=1e-3)
    # per-state scipy fits agree with the centroid directions
    for s in range(4):
        _, loc_s, _ = stats.vonmises.fit(x[labels == s], fscale=1)
        assert np.angle(np.exp(1j * (mu[s] - loc_s))) == pytest.approx(0.0, abs=1e-6)


def test_fit_on_compass_symbols():
    # state 0 sees N, N, NE, NW (centroid north); state 1 sees E, E, E, SE
    obs = np.array([0, 0, 1, 7, 2, 2, 2, 3])
    lab = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    mu, kappa = fit_common(obs, lab, 2)
    assert mu[0] == pytest.approx(0.0, abs=1e-12)
    assert 0 < mu[1] - np.pi / 2 < np.pi / 8
    assert kappa > 0


def test_discretize_centres_and_exact_bins():
    mu = np.array([0.0, 1.0, -2.9])
    for kappa in (0.5, 3.0, 40.0):
        E = discretize(mu, kappa)
        assert np.allclose(E.sum(axis=1), 1.0) and np.all(E > 0)
        assert E[0].argmax() == 0
        # exact bin integration = differences of the scipy CDF (bins taken relative to mu)
        Ex = discretize(mu, kappa, exact=True)
        w = np.pi / 4
        for i, m in enumerate(mu):
            c = np.arange(8) * w
            lo = np.angle(np.exp(1j * (c - w / 2 - m)))
            hi = lo + w
            p = stats.vonmises.cdf(np.minimum(hi, np.pi), kappa) - stats.vonmises.cdf(lo, kappa)
            over = hi > np.pi   # a bin straddling mu + pi wraps around
            p[over] += stats.vonmises.cdf(hi[over] - 2 * np.pi, kappa) - stats.vonmises.cdf(-np.pi, kappa)
            assert np.allclose(Ex[i], p / p.sum(), atol=1e-9)
    # for a flat distribution, centre evaluation and exact integration coincide
    assert np.allclose(discretize(mu, 1e-9), discretize(mu, 1e-9, exact=True))


def test_huge_kappa_does_not_overflow():
    E = discretize(np.array([0.0]), 1e6)
    assert np.isfinite(E).all() and E[0, 0] == pytest.approx(1.0)
