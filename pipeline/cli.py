"""The ``pipeline`` command line (click).

Exit status: 0 success; 2 bad usage, config, params or input data (one line, no
traceback unless --debug); 1 a stage failed (one line naming the stage and cause).
"""

from __future__ import annotations

import json
import os
import re
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import click

from statemerge.pipeline.codeversion import configured_kernel_cache
from statemerge.pipeline.config import Config, load_config, shorten
from statemerge.pipeline.errors import ConfigError, StageFailed, StatemergeError, UsageError
from statemerge.pipeline.execute import load_registry
from statemerge.pipeline.filetypes import describe_file
from statemerge.pipeline.keys import stage_modules
from statemerge.pipeline.plan import Binding, Instance, Plan, build_plan
from statemerge.pipeline.runner import EXECUTORS, InstanceResult, run_plan
from statemerge.pipeline.runs import forget_run, record_run, recorded_runs
from statemerge.pipeline.stage import REGISTRY, Table
from statemerge.pipeline.store import STORE_ENV, Artifact, Store, is_url, open_store

__all__ = ["main", "cli"]


class Ctx:
    def __init__(self, config: str | None, store: str | None, debug: bool) -> None:
        self.config_path, self.store_path, self.debug = config, store, debug
        self._cfg: Config | None = None

    @property
    def cfg(self) -> Config:
        if self._cfg is None:
            cfg = load_config(self.config_path)
            try:
                load_registry(cfg.registry, [str(cfg.root)])
            except UsageError as exc:
                raise UsageError(f"{cfg.where('pipeline', 'registry')}: {exc}") from None
            self._cfg = cfg
        return self._cfg

    def _store_location(self) -> tuple[str, str]:
        """The store (a folder, or a URL) and where it was given, for errors."""
        if self.store_path:
            return self.store_path, f"--store {self.store_path}"
        if os.environ.get(STORE_ENV):
            return os.environ[STORE_ENV], f"${STORE_ENV}={os.environ[STORE_ENV]}"
        try:
            cfg = self.cfg
        except ConfigError:
            return "artifacts", "the default store ./artifacts"
        raw = cfg.data.get("pipeline", {}).get("store")
        if raw is not None:
            return raw if "://" in raw else str(cfg.store), cfg.where("pipeline", "store")
        return str(cfg.store), f"the default store {cfg.store}"

    @property
    def store(self) -> Store:
        return open_store(self._store_location()[0])

    def writable_store(self) -> Store:
        """The store, its folder created if missing; a folder that cannot be one is a one-line usage error."""
        location, source = self._store_location()
        if not is_url(location):  # a URL is the store backend's business
            _check_store_folder(Path(location), source)
        return open_store(location)


def _check_store_folder(path: Path, source: str) -> None:
    full = path.resolve()
    for folder in (full, *full.parents):
        if folder.exists():
            if not folder.is_dir():
                where = "is" if folder == full else f"would be inside '{folder}', which is"
                raise UsageError(f"{source}: the store folder '{path}' {where} a file, not a folder")
            break
    try:
        full.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{source}: cannot create the store folder '{path}': {exc.strerror or exc}") from None
    if not os.access(full, os.W_OK | os.X_OK):
        raise UsageError(f"{source}: the store folder '{path}' is not writable")


def _echo_json(obj: Any) -> None:
    click.echo(json.dumps(obj, indent=1, sort_keys=True, default=str))


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--config", "config", type=click.Path(dir_okay=False), default=None,
              help="Experiment config (default: $STATEMERGE_CONFIG, else the first pipeline.toml "
                   "in this folder or a folder above it).")
@click.option("--store", "store", type=click.Path(file_okay=False), default=None,
              help=f"Artifact store: a directory, file:// or s3://bucket/prefix URL "
                   f"(default: from the config, ./artifacts, or ${STORE_ENV}).")
@click.option("--debug", is_flag=True, help="Show tracebacks.")
@click.pass_context
def cli(ctx: click.Context, config: str | None, store: str | None, debug: bool) -> None:
    """statemerge pipeline: run experiments and inspect their artifacts."""
    ctx.obj = Ctx(config, store, debug)


# ---------------------------------------------------------------- run

