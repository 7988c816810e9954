"""The shared contracts every learner and planner must pass (scikit-learn's ``check_estimator``).

``check_learner(cls)`` constructs, fits and uses a learner class on a small seeded trace and raises
``AssertionError`` naming the first broken rule; ``check_planner(kind)`` does the same for a planner.
``tests/test_api.py`` runs them over every :class:`~statemerge.algorithms.base.Learner` subclass and every
planner, so a new one is checked automatically. A class can adapt the fixture by defining
``_check_fixture()`` (a classmethod returning ``(constructor kwargs, trace)``).
"""

from __future__ import annotations

import copy
import inspect
from typing import Any

import numpy as np

from statemerge.algorithms._validation import Interval, InvalidParameterError, _satisfies
from statemerge.algorithms.base import Learner, NotFittedError
from statemerge.algorithms.planners import PLANNERS, TIES, solve
from statemerge.algorithms.pomdp import POMDP, ModelCheckError
from statemerge.algorithms.trace import Trace, TraceError

__all__ = ["check_learner", "check_planner", "example_pomdp", "sample_trace"]


def example_pomdp() -> POMDP:
    """A 3-state, 2-action, 3-percept POMDP with one aliased pair (the contracts' world)."""
    T = np.array([[[0.1, 0.9, 0.0], [0.0, 0.1, 0.9], [0.9, 0.0, 0.1]],
                  [[0.9, 0.0, 0.1], [0.9, 0.1, 0.0], [0.0, 0.9, 0.1]]])
    E = np.array([[0.9, 0.1, 0.0], [0.9, 0.0, 0.1], [0.0, 0.1, 0.9]])
    return POMDP(T=T, E=E, pi=np.full(3, 1 / 3), action_labels=["a1", "a2"], obs_labels=["1", "2", "3"])


def sample_trace(model: POMDP, n: int = 120, episodes: int = 2, seed: int = 0) -> Trace:
    """Random-action trace of ``model``: ``episodes`` episodes of n // episodes steps, last step no action."""
    rng = np.random.default_rng(seed)
    L = n // episodes
    obs, act = [], []
    for _ in range(episodes):
        s = int(rng.choice(model.n_states, p=model.pi))
        for t in range(L):
            obs.append(int(rng.choice(model.n_obs, p=model.E[s])))
            a = int(rng.integers(model.n_actions)) if t < L - 1 else -1
            act.append(a)
            if a >= 0:
                s = int(rng.choice(model.n_states, p=model.T[a, s]))
    return Trace(obs, act, [L] * episodes, n_obs=model.n_obs, n_actions=model.n_actions,
                 obs_labels=model.obs_labels, action_labels=model.action_labels)


def _fixture(cls: type[Learner]) -> tuple[dict[str, Any], Trace]:
    custom = getattr(cls, "_check_fixture", None)
    if custom is not None:
        kwargs, trace = custom()
        return dict(kwargs), trace
    name = cls._n_states_param
    return ({name: 3} if name else {}), sample_trace(example_pomdp())


def _bad_values(constraints: list[Any]) -> list[Any]:
    """Values that break every constraint of a parameter (wrong type, outside the bounds or the options)."""
    out: list[Any] = ["not-a-valid-value", [1]]
    for c in constraints:
        if isinstance(c, Interval):
            if c.left is not None:
                out.append(c.left - 1 if c.type is int else c.left - 0.5)
            if c.right is not None:
                out.append(c.right + 1 if c.type is int else c.right + 0.5)
            if c.type is int:
                out.append(1.5)
            out.append(float("nan"))
    return [v for v in out if not any(_satisfies(c, v) for c in constraints)]


def _snapshot(est: Learner) -> dict[str, Any]:
    m = est.model_
    snap: dict[str, Any] = {"T": m.T.copy(), "E": m.E.copy(), "pi": m.pi.copy(), "X": np.asarray(m.experienced).copy()}
    if hasattr(est, "labels_"):
        snap["labels"] = np.asarray(est.labels_).copy()
    return snap


