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

Keys (every topic entry takes ``topic`` and ``field``; ``optional = true`` lets the topic be absent):

``action`` (required)
    ``field`` a string label (JSON ``null`` = no action, the episode's last step), or an integer
    index into ``labels``; ``labels = [...]`` lists the allowed labels (others are an error) and
    fixes the dictionary order.  Or ``twist = {label = [v1, v2, ...]}`` with ``fields`` (default
    ``["linear.x", "angular.z"]``): the nearest named command; ``max_distance`` bounds the distance.
``control``
    ``{topic = ...}``: one step per message of that topic (default: the action topic), or
    ``{period_ms = 100}``: steps on a regular grid from the first to the last action message.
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
    file of a folder is an episode (clocks may restart per file).  Absent: one episode.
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

import math
import re
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa

from statemerge.datasets.mcap_io import (
    BadReadingError,
    McapInputError,
    McapSource,
    MissingTopicError,
    TopicData,
    UnknownActionError,
    collect_topics,
)
from statemerge.pipeline.errors import ParamError

__all__ = ["MappingError", "validate_mapping", "check_mapping", "ingest_source", "IngestResult"]

_RESERVED = {"episode", "step", "t_ns", "action", "obs", "reward"}
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class MappingError(ParamError, ValueError):
    """The source mapping is malformed (one line naming the field). A ValueError too, so that
    ``Param(check=)`` reports it as a parameter error of the stage."""


# --- validation ---------------------------------------------------------------------------------

def _err(path: str, msg: str) -> MappingError:
    return MappingError(f"mapping: field '{path}' {msg}")


def _need_dict(v: Any, path: str) -> dict[str, Any]:
    if not isinstance(v, dict):
        raise _err(path, f"must be a table, got {type(v).__name__} {v!r}")
    return v


def _keys(d: dict[str, Any], path: str, allowed: set[str]) -> None:
    bad = sorted(set(d) - allowed)
    if bad:
        raise _err(f"{path}.{bad[0]}" if path else bad[0], f"is not a known key (allowed: {sorted(allowed)})")


def _str(d: dict[str, Any], key: str, path: str, required: bool = True) -> str | None:
    v = d.get(key)
    if v is None:
        if required:
            raise _err(f"{path}.{key}", "is required")
        return None
    if not isinstance(v, str) or not v:
        raise _err(f"{path}.{key}", f"must be a non-empty string, got {v!r}")
    return v


def _num(v: Any, path: str, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise _err(path, f"must be a finite number, got {v!r}")
    if positive and v <= 0:
        raise _err(path, f"must be > 0, got {v!r}")
    return float(v)


def _bool(d: dict[str, Any], key: str, path: str) -> bool:
    v = d.get(key, False)
    if not isinstance(v, bool):
        raise _err(f"{path}.{key}", f"must be true or false, got {v!r}")
    return v


_TOPIC_KEYS = {"topic", "field", "optional"}


def _topic_entry(v: Any, path: str, extra: set[str] = frozenset(), need_field: bool = True) -> dict[str, Any]:
    d = _need_dict(v, path)
    _keys(d, path, _TOPIC_KEYS | set(extra))
    out = {"topic": _str(d, "topic", path), "optional": _bool(d, "optional", path)}
    if "fields" not in extra or "fields" not in d:
        out["field"] = _str(d, "field", path, required=need_field)
    return out


def _str_list(v: Any, path: str) -> list[str]:
    if not isinstance(v, list) or not v or not all(isinstance(x, str) and x for x in v):
        raise _err(path, f"must be a non-empty list of strings, got {v!r}")
    if len(set(v)) != len(v):
        raise _err(path, f"has duplicates: {v!r}")
    return list(v)


def _component(v: Any, path: str) -> dict[str, Any]:
    d = _need_dict(v, path)
    extra = {"symbols", "bins", "compass", "offset_deg", "heading", "fields", "n"}
    out = _topic_entry(d, path, extra, need_field="fields" not in d)
    kinds = [k for k in ("symbols", "bins", "compass") if k in d]
    if len(kinds) > 1:
        raise _err(path, f"may have only one of symbols, bins, compass; got {kinds}")
    if "fields" in d:
        out["fields"] = _str_list(d["fields"], f"{path}.fields")
        if len(out["fields"]) != 2 or d.get("heading") != "atan2":
            raise _err(f"{path}.fields", "must be two fields [x, y] together with heading = \"atan2\"")
        if "compass" not in d:
            raise _err(f"{path}.heading", "needs compass = N (the number of sectors)")
    elif "heading" in d:
        raise _err(f"{path}.heading", "needs fields = [x, y]")
    if "symbols" in d:
        out["symbols"] = _str_list(d["symbols"], f"{path}.symbols")
        out["n"] = len(out["symbols"])
        out["kind"] = "symbols"
    elif "bins" in d:
        e = d["bins"]
        if not isinstance(e, list) or not e:
            raise _err(f"{path}.bins", f"must be a non-empty list of bin edges, got {e!r}")
        edges = [_num(x, f"{path}.bins") for x in e]
        if any(b <= a for a, b in zip(edges, edges[1:])):
            raise _err(f"{path}.bins", f"must be strictly increasing, got {e!r}")
        out["bins"] = edges
        out["n"] = len(edges) + 1
        out["kind"] = "bins"
    elif "compass" in d:
        c = d["compass"]
        if isinstance(c, bool) or not isinstance(c, int) or c < 2:
            raise _err(f"{path}.compass", f"must be an integer >= 2, got {c!r}")
        out["n"] = c
        out["offset_deg"] = _num(d.get("offset_deg", 0.0), f"{path}.offset_deg")
        out["kind"] = "compass"
    else:
        out["kind"] = "int"
        if "n" in d:
            n = d["n"]
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise _err(f"{path}.n", f"must be an integer >= 1, got {n!r}")
            out["n"] = n
    if "offset_deg" in d and out["kind"] != "compass":
        raise _err(f"{path}.offset_deg", "only applies with compass = N")
    return out


def validate_mapping(mapping: Any) -> dict[str, Any]:
    """Check a mapping and return its normalised form; raises MappingError naming the bad field."""
    m = _need_dict(mapping, "<mapping>")
    _keys(m, "", {"action", "control", "obs", "continuous", "reward", "episode", "truth", "description", "frames"})
    if "action" not in m:
        raise _err("action", "is required (which topic and field is the action)")
    a = _need_dict(m["action"], "action")
    action = _topic_entry(a, "action", {"labels", "twist", "fields", "max_distance"}, need_field="twist" not in a)
    if action["optional"]:
        raise _err("action.optional", "cannot be true: the action topic defines the trace")
    if "labels" in a:
        action["labels"] = _str_list(a["labels"], "action.labels")
    if "twist" in a:
        tw = _need_dict(a["twist"], "action.twist")
        if not tw:
            raise _err("action.twist", "must name at least one command")
        fields = _str_list(a.get("fields", ["linear.x", "angular.z"]), "action.fields")
        cmds: dict[str, list[float]] = {}
        for lab, vec in tw.items():
            if not isinstance(vec, list) or len(vec) != len(fields):
                raise _err(f"action.twist.{lab}", f"must be a list of {len(fields)} numbers ({fields}), got {vec!r}")
            cmds[lab] = [_num(x, f"action.twist.{lab}") for x in vec]
        action["twist"] = cmds
        action["fields"] = fields
        if "labels" in action:
            raise _err("action.labels", "is implied by action.twist (its keys, in order)")
        action["labels"] = list(cmds)
        if "max_distance" in a:
            action["max_distance"] = _num(a["max_distance"], "action.max_distance", positive=True)
    else:
        for k in ("fields", "max_distance"):
            if k in a:
                raise _err(f"action.{k}", "only applies with action.twist")
    out: dict[str, Any] = {"action": action}

    ctl = _need_dict(m.get("control", {"topic": action["topic"]}), "control")
    _keys(ctl, "control", {"topic", "period_ms"})
    if ("topic" in ctl) == ("period_ms" in ctl):
        raise _err("control", "must have exactly one of topic or period_ms")
    out["control"] = ({"topic": _str(ctl, "topic", "control")} if "topic" in ctl
                      else {"period_ms": _num(ctl["period_ms"], "control.period_ms", positive=True)})

    obs = m.get("obs")
    if obs is not None:
        comps = obs if isinstance(obs, list) else [obs]
        if not comps:
            raise _err("obs", "must not be an empty list")
        out["obs"] = [_component(c, f"obs[{i}]" if isinstance(obs, list) else "obs") for i, c in enumerate(comps)]
        if len(comps) > 1:
            for i, c in enumerate(out["obs"]):
                if "n" not in c:
                    raise _err(f"obs[{i}].n", "is required when components are combined (number of values)")
    else:
        out["obs"] = []

    cont = _need_dict(m.get("continuous", {}), "continuous")
    out["continuous"] = {}
    for name, e in cont.items():
        path = f"continuous.{name}"
        if not _NAME.match(name) or name in _RESERVED:
            raise _err(path, f"is not a usable column name (reserved: {sorted(_RESERVED)})")
        ent = _topic_entry(e, path, {"scale", "clip"})
        ent["scale"] = _num(e.get("scale", 1.0), f"{path}.scale")
        if "clip" in e:
            c = e["clip"]
            if not isinstance(c, list) or len(c) != 2:
                raise _err(f"{path}.clip", f"must be [lo, hi], got {c!r}")
            lo, hi = _num(c[0], f"{path}.clip"), _num(c[1], f"{path}.clip")
            if hi < lo:
                raise _err(f"{path}.clip", f"must have lo <= hi, got {c!r}")
            ent["clip"] = [lo, hi]
        out["continuous"][name] = ent

    out["reward"] = _topic_entry(m["reward"], "reward") if "reward" in m else None

    ep = m.get("episode")
    if ep is None:
        out["episode"] = None
    else:
        ep = _need_dict(ep, "episode")
        if ep.get("per_file") is not None:
            _keys(ep, "episode", {"per_file"})
            out["episode"] = {"per_file": _bool(ep, "per_file", "episode")} if ep["per_file"] else None
        else:
            out["episode"] = _topic_entry(ep, "episode", need_field=False)

    truth = _need_dict(m.get("truth", {}), "truth")
    out["truth"] = {}
    for name, e in truth.items():
        path = f"truth.{name}"
        if not _NAME.match(name) or name in {"episode", "step", "t_ns"}:
            raise _err(path, "is not a usable column name")
        out["truth"][name] = _topic_entry(e, path)
    out["frames"] = _frames_entries(m.get("frames", {}), out)
    return out


def check_mapping(mapping: Any) -> None:
    """The ``check=`` hook of the ingest stage's ``mapping`` param."""
    validate_mapping(mapping)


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

    def topic(self, topic: str, path: str, optional: bool = False) -> TopicData | None:
        td = self.data.get(topic)
        if td is None:
            if optional:
                return None
            present = ", ".join(f"'{t}' ({n} msgs)" for t, n in sorted(self.counts.items())) or "none"
            raise MissingTopicError(f"{self.source.root}: topic '{topic}' (mapping field '{path}') has no messages "
                                    f"in the log; topics present: {present}")
        return td

    @staticmethod
    def where(td: TopicData, k: int) -> str:
        return (f"{td.files[td.file_idx[k]]}: topic '{td.topic}': message at log time {int(td.t_ns[k])} ns "
                f"(byte offset {int(td.offsets[k])})")


def _floats(ctx: _Ctx, td: TopicData, fname: str, what: str) -> np.ndarray:
    vals = td.values[fname]
    try:
        arr = np.asarray(vals, dtype=np.float64)
        if arr.ndim != 1:
            raise ValueError("not a scalar")
    except (TypeError, ValueError):
        for k, v in enumerate(vals):
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise BadReadingError(f"{ctx.where(td, k)}: field '{fname}' ({what}) is not a number: {v!r}") from None
        raise
    bad = ~np.isfinite(arr)
    if bad.any():
        k = int(np.argmax(bad))
        raise BadReadingError(f"{ctx.where(td, k)}: field '{fname}' ({what}) is {arr[k]}, not a finite reading")
    return arr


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
                                    f"topic '{td.topic}' (mapping field '{path}') has no messages in this file")
        order = tm[np.argsort(td.t_ns[tm], kind="stable")]
        ts = td.t_ns[order]
        if mode == "hold":
            i = np.searchsorted(ts, T, side="right") - 1
            bad = i < 0
            if bad.any():
                k = int(np.argmax(bad))
                raise McapInputError(f"{_step_where(ctx, step_td, step_src, sm[k], T[k])}: topic '{td.topic}' "
                                     f"(mapping field '{path}') has no message at or before this step "
                                     f"(its first message is at {int(ts[0])} ns)")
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
                raise McapInputError(f"{_step_where(ctx, step_td, step_src, sm[k], T[k])}: topic '{td.topic}' "
                                     f"(mapping field '{path}') has no message within {tol_ns / 1e6:g} ms "
                                     f"(nearest is {int(dt[k]) / 1e6:g} ms away)")
            out[sm] = order[pick]
    return out


def _step_where(ctx: _Ctx, step_td: TopicData | None, step_src: np.ndarray, k: int, t: int) -> str:
    if step_td is not None and step_src[k] >= 0:
        return f"{step_td.files[step_td.file_idx[step_src[k]]]}: control step at log time {int(t)} ns"
    return f"{ctx.source.root}: control step at log time {int(t)} ns"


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
                    f"{ctx.where(td, k)}: command {tuple(float(x) for x in X[k])} is not a known action: "
                    f"nearest named command '{a['labels'][idx[k]]}' is {d[k, idx[k]]:.3g} away "
                    f"(max_distance {a['max_distance']:g})")
        return idx.astype(np.int64), list(a["labels"])
    vals = td.values[a["field"]]
    labels: list[str] | None = a.get("labels")
    if labels is not None:
        lut = {lab: i for i, lab in enumerate(labels)}
    else:
        lut = {}
    idx = np.empty(len(vals), dtype=np.int64)
    for k, v in enumerate(vals):
        if v is None:
            idx[k] = -1
        elif type(v) is str:
            i = lut.get(v)
            if i is None:
                if labels is not None:
                    raise UnknownActionError(f"{ctx.where(td, k)}: unknown action label '{v}' in field "
                                             f"'{a['field']}'; known labels: {labels}")
                i = lut[v] = len(lut)
            idx[k] = i
        elif isinstance(v, int) and not isinstance(v, bool) and labels is not None:
            if not 0 <= v < len(labels):
                raise UnknownActionError(f"{ctx.where(td, k)}: action index {v} in field '{a['field']}' is not "
                                         f"in 0..{len(labels) - 1} (labels {labels})")
            idx[k] = v
        else:
            raise UnknownActionError(f"{ctx.where(td, k)}: action field '{a['field']}' must be a string label"
                                     f"{' or an index into labels' if labels else ''}, got {v!r}")
    if labels is None:
        # deterministic dictionary: sorted labels (first-appearance order depends on the log)
        found = sorted(lut, key=lambda s: s)
        remap = np.asarray([found.index(lab) for lab in lut], dtype=np.int64)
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
                raise BadReadingError(f"{ctx.where(td, k)}: field '{c['field']}' ({path}) has symbol {v!r}, "
                                      f"not one of {c['symbols']}")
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
    vals = td.values[c["field"]]
    try:
        arr = np.asarray(vals)
        ok = arr.ndim == 1 and (arr.dtype.kind in "iu" or arr.size == 0)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        for k, v in enumerate(vals):
            if isinstance(v, bool) or not isinstance(v, int):
                raise BadReadingError(f"{ctx.where(td, k)}: field '{c['field']}' ({path}) must be an integer "
                                      f"symbol, got {v!r}")
    arr = np.asarray(vals, dtype=np.int64)
    hi = c.get("n")
    bad = (arr < 0) | (arr >= hi) if hi is not None else arr < 0
    if bad.any():
        k = int(np.argmax(bad))
        rng = f"0..{hi - 1}" if hi is not None else ">= 0"
        raise BadReadingError(f"{ctx.where(td, k)}: field '{c['field']}' ({path}) has symbol {int(arr[k])}, "
                              f"not in {rng}")
    return arr