def _targets(cfg: Config, target: str, overrides: Sequence[str]) -> tuple[Plan, list[Instance]]:
    exp, _, node = target.partition(":")
    plan = build_plan(cfg, exp, overrides)
    if not node:
        return plan, list(plan.instances)
    node, coords = _parse_coords(node)
    if node not in plan.nodes:
        raise ConfigError(f"experiment '{exp}' has no node '{node}' (nodes: {', '.join(plan.node_order)})")
    insts = [i for i in plan.nodes[node] if all(str(i.coords.get(k)) == v or
                                                 (isinstance(i.coords.get(k), dict) and
                                                  i.coords[k].get("name") == v) for k, v in coords.items())]
    if not insts:
        raise ConfigError(f"{target}: no instance of node '{node}' has coordinates {coords}")
    return plan, insts


def _parse_coords(node: str) -> tuple[str, dict[str, str]]:
    m = re.fullmatch(r"([^\[\]]+)(?:\[(.*)\])?", node)
    if not m:
        raise ConfigError(f"cannot parse target node '{node}' (expected NODE or NODE[axis=value,...])")
    coords = {}
    if m.group(2):
        for part in m.group(2).split(","):
            k, _, v = part.partition("=")
            coords[k.strip()] = v.strip()
    return m.group(1), coords


@cli.command()
@click.argument("target")
@click.option("--set", "overrides", multiple=True, metavar="NODE.PARAM=VALUE",
              help="Override a parameter (repeatable); NODE 'axes' overrides a sweep axis.")
@click.option("-j", "--jobs", type=click.IntRange(min=1), default=None, help="Parallel workers (default: cores).")
@click.option("--executor", type=click.Choice(sorted(EXECUTORS)), default="local", show_default=True,
              help="local: a process pool; serial: in this process; dask: a dask.distributed cluster.")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="Dask scheduler address (tcp://host:8786); implies --executor dask. "
                   "Without it, --executor dask starts a LocalCluster sized to this machine.")
@click.option("--force", multiple=True, metavar="NODE", help="Recompute this node's instances even if cached.")
@click.option("--json", "as_json", is_flag=True, help="Print a machine-readable result.")
@click.option("-q", "--quiet", is_flag=True, help="Print only the final summary line.")
@click.pass_obj
def run(obj: Ctx, target: str, overrides: tuple[str, ...], jobs: int | None, executor: str,
        scheduler: str | None, force: tuple[str, ...], as_json: bool, quiet: bool) -> None:
    """Run EXPERIMENT, or EXPERIMENT:NODE (and what it needs)."""
    if scheduler:
        executor = "dask"
    finished: list[InstanceResult] = []  # as they complete, so a failed run still reports them
    store: Store | None = None
    try:
        cfg = obj.cfg
        plan, targets = _targets(cfg, target, overrides)
        store = obj.writable_store()
        store.clean_tmp(older_than_s=3600)
        _record(store, plan.experiment, overrides, cfg)
        from statemerge.pipeline.progress import Progress

        with Progress(enabled=not (quiet or as_json)) as prog:
            result = run_plan(plan, store, targets, registry=cfg.registry, sys_path=[str(cfg.root)],
                              executor=executor, jobs=jobs or cfg.jobs, force=force,
                              on_event=_run_events(prog, finished),
                              executor_options={"scheduler": scheduler} if executor == "dask" else None)
    except StatemergeError as exc:
        if as_json:
            _echo_json({
                "experiment": target.partition(":")[0], "target": target, "status": "failed",
                "exit_code": exc.exit_code, "error": str(exc),
                **{k: sum(r.status == k for r in finished) for k in ("ran", "cached", "reused")},
                "instances": [_result_json(r, store) for r in finished] if store is not None else [],
            })
        raise
    if as_json:
        _echo_json({
            "experiment": plan.experiment, "target": target, "status": "ok", "wall_s": round(result.wall_s, 3),
            "ran": result.count("ran"), "cached": result.count("cached"), "reused": result.count("reused"),
            "instances": [_result_json(r, store) for r in result.results],
        })
        return
    click.echo(f"{target}: {result.count('ran')} ran, {result.count('cached')} cached, "
               f"{result.count('reused')} reused by another run, in {result.wall_s:.2f}s  (store {store.root})")


def _record(store: Store, experiment: str, overrides: Sequence[str], cfg: Config) -> None:
    """Record a --set run so that gc keeps its artifacts (pipeline/runs.py)."""
    try:
        record_run(store.root, experiment, overrides, cfg.path)
    except OSError as exc:
        click.echo(f"warning: could not record the run in {store.root}: {exc.strerror or exc} "
                   f"(gc will not keep its artifacts)", err=True)


