"""Generated wrong values for every field of an experiment config: the bad-config suite.

:func:`config_mutations` walks a project's config files (the root ``pipeline.toml`` and its
includes) and, for every field it finds -- ``[pipeline]``, each experiment's ``axes``, ``nodes``
and each node's ``stage``, ``params`` (from the stage's declared :class:`Param` s), ``inputs``,
``over``; the ``[sources]`` mappings, the ``[worlds]`` tables, ``@`` references and templates, the
merge of files -- yields :class:`Mutation` s that must each be refused with the one-line exit 2.
``tests/test_bad_config.py`` runs them through the loader and planner in-process (and a few through
the CLI); ``bench/reliability/bad_config.py`` runs a larger set through the real CLI.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from statemerge.pipeline.config import assemble_config, included_files, read_toml
from statemerge.pipeline.errors import StatemergeError, UsageError
from statemerge.pipeline.execute import load_registry
from statemerge.pipeline.plan import build_plan
from statemerge.pipeline.stage import REGISTRY, StageDef
from statemerge.pipeline.template import template_axes
from statemerge.pipeline.testing import bad_values

__all__ = ["ConfigFile", "Mutation", "DELETE", "config_mutations", "apply_mutation", "to_toml", "read_config_files",
           "plan_outcome", "Outcome", "shrink_axes", "one_per_field"]


class _Delete:
    def __repr__(self) -> str:
        return "<delete>"


#: the value of a mutation that removes the key
DELETE: Any = _Delete()

#: one config file: its name relative to the project root, and its parsed tables
ConfigFile = tuple[str, dict[str, Any]]


@dataclass(frozen=True)
class Mutation:
    """One wrong value at one key of one file (or, with ``raw``, a whole file's bytes)."""

    kind: str                   # the family, e.g. "pipeline.jobs", "node.params", "sources"
    file: str                   # the file changed, relative to the project root
    path: tuple[str, ...]       # the key changed; () with ``raw``
    value: Any = None           # the new value, or DELETE
    experiment: str | None = None  # the experiment whose plan must fail (None: loading must fail)
    node: str | None = None     # for a node's param: the node (runs it if planning accepts the value)
    raw: bytes | None = None

    @property
    def label(self) -> str:
        if self.raw is not None:
            return f"{self.file}: whole file -> {_short(repr(self.raw))}"
        return f"{self.file}: {'.'.join(self.path)} = {_short(repr(self.value))}"

    def names(self) -> list[str]:
        """Words of which an error about this mutation must name at least one (besides the file)."""
        out = [p for p in self.path if p not in ("experiments", "nodes", "params", "inputs")]
        return out or [Path(self.file).name]


def _short(text: str, limit: int = 70) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def apply_mutation(files: Sequence[ConfigFile], m: Mutation) -> list[ConfigFile]:
    """The files with ``m`` applied (deep copies; ``files`` is not changed)."""
    out = []
    for name, data in files:
        if name != m.file or m.raw is not None:
            out.append((name, data))
            continue
        data = copy.deepcopy(data)
        cur = data
        for key in m.path[:-1]:
            cur = cur.setdefault(key, {})
        if m.value is DELETE:
            cur.pop(m.path[-1], None)
        else:
            cur[m.path[-1]] = m.value
        out.append((name, data))
    return out


# ---------------------------------------------------------------- TOML output

def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"no TOML form for {type(v).__name__}")


def to_toml(data: Mapping[str, Any]) -> str:
    """``data`` as TOML: one ``[table]`` per top-level key, inline values below it."""
    lines = []
    for k, v in data.items():
        if isinstance(v, Mapping):
            lines.append(f"[{json.dumps(str(k))}]")
            lines.extend(f"{json.dumps(str(kk))} = {_toml_value(vv)}" for kk, vv in v.items())
        else:
            lines.append(f"{json.dumps(str(k))} = {_toml_value(v)}")
        lines.append("")
    return "\n".join(lines)


# ---------------------------------------------------------------- the generator

def _toml_able(v: Any) -> bool:
    try:
        _toml_value(v)
    except TypeError:
        return False
    return True


def _param_bad_values(sd: StageDef, name: str) -> list[Any]:
    p = next(pp for pp in sd.params if pp.name == name)
    vals = [v for v in bad_values(p) if _toml_able(v)]
    if p.type is float:
        vals += [math.nan, math.inf]
    elif p.type is int:
        vals += [1.5, math.nan]
    elif p.type in (list, dict):
        vals += [[math.nan] if p.type is list else {"zz": math.nan}]
    vals += ["@zz_nosuch.table"]
    return vals


