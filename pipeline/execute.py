"""Running one instance: load inputs, call the pure stage function, validate, publish.

This is the only code that touches a stage's data. It runs in the runner's process
(serial executor) or in a worker process (local pool, Dask worker); everything it
receives is a picklable :class:`Task`, and it returns a plain dict, never raising
across the process boundary.

Concurrency: the instance is computed under its key's exclusive lock; inputs are read
under their keys' shared locks (so a concurrent ``--force`` of an input waits until the
read is done, defect D7), and every input's bytes are checked against the sha256 in its
manifest as they are read.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import sys
import time
import traceback
import warnings
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from statemerge.pipeline.codeversion import configure_kernel_cache, library_versions
from statemerge.pipeline.errors import StoreError, UsageError
from statemerge.pipeline.schema import TableSchema, validate_table
from statemerge.pipeline.stage import REGISTRY, Item, Table
from statemerge.pipeline.store import Store, open_store, read_verified

__all__ = ["Task", "InputSpec", "execute", "execute_batch", "load_registry", "load_output"]


@dataclass(frozen=True)
class InputSpec:
    """A slot's data: gathered items (coords, stage, key, output) or an external path."""

    many: bool
    items: tuple[tuple[dict[str, Any], str, str, str], ...] = ()
    external: str | None = None


@dataclass(frozen=True)
class Task:
    store: str
    registry: tuple[str, ...]
    sys_path: tuple[str, ...]
    stage: str
    node: str
    label: str
    key: str
    params: dict[str, Any]
    inputs: dict[str, InputSpec | None]
    coords: dict[str, Any] = field(default_factory=dict)
    code_version: str = ""
    modules: tuple[str, ...] = ()
    input_keys: dict[str, Any] = field(default_factory=dict)
    experiment: str = ""
    #: --force: recompute even if published; ``replaces`` is the publish_id the runner saw
    #: (if the artifact was replaced since, by a concurrent forced run, it is reused instead)
    force: bool = False
    replaces: str | None = None


_loaded: set[tuple[str, ...]] = set()


def load_registry(modules: tuple[str, ...] | list[str], sys_path: tuple[str, ...] | list[str] = ()) -> None:
    """Import the registry modules (and each module their STAGES list names)."""
    key = tuple(modules) + ("|",) + tuple(sys_path)
    if key in _loaded:
        return
    for p in sys_path:
        if p not in sys.path:
            sys.path.insert(0, p)
    stage_modules: list[str] = []
    for name in modules:
        try:
            mod = importlib.import_module(name)
        except ImportError as exc:
            raise UsageError(f"registry module '{name}' cannot be imported: {exc}") from None
        stage_modules.extend(sub for sub in getattr(mod, "STAGES", []) if isinstance(sub, str))
    try:
        configure_kernel_cache(stage_modules)  # before the stage modules import numba (issue 9, D8)
    except OSError as exc:
        warnings.warn(f"compiled-kernel cache not configured ({exc}); numba's default cache is used", stacklevel=2)
    for sub in stage_modules:
        try:
            importlib.import_module(sub)
        except ModuleNotFoundError as exc:
            if exc.name != sub:
                raise
            raise UsageError(f"stage module '{sub}' (listed in STAGES of the registry) does not exist") from None
    _loaded.add(key)


def load_output(store: Store, stage: str, key: str, output: str, as_arrow: bool = False,
                schema: TableSchema | None = None) -> Any:
    """Load one output of a published artifact: a DataFrame/Table (validated against ``schema``) or a Path.

    The bytes are checked against the manifest's sha256 (a file changed after publishing
    raises :class:`~statemerge.pipeline.store.CorruptArtifact` naming the artifact). Call it
    under ``store.read_lock(key)``; a returned Path stays valid while that lock is held.
    """
    art = store.get(stage, key)
    if art is None:
        raise StoreError(f"input artifact {stage}/{key[:12]} is missing or incomplete in {store.url}")
    name = str(art.info(output)["name"])
    if name.endswith(".parquet"):
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pq.read_table(pa.BufferReader(read_verified(store, art, output)))
        if schema is not None:
            table = validate_table(table, schema, f"input {stage}/{key[:12]} output '{output}'")
        if as_arrow:
            return table
        import polars as pl

        return pl.from_arrow(table)
    if isinstance(art.path, Path):
        read_verified(store, art, output)
        return art.file(output)
    return store.local_copy(art, output)  # downloads and checks the sha256