def _run_events(prog: Any, finished: list[InstanceResult]) -> Any:
    """The runner's event callback: collects results, announces a cold numba compile once."""
    kc = configured_kernel_cache()
    pending = [kc] if kc is not None and kc.cold else []

    def on_event(kind: str, obj: Any, done: int, total: int) -> None:
        if kind == "start":
            if pending and set(stage_modules(obj.stage)) & set(pending[0].modules):
                prog.note(f"compiling numeric kernels (the first run of this code version pays a few seconds "
                          f"once; they are cached in {pending.pop().path})")
        else:
            finished.append(obj)
        prog.event(kind, obj, done, total)

    return on_event


def _result_json(r: InstanceResult, store: Store) -> dict[str, Any]:
    art = store.get(r.instance.stage.name, r.instance.key)
    files = {} if art is None else {o: str(art.path / f["name"]) for o, f in art.manifest["files"].items()}
    return {"node": r.instance.node, "label": r.instance.label, "stage": r.instance.stage.name,
            "coords": r.instance.coords, "key": r.instance.key, "status": r.status,
            "wall_s": round(r.wall_s, 4), "path": r.path, "files": files, "warnings": r.warnings}


# ---------------------------------------------------------------- ls / show

def _plan_keys(cfg: Config, experiment: str, overrides: Sequence[str] = ()) -> set[str]:
    return {inst.key for inst in build_plan(cfg, experiment, overrides).instances}


def _art_row(art: Artifact) -> dict[str, Any]:
    m = art.manifest
    return {"key": art.key, "stage": art.stage, "label": m.get("label"), "created": m.get("created"),
            "experiment": m.get("experiment"), "params": m.get("params", {}),
            "wall_time_s": m.get("wall_time_s"), "path": str(art.path),
            "files": {o: {"path": str(art.path / f["name"]), "bytes": f["bytes"], "rows": f.get("rows")}
                      for o, f in m.get("files", {}).items()}}


def _fmt_params(params: dict[str, Any], limit: int = 90) -> str:
    """``k=4 variant=cbf mapping={...}``: a param's value in compact JSON, long tables and lists elided."""
    parts = []
    for k, v in sorted(params.items()):
        text = json.dumps(v, sort_keys=True, separators=(",", ":"), default=str)
        if len(text) > 24 and isinstance(v, dict | list):
            text = "{...}" if isinstance(v, dict) else f"[...{len(v)}]"
        parts.append(f"{k}={shorten(text, 32)}")
    return shorten(" ".join(parts), limit) if parts else "-"


@cli.command("ls")
@click.option("--stage", "stage_name", default=None, help="Only artifacts of this stage.")
@click.option("--experiment", default=None, help="Only artifacts reachable from this experiment.")
@click.option("--set", "overrides", multiple=True, metavar="NODE.PARAM=VALUE",
              help="With --experiment: the artifacts of that experiment run with these overrides.")
@click.option("--json", "as_json", is_flag=True)
@click.pass_obj
def ls_cmd(obj: Ctx, stage_name: str | None, experiment: str | None, overrides: tuple[str, ...],
           as_json: bool) -> None:
    """List artifacts in the store, with their params."""
    if overrides and not experiment:
        raise UsageError("ls --set needs --experiment EXPERIMENT (the overrides apply to that experiment's plan)")
    arts = [a for a in obj.store.iter_artifacts() if stage_name is None or a.stage == stage_name]
    if experiment:
        keep = _plan_keys(obj.cfg, experiment, overrides)
        arts = [a for a in arts if a.key in keep]
    rows = [_art_row(a) for a in arts]
    if as_json:
        _echo_json(rows)
        return
    for r in rows:
        size = sum(f["bytes"] for f in r["files"].values())
        click.echo(f"{r['key'][:12]}  {r['stage']:<20} {str(r['label']):<40} {size:>10} B  {r['created']}  "
                   f"{_fmt_params(r['params'])}")
    click.echo(f"{len(rows)} artifacts in {obj.store.root}")


