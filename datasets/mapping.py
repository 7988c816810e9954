"""Source mapping: which MCAP topics and fields make the canonical trace, and how to align them.

A mapping is a plain dict, usually a ``[sources.NAME]`` table of the experiment config that the
ingest stage references as ``mapping = "@sources.NAME"``.  Attaching a new robot whose message
types are standard is config only::

    [sources.my_robot]
    control = { topic = "/cmd_vel" }          # one control step per message (default: the action topic)
    reward  = { topic = "/reward", field = "reward" }
    episode = { topic = "/episode" }          # each message starts an episode

    [sources.my_robot.action]                 # Twist -> nearest named command in (linear.x, angular.z)
    topic = "/cmd_vel"
    twist = { forward = [0.25, 0.0], left = [0.0, 0.8], right = [0.0, -0.8] }
    max_distance = 0.2

    [sources.my_robot.obs]                    # discrete symbol: heading -> 8 compass sectors
    topic = "/imu/mag"
    fields = ["magnetic_field.x", "magnetic_field.y"]
    heading = "atan2"
    compass = 8

    [sources.my_robot.continuous]             # float columns, e.g. "ir_front" in metres
    ir_front = { topic = "/range/front", field = "range" }

Keys (every topic entry takes ``topic`` and ``field``; ``optional = true`` lets the topic be absent;
the schema is checked by :mod:`statemerge.datasets.mapping_spec`):

``action`` (required)
    ``field`` a string label (JSON ``null`` = no action, the episode's last step), or an integer
    index into ``labels``; ``labels = [...]`` lists the allowed labels (others are an error) and
    fixes the dictionary order.  Or ``twist = {label = [v1, v2, ...]}`` with ``fields`` (default
    ``["linear.x", "angular.z"]``): the nearest named command; ``max_distance`` bounds the distance.
``control``
    ``{topic = ...}``: one step per message of that topic (default: the action topic), or
    ``{period_ms = 100}``: steps on a regular grid from the first to the last action message, at
    most :data:`STEPS_PER_MESSAGE` per logged message of the mapped topics (at least
    :data:`MIN_STEP_LIMIT`); more is a ``TooManyStepsError`` (a log time far off).
``obs``
    one discrete component or a list of them, combined as a mixed-radix number (the first component
    is the least significant digit).  A component is an integer ``field`` (``n`` = its number of
    values, needed when combining), a string field with ``symbols = [...]``, a float field with
    ``bins = [edges...]`` (np.digitize: ``len(edges)+1`` symbols), or a heading in radians (``field``,
    or ``fields = [x, y]`` with ``heading = "atan2"``) with ``compass = N`` sectors (sector 0 centred
    on angle 0 + ``offset_deg``).
``continuous``
    ``{name = {topic, field, scale = 1.0, clip = [lo, hi]}}``: float64 columns; with ``clip``, values
    (and +-inf) are clipped; NaN is always an error.
``reward``
    ``{topic, field}``: the sum of the reward messages logged in [t_k, t_{k+1}) is the reward of step
    k; null when there is none.
``episode``
    ``{topic}``: each message starts an episode (steps at or after it); ``{per_file = true}``: each
    file of a folder is its own run and episode (clocks may restart per file), with ``topic`` too
    splitting each file further.  Absent: one episode.  Without ``per_file`` the files of a folder
    are one timeline: files that overlap in time are an ``OverlappingFilesError`` naming both.
``frames``
    ``{name = {topic, fields = {prefix = field, ...}, per_step = F}}``: several messages per control
    step as float64 columns ``<prefix>_00 .. <prefix>_<F-1>`` (e.g. 20 camera frames of a revolution
    -> ``dx_00..dx_19``, ``dy_00..dy_19``) plus ``<name>_frames``, the number of frames the step
    received.  ``window = "before"`` (default) takes the frames logged in (t_{k-1}, t_k] (what was
    perceived before the step's action; the first step takes everything up to t_0), ``"after"``
    those in [t_k, t_{k+1}).  Slots hold the frames in time order.  Fewer than F frames:
    ``missing = "nan"`` (default) leaves NaN in the last slots, ``"error"`` stops; more than F:
    ``extra = "last"`` (default) keeps the F most recent, ``"first"`` the F earliest, ``"error"``
    stops.  Either case is counted in the ingest report and warned about; NaN readings are an error.
``truth``
    ``{name = {topic, field}}``: ground-truth columns (``state`` -> int32, others float64) for the
    separate truth artifact; never part of the trace.

Alignment (a parameter of the ingest, not of the mapping): ``"hold"`` takes the latest message at or
before the step's log time (sample-and-hold at the action's log time), ``"nearest"`` the nearest
message within ``tolerance_ms``.  Both are vectorised with ``np.searchsorted``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa

from statemerge.datasets.mapping_spec import MAX_SYMBOLS, MappingError, check_mapping, validate_mapping
from statemerge.datasets.mcap_errors import fmt_ns
from statemerge.datasets.mcap_errors import name as quote_name
from statemerge.datasets.mcap_io import (
    BadReadingError,
    McapInputError,
    McapSource,
    MissingTopicError,
    TooManyStepsError,
    TopicData,
    UnknownActionError,
    collect_topics,
)
from statemerge.pipeline.errors import ParamError, shorten

__all__ = ["MappingError", "validate_mapping", "check_mapping", "ingest_source", "IngestResult"]

# --- ingest -------------------------------------------------------------------------------------

@dataclass
class IngestResult:
    """trace: Arrow table of schema TRACE; truth: TRUTH table or None; report: JSON-able dict."""

    trace: pa.Table
    truth: pa.Table | None
    report: dict[str, Any]


def _wanted(m: dict[str, Any]) -> tuple[dict[str, list[str]], dict[str, list[str]]]:
    """(topic -> fields to read, topic -> roles) for a normalised mapping."""
    want: dict[str, list[str]] = {}
    roles: dict[str, list[str]] = {}

    def add(topic: str, fields: list[str], role: str) -> None:
        fs = want.setdefault(topic, [])
        for f in fields:
            if f not in fs:
                fs.append(f)
        roles.setdefault(topic, []).append(role)

    a = m["action"]
    add(a["topic"], a.get("fields") if "twist" in a else [a["field"]], "action")
    if "topic" in m["control"] and m["control"]["topic"] != a["topic"]:
        add(m["control"]["topic"], [], "control")
    for i, c in enumerate(m["obs"]):
        add(c["topic"], c.get("fields") or [c["field"]], f"obs[{i}]" if len(m["obs"]) > 1 else "obs")
    for name, e in m["continuous"].items():
        add(e["topic"], [e["field"]], f"continuous.{name}")
    if m["reward"]:
        add(m["reward"]["topic"], [m["reward"]["field"]], "reward")
    if m["episode"] and "topic" in m["episode"]:
        ep = m["episode"]
        add(ep["topic"], [ep["field"]] if ep.get("field") else [], "episode")
    for name, e in m["truth"].items():
        add(e["topic"], [e["field"]], f"truth.{name}")
    for name, e in (m.get("frames") or {}).items():
        add(e["topic"], list(e["fields"].values()), f"frames.{name}")
    return want, roles


class _Ctx:
    """Topic data plus where-to-blame information for error messages."""

    def __init__(self, source: McapSource, data: dict[str, TopicData], counts: dict[str, int]) -> None:
        self.source, self.data, self.counts = source, data, counts

    def need(self, topic: str, path: str) -> TopicData:
        """The topic's data; a MissingTopicError (listing the topics present) when it has none."""
        td = self.topic(topic, path)
        assert td is not None
        return td

    def topic(self, topic: str, path: str, optional: bool = False) -> TopicData | None:
        td = self.data.get(topic)
        if td is None:
            if optional:
                return None
            items = sorted(self.counts.items())
            present = ", ".join(f"{quote_name(t)} ({n} msgs)" for t, n in items[:_LISTED]) or "none"
            if len(items) > _LISTED:
                present += f", ... ({len(items)} topics)"
            raise MissingTopicError(f"{self.source.root}: topic {quote_name(topic)} (mapping field '{path}') has no "
                                    f"messages in the log; topics present: {present}")
        return td

    @staticmethod
    def where(td: TopicData, k: int) -> str:
        return td.where(k)


