"""SGA: projection onto the simplex, likelihood ascent, and BW vs SGA on the thesis's 4.3 HMM."""

from __future__ import annotations

import numpy as np
import pytest

from statemerge.algorithms.baum_welch import baum_welch, log_likelihood
from statemerge.algorithms.pomdp import POMDP
from statemerge.algorithms.sga import project_simplex, sga


def test_projection_known_answers():
    P = project_simplex(np.array([[0.5, 0.6, -0.1], [2.0, 0.0, 0.0], [0.2, 0.3, 0.5], [1.0, 1.0, 1.0]]))
    np.testing.assert_allclose(P, [[0.45, 0.55, 0.0], [1, 0, 0], [0.2, 0.3, 0.5], [1 / 3, 1 / 3, 1 / 3]])


def test_projection_is_nearest_simplex_point():
    rng = np.random.default_rng(0)
    V = rng.normal(size=(50, 5))
    P = project_simplex(V)
    assert np.all(P >= 0)
    np.testing.assert_allclose(P.sum(axis=1), 1.0, atol=1e-12)
    # No random simplex point is closer than the projection.
    Q = rng.dirichlet(np.ones(5), size=(2000,))
    for v, p in zip(V[:10], P[:10]):
        assert np.linalg.norm(v - p) <= np.min(np.linalg.norm(Q - v, axis=1)) + 1e-12


def _hmm_trace(rng, n, p_switch=0.99, p_obs=0.99):
    """The two-state HMM of thesis 4.3, sampled logically."""
    s = rng.integers(2)
    obs = np.empty(n, dtype=np.int64)
    for t in range(n):
        obs[t] = s if rng.random() < p_obs else 1 - s
        if rng.random() < p_switch:
            s = 1 - s
    return obs


@pytest.mark.parametrize("seed", range(3))
def test_sga_increases_likelihood_and_stays_on_simplex(seed):
    rng = np.random.default_rng(seed)
    obs = rng.integers(0, 3, 300)
    act = rng.integers(0, 2, 300)
    act[99] = -1
    res = sga(obs, act, [100, 200], 3, eta=0.05, max_iter=40, tol=0.0, seed=seed)
    h = res.history
    assert np.all(np.diff(h) > 0)
    assert h[-1] > h[0] + 1.0
    m = res.model
    assert np.all(m.T >= 0) and np.all(m.E >= 0) and np.all(m.pi >= 0)
    np.testing.assert_allclose(m.T.sum(axis=2), 1.0, atol=1e-12)
    np.testing.assert_allclose(m.E.sum(axis=1), 1.0, atol=1e-12)
    assert m.pi.sum() == pytest.approx(1.0, abs=1e-12)


def test_bw_beats_sga_on_thesis_hmm_same_init():
    """4.3: true emissions given and fixed, transitions learned from the same initial values."""
    rng = np.random.default_rng(4)
    obs = _hmm_trace(rng, 500)
    E = np.array([[0.99, 0.01], [0.01, 0.99]])
    init = POMDP(T=np.array([[[0.6, 0.4], [0.3, 0.7]]]), E=E, pi=np.array([0.5, 0.5]))
    kw = dict(init=init, fit_emissions=False, fit_pi=False, max_iter=10, tol=0.0)
    bw = baum_welch(obs, None, None, 2, **kw)
    sg = sga(obs, None, None, 2, eta=0.05, **kw)
    assert bw.history[0] == pytest.approx(sg.history[0], rel=1e-12)  # same start
    assert bw.history[-1] > sg.history[-1]
    np.testing.assert_array_equal(sg.model.E, E)
    # BW recovers the near-deterministic switching of the true HMM (0.99).
    assert bw.model.T[0, 0, 1] > 0.95 and bw.model.T[0, 1, 0] > 0.95


def test_step_to_impossible_model_is_undone():
    """A huge learning rate makes the projection zero entries the trace needs; SGA must undo it."""
    rng = np.random.default_rng(0)
    states = np.cumsum(rng.integers(0, 2, 200)) % 4  # a ring walked with random stay/advance
    obs = states.copy()
    act = np.zeros(200, dtype=np.int64)
    act[-1] = -1
    res = sga(obs, act, None, 4, eta=50.0, n_restarts=3, max_iter=50, seed=1)
    assert all(np.all(np.isfinite(h)) for h in res.histories)
    assert np.isfinite(log_likelihood(res.model, obs, act, None))


def test_fully_observable_converges_to_counts():
    """With identity emissions fixed, log L = sum log T over the transitions (concave): projected
    ascent must reach its maximiser, the counting estimate."""
    rng = np.random.default_rng(8)
    K, A = 3, 2
    states = rng.integers(0, K, 300)
    act = rng.integers(0, A, 300)
    act[-1] = -1
    init = POMDP(T=np.full((A, K, K), 1.0 / K), E=np.eye(K), pi=np.full(K, 1.0 / K))
    res = sga(states, act, None, K, init=init, fit_emissions=False, fit_pi=False, eta=0.05, max_iter=3000,
              tol=1e-12)
    counts = np.zeros((A, K, K))
    np.add.at(counts, (act[:-1], states[:-1], states[1:]), 1.0)
    np.testing.assert_allclose(res.model.T, counts / counts.sum(axis=2, keepdims=True), atol=2e-3)
