"""The experiment config (``pipeline.toml`` plus its includes) and its expansion into a plan.

An experiment is a DAG of *nodes*; each node names a registered stage, its params and
where its inputs come from.  Sweep *axes* declared on the experiment turn a node into
many small keyed instances (one per coordinate); a node with fewer axes than an input
gathers that input (see docs/writing-stages.md).  The plan gives every instance its
cache key = hash(stage, code version, canonical params, input keys).
"""

from __future__ import annotations

import glob
import hashlib
import itertools
import os
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from statemerge.pipeline.codeversion import STORE_FORMAT, code_version
from statemerge.pipeline.errors import ConfigError, ParamError
from statemerge.pipeline.params import canonical_json
from statemerge.pipeline.stage import FILE, MCAP, FileKind, StageDef, get_stage

__all__ = ["Config", "load_config", "Plan", "Instance", "Binding", "build_plan", "parse_override", "CONFIG_ENV",
           "instance_key", "stage_code_version"]

CONFIG_ENV = "STATEMERGE_CONFIG"
_NODE_FIELDS = {"stage", "params", "inputs", "over", "description"}
_EXP_FIELDS = {"description", "axes", "nodes"}
_PIPELINE_FIELDS = {"registry", "store", "include", "jobs"}
#: tables an included file may add: experiments, named log mappings, world definitions (polygons, ...)
_INCLUDE_SECTIONS = ("experiments", "sources", "worlds")
_TEMPLATE = re.compile(r"\$\{([A-Za-z_]\w*)((?:\.\w+)*)\}")


@dataclass
class Config:
    """A loaded config: where it came from and its merged tables."""

    path: Path
    data: dict[str, Any]
    origins: dict[str, Path]  # experiment name -> file that declared it

    @property
    def root(self) -> Path:
        return self.path.parent

    @property
    def registry(self) -> list[str]:
        return list(self.data.get("pipeline", {}).get("registry", ["statemerge.registry"]))

    @property
    def store(self) -> Path:
        env = os.environ.get("STATEMERGE_STORE")
        if env:
            return Path(env)
        return self.root / self.data.get("pipeline", {}).get("store", "artifacts")

    @property
    def jobs(self) -> int | None:
        return self.data.get("pipeline", {}).get("jobs")

    @property
    def experiments(self) -> dict[str, dict[str, Any]]:
        return self.data.get("experiments", {})

    @property
    def sources(self) -> dict[str, Any]:
        return self.data.get("sources", {})

    def lookup(self, dotted: str, where: str) -> Any:
        """Resolve an ``@a.b.c`` reference to a table of the config."""
        cur: Any = self.data
        for part in dotted.split("."):
            if not isinstance(cur, Mapping) or part not in cur:
                raise ConfigError(f"{where}: reference '@{dotted}' names no table of the config")
            cur = cur[part]
        return cur


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"config file '{path}' not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file '{path}': invalid TOML: {exc}") from None


def load_config(path: str | os.PathLike[str] | None = None) -> Config:
    """Load ``pipeline.toml`` (or ``$STATEMERGE_CONFIG``) and merge its ``include`` files."""
    p = Path(path or os.environ.get(CONFIG_ENV) or "pipeline.toml").resolve()
    data = _read_toml(p)
    pipe = data.get("pipeline", {})
    if not isinstance(pipe, Mapping):
        raise ConfigError(f"{p}: [pipeline] must be a table")
    unknown = set(pipe) - _PIPELINE_FIELDS
    if unknown:
        raise ConfigError(f"{p}: unknown field 'pipeline.{sorted(unknown)[0]}' "
                          f"(allowed: {', '.join(sorted(_PIPELINE_FIELDS))})")
    origins = {name: p for name in data.get("experiments", {})}
    for pattern in pipe.get("include", []):
        for inc in sorted(glob.glob(str(p.parent / pattern))):
            extra = _read_toml(Path(inc))
            for section in _INCLUDE_SECTIONS:
                for name, table in extra.get(section, {}).items():
                    if name in data.setdefault(section, {}):
                        raise ConfigError(f"{inc}: {section}.{name} is already defined")
                    data[section][name] = table
                    if section == "experiments":
                        origins[name] = Path(inc)
            bad = set(extra) - set(_INCLUDE_SECTIONS)
            if bad:
                raise ConfigError(f"{inc}: included files may only hold "
                                  f"{', '.join(f'[{x}]' for x in _INCLUDE_SECTIONS)}, found [{sorted(bad)[0]}]")
    cfg = Config(p, data, origins)
    for name, exp in cfg.experiments.items():
        _check_experiment(cfg, name, exp)
    return cfg