def check_learner(cls: type[Learner]) -> None:
    """Raise AssertionError (naming the rule) unless learner class ``cls`` meets the shared contract."""
    name = cls.__name__
    kwargs, trace = _fixture(cls)

    # 1. construction: defaults work, __init__ only stores its arguments, params round-trip
    est = cls()
    sig = [p for p in inspect.signature(cls.__init__).parameters if p != "self"]
    params = est.get_params(deep=False)
    assert sorted(params) == sorted(sig), f"{name}: get_params() {sorted(params)} != __init__ args {sorted(sig)}"
    assert set(cls._parameter_constraints) <= set(sig), f"{name}: constraints name unknown parameters"
    undeclared = set(sig) - set(cls._parameter_constraints)
    assert not undeclared, f"{name}: parameters without declared constraints: {sorted(undeclared)}"
    assert not any(k.endswith("_") and not k.startswith("_") for k in vars(est)), \
        f"{name}: __init__ sets a fitted attribute"
    repr(est)
    est2 = cls(**kwargs)
    assert est2.set_params(**est2.get_params()) is est2

    # 2. every constraint rejects a bad value with the one-line error naming the parameter
    for pname, cons in cls._parameter_constraints.items():
        for bad in _bad_values(cons):
            try:
                cls(**{**kwargs, pname: bad}).fit(trace)
            except InvalidParameterError as exc:
                msg = str(exc)
                assert f"'{pname}'" in msg and "\n" not in msg, f"{name}: unclear error for {pname}={bad!r}: {msg}"
            else:
                raise AssertionError(f"{name}: parameter {pname}={bad!r} was accepted")

    # 3. unfitted use fails clearly
    try:
        cls(**kwargs).predict(trace)
    except NotFittedError:
        pass
    else:
        raise AssertionError(f"{name}: predict before fit did not raise NotFittedError")

    # 4. fit: returns self, a consistent model carrying the trace's labels, labels_ in range
    before = (trace.obs.copy(), trace.act.copy(), trace.lengths.copy())
    est = cls(**kwargs)
    assert est.fit(trace) is est, f"{name}: fit must return self"
    for a, b in zip(before, (trace.obs, trace.act, trace.lengths)):
        assert np.array_equal(a, b), f"{name}: fit modified its input trace"
    m = est.model_
    assert isinstance(m, POMDP), f"{name}: model_ is not a POMDP"
    try:
        m.check()
    except ModelCheckError as exc:
        raise AssertionError(f"{name}: model_ fails POMDP.check(): {exc}") from None
    if trace.is_discrete:
        assert m.n_obs == trace.n_obs, f"{name}: model has {m.n_obs} observations, the trace {trace.n_obs}"
    assert m.n_actions == trace.n_actions, f"{name}: model has {m.n_actions} actions, the trace {trace.n_actions}"
    assert list(m.obs_labels) == list(trace.obs_labels) or not trace.obs_labels, f"{name}: obs labels lost"
    assert list(m.action_labels) == list(trace.action_labels), f"{name}: action labels lost"
    if hasattr(est, "labels_"):
        lab = np.asarray(est.labels_)
        assert lab.shape == (trace.n_steps,), f"{name}: labels_ has shape {lab.shape}"
        assert lab.min() >= 0 and lab.max() < m.n_states, f"{name}: labels_ outside 0..{m.n_states - 1}"

    # 5. deterministic given its parameters (seeded), and independent of earlier fits
    again = cls(**kwargs).fit(trace)
    for key, value in _snapshot(est).items():
        assert np.array_equal(value, _snapshot(again)[key]), f"{name}: two fits differ in {key}"
    clone = copy.deepcopy(est)
    assert np.array_equal(clone.model_.T, est.model_.T)

    # 6. score and predict on the training trace
    ll = est.score(trace)
    assert isinstance(ll, float) and np.isfinite(ll) and ll <= 1e-9, \
        f"{name}: score of its own training trace is {ll} (expected a finite log-likelihood <= 0)"
    states = est.predict(trace)
    assert states.shape == (trace.n_steps,) and states.min() >= 0 and states.max() < m.n_states, \
        f"{name}: predict returned states outside 0..{m.n_states - 1}"
    proba = est.predict_proba(trace)
    assert np.allclose(proba.sum(axis=1), 1.0), f"{name}: predict_proba rows do not sum to 1"

    # 7. parameters are checked against the data: more states than steps is an error
    sname = cls._n_states_param
    if sname is not None:
        try:
            cls(**{**kwargs, sname: trace.n_steps + 1}).fit(trace)
        except TraceError:
            pass
        else:
            raise AssertionError(f"{name}: {sname} > number of steps was accepted")


def check_planner(kind: str) -> None:
    """Raise AssertionError unless planner ``kind`` meets the shared contract (see the module docstring)."""
    assert kind in PLANNERS, f"unknown planner {kind!r}"
    m = example_pomdp()
    rng = np.random.default_rng(0)
    beliefs = rng.dirichlet(np.ones(m.n_states), size=20)
    for ties in TIES:
        p1 = solve(kind, m, 2, ties=ties, seed=3)
        p2 = solve(kind, m, 2, ties=ties, seed=3)
        a1 = [p1.action(b) for b in beliefs]
        assert a1 == [p2.action(b) for b in beliefs], f"{kind}: not reproducible under one seed (ties={ties})"
        assert all(0 <= a < m.n_actions for a in a1), f"{kind}: action outside 0..{m.n_actions - 1}"
    # a model that knows nothing (never saw the goal): lowest ties always a1, random ties every action
    blank = POMDP(T=np.full((3, 4, 4), 0.25), E=np.full((4, 2), 0.5), pi=np.full(4, 0.25))
    b = np.full(4, 0.25)
    low = solve(kind, blank, -1, ties="lowest", seed=1)
    if kind != "AP":  # AP has no plan at all and acts at random under either rule
        assert {low.action(b) for _ in range(20)} == {0}, f"{kind}: ties='lowest' does not take the lowest index"
    rnd = solve(kind, blank, -1, ties="random", seed=1)
    seen = np.bincount([rnd.action(b) for _ in range(300)], minlength=3)
    assert seen.min() > 50, f"{kind}: ties='random' is not uniform over tied actions ({seen.tolist()})"
    try:
        solve(kind, m, 2, ties="first")
    except ValueError:
        pass
    else:
        raise AssertionError(f"{kind}: a bad ties value was accepted")