def _resolve_ref(obj: Ctx, ref: str, overrides: Sequence[str] = ()) -> list[Artifact]:
    store = obj.store
    if re.fullmatch(r"[0-9a-f]{4,64}", ref):
        arts = store.find(ref)
        if not arts:
            raise UsageError(f"no artifact with key prefix '{ref}' in {store.root}")
        return arts
    if ":" not in ref:
        raise UsageError(f"REF must be a key prefix (hex) or EXPERIMENT:NODE[axis=value,...], got '{ref}'")
    plan, insts = _targets(obj.cfg, ref, overrides)
    arts = [a for a in (store.get(i.stage.name, i.key) for i in insts) if a is not None]
    if not arts:
        sets = "".join(f" --set {o}" for o in overrides)
        raise UsageError(f"{ref}{sets}: not computed yet in {store.root}; run `pipeline run {ref}{sets}`")
    return arts


_LINEAGE_ITEMS = 3


def _lineage(store: Store, art: Artifact, depth: int = 0, seen: set[str] | None = None) -> list[str]:
    seen = seen if seen is not None else set()
    lines = []
    for slot, ref in sorted(art.manifest.get("inputs", {}).items()):
        refs = ref if ref and isinstance(ref[0], list) else [ref]
        if len(refs) > _LINEAGE_ITEMS:  # a gathered sweep: show a few, count the rest
            lines.append(f"{'  ' * depth}{slot} <- {len(refs)} gathered artifacts (first {_LINEAGE_ITEMS} shown)")
            refs = refs[:_LINEAGE_ITEMS]
        for r in refs:
            if r is None:
                continue
            if r[0] == "file":
                lines.append(f"{'  ' * depth}{slot} <- file {r[1][:12]}")
                continue
            ups = store.find(r[0])
            if not ups:
                lines.append(f"{'  ' * depth}{slot} <- {r[0][:12]} (missing)")
                continue
            up = ups[0]
            lines.append(f"{'  ' * depth}{slot} <- {up.stage} {up.manifest.get('label')} {up.key[:12]}")
            if up.key not in seen and depth < 6:
                seen.add(up.key)
                lines.extend(_lineage(store, up, depth + 1, seen))
    return lines


def _table_outputs(art: Artifact) -> dict[str, Any]:
    """Output name -> TableSchema declared by the (registered) stage, where known."""
    sd = REGISTRY.get(art.stage)
    if sd is None:
        return {}
    return {o: d.schema for o, d in sd.outputs.items() if isinstance(d, Table)}


@cli.command()
@click.argument("ref")
@click.option("--rows", "n_rows", default=5, show_default=True, help="Rows of each table to show.")
@click.option("--set", "overrides", multiple=True, metavar="NODE.PARAM=VALUE",
              help="With EXPERIMENT:NODE: the instance of the run with these overrides.")
@click.option("--json", "as_json", is_flag=True)
@click.pass_obj
def show(obj: Ctx, ref: str, n_rows: int, overrides: tuple[str, ...], as_json: bool) -> None:
    """Show an artifact: manifest, schema, lineage, first rows (REF = key prefix or EXPERIMENT:NODE)."""
    import pyarrow.parquet as pq

    try:
        _ = obj.cfg  # loads the registry, for schema summaries
    except ConfigError:
        if ":" in ref:
            raise
    arts = _resolve_ref(obj, ref, overrides)
    docs: list[dict[str, Any]] = []
    heads: dict[tuple[str, str], Any] = {}  # (key, output) -> first rows, for the text view
    for art in arts:
        schemas = _table_outputs(art)
        tables = {}
        outputs = {}
        for out, f in art.manifest["files"].items():
            path = art.file(out)
            outputs[out] = {"path": str(path), "bytes": f["bytes"], "type": f.get("type"),
                            "content": "Parquet table" if path.suffix == ".parquet" else describe_file(path)}
            if path.suffix != ".parquet":
                continue
            table = pq.read_table(path)
            entry: dict[str, Any] = {
                "path": str(path), "rows": table.num_rows,
                "schema": [{"name": fld.name, "type": str(fld.type), "nullable": fld.nullable}
                           for fld in table.schema],
                "head": table.slice(0, n_rows).to_pylist(),
            }
            heads[(art.key, out)] = table.slice(0, n_rows)
            decl = schemas.get(out)
            if decl is not None and decl.summary is not None:
                entry["summary"] = decl.summary(table)
            tables[out] = entry
        docs.append({"manifest": art.manifest, "path": str(art.path), "tables": tables, "outputs": outputs,
                     "lineage": _lineage(obj.store, art)})
    if as_json:
        _echo_json(docs if len(docs) > 1 else docs[0])
        return
    for d in docs:
        m = d["manifest"]
        click.echo(f"== {m['stage']}  {m.get('label')}  key {m['key']}")
        click.echo(f"path: {d['path']}")
        for k in ("kind", "created", "wall_time_s", "code_version"):
            click.echo(f"{k}: {m.get(k)}")
        click.echo(f"params: {json.dumps(m.get('params'), sort_keys=True, default=str)}")
        if m.get("warnings"):
            click.echo(f"warnings: {m['warnings']}")
        if m.get("meta"):
            click.echo(f"meta: {json.dumps(m['meta'], sort_keys=True, default=str)}")
        click.echo("lineage:" + ("" if d["lineage"] else " (source)"))
        for line in d["lineage"]:
            click.echo("  " + line)
        for out, f in m["files"].items():
            rows = f", {f['rows']} rows" if "rows" in f else ""
            t = d["tables"].get(out)
            what = "" if t is not None else f", {d['outputs'][out]['content']}"
            click.echo(f"output {out}: {f['name']} ({f['bytes']} bytes{rows}{what})")
            click.echo(f"  path: {d['outputs'][out]['path']}")
            if t is None:
                continue
            click.echo("  schema: " + ", ".join(f"{c['name']}:{c['type']}" for c in t["schema"]))
            if "summary" in t:
                for k, v in t["summary"].items():
                    click.echo(f"  {k}: {v}")
            import polars as pl

            with pl.Config(tbl_rows=n_rows, tbl_cols=12, fmt_str_lengths=40):
                head = pl.from_arrow(heads[(m["key"], out)])
                click.echo("  " + str(head).replace("\n", "\n  "))


