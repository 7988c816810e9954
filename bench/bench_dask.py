"""The benchmark sweep on Dask (LocalCluster of 2 workers) against the local process pool.

Issue 12 target: Dask within 1.3x of the local pool's wall time on this 2-core machine.
Every run is a cold ``pipeline run`` of the sweep into a fresh store, in a subprocess:

- **local pool**: ``-j 2`` (the default executor);
- **dask, own cluster**: ``--executor dask -j 2`` (the run starts and stops a LocalCluster(2));
- **dask, running cluster**: ``--scheduler`` of a LocalCluster(2) started once by the bench
  (how a cluster is used), with the automatic batching, and with one instance per task
  (``STATEMERGE_DASK_BATCH=1``) to show what batching saves.

Overhead per instance = (wall x workers - compute) / instances, where compute is the sum of the
stage functions' own wall times recorded in the manifests: everything that is not the stage
function (process start, imports, reading inputs, hashing, writing, scheduling, idle workers).

The projection of the full sweep (all experiments: ``benchmarks``, whose 10 trials are the 10
seeds, plus ``perimeter``) on 10 and 100 workers replays the DAG with greedy list scheduling:
each instance costs its measured stage time plus the per-instance overhead measured on the
running cluster; startup is added once.
"""

from __future__ import annotations

import heapq
import json
import logging
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.harness import REPO, Section, fmt, md_table

REPEATS = int(os.environ.get("BENCH_DASK_REPEATS", "5"))
#: narrow the sweep to its first N trials (of 10) on a busy machine; the projection still covers all 10
TRIALS = int(os.environ.get("BENCH_DASK_TRIALS", "10"))
WORKERS = 2
FULL = "benchmarks"
QUICK = "smoke_bw_sga"


def _run(store: Path, experiment: str, args: list[str], env_extra: dict[str, str] | None = None,
         narrow: list[str] | None = None) -> float:
    env = {**os.environ, **(env_extra or {})}
    env.pop("STATEMERGE_STORE", None)
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "statemerge", "--store", str(store), "run", experiment, "-q",
                        *(narrow or []), *args],
                       cwd=REPO, env=env, capture_output=True, text=True, timeout=3600)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"pipeline run {experiment} {' '.join(args)} failed: {p.stderr[-2000:]}")
    return wall


def _manifests(store: Path) -> list[dict]:
    return [json.loads(m.read_text()) for m in store.glob("*/*/manifest.json")]


def _hashes(store: Path) -> dict:
    return {(m["stage"], m["key"], n): f["sha256"] for m in _manifests(store) for n, f in m["files"].items()}


def _measure(work: Path, name: str, experiment: str, args: list[str], repeats: int,
             env_extra: dict[str, str] | None = None, narrow: list[str] | None = None) -> dict:
    walls, overheads = [], []
    hashes = None
    for r in range(repeats):
        store = work / f"{name}-{r}"
        wall = _run(store, experiment, args, env_extra, narrow)
        ms = _manifests(store)
        compute = sum(float(m.get("wall_time_s", 0.0)) for m in ms)
        walls.append(wall)
        overheads.append((wall * WORKERS - compute) / max(1, len(ms)))
        hashes = _hashes(store)
        if r < repeats - 1:
            shutil.rmtree(store, ignore_errors=True)
    return {"walls": walls, "wall": statistics.median(walls), "overhead": statistics.median(overheads),
            "instances": len(ms), "compute": compute, "hashes": hashes, "store": work / f"{name}-{repeats - 1}"}


