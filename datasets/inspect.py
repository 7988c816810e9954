"""``pipeline inspect LOG``: what is inside a log, and a mapping skeleton to ingest it.

Like ``mcap info`` and ``ros2 bag info``: works on an .mcap file, a folder of them or a ROS 2 bag
folder, and shows the topics, message types and encodings, message counts, rates (Hz), the time
span, every field of each topic (nested fields by dotted path, as a mapping names them) with sample
values from the first ``--samples`` messages, and a commented ``[sources.NAME]`` skeleton guessed
from the types (a ``Twist`` is a drive command, a ``Range`` a continuous column, a string label an
action, an integer ``symbol`` an observation, ...).  ``--json`` prints the same as one JSON object.

Damaged files are read as ``recover = true`` reads them: what is readable is shown with the
damage; the exit status is 2 only when nothing is readable.  Decoding uses the reader layer's
decoder factories (:func:`statemerge.datasets.mcap_io.decoder_factories`).

The command reaches the CLI through ``COMMANDS`` in ``statemerge/registry.py`` (the framework does
not import this layer); heavy imports happen inside the command, so ``pipeline --help`` stays fast.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import click

__all__ = ["inspect_log", "mapping_skeleton", "inspect_command", "flatten"]

_MAX_FIELDS = 60        # fields listed per topic
_MAX_LIST_SCALARS = 3   # values shown of a list of numbers
_DISTINCT = 12          # distinct string values remembered per field


def _short(v: Any, limit: int = 40) -> Any:
    """A JSON-able sample value, strings and bytes shortened."""
    if isinstance(v, bytes | bytearray):
        return f"<{len(v)} bytes>"
    if isinstance(v, str) and len(v) > limit:
        return v[:limit] + f"... ({len(v)} chars)"
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return v


def _is_scalar(v: Any) -> bool:
    return v is None or isinstance(v, bool | int | float | str | bytes | bytearray)


def _children(msg: Any) -> list[tuple[str, Any]] | None:
    """(name, value) of a decoded message's fields: dicts (JSON), ROS 2 slots, protobuf fields."""
    if isinstance(msg, dict):
        return [(str(k), v) for k, v in msg.items()]
    desc = getattr(msg, "DESCRIPTOR", None)
    if desc is not None and hasattr(desc, "fields"):
        return [(f.name, getattr(msg, f.name)) for f in desc.fields]
    slots = getattr(msg, "__slots__", None)
    if slots:
        return [(s, getattr(msg, s, None)) for s in slots]
    return None


def flatten(msg: Any, prefix: str = "", depth: int = 0) -> list[tuple[str, Any]]:
    """Leaf fields of a decoded message as ``(dotted path, value)``: ``magnetic_field.x``; a list of
    messages contributes its first element as ``name[0].field``; a list of scalars is one leaf."""
    kids = _children(msg)
    if kids is None or depth > 8:
        return [(prefix, msg)]
    out: list[tuple[str, Any]] = []
    for name, v in kids:
        path = f"{prefix}.{name}" if prefix else name
        if _is_scalar(v):
            out.append((path, v))
        elif isinstance(v, list | tuple) or type(v).__name__ in ("RepeatedScalarContainer",
                                                               "RepeatedCompositeContainer"):
            seq = list(v)
            if seq and not _is_scalar(seq[0]):
                out.extend(flatten(seq[0], f"{path}[0]", depth + 1))
            else:
                out.append((path, seq))
        else:
            out.extend(flatten(v, path, depth + 1))
    return out


