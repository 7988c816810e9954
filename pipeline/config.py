"""Loading the experiment config: ``pipeline.toml``, its includes, and ``--set`` overrides.

The config is found as git and dvc find theirs: ``--config FILE``, else ``$STATEMERGE_CONFIG``,
else the first ``pipeline.toml`` in the current folder or a folder above it. Relative paths in it
(``include``, ``store``, ``file:`` inputs) are resolved from that file's folder, the *root*.

Merge rule (docs/config.md): the root file and every included file are merged table by table,
recursively, so a second file can add nodes, mappings or worlds to a table another file started.
A value that is not a table (a string, number, array, ...) may be set by one file only; setting
it twice is an error naming both files and the key. The plan built from a loaded config lives in
:mod:`statemerge.pipeline.plan`.
"""

from __future__ import annotations

import copy
import glob
import os
import tomllib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from statemerge.pipeline.errors import ConfigError

__all__ = ["Config", "load_config", "assemble_config", "included_files", "read_toml", "find_config", "Override",
           "parse_override", "CONFIG_ENV", "CONFIG_NAME", "MAX_DEPTH", "shorten"]

CONFIG_ENV = "STATEMERGE_CONFIG"
CONFIG_NAME = "pipeline.toml"
#: deepest nesting of tables and arrays accepted in a config or --set value (the real configs use 5)
MAX_DEPTH = 32
#: largest config file read (a config is text of a few KB; this stops /dev/zero or a log given by mistake)
MAX_BYTES = 8 << 20

_NODE_FIELDS = {"stage", "params", "inputs", "over", "description"}
_EXP_FIELDS = {"description", "axes", "nodes"}
_PIPELINE_FIELDS = {"registry", "store", "include", "jobs"}
#: tables an included file may add: experiments, named log mappings, world definitions (polygons, ...)
_INCLUDE_SECTIONS = ("experiments", "sources", "worlds")
_ROOT_SECTIONS = ("pipeline", *_INCLUDE_SECTIONS)


def shorten(text: str, limit: int = 80) -> str:
    """``text`` on one line, cut to ``limit`` characters (error messages quote user values)."""
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


@dataclass
class Config:
    """A loaded config: the root file, its merged tables, and which file set each key."""

    path: Path
    data: dict[str, Any]
    origins: dict[tuple[str, ...], Path]  # key path -> the file that set it (tables: that started it)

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

    def origin(self, *path: str) -> Path:
        """The file that set ``path`` (or the closest enclosing table); the root file by default."""
        for n in range(len(path), 0, -1):
            p = self.origins.get(tuple(path[:n]))
            if p is not None:
                return p
        return self.path

    def where(self, *path: str) -> str:
        """``FILE: a.b.c``, the prefix of an error about the key ``path``."""
        return f"{self.origin(*path)}: {'.'.join(path)}"

    def lookup(self, dotted: str, where: str) -> Any:
        """Resolve an ``@a.b.c`` reference to a table of the config."""
        cur: Any = self.data
        for part in dotted.split("."):
            if not isinstance(cur, Mapping) or part not in cur:
                raise ConfigError(f"{where}: reference '@{shorten(dotted)}' names no table of the config")
            cur = cur[part]
        return cur

    def with_table_overrides(self, overrides: Sequence[Override]) -> Config:
        """A copy in which ``--set @a.b.c=V`` overrides have set config values (for one run's plan)."""
        if not overrides:
            return self
        data = dict(self.data)
        copied: set[str] = set()
        for o in overrides:
            head = o.path[0]
            if head not in data or not isinstance(data[head], Mapping):
                raise ConfigError(f"{o.where}: '@{head}' names no table of the config")
            if head not in copied:
                data[head] = copy.deepcopy(data[head])
                copied.add(head)
            cur = data
            for i, part in enumerate(o.path[:-1]):
                nxt = cur.get(part)
                if not isinstance(nxt, dict):
                    what = "names no table of the config" if nxt is None else "is not a table"
                    raise ConfigError(f"{o.where}: '@{'.'.join(o.path[: i + 1])}' {what}")
                cur = nxt
            cur[o.path[-1]] = o.value
        return Config(self.path, data, self.origins)


# ---------------------------------------------------------------- reading files