def _project(experiments: list[str], stores: list[Path], overhead_s: float, workers: int,
             overrides: tuple[str, ...] = ()) -> tuple[float, float]:
    """Greedy list-scheduling makespan and critical path (s) of the experiments' DAGs."""
    from statemerge.pipeline.config import build_plan, load_config
    from statemerge.pipeline.execute import load_registry

    cfg = load_config(REPO / "pipeline.toml")
    load_registry(cfg.registry, [str(cfg.root)])
    cost_by_key: dict[str, float] = {}
    by_cell: dict[tuple, list[float]] = {}  # (stage, coords but the trial) -> measured times
    by_stage: dict[str, list[float]] = {}
    for s in stores:
        for m in _manifests(s):
            c = float(m.get("wall_time_s", 0.0))
            cost_by_key[m["key"]] = c
            by_cell.setdefault(_cell(m["stage"], m.get("coords", {})), []).append(c)
            by_stage.setdefault(m["stage"], []).append(c)
    insts = [i for e in experiments for i in build_plan(cfg, e, list(overrides)).instances]

    def measured(i) -> float:  # an unmeasured trial costs the mean of its cell's measured trials
        if i.key in cost_by_key:
            return cost_by_key[i.key]
        cell = by_cell.get(_cell(i.stage.name, i.coords)) or by_stage.get(i.stage.name) or [0.0]
        return statistics.mean(cell)

    cost = {id(i): measured(i) + overhead_s for i in insts}
    ups = {id(i): {id(u) for u in i.upstream()} for i in insts}
    downs: dict[int, list[int]] = {}
    for i in insts:
        for u in ups[id(i)]:
            downs.setdefault(u, []).append(id(i))
    finish: dict[int, float] = {}
    for i in insts:  # plan order is topological
        finish[id(i)] = max((finish[u] for u in ups[id(i)]), default=0.0) + cost[id(i)]
    critical = max(finish.values(), default=0.0)
    waiting = {k: len(v) for k, v in ups.items()}
    ready = [(0.0, n, id(i)) for n, i in enumerate(insts) if not ups[id(i)]]
    heapq.heapify(ready)
    free = [0.0] * workers
    heapq.heapify(free)
    done_at: dict[int, float] = {}
    seq = len(insts)
    while ready:
        t_ready, _, k = heapq.heappop(ready)
        start = max(heapq.heappop(free), t_ready)
        end = start + cost[k]
        heapq.heappush(free, end)
        done_at[k] = end
        for d in downs.get(k, []):
            waiting[d] -= 1
            if waiting[d] == 0:
                seq += 1
                heapq.heappush(ready, (max(done_at[u] for u in ups[d]), seq, d))
    return max(done_at.values(), default=0.0), critical


def _cell(stage: str, coords: dict) -> tuple:
    return (stage, json.dumps({k: v for k, v in coords.items() if k != "trial"}, sort_keys=True, default=str))