# ---------------------------------------------------------------- verify

@cli.command()
@click.argument("ref", required=False)
@click.option("--remove", is_flag=True, help="Delete the corrupt artifacts, so the next run recomputes them.")
@click.option("--json", "as_json", is_flag=True)
@click.pass_obj
def verify(obj: Ctx, ref: str | None, remove: bool, as_json: bool) -> None:
    """Re-hash artifacts and name any whose files changed (REF: key prefix, EXPERIMENT or EXPERIMENT:NODE).

    Exit status 0 if every artifact checked is intact, 1 if any is corrupt.
    """
    store = obj.store
    if ref is None:
        arts = list(store.iter_artifacts(broken=True))
    elif re.fullmatch(r"[0-9a-f]{4,64}", ref):
        arts = [a for a in store.iter_artifacts(broken=True) if a.key.startswith(ref)]
        if not arts:
            raise UsageError(f"no artifact with key prefix '{ref}' in {store.url}")
    else:
        _, insts = _targets(obj.cfg, ref, ())
        arts = [a for a in (store.raw(i.stage.name, i.key) for i in insts) if a is not None]
    bad: list[dict[str, Any]] = []
    for art in arts:
        problems = store.verify(art)
        if problems:
            bad.append({"stage": art.stage, "key": art.key, "label": art.manifest.get("label"),
                        "path": str(art.path), "problems": problems})
            if remove:
                store.remove(art)
    if as_json:
        _echo_json({"checked": len(arts), "corrupt": bad, "removed": remove})
    else:
        for b in bad:
            click.echo(f"corrupt {b['stage']} {b['key'][:12]} {b['label']}: {'; '.join(b['problems'])}"
                       f"{' (removed)' if remove else ''}")
        click.echo(f"{len(arts)} artifacts verified, {len(bad)} corrupt in {store.url}")
    if bad:
        sys.exit(1)


# ---------------------------------------------------------------- dag / gc / sources / stages

def _binding_source(b: Binding) -> str:
    if b.external is not None:
        return f"file:{b.external.path}"
    return f"{b.refs[0][0].node}.{b.refs[0][1]}"


