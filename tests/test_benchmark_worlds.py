"""Benchmark worlds and the exploration sampler (thesis 5.3, issue 4 definitions)."""

import numpy as np
import pytest

from statemerge.algorithms.trace import Trace
from statemerge.datasets.benchmark_worlds import (
    WORLD_NAMES,
    make_world,
    sample_exploration,
)


def nxt(world, a, s1):
    """Thesis-numbered successor (1-based) of 1-based state s1 under action index a."""
    return int(np.argmax(world.model.T[a, s1 - 1])) + 1


def test_fourteen_worlds_are_valid_and_deterministic():
    assert len(WORLD_NAMES) == 14
    for name in WORLD_NAMES:
        w = make_world(name)
        w.model.check()
        assert set(np.unique(w.model.T)) <= {0.0, 1.0}
        assert set(np.unique(w.model.E)) <= {0.0, 1.0}
        # the goal percept is emitted by the goal only (planners rely on it)
        assert [s for s, p in enumerate(w.percepts) if p == w.goal_percept] == [w.goal]
        assert w.model.obs_labels == [str(p) for p in range(1, w.n_percepts + 1)]


def test_easy_hard_harder_transitions():
    e = make_world("easy4_na")
    assert [nxt(e, 0, s) for s in (1, 2, 3)] == [2, 3, 4]
    assert [nxt(e, 1, s) for s in (1, 2, 3)] == [4, 1, 2]
    h = make_world("hard8_na")
    assert [nxt(h, 0, s) for s in range(1, 8)] == list(range(2, 9))
    assert [nxt(h, 1, s) for s in range(1, 8)] == [1] * 7
    hh = make_world("harder4_al")
    assert [nxt(hh, 0, s) for s in (1, 2, 3)] == [2, 1, 4]
    assert [nxt(hh, 1, s) for s in (1, 2, 3)] == [1, 3, 1]
    assert hh.percepts == (1, 1, 2, 3)
    assert make_world("hard8_al").percepts == (1, 1, 2, 3, 4, 5, 6, 7)
    assert make_world("easy8_na").percepts == tuple(range(1, 9))


def test_gold_worlds():
    g6, g12 = make_world("gold6_na"), make_world("gold12_al")
    assert (g6.n_states, g6.n_actions, g6.n_percepts, g6.goal) == (6, 4, 6, 0)
    assert (g12.n_states, g12.n_actions, g12.n_percepts) == (12, 4, 9)
    assert len(set(g6.percepts)) == 6          # fully observable
    assert len(set(g12.percepts)) == 9         # aliased
    # Gold 12: state (r, l) = (r-1)*4 + l; robot in room 2, gold in room 2 is state 6
    assert nxt(g12, 2, 6) == 8                 # grasp -> (2, hand)
    assert nxt(g12, 0, 8) == 12                # clockwise carrying -> (3, hand)
    assert nxt(g12, 3, 12) == 11               # drop in room 3 -> (3, 3)
    assert nxt(g12, 1, 9) == 5                 # counterclockwise from room 3 -> room 2, gold in room 1
    assert nxt(g12, 2, 5) == 5 and nxt(g12, 3, 5) == 5  # grasp/drop that don't apply: no change
    assert nxt(g12, 1, 2) == 10                # ccw from room 1 -> room 3
    # percepts (r, status): state 6 = (2, gold here) -> 3+1; state 8 = (2, hand) -> 6; (1, gold in 2) -> 2
    assert g12.percepts[5] == 4 and g12.percepts[7] == 6 and g12.percepts[1] == 2 and g12.percepts[2] == 2


def test_exploration_trace_protocol():
    w = make_world("easy4_na")
    tr = sample_exploration(w, steps=200, seed=3)
    assert len(tr.obs) == 200 and tr.lengths.sum() == 200
    np.testing.assert_array_equal(tr.obs, np.asarray(w.percepts)[tr.states])
    ends = np.cumsum(tr.lengths) - 1
    starts = np.concatenate([[0], ends[:-1] + 1])
    # every complete episode ends in the goal with no action; restarts are non-goal
    for e in ends[:-1]:
        assert tr.states[e] == w.goal and tr.act[e] == -1
    assert all(tr.states[s] != w.goal for s in starts[1:])
    assert np.all(tr.act[tr.states != w.goal] >= 0)
    # each logged transition follows the world
    for t in Trace(tr.obs, tr.act, tr.lengths).transitions():
        assert w.model.T[tr.act[t], tr.states[t], tr.states[t + 1]] == 1.0
    assert len(tr.lengths) > 5   # Easy 4 reaches the goal often


def test_exploration_is_seeded():
    w = make_world("gold12_al")
    a, b, c = (sample_exploration(w, 200, seed=s) for s in (5, 5, 6))
    for f in ("obs", "act", "lengths", "states"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert not np.array_equal(a.act, c.act)
    with pytest.raises(ValueError):
        sample_exploration(w, 0)


def test_unknown_world():
    with pytest.raises(ValueError):
        make_world("easy5_na")


def test_single_sequence_protocol():
    """The thesis's one sequence: no episode boundary; the goal step carries an action and is followed by a
    restart state (non-goal); every other transition follows the world."""
    w = make_world("easy4_na")
    tr = sample_exploration(w, steps=200, seed=3, protocol="single")
    assert tr.lengths.tolist() == [200] and np.all(tr.act >= 0)
    goal_steps = np.flatnonzero(tr.states == w.goal)
    assert len(goal_steps) > 5
    assert all(tr.states[t + 1] != w.goal for t in goal_steps if t + 1 < 200)
    for t in range(199):
        if tr.states[t] != w.goal:
            assert w.model.T[tr.act[t], tr.states[t], tr.states[t + 1]] == 1.0
    with pytest.raises(ValueError, match="protocol"):
        sample_exploration(w, 10, protocol="forever")