def _pipeline_mutations(root: str) -> Iterator[Mutation]:
    for fld, vals in (("registry", ["statemerge.registry", [], [5], ["zz_nosuch_module"]]),
                      ("store", [5, "", True, ["x"]]),
                      ("include", ["experiments/*.toml", [5], ["zz_nosuch_file.toml"]]),
                      ("jobs", [0, -1, "2", 1.5, True])):
        for v in vals:
            yield Mutation(f"pipeline.{fld}", root, ("pipeline", fld), v)
    yield Mutation("pipeline", root, ("pipeline", "zz_unknown"), 1)
    yield Mutation("pipeline", root, ("pipeline",), "x")
    yield Mutation("root", root, ("zz_unknown_table",), {"x": 1})


def _axis_mutations(f: str, exp: str, spec: Mapping[str, Any]) -> Iterator[Mutation]:
    axes = spec.get("axes", {})
    used = set().union(*(template_axes(n.get("params", {})) for n in spec["nodes"].values()))
    yield Mutation("experiment.axes", f, ("experiments", exp, "axes"), "x", exp)
    for a, values in axes.items():
        key = ("experiments", exp, "axes", a)
        wrong: list[Any] = [[], 5, "x", {"range": [1]}, {"range": [0, 0]}, {"range": ["a", "b"]},
                            {"range": [0, 5, 0]}, {"rng": [0, 5]}]
        for v in wrong:
            yield Mutation("experiment.axes", f, key, v, exp)
        if a in used:
            tables = isinstance(values, list) and values and isinstance(values[0], Mapping)
            yield Mutation("experiment.axes", f, key, [5] if tables else [{"zz": 1}], exp)


def _node_mutations(f: str, exp: str, spec: Mapping[str, Any], nname: str, node: Mapping[str, Any],
                    axes: Sequence[str]) -> Iterator[Mutation]:
    base = ("experiments", exp, "nodes", nname)
    sd = REGISTRY.get(node.get("stage", ""))
    others = [n for n in spec["nodes"] if n != nname]
    yield Mutation("node", f, base, "x", exp)
    yield Mutation("node", f, (*base, "zz_field"), 1, exp)
    yield Mutation("node", f, (*base, "description"), 5, exp)
    for v in (5, "zz_nosuch_stage", "${" + (axes[0] if axes else "x") + "}", DELETE):
        yield Mutation("node.stage", f, (*base, "stage"), v, exp)
    yield Mutation("node.params", f, (*base, "params"), "x", exp)
    yield Mutation("node.params", f, (*base, "params"), [1], exp)
    yield Mutation("node.params", f, (*base, "params", "zz_unknown"), 1, exp, nname)
    if sd is None:
        return
    given = node.get("params", {})
    for p in sd.params:
        for v in _param_bad_values(sd, p.name):
            yield Mutation("node.params", f, (*base, "params", p.name), v, exp, nname)
        if p.name in given:
            yield Mutation("node.templates", f, (*base, "params", p.name), "${zz_nosuch_axis}", exp, nname)
            for a in axes[:1]:
                yield Mutation("node.templates", f, (*base, "params", p.name), f"${{{a}.zz_nofield}}", exp, nname)
            if isinstance(given[p.name], str) and given[p.name].startswith("@"):
                head = given[p.name][1:].split(".")[0]
                yield Mutation("references", f, (*base, "params", p.name), f"@{head}.zz_nosuch", exp, nname)
    yield Mutation("node.inputs", f, (*base, "inputs"), "x", exp)
    if sd.inputs:
        yield Mutation("node.inputs", f, (*base, "inputs", "zz_slot"), f"{others[0]}.x" if others else "x", exp)
    for slot, inp in sd.inputs.items():
        key = (*base, "inputs", slot)
        vals: list[Any] = [5, True, "zz_nosuch.out", "file:/zz/nonexistent/log.mcap"]
        if others:
            vals.append(f"{others[0]}.zz_nosuch_output")
        if not inp.optional:
            vals.append(False)
        for v in vals:
            yield Mutation("node.inputs", f, key, v, exp)
    yield Mutation("node.over", f, (*base, "over"), "x", exp)
    yield Mutation("node.over", f, (*base, "over"), [5], exp)
    yield Mutation("node.over", f, (*base, "over"), ["zz_nosuch_axis"], exp)
    if template_axes(given):
        yield Mutation("node.over", f, (*base, "over"), [], exp)


