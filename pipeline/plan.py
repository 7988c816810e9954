"""The plan: an experiment of a loaded config expanded into keyed instances.

An experiment is a DAG of *nodes*; each names a registered stage, its params and where its
inputs come from. Sweep *axes* turn a node into many small keyed instances (one per
coordinate); a node with fewer axes than an input gathers that input (docs/config.md).
:func:`build_plan` runs in named steps: apply the ``--set`` overrides, wire each input slot,
order the nodes, give each node its axes, expand and key the instances.
"""

from __future__ import annotations

import copy
import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from statemerge.pipeline.config import Config, Override, parse_override, shorten
from statemerge.pipeline.errors import ConfigError, ParamError
from statemerge.pipeline.keys import hash_external, instance_key, stage_code_version
from statemerge.pipeline.params import canonical_json
from statemerge.pipeline.stage import FILE, MCAP, FileKind, StageDef, get_stage
from statemerge.pipeline.template import TEMPLATE, axis_values, substitute, template_axes

__all__ = ["Plan", "Instance", "Binding", "ExternalFile", "build_plan"]


# ---------------------------------------------------------------- the model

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
        out: list[Instance] = []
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


# ---------------------------------------------------------------- the experiment after --set

#: a wired slot: (node, output) of another node, an external file, or None (unwired)
#: where an input slot's data comes from: one (node, output), several (a gathering input wired to a list of
#: "node.output"), an external file, or nothing
Wire = tuple[str, str] | list[tuple[str, str]] | ExternalFile | None


def _node_refs(ref: Wire) -> list[tuple[str, str]]:
    """The (node, output) pairs a wired slot reads: none, one, or several."""
    if isinstance(ref, tuple):
        return [ref]
    if isinstance(ref, list):
        return ref
    return []


@dataclass
class _Node:
    name: str
    stage: StageDef
    where: str                       # "FILE: experiments.E.nodes.N", prefix of its errors
    params: dict[str, Any]           # raw params, after --set
    inputs: dict[str, Any]
    over: list[str] | None
    blame: dict[str, list[Override]] = field(default_factory=dict)  # param -> the --set args it depends on


@dataclass
class _Experiment:
    name: str
    where: str
    cfg: Config                      # with @TABLE overrides applied
    nodes: dict[str, _Node]
    axes: dict[str, list[Any]]
    axis_blame: dict[str, Override]


def _experiment(cfg: Config, experiment: str, overrides: Sequence[Override]) -> _Experiment:
    """The experiment's nodes and axes, with every --set override applied."""
    if experiment not in cfg.experiments:
        known = ", ".join(sorted(cfg.experiments)) or "none"
        raise ConfigError(f"{cfg.path}: unknown experiment '{experiment}' (known: {known})")
    exp = cfg.experiments[experiment]
    where = cfg.where("experiments", experiment)
    table_ovs = [o for o in overrides if o.target == "@"]
    run_cfg = cfg.with_table_overrides(table_ovs)
    nodes: dict[str, _Node] = {}
    for n, spec in exp["nodes"].items():
        nwhere = cfg.where("experiments", experiment, "nodes", n)
        if "${" in spec["stage"]:
            raise ConfigError(f"{nwhere}.stage: templated stage names are not supported, got '{spec['stage']}'")
        try:
            sd = get_stage(spec["stage"])
        except ConfigError as exc:
            raise ConfigError(f"{nwhere}.stage: {exc}") from None
        nodes[n] = _Node(n, sd, nwhere, dict(spec.get("params", {})), dict(spec.get("inputs", {})), spec.get("over"))
    axes_spec = dict(exp.get("axes", {}))
    axis_blame: dict[str, Override] = {}
    for o in overrides:
        if o.target == "axes":
            axes_spec[o.path[0]] = o.value
            axis_blame[o.path[0]] = o
        elif o.target != "@":
            if o.target not in nodes:
                raise ConfigError(f"{o.where}: experiment '{experiment}' has no node '{o.target}' "
                                  f"(nodes: {', '.join(nodes)})")
            _set_param(nodes[o.target], o, run_cfg)
    axes = {a: axis_values(axis_blame[a].where if a in axis_blame else f"{where}.axes.{a}", v)
            for a, v in axes_spec.items()}
    for node in nodes.values():
        for p, v in node.params.items():
            refs = _references(v)
            node.blame.setdefault(p, []).extend(
                [axis_blame[a] for a in sorted(template_axes(v)) if a in axis_blame]
                + [o for o in table_ovs if any(_overlaps(o.path, r) for r in refs)])
    return _Experiment(experiment, where, run_cfg, nodes, axes, axis_blame)


