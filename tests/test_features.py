"""Delay embedding and summary features of per-step frames (algorithms/features.py, stages/features.py)."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from statemerge.algorithms.features import FeatureSpec, forward_fill
from statemerge.pipeline import InputError, ParamError
from statemerge.stages.features import features


def _frames(N: int = 5, F: int = 4, C: int = 2, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(0, 10, (N, F, C))


def test_embedding_is_the_last_window_of_the_flat_frame_sequence() -> None:
    X = _frames()
    ep = np.array([0, 0, 0, 1, 1])
    spec = FeatureSpec(("dx", "dy"), 4, window=6, stride=2, stats=())
    E, info = spec.transform(X, ep)
    for i in range(5):
        start = 0 if ep[i] == 0 else 3
        flat = X[start:i + 1].reshape(-1, 2)            # this episode's frames up to the step's end
        want = [flat[max(len(flat) - 1 - 2 * (5 - m), 0)] for m in range(6)]   # oldest first, clamped
        assert np.allclose(E[i], np.concatenate(want))
    assert info["embedding_clamped"] == 4      # steps 0, 1, 3, 4 reach back before their episode's first frame
    assert spec.columns()[:3] == ["emb_00_dx", "emb_00_dy", "emb_01_dx"]


def test_statistics_against_numpy() -> None:
    X = _frames(6, 5)
    X[2, 1] = np.nan
    spec = FeatureSpec(("dx", "dy"), 5, stats=("H_mean", "H_max", "H_std", "dx_min", "dy_first", "H_last", "dx_range",
                                              "H_median"))
    S, info = spec.transform(X)
    H = np.sqrt((X ** 2).sum(axis=2))
    assert np.allclose(S[:, 0], np.nanmean(H, axis=1))
    assert np.allclose(S[:, 1], np.nanmax(H, axis=1))
    assert np.allclose(S[:, 2], np.nanstd(H, axis=1))
    assert np.allclose(S[:, 3], np.nanmin(X[:, :, 0], axis=1))
    assert np.allclose(S[:, 4], X[:, 0, 1])
    assert np.allclose(S[:, 5], H[:, -1])
    assert np.allclose(S[:, 6], np.nanmax(X[:, :, 0], axis=1) - np.nanmin(X[:, :, 0], axis=1))
    assert np.allclose(S[:, 7], np.nanmedian(H, axis=1))
    assert info["frames_lost"] == 1


def test_lost_frames_hold_the_last_valid_one_and_empty_steps_hold_the_previous_value() -> None:
    X = _frames(4, 3)
    X[1, 0] = np.nan                  # one lost frame: held from X[0, 2]
    X[2] = np.nan                     # a whole step lost
    spec = FeatureSpec(("dx", "dy"), 3, window=3, stats=("H_mean",))
    F, info = spec.transform(X)
    assert np.allclose(F[1, :2], X[0, 2])
    assert np.allclose(F[2, :6], np.tile(X[1, 2], 3))
    assert F[2, -1] == F[1, -1] and info["steps_without_frames"] == 1
    y, n = forward_fill(np.array([[np.nan], [1.0], [np.nan], [np.nan], [5.0]]), np.array([0, 3]))
    assert y.ravel().tolist() == [1.0, 1.0, 1.0, 5.0, 5.0] and n == 3


def test_live_features_equal_the_offline_ones() -> None:
    X = _frames(7, 4)
    spec = FeatureSpec(("dx", "dy"), 4, window=9, stride=1, stats=("H_mean", "H_max"))
    off, _ = spec.transform(X)
    K = spec.steps_needed()
    assert K == 3
    live = spec.transform_last(np.stack([X[i - K + 1:i + 1] for i in range(K - 1, 7)]))
    assert np.allclose(live, off[K - 1:])


def test_bad_specs() -> None:
    with pytest.raises(ValueError, match="quantity"):
        FeatureSpec(("dx",), 3, stats=("H_mode",))
    with pytest.raises(ValueError, match="no features"):
        FeatureSpec(("dx",), 3, stats=())


def _trace(n: int = 4, F: int = 3) -> pa.Table:
    rng = np.random.default_rng(1)
    cols = {"episode": pa.array([0] * n, pa.int32()), "step": pa.array(list(range(n)), pa.int32()),
            "t_ns": pa.array(list(range(n)), pa.int64()),
            "action": pa.array(["a"] * (n - 1) + [None]).dictionary_encode(),
            "obs": pa.nulls(n, pa.int32()), "reward": pa.nulls(n, pa.float64()), "cam_frames": pa.array([3.0] * n)}
    for c in ("dx", "dy"):
        for i in range(F):
            cols[f"{c}_{i:02d}"] = pa.array(rng.normal(0, 5, n))
    return pa.table(cols)


def test_stage_outputs_features_and_recipe() -> None:
    out = features.func(_trace(), components=["dx", "dy"], window=2, stride=1, stats=["H_mean"], norm_name="H",
                        keep_frames=False)
    t = out["trace"]
    assert "dx_00" not in t.column_names and "cam_frames" in t.column_names
    assert [c for c in t.column_names if c.startswith("emb") or c == "H_mean"] == \
        ["emb_00_dx", "emb_00_dy", "emb_01_dx", "emb_01_dy", "H_mean"]
    spec = out["spec"].to_pylist()[0]
    assert spec["n_frames"] == 3 and spec["columns"][-1] == "H_mean"
    with pytest.raises(InputError, match="component 'dz'"):
        features.func(_trace(), components=["dz"], window=0, stride=1, stats=["H_mean"], norm_name="H",
                      keep_frames=False)
    with pytest.raises(ParamError, match="stage 'features'"):
        features.func(_trace(), components=["dx"], window=0, stride=1, stats=["H_avg"], norm_name="H",
                      keep_frames=False)
