"""Reference SMTC (Algorithm 1 + maximum spanning tree) on hand-computed examples."""

from __future__ import annotations

import numpy as np
import pytest

from statemerge.algorithms import smtc
from statemerge.algorithms._common import relabel_first_appearance


def _pairs(M: np.ndarray) -> dict[tuple[int, int], int]:
    """Non-zero entries of the lower triangle as {(i, j): value}, i > j."""
    return {(int(i), int(j)): int(M[i, j]) for i, j in zip(*np.nonzero(np.tril(M)))}


# obs 0 1 0 2 0 1, actions all a0, one episode.  By hand (i > j, equal observations only):
#  (2,0): a0 = a0 but next obs 2 != 1 -> contradiction: c = f = 0; b = 0 (j is the first step).
#  (4,0): next obs 1 = 1 -> f = 1, then step 5 has no transition; c = 1, b = 0.
#  (4,2): next obs 1 != 2 -> c = f = 0; backward: a0 = a0 and O[4] = O[2] -> b = 1, then O[3] != O[1].
#  (5,1): no transition after 5 -> c = 1, f = 0; backward: a0 = a0, O[5] = O[1] -> b = 1, then j at start.
OBS = np.array([0, 1, 0, 2, 0, 1])
ACT = np.array([0, 0, 0, 0, 0, -1])
HAND = {"c": {(4, 0): 1, (5, 1): 1},
        "b": {(4, 2): 1, (5, 1): 1},
        "f": {(4, 0): 1},
        "cbf": {(4, 0): 2, (4, 2): 1, (5, 1): 2}}


@pytest.mark.parametrize("variant", sorted(HAND))
def test_algorithm1_worked_example(variant):
    M = smtc.similarity_matrix(OBS, ACT, [6], variant)
    assert M.shape == (6, 6)
    assert np.array_equal(M, M.T) and not np.any(np.diag(M))
    assert _pairs(M) == HAND[variant]


def test_sums_of_letters():
    mats = {v: smtc.similarity_matrix(OBS, ACT, [6], v) for v in smtc.VARIANTS}
    assert np.array_equal(mats["cb"], mats["c"] + mats["b"])
    assert np.array_equal(mats["cf"], mats["c"] + mats["f"])
    assert np.array_equal(mats["bf"], mats["b"] + mats["f"])
    assert np.array_equal(mats["cbf"], mats["c"] + mats["b"] + mats["f"])


def test_episode_boundaries_stop_matching():
    # Same symbols split into two episodes of 3: matching never crosses the boundary, so the
    # contradiction of (2,0) disappears (step 2 ends its episode) and (4,2)'s backward match stops at 3.
    M = smtc.similarity_matrix(OBS, np.array([0, 0, -1, 0, 0, -1]), [3, 3], "cbf")
    assert _pairs(M) == {(2, 0): 1, (4, 0): 2, (4, 2): 2, (5, 1): 2}
    # An action on an episode's last step is not a transition either.
    M2 = smtc.similarity_matrix(OBS, np.array([0, 0, 0, 0, 0, 0]), [3, 3], "cbf")
    assert np.array_equal(M, M2)


def test_tie_break_lowest_index_first():
    # Three isolated steps with the same percept: every pair has c = 1.  Kruskal takes (0,1), (0,2);
    # the last tree edge in the order, (0,2), is the one cut for K = 2.
    obs, act, lengths = [0, 0, 0], [-1, -1, -1], [1, 1, 1]
    assert smtc.spanning_tree_weights(obs, act, lengths, "c", method="reference").tolist() == [1, 1]
    for method in ("reference", "fast"):
        assert smtc.cluster(obs, act, lengths, 2, "c", method=method).tolist() == [0, 0, 1]
        assert smtc.cluster(obs, act, lengths, 1, "c", method=method).tolist() == [0, 0, 0]
        assert smtc.cluster(obs, act, lengths, 3, "c", method=method).tolist() == [0, 1, 2]


def test_weight_zero_level_merges_into_step_zero():
    # Four distinct percepts: all similarities are 0; step 0 absorbs the others in index order.
    obs, act = [0, 1, 2, 3], [0, 0, 0, -1]
    for method in ("reference", "fast"):
        assert smtc.cluster(obs, act, [4], 2, method=method).tolist() == [0, 0, 0, 1]
        assert smtc.cluster(obs, act, [4], 3, method=method).tolist() == [0, 0, 1, 2]


def _ring_trace(n_states: int, n: int, seed: int):
    rng = np.random.default_rng(seed)
    act = rng.integers(0, 2, n)
    s = np.empty(n, dtype=np.int64)
    s[0] = rng.integers(n_states)
    for t in range(1, n):
        s[t] = (s[t - 1] + (1 if act[t - 1] == 0 else -1)) % n_states
    act[-1] = -1
    return s, act


@pytest.mark.parametrize("variant", ["c", "cb", "cf", "cbf"])
@pytest.mark.parametrize("method", ["reference", "fast"])
def test_fully_observable_world_recovered_exactly(variant, method):
    states, act = _ring_trace(6, 240, seed=4)
    obs = (states * 5 + 3) % 6  # a relabelled percept per state: fully observable
    labels = smtc.cluster(obs, act, [240], 6, variant, method=method)
    assert np.array_equal(labels, relabel_first_appearance(states))


def test_bad_inputs():
    with pytest.raises(ValueError, match="variant"):
        smtc.similarity_matrix([0, 1], [0, -1], [2], "x")
    with pytest.raises(ValueError, match="lengths"):
        smtc.cluster([0, 1], [0, -1], [3], 1)
    with pytest.raises(ValueError, match="k must"):
        smtc.cluster([0, 1], [0, -1], [2], 0)
    with pytest.raises(ValueError, match="method"):
        smtc.cluster([0, 1], [0, -1], [2], 1, method="slow")