_LISTED = 20  # topics listed in a missing-topic error


def _first_not(vals: list[Any], ok: Callable[[Any], bool]) -> int:
    return next(k for k, v in enumerate(vals) if not ok(v))


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _floats(ctx: _Ctx, td: TopicData, fname: str, what: str, finite: bool = True) -> np.ndarray:
    """The field as float64 readings.  Types are checked before numpy sees the list: a string
    is not a reading (and a 2 MB one must not become a 2 MB-per-row numpy array)."""
    vals = td.values[fname]
    if not set(map(type, vals)) <= {float, int}:
        k = _first_not(vals, _is_number)
        raise BadReadingError(f"{td.where(k)}: field '{fname}' ({what}) is not a number: {shorten(vals[k])}")
    try:
        arr = np.asarray(vals, dtype=np.float64)
    except OverflowError:
        k = _first_not(vals, lambda v: abs(v) <= 1.7976931348623157e308)
        raise BadReadingError(f"{td.where(k)}: field '{fname}' ({what}) is {shorten(vals[k])}, too large for a "
                              f"float64 reading") from None
    if finite:
        bad = ~np.isfinite(arr)
        if bad.any():
            k = int(np.argmax(bad))
            raise BadReadingError(f"{td.where(k)}: field '{fname}' ({what}) is {arr[k]}, not a finite reading")
    return arr