def ingest_source(source: McapSource, mapping: dict[str, Any], *, align: str = "hold", tolerance_ms: float = 50.0,
                  recover: bool = False) -> IngestResult:
    """Read ``source`` through ``mapping`` into a TRACE table (+ TRUTH table and a report)."""
    m = validate_mapping(mapping)
    if align not in ("hold", "nearest"):
        raise ParamError(f"align must be 'hold' or 'nearest', got {align!r}")
    tol_ns = int(round(float(tolerance_ms) * 1e6))
    want, roles = _wanted(m)
    data, counts, damages = collect_topics(source, want, recover=recover)
    ctx = _Ctx(source, data, counts)
    a = m["action"]
    atd = ctx.topic(a["topic"], "action.topic")

    # control steps -----------------------------------------------------------------------------
    if "topic" in m["control"]:
        ctd = ctx.topic(m["control"]["topic"], "control.topic")
        cseg = _segments(m, ctd)
        order = np.lexsort((ctd.t_ns, cseg))  # stable: by segment, then time
        steps_t = ctd.t_ns[order]
        steps_seg = cseg[order]
        step_src = order  # index into ctd of each step
        step_td: TopicData | None = ctd
    else:
        per = int(round(m["control"]["period_ms"] * 1e6))
        aseg = _segments(m, atd)
        ts, ss = [], []
        for seg in np.unique(aseg):
            t = atd.t_ns[aseg == seg]
            g = np.arange(int(t.min()), int(t.max()) + 1, per, dtype=np.int64)
            ts.append(g)
            ss.append(np.full(g.size, seg, dtype=np.int64))
        steps_t, steps_seg = np.concatenate(ts), np.concatenate(ss)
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
    elif ep.get("per_file"):
        ep_raw = steps_seg
    else:
        etd = ctx.topic(ep["topic"], "episode.topic", ep["optional"])
        if etd is None:
            ep_raw = steps_seg * 0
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
            td = ctx.topic(c["topic"], f"{path}.topic")
            sym = _component_values(ctx, c, td, path)
            obs += mult * sym[aligned(td, path)]
            mult *= c.get("n", 1)
        if obs.size and obs.max() > np.iinfo(np.int32).max:
            raise MappingError("mapping: field 'obs' combines to more symbols than fit in int32")
    cont: dict[str, np.ndarray] = {}
    for name, e in m["continuous"].items():
        path = f"continuous.{name}"
        td = ctx.topic(e["topic"], f"{path}.topic", e["optional"])
        if td is None:
            continue
        if "clip" in e:
            raw = td.values[e["field"]]
            arr = np.asarray(raw, dtype=np.float64) if raw else np.zeros(0)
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
            td = ctx.topic(e["topic"], f"{path}.topic", e["optional"])
            if td is None:
                continue
            if name == "state":
                vals = td.values[e["field"]]
                bad = [k for k, v in enumerate(vals) if isinstance(v, bool) or not isinstance(v, int)]
                if bad:
                    raise BadReadingError(f"{ctx.where(td, bad[0])}: field '{e['field']}' ({path}) must be an "
                                          f"integer state, got {vals[bad[0]]!r}")
                v = np.asarray(vals, dtype=np.int64)[aligned(td, path)]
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