def _load_inputs(task: Task, store: Store, held: contextlib.ExitStack) -> dict[str, Any]:
    """The stage's input values. Inputs given as paths keep their shared lock in ``held``."""
    sd = REGISTRY[task.stage]
    out: dict[str, Any] = {}
    for slot, spec in task.inputs.items():
        decl = sd.inputs[slot]
        if spec is None:
            out[slot] = None
            continue
        if spec.external is not None:
            out[slot] = Path(spec.external)
            continue
        schema = decl.type if isinstance(decl.type, TableSchema) else None
        items = []
        for c, st, k, o in spec.items:
            lock = store.read_lock(k)
            lock.__enter__()
            try:
                value = load_output(store, st, k, o, decl.as_arrow, schema)
            except BaseException:
                lock.__exit__(None, None, None)
                raise
            if isinstance(value, Path):
                held.push(lock)  # the stage reads the file later: keep it from being replaced
            else:
                lock.__exit__(None, None, None)  # tables are in memory now
            items.append(Item(coords=c, value=value))
        out[slot] = items if spec.many else items[0].value
    return out


def execute(task: Task) -> dict[str, Any]:
    """Compute and publish one artifact unless someone already has. Never raises."""
    t0 = time.perf_counter()
    try:
        load_registry(task.registry, task.sys_path)
        store = _store(task.store)
        with store.lock(task.key):
            existing = store.get(task.stage, task.key)
            if existing is not None and not (task.force and existing.publish_id == (task.replaces or "")):
                # a concurrent run published it while we waited (or, with --force, replaced it)
                return {"status": "reused", "key": task.key, "path": str(existing.path),
                        "wall_s": time.perf_counter() - t0, "warnings": []}
            sd = REGISTRY[task.stage]
            with contextlib.ExitStack() as held:
                inputs = _load_inputs(task, store, held)
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    t_run = time.perf_counter()
                    result = sd.func(**inputs, **task.params)
                    run_s = time.perf_counter() - t_run
            if not isinstance(result, dict):
                raise TypeError(f"stage function returned {type(result).__name__}, expected a dict of outputs")
            meta = result.pop("_meta", {})
            missing = [o for o in sd.outputs if o not in result]
            extra = [o for o in result if o not in sd.outputs]
            if missing or extra:
                raise TypeError(f"stage returned outputs {sorted(result)}, declared {sorted(sd.outputs)}")
            files: dict[str, tuple[str, bytes, dict[str, Any]]] = {}
            for name, decl in sd.outputs.items():
                data, info = decl.encode(result[name], f"stage '{sd.name}' output '{name}'")
                info["type"] = decl.type_name
                if isinstance(decl, Table) and isinstance(decl.schema, TableSchema):
                    info["truth"] = decl.schema.truth
                files[name] = (name + decl.suffix, data, info)
            msgs = [f"{w.category.__name__}: {w.message}" for w in caught]
            manifest = {
                "node": task.node,
                "label": task.label,
                "experiment": task.experiment,
                "coords": task.coords,
                "kind": sd.kind,
                "params": task.params,
                "inputs": task.input_keys,
                "code_version": task.code_version,
                "modules": list(task.modules),
                "created": datetime.now(UTC).isoformat(timespec="seconds"),
                "wall_time_s": round(run_s, 6),
                "libraries": library_versions(),
                "warnings": msgs,
                "meta": meta,
            }
            art = store.publish(sd.name, task.key, files, manifest, replace=existing)
        return {"status": "ran", "key": task.key, "path": str(art.path), "wall_s": time.perf_counter() - t0,
                "warnings": msgs}
    except UsageError as exc:
        return {"status": "error", "usage": True, "message": str(exc), "traceback": traceback.format_exc()}
    except StoreError as exc:  # full disk, I/O error, corrupt input: the store's one-line error
        return {"status": "error", "usage": False, "store": True, "message": str(exc),
                "traceback": traceback.format_exc()}
    except BaseException as exc:  # noqa: BLE001 - wrapped once, with context, for the runner
        if isinstance(exc, KeyboardInterrupt):
            raise
        return {"status": "error", "usage": False, "message": f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc()}




_stores: dict[tuple[str, int], Store] = {}


def _store(spec: str) -> Store:
    """One store object per spec and process (an object store keeps its connection pool)."""
    k = (spec, os.getpid())
    if k not in _stores:
        _stores[k] = open_store(spec)
    return _stores[k]


def execute_batch(tasks: list[Task]) -> list[dict[str, Any]]:
    """Run several tasks in order in one worker call (batches tiny instances for Dask)."""
    return [execute(t) for t in tasks]
