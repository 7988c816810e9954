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
from typing import Any

import click

from statemerge.pipeline.config import Config, Instance, Plan, build_plan, load_config
from statemerge.pipeline.errors import ConfigError, StageFailed, StatemergeError, UsageError
from statemerge.pipeline.execute import load_registry
from statemerge.pipeline.runner import EXECUTORS, InstanceResult, run_plan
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
            self._cfg = load_config(self.config_path)
            load_registry(self._cfg.registry, [str(self._cfg.root)])
        return self._cfg

    @property
    def store(self) -> Store:
        if self.store_path:
            return open_store(self.store_path)
        if os.environ.get(STORE_ENV):
            return open_store(os.environ[STORE_ENV])
        try:
            raw = self.cfg.data.get("pipeline", {}).get("store", "")
            return open_store(raw if is_url(str(raw)) else self.cfg.store)
        except ConfigError:
            return open_store("artifacts")


def _echo_json(obj: Any) -> None:
    click.echo(json.dumps(obj, indent=1, sort_keys=True, default=str))


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--config", "config", type=click.Path(dir_okay=False), default=None,
              help="Experiment config (default: ./pipeline.toml or $STATEMERGE_CONFIG).")
@click.option("--store", "store", type=click.Path(file_okay=False), default=None,
              help=f"Artifact store: a directory, file:// or s3://bucket/prefix URL "
                   f"(default: from the config, ./artifacts, or ${STORE_ENV}).")
@click.option("--debug", is_flag=True, help="Show tracebacks.")
@click.pass_context
def cli(ctx: click.Context, config: str | None, store: str | None, debug: bool) -> None:
    """statemerge pipeline: run experiments and inspect their artifacts."""
    ctx.obj = Ctx(config, store, debug)


# ---------------------------------------------------------------- run

def _targets(cfg: Config, target: str, overrides: tuple[str, ...]) -> tuple[Plan, list[Instance]]:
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
    cfg = obj.cfg
    plan, targets = _targets(cfg, target, overrides)
    store = obj.store
    store.clean_tmp(older_than_s=3600)
    from statemerge.pipeline.progress import Progress

    with Progress(enabled=not (quiet or as_json)) as prog:
        result = run_plan(plan, store, targets, registry=cfg.registry, sys_path=[str(cfg.root)],
                          executor=executor, jobs=jobs or cfg.jobs, on_event=prog.event, force=force,
                          executor_options={"scheduler": scheduler} if executor == "dask" else None)
    if as_json:
        _echo_json({
            "experiment": plan.experiment, "target": target, "wall_s": round(result.wall_s, 3),
            "ran": result.count("ran"), "cached": result.count("cached"), "reused": result.count("reused"),
            "instances": [_result_json(r, store) for r in result.results],
        })
        return
    click.echo(f"{target}: {result.count('ran')} ran, {result.count('cached')} cached, "
               f"{result.count('reused')} reused by another run, in {result.wall_s:.2f}s  (store {store.root})")


def _result_json(r: InstanceResult, store: Store) -> dict[str, Any]:
    art = store.get(r.instance.stage.name, r.instance.key)
    files = {} if art is None else {o: str(art.path / f["name"]) for o, f in art.manifest["files"].items()}
    return {"node": r.instance.node, "label": r.instance.label, "stage": r.instance.stage.name,
            "coords": r.instance.coords, "key": r.instance.key, "status": r.status,
            "wall_s": round(r.wall_s, 4), "path": r.path, "files": files, "warnings": r.warnings}


# ---------------------------------------------------------------- ls / show

def _reachable(cfg: Config, experiment: str | None) -> dict[str, str]:
    """key -> experiment for every instance of the config's experiments (default params)."""
    out: dict[str, str] = {}
    for name in cfg.experiments:
        if experiment and name != experiment:
            continue
        for inst in build_plan(cfg, name).instances:
            out.setdefault(inst.key, name)
    return out


def _art_row(art: Artifact) -> dict[str, Any]:
    m = art.manifest
    return {"key": art.key, "stage": art.stage, "label": m.get("label"), "created": m.get("created"),
            "wall_time_s": m.get("wall_time_s"), "path": str(art.path),
            "files": {o: {"path": str(art.path / f["name"]), "bytes": f["bytes"], "rows": f.get("rows")}
                      for o, f in m.get("files", {}).items()}}