def _set_param(node: _Node, o: Override, cfg: Config) -> None:
    """Apply ``--set NODE.PARAM[.KEY...]=V``: nested keys go into (a private copy of) the param's table."""
    param, keys = o.path[0], o.path[1:]
    node.blame.setdefault(param, []).append(o)
    if not keys:
        node.params[param] = o.value
        return
    declared = {p.name: p for p in node.stage.params}
    if param not in declared:
        raise ConfigError(f"{o.where}: stage '{node.stage.name}' has no parameter '{param}' "
                          f"(allowed: {', '.join(sorted(declared)) or 'none'})")
    holder: dict[str, Any] = node.params
    name = param
    if name not in holder:
        holder[name] = copy.deepcopy(declared[param].default)
    for i, key in enumerate(keys):
        cur = _as_table(holder[name], o, ".".join(o.path[: i + 1]), cfg)
        holder[name] = cur
        holder, name = cur, key
        if i < len(keys) - 1 and name not in holder:
            holder[name] = {}
    holder[name] = o.value


def _as_table(value: Any, o: Override, dotted: str, cfg: Config) -> dict[str, Any]:
    """A private, writable copy of ``value`` as a table (an ``@`` reference is resolved first)."""
    if isinstance(value, str) and value.startswith("@") and not TEMPLATE.search(value):
        value = cfg.lookup(value[1:], o.where)
    if not isinstance(value, Mapping):
        raise ConfigError(f"{o.where}: '{o.target}.{dotted}' is {shorten(repr(value), 40)}, not a table, "
                          f"so it has no key '{o.path[len(dotted.split('.'))]}'")
    return copy.deepcopy(dict(value))


def _references(value: Any) -> list[tuple[str, ...]]:
    """The ``@a.b`` references inside a raw params value, as key paths."""
    if isinstance(value, str):
        return [tuple(value[1:].split("."))] if value.startswith("@") and len(value) > 1 else []
    if isinstance(value, Mapping):
        return [r for v in value.values() for r in _references(v)]
    if isinstance(value, list):
        return [r for v in value for r in _references(v)]
    return []


def _overlaps(a: tuple[str, ...], b: tuple[str, ...]) -> bool:
    n = min(len(a), len(b))
    return a[:n] == b[:n]


# ---------------------------------------------------------------- wiring

def _compatible(slot_type: Any, out_type_name: str) -> bool:
    if isinstance(slot_type, FileKind):
        if slot_type is FILE:
            return out_type_name in (FILE.name, MCAP.name)
        return out_type_name == slot_type.name
    return bool(slot_type.name == out_type_name)


def _wire(ex: _Experiment) -> dict[str, dict[str, Wire]]:
    """Every node's input slots -> where their data comes from."""
    out_types = {n: {o: out.type_name for o, out in node.stage.outputs.items()} for n, node in ex.nodes.items()}
    wiring: dict[str, dict[str, Wire]] = {}
    for n, node in ex.nodes.items():
        sd = node.stage
        bad = set(node.inputs) - set(sd.inputs)
        if bad:
            raise ConfigError(f"{node.where}.inputs: stage '{sd.name}' has no input '{sorted(bad)[0]}' "
                              f"(inputs: {', '.join(sd.inputs) or 'none'})")
        wiring[n] = {slot: _wire_slot(ex, node, slot, out_types) for slot in sd.inputs}
    return wiring


