"""The POMDP model shared by every learner, planner and evaluator.

Conventions (used everywhere in ``statemerge.algorithms``):

* States, actions and observations are dense integer indices ``0..S-1``,
  ``0..A-1``, ``0..O-1``.  Labels (strings shown to users) live beside them.
* ``T[a, s, s2] = P(s2 | s, a)``, shape ``(A, S, S)``.  A row ``T[a, s]`` that
  was never experienced is *empty* (all zeros) unless smoothing filled it;
  ``experienced[a, s]`` says which rows hold data.
* ``E[s, o] = P(o | s)``, shape ``(S, O)``.
* ``pi[s]`` is the initial state distribution, shape ``(S,)``.
* ``R[s]`` (optional) is a state reward, shape ``(S,)``.

Traces are :class:`~statemerge.algorithms.trace.Trace` objects (flat ``obs``, ``act``
and episode ``lengths``, hmmlearn-style); see algorithms/trace.py for the rules.

The interface of a model is its arrays (``T``, ``E``, ``pi``, ``experienced``, ``R``) and
:meth:`POMDP.check`, the consistency check any model can run before it is planned with.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["POMDP", "ModelCheckError", "episode_bounds"]


class ModelCheckError(ValueError):
    """A model whose arrays are inconsistent (shapes, non-stochastic rows)."""


@dataclass
class POMDP:
    """A discrete POMDP (or an HMM when A == 1).

    Attributes are numpy arrays as described in the module docstring.
    """

    T: np.ndarray
    E: np.ndarray
    pi: np.ndarray
    #: (A, S) bool; None (the default) derives it from T: the rows that hold probability mass
    experienced: np.ndarray = None  # type: ignore[assignment]
    R: np.ndarray | None = None
    action_labels: list[str] = field(default_factory=list)
    obs_labels: list[str] = field(default_factory=list)

    @property
    def n_states(self) -> int:
        return int(self.E.shape[0])

    @property
    def n_actions(self) -> int:
        return int(self.T.shape[0])

    @property
    def n_obs(self) -> int:
        return int(self.E.shape[1])

    def __post_init__(self) -> None:
        self.T = np.asarray(self.T, dtype=float)
        self.E = np.asarray(self.E, dtype=float)
        self.pi = np.asarray(self.pi, dtype=float)
        if self.experienced is None:
            self.experienced = self.T.sum(axis=2) > 0
        else:
            self.experienced = np.asarray(self.experienced, dtype=bool)
        if self.R is not None:
            self.R = np.asarray(self.R, dtype=float)

    def check(self, atol: float = 1e-9) -> None:
        """Raise ModelCheckError unless shapes agree and every used row sums to 1."""
        A, S, S2 = self.T.shape if self.T.ndim == 3 else (None, None, None)
        if self.T.ndim != 3 or S != S2:
            raise ModelCheckError(f"T must have shape (A, S, S), got {self.T.shape}")
        if self.E.ndim != 2 or self.E.shape[0] != S:
            raise ModelCheckError(f"E must have shape ({S}, O), got {self.E.shape}")
        if self.pi.shape != (S,):
            raise ModelCheckError(f"pi must have shape ({S},), got {self.pi.shape}")
        if self.experienced.shape != (A, S):
            raise ModelCheckError(f"experienced must have shape ({A}, {S}), got {self.experienced.shape}")
        for name, arr in (("T", self.T), ("E", self.E), ("pi", self.pi)):
            if not np.all(np.isfinite(arr)) or np.any(arr < -atol):
                raise ModelCheckError(f"{name} has negative or non-finite entries")
        rows = self.T.sum(axis=2)
        bad = self.experienced & (np.abs(rows - 1.0) > atol)
        if bad.any():
            a, s = map(int, np.argwhere(bad)[0])
            raise ModelCheckError(f"T[{a}, {s}] sums to {rows[a, s]:.6g}, expected 1")
        empty_bad = (~self.experienced) & (np.abs(rows) > atol)
        if empty_bad.any():
            a, s = map(int, np.argwhere(empty_bad)[0])
            raise ModelCheckError(f"T[{a}, {s}] is marked unexperienced but sums to {rows[a, s]:.6g}")
        erows = self.E.sum(axis=1)
        if np.any(np.abs(erows - 1.0) > atol):
            s = int(np.argmax(np.abs(erows - 1.0)))
            raise ModelCheckError(f"E[{s}] sums to {erows[s]:.6g}, expected 1")
        if abs(self.pi.sum() - 1.0) > atol:
            raise ModelCheckError(f"pi sums to {self.pi.sum():.6g}, expected 1")
        if self.R is not None and self.R.shape != (S,):
            raise ModelCheckError(f"R must have shape ({S},), got {self.R.shape}")


def episode_bounds(lengths: np.ndarray) -> np.ndarray:
    """Start offsets of each episode, shape (E+1,), last entry = N."""
    lengths = np.asarray(lengths, dtype=np.int64)
    return np.concatenate([[0], np.cumsum(lengths)])



# --- Parquet round trip (schema statemerge.schemas.model.MODEL) -------------------------------

def to_table(model: POMDP):
    """The model as a pyarrow Table of schema ``pomdp_model`` (see schemas/model.py)."""
    import pyarrow as pa

    from statemerge.schemas.model import MODEL

    rows: dict[str, list] = {"kind": [], "a": [], "i": [], "j": [], "p": [], "label": []}

    def add(kind, a, i, j, p, label=None):
        rows["kind"].append(kind)
        rows["a"].append(a)
        rows["i"].append(int(i))
        rows["j"].append(j)
        rows["p"].append(p)
        rows["label"].append(label)

    S, A, O = model.n_states, model.n_actions, model.n_obs
    for idx, v in enumerate((S, A, O)):
        add("shape", None, idx, None, float(v))
    for a, s, s2 in zip(*np.nonzero(model.T)):
        add("T", int(a), s, int(s2), float(model.T[a, s, s2]))
    for a, s in zip(*np.nonzero(model.experienced)):
        add("X", int(a), s, None, 1.0)
    for s, o in zip(*np.nonzero(model.E)):
        add("E", None, s, int(o), float(model.E[s, o]))
    for s in np.nonzero(model.pi)[0]:
        add("pi", None, s, None, float(model.pi[s]))
    if model.R is not None:
        for s in range(S):
            add("R", None, s, None, float(model.R[s]))
    for i, lab in enumerate(model.action_labels):
        add("action", None, i, None, None, str(lab))
    for i, lab in enumerate(model.obs_labels):
        add("obs", None, i, None, None, str(lab))
    return pa.table(rows, schema=MODEL.arrow)


def from_table(table) -> POMDP:
    """Inverse of :func:`to_table`; accepts a pyarrow Table or polars DataFrame."""
    d = table.to_pydict() if hasattr(table, "to_pydict") else table.to_dict(as_series=False)
    kinds, a_, i_, j_, p_, lab_ = d["kind"], d["a"], d["i"], d["j"], d["p"], d["label"]
    shape = {i: int(p) for k, i, p in zip(kinds, i_, p_) if k == "shape"}
    S, A, O = shape[0], shape[1], shape[2]
    T = np.zeros((A, S, S))
    X = np.zeros((A, S), dtype=bool)
    E = np.zeros((S, O))
    pi = np.zeros(S)
    R = None
    alab: dict[int, str] = {}
    olab: dict[int, str] = {}
    for k, a, i, j, p, lab in zip(kinds, a_, i_, j_, p_, lab_):
        if k == "T":
            T[a, i, j] = p
        elif k == "X":
            X[a, i] = True
        elif k == "E":
            E[i, j] = p
        elif k == "pi":
            pi[i] = p
        elif k == "R":
            if R is None:
                R = np.zeros(S)
            R[i] = p
        elif k == "action":
            alab[i] = lab
        elif k == "obs":
            olab[i] = lab
    return POMDP(T=T, E=E, pi=pi, experienced=X, R=R,
                 action_labels=[alab[i] for i in sorted(alab)], obs_labels=[olab[i] for i in sorted(olab)])