def _ints(ctx: _Ctx, td: TopicData, fname: str, what: str, lo: int, hi: int, noun: str) -> np.ndarray:
    """The field as int64 values in lo..hi (Python ints are range-checked before numpy converts them)."""
    vals = td.values[fname]
    if not set(map(type, vals)) <= {int}:
        k = _first_not(vals, _is_int)
        raise BadReadingError(f"{td.where(k)}: field '{fname}' ({what}) must be an integer {noun}, got "
                              f"{shorten(vals[k])}")
    if vals and not (lo <= min(vals) and max(vals) <= hi):
        k = _first_not(vals, lambda v: lo <= v <= hi)
        raise BadReadingError(f"{td.where(k)}: field '{fname}' ({what}) has {noun} {shorten(vals[k])}, not in "
                              f"{lo}..{hi}")
    return np.asarray(vals, dtype=np.int64)


def _segments(m: dict[str, Any], td: TopicData) -> np.ndarray:
    per_file = bool(m["episode"] and m["episode"].get("per_file"))
    return td.file_idx.astype(np.int64) if per_file else np.zeros(td.t_ns.size, dtype=np.int64)


def _align(steps_t: np.ndarray, steps_seg: np.ndarray, td: TopicData, td_seg: np.ndarray, mode: str,
           tol_ns: int, ctx: _Ctx, path: str, step_td: TopicData | None, step_src: np.ndarray) -> np.ndarray:
    """Index into ``td`` of the message used at each step (hold / nearest), per segment."""
    out = np.empty(steps_t.size, dtype=np.int64)
    for seg in np.unique(steps_seg):
        sm = np.flatnonzero(steps_seg == seg)
        tm = np.flatnonzero(td_seg == seg)
        T = steps_t[sm]
        if tm.size == 0:
            raise MissingTopicError(f"{ctx.source.files[int(seg)] if steps_seg.any() else ctx.source.root}: "
                                    f"topic {quote_name(td.topic)} (mapping field '{path}') has no messages in "
                                    f"this file")
        order = tm[np.argsort(td.t_ns[tm], kind="stable")]
        ts = td.t_ns[order]
        if mode == "hold":
            i = np.searchsorted(ts, T, side="right") - 1
            bad = i < 0
            if bad.any():
                k = int(np.argmax(bad))
                raise McapInputError(f"{_step_where(ctx, step_td, step_src, sm[k], T[k])}: topic "
                                     f"{quote_name(td.topic)} "
                                     f"(mapping field '{path}') has no message at or before this step "
                                     f"(its first message is at {fmt_ns(int(ts[0]))})")
            out[sm] = order[i]
        else:
            j = np.searchsorted(ts, T, side="left")
            lo = np.clip(j - 1, 0, ts.size - 1)
            hi = np.clip(j, 0, ts.size - 1)
            pick = np.where(np.abs(ts[hi] - T) < np.abs(T - ts[lo]), hi, lo)  # ties: the earlier message
            dt = np.abs(ts[pick] - T)
            bad = dt > tol_ns
            if bad.any():
                k = int(np.argmax(bad))
                raise McapInputError(f"{_step_where(ctx, step_td, step_src, sm[k], T[k])}: topic "
                                     f"{quote_name(td.topic)} "
                                     f"(mapping field '{path}') has no message within {tol_ns / 1e6:g} ms "
                                     f"(nearest is {int(dt[k]) / 1e6:g} ms away)")
            out[sm] = order[pick]
    return out


