"""Baseline "learners" that expose luck: a model that knows nothing, and a model with no hidden state.

* :class:`Uninformed` -- uniform T, E and pi over ``n_states`` states (every (s, a) experienced), with the
  trace's labels, so it is planned with and evaluated exactly like a learned model. Under random tie-breaking
  its planners act at random; any learned cell that does not beat it significantly shows no learning.
* :class:`PerceptAsState` -- one state per percept seen, transitions counted from the trace (labels = the
  percepts themselves): the best a learner can do without inferring hidden state. Where a state-aggregation
  learner beats it, it has learned hidden state.
* :class:`IOAlergia` -- a public peer: AALpy's passive MDP learner (IOAlergia, ``run_Alergia`` with
  ``automaton_type="mdp"``) on the same trace, converted to our POMDP. Needs the optional extra
  ``pip install statemerge[peers]``.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from statemerge.algorithms._validation import Interval
from statemerge.algorithms.base import Learner
from statemerge.algorithms.counting import estimate_by_counting
from statemerge.algorithms.pomdp import POMDP
from statemerge.algorithms.trace import Trace, TraceError

__all__ = ["Uninformed", "PerceptAsState", "IOAlergia", "mdp_to_pomdp", "alergia_data"]


class Uninformed(Learner):
    """Uniform T, E and pi: a model that has learned nothing from the trace but its sizes and labels.

    Parameters
    ----------
    n_states : int
        Number of states (any value gives the same uniform beliefs; use the learners' K).
    """

    _parameter_constraints = {"n_states": [Interval(int, 1, None)]}

    def __init__(self, n_states: int = 4) -> None:
        self.n_states = n_states

    def _fit(self, trace: Trace) -> None:
        S, A, O = self.n_states, trace.n_actions, trace.n_obs
        self.model_ = POMDP(T=np.full((A, S, S), 1.0 / S), E=np.full((S, O), 1.0 / O), pi=np.full(S, 1.0 / S),
                            experienced=np.ones((A, S), dtype=bool))


class PerceptAsState(Learner):
    """One state per observation symbol, T counted from the trace: no hidden state at all.

    Parameters
    ----------
    smoothing : float
        Pseudo-count added to every T/E/pi entry (0: unseen (s, a) rows stay empty).

    After ``fit``: ``labels_`` (N,) = the observation symbols; ``model_`` with S = the trace's ``n_obs``.
    """

    _n_states_param = None
    _parameter_constraints = {"smoothing": [Interval(float, 0.0, None)]}

    def __init__(self, *, smoothing: float = 0.0) -> None:
        self.smoothing = smoothing

    def _fit(self, trace: Trace) -> None:
        self.labels_ = trace.obs.copy()
        self.model_ = estimate_by_counting(self.labels_, trace.obs, trace.act, trace.lengths, trace.n_obs,
                                           trace.n_obs, trace.n_actions, smoothing=self.smoothing)


#: AALpy symbols: the initial output of every sequence and the input that leads to the first percept
#: (IOAlergia requires every sequence to start with the same output)
_INIT, _START = "__init__", "__start__"


def alergia_data(trace: Trace) -> list[list[Any]]:
    """The trace as IOAlergia's MDP data: per episode ``[INIT, (START, o0), (a0, o1), (a1, o2), ...]``.

    Observations are ``"o<index>"``, actions ``"i<index>"`` (strings, so AALpy never compares mixed types).
    """
    data: list[list[Any]] = []
    t = 0
    for L in trace.lengths:
        seq: list[Any] = [_INIT, (_START, f"o{int(trace.obs[t])}")]
        for k in range(t + 1, t + int(L)):
            seq.append((f"i{int(trace.act[k - 1])}", f"o{int(trace.obs[k])}"))
        data.append(seq)
        t += int(L)
    return data


def mdp_to_pomdp(mdp: Any, n_obs: int, n_actions: int) -> tuple[POMDP, dict[Any, int]]:
    """An AALpy MDP learned from :func:`alergia_data` as a POMDP, and the map AALpy state -> state index.

    Every MDP state but the initial one (output INIT) becomes a state emitting its output with probability 1;
    ``T[a, s]`` is its distribution under input ``i<a>`` (rows it never took stay empty: unexperienced), and
    ``pi`` is the initial state's distribution under START (where episodes start).
    """
    states = [q for q in mdp.states if q.output != _INIT]
    index = {q: i for i, q in enumerate(states)}
    S = len(states)
    T = np.zeros((n_actions, S, S))
    E = np.zeros((S, n_obs))
    for q, i in index.items():
        E[i, int(str(q.output)[1:])] = 1.0
        for inp, succ in q.transitions.items():
            a = int(str(inp)[1:])
            for q2, p in succ:
                T[a, i, index[q2]] += float(p)
    pi = np.zeros(S)
    for q2, p in mdp.initial_state.transitions.get(_START, []):
        pi[index[q2]] += float(p)
    # AALpy rounds the probabilities it reports; renormalise the rows it gives
    rows = T.sum(axis=2, keepdims=True)
    T = np.where(rows > 0, T / np.where(rows > 0, rows, 1.0), 0.0)
    return POMDP(T=T, E=E, pi=pi / pi.sum(), experienced=rows[..., 0] > 0), index


class IOAlergia(Learner):
    """AALpy's IOAlergia (passive learning of a deterministic-output MDP by state merging), as a POMDP.

    Parameters
    ----------
    eps : float
        Hoeffding-test confidence of IOAlergia's compatibility check (AALpy's default 0.05); smaller merges more.

    Each episode is one sequence (see :func:`alergia_data`). After ``fit``: ``model_`` (one state per IOAlergia
    state, each emitting a single percept), ``labels_`` (N,) the state IOAlergia's automaton is in at every
    step. Needs AALpy (``pip install statemerge[peers]``).
    """

    _n_states_param = None
    _requires: ClassVar[tuple[str, ...]] = ("aalpy",)
    _parameter_constraints = {"eps": [Interval(float, 0.0, None, "neither")]}

    def __init__(self, *, eps: float = 0.05) -> None:
        self.eps = eps

    def _fit(self, trace: Trace) -> None:
        if not trace.is_discrete:
            raise TraceError("IOAlergia: needs discrete observation symbols")
        try:
            from aalpy.learning_algs import run_Alergia
        except ImportError:  # pragma: no cover - depends on the environment
            raise ImportError("IOAlergia needs AALpy: pip install 'statemerge[peers]'") from None
        mdp = run_Alergia(alergia_data(trace), automaton_type="mdp", eps=float(self.eps), print_info=False)
        model, index = mdp_to_pomdp(mdp, trace.n_obs, trace.n_actions)
        labels = np.empty(trace.n_steps, dtype=np.int64)
        t = 0
        for L in trace.lengths:  # the automaton's path: its successor is determined by (input, output)
            q, inp = mdp.initial_state, _START
            for k in range(t, t + int(L)):
                out = f"o{int(trace.obs[k])}"
                q = next(q2 for q2, _ in q.transitions[inp] if q2.output == out)
                labels[k] = index[q]
                inp = f"i{int(trace.act[k])}"
            t += int(L)
        self.model_ = model
        self.labels_ = labels