@dataclass
class _Field:
    type: str = ""
    sample: Any = None
    n: int = 0
    lo: float | None = None
    hi: float | None = None
    distinct: list[Any] = field(default_factory=list)
    more_distinct: bool = False

    def add(self, v: Any) -> None:
        t = _type_name(v)
        if not self.type:
            self.type, self.sample = t, v
        elif t != self.type and t != "null":
            self.type = self.type if self.type == "mixed" else ("mixed" if self.type != "null" else t)
        self.n += 1
        if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
            self.lo = v if self.lo is None else min(self.lo, v)
            self.hi = v if self.hi is None else max(self.hi, v)
        if isinstance(v, str | int | type(None)) and not isinstance(v, bool):
            key = v if not isinstance(v, str) or len(v) <= 40 else _short(v)
            if key not in self.distinct:
                if len(self.distinct) < _DISTINCT:
                    self.distinct.append(key)
                else:
                    self.more_distinct = True

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"type": self.type, "sample": _jsonable(self.sample)}
        if self.lo is not None:
            d["min"], d["max"] = self.lo, self.hi
        if self.type in ("str", "int", "null", "mixed") and self.distinct:
            d["distinct"] = [_jsonable(x) for x in self.distinct]
            d["more_distinct"] = self.more_distinct
        return d