def _check_experiment(cfg: Config, name: str, exp: Any) -> None:
    where = f"{cfg.origins.get(name, cfg.path)}: experiments.{name}"
    if not isinstance(exp, Mapping):
        raise ConfigError(f"{where} must be a table")
    unknown = set(exp) - _EXP_FIELDS
    if unknown:
        allowed = ", ".join(sorted(_EXP_FIELDS))
        raise ConfigError(f"{where}: unknown field '{sorted(unknown)[0]}' (allowed: {allowed})")
    nodes = exp.get("nodes")
    if not isinstance(nodes, Mapping) or not nodes:
        raise ConfigError(f"{where}.nodes: expected a table of nodes, found {type(nodes).__name__}")
    for nname, node in nodes.items():
        nwhere = f"{where}.nodes.{nname}"
        if not isinstance(node, Mapping):
            raise ConfigError(f"{nwhere} must be a table")
        bad = set(node) - _NODE_FIELDS
        if bad:
            allowed = ", ".join(sorted(_NODE_FIELDS))
            raise ConfigError(f"{nwhere}: unknown field '{sorted(bad)[0]}' (allowed: {allowed})")
        if not isinstance(node.get("stage"), str):
            raise ConfigError(f"{nwhere}.stage: expected a stage name (string), found {node.get('stage')!r}")
        for fld, typ in (("params", Mapping), ("inputs", Mapping), ("over", list)):
            if fld in node and not isinstance(node[fld], typ):
                raise ConfigError(f"{nwhere}.{fld}: expected a {'table' if typ is Mapping else 'list'}, "
                                  f"found {node[fld]!r}")


