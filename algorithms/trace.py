"""The one trace type every algorithm reads, and its one validator.

A trace is many episodes stored hmmlearn-style as flat arrays plus episode lengths. At step ``t``
the robot perceives ``obs[t]`` and then takes ``act[t]`` (the thesis's O[t], A[t]); a transition
``t -> t+1`` exists only inside an episode.

Shapes and meaning:

* ``obs``: ``(N,)`` int64 observation symbols ``0..n_obs-1`` (discrete traces), or ``(N, D)``
  float64 continuous observation vectors (e.g. the Gaussian-emission Baum-Welch of thesis 4.4);
* ``act``: ``(N,)`` int64 action indices ``0..n_actions-1``. ``-1`` means *no action was taken
  after this percept*, which is allowed only on an episode's **last** step (the goal step that
  ended an episode, or the end of the log). A missing action inside an episode is an error here:
  a learner cannot tell which transition happened, and silently cutting the episode would change
  what every learner counts. Split the episode upstream (the ingest mapping) if that is intended;
* ``lengths``: ``(E,)`` int64 episode lengths, each >= 1, summing to ``N``;
* ``obs_labels`` / ``action_labels``: optional display labels of the symbol and action indices
  (the strings a model keeps so that an evaluator can match its indices to a world's).

:func:`as_trace` accepts a :class:`Trace` or the triple ``(obs, act, lengths)``; every learner,
planner and filter of :mod:`statemerge.algorithms` goes through it, so they all agree on the rules.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Trace", "TraceError", "as_trace"]


class TraceError(ValueError):
    """A trace that breaks the rules of :class:`Trace`; ``index`` is the offending step (or None)."""

    def __init__(self, message: str, index: int | None = None) -> None:
        super().__init__(message)
        self.index = index


@dataclass(frozen=True, eq=False, init=False, repr=False)
class Trace:
    """A validated trace (see the module docstring for shapes and the meaning of ``act = -1``).

    Build it with ``Trace(obs, act, lengths)`` (validated, arrays converted) or :func:`as_trace`.
    ``n_obs`` / ``n_actions`` default to ``max + 1`` of the data (at least the number of labels).
    """

    obs: np.ndarray
    act: np.ndarray
    lengths: np.ndarray
    n_obs: int
    n_actions: int
    obs_labels: tuple[str, ...]
    action_labels: tuple[str, ...]

    def __init__(self, obs: Any, act: Any = None, lengths: Any = None, *, n_obs: int | None = None,
                 n_actions: int | None = None, obs_labels: Sequence[str] = (),
                 action_labels: Sequence[str] = ()) -> None:
        o, a, ln, no, na = _validate(obs, act, lengths, n_obs, n_actions, len(obs_labels), len(action_labels))
        for name, value in (("obs", o), ("act", a), ("lengths", ln), ("n_obs", no), ("n_actions", na),
                            ("obs_labels", tuple(str(x) for x in obs_labels)),
                            ("action_labels", tuple(str(x) for x in action_labels))):
            object.__setattr__(self, name, value)

    # -- sizes ------------------------------------------------------------------------------------
    @property
    def n_steps(self) -> int:
        """N, the number of steps."""
        return int(self.obs.shape[0])

    @property
    def n_episodes(self) -> int:
        return int(self.lengths.shape[0])

    @property
    def is_discrete(self) -> bool:
        """True for symbol observations ``(N,)``, False for continuous vectors ``(N, D)``."""
        return self.obs.ndim == 1

    @property
    def starts(self) -> np.ndarray:
        """First step of each episode, ``(E,)`` int64."""
        return np.concatenate([[0], np.cumsum(self.lengths)[:-1]]).astype(np.int64)

    @property
    def ends(self) -> np.ndarray:
        """Last step of each episode, ``(E,)`` int64."""
        return (np.cumsum(self.lengths) - 1).astype(np.int64)

    # -- transitions ------------------------------------------------------------------------------
    def has_transition(self) -> np.ndarray:
        """Bool ``(N,)``: step t has a transition t -> t+1 inside its episode (with a real action)."""
        ok = self.act >= 0
        ok[self.ends] = False
        return ok

    def transitions(self) -> np.ndarray:
        """Indices t, shape ``(M,)``, of the transitions t -> t+1 (see :meth:`has_transition`)."""
        return np.flatnonzero(self.has_transition())

    def episodes(self) -> Iterator[slice]:
        """The slice of each episode in the flat arrays."""
        for s, n in zip(self.starts.tolist(), self.lengths.tolist()):
            yield slice(s, s + n)

    def __len__(self) -> int:
        return self.n_steps

    def __repr__(self) -> str:
        kind = f"{self.n_obs} symbols" if self.is_discrete else f"{self.obs.shape[1]}-D continuous"
        return (f"Trace(steps={self.n_steps}, episodes={self.n_episodes}, obs={kind}, "
                f"actions={self.n_actions})")


def _int_array(x: Any, name: str) -> np.ndarray:
    arr = np.asarray(x)
    if arr.size and not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.bool_)):
        if np.issubdtype(arr.dtype, np.floating) and np.all(np.isfinite(arr)) and np.all(arr == np.round(arr)):
            arr = arr.astype(np.int64)
        else:
            raise TraceError(f"trace: {name} must hold integers, got dtype {arr.dtype}")
    return np.ascontiguousarray(arr, dtype=np.int64)


def _validate(obs: Any, act: Any, lengths: Any, n_obs: int | None, n_actions: int | None, n_obs_labels: int,
              n_action_labels: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    raw = np.asarray(obs)
    if raw.ndim == 2:
        o = np.ascontiguousarray(raw, dtype=np.float64)
        if not np.all(np.isfinite(o)):
            t = int(np.flatnonzero(~np.isfinite(o).all(axis=1))[0])
            raise TraceError(f"trace: obs[{t}] is not finite (continuous observations must be finite)", t)
    elif raw.ndim == 1:
        o = _int_array(raw, "obs")
    else:
        raise TraceError(f"trace: obs must have shape (N,) or (N, D), got {raw.shape}")
    N = int(o.shape[0])
    if N == 0:
        raise TraceError("trace: no steps (N = 0)")
    a = np.zeros(N, dtype=np.int64) if act is None else _int_array(act, "act")
    if a.shape != (N,):
        raise TraceError(f"trace: act must have shape ({N},) like obs, got {a.shape}")
    ln = np.array([N], dtype=np.int64) if lengths is None else _int_array(lengths, "lengths")
    if ln.ndim != 1 or ln.size == 0 or np.any(ln < 1):
        raise TraceError(f"trace: lengths must be a non-empty 1-D array of positive episode lengths, got {ln!r}"[:200])
    if int(ln.sum()) != N:
        raise TraceError(f"trace: lengths sum to {int(ln.sum())}, expected N = {N} (the number of steps)")
    if o.ndim == 1:
        if o.min() < 0:
            t = int(np.argmin(o))
            raise TraceError(f"trace: obs[{t}] = {int(o[t])}; observation symbols must be >= 0", t)
        no = max(int(o.max()) + 1, n_obs_labels) if n_obs is None else int(n_obs)
        if o.max() >= no:
            t = int(np.argmax(o))
            raise TraceError(f"trace: obs[{t}] = {int(o[t])} >= n_obs = {no}", t)
    else:
        no = int(o.shape[1]) if n_obs is None else int(n_obs)
    na = max(int(a.max()) + 1, n_action_labels, 1) if n_actions is None else int(n_actions)
    if a.min() < -1 or a.max() >= na:
        t = int(np.flatnonzero((a < -1) | (a >= na))[0])
        raise TraceError(f"trace: act[{t}] = {int(a[t])}; actions must lie in -1..{na - 1}", t)
    inside = np.ones(N, dtype=bool)
    inside[np.cumsum(ln) - 1] = False
    missing = inside & (a < 0)
    if missing.any():
        t = int(np.flatnonzero(missing)[0])
        e = int(np.searchsorted(np.cumsum(ln), t, side="right"))
        step = t - (int(np.cumsum(ln)[e - 1]) if e else 0)
        raise TraceError(f"trace: no action at step {step} of episode {e} (act[{t}] = -1); only an episode's "
                         "last step may lack one", t)
    return o, a, ln, no, na


def as_trace(trace: Trace | tuple[Any, ...] | Sequence[Any], act: Any = None, lengths: Any = None) -> Trace:
    """A :class:`Trace` from a Trace, a tuple ``(obs, act, lengths)``, or ``obs`` plus ``act``/``lengths``."""
    if isinstance(trace, Trace):
        return trace
    if isinstance(trace, tuple) and act is None and lengths is None:
        return Trace(*trace)
    return Trace(trace, act, lengths)