def find_config(path: str | os.PathLike[str] | None = None) -> Path:
    """The config file: ``path``, ``$STATEMERGE_CONFIG``, or ``pipeline.toml`` here or in a folder above."""
    given = path or os.environ.get(CONFIG_ENV)
    if given:
        return Path(given).resolve()
    here = Path.cwd().resolve()
    for folder in (here, *here.parents):
        if (folder / CONFIG_NAME).is_file():
            return folder / CONFIG_NAME
    raise ConfigError(f"no {CONFIG_NAME} in {here} or any folder above it "
                      f"(give --config FILE or set ${CONFIG_ENV})")


def read_toml(path: Path) -> dict[str, Any]:
    """Parse one TOML file; every way it can be wrong is a one-line ConfigError naming it."""
    try:
        with open(path, "rb") as fh:
            raw = fh.read(MAX_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(f"config file '{path}' not found") from None
    except IsADirectoryError:
        raise ConfigError(f"config file '{path}' is a folder, not a TOML file") from None
    except OSError as exc:
        raise ConfigError(f"config file '{path}' cannot be read: {exc.strerror or exc}") from None
    if len(raw) > MAX_BYTES:
        raise ConfigError(f"config file '{path}': larger than {MAX_BYTES >> 20} MiB; a TOML config is expected")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"config file '{path}': not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset "
                          f"{exc.start}); a TOML config is expected") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file '{path}': invalid TOML: {shorten(str(exc), 160)}") from None
    except RecursionError:
        raise ConfigError(f"config file '{path}': invalid TOML: values nested too deeply "
                          f"(more than {MAX_DEPTH} levels are not accepted)") from None
    deep = _too_deep(data)
    if deep is not None:
        raise ConfigError(f"config file '{path}': {shorten(deep)}: nested more than {MAX_DEPTH} levels deep")
    return data


def _too_deep(value: Any, limit: int = MAX_DEPTH) -> str | None:
    """The dotted path where ``value`` nests tables/arrays deeper than ``limit``, else None."""
    todo: list[tuple[Any, str, int]] = [(value, "", 0)]
    while todo:
        v, where, depth = todo.pop()
        if depth > limit:
            return where or "(top)"
        if isinstance(v, Mapping):
            todo.extend((x, f"{where}.{k}" if where else str(k), depth + 1) for k, x in v.items())
        elif isinstance(v, list):
            todo.extend((x, f"{where}[{i}]", depth + 1) for i, x in enumerate(v))
    return None


def _record(origins: dict[tuple[str, ...], Path], value: Any, path: tuple[str, ...], file: Path) -> None:
    origins.setdefault(path, file)
    if isinstance(value, Mapping):
        for k, v in value.items():
            _record(origins, v, (*path, k), file)


def merge_tables(dst: dict[str, Any], src: Mapping[str, Any], file: Path,
                 origins: dict[tuple[str, ...], Path], path: tuple[str, ...] = ()) -> None:
    """Merge ``src`` (read from ``file``) into ``dst``: tables recursively, other values once only."""
    for k, v in src.items():
        p = (*path, k)
        if k not in dst:
            dst[k] = copy.deepcopy(v)  # later merges write into it: never into a caller's table
            _record(origins, v, p, file)
        elif isinstance(dst[k], dict) and isinstance(v, Mapping):
            merge_tables(dst[k], v, file, origins, p)
        else:
            first, key = origins.get(p, file), ".".join(p)
            if isinstance(dst[k], dict) or isinstance(v, Mapping):
                here, there = ("a table", "a value") if isinstance(v, Mapping) else ("a value", "a table")
                raise ConfigError(f"{file}: '{key}' is {here} here but {there} in {first}")
            raise ConfigError(f"{file}: '{key}' is already set in {first} (tables merge across files, "
                              f"but a value may be set in one file only)")


def load_config(path: str | os.PathLike[str] | None = None) -> Config:
    """Load the config (see :func:`find_config`), merge its ``include`` files, check its structure."""
    p = find_config(path)
    data = read_toml(p)
    return assemble_config(p, data, lambda: [(inc, read_toml(inc)) for inc in
                                             included_files(p, data.get("pipeline", {}).get("include", []))])


