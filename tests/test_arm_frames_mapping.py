"""The ingest mapping's ``frames`` entry: several messages per control step as columns."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from statemerge.datasets.mapping import MappingError, ingest_source, validate_mapping
from statemerge.datasets.mcap_io import McapInputError, resolve_source
from statemerge.datasets.mcap_writer import ACTION_SCHEMA, ACTION_TOPIC, McapLogWriter

MS = 1_000_000


def _log(tmp: Path, frames_per_step: list[int], *, pre: int = 2, nan_at: int | None = None) -> Path:
    """Actions at 100 ms, 200 ms, ...; step k gets frames_per_step[k] frames in (t_{k-1}, t_k]
    (step 0: ``pre`` frames before it, ignoring frames_per_step[0]); frame value = a running index."""
    w = McapLogWriter()
    w.json_channel(ACTION_TOPIC, ACTION_SCHEMA)
    w.json_channel("/cam", None)
    idx = 0
    for j in range(pre):
        w.write("/cam", (10 + j) * MS, {"x": float(idx), "y": -float(idx)})
        idx += 1
    n = len(frames_per_step)
    for k in range(n):
        t = 100 * (k + 1) * MS
        if k > 0:
            m = frames_per_step[k]
            for j in range(m):  # evenly inside (t_{k-1}, t_k], the last one exactly at t_k
                tf = t - 100 * MS + int(100 * MS * (j + 1) / m)
                if idx == nan_at:
                    w.write_raw("/cam", tf, b'{"x": NaN, "y": 0.0}')
                else:
                    w.write("/cam", tf, {"x": float(idx), "y": -float(idx)})
                idx += 1
        w.write(ACTION_TOPIC, t, {"label": "go" if k < n - 1 else None})
    p = tmp / "f.mcap"
    p.write_bytes(w.finish())
    return p


def _mapping(**frames: object) -> dict:
    return {"action": {"topic": ACTION_TOPIC, "field": "label"},
            "frames": {"cam": {"topic": "/cam", "fields": {"x": "x", "y": "y"}, "per_step": 3, **frames}}}


def _ingest(path: Path, mapping: dict):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = ingest_source(resolve_source(path), mapping)
    return res, [str(w.message) for w in caught]


def test_frames_become_columns_in_time_order_with_counts(tmp_path: Path) -> None:
    res, warned = _ingest(_log(tmp_path, [0, 3, 2, 4, 3], pre=3), _mapping())
    t = res.trace
    assert t.num_rows == 5
    names = [f"{p}_{i:02d}" for p in ("x", "y") for i in range(3)]
    assert all(n in t.column_names for n in names) and "cam_frames" in t.column_names
    X = np.stack([t.column(f"x_{i:02d}").to_numpy() for i in range(3)], axis=1)
    assert t.column("cam_frames").to_pylist() == [3.0, 3.0, 2.0, 4.0, 3.0]
    assert X[0].tolist() == [0, 1, 2] and X[1].tolist() == [3, 4, 5]
    assert X[2, :2].tolist() == [6, 7] and np.isnan(X[2, 2])          # a short step: NaN in the last slot
    assert X[3].tolist() == [9, 10, 11]                                # a long step: the 3 most recent (8 dropped)
    assert t.column("y_01").to_pylist()[1] == -4.0
    rep = res.report["frames"]["cam"]
    assert rep["steps_short"] == 1 and rep["steps_long"] == 1 and rep["frames_missing"] == 1
    assert rep["frames_beyond_per_step"] == 1
    assert any("1 of 5 steps had fewer" in w for w in warned)


def test_extra_first_and_window_after(tmp_path: Path) -> None:
    p = _log(tmp_path, [0, 3, 2, 4, 3], pre=3)
    res, _ = _ingest(p, _mapping(extra="first"))
    assert [res.trace.column(f"x_{i:02d}")[3].as_py() for i in range(3)] == [8, 9, 10]
    res, _ = _ingest(p, _mapping(window="after"))
    # [t_k, t_{k+1}): the frame logged exactly at t_{k+1} belongs to step k + 1
    got = res.trace.column("cam_frames").to_pylist()
    assert got == [2.0, 2.0, 4.0, 3.0, 1.0]
    assert res.report["frames"]["cam"]["frames_outside_steps"] == 3   # the pre-roll precedes every step


def test_error_policies_stop_with_one_line(tmp_path: Path) -> None:
    p = _log(tmp_path, [0, 3, 2, 3], pre=3)
    with pytest.raises(McapInputError, match=r"has 2 frames, fewer than per_step = 3") as e:
        ingest_source(resolve_source(p), _mapping(missing="error"))
    assert "\n" not in str(e.value)
    p2 = _log(tmp_path, [0, 3, 4, 3], pre=3)
    with pytest.raises(McapInputError, match=r"has 4 frames, more than per_step = 3"):
        ingest_source(resolve_source(p2), _mapping(extra="error"))
    p3 = _log(tmp_path, [0, 3, 3, 3], pre=3, nan_at=4)
    with pytest.raises(McapInputError, match="not a finite reading"):
        ingest_source(resolve_source(p3), _mapping())


def test_missing_topic_optional_or_not(tmp_path: Path) -> None:
    p = _log(tmp_path, [0, 3, 3])
    m = _mapping()
    m["frames"]["cam"]["topic"] = "/nope"
    with pytest.raises(McapInputError, match="'/nope'.*frames.cam.topic"):
        ingest_source(resolve_source(p), m)
    m["frames"]["cam"]["optional"] = True
    res, _ = _ingest(p, m)
    assert res.trace.column("cam_frames").to_pylist() == [0.0, 0.0, 0.0]
    assert np.isnan(res.trace.column("x_00").to_numpy()).all()


@pytest.mark.parametrize("frames, msg", [
    ({"cam": {"topic": "/cam", "fields": {"x": "x"}, "per_step": 0}}, "frames.cam.per_step"),
    ({"cam": {"topic": "/cam", "fields": {}, "per_step": 3}}, "frames.cam.fields"),
    ({"cam": {"topic": "/cam", "fields": {"obs": "x"}, "per_step": 3}}, "frames.cam.fields.obs"),
    ({"cam": {"topic": "/cam", "fields": {"x": "x"}, "per_step": 3, "missing": "zero"}}, "frames.cam.missing"),
    ({"cam": {"topic": "/cam", "fields": {"x": "x"}, "per_step": 3, "fps": 25}}, "frames.cam.fps"),
    ({"cam": {"topic": "/cam", "fields": {"ir": "x"}, "per_step": 3},
      "two": {"topic": "/c2", "fields": {"ir": "y"}, "per_step": 3}}, "frames.two"),
])
def test_validation_names_the_field(frames: dict, msg: str) -> None:
    with pytest.raises(MappingError, match=msg):
        validate_mapping({"action": {"topic": "/a", "field": "label"}, "frames": frames})


def test_column_clash_with_continuous() -> None:
    with pytest.raises(MappingError, match="x_00"):
        validate_mapping({"action": {"topic": "/a", "field": "label"},
                          "continuous": {"x_00": {"topic": "/r", "field": "range"}},
                          "frames": {"cam": {"topic": "/cam", "fields": {"x": "x"}, "per_step": 2}}})
    # wide steps get wider indices
    m = validate_mapping({"action": {"topic": "/a", "field": "label"},
                          "frames": {"cam": {"topic": "/cam", "fields": {"x": "x"}, "per_step": 150}}})
    assert m["frames"]["cam"]["columns"][0] == "x_000" and m["frames"]["cam"]["columns"][-2] == "x_149"