def _step_where(ctx: _Ctx, step_td: TopicData | None, step_src: np.ndarray, k: int, t: int) -> str:
    if step_td is not None and step_src[k] >= 0:
        return f"{step_td.files[step_td.file_idx[step_src[k]]]}: control step at log time {fmt_ns(int(t))}"
    return f"{ctx.source.root}: control step at log time {fmt_ns(int(t))}"


def _action_labels(ctx: _Ctx, a: dict[str, Any], td: TopicData) -> tuple[np.ndarray, list[str]]:
    """Per action message: label index (-1 = null) and the label list (dictionary order)."""
    if "twist" in a:
        X = np.stack([_floats(ctx, td, f, "action command") for f in a["fields"]], axis=1)
        C = np.asarray(list(a["twist"].values()), dtype=np.float64)
        d = np.linalg.norm(X[:, None, :] - C[None, :, :], axis=2)
        idx = np.argmin(d, axis=1)
        if "max_distance" in a:
            far = d[np.arange(idx.size), idx] > a["max_distance"]
            if far.any():
                k = int(np.argmax(far))
                raise UnknownActionError(
                    f"{td.where(k)}: command {tuple(float(x) for x in X[k])} is not a known action: "
                    f"nearest named command {shorten(a['labels'][idx[k]])} is {d[k, idx[k]]:.3g} away "
                    f"(max_distance {a['max_distance']:g})")
        return idx.astype(np.int64), list(a["labels"])
    vals = td.values[a["field"]]
    labels: list[str] | None = a.get("labels")
    lut: dict[str, int] = {lab: i for i, lab in enumerate(labels)} if labels is not None else {}
    idx = np.empty(len(vals), dtype=np.int64)
    for k, v in enumerate(vals):
        if v is None:
            idx[k] = -1
        elif type(v) is str:
            i = lut.get(v)
            if i is None:
                if labels is not None:
                    raise UnknownActionError(f"{td.where(k)}: unknown action label {shorten(v)} in field "
                                             f"'{a['field']}'; known labels: {shorten(labels, 200)}")
                i = lut[v] = len(lut)
            idx[k] = i
        elif _is_int(v) and labels is not None:
            if not 0 <= v < len(labels):
                raise UnknownActionError(f"{td.where(k)}: action index {shorten(v)} in field '{a['field']}' is not "
                                         f"in 0..{len(labels) - 1} (labels {shorten(labels, 200)})")
            idx[k] = v
        else:
            raise UnknownActionError(f"{td.where(k)}: action field '{a['field']}' must be a string label"
                                     f"{' or an index into labels' if labels else ''}, got {shorten(v)}")
    if labels is None:
        # deterministic dictionary: sorted labels (first-appearance order depends on the log)
        found = sorted(lut)
        rank = {lab: i for i, lab in enumerate(found)}
        remap = np.asarray([rank[lab] for lab in lut], dtype=np.int64)
        idx = np.where(idx >= 0, remap[np.maximum(idx, 0)] if remap.size else idx, -1)
        labels = found
    return idx, labels