def _experiment_mutations(f: str, exp: str, spec: Mapping[str, Any]) -> Iterator[Mutation]:
    base = ("experiments", exp)
    yield Mutation("experiment", f, base, "x", exp)
    yield Mutation("experiment", f, (*base, "zz_field"), 1, exp)
    yield Mutation("experiment", f, (*base, "description"), 5, exp)
    yield Mutation("experiment", f, (*base, "nodes"), {}, exp)
    yield Mutation("experiment", f, (*base, "nodes"), "x", exp)
    yield from _axis_mutations(f, exp, spec)
    axes = list(spec.get("axes", {}))
    for nname, node in spec["nodes"].items():
        yield from _node_mutations(f, exp, spec, nname, node, axes)


def _referencing(files: Sequence[ConfigFile], ref: str) -> str | None:
    """The first experiment whose params reference ``@ref`` (or a table inside it)."""
    for _, data in files:
        for exp, spec in data.get("experiments", {}).items():
            if ref in json.dumps(spec):
                return exp
    return None


def _source_mutations(files: Sequence[ConfigFile]) -> Iterator[Mutation]:
    for f, data in files:
        for s, table in data.get("sources", {}).items():
            exp = _referencing(files, f'"@sources.{s}"')
            if exp is None:
                continue
            base = ("sources", s)
            yield Mutation("sources", f, base, "x", exp)
            yield Mutation("sources", f, (*base, "zz_unknown"), {"topic": "/x", "field": "y"}, exp)
            yield Mutation("sources", f, (*base, "action"), DELETE, exp)
            for k, v in table.items():
                yield Mutation("sources", f, (*base, k), 5, exp)
                if isinstance(v, Mapping):
                    yield Mutation("sources", f, (*base, k, "zz_unknown"), 1, exp)
                    for kk in ("topic", "field"):
                        if kk in v:
                            yield Mutation("sources", f, (*base, k, kk), 5, exp)
                    if "topic" in v and k in ("action", "obs"):
                        yield Mutation("sources", f, (*base, k, "topic"), DELETE, exp)


def _world_mutations(files: Sequence[ConfigFile]) -> Iterator[Mutation]:
    for f, data in files:
        for kind, worlds in data.get("worlds", {}).items():
            exp = _referencing(files, f'"@worlds.{kind}"')
            if exp is None or not isinstance(worlds, Mapping):
                continue
            for w in worlds:
                base = ("worlds", kind, w)
                yield Mutation("worlds", f, base, "x", exp)
                yield Mutation("worlds", f, (*base, "zz_unknown"), 1, exp)
                for v in (5, [], [[0.0, 0.0]], [[0.0, "a"], [1.0, 0.0], [0.0, 1.0]],
                          [[math.nan, 0.0], [1.0, 0.0], [0.0, 1.0]], DELETE):
                    yield Mutation("worlds", f, (*base, "vertices"), v, exp)
                for v in (-1, "x", 1.5, True):
                    yield Mutation("worlds", f, (*base, "field_seed"), v, exp)


def _merge_mutations(files: Sequence[ConfigFile]) -> Iterator[Mutation]:
    """A value another file already sets; a table made a value; a [pipeline] table in an included file."""
    includes = files[1:]
    for i, (f, data) in enumerate(includes):
        other = includes[(i + 1) % len(includes)][0] if len(includes) > 1 else files[0][0]
        for exp in list(data.get("experiments", {}))[:1]:
            yield Mutation("merge", other, ("experiments", exp, "description"), "set twice")
        for src in list(data.get("sources", {}))[:1]:
            yield Mutation("merge", other, ("sources", src), "x")
        yield Mutation("merge", f, ("pipeline",), {"jobs": 2})


def _file_mutations(files: Sequence[ConfigFile]) -> Iterator[Mutation]:
    for f, _ in files[:2]:
        for raw in (b"\x7fELF\x02\x01\x01\x00" + bytes(range(256)), b"x = " + b"[" * 3000 + b"]" * 3000,
                    b"x = " + b"{a = " * 40 + b"1" + b"}" * 40, b"[experiments\n", b"\0" * 64,
                    "ünïcode = [".encode()):
            yield Mutation("file", f, (), raw=raw)