def _wire_slot(ex: _Experiment, node: _Node, slot: str, out_types: dict[str, dict[str, str]]) -> Wire:
    inp = node.stage.inputs[slot]
    where = f"{node.where}.inputs.{slot}"
    ref = node.inputs.get(slot)
    if ref is False:  # explicitly unwired
        if not inp.optional:
            raise ConfigError(f"{where}: false leaves the input unwired, but stage '{node.stage.name}' "
                              f"requires '{slot}'")
        return None
    if ref is None:
        cands = [(m, o) for m in ex.nodes if m != node.name for o, t in out_types[m].items()
                 if _compatible(inp.type, t)]
        if len(cands) == 1:
            return cands[0]
        if not cands and inp.optional:
            return None
        if not cands:
            raise ConfigError(f"{where}: no node of the experiment produces '{inp.type_name}'; "
                              f"wire it with inputs = {{{slot} = \"node.output\"}}")
        names = ", ".join(f"{m}.{o}" for m, o in cands)
        raise ConfigError(f"{where}: several nodes produce '{inp.type_name}' ({names}); "
                          f"choose one with inputs = {{{slot} = \"node.output\"}}")
    if isinstance(ref, list) and inp.many and ref and all(isinstance(r, str) and not r.startswith("file:")
                                                          for r in ref):
        # a gathering input wired to several nodes: their instances, in the order listed
        return [_node_output(ex, node, slot, r, out_types) for r in ref]
    if not isinstance(ref, str):
        lists = " or a list of \"node.output\"" if inp.many else ""
        raise ConfigError(f"{where}: expected \"node.output\", \"file:path\"{lists} or false, "
                          f"got {shorten(repr(ref))}")
    if ref.startswith("file:"):
        if inp.type is not FILE:
            raise ConfigError(f"{where}: a file: input needs a FILE slot, but '{slot}' takes '{inp.type_name}'")
        p = Path(ref[5:])
        p = p if p.is_absolute() else ex.cfg.root / p  # relative to the root config's folder
        return ExternalFile(p, hash_external(p, where))
    return _node_output(ex, node, slot, ref, out_types)


def _node_output(ex: _Experiment, node: _Node, slot: str, ref: str,
                 out_types: dict[str, dict[str, str]]) -> tuple[str, str]:
    """(node, output) named by ``ref`` ("node" or "node.output") for input ``slot`` of ``node``."""
    inp = node.stage.inputs[slot]
    where = f"{node.where}.inputs.{slot}"
    m, _, o = ref.partition(".")
    if m not in ex.nodes or m == node.name:
        raise ConfigError(f"{where}: '{shorten(ref)}' names no other node of the experiment")
    outs = out_types[m]
    if not o:
        matching = [oo for oo, t in outs.items() if _compatible(inp.type, t)]
        if len(matching) != 1:
            raise ConfigError(f"{where}: node '{m}' has {len(matching)} outputs of type '{inp.type_name}'; "
                              f"name one as '{m}.OUTPUT'")
        o = matching[0]
    if o not in outs:
        raise ConfigError(f"{where}: node '{m}' (stage '{ex.nodes[m].stage.name}') has no output '{shorten(o)}' "
                          f"(outputs: {', '.join(outs)})")
    if not _compatible(inp.type, outs[o]):
        raise ConfigError(f"{where}: '{ref}' is '{outs[o]}', but the slot takes '{inp.type_name}'")
    return (m, o)


def _topological_order(ex: _Experiment, wiring: dict[str, dict[str, Wire]]) -> list[str]:
    order: list[str] = []
    state: dict[str, int] = {}

    def visit(n: str, path: list[str]) -> None:
        if state.get(n) == 2:
            return
        if state.get(n) == 1:
            raise ConfigError(f"{ex.where}: the nodes form a cycle: {' -> '.join(path + [n])}")
        state[n] = 1
        for ref in wiring[n].values():
            for m, _ in _node_refs(ref):
                visit(m, path + [n])
        state[n] = 2
        order.append(n)

    for n in ex.nodes:
        visit(n, [])
    return order


# ---------------------------------------------------------------- axes and instances

def _node_axes(ex: _Experiment, order: list[str], wiring: dict[str, dict[str, Wire]]) -> dict[str, list[str]]:
    """Each node's sweep axes: those its params name, its inputs' axes, or its explicit ``over``."""
    node_axes: dict[str, list[str]] = {}
    for n in order:
        node = ex.nodes[n]
        used = template_axes(node.params)
        unknown = used - set(ex.axes)
        if unknown:
            raise ConfigError(f"{node.where}.params: '${{{sorted(unknown)[0]}}}' names no axis of the experiment "
                              f"(axes: {', '.join(ex.axes) or 'none'})")
        if node.over is not None:
            bad = [a for a in node.over if a not in ex.axes]
            if bad:
                raise ConfigError(f"{node.where}.over: '{shorten(bad[0])}' is not an axis of the experiment")
            missing = used - set(node.over)
            if missing:
                raise ConfigError(f"{node.where}.over: params use axis '{sorted(missing)[0]}' that 'over' leaves out")
            mine = set(node.over)
        else:
            mine = set(used)
            for ref in wiring[n].values():
                for m, _ in _node_refs(ref):
                    mine |= set(node_axes[m])
        node_axes[n] = [a for a in ex.axes if a in mine]
        for slot, ref in wiring[n].items():
            if isinstance(ref, tuple) and not set(node_axes[ref[0]]) <= mine and not node.stage.inputs[slot].many:
                extra = sorted(set(node_axes[ref[0]]) - mine)
                raise ConfigError(f"{node.where}.inputs.{slot}: '{ref[0]}' varies over {extra} but node '{n}' "
                                  f"does not, and stage '{node.stage.name}' input '{slot}' does not gather "
                                  f"(many=False)")
    return node_axes


