"""Estimation by counting: a hand-labelled trace with known T, E, pi."""

from __future__ import annotations

import numpy as np
import pytest

from statemerge.algorithms.counting import estimate_by_counting

# two episodes; labels 0 1 0 1 | 2 0 ; actions a0 a0 a1 -1 | a0 -1
LABELS = [0, 1, 0, 1, 2, 0]
OBS = [0, 1, 0, 1, 1, 0]
ACT = [0, 0, 1, -1, 0, -1]
LENGTHS = [4, 2]


def test_counts_by_hand():
    m = estimate_by_counting(LABELS, OBS, ACT, LENGTHS, n_states=3, n_obs=2, n_actions=2)
    m.check()
    # transitions: 0-a0->1, 1-a0->0, 0-a1->1, 2-a0->0 (none across the episode boundary)
    T = np.zeros((2, 3, 3))
    T[0, 0, 1] = T[0, 1, 0] = T[1, 0, 1] = T[0, 2, 0] = 1.0
    assert np.array_equal(m.T, T)
    assert m.experienced.tolist() == [[True, True, True], [True, False, False]]
    assert np.allclose(m.E, [[1, 0], [0, 1], [0, 1]])
    assert np.allclose(m.pi, [0.5, 0, 0.5])


def test_frequencies_and_smoothing():
    labels = [0, 0, 0, 0, 0]
    obs = [0, 0, 1, 0, 0]
    act = [0, 0, 0, 1, -1]
    m = estimate_by_counting(labels, obs, act, [5], 2, 2, 2)
    assert m.T[0, 0].tolist() == [1.0, 0.0] and m.E[0].tolist() == [0.8, 0.2]
    assert not m.experienced[0, 1] and not m.T[0, 1].any()  # state 1 never seen: empty rows
    assert m.E[1].tolist() == [0.5, 0.5]  # ... and a uniform emission row
    m.check()
    s = estimate_by_counting(labels, obs, act, [5], 2, 2, 2, smoothing=1.0)
    s.check()
    assert s.experienced.all()
    assert np.allclose(s.T[0, 0], [4 / 5, 1 / 5]) and np.allclose(s.T[1, 1], [0.5, 0.5])
    assert np.allclose(s.E[0], [5 / 7, 2 / 7])


def test_bad_inputs():
    with pytest.raises(ValueError):
        estimate_by_counting([0, 3], [0, 0], [0, -1], [2], 2, 1, 1)
    with pytest.raises(ValueError):
        estimate_by_counting([0, 1], [0, 0], [0, -1], [3], 2, 1, 1)
    with pytest.raises(ValueError):
        estimate_by_counting([0, 1], [0, 0], [0, -1], [2], 2, 1, 1, smoothing=-1)