def assemble_config(p: Path, data: dict[str, Any],
                    includes: Callable[[], Sequence[tuple[Path, dict[str, Any]]]]) -> Config:
    """The config of root file ``p`` (already parsed as ``data``) and its included files (parsed, in
    order; called once the root file's [pipeline] is checked): merged and checked."""
    bad = sorted(set(data) - set(_ROOT_SECTIONS))
    if bad:
        raise ConfigError(f"{p}: unknown table [{bad[0]}] (allowed: {', '.join(f'[{s}]' for s in _ROOT_SECTIONS)})")
    origins: dict[tuple[str, ...], Path] = {}
    _record(origins, data, (), p)
    _check_pipeline(p, data.get("pipeline", {}))
    for inc, extra in includes():
        bad = sorted(set(extra) - set(_INCLUDE_SECTIONS))
        if bad:
            raise ConfigError(f"{inc}: included files may only hold "
                              f"{', '.join(f'[{x}]' for x in _INCLUDE_SECTIONS)}, found [{bad[0]}]")
        merge_tables(data, extra, inc, origins)
    cfg = Config(p, data, origins)
    for section in _INCLUDE_SECTIONS:
        if not isinstance(data.get(section, {}), Mapping):
            raise ConfigError(f"{cfg.where(section)}: expected a table, found {shorten(repr(data[section]))}")
    for name, exp in cfg.experiments.items():
        _check_experiment(cfg, name, exp)
    return cfg


def included_files(root: Path, patterns: Iterable[str]) -> list[Path]:
    """The files the root config's ``include`` patterns name, in order (relative to the root folder)."""
    out: list[Path] = []
    for pattern in patterns:
        full = pattern if os.path.isabs(pattern) else str(root.parent / pattern)
        found = sorted(Path(f).resolve() for f in glob.glob(full))
        if not found and not glob.has_magic(pattern):
            raise ConfigError(f"{root}: pipeline.include: '{shorten(pattern)}' matches no file")
        out.extend(f for f in found if f != root and f not in out)
    return out


def _check_pipeline(p: Path, pipe: Any) -> None:
    where = f"{p}: pipeline"
    if not isinstance(pipe, Mapping):
        raise ConfigError(f"{where}: [pipeline] must be a table, found {shorten(repr(pipe))}")
    unknown = set(pipe) - _PIPELINE_FIELDS
    if unknown:
        raise ConfigError(f"{p}: unknown field 'pipeline.{sorted(unknown)[0]}' "
                          f"(allowed: {', '.join(sorted(_PIPELINE_FIELDS))})")
    for fld in ("registry", "include"):
        if fld in pipe:
            v = pipe[fld]
            if not (isinstance(v, list) and all(isinstance(x, str) and x for x in v)):
                raise ConfigError(f"{where}.{fld}: expected a list of strings, found {shorten(repr(v))}")
    if "registry" in pipe and not pipe["registry"]:
        raise ConfigError(f"{where}.registry: expected at least one registry module, found []")
    if "store" in pipe and not (isinstance(pipe["store"], str) and pipe["store"]):
        raise ConfigError(f"{where}.store: expected a folder path (string), found {shorten(repr(pipe['store']))}")
    if "jobs" in pipe:
        j = pipe["jobs"]
        if isinstance(j, bool) or not isinstance(j, int) or j < 1:
            raise ConfigError(f"{where}.jobs: expected an int >= 1, found {shorten(repr(j))}")


def _check_experiment(cfg: Config, name: str, exp: Any) -> None:
    where = cfg.where("experiments", name)
    if not isinstance(exp, Mapping):
        raise ConfigError(f"{where} must be a table, found {shorten(repr(exp))}")
    unknown = set(exp) - _EXP_FIELDS
    if unknown:
        allowed = ", ".join(sorted(_EXP_FIELDS))
        raise ConfigError(f"{where}: unknown field '{shorten(sorted(unknown)[0])}' (allowed: {allowed})")
    if "description" in exp and not isinstance(exp["description"], str):
        raise ConfigError(f"{where}.description: expected a string, found {shorten(repr(exp['description']))}")
    if "axes" in exp and not isinstance(exp["axes"], Mapping):
        raise ConfigError(f"{where}.axes: expected a table of axes, found {shorten(repr(exp['axes']))}")
    nodes = exp.get("nodes")
    if not isinstance(nodes, Mapping) or not nodes:
        raise ConfigError(f"{where}.nodes: expected a table of nodes, found {shorten(repr(nodes))}")
    for nname, node in nodes.items():
        nwhere = cfg.where("experiments", name, "nodes", nname)
        if not isinstance(node, Mapping):
            raise ConfigError(f"{nwhere} must be a table, found {shorten(repr(node))}")
        bad = set(node) - _NODE_FIELDS
        if bad:
            allowed = ", ".join(sorted(_NODE_FIELDS))
            raise ConfigError(f"{nwhere}: unknown field '{shorten(sorted(bad)[0])}' (allowed: {allowed})")
        if not isinstance(node.get("stage"), str):
            found = shorten(repr(node.get("stage")))
            raise ConfigError(f"{nwhere}.stage: expected a stage name (string), found {found}")
        for fld, typ in (("params", Mapping), ("inputs", Mapping), ("over", list)):
            if fld in node and not isinstance(node[fld], typ):
                raise ConfigError(f"{nwhere}.{fld}: expected a {'table' if typ is Mapping else 'list'}, "
                                  f"found {shorten(repr(node[fld]))}")
        if "description" in node and not isinstance(node["description"], str):
            raise ConfigError(f"{nwhere}.description: expected a string, found {shorten(repr(node['description']))}")
        for a in node.get("over", []):
            if not isinstance(a, str):
                raise ConfigError(f"{nwhere}.over: expected a list of axis names, found {shorten(repr(a))}")
        for slot, ref in node.get("inputs", {}).items():
            # a list of "node.output" may feed a gathering input (the plan checks that the slot gathers)
            is_list = isinstance(ref, list) and ref and all(isinstance(r, str) for r in ref)
            if not (isinstance(ref, str) or ref is False or is_list):
                raise ConfigError(f"{nwhere}.inputs.{slot}: expected \"node.output\", \"file:path\", a list of "
                                  f"\"node.output\" or false, got {shorten(repr(ref))}")