def parse_override(text: str) -> tuple[str, str, Any]:
    """``NODE.PARAM=VALUE`` -> (node, param, value). VALUE is read as TOML, else as a string."""
    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise ConfigError(f"--set expects NODE.PARAM=VALUE, got '{text}'")
    lhs, raw = text.split("=", 1)
    node, param = lhs.split(".", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return node.strip(), param.strip(), value


# ---------------------------------------------------------------- plan

@dataclass(frozen=True)
class ExternalFile:
    """An input file or folder outside the store, keyed by its content hash."""

    path: Path
    key: str


@dataclass(frozen=True)
class Binding:
    """Where an input slot's data comes from: instances' outputs, or an external file."""

    refs: tuple[tuple[Instance, str], ...] = ()
    external: ExternalFile | None = None
    many: bool = False

    def keys(self) -> Any:
        if self.external is not None:
            return ["file", self.external.key]
        ks = [[i.key, out] for i, out in self.refs]
        return ks if self.many else ks[0]


@dataclass(eq=False)
class Instance:
    """One keyed unit of work: a node at one sweep coordinate."""

    node: str
    stage: StageDef
    coords: dict[str, Any]
    params: dict[str, Any]
    inputs: dict[str, Binding | None]
    key: str = ""
    code_version: str = ""

    @property
    def label(self) -> str:
        if not self.coords:
            return self.node
        return f"{self.node}[{','.join(f'{k}={_fmt(v)}' for k, v in self.coords.items())}]"

    def upstream(self) -> list[Instance]:
        out = []
        for b in self.inputs.values():
            if b is not None:
                out.extend(i for i, _ in b.refs)
        return out


def _fmt(v: Any) -> str:
    if isinstance(v, Mapping):
        return str(v.get("name", canonical_json(v)))
    return str(v)


@dataclass
class Plan:
    """All instances of an experiment in topological order."""

    experiment: str
    instances: list[Instance]
    nodes: dict[str, list[Instance]] = field(default_factory=dict)
    node_order: list[str] = field(default_factory=list)

    def closure(self, targets: Sequence[Instance]) -> list[Instance]:
        """The targets and everything upstream of them, in plan order."""
        need: set[int] = set()
        stack = list(targets)
        while stack:
            inst = stack.pop()
            if id(inst) in need:
                continue
            need.add(id(inst))
            stack.extend(inst.upstream())
        return [i for i in self.instances if id(i) in need]


_code_cache: dict[str, tuple[str, list[str]]] = {}


def stage_code_version(sd: StageDef) -> str:
    if sd.module not in _code_cache:
        roots = ("statemerge", sd.module.split(".")[0])
        _code_cache[sd.module] = code_version(sd.module, roots)
    return _code_cache[sd.module][0]


def stage_modules(sd: StageDef) -> list[str]:
    stage_code_version(sd)
    return _code_cache[sd.module][1]


_file_hash_cache: dict[tuple[str, int, int], str] = {}


def hash_external(path: Path, where: str) -> str:
    """sha256 over a file, or over a folder's files (relative names + bytes), like DVC."""
    if not path.exists():
        raise ConfigError(f"{where}: input file '{path}' not found")
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    h = hashlib.sha256()
    for f in files:
        st = f.stat()
        ck = (str(f), st.st_size, st.st_mtime_ns)
        if ck not in _file_hash_cache:
            fh = hashlib.sha256()
            with open(f, "rb") as fp:
                for chunk in iter(lambda: fp.read(1 << 20), b""):
                    fh.update(chunk)
            _file_hash_cache[ck] = fh.hexdigest()
        rel = f.name if f == path else str(f.relative_to(path))
        h.update(rel.encode() + b"\0" + _file_hash_cache[ck].encode())
    return h.hexdigest()


def _axis_values(where: str, spec: Any) -> list[Any]:
    if isinstance(spec, list):
        if not spec:
            raise ConfigError(f"{where}: an axis needs at least one value")
        return spec
    if isinstance(spec, Mapping) and set(spec) == {"range"}:
        r = spec["range"]
        if not (isinstance(r, list) and 2 <= len(r) <= 3 and all(isinstance(x, int) for x in r)):
            raise ConfigError(f"{where}: range must be [start, stop] or [start, stop, step] of ints, got {r!r}")
        vals = list(range(*r))
        if not vals:
            raise ConfigError(f"{where}: range {r} is empty")
        return vals
    raise ConfigError(f"{where}: expected a list of values or {{range = [start, stop]}}, got {spec!r}")


def _template_axes(value: Any) -> set[str]:
    if isinstance(value, str):
        return {m.group(1) for m in _TEMPLATE.finditer(value)}
    if isinstance(value, Mapping):
        return set().union(*(_template_axes(v) for v in value.values())) if value else set()
    if isinstance(value, list):
        return set().union(*(_template_axes(v) for v in value)) if value else set()
    return set()


def _substitute(value: Any, coords: Mapping[str, Any], cfg: Config, where: str) -> Any:
    if isinstance(value, str):
        m = _TEMPLATE.fullmatch(value)
        if m:
            return _field(coords[m.group(1)], m.group(2), where, value)
        if _TEMPLATE.search(value):
            return _TEMPLATE.sub(lambda mm: str(_field(coords[mm.group(1)], mm.group(2), where, value)), value)
        if value.startswith("@") and len(value) > 1:
            return cfg.lookup(value[1:], where)
        return value
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        if "*" in value:
            splice = _substitute(value["*"], coords, cfg, where)
            if not isinstance(splice, Mapping):
                raise ConfigError(f"{where}: '*' must resolve to a table, got {splice!r}")
            out.update(splice)
        for k, v in value.items():
            if k != "*":
                out[k] = _substitute(v, coords, cfg, f"{where}.{k}")
        return out
    if isinstance(value, list):
        return [_substitute(v, coords, cfg, where) for v in value]
    return value


def _field(value: Any, path: str, where: str, text: str) -> Any:
    for part in [p for p in path.split(".") if p]:
        if not isinstance(value, Mapping) or part not in value:
            raise ConfigError(f"{where}: '{text}': the axis value {value!r} has no field '{part}'")
        value = value[part]
    return value


def _compatible(slot_type: Any, out_type_name: str) -> bool:
    if isinstance(slot_type, FileKind):
        if slot_type is FILE:
            return out_type_name in (FILE.name, MCAP.name)
        return out_type_name == slot_type.name
    return slot_type.name == out_type_name


def instance_key(stage: str, code: str, params: Mapping[str, Any], inputs: Mapping[str, Binding | None]) -> str:
    """The cache key: hash of (stage, code version, canonical params, input keys)."""
    return hashlib.sha256(canonical_json({
        "format": STORE_FORMAT,
        "stage": stage,
        "code": code,
        "params": params,
        "inputs": {s: (b.keys() if b is not None else None) for s, b in inputs.items()},
    }).encode()).hexdigest()



def _resolve_ref(ref: str, n: str, slot: str, nwhere: str, inp: Any, nodes_spec: dict[str, Any],
                 out_types: dict[str, dict[str, str]], stages: dict[str, StageDef]) -> tuple[str, str]:
    """(node, output) named by ``ref`` ("node" or "node.output") for input ``slot`` of node ``n``."""
    m, _, o = ref.partition(".")
    if m not in nodes_spec or m == n:
        raise ConfigError(f"{nwhere}.inputs.{slot}: '{ref}' names no other node of the experiment")
    outs = out_types[m]
    if not o:
        matching = [oo for oo, t in outs.items() if _compatible(inp.type, t)]
        if len(matching) != 1:
            raise ConfigError(f"{nwhere}.inputs.{slot}: node '{m}' has {len(matching)} outputs of type "
                              f"'{inp.type_name}'; name one as '{m}.OUTPUT'")
        o = matching[0]
    if o not in outs:
        raise ConfigError(f"{nwhere}.inputs.{slot}: node '{m}' (stage '{stages[m].name}') has no output "
                          f"'{o}' (outputs: {', '.join(outs)})")
    if not _compatible(inp.type, outs[o]):
        raise ConfigError(f"{nwhere}.inputs.{slot}: '{ref}' is '{outs[o]}', but the slot takes "
                          f"'{inp.type_name}'")
    return (m, o)


def _node_refs(ref: Any) -> list[tuple[str, str]]:
    """The (node, output) pairs a wired slot reads: none, one, or several (a list on a gathering input)."""
    if isinstance(ref, tuple):
        return [ref]
    if isinstance(ref, list):
        return ref
    return []

def build_plan(cfg: Config, experiment: str, overrides: Sequence[str] = ()) -> Plan:
    """Expand an experiment into keyed instances (validating every param first)."""
    if experiment not in cfg.experiments:
        known = ", ".join(sorted(cfg.experiments)) or "none"
        raise ConfigError(f"{cfg.path}: unknown experiment '{experiment}' (known: {known})")
    exp = cfg.experiments[experiment]
    where0 = f"{cfg.origins.get(experiment, cfg.path)}: experiments.{experiment}"
    nodes_spec: dict[str, dict[str, Any]] = {n: {**v, "params": dict(v.get("params", {}))}
                                            for n, v in exp["nodes"].items()}
    axes_spec = dict(exp.get("axes", {}))
    for text in overrides:
        node, param, value = parse_override(text)
        if node == "axes":
            axes_spec[param] = value
        elif node not in nodes_spec:
            raise ConfigError(f"--set {text}: experiment '{experiment}' has no node '{node}' "
                              f"(nodes: {', '.join(nodes_spec)})")
        else:
            nodes_spec[node]["params"][param] = value
    axes = {a: _axis_values(f"{where0}.axes.{a}", v) for a, v in axes_spec.items()}
    axis_order = list(axes)

    stages: dict[str, StageDef] = {}
    for n, spec in nodes_spec.items():
        if "${" in spec["stage"]:
            raise ConfigError(f"{where0}.nodes.{n}.stage: templated stage names are not supported, "
                              f"got '{spec['stage']}'")
        stages[n] = get_stage(spec["stage"])
    out_types = {n: {o: out.type_name for o, out in sd.outputs.items()} for n, sd in stages.items()}

    # --- wiring (node level)
    wiring: dict[str, dict[str, tuple[str, str] | list[tuple[str, str]] | ExternalFile | None]] = {}
    for n, spec in nodes_spec.items():
        sd = stages[n]
        nwhere = f"{where0}.nodes.{n}"
        given = dict(spec.get("inputs", {}))
        bad = set(given) - set(sd.inputs)
        if bad:
            raise ConfigError(f"{nwhere}.inputs: stage '{sd.name}' has no input '{sorted(bad)[0]}' "
                              f"(inputs: {', '.join(sd.inputs) or 'none'})")
        w: dict[str, tuple[str, str] | list[tuple[str, str]] | ExternalFile | None] = {}
        for slot, inp in sd.inputs.items():
            ref = given.get(slot)
            if ref is False:  # explicitly unwired
                if not inp.optional:
                    raise ConfigError(f"{nwhere}.inputs.{slot}: false leaves the input unwired, but stage "
                                      f"'{sd.name}' requires '{slot}'")
                w[slot] = None
                continue
            if ref is None:
                cands = [(m, o) for m in nodes_spec if m != n for o, t in out_types[m].items()
                         if _compatible(inp.type, t)]
                if len(cands) == 1:
                    w[slot] = cands[0]
                elif not cands and inp.optional:
                    w[slot] = None
                elif not cands:
                    raise ConfigError(f"{nwhere}.inputs.{slot}: no node of the experiment produces "
                                      f"'{inp.type_name}'; wire it with inputs = {{{slot} = \"node.output\"}}")
                else:
                    names = ", ".join(f"{m}.{o}" for m, o in cands)
                    raise ConfigError(f"{nwhere}.inputs.{slot}: several nodes produce '{inp.type_name}' ({names}); "
                                      f"choose one with inputs = {{{slot} = \"node.output\"}}")
                continue
            if isinstance(ref, list) and inp.many and ref and all(isinstance(r, str) and not r.startswith("file:")
                                                                  for r in ref):
                # a gathering input wired to several nodes: their instances, in the order listed
                w[slot] = [_resolve_ref(r, n, slot, nwhere, inp, nodes_spec, out_types, stages) for r in ref]
                continue
            if not isinstance(ref, str):
                lists = " or a list of \"node.output\"" if inp.many else ""
                raise ConfigError(f"{nwhere}.inputs.{slot}: expected \"node.output\", \"file:path\"{lists} or false, "
                                  f"got {ref!r}")
            if ref.startswith("file:"):
                if inp.type is not FILE:
                    raise ConfigError(f"{nwhere}.inputs.{slot}: a file: input needs a FILE slot, "
                                      f"but '{slot}' takes '{inp.type_name}'")
                p = Path(ref[5:])
                p = p if p.is_absolute() else cfg.root / p
                w[slot] = ExternalFile(p, hash_external(p, f"{nwhere}.inputs.{slot}"))
                continue
            w[slot] = _resolve_ref(ref, n, slot, nwhere, inp, nodes_spec, out_types, stages)
        wiring[n] = w

    # --- topological order of nodes
    order: list[str] = []
    state: dict[str, int] = {}

    def visit(n: str, path: list[str]) -> None:
        if state.get(n) == 2:
            return
        if state.get(n) == 1:
            raise ConfigError(f"{where0}: the nodes form a cycle: {' -> '.join(path + [n])}")
        state[n] = 1
        for ref in wiring[n].values():
            for m, _ in _node_refs(ref):
                visit(m, path + [n])
        state[n] = 2
        order.append(n)

    for n in nodes_spec:
        visit(n, [])

    # --- axes per node
    node_axes: dict[str, list[str]] = {}
    for n in order:
        spec = nodes_spec[n]
        nwhere = f"{where0}.nodes.{n}"
        used = _template_axes(spec["params"])
        unknown = used - set(axes)
        if unknown:
            raise ConfigError(f"{nwhere}.params: '${{{sorted(unknown)[0]}}}' names no axis of the experiment "
                              f"(axes: {', '.join(axes) or 'none'})")
        if "over" in spec:
            over = spec["over"]
            bad = [a for a in over if a not in axes]
            if bad:
                raise ConfigError(f"{nwhere}.over: '{bad[0]}' is not an axis of the experiment")
            missing = used - set(over)
            if missing:
                raise ConfigError(f"{nwhere}.over: params use axis '{sorted(missing)[0]}' that 'over' leaves out")
            mine = set(over)
        else:
            mine = set(used)
            for ref in wiring[n].values():
                for m, _ in _node_refs(ref):
                    mine |= set(node_axes[m])
        node_axes[n] = [a for a in axis_order if a in mine]
        for slot, ref in wiring[n].items():
            if isinstance(ref, tuple) and not set(node_axes[ref[0]]) <= mine and not stages[n].inputs[slot].many:
                extra = sorted(set(node_axes[ref[0]]) - mine)
                raise ConfigError(f"{nwhere}.inputs.{slot}: '{ref[0]}' varies over {extra} but node '{n}' does not, "
                                  f"and stage '{stages[n].name}' input '{slot}' does not gather (many=False)")

    # --- instances
    plan = Plan(experiment=experiment, instances=[], node_order=order)
    index: dict[str, list[tuple[dict[str, Any], Instance]]] = {}
    for n in order:
        sd = stages[n]
        spec = nodes_spec[n]
        nwhere = f"{where0}.nodes.{n}"
        cv = stage_code_version(sd)
        index[n] = []
        plan.nodes[n] = []
        my_axes = node_axes[n]
        for combo in itertools.product(*(axes[a] for a in my_axes)):
            coords = dict(zip(my_axes, combo))
            raw = _substitute(spec["params"], coords, cfg, f"{nwhere}.params")
            try:
                params = sd.validate_params(raw)
            except ParamError as exc:
                raise ParamError(f"{nwhere}: {exc}") from None
            inputs: dict[str, Binding | None] = {}
            for slot, ref in wiring[n].items():
                many = sd.inputs[slot].many
                if ref is None:
                    inputs[slot] = None
                elif isinstance(ref, ExternalFile):
                    inputs[slot] = Binding(external=ref, many=many)
                else:
                    refs = ()
                    for m, o in _node_refs(ref):
                        shared = [a for a in node_axes[m] if a in coords]
                        refs += tuple((inst, o) for c, inst in index[m]
                                      if all(c[a] == coords[a] for a in shared))
                    inputs[slot] = Binding(refs=refs, many=many)
            inst = Instance(node=n, stage=sd, coords=coords, params=params, inputs=inputs, code_version=cv)
            inst.key = instance_key(sd.name, cv, params, inputs)
            index[n].append((coords, inst))
            plan.nodes[n].append(inst)
            plan.instances.append(inst)
    return plan