def _params_at(ex: _Experiment, node: _Node, coords: Mapping[str, Any]) -> dict[str, Any]:
    """The node's validated params at one coordinate; an error is blamed on the --set it comes from."""
    raw: dict[str, Any] = {}
    for p, v in node.params.items():  # as substitute() does a table, with the culprit of an error known
        try:
            if p == "*":
                splice = substitute(v, coords, ex.cfg.lookup, f"{node.where}.params")
                if not isinstance(splice, Mapping):
                    raise ConfigError(f"{node.where}.params: '*' must resolve to a table, got {shorten(repr(splice))}")
                raw = {**splice, **raw}
            else:
                raw[p] = substitute(v, coords, ex.cfg.lookup, f"{node.where}.params.{p}")
        except ConfigError as exc:
            if node.blame.get(p):
                raise ConfigError(f"{node.blame[p][-1].where}: {exc}") from None
            raise
    try:
        return node.stage.validate_params(raw)
    except ParamError as exc:
        bad = _failing_param(node, raw)
        if bad is not None and node.blame.get(bad):
            raise ParamError(f"{node.blame[bad][-1].where}: node '{node.name}': {exc}") from None
        spec = node.params.get(bad) if bad is not None else None
        if isinstance(spec, str) and spec.startswith("@"):  # the bad value is a table of the config: say which
            ref = tuple(spec[1:].split("."))
            raise ParamError(f"{node.where}: {exc} (the value of '{spec}', from {ex.cfg.origin(*ref)})") from None
        raise ParamError(f"{node.where}: {exc}") from None


def _failing_param(node: _Node, raw: Mapping[str, Any]) -> str | None:
    """A param whose value fails validation on its own (the others at their defaults), if any."""
    for p, v in raw.items():
        try:
            node.stage.validate_params({p: v})
        except ParamError:
            return p
    return None


def _expand(ex: _Experiment, order: list[str], wiring: dict[str, dict[str, Wire]],
            node_axes: dict[str, list[str]]) -> Plan:
    """One keyed instance per node and coordinate, in topological order."""
    plan = Plan(experiment=ex.name, instances=[], node_order=order)
    index: dict[str, list[tuple[dict[str, Any], Instance]]] = {}
    for n in order:
        node = ex.nodes[n]
        sd = node.stage
        cv = stage_code_version(sd)
        index[n] = []
        plan.nodes[n] = []
        for combo in itertools.product(*(ex.axes[a] for a in node_axes[n])):
            coords = dict(zip(node_axes[n], combo))
            params = _params_at(ex, node, coords)
            inputs: dict[str, Binding | None] = {}
            for slot, ref in wiring[n].items():
                many = sd.inputs[slot].many
                if ref is None:
                    inputs[slot] = None
                elif isinstance(ref, ExternalFile):
                    inputs[slot] = Binding(external=ref, many=many)
                else:
                    refs: tuple[tuple[Instance, str], ...] = ()
                    for m, o in _node_refs(ref):
                        shared = [a for a in node_axes[m] if a in coords]
                        refs += tuple((inst, o) for c, inst in index[m] if all(c[a] == coords[a] for a in shared))
                    inputs[slot] = Binding(refs=refs, many=many)
            inst = Instance(node=n, stage=sd, coords=coords, params=params, inputs=inputs, code_version=cv)
            inst.key = instance_key(sd.name, cv, params, inputs)
            index[n].append((coords, inst))
            plan.nodes[n].append(inst)
            plan.instances.append(inst)
    return plan


def build_plan(cfg: Config, experiment: str, overrides: Sequence[str | Override] = ()) -> Plan:
    """Expand an experiment into keyed instances (validating every param first).

    overrides: ``--set`` arguments (see :func:`statemerge.pipeline.config.parse_override`).
    """
    ovs = [o if isinstance(o, Override) else parse_override(o) for o in overrides]
    ex = _experiment(cfg, experiment, ovs)
    wiring = _wire(ex)
    order = _topological_order(ex, wiring)
    return _expand(ex, order, wiring, _node_axes(ex, order, wiring))