def config_mutations(files: Sequence[ConfigFile]) -> list[Mutation]:
    """Every generated mutation of the config ``files`` (root first). Needs the stage registry loaded."""
    out: list[Mutation] = list(_pipeline_mutations(files[0][0]))
    for f, data in files:
        for exp, spec in data.get("experiments", {}).items():
            out.extend(_experiment_mutations(f, exp, spec))
    out.extend(_source_mutations(files))
    out.extend(_world_mutations(files))
    out.extend(_merge_mutations(files))
    out.extend(_file_mutations(files))
    return out


def shrink_axes(files: Sequence[ConfigFile]) -> list[ConfigFile]:
    """The files with every sweep axis cut to its first value: the same fields, a plan of a few instances."""
    out = []
    for name, data in files:
        data = copy.deepcopy(data)
        for spec in data.get("experiments", {}).values():
            for a, v in spec.get("axes", {}).items():
                if isinstance(v, list):
                    spec["axes"][a] = v[:1]
                elif isinstance(v, Mapping) and isinstance(v.get("range"), list) and v["range"]:
                    spec["axes"][a] = {"range": [v["range"][0], v["range"][0] + 1]}
        out.append((name, data))
    return out


def one_per_field(mutations: Sequence[Mutation]) -> list[Mutation]:
    """One mutation of each field (file, key), the value chosen by a hash of the key (deterministic)."""
    by_field: dict[tuple[str, tuple[str, ...]], list[Mutation]] = {}
    for m in mutations:
        by_field.setdefault((m.file, m.path), []).append(m)
    out = []
    for (f, path), ms in by_field.items():
        h = int(hashlib.sha256(json.dumps([f, list(path)]).encode()).hexdigest()[:8], 16)
        out.append(ms[h % len(ms)])
    return out


# ---------------------------------------------------------------- running a mutation in-process

@dataclass(frozen=True)
class Outcome:
    """What the loader and planner made of a mutation."""

    status: str      # "exit2" (a usage error), "exit1" (another statemerge error), "internal", "accepted"
    message: str = ""

    def one_line(self) -> bool:
        return bool(self.message) and "\n" not in self.message and len(self.message) <= 500

    def names(self, m: Mutation) -> bool:
        """The message names the file and the field (or, for a whole-file mutation, the file)."""
        return Path(m.file).name in self.message and any(w in self.message for w in m.names())

    def ok(self, m: Mutation) -> bool:
        return self.status == "exit2" and self.one_line() and self.names(m)


def read_config_files(root_file: Path) -> list[ConfigFile]:
    """The root file and its included files, parsed (names relative to the root folder)."""
    data = read_toml(root_file)
    files: list[ConfigFile] = [(root_file.name, data)]
    for inc in included_files(root_file, data.get("pipeline", {}).get("include", [])):
        files.append((str(inc.relative_to(root_file.parent)), read_toml(inc)))
    return files


def plan_outcome(root: Path, files: Sequence[ConfigFile], m: Mutation, workdir: Path) -> Outcome:
    """Load the mutated config (files of folder ``root``), load its registry, plan the experiment."""
    try:
        files = copy.deepcopy(list(files))
        if m.raw is not None:
            path = workdir / m.file
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(m.raw)
            files = [(f, read_toml(path) if f == m.file else d) for f, d in files]
        else:
            files = apply_mutation(files, m)
        by_name = {root / f: d for f, d in files}
        root_file = root / files[0][0]
        data = files[0][1]
        cfg = assemble_config(root_file, data, lambda: [
            (inc, by_name[inc] if inc in by_name else read_toml(inc))
            for inc in included_files(root_file, data.get("pipeline", {}).get("include", []))])
        try:
            load_registry(cfg.registry, [str(cfg.root)])
        except UsageError as exc:
            raise UsageError(f"{cfg.where('pipeline', 'registry')}: {exc}") from None
        for exp in [m.experiment] if m.experiment else list(cfg.experiments):
            build_plan(cfg, exp)
    except UsageError as exc:
        return Outcome("exit2", str(exc))
    except StatemergeError as exc:
        return Outcome("exit1", str(exc))
    except Exception as exc:  # noqa: BLE001 - a defect the suite reports
        return Outcome("internal", f"{type(exc).__name__}: {exc}")
    return Outcome("accepted")