# ---------------------------------------------------------------- --set overrides

@dataclass(frozen=True)
class Override:
    """One ``--set`` argument.

    target: a node name, ``"axes"``, or ``"@"`` for a table of the config.
    path:   the param and the keys inside it (node), the axis (axes), or the table's key path (@).
    """

    text: str
    target: str
    path: tuple[str, ...]
    value: Any

    @property
    def where(self) -> str:
        return f"--set {shorten(self.text)}"


_LOOKS_TOML = ("[", "{", '"', "'")


def parse_override(text: str) -> Override:
    """``NODE.PARAM[.KEY...]=VALUE``, ``axes.AXIS=VALUE`` or ``@TABLE.KEY...=VALUE``.

    The key is read as a TOML dotted key (quote a key holding a dot); VALUE is read as a TOML
    value, or else taken as a plain string (``--set smtc.variant=cb``).
    """
    where = f"--set {shorten(text)}"
    lhs, eq, raw = text.partition("=")
    lhs = lhs.strip()
    is_table = lhs.startswith("@")
    if is_table:
        lhs = lhs[1:]
    path = _parse_key(lhs) if eq else None
    if path is None or len(path) < 2:
        raise ConfigError(f"{where}: expected NODE.PARAM=VALUE, axes.AXIS=VALUE or @TABLE.KEY=VALUE")
    value = _parse_value(raw.strip(), where)
    if is_table:
        return Override(text, "@", path, value)
    if path[0] == "axes" and len(path) != 2:
        raise ConfigError(f"{where}: an axes override sets a whole axis: axes.AXIS=[values]")
    return Override(text, path[0], path[1:], value)


def _parse_key(lhs: str) -> tuple[str, ...] | None:
    if not lhs or "\n" in lhs:
        return None
    try:
        doc = tomllib.loads(f"{lhs} = 0")
    except (tomllib.TOMLDecodeError, RecursionError):
        return None
    path: list[str] = []
    cur: Any = doc
    while isinstance(cur, dict):
        if len(cur) != 1:
            return None
        (k, cur), = cur.items()
        path.append(k)
    return tuple(path)


def _parse_value(raw: str, where: str) -> Any:
    try:
        doc = tomllib.loads(f"v = {raw}")
    except tomllib.TOMLDecodeError as exc:
        if raw.startswith(_LOOKS_TOML):
            raise ConfigError(f"{where}: VALUE is not valid TOML: {shorten(str(exc))}") from None
        return raw
    except RecursionError:
        raise ConfigError(f"{where}: VALUE is nested too deeply (at most {MAX_DEPTH} levels)") from None
    if set(doc) != {"v"}:
        raise ConfigError(f"{where}: VALUE must be one TOML value")
    if _too_deep(doc["v"]) is not None:
        raise ConfigError(f"{where}: VALUE is nested too deeply (at most {MAX_DEPTH} levels)")
    return doc["v"]


def __getattr__(name: str) -> Any:
    """The plan model used to live here: keep ``from statemerge.pipeline.config import build_plan`` working."""
    if name in {"Plan", "Instance", "Binding", "ExternalFile", "build_plan"}:
        from statemerge.pipeline import plan

        return getattr(plan, name)
    if name in {"instance_key", "stage_code_version", "stage_modules", "hash_external"}:
        from statemerge.pipeline import keys

        return getattr(keys, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