def run(quick: bool = False) -> Section:
    from distributed import LocalCluster

    from statemerge.pipeline.dask_executor import FIRST_BATCH, MAX_BATCH, TARGET_BATCH_S, WAVES
    from statemerge.pipeline.runner import single_threaded_workers

    experiment = QUICK if quick else FULL
    repeats = 2 if quick else REPEATS
    narrow = [] if quick or TRIALS >= 10 else ["--set", f"axes.trial={list(range(TRIALS))}"]
    work = Path(tempfile.mkdtemp(prefix="sm-bench-dask-"))
    single_threaded_workers()
    try:
        t0 = time.perf_counter()
        cluster = LocalCluster(n_workers=WORKERS, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=logging.ERROR)
        cluster_start = time.perf_counter() - t0
        try:
            addr = cluster.scheduler_address
            # the workers import the project and load the numba caches once
            _run(work / "warm", QUICK, ["--scheduler", addr], narrow=["--set", "axes.trial=[0]"])
            shutil.rmtree(work / "warm", ignore_errors=True)
            res = {
                "local pool (-j 2)": _measure(work, "pool", experiment, ["-j", str(WORKERS)], repeats,
                                              narrow=narrow),
                "dask, own LocalCluster(2) per run": _measure(work, "dask-own", experiment,
                                                              ["--executor", "dask", "-j", str(WORKERS)], repeats,
                                                              narrow=narrow),
                "dask, running LocalCluster(2), batched": _measure(work, "dask-run", experiment,
                                                                   ["--scheduler", addr], repeats, narrow=narrow),
                "dask, running LocalCluster(2), 1 instance per task": _measure(
                    work, "dask-b1", experiment, ["--scheduler", addr], repeats, {"STATEMERGE_DASK_BATCH": "1"},
                    narrow=narrow),
            }
        finally:
            cluster.close()
        base = res["local pool (-j 2)"]
        rows = []
        for name, r in res.items():
            same = "yes" if r["hashes"] == base["hashes"] else "NO"
            rows.append([name, fmt(r["wall"]), f"{fmt(min(r['walls']))}–{fmt(max(r['walls']))}",
                         f"{r['wall'] / base['wall']:.2f}x", f"{r['overhead'] * 1e3:.1f}", str(r["instances"]), same])
        table = md_table(["executor", "wall s (median)", "range", "vs pool", "overhead ms / instance",
                          "instances", "same keys+bytes as pool"], rows)
        own = res["dask, own LocalCluster(2) per run"]["wall"] / base["wall"]
        running = res["dask, running LocalCluster(2), batched"]
        b1 = res["dask, running LocalCluster(2), 1 instance per task"]
        lines = [
            f"Experiment `{experiment}`{' narrowed to trials 0..' + str(TRIALS - 1) if narrow else ''} "
            f"({base['instances']} instances; stage functions' compute "
            f"{fmt(base['compute'])} s in total), cold into a fresh store each run, median of {repeats} runs; "
            f"{WORKERS} single-threaded workers everywhere. LocalCluster start-up alone: {fmt(cluster_start)} s.",
            "", table, "",
            f"**Target (Dask within 1.3x of the local pool): {'met' if own <= 1.3 else 'NOT met'} with a LocalCluster "
            f"started per run ({own:.2f}x), {'met' if running['wall'] / base['wall'] <= 1.3 else 'NOT met'} on a "
            f"running cluster ({running['wall'] / base['wall']:.2f}x).**",
            "",
            f"Batching: instances ready together are grouped per stage into tasks of at most "
            f"ceil(ready / ({WAVES} x workers)) instances and {TARGET_BATCH_S} s of measured work "
            f"({FIRST_BATCH} while a stage is unmeasured, at most {MAX_BATCH}). One instance per task costs "
            f"{fmt(b1['overhead'] * 1e3)} ms of overhead per instance against {fmt(running['overhead'] * 1e3)} ms "
            f"batched ({b1['wall'] / running['wall']:.2f}x the wall time).",
        ]
        if not quick:
            shutil.rmtree(work / "perimeter", ignore_errors=True)
            _run(work / "perimeter", "perimeter", ["-j", str(WORKERS)])
            stores = [running["store"], work / "perimeter"]
            check, _ = _project([FULL], stores, running["overhead"], WORKERS, tuple(narrow[1:]))
            proj_rows = [[f"{WORKERS} (the sweep measured above: {fmt(running['wall'])} s)", fmt(check), "-"]]
            for w in (WORKERS, 10, 100):
                span, crit = _project(["benchmarks", "perimeter"], stores, running["overhead"], w)
                proj_rows.append([str(w), fmt(span + cluster_start), fmt(crit)])
            lines += ["", "Projection of the full sweep (`benchmarks`: 14 worlds x 10 trials, the 10 seeds; plus "
                      "`perimeter`), from the measured stage times (a trial not run here costs the mean of the "
                      "same stage and world over the trials run) and the measured Dask overhead per instance, "
                      "by greedy list scheduling of the DAG (the first row replays the measured sweep, to check "
                      "the model; projections exclude the CLI's own start-up and planning):", "",
                      md_table(["workers", "projected wall s", "critical path s"], proj_rows)]
        return Section(title="Dask executor: benchmark sweep on LocalCluster(2) vs the local pool",
                       body="\n".join(lines), order=60)
    finally:
        shutil.rmtree(work, ignore_errors=True)