def _component_values(ctx: _Ctx, c: dict[str, Any], td: TopicData, path: str) -> np.ndarray:
    """Symbol per message of one discrete observation component, int64 in 0..n-1."""
    kind = c["kind"]
    if kind == "symbols":
        lut = {s: i for i, s in enumerate(c["symbols"])}
        vals = td.values[c["field"]]
        out = np.empty(len(vals), dtype=np.int64)
        for k, v in enumerate(vals):
            i = lut.get(v) if isinstance(v, str) else None
            if i is None:
                raise BadReadingError(f"{td.where(k)}: field '{c['field']}' ({path}) has symbol {shorten(v)}, "
                                      f"not one of {shorten(c['symbols'], 200)}")
            out[k] = i
        return out
    if kind == "bins":
        return np.digitize(_floats(ctx, td, c["field"], path), np.asarray(c["bins"])).astype(np.int64)
    if kind == "compass":
        if "fields" in c:
            x = _floats(ctx, td, c["fields"][0], path)
            y = _floats(ctx, td, c["fields"][1], path)
            ang = np.arctan2(y, x)
        else:
            ang = _floats(ctx, td, c["field"], path)
        n = c["n"]
        width = 2 * np.pi / n
        return (np.floor((ang - np.deg2rad(c["offset_deg"])) / width + 0.5).astype(np.int64)) % n
    hi = c["n"] - 1 if "n" in c else MAX_SYMBOLS
    return _ints(ctx, td, c["field"], path, 0, hi, "symbol")


# control.period_ms: the grid may have at most this many steps per logged message of the mapped topics
# (and at least MIN_STEP_LIMIT): a longer grid is a time span the log does not fill (one message at a
# wrong, far-off log time), and would cost memory in proportion to the span, not to the log.
STEPS_PER_MESSAGE = 100
MIN_STEP_LIMIT = 10_000