@cli.command("ls")
@click.option("--stage", "stage_name", default=None, help="Only artifacts of this stage.")
@click.option("--experiment", default=None, help="Only artifacts reachable from this experiment.")
@click.option("--json", "as_json", is_flag=True)
@click.pass_obj
def ls_cmd(obj: Ctx, stage_name: str | None, experiment: str | None, as_json: bool) -> None:
    """List artifacts in the store."""
    arts = [a for a in obj.store.iter_artifacts() if stage_name is None or a.stage == stage_name]
    if experiment:
        keep = _reachable(obj.cfg, experiment)
        arts = [a for a in arts if a.key in keep]
    rows = [_art_row(a) for a in arts]
    if as_json:
        _echo_json(rows)
        return
    for r in rows:
        size = sum(f["bytes"] for f in r["files"].values())
        click.echo(f"{r['key'][:12]}  {r['stage']:<20} {str(r['label']):<48} {size:>10} B  {r['created']}")
    click.echo(f"{len(rows)} artifacts in {obj.store.root}")


def _resolve_ref(obj: Ctx, ref: str) -> list[Artifact]:
    store = obj.store
    if re.fullmatch(r"[0-9a-f]{4,64}", ref):
        arts = store.find(ref)
        if not arts:
            raise UsageError(f"no artifact with key prefix '{ref}' in {store.root}")
        return arts
    if ":" not in ref:
        raise UsageError(f"REF must be a key prefix (hex) or EXPERIMENT:NODE[axis=value,...], got '{ref}'")
    plan, insts = _targets(obj.cfg, ref, ())
    arts = [a for a in (store.get(i.stage.name, i.key) for i in insts) if a is not None]
    if not arts:
        raise UsageError(f"{ref}: not computed yet in {store.root}; run `pipeline run {ref}`")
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
@click.option("--json", "as_json", is_flag=True)
@click.pass_obj
def show(obj: Ctx, ref: str, n_rows: int, as_json: bool) -> None:
    """Show an artifact: manifest, schema, lineage, first rows (REF = key prefix or EXPERIMENT:NODE)."""
    import pyarrow.parquet as pq

    try:
        _ = obj.cfg  # loads the registry, for schema summaries
    except ConfigError:
        pass
    arts = _resolve_ref(obj, ref)
    docs = []
    heads: dict[tuple[str, str], Any] = {}  # (key, output) -> first rows, for the text view
    for art in arts:
        schemas = _table_outputs(art)
        tables = {}
        for out, f in art.manifest["files"].items():
            if not str(f["name"]).endswith(".parquet"):
                continue
            path = art.file(out)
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
        docs.append({"manifest": art.manifest, "path": str(art.path), "tables": tables,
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
            click.echo(f"output {out}: {f['name']} ({f['bytes']} bytes{rows})")
            t = d["tables"].get(out)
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

@cli.command()
@click.argument("experiment")
@click.option("--set", "overrides", multiple=True, metavar="NODE.PARAM=VALUE")
@click.option("--json", "as_json", is_flag=True)
@click.pass_obj
def dag(obj: Ctx, experiment: str, overrides: tuple[str, ...], as_json: bool) -> None:
    """Show an experiment's DAG and what of it is cached."""
    plan = build_plan(obj.cfg, experiment, overrides)
    store = obj.store
    rows = []
    for n in plan.node_order:
        insts = plan.nodes[n]
        cached = sum(store.exists(i.stage.name, i.key) for i in insts)
        ups = sorted({f"{b.refs[0][0].node}.{b.refs[0][1]}" if b.refs else f"file:{b.external.path}"
                      for i in insts[:1] for b in i.inputs.values() if b is not None and (b.refs or b.external)})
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
@click.pass_obj
def gc(obj: Ctx, dry_run: bool) -> None:
    """Remove artifacts unreachable from the current config (and dead writers' temp dirs)."""
    keep = _reachable(obj.cfg, None)
    store = obj.store
    doomed = [a for a in store.iter_artifacts() if a.key not in keep]
    for a in doomed:
        click.echo(f"{'would remove' if dry_run else 'removed'} {a.stage} {a.key[:12]} {a.manifest.get('label')}")
        if not dry_run:
            store.remove(a)
    tmp = 0 if dry_run else store.clean_tmp()
    click.echo(f"{len(doomed)} artifacts {'to remove' if dry_run else 'removed'}, {tmp} temp dirs cleaned; "
               f"{len(keep)} reachable keys kept")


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


def main(argv: list[str] | None = None) -> None:
    """Entry point: maps errors to exit statuses, prints one line unless --debug."""
    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args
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


