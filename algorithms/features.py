"""Trajectory features of per-step frames: delay embedding and summary statistics (thesis 7.3-7.5).

A trace whose control step holds several frames (e.g. the 20 camera frames of a revolution, each a
vector of components such as (dx, dy)) is given as an array ``frames`` of shape (N, F, C): N steps,
F frames per step, C components; NaN marks a lost frame.  :class:`FeatureSpec` turns it into a
feature matrix (N, D), the same way offline (a logged trace) and online (a controller's live
frames, :meth:`FeatureSpec.transform_last`):

* **delay embedding** (``window`` frames, ``stride`` frames apart, ending with the step's last
  frame): the raw coordinates, oldest first, columns ``emb_<m>_<component>``.  A window longer than
  a step reaches into the previous steps of the same episode; before the episode's first frame it
  repeats that frame.
* **summary statistics** ``<quantity>_<stat>`` over the step's own frames, where the quantity is a
  component or ``norm_name`` (the Euclidean norm of the frame, e.g. H = |(dx, dy)|) and the stat
  is one of mean, min, max, std, median, range, first, last.

Lost frames: the embedding holds the last valid frame of the episode (or the next one at its
start); the statistics skip them, and a step without any valid frame holds the previous step's
value.  ``info`` counts both.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["FeatureSpec", "STATS", "forward_fill"]

STATS = ("mean", "min", "max", "std", "median", "range", "first", "last")


def forward_fill(x: np.ndarray, starts: np.ndarray) -> tuple[np.ndarray, int]:
    """Fill NaN rows of x (M, C) with the last valid row after the same segment start (then the next
    valid one for leading NaNs).  ``starts`` are the segment starts (sorted, first 0).  Returns
    (filled copy, number of rows filled)."""
    x = np.array(x, dtype=float, copy=True)
    bad = np.isnan(x).any(axis=1)
    n_bad = int(bad.sum())
    if not n_bad:
        return x, 0
    M = x.shape[0]
    starts = np.asarray(starts, dtype=np.int64)
    seg = np.searchsorted(starts, np.arange(M), side="right") - 1
    last = np.maximum.accumulate(np.where(~bad, np.arange(M), -1))   # last valid row at or before i
    last = np.where(last >= starts[seg], last, -1)                    # ... in the same segment
    nxt = np.minimum.accumulate(np.where(~bad, np.arange(M), M)[::-1])[::-1]
    nxt = np.where(nxt < np.append(starts[1:], M)[seg], nxt, -1)
    src = np.where(last >= 0, last, nxt)
    ok = bad & (src >= 0)
    x[ok] = x[src[ok]]
    return x, n_bad


@dataclass(frozen=True)
class FeatureSpec:
    """What features to compute from (N, F, C) frames; see the module docstring.

    components: names of the C components (e.g. ("dx", "dy")); n_frames: F; window: frames in the
    delay embedding (0: none); stride: frames between embedded frames; stats: ``<quantity>_<stat>``
    names; norm_name: the quantity name of the frame norm.
    """

    components: tuple[str, ...]
    n_frames: int
    window: int = 0
    stride: int = 1
    stats: tuple[str, ...] = ("H_mean",)
    norm_name: str = "H"
    _parsed: list[tuple[str, str]] = field(default_factory=list, compare=False, repr=False)

    def __post_init__(self) -> None:
        if not self.components:
            raise ValueError("components must not be empty")
        if self.n_frames < 1:
            raise ValueError(f"n_frames must be >= 1, got {self.n_frames}")
        if self.window < 0 or self.stride < 1:
            raise ValueError(f"need window >= 0 and stride >= 1, got window {self.window}, stride {self.stride}")
        if self.window == 0 and not self.stats:
            raise ValueError("no features: window is 0 and stats is empty")
        quantities = (*self.components, self.norm_name)
        parsed = []
        for s in self.stats:
            q, _, st = s.rpartition("_")
            if q not in quantities or st not in STATS:
                raise ValueError(f"statistic {s!r} must be <quantity>_<stat> with quantity in {list(quantities)} "
                                 f"and stat in {list(STATS)}")
            parsed.append((q, st))
        self._parsed[:] = parsed

    def columns(self) -> list[str]:
        """Feature column names, in the order of the feature matrix."""
        w = max(2, len(str(self.window - 1)))
        emb = [f"emb_{m:0{w}d}_{c}" for m in range(self.window) for c in self.components]
        return emb + list(self.stats)

    @property
    def span(self) -> int:
        """Frames the embedding reaches back over (1 + stride (window - 1))."""
        return 1 + self.stride * (self.window - 1) if self.window else 0

    def steps_needed(self) -> int:
        """Steps of history (the current one included) a live controller must keep."""
        return max(1, -(-self.span // self.n_frames))

    def to_dict(self) -> dict[str, Any]:
        return {"components": list(self.components), "n_frames": self.n_frames, "window": self.window,
                "stride": self.stride, "stats": list(self.stats), "norm_name": self.norm_name,
                "columns": self.columns()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FeatureSpec:
        return cls(tuple(d["components"]), int(d["n_frames"]), int(d["window"]), int(d["stride"]),
                   tuple(d["stats"]), str(d["norm_name"]))

    def transform(self, frames: np.ndarray, episode: Sequence[int] | np.ndarray | None = None
                  ) -> tuple[np.ndarray, dict[str, int]]:
        """Feature matrix (N, D) of frames (N, F, C) (NaN = lost); ``episode`` (N,) sorted episode ids."""
        X = np.asarray(frames, dtype=float)
        if X.ndim != 3 or X.shape[1:] != (self.n_frames, len(self.components)):
            raise ValueError(f"frames must have shape (N, {self.n_frames}, {len(self.components)}), got {X.shape}")
        N, F, C = X.shape
        ep = np.zeros(N, dtype=np.int64) if episode is None else np.asarray(episode, dtype=np.int64)
        step_starts = np.flatnonzero(np.r_[True, ep[1:] != ep[:-1]]) if N else np.zeros(0, dtype=np.int64)
        info = {"frames_lost": int(np.isnan(X).any(axis=2).sum()), "steps_without_frames": 0,
                "embedding_clamped": 0}
        parts = []
        if self.window:
            flat, _ = forward_fill(X.reshape(N * F, C), step_starts * F)
            # frame index of each embedded frame: ending with the step's last frame, oldest first
            end = (np.arange(N) + 1) * F - 1
            offs = self.stride * np.arange(self.window - 1, -1, -1)
            idx = end[:, None] - offs[None, :]
            first = np.repeat(step_starts * F, np.diff(np.r_[step_starts, N]))[:, None]
            info["embedding_clamped"] = int((idx < first).any(axis=1).sum())
            idx = np.maximum(idx, first)
            parts.append(flat[idx].reshape(N, self.window * C))
        if self.stats:
            norm = np.sqrt(np.sum(X * X, axis=2))
            cols = []
            empty = np.isnan(norm).all(axis=1)
            info["steps_without_frames"] = int(empty.sum())
            for q, st in self._parsed:
                v = norm if q == self.norm_name else X[:, :, self.components.index(q)]
                cols.append(_stat(v, st))
            S = np.stack(cols, axis=1)
            S, _ = forward_fill(S, step_starts)
            parts.append(S)
        out = np.concatenate(parts, axis=1)
        if np.isnan(out).any():
            raise ValueError("an episode has no valid frame at all: its features are undefined")
        return out, info

    def transform_last(self, frames: np.ndarray) -> np.ndarray:
        """Features of the last step of each of B live histories, frames (B, K, F, C) with K >=
        :meth:`steps_needed` steps of one episode, oldest first: (B, D)."""
        X = np.asarray(frames, dtype=float)
        B, K = X.shape[0], X.shape[1]
        flat = X.reshape(B * K, self.n_frames, len(self.components))
        ep = np.repeat(np.arange(B), K)
        feats, _ = self.transform(flat, ep)
        return feats.reshape(B, K, -1)[:, -1]


def _stat(v: np.ndarray, st: str) -> np.ndarray:
    """Statistic of each row of v (N, F) over its non-NaN entries (NaN if none)."""
    valid = ~np.isnan(v)
    n = valid.sum(axis=1)
    has = n > 0
    out = np.full(v.shape[0], np.nan)
    if not has.any():
        return out
    w = v[has]
    ok = valid[has]
    if st == "mean":
        r = np.where(ok, w, 0.0).sum(axis=1) / ok.sum(axis=1)
    elif st == "min":
        r = np.where(ok, w, np.inf).min(axis=1)
    elif st == "max":
        r = np.where(ok, w, -np.inf).max(axis=1)
    elif st == "range":
        r = np.where(ok, w, -np.inf).max(axis=1) - np.where(ok, w, np.inf).min(axis=1)
    elif st == "std":
        m = np.where(ok, w, 0.0).sum(axis=1) / ok.sum(axis=1)
        r = np.sqrt(np.where(ok, (w - m[:, None]) ** 2, 0.0).sum(axis=1) / ok.sum(axis=1))
    elif st == "median":
        r = np.nanmedian(w, axis=1)
    elif st == "first":
        r = w[np.arange(w.shape[0]), np.argmax(ok, axis=1)]
    else:  # last
        r = w[np.arange(w.shape[0]), w.shape[1] - 1 - np.argmax(ok[:, ::-1], axis=1)]
    out[has] = r
    return out