@cli.command()
@click.argument("experiment")
@click.option("--set", "overrides", multiple=True, metavar="NODE.PARAM=VALUE")
@click.option("--json", "as_json", is_flag=True)
@click.pass_obj
def dag(obj: Ctx, experiment: str, overrides: tuple[str, ...], as_json: bool) -> None:
    """Show an experiment's DAG and what of it is cached."""
    plan = build_plan(obj.cfg, experiment, overrides)
    store = obj.store
    rows: list[dict[str, Any]] = []
    for n in plan.node_order:
        insts = plan.nodes[n]
        cached = sum(store.exists(i.stage.name, i.key) for i in insts)
        ups = sorted({_binding_source(b) for i in insts[:1] for b in i.inputs.values()
                      if b is not None and (b.refs or b.external is not None)})
        rows.append({"node": n, "stage": insts[0].stage.name, "kind": insts[0].stage.kind,
                     "axes": list(insts[0].coords), "instances": len(insts), "cached": cached, "inputs": ups})
    if as_json:
        _echo_json({"experiment": experiment, "nodes": rows})
        return
    click.echo(f"experiment {experiment}: {len(plan.instances)} instances")
    for r in rows:
        axes = f" over {','.join(r['axes'])}" if r["axes"] else ""
        src = f" <- {', '.join(r['inputs'])}" if r["inputs"] else ""
        click.echo(f"  {r['node']:<18} {r['stage']:<20} {r['cached']:>5}/{r['instances']:<5} cached{axes}{src}")


@cli.command()
@click.option("--dry-run", is_flag=True, help="Only list what would be removed.")
@click.option("--forget-runs", is_flag=True,
              help="Forget the recorded --set runs first: keep only what the experiments reach with their own params.")
@click.pass_obj
def gc(obj: Ctx, dry_run: bool, forget_runs: bool) -> None:
    """Remove artifacts that neither the config's experiments nor a recorded --set run reach.

    An experiment (or recorded run) that cannot be planned now, e.g. because an input file is
    missing, is skipped with a warning, and the artifacts it created are kept.
    """
    cfg = obj.cfg
    store = obj.store
    runs = recorded_runs(store.root)
    if forget_runs:
        for rec in runs:
            click.echo(f"{'would forget' if dry_run else 'forgot'} run: {rec.label}")
            if not dry_run:
                forget_run(rec)
        runs = []
    keep: set[str] = set()
    protect: set[str] = set()  # experiments whose plan failed: keep what they created
    for name in cfg.experiments:
        try:
            keep |= _plan_keys(cfg, name)
        except UsageError as exc:
            protect.add(name)
            click.echo(f"warning: experiment '{name}' cannot be planned, so its artifacts are kept: {exc}", err=True)
    for rec in runs:
        if rec.experiment not in cfg.experiments:
            click.echo(f"{'would forget' if dry_run else 'forgot'} run of a removed experiment: {rec.label}")
            if not dry_run:
                forget_run(rec)
            continue
        try:
            keep |= _plan_keys(cfg, rec.experiment, rec.overrides)
        except UsageError as exc:
            protect.add(rec.experiment)
            click.echo(f"warning: recorded run '{rec.label}' cannot be planned, so the artifacts of experiment "
                       f"'{rec.experiment}' are kept (drop the record with gc --forget-runs): {exc}", err=True)
    doomed = [a for a in store.iter_artifacts() if a.key not in keep and a.manifest.get("experiment") not in protect]
    for a in doomed:
        click.echo(f"{'would remove' if dry_run else 'removed'} {a.stage} {a.key[:12]} {a.manifest.get('label')}")
        if not dry_run:
            store.remove(a)
    # A local writer's temp dir names its pid, so gc removes only dead writers'; an object store has no pid
    # to tell a live writer's upload from a killed one's, so there only uploads older than an hour go.
    tmp = 0 if dry_run else store.clean_tmp(older_than_s=3600 if is_url(store.url) else 0)
    click.echo(f"{len(doomed)} artifacts {'to remove' if dry_run else 'removed'}, {tmp} temp dirs cleaned; "
               f"{len(keep)} reachable keys kept ({len(cfg.experiments)} experiments, {len(runs)} recorded runs)")


@cli.command("runs")
@click.option("--json", "as_json", is_flag=True)
@click.pass_obj
def runs_cmd(obj: Ctx, as_json: bool) -> None:
    """List the recorded --set runs of the store (which gc keeps)."""
    recs = recorded_runs(obj.store.root)
    if as_json:
        _echo_json([{"experiment": r.experiment, "overrides": list(r.overrides), "config": r.config,
                     "first": r.first, "last": r.last} for r in recs])
        return
    for r in recs:
        click.echo(f"{r.last}  {r.label}")
    click.echo(f"{len(recs)} recorded runs in {obj.store.root}")


