"""The baselines of the benchmark tables: IOAlergia's conversion recovers the true model of a fully observable
world, percept-as-state equals counting on the true states there, and the uninformed model is uniform."""

import numpy as np
import pytest

from statemerge.algorithms.baselines import PerceptAsState, Uninformed, alergia_data
from statemerge.algorithms.counting import Counting
from statemerge.algorithms.trace import Trace
from statemerge.datasets.benchmark_worlds import make_world, sample_exploration


def _trace(name: str, steps: int, seed: int = 0) -> tuple[Trace, np.ndarray]:
    w = make_world(name)
    tr = sample_exploration(w, steps=steps, seed=seed)
    return Trace(tr.obs - 1, tr.act, tr.lengths, n_obs=w.n_percepts, n_actions=w.n_actions,
                 obs_labels=w.model.obs_labels, action_labels=w.model.action_labels), tr.states


def test_alergia_data_format():
    tr = Trace([0, 1, 2, 1, 0], [1, 0, -1, 0, -1], [3, 2], n_obs=3, n_actions=2)
    assert alergia_data(tr) == [["__init__", ("__start__", "o0"), ("i1", "o1"), ("i0", "o2")],
                                ["__init__", ("__start__", "o1"), ("i0", "o0")]]


@pytest.mark.parametrize("name", ["easy4_na", "gold6_na", "harder8_na"])
def test_ioalergia_recovers_the_true_model_of_a_fully_observable_world(name):
    """Deterministic and fully observable: IOAlergia must find one state per percept, and the converted POMDP
    must be the world's true model on every experienced (state, action) and its E exactly."""
    pytest.importorskip("aalpy")
    from statemerge.algorithms.baselines import IOAlergia

    w = make_world(name)
    trace, states = _trace(name, 3000)
    est = IOAlergia().fit(trace)
    m = est.model_
    m.check()
    # each learned state emits one percept; map it to the true state emitting that percept
    perc = np.argmax(m.E, axis=1)
    true_of = np.array([w.percepts.index(int(p) + 1) for p in perc])
    assert sorted(true_of.tolist()) == list(range(w.n_states))          # a bijection: one state per percept
    np.testing.assert_array_equal(m.E, w.model.E[true_of])
    X = m.experienced
    assert X.sum() >= w.n_actions * (w.n_states - 1)                     # every non-goal pair seen
    for a, s in zip(*np.nonzero(X)):
        np.testing.assert_allclose(m.T[a, s], w.model.T[a, true_of[s]][true_of], atol=1e-12)
    np.testing.assert_array_equal(true_of[est.labels_], states)          # the automaton tracks the true state


def test_percept_as_state_is_the_counted_true_model_when_fully_observable():
    trace, states = _trace("easy8_na", 400, seed=2)
    pas = PerceptAsState().fit(trace).model_
    oracle = Counting(8).fit(trace, states).model_
    for attr in ("T", "E", "pi", "experienced"):   # percept p <-> true state p-1 in the NA worlds
        np.testing.assert_array_equal(getattr(pas, attr), getattr(oracle, attr))


def test_uninformed_is_uniform_with_the_traces_labels():
    trace, _ = _trace("gold12_al", 100)
    m = Uninformed(n_states=12).fit(trace).model_
    assert np.all(m.T == 1 / 12) and np.all(m.E == 1 / 9) and m.experienced.all()
    assert m.obs_labels == list(trace.obs_labels) and m.action_labels == ["a1", "a2", "a3", "a4"]