_FRAMES_KEYS = {"topic", "fields", "per_step", "window", "missing", "extra", "optional"}


def _frames_entries(v: Any, out: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Validate the ``frames`` section (see the module docstring); column names must not collide."""
    frames = _need_dict(v, "frames")
    taken = set(out["continuous"])
    res: dict[str, dict[str, Any]] = {}
    for name, e in frames.items():
        path = f"frames.{name}"
        if not _NAME.match(name) or name in _RESERVED:
            raise _err(path, f"is not a usable name (reserved: {sorted(_RESERVED)})")
        d = _need_dict(e, path)
        _keys(d, path, _FRAMES_KEYS)
        ent: dict[str, Any] = {"topic": _str(d, "topic", path), "optional": _bool(d, "optional", path)}
        fields = _need_dict(d.get("fields"), f"{path}.fields")
        if not fields:
            raise _err(f"{path}.fields", "must map at least one column prefix to a message field")
        ent["fields"] = {}
        for prefix, fld in fields.items():
            if not _NAME.match(prefix) or prefix in _RESERVED:
                raise _err(f"{path}.fields.{prefix}", "is not a usable column prefix")
            if not isinstance(fld, str) or not fld:
                raise _err(f"{path}.fields.{prefix}", f"must be a message field name, got {fld!r}")
            ent["fields"][prefix] = fld
        f = d.get("per_step")
        if isinstance(f, bool) or not isinstance(f, int) or not 1 <= f <= 100_000:
            raise _err(f"{path}.per_step", f"must be an integer in 1..100000 (frames per control step), got {f!r}")
        ent["per_step"] = f
        for key, allowed, default in (("window", ("before", "after"), "before"), ("missing", ("nan", "error"), "nan"),
                                      ("extra", ("last", "first", "error"), "last")):
            val = d.get(key, default)
            if val not in allowed:
                raise _err(f"{path}.{key}", f"must be one of {list(allowed)}, got {val!r}")
            ent[key] = val
        width = max(2, len(str(f - 1)))
        cols = [f"{p}_{i:0{width}d}" for p in ent["fields"] for i in range(f)] + [f"{name}_frames"]
        clash = sorted((set(cols) & taken) | (set(cols) & _RESERVED))
        if clash:
            raise _err(path, f"makes column {clash[0]!r}, which another mapping entry already makes")
        taken |= set(cols)
        ent["columns"] = cols
        res[name] = ent
    return res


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