def _type_name(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "bool"
    if isinstance(v, int):
        return "int"
    if isinstance(v, float):
        return "float"
    if isinstance(v, str):
        return "str"
    if isinstance(v, bytes | bytearray):
        return "bytes"
    if isinstance(v, list):
        inner = {_type_name(x) for x in v[:20]}
        return f"list[{inner.pop() if len(inner) == 1 else 'mixed' if inner else ''}] of {len(v)}"
    return type(v).__name__


def _jsonable(v: Any) -> Any:
    if isinstance(v, list):
        head = [_short(x) for x in v[:_MAX_LIST_SCALARS]]
        return head + (["..."] if len(v) > _MAX_LIST_SCALARS else [])
    return _short(v)


@dataclass
class _Topic:
    topic: str
    encoding: str
    schema: str
    schema_encoding: str
    count: int = 0
    first: int | None = None
    last: int | None = None
    decoded: int = 0
    decode_error: str | None = None
    fields: dict[str, _Field] = field(default_factory=dict)
    files: set[str] = field(default_factory=set)

    def as_dict(self) -> dict[str, Any]:
        span = (self.last - self.first) / 1e9 if self.first is not None and self.last is not None else None
        rate = (self.count - 1) / span if span and self.count > 1 else None
        return {"topic": self.topic, "message_encoding": self.encoding, "schema": self.schema,
                "schema_encoding": self.schema_encoding, "messages": self.count,
                "first_ns": self.first, "last_ns": self.last, "rate_hz": round(rate, 3) if rate else None,
                "decoded_samples": self.decoded, "decode_error": self.decode_error,
                "fields": {k: f.as_dict() for k, f in list(self.fields.items())[:_MAX_FIELDS]},
                "fields_total": len(self.fields)}


def inspect_log(path: str | Path, samples: int = 100) -> dict[str, Any]:
    """A JSON-able description of a log: source, files, topics (counts, rates, fields), time span,
    damage.  Raises McapInputError when nothing in it is readable."""
    from mcap.records import Channel, Message, Schema

    from statemerge.datasets.mcap_io import (
        Damage,
        McapInputError,
        decoder_factories,
        decoder_for,
        iter_blocks,
        resolve_source,
    )
    from statemerge.pipeline.errors import InputError

    src = resolve_source(path)
    topics: dict[str, _Topic] = {}
    files_out: list[dict[str, Any]] = []
    damages: list[Damage] = []
    errors: list[str] = []
    for f in src.files:
        factories = decoder_factories()
        schemas: dict[int, Schema] = {}
        chans: dict[int, tuple[_Topic, Any]] = {}
        n_msgs, n_damage, t0, t1 = 0, len(damages), None, None
        spans: dict[str, list[int]] = {}  # topic -> [first, last] log time in this file
        try:
            for blk in iter_blocks(f, recover=True, damages=damages):
                records: list[Any] = blk.records
                for rec in records:
                    typ = type(rec)
                    if typ is Message:
                        n_msgs += 1
                        t = rec.log_time
                        t0 = t if t0 is None else min(t0, t)
                        t1 = t if t1 is None else max(t1, t)
                        ch = chans.get(rec.channel_id)
                        if ch is None:
                            continue
                        tp, dec = ch
                        tp.count += 1
                        tp.first = t if tp.first is None else min(tp.first, t)
                        tp.last = t if tp.last is None else max(tp.last, t)
                        sp = spans.get(tp.topic)
                        if sp is None:
                            spans[tp.topic] = [t, t]
                        else:
                            sp[0], sp[1] = min(sp[0], t), max(sp[1], t)
                        if dec is not None and tp.decoded < samples and tp.decode_error is None:
                            try:
                                msg = dec(rec.data)
                            except Exception as exc:  # noqa: BLE001 - shown, not fatal
                                from statemerge.datasets.mcap_errors import exc_text

                                tp.decode_error = f"message at log time {t} ns: {exc_text(exc)}"
                                continue
                            tp.decoded += 1
                            for name, v in flatten(msg):
                                if name not in tp.fields and len(tp.fields) >= 4 * _MAX_FIELDS:
                                    continue
                                tp.fields.setdefault(name, _Field()).add(v)
                    elif typ is Schema:
                        schemas.setdefault(rec.id, rec)
                    elif typ is Channel and rec.id not in chans:
                        schema = schemas.get(rec.schema_id)
                        known = topics.get(rec.topic)
                        if known is None:
                            known = topics[rec.topic] = _Topic(rec.topic, rec.message_encoding,
                                                            schema.name if schema else "",
                                                            schema.encoding if schema else "")
                        tp = known
                        tp.files.add(f.name)
                        try:
                            dec = decoder_for(factories, rec.message_encoding, schema)
                            if dec is None:
                                tp.decode_error = (f"no decoder for message encoding '{rec.message_encoding}' "
                                                   f"(supported: json, cdr, protobuf)")
                        except ValueError as exc:
                            dec, tp.decode_error = None, f"schema cannot be parsed: {exc}"
                        chans[rec.id] = (tp, dec)
        except InputError as exc:  # not MCAP at all, empty, a special file: nothing of this file is readable
            errors.append(str(exc))
        files_out.append({"file": str(f), "bytes": f.stat().st_size, "messages": n_msgs, "first_ns": t0,
                          "last_ns": t1, "damage": [d.as_dict() for d in damages[n_damage:]], "_spans": spans})
    notes = _overlaps(files_out)
    n_total = sum(x["messages"] for x in files_out)
    if not topics and n_total == 0:
        why = errors[0] if errors else (damages[0].error() if damages else "")
        raise McapInputError(f"{src.root}: nothing readable: {why or 'no channels and no messages'}")
    firsts = [x["first_ns"] for x in files_out if x["first_ns"] is not None]
    lasts = [x["last_ns"] for x in files_out if x["last_ns"] is not None]
    return {
        "source": {"path": str(src.root), "kind": src.kind, "files": len(src.files),
                   "bytes": sum(x["bytes"] for x in files_out)},
        "messages": n_total,
        "start_ns": min(firsts) if firsts else None, "end_ns": max(lasts) if lasts else None,
        "duration_s": (max(lasts) - min(firsts)) / 1e9 if firsts else None,
        "files": files_out,
        "errors": errors,
        "notes": notes,
        "damaged": bool(errors) or any(x["damage"] for x in files_out),
        "bag_message_counts": dict(src.bag_message_counts),
        "topics": [topics[t].as_dict() for t in sorted(topics)],
        "samples_per_topic": samples,
    }


def _overlaps(files_out: list[dict[str, Any]]) -> list[str]:
    """Notes on files of a folder whose topics overlap in time (ingest needs episode.per_file then)."""
    notes = []
    for a, b in zip(files_out, files_out[1:]):
        sa, sb = a.pop("_spans"), b["_spans"]
        bad = sorted(t for t in set(sa) & set(sb) if sb[t][0] < sa[t][1])
        if bad:
            notes.append(f"{Path(b['file']).name} overlaps {Path(a['file']).name} in time on {len(bad)} topic(s) "
                         f"(e.g. {bad[0]}): two runs, or a clock that restarts; ingest them with "
                         f"episode = {{ per_file = true }}")
    if files_out:
        files_out[-1].pop("_spans", None)
    return notes


# --- the mapping skeleton -----------------------------------------------------------------------

_TWIST = "geometry_msgs/msg/Twist"
_COMPASS = ("sensor_msgs/msg/MagneticField",)


def _column(topic: str, fname: str, taken: set[str]) -> str:
    base = re.sub(r"[^A-Za-z0-9_]", "_", topic.strip("/")).strip("_").lower() or "column"
    if fname not in ("range", "value", "data", "reading"):
        base = f"{base}_{re.sub(r'[^A-Za-z0-9_]', '_', fname.split('.')[-1])}"
    if not re.match(r"^[A-Za-z_]", base):
        base = "c_" + base
    name, k = base, 2
    while name in taken or name in ("episode", "step", "t_ns", "action", "obs", "reward"):
        name, k = f"{base}_{k}", k + 1
    taken.add(name)
    return name


def _toml(v: Any) -> str:
    return json.dumps(v)


def _info(t: dict[str, Any]) -> str:
    rate = f" at {t['rate_hz']:g} Hz" if t["rate_hz"] else ""
    schema = t["schema"] or "schemaless"
    return f"{t['topic']}: {t['messages']} msgs{rate}, {schema} ({t['message_encoding']})"


def mapping_skeleton(info: dict[str, Any], name: str = "my_robot") -> str:
    """A commented ``[sources.NAME]`` TOML table guessed from the topics' types (check every line)."""
    topics = [t for t in info["topics"] if t["messages"]]
    S = f"sources.{name}"
    lines = [f"# Mapping skeleton for {info['source']['path']}, guessed from the message types by `pipeline inspect`:",
             "# check every line (docs/log-sources.md lists every key), then use it as mapping = \"@" + S + "\".",
             f"[{S}]", f"description = {_toml('log ' + Path(info['source']['path']).name)}", ""]
    used: set[str] = set()

    def fields(t: dict[str, Any]) -> dict[str, Any]:
        return t["fields"]

    # action: a Twist drive command, else a string label field (a topic named like an action first)
    action = next((t for t in topics if t["schema"] == _TWIST), None)
    label: tuple[dict[str, Any], str] | None = None
    if action is None:
        cands = [(t, f) for t in topics for f, d in fields(t).items() if d["type"] in ("str", "mixed")
                 and not t["topic"].startswith("/truth") and "frame_id" not in f]
        cands.sort(key=lambda c: (not re.search(r"action|cmd|command", c[0]["topic"]), c[1] != "label"))
        label = cands[0] if cands else None
    lines.append(f"[{S}.action]")
    if action is not None:
        used.add(action["topic"])
        lines += [f"# {_info(action)}: the nearest named command in (linear.x, angular.z)",
                  f"topic = {_toml(action['topic'])}",
                  "twist = { forward = [0.3, 0.0], left = [0.0, 1.0], right = [0.0, -1.0] }   # edit: your commands",
                  "max_distance = 0.2"]
    elif label is not None:
        t, f = label
        used.add(t["topic"])
        d = t["fields"][f]
        seen = [x for x in d.get("distinct", []) if isinstance(x, str)]
        lines += [f"# {_info(t)}: a string label", f"topic = {_toml(t['topic'])}", f"field = {_toml(f)}"]
        if seen:
            more = " (and more)" if d.get("more_distinct") else ""
            lines.append(f"labels = {_toml(sorted(seen))}   # seen in the first samples{more}; fixes their order")
    else:
        lines += ["# no Twist or string-label topic found: name the topic and field of the action",
                  "topic = \"/TODO\"", "field = \"TODO\""]
    lines.append("")

    obs: list[str] = []
    cont: list[str] = []
    reward: list[str] = []
    episode: list[str] = []
    truth: list[str] = []
    for t in topics:
        if t["topic"] in used:
            continue
        fs = fields(t)
        top = t["topic"]
        if t["schema"] in _COMPASS and "magnetic_field.x" in fs:
            if not obs:
                obs = [f"[{S}.obs]", f"# {_info(t)}: heading -> compass sectors", f"topic = {_toml(top)}",
                       'fields = ["magnetic_field.x", "magnetic_field.y"]', 'heading = "atan2"', "compass = 8", ""]
                used.add(top)
            continue
        if top.startswith("/truth"):
            for f, d in fs.items():
                if d["type"] in ("int", "float"):
                    col = "state" if f == "state" else _column(top, f, used)
                    truth.append(f"{col} = {{ topic = {_toml(top)}, field = {_toml(f)} }}   # {_info(t)}")
            continue
        for f, d in fs.items():
            if f.startswith("header.") or f.endswith("covariance") or f in ("radiation_type", "field_of_view",
                                                                             "min_range", "max_range"):
                continue
            if f == "reward" and d["type"] in ("float", "int") and not reward:
                reward = [f"[{S}.reward]", f"# {_info(t)}: summed per step", f"topic = {_toml(top)}",
                          f"field = {_toml(f)}", "optional = true", ""]
            elif f == "episode" and d["type"] == "int" and not episode:
                episode = [f"[{S}.episode]", f"# {_info(t)}: each message starts an episode",
                           f"topic = {_toml(top)}", "per_file = true   # the files overlap in time: each is a run"
                           if info.get("notes") else "# per_file = true   # if each file of a folder is its own run",
                           ""]
            elif d["type"] == "int" and not obs and (f == "symbol" or re.search(r"percept|obs|bump", top)):
                hi = d.get("max")
                span = f"   # values seen {int(d['min'])}..{int(hi)}" if isinstance(hi, int | float) else ""
                obs = [f"[{S}.obs]", f"# {_info(t)}: an integer symbol", f"topic = {_toml(top)}",
                       f"field = {_toml(f)}{span}",
                       "# n = N   # its number of values: needed when components are combined", ""]
            elif d["type"] == "str" and not obs:
                seen_s: list[str] = [x for x in d.get("distinct", []) if isinstance(x, str)]
                obs = [f"[{S}.obs]", f"# {_info(t)}: a string symbol", f"topic = {_toml(top)}",
                       f"field = {_toml(f)}", f"symbols = {_toml(sorted(seen_s))}   # seen in the first samples", ""]
            elif d["type"] == "float":
                col = _column(top, f, used)
                cont.append(f"{col} = {{ topic = {_toml(top)}, field = {_toml(f)} }}   # {_info(t)}")
    lines += obs or [f"# [{S}.obs]   # no discrete observation guessed: an integer, string, binned or heading field",
                     ""]
    if cont:
        lines.append(f"[{S}.continuous]")
        lines += cont[:12]
        if len(cont) > 12:
            lines.append(f"# ... {len(cont) - 12} more float fields, see the field list")
        lines.append("")
    if not episode and info.get("notes"):
        episode = [f"[{S}.episode]", "per_file = true   # the files overlap in time: each is its own run", ""]
    lines += reward + episode
    if truth:
        lines += [f"[{S}.truth]   # ground truth (simulators): a separate artifact, never part of the trace"] + truth
    return "\n".join(lines).rstrip() + "\n"


# --- the command --------------------------------------------------------------------------------

def _fmt_t(ns: int | None) -> str:
    if ns is None:
        return "-"
    from statemerge.datasets.mcap_errors import fmt_ns

    return fmt_ns(ns)


def _print(info: dict[str, Any], skeleton: str) -> None:
    src = info["source"]
    click.echo(f"log:       {src['path']}  ({src['kind']}, {src['files']} file{'s' if src['files'] != 1 else ''}, "
               f"{src['bytes']} bytes)")
    click.echo(f"messages:  {info['messages']}")
    if info["start_ns"] is not None:
        click.echo(f"start:     {_fmt_t(info['start_ns'])}")
        click.echo(f"end:       {_fmt_t(info['end_ns'])}")
        click.echo(f"duration:  {info['duration_s']:.9f} s")
    if src["files"] > 1:
        click.echo("files:")
        for f in info["files"]:
            click.echo(f"  {Path(f['file']).name}  {f['bytes']} bytes, {f['messages']} msgs, "
                       f"{_fmt_t(f['first_ns'])} .. {_fmt_t(f['last_ns'])}")
    dmg = [d for f in info["files"] for d in f["damage"]]
    if dmg or info["errors"]:
        click.echo("damage (read as recover = true reads it):")
        for e in info["errors"]:
            click.echo(f"  unreadable: {e}")
        for d in dmg:
            lost = "unknown" if d["messages_lost"] is None else d["messages_lost"]
            click.echo(f"  {Path(d['file']).name}: {d['detail']} -- {d['bytes_lost']} bytes, {lost} messages lost, "
                       f"{d['salvaged_messages']} salvaged")
    else:
        click.echo("damage:    none")
    for note in info.get("notes", []):
        click.echo(f"note:      {note}")
    if info["bag_message_counts"]:
        click.echo(f"bag metadata: {sum(info['bag_message_counts'].values())} messages in "
                   f"{len(info['bag_message_counts'])} topics")
    click.echo("topics:")
    w = max([len(t["topic"]) for t in info["topics"]] + [5])
    for t in info["topics"]:
        rate = f"{t['rate_hz']:9.3f} Hz" if t["rate_hz"] else "        - Hz"
        schema = f"{t['schema'] or 'schemaless'} ({t['schema_encoding'] or 'no schema'})"
        click.echo(f"  {t['topic']:<{w}}  {t['messages']:>8} msgs  {rate}  {t['message_encoding']:<9} {schema}")
    click.echo(f"fields (from the first {info['samples_per_topic']} messages of each topic):")
    for t in info["topics"]:
        click.echo(f"  {t['topic']}")
        if t["decode_error"]:
            click.echo(f"    (cannot decode: {t['decode_error']})")
        fw = max([len(k) for k in t["fields"]] + [5])
        for k, d in t["fields"].items():
            rng = f"  min {d['min']:g} max {d['max']:g}" if "min" in d else ""
            dist = ""
            if d.get("distinct") and d["type"] in ("str", "mixed", "null") or (d["type"] == "int" and d.get("distinct")
                                                                                and len(d["distinct"]) <= 8):
                dist = f"  values {d['distinct']}{' ...' if d.get('more_distinct') else ''}"
            click.echo(f"    {k:<{fw}}  {d['type']:<12} {json.dumps(d['sample'], default=str)[:50]}{rng}{dist}")
        if t["fields_total"] > len(t["fields"]):
            click.echo(f"    ... {t['fields_total'] - len(t['fields'])} more fields (--json lists the first "
                       f"{len(t['fields'])})")
    click.echo("mapping skeleton:")
    click.echo("  " + skeleton.rstrip().replace("\n", "\n  "))


@click.command("inspect")
@click.argument("log", type=click.Path(exists=False))
@click.option("--samples", default=100, show_default=True, type=click.IntRange(min=1),
              help="Messages decoded per topic for the field list.")
@click.option("--name", "source_name", default=None, help="NAME in the [sources.NAME] skeleton (default: the log's "
                                                           "file name).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object (the skeleton under 'mapping_skeleton').")
def inspect_command(log: str, samples: int, source_name: str | None, as_json: bool) -> None:
    """Show what is in LOG (an .mcap file, a folder of them, or a ROS 2 bag folder) and a mapping skeleton."""
    info = inspect_log(log, samples=samples)
    name = source_name or re.sub(r"[^A-Za-z0-9_]", "_", Path(log).stem) or "my_robot"
    skeleton = mapping_skeleton(info, name)
    if as_json:
        click.echo(json.dumps({**info, "mapping_skeleton": skeleton}, indent=1, sort_keys=True, default=str))
        return
    _print(info, skeleton)
