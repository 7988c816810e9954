"""The public library API: exports, the learner and planner contracts over every class, parameter checks."""

from __future__ import annotations

import importlib
import pkgutil
import subprocess
import sys

import numpy as np
import pytest

import statemerge
import statemerge.algorithms as alg
from statemerge.algorithms.base import Learner
from statemerge.algorithms.checks import check_learner, check_planner, example_pomdp, sample_trace
from statemerge.algorithms.planners import PLANNERS


def _all_learners() -> list[type[Learner]]:
    for mod in pkgutil.iter_modules(alg.__path__):
        importlib.import_module(f"statemerge.algorithms.{mod.name}")
    out, todo = [], list(Learner.__subclasses__())
    while todo:
        c = todo.pop()
        out.append(c)
        todo.extend(c.__subclasses__())
    return sorted({c for c in out if not c.__name__.startswith("_") and c.__module__.startswith("statemerge.")},
                  key=lambda c: c.__name__)


LEARNERS = _all_learners()


def test_all_lists_every_export() -> None:
    assert sorted(alg.__all__) == sorted(alg.EXPORTS)
    for name in alg.__all__:
        assert getattr(statemerge, name) is getattr(alg, name)


@pytest.mark.parametrize("code", [
    "import statemerge as sm; print(sm.SMTC.__name__)",
    "from statemerge import SGA; print(SGA.__name__)",
    "from statemerge import pipeline; print(pipeline.__name__)",
    "import statemerge as sm; print(len(dir(sm)) > 20)",
])
def test_exports_resolve_in_a_fresh_session(code: str) -> None:
    # the first access of a lazy export, before anything imported statemerge.algorithms (it once recursed)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-800:]


def test_a_fresh_session_gets_the_parameter_error() -> None:
    code = ("import statemerge as sm\ntry:\n    sm.SGA(eta=-1).fit(([0, 1, 0], [0, 0, -1], [3]))\n"
            "except ValueError as e:\n    print(e)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-800:]
    assert "parameter 'eta'" in p.stdout and "-1" in p.stdout


def test_every_learner_is_found_and_exported() -> None:
    names = {c.__name__ for c in LEARNERS}
    assert {"SMTC", "BFMM", "BaumWelch", "SGA", "RingHMM"} <= names
    for c in LEARNERS:
        assert getattr(statemerge, c.__name__) is c, f"{c.__name__} is not exported from statemerge"


@pytest.mark.parametrize("cls", LEARNERS, ids=lambda c: c.__name__)
def test_check_learner(cls: type[Learner]) -> None:
    for module in getattr(cls, "_requires", ()):  # a learner over an optional peer (e.g. AALpy)
        pytest.importorskip(module)
    check_learner(cls)


@pytest.mark.parametrize("kind", PLANNERS)
def test_check_planner(kind: str) -> None:
    check_planner(kind)


class _DropsASymbol(statemerge.SMTC):
    """A deliberately broken learner: its model has one observation symbol fewer than the trace."""

    def _fit(self, trace):
        super()._fit(trace)
        E = self.model_.E[:, :-1] + 1e-3
        self.model_ = statemerge.POMDP(T=self.model_.T, E=E / E.sum(axis=1, keepdims=True), pi=self.model_.pi,
                                       experienced=self.model_.experienced)


class _Unseeded(statemerge.SMTC):
    """A deliberately broken learner: its result depends on global randomness."""

    def _fit(self, trace):
        super()._fit(trace)
        self.labels_ = np.random.default_rng().permutation(self.labels_)


class _Unchecked(statemerge.SMTC):
    """A deliberately broken learner: a parameter without a declared constraint."""

    _parameter_constraints = {k: v for k, v in statemerge.SMTC._parameter_constraints.items() if k != "variant"}


@pytest.mark.parametrize("broken, rule", [(_DropsASymbol, "observations, the trace"), (_Unseeded, "two fits differ"),
                                          (_Unchecked, "without declared constraints")])
def test_check_learner_catches_a_broken_learner(broken, rule) -> None:
    with pytest.raises(AssertionError, match=rule):
        check_learner(broken)


def test_parameter_errors_name_parameter_constraint_and_value() -> None:
    tr = sample_trace(example_pomdp())
    with pytest.raises(alg.InvalidParameterError, match=r"SGA: parameter 'eta' must be a float in \(0, inf\), got -1"):
        statemerge.SGA(eta=-1).fit(tr)
    with pytest.raises(alg.InvalidParameterError, match="SMTC: parameter 'variant' must be one of"):
        statemerge.SMTC(variant="xyz").fit(tr)
    with pytest.raises(alg.TraceError, match="exceeds the number of steps"):
        statemerge.SMTC(n_states=10_000).fit(tr)


def test_lazy_exports_do_not_import_everything() -> None:
    code = ("import sys, statemerge, statemerge.algorithms; "
            "print(sum(m.startswith('statemerge.algorithms.') for m in sys.modules)); "
            "statemerge.SMTC; print('statemerge.algorithms.smtc' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["0", "True"]


def _unannotated(fn) -> list[str]:
    import inspect

    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return []
    missing = [p.name for p in sig.parameters.values()
               if p.name not in ("self", "cls") and p.annotation is inspect.Parameter.empty]
    if sig.return_annotation is inspect.Signature.empty and fn.__name__ != "__init__":
        missing.append("return")
    return missing


def test_public_api_is_fully_annotated() -> None:
    """Every public function and method of statemerge.algorithms (the names in each module's __all__) is fully
    annotated; mypy then checks the annotations (make lint)."""
    import inspect

    bad = []
    for mod in pkgutil.iter_modules(alg.__path__):
        if mod.name.startswith("_"):
            continue
        m = importlib.import_module(f"statemerge.algorithms.{mod.name}")
        for name in getattr(m, "__all__", []):
            obj = getattr(m, name)
            if inspect.isfunction(obj) and not hasattr(obj, "py_func"):
                bad += [f"{mod.name}.{name}: {x}" for x in _unannotated(obj)]
            elif inspect.isclass(obj) and obj.__module__ == m.__name__:
                for attr, fn in vars(obj).items():
                    if inspect.isfunction(fn) and fn.__module__ == m.__name__ and (
                            not attr.startswith("_") or attr == "__init__"):
                        bad += [f"{mod.name}.{name}.{attr}: {x}" for x in _unannotated(fn)]
    assert not bad, "missing annotations:\n" + "\n".join(bad)
