"""k-means quantization of continuous sensor readings into observation symbols (thesis 4.4.1, 5.4).

The thesis turns the 16 infrared ranges of a Nomad robot into a handful of percepts by k-means
clustering, then learns a discrete POMDP over those percepts. :class:`KMeansQuantizer` fits the codebook
(scikit-learn's ``KMeans``, seeded, Lloyd iterations, ``n_init`` restarts) and maps any later reading to
the symbol of its nearest centre -- on another trace or live, in closed loop, without refitting.

* ``X``: ``(N, D)`` float readings in the sensor's own units (e.g. inches), finite.
* ``scaling``: ``"none"`` clusters the raw readings (same units in every column, as the IR ring);
  ``"standard"`` divides each column by its standard deviation after removing its mean (mixed units).
* Symbols ``0..n_symbols-1`` are numbered by the first appearance of their cluster in the fitting data,
  so the numbering does not depend on KMeans' internal order. A codebook may hold symbols that a later
  trace never produces; when the data has fewer distinct points than ``n_symbols`` some centres coincide
  and the later ones are never chosen (``n_distinct_`` says how many are distinct).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Self

import numpy as np

from statemerge.algorithms._validation import Interval, Options
from statemerge.algorithms.base import Estimator

__all__ = ["KMeansQuantizer", "Codebook", "SCALINGS"]

SCALINGS = ("none", "standard")


@dataclass(frozen=True)
class Codebook:
    """A fitted codebook: symbol s stands for ``centers[s]`` (K, D) in the readings' units.

    ``offset`` / ``scale`` (D,) map a reading to the clustering space, ``(x - offset) / scale``;
    ``columns`` names the D readings (the trace columns it was fitted on), in order.
    """

    centers: np.ndarray
    offset: np.ndarray
    scale: np.ndarray
    columns: tuple[str, ...] = ()

    @property
    def n_symbols(self) -> int:
        return int(self.centers.shape[0])

    def transform(self, X: np.ndarray) -> np.ndarray:
        """The symbol (nearest centre in the clustering space) of each reading: (N, D) -> (N,) int64;
        a single reading (D,) -> a 0-d array. Ties go to the lowest symbol."""
        X = np.asarray(X, dtype=float)
        one = X.ndim == 1
        X2 = np.atleast_2d(X)
        if X2.shape[1] != self.centers.shape[1]:
            raise ValueError(f"codebook: readings have {X2.shape[1]} columns, the codebook {self.centers.shape[1]}")
        if not np.all(np.isfinite(X2)):
            raise ValueError("codebook: readings must be finite")
        Z = (X2 - self.offset) / self.scale
        C = (self.centers - self.offset) / self.scale
        out = np.empty(Z.shape[0], dtype=np.int64)
        step = max(1, 1 << 22 // max(1, C.size))  # rows per block: bounded memory for any N
        for i in range(0, Z.shape[0], step):
            diff = Z[i:i + step, None, :] - C[None, :, :]
            out[i:i + step] = np.argmin(np.einsum("nkd,nkd->nk", diff, diff), axis=1)
        return out[0] if one else out

    # -- the CODEBOOK table (schemas/codebook.py): one row per (symbol, column) ---------------------
    def to_table(self) -> Any:
        import pyarrow as pa

        from statemerge.schemas.codebook import CODEBOOK

        K, D = self.centers.shape
        cols = list(self.columns) if self.columns else [f"x{d}" for d in range(D)]
        return pa.table({
            "symbol": pa.array(np.repeat(np.arange(K), D), pa.int32()),
            "column": pa.array(cols * K, pa.string()),
            "center": pa.array(self.centers.reshape(-1), pa.float64()),
            "offset": pa.array(np.tile(self.offset, K), pa.float64()),
            "scale": pa.array(np.tile(self.scale, K), pa.float64()),
        }, schema=CODEBOOK.arrow)

    @classmethod
    def from_table(cls, table: Any) -> Codebook:
        """Inverse of :meth:`to_table` (a pyarrow Table or polars DataFrame)."""
        d = table.to_pydict() if hasattr(table, "to_pydict") else table.to_dict(as_series=False)
        sym = np.asarray(d["symbol"], dtype=np.int64)
        cols: list[str] = []
        for c in d["column"]:
            if c not in cols:
                cols.append(c)
        K, D = int(sym.max()) + 1 if sym.size else 0, len(cols)
        if sym.size != K * D:
            raise ValueError(f"codebook table: expected {K} x {D} rows (symbols x columns), got {sym.size}")
        col_idx = np.array([cols.index(c) for c in d["column"]])
        centers = np.full((K, D), np.nan)
        centers[sym, col_idx] = d["center"]
        offset = np.zeros(D)
        scale = np.ones(D)
        offset[col_idx] = d["offset"]
        scale[col_idx] = d["scale"]
        if np.isnan(centers).any():
            raise ValueError("codebook table: a (symbol, column) pair is missing")
        return cls(centers=centers, offset=offset, scale=scale, columns=tuple(cols))


class KMeansQuantizer(Estimator):
    """k-means codebook over continuous readings; ``fit(X)`` then ``transform(X)`` (or ``codebook_``).

    Parameters
    ----------
    n_symbols : int
        Number of clusters, i.e. observation symbols (thesis 5.4: 12 in World A).
    n_init : int
        KMeans restarts (k-means++ seeding); the lowest inertia wins.
    seed : int
        Seed of the k-means++ initialisations.
    scaling : str
        "none": cluster the raw readings; "standard": z-score each column first.
    max_iter : int
        Lloyd iterations per restart.
    tol : float
        KMeans' relative tolerance on the centre shift.

    After ``fit``: ``codebook_`` (:class:`Codebook`), ``labels_`` (N,) the fitting data's symbols,
    ``inertia_`` (sum of squared distances in the clustering space), ``n_iter_``, ``n_distinct_``.
    """

    _parameter_constraints = {
        "n_symbols": [Interval(int, 1, None)],
        "n_init": [Interval(int, 1, None)],
        "seed": [Interval(int, 0, None)],
        "scaling": [Options(SCALINGS)],
        "max_iter": [Interval(int, 1, None)],
        "tol": [Interval(float, 0.0, None)],
    }

    codebook_: Codebook

    def __init__(self, n_symbols: int = 12, *, n_init: int = 10, seed: int = 0, scaling: str = "none",
                 max_iter: int = 300, tol: float = 1e-4) -> None:
        self.n_symbols = n_symbols
        self.n_init = n_init
        self.seed = seed
        self.scaling = scaling
        self.max_iter = max_iter
        self.tol = tol

    def fit(self, X: np.ndarray, columns: tuple[str, ...] | list[str] = ()) -> Self:
        """Fit the codebook to readings ``X`` (N, D); ``columns`` names the D readings."""
        from sklearn.cluster import KMeans
        from threadpoolctl import threadpool_limits

        self._check_params()
        X = np.asarray(X, dtype=float)
        if X.ndim != 2 or X.shape[0] == 0 or X.shape[1] == 0:
            raise ValueError(f"KMeansQuantizer: readings must have shape (N, D) with N, D >= 1, got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise ValueError("KMeansQuantizer: readings must be finite")
        if self.n_symbols > X.shape[0]:
            raise ValueError(f"KMeansQuantizer: parameter 'n_symbols' = {self.n_symbols} exceeds the number of "
                             f"readings ({X.shape[0]})")
        if self.scaling == "standard":
            offset = X.mean(axis=0)
            scale = X.std(axis=0)
            scale = np.where(scale > 0, scale, 1.0)
        else:
            offset, scale = np.zeros(X.shape[1]), np.ones(X.shape[1])
        Z = (X - offset) / scale
        n_distinct = int(np.unique(Z, axis=0).shape[0])
        km = KMeans(n_clusters=self.n_symbols, n_init=self.n_init, random_state=self.seed, max_iter=self.max_iter,
                    tol=self.tol, algorithm="lloyd")
        # One thread: a reduction split over threads can round differently, and the same parameters
        # must give byte-identical codebooks on any machine.
        import warnings

        with threadpool_limits(limits=1), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "fewer distinct points than clusters": reported as n_distinct_
            km.fit(Z)
        raw = np.asarray(km.labels_, dtype=np.int64)
        _, first = np.unique(raw, return_index=True)
        order = np.argsort(first, kind="stable")            # clusters by first appearance
        used = np.unique(raw)[order]
        unused = np.setdiff1d(np.arange(self.n_symbols), used)
        perm = np.concatenate([used, unused])               # new symbol i = old cluster perm[i]
        centers = km.cluster_centers_[perm] * scale + offset
        self.codebook_ = Codebook(centers=centers, offset=offset, scale=scale, columns=tuple(columns))
        self.labels_ = self.codebook_.transform(X)
        self.inertia_ = float(km.inertia_)
        self.n_iter_ = int(km.n_iter_)
        self.n_distinct_ = min(n_distinct, self.n_symbols)
        return self

    def transform(self, X: np.ndarray) -> np.ndarray:
        """Symbols of readings ``X`` (N, D) -> (N,) int64 with the fitted codebook (no refitting)."""
        self._check_is_fitted("codebook_")
        return self.codebook_.transform(X)

    predict = transform

    def fit_transform(self, X: np.ndarray, columns: tuple[str, ...] | list[str] = ()) -> np.ndarray:
        return self.fit(X, columns).labels_