def _print_stage(sd: Any) -> None:
    d = sd.describe()
    click.echo(f"{d['name']}  ({d['kind']}, {d['module']})  {d['doc']}")
    if d["inputs"]:
        click.echo("  inputs:  " + ", ".join(f"{k}: {v['type']}{'[]' if v['many'] else ''}"
                                          for k, v in d["inputs"].items()))
    click.echo("  outputs: " + ", ".join(f"{k}: {v}" for k, v in d["outputs"].items()))
    for p in d["params"]:
        click.echo(f"  --set NODE.{p['name']}=...  {p['constraint']}, default {p['default']!r}  {p['doc']}")


@cli.command()
@click.option("--json", "as_json", is_flag=True)
@click.pass_obj
def sources(obj: Ctx, as_json: bool) -> None:
    """List the registered trace sources, their params, and the named log mappings."""
    cfg = obj.cfg
    srcs = [sd for sd in REGISTRY.values() if sd.kind == "source"]
    mappings = sorted(cfg.sources)
    if as_json:
        _echo_json({"sources": [s.describe() for s in srcs], "mappings": {m: cfg.sources[m] for m in mappings}})
        return
    for sd in sorted(srcs, key=lambda s: s.name):
        _print_stage(sd)
    click.echo("log mappings ([sources.NAME] in the config, used as ingest mapping = \"@sources.NAME\"): "
               + (", ".join(mappings) or "none"))


@cli.command()
@click.option("--json", "as_json", is_flag=True)
@click.pass_obj
def stages(obj: Ctx, as_json: bool) -> None:
    """List every registered stage with its inputs, outputs and params."""
    _ = obj.cfg  # loads the registry
    if as_json:
        _echo_json([REGISTRY[n].describe() for n in sorted(REGISTRY)])
        return
    for n in sorted(REGISTRY):
        _print_stage(REGISTRY[n])


@cli.command("experiments")
@click.pass_obj
def experiments_cmd(obj: Ctx) -> None:
    """List the experiments of the config."""
    for name, exp in obj.cfg.experiments.items():
        click.echo(f"{name:<16} {exp.get('description', '')}")


def _add_registry_commands(args: list[str]) -> None:
    """Add the click commands the registry modules list in ``COMMANDS`` ("module:attr"), e.g.
    ``pipeline inspect``. Without a readable config: the project's own ``statemerge.registry``."""
    import importlib

    config = next((a.split("=", 1)[1] for a in args if a.startswith("--config=")), None)
    if config is None and "--config" in args[:-1]:
        config = args[args.index("--config") + 1]
    try:
        cfg = load_config(config)
        modules, paths = list(cfg.registry), [str(cfg.root)]
    except Exception:  # noqa: BLE001 - no or bad config: the command that needs it reports it
        modules, paths = ["statemerge.registry"], []
    for p in paths:
        if p not in sys.path:
            sys.path.insert(0, p)
    for name in modules:
        try:
            specs = getattr(importlib.import_module(name), "COMMANDS", [])
            for spec in specs:
                mod, _, attr = spec.partition(":")
                cmd = getattr(importlib.import_module(mod), attr)
                if cmd.name not in cli.commands:
                    cli.add_command(cmd)
        except Exception:  # noqa: BLE001 - a broken registry is reported when its stages load
            continue


def main(argv: list[str] | None = None) -> None:
    """Entry point: maps errors to exit statuses, prints one line unless --debug."""
    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args
    _add_registry_commands(args)
    try:
        cli.main(args=args, prog_name="pipeline", standalone_mode=False)
    except click.exceptions.Abort:
        click.echo("aborted", err=True)
        sys.exit(130)
    except click.exceptions.ClickException as exc:
        exc.show()
        sys.exit(2)
    except StageFailed as exc:
        if debug:
            click.echo(exc.tb or traceback.format_exc(), err=True)
        click.echo(f"error: {exc}", err=True)
        sys.exit(1)
    except UsageError as exc:
        if debug:
            click.echo(getattr(exc, "tb", "") or traceback.format_exc(), err=True)
        click.echo(f"error: {exc}", err=True)
        sys.exit(2)
    except StatemergeError as exc:
        if debug:
            click.echo(traceback.format_exc(), err=True)
        click.echo(f"error: {exc}", err=True)
        sys.exit(1)
    except Exception as exc:  # noqa: BLE001 - a bug: still one line unless --debug
        if debug:
            click.echo(traceback.format_exc(), err=True)
        click.echo(f"internal error: {type(exc).__name__}: {exc} (rerun with --debug for the traceback)", err=True)
        sys.exit(1)
    sys.exit(0)


if __name__ == "__main__":
    main()