def _grid(m: dict[str, Any], atd: TopicData, n_messages: int) -> tuple[np.ndarray, np.ndarray]:
    """Control steps on a regular grid (period_ms) from the first to the last action message, per segment."""
    per_ms = m["control"]["period_ms"]
    per = int(round(per_ms * 1e6))
    if per < 1:
        raise MappingError(f"mapping.control.period_ms: expected at least 1e-06 (1 ns), got {per_ms!r}")
    aseg = _segments(m, atd)
    spans = []
    for seg in np.unique(aseg):
        t = atd.t_ns[aseg == seg]
        t0, t1 = int(t.min()), int(t.max())
        spans.append((seg, t0, t1, (t1 - t0) // per + 1))
    total = sum(s[3] for s in spans)
    limit = max(MIN_STEP_LIMIT, STEPS_PER_MESSAGE * n_messages)
    if total > limit:
        seg, t0, t1, n = max(spans, key=lambda s: s[3])
        where = atd.files[int(seg)] if len(spans) > 1 else (atd.files[0] if len(atd.files) == 1 else "the log")
        raise TooManyStepsError(
            f"{where}: control.period_ms = {per_ms:g} over the action messages' time span {fmt_ns(t0)} .. "
            f"{fmt_ns(t1)} makes {total} steps for {n_messages} logged messages (limit: {STEPS_PER_MESSAGE} "
            f"steps per message, at least {MIN_STEP_LIMIT}); a log time is far off, or period_ms is too small "
            f"for this log")
    ts, ss = [], []
    for seg, t0, _t1, n in spans:
        ts.append(t0 + per * np.arange(n, dtype=np.int64))
        ss.append(np.full(n, seg, dtype=np.int64))
    return np.concatenate(ts), np.concatenate(ss)


def ingest_source(source: McapSource, mapping: dict[str, Any], *, align: str = "hold", tolerance_ms: float = 50.0,
                  recover: bool = False) -> IngestResult:
    """Read ``source`` through ``mapping`` into a TRACE table (+ TRUTH table and a report)."""
    m = validate_mapping(mapping)
    if align not in ("hold", "nearest"):
        raise ParamError(f"align must be 'hold' or 'nearest', got {align!r}")
    tol_ns = int(round(float(tolerance_ms) * 1e6))
    want, roles = _wanted(m)
    per_file = bool(m["episode"] and m["episode"].get("per_file"))
    data, counts, damages = collect_topics(source, want, recover=recover, per_file=per_file)
    ctx = _Ctx(source, data, counts)
    a = m["action"]
    atd = ctx.need(a["topic"], "action.topic")

    # control steps -----------------------------------------------------------------------------
    if "topic" in m["control"]:
        ctd = ctx.need(m["control"]["topic"], "control.topic")
        cseg = _segments(m, ctd)
        order = np.lexsort((ctd.t_ns, cseg))  # stable: by segment, then time
        steps_t = ctd.t_ns[order]
        steps_seg = cseg[order]
        step_src = order  # index into ctd of each step
        step_td: TopicData | None = ctd
    else:
        steps_t, steps_seg = _grid(m, atd, sum(int(td.t_ns.size) for td in data.values()))
        step_src = np.full(steps_t.size, -1, dtype=np.int64)
        step_td = None
    n = steps_t.size

    def aligned(td: TopicData, path: str) -> np.ndarray:
        if step_td is td and "topic" in m["control"]:
            return step_src
        return _align(steps_t, steps_seg, td, _segments(m, td), align, tol_ns, ctx, path, step_td, step_src)

    # action ------------------------------------------------------------------------------------
    aidx_msg, labels = _action_labels(ctx, a, atd)
    aidx = aidx_msg[aligned(atd, "action")]

    # episodes ----------------------------------------------------------------------------------
    ep = m["episode"]
    if ep is None:
        ep_raw = steps_seg * 0
    elif "topic" not in ep:  # per_file only: one episode per file
        ep_raw = steps_seg
    else:
        etd = ctx.topic(ep["topic"], "episode.topic", ep["optional"])
        if etd is None:
            ep_raw = steps_seg.copy()
        else:
            ep_raw = _align(steps_t, steps_seg, etd, _segments(m, etd), "hold", tol_ns, ctx, "episode", step_td,
                            step_src)
            ep_raw = ep_raw + steps_seg * (etd.t_ns.size + 1)  # a new segment (file) is a new episode
    # dense 0..E-1 in order; a change of the episode message starts an episode
    new = np.ones(n, dtype=bool)
    if n:
        new[1:] = ep_raw[1:] != ep_raw[:-1]
    episode = np.cumsum(new) - 1
    starts = np.flatnonzero(new)
    step = np.arange(n) - np.repeat(starts, np.diff(np.append(starts, n))) if n else np.zeros(0, np.int64)

    # observations ------------------------------------------------------------------------------
    obs = None
    if m["obs"]:
        obs = np.zeros(n, dtype=np.int64)
        mult = 1
        for i, c in enumerate(m["obs"]):
            path = f"obs[{i}]" if len(m["obs"]) > 1 else "obs"
            td = ctx.need(c["topic"], f"{path}.topic")
            sym = _component_values(ctx, c, td, path)
            obs += mult * sym[aligned(td, path)]
            mult *= c.get("n", 1)
    cont: dict[str, np.ndarray] = {}
    for name, e in m["continuous"].items():
        path = f"continuous.{name}"
        ctd_opt = ctx.topic(e["topic"], f"{path}.topic", e["optional"])
        if ctd_opt is None:
            continue
        td = ctd_opt
        if "clip" in e:
            arr = _floats(ctx, td, e["field"], path, finite=False)
            if np.isnan(arr).any():
                _floats(ctx, td, e["field"], path)  # raises naming the message
            vals = np.clip(arr, *e["clip"])
        else:
            vals = _floats(ctx, td, e["field"], path)
        cont[name] = vals[aligned(td, path)] * e["scale"]
    frames_report: dict[str, Any] = {}
    cont.update(_frame_columns(ctx, m, steps_t, steps_seg, frames_report))

    # reward: sum over [t_k, t_{k+1}) within the segment --------------------------------------
    reward = np.full(n, np.nan)
    reward_dropped = 0
    if m["reward"]:
        rtd = ctx.topic(m["reward"]["topic"], "reward.topic", m["reward"]["optional"])
        if rtd is not None:
            rv = _floats(ctx, rtd, m["reward"]["field"], "reward")
            rseg = _segments(m, rtd)
            got = np.zeros(n, dtype=bool)
            acc = np.zeros(n)
            for seg in np.unique(rseg):
                sm = np.flatnonzero(steps_seg == seg)
                rm = np.flatnonzero(rseg == seg)
                if sm.size == 0:
                    reward_dropped += rm.size
                    continue
                k = np.searchsorted(steps_t[sm], rtd.t_ns[rm], side="right") - 1
                ok = k >= 0
                reward_dropped += int((~ok).sum())
                np.add.at(acc, sm[k[ok]], rv[rm[ok]])
                got[sm[k[ok]]] = True
            reward = np.where(got, acc, np.nan)

    # tables ------------------------------------------------------------------------------------
    dict_type = pa.dictionary(pa.int32(), pa.string())
    action_arr = pa.DictionaryArray.from_arrays(
        pa.array(aidx.astype(np.int32), mask=aidx < 0), pa.array(labels, type=pa.string()))
    cols: dict[str, pa.Array] = {
        "episode": pa.array(episode.astype(np.int32)),
        "step": pa.array(step.astype(np.int32)),
        "t_ns": pa.array(steps_t.astype(np.int64)),
        "action": action_arr.cast(dict_type),
        "obs": pa.array(obs.astype(np.int32)) if obs is not None else pa.nulls(n, pa.int32()),
        "reward": pa.array(reward, mask=np.isnan(reward), type=pa.float64()),
    }
    for name, v in cont.items():
        cols[name] = pa.array(v.astype(np.float64))
    trace = pa.table(cols)

    truth = None
    if m["truth"]:
        tcols: dict[str, pa.Array] = {"episode": cols["episode"], "step": cols["step"], "t_ns": cols["t_ns"]}
        for name, e in m["truth"].items():
            path = f"truth.{name}"
            ttd = ctx.topic(e["topic"], f"{path}.topic", e["optional"])
            if ttd is None:
                continue
            td = ttd
            if name == "state":
                v = _ints(ctx, td, e["field"], path, -(2**31), 2**31 - 1, "state")[aligned(td, path)]
                tcols["state"] = pa.array(v.astype(np.int32))
            else:
                tcols[name] = pa.array(_floats(ctx, td, e["field"], path)[aligned(td, path)])
        if len(tcols) > 3:
            if "state" not in tcols:
                tcols["state"] = pa.nulls(n, pa.int32())
            truth = pa.table(tcols)

    report = {
        "source": {"path": str(source.root), "kind": source.kind, "files": [str(f) for f in source.files]},
        "align": align, "tolerance_ms": float(tolerance_ms), "recover": bool(recover),
        "topics_mapped": {
            t: {"roles": roles[t], "fields": want[t], "messages": int(data[t].t_ns.size) if t in data else 0,
                "schema": data[t].schema if t in data else None,
                "encoding": data[t].encoding if t in data else None}
            for t in sorted(want)
        },
        "message_counts": {t: int(c) for t, c in sorted(counts.items())},
        "steps": int(n), "episodes": int(episode.max() + 1) if n else 0,
        "action_labels": labels,
        "reward_messages_before_first_step": reward_dropped,
        "lost": [d.as_dict() for d in damages],
        "frames": frames_report,
    }
    return IngestResult(trace, truth, report)


# --- frames: several messages per control step as columns (e.g. camera frames of a revolution) ---

def _frame_columns(ctx: _Ctx, m: dict[str, Any], steps_t: np.ndarray, steps_seg: np.ndarray,
                   report: dict[str, Any]) -> dict[str, np.ndarray]:
    """The ``frames`` columns of every step (n,) each; fills ``report[name]`` with the counts."""
    import warnings

    out: dict[str, np.ndarray] = {}
    n = steps_t.size
    for name, e in (m.get("frames") or {}).items():
        path = f"frames.{name}"
        F = e["per_step"]
        cols = {p: np.full((n, F), np.nan) for p in e["fields"]}
        count = np.zeros(n, dtype=np.int64)
        outside = 0
        td = ctx.topic(e["topic"], f"{path}.topic", e["optional"])
        if td is not None:
            vals = {p: _floats(ctx, td, fld, path) for p, fld in e["fields"].items()}
            fseg = _segments(m, td)
            for seg in np.unique(np.concatenate([steps_seg, fseg])):
                sm = np.flatnonzero(steps_seg == seg)
                fm = np.flatnonzero(fseg == seg)
                fm = fm[np.argsort(td.t_ns[fm], kind="stable")]
                if sm.size == 0 or fm.size == 0:
                    outside += int(fm.size)
                    continue
                T = steps_t[sm]
                if e["window"] == "before":      # frame t belongs to the first step with t <= T
                    k = np.searchsorted(T, td.t_ns[fm], side="left")
                    ok = k < sm.size
                else:                             # the last step with T <= t
                    k = np.searchsorted(T, td.t_ns[fm], side="right") - 1
                    ok = k >= 0
                outside += int((~ok).sum())
                k, fm = k[ok], fm[ok]
                cnt = np.bincount(k, minlength=sm.size)
                count[sm] = cnt
                first = np.concatenate([[0], np.cumsum(cnt)[:-1]])
                rank = np.arange(k.size) - first[k]
                if e["extra"] == "last":
                    slot = rank - np.maximum(cnt[k] - F, 0)
                else:
                    slot = rank
                keep = (slot >= 0) & (slot < F)
                for p in e["fields"]:
                    cols[p][sm[k[keep]], slot[keep]] = vals[p][fm[keep]]
        short = np.flatnonzero(count < F)
        long = np.flatnonzero(count > F)
        for bad, what, policy in ((short, "fewer", "missing"), (long, "more", "extra")):
            if bad.size and e[policy] == "error":
                i = int(bad[0])
                raise McapInputError(f"{ctx.source.root}: topic '{e['topic']}' (mapping field '{path}'): the control "
                                     f"step at log time {int(steps_t[i])} ns has {int(count[i])} frames, {what} than "
                                     f"per_step = {F} ({path}.{policy} = \"error\"; {bad.size} such steps)")
        report[name] = {"per_step": F, "steps": int(n), "steps_short": int(short.size), "steps_long": int(long.size),
                        "frames_missing": int(np.maximum(F - count, 0).sum()),
                        "frames_beyond_per_step": int(np.maximum(count - F, 0).sum()),
                        "frames_outside_steps": outside}
        if short.size or long.size:
            warnings.warn(f"{path}: {short.size} of {n} steps had fewer than {F} frames (NaN slots), {long.size} had "
                          f"more (kept the {e['extra']} {F}); {outside} frames fell outside every step", stacklevel=2)
        width = max(2, len(str(F - 1)))
        for p in e["fields"]:
            for i in range(F):
                out[f"{p}_{i:0{width}d}"] = cols[p][:, i]
        out[f"{name}_frames"] = count.astype(np.float64)
    return out
