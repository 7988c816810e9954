"""Baseline "learners" that expose luck: a model that knows nothing, and a model with no hidden state.

* :class:`Uninformed` -- uniform T, E and pi over ``n_states`` states (every (s, a) experienced), with the
  trace's labels, so it is planned with and evaluated exactly like a learned model. Under random tie-breaking
  its planners act at random; any learned cell that does not beat it significantly shows no learning.
* :class:`PerceptAsState` -- one state per percept seen, transitions counted from the trace (labels = the
  percepts themselves): the best a learner can do without inferring hidden state. Where a state-aggregation
  learner beats it, it has learned hidden state.
"""

from __future__ import annotations

import numpy as np

from statemerge.algorithms._validation import Interval
from statemerge.algorithms.base import Learner
from statemerge.algorithms.counting import estimate_by_counting
from statemerge.algorithms.pomdp import POMDP
from statemerge.algorithms.trace import Trace

__all__ = ["Uninformed", "PerceptAsState"]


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
