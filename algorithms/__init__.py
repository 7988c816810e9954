"""statemerge.algorithms: the numerical core as a library (numpy, scipy, numba, scikit-learn; no tables).

Import what you need from here or from the package root (``from statemerge import SMTC``)::

    from statemerge.algorithms import SMTC, BaumWelch, Trace, solve, BeliefFilter

* :class:`Trace` -- the one trace type (flat ``obs``/``act`` plus episode ``lengths``) and its validator;
* learners (scikit-learn-style estimators: ``fit(trace)`` -> ``model_``, ``labels_``, ...):
  :class:`SMTC`, :class:`BFMM`, :class:`BaumWelch`, :class:`SGA`, :class:`Counting`, :class:`RingHMM`, and
  the baselines :class:`Uninformed`, :class:`PerceptAsState` and :class:`IOAlergia` (AALpy's, optional);
* :class:`POMDP` -- the model every learner returns and every planner reads;
* planners: :func:`solve` (``"AP"``, ``"MLS"``, ``"Voting"``, ``"QMDP"``) -> a :class:`Policy` with
  ``action(belief)``; beliefs from :class:`BeliefFilter` (closed loop) or :func:`filter_beliefs` (a whole trace);
* :class:`KMeansQuantizer` -- continuous readings -> observation symbols, with a reusable codebook;
* :func:`check_learner` / :func:`check_planner` -- the contract every learner / planner must pass.

Names are resolved lazily (PEP 562), so importing one module does not import them all; the pipeline's
cache keys hash only the modules a stage really imports.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

#: public name -> the module that defines it
EXPORTS: dict[str, str] = {
    "Trace": "statemerge.algorithms.trace",
    "TraceError": "statemerge.algorithms.trace",
    "as_trace": "statemerge.algorithms.trace",
    "POMDP": "statemerge.algorithms.pomdp",
    "ModelCheckError": "statemerge.algorithms.pomdp",
    "InvalidParameterError": "statemerge.algorithms._validation",
    "NotFittedError": "statemerge.algorithms.base",
    "Learner": "statemerge.algorithms.base",
    "SMTC": "statemerge.algorithms.smtc",
    "BFMM": "statemerge.algorithms.bfmm",
    "BaumWelch": "statemerge.algorithms.baum_welch",
    "SGA": "statemerge.algorithms.sga",
    "Counting": "statemerge.algorithms.counting",
    "RingHMM": "statemerge.algorithms.ring_hmm",
    "Uninformed": "statemerge.algorithms.baselines",
    "PerceptAsState": "statemerge.algorithms.baselines",
    "IOAlergia": "statemerge.algorithms.baselines",
    "KMeansQuantizer": "statemerge.algorithms.quantize",
    "Codebook": "statemerge.algorithms.quantize",
    "Policy": "statemerge.algorithms.planners",
    "solve": "statemerge.algorithms.planners",
    "PLANNERS": "statemerge.algorithms.planners",
    "BeliefFilter": "statemerge.algorithms.filtering",
    "filter_beliefs": "statemerge.algorithms.filtering",
    "period_search": "statemerge.algorithms.period",
    "check_learner": "statemerge.algorithms.checks",
    "check_planner": "statemerge.algorithms.checks",
}

__all__ = [
    "BFMM",
    "BaumWelch",
    "BeliefFilter",
    "Codebook",
    "Counting",
    "InvalidParameterError",
    "IOAlergia",
    "KMeansQuantizer",
    "Learner",
    "ModelCheckError",
    "NotFittedError",
    "PerceptAsState",
    "PLANNERS",
    "POMDP",
    "Policy",
    "RingHMM",
    "SGA",
    "SMTC",
    "Trace",
    "TraceError",
    "Uninformed",
    "as_trace",
    "check_learner",
    "check_planner",
    "filter_beliefs",
    "period_search",
    "solve",
]  # the keys of EXPORTS (a test checks it)

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs; never executed
    from statemerge.algorithms._validation import InvalidParameterError
    from statemerge.algorithms.base import Learner, NotFittedError
    from statemerge.algorithms.baselines import IOAlergia, PerceptAsState, Uninformed
    from statemerge.algorithms.baum_welch import BaumWelch
    from statemerge.algorithms.bfmm import BFMM
    from statemerge.algorithms.checks import check_learner, check_planner
    from statemerge.algorithms.counting import Counting
    from statemerge.algorithms.filtering import BeliefFilter, filter_beliefs
    from statemerge.algorithms.period import period_search
    from statemerge.algorithms.planners import PLANNERS, Policy, solve
    from statemerge.algorithms.pomdp import POMDP, ModelCheckError
    from statemerge.algorithms.quantize import Codebook, KMeansQuantizer
    from statemerge.algorithms.ring_hmm import RingHMM
    from statemerge.algorithms.sga import SGA
    from statemerge.algorithms.smtc import SMTC
    from statemerge.algorithms.trace import Trace, TraceError, as_trace


def __getattr__(name: str) -> Any:
    try:
        module = EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'statemerge.algorithms' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(EXPORTS))
