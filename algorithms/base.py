"""Base classes of the public API: estimators with ``fit``, trailing-underscore results, checked params.

In the style of scikit-learn and hmmlearn:

* ``__init__`` only stores its keyword arguments (so ``get_params``/``set_params``/``clone`` work);
* ``fit(trace)`` validates the parameters against ``_parameter_constraints`` (one place, see
  :mod:`statemerge.algorithms._validation`), converts the trace with :func:`~statemerge.algorithms.trace.as_trace`,
  checks the parameters against the data (:meth:`Learner._check_data`), calls the named hook
  :meth:`Learner._fit` and returns ``self``;
* results end in an underscore: ``model_`` (a :class:`~statemerge.algorithms.pomdp.POMDP` carrying the
  trace's labels), ``labels_`` (the state of every step) where the learner assigns one, ``n_iter_`` and
  ``history_`` where it iterates.

Every learner also has ``score(trace)`` (log-likelihood, nats) and ``predict(trace)`` (the filtered most
likely state of every step). :func:`statemerge.algorithms.checks.check_learner` runs the shared contract over
any learner class.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar, Self

import numpy as np
from sklearn.base import BaseEstimator

from statemerge.algorithms._validation import validate_parameter_constraints
from statemerge.algorithms.pomdp import POMDP
from statemerge.algorithms.trace import Trace, TraceError, as_trace

__all__ = ["Estimator", "Learner", "NotFittedError"]


class NotFittedError(RuntimeError, AttributeError):
    """An estimator used before ``fit``."""


class Estimator(BaseEstimator):
    """``get_params``/``set_params``/``repr`` from scikit-learn, plus the constraint check."""

    #: parameter name -> list of constraints (Interval, Options, a type, None, ...); see _validation.
    _parameter_constraints: ClassVar[dict[str, list[Any]]] = {}

    def _check_params(self) -> None:
        """Raise InvalidParameterError (one line) unless every parameter meets its declared constraints."""
        validate_parameter_constraints(self._parameter_constraints, self.get_params(deep=False),
                                       type(self).__name__)

    def _check_is_fitted(self, attr: str = "model_") -> None:
        if not hasattr(self, attr):
            raise NotFittedError(f"{type(self).__name__} is not fitted yet; call fit(trace) first")


class Learner(Estimator):
    """A model learner: ``fit(trace)`` sets ``model_`` (and ``labels_`` where it labels steps).

    Subclasses implement :meth:`_fit`, and may extend :meth:`_check_data`. ``trace`` may be a
    :class:`~statemerge.algorithms.trace.Trace` or ``(obs, act, lengths)``.
    """

    #: the constructor parameter holding the number of states (checked against the data)
    _n_states_param: ClassVar[str | None] = "n_states"

    model_: POMDP

    def fit(self, trace: Trace | Sequence[Any], act: Any = None, lengths: Any = None) -> Self:
        """Learn from ``trace``; returns self."""
        self._check_params()
        tr = as_trace(trace, act, lengths)
        self._check_data(tr)
        self._fit(tr)
        self.model_.obs_labels = list(tr.obs_labels) if tr.obs_labels else self.model_.obs_labels
        self.model_.action_labels = list(tr.action_labels) if tr.action_labels else self.model_.action_labels
        return self

    def _fit(self, trace: Trace) -> None:  # pragma: no cover - abstract
        """The hook: learn from a validated trace and set ``model_`` (and ``labels_``, ``n_iter_``, ...)."""
        raise NotImplementedError

    def _check_data(self, trace: Trace) -> None:
        """Parameters checked against the data: by default, no more states than steps."""
        name = self._n_states_param
        if name is not None:
            k = getattr(self, name)
            if k is not None and k > trace.n_steps:
                raise TraceError(f"{type(self).__name__}: parameter '{name}' = {k} exceeds the number of steps "
                                 f"in the trace ({trace.n_steps}); a state needs at least one step")

    # -- using the fitted model -----------------------------------------------------------------
    def _model_trace(self, trace: Trace | Sequence[Any], act: Any = None, lengths: Any = None) -> Trace:
        self._check_is_fitted()
        tr = as_trace(trace, act, lengths)
        m = self.model_
        if tr.is_discrete and tr.n_obs > m.n_obs:
            raise TraceError(f"{type(self).__name__}: the trace has {tr.n_obs} observation symbols, the fitted "
                             f"model {m.n_obs}")
        if tr.n_actions > m.n_actions:
            raise TraceError(f"{type(self).__name__}: the trace has {tr.n_actions} actions, the fitted model "
                             f"{m.n_actions}")
        return tr

    def score(self, trace: Trace | Sequence[Any], act: Any = None, lengths: Any = None) -> float:
        """log P(observations | actions, model_) in nats (forward algorithm); -inf if impossible."""
        from statemerge.algorithms.baum_welch import log_likelihood

        tr = self._model_trace(trace, act, lengths)
        with np.errstate(divide="ignore", invalid="ignore"):
            ll = log_likelihood(self.model_, tr.obs, tr.act, tr.lengths)
        return float(ll) if np.isfinite(ll) else -np.inf

    def predict_proba(self, trace: Trace | Sequence[Any], act: Any = None, lengths: Any = None) -> np.ndarray:
        """Filtered beliefs P(s_t | o_<=t, a_<t), shape (N, S) (the filter of algorithms/filtering.py)."""
        from statemerge.algorithms.filtering import filter_beliefs

        tr = self._model_trace(trace, act, lengths)
        res = filter_beliefs(self.model_, None, tr.obs, tr.act, tr.lengths, reset="condition",
                             return_beliefs=True)
        assert res.beliefs is not None
        return res.beliefs

    def predict(self, trace: Trace | Sequence[Any], act: Any = None, lengths: Any = None) -> np.ndarray:
        """The filtered most likely state of every step, shape (N,) int64 (ties to the lowest index)."""
        from statemerge.algorithms.filtering import filter_beliefs

        tr = self._model_trace(trace, act, lengths)
        return filter_beliefs(self.model_, None, tr.obs, tr.act, tr.lengths, reset="condition").states
