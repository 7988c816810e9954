"""Bad config and params through the real CLI (issue 9): every generated mutation of the project's
config gets the one-line exit 2 naming the file and the field -- or the suite says what it got.

    python -m bench.reliability.bad_config [--sample N] [--jobs J]   -> bench/reliability/out/bad_config.json

The mutations (statemerge/pipeline/mutations.py) change one field of the real config files --
``[pipeline]``, each experiment's axes and nodes, each node's stage, params (every declared param of
its stage, with the values the param must refuse), inputs and over, the ``[sources]`` mappings, the
``[worlds]`` tables, references and templates, values two files both set, whole files that are not
TOML -- and a few ``--set`` arguments. Each runs in a fresh folder holding the mutated config files
(every sweep axis cut to its first value, so that a value the planner accepts runs in seconds):
``pipeline run EXP:NODE`` for a node's param (so a check made only when the stage runs counts too),
``pipeline dag EXP`` for other experiment fields, ``pipeline experiments`` for the rest. Each CLI
process runs under an address-space limit.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import resource
import subprocess
import sys
import tempfile
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from statemerge.pipeline.execute import load_registry
from statemerge.pipeline.mutations import (
    Mutation,
    apply_mutation,
    config_mutations,
    plan_outcome,
    read_config_files,
    shrink_axes,
    to_toml,
)

REPO = Path(__file__).resolve().parents[2]
OUT = Path(__file__).resolve().parent / "out"
MEMORY_LIMIT_MB = 4096
TIMEOUT_S = 300
PASS = "exit 2, one line naming the file and field"

#: --set arguments that must be refused (experiment, target, argument)
SET_CASES = [
    ("smoke_bw_sga", "dag", "bw.k=0"), ("smoke_bw_sga", "dag", "bw.k=nan"), ("smoke_bw_sga", "dag", "bw.kk=1"),
    ("smoke_bw_sga", "dag", "nosuch.k=1"), ("smoke_bw_sga", "dag", "bw=1"), ("smoke_bw_sga", "dag", "axes.trial=[]"),
    ("smoke_bw_sga", "dag", "axes.world=[5]"), ("smoke_bw_sga", "dag", "axes.trial.x=1"),
    ("smoke_bw_sga", "dag", "bw.k=[1,"), ("smoke_bw_sga", "dag", "ingest.mapping.obs.topic=5"),
    ("smoke_bw_sga", "dag", "ingest.mapping.obs.zz=1"), ("smoke_bw_sga", "dag", "@sources.benchmark.obs.topic=5"),
    ("smoke_bw_sga", "dag", "@sources.nosuch.x=1"), ("smoke_bw_sga", "dag", "bw.k.x=1"),
    ("perimeter", "dag", "sim_train.worlds.office5.field_seed=-1"),
    ("perimeter", "dag", "@worlds.wallfollow.office3.vertices=[[0.0, nan]]"),
    ("perimeter", "dag", "loc_b.sections=[nan]"), ("perimeter", "dag", "a.b=" + "[" * 3000 + "]" * 3000),
]


def _limit() -> None:  # runs in the child before exec
    lim = MEMORY_LIMIT_MB << 20
    resource.setrlimit(resource.RLIMIT_AS, (lim, lim))


def _command(m: Mutation) -> list[str]:
    if m.node is not None and m.experiment is not None:
        return ["run", f"{m.experiment}:{m.node}", "-q", "-j", "1"]
    if m.experiment is not None:
        return ["dag", m.experiment]
    return ["experiments"]


def _write_project(folder: Path, files: list[tuple[str, dict[str, Any]]], m: Mutation | None) -> None:
    if m is not None and m.raw is None:
        files = apply_mutation(files, m)
    for name, data in files:
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_text(to_toml(data))
    if m is not None and m.raw is not None:
        (folder / m.file).write_bytes(m.raw)


def classify(p: subprocess.CompletedProcess[str] | None, file: str, words: list[str]) -> str:
    """The outcome of one CLI run."""
    if p is None:
        return "timeout"
    if "Traceback" in p.stderr:
        return "traceback"
    if p.returncode == 0:
        return "accepted (exit 0)"
    lines = p.stderr.strip().splitlines()
    if p.returncode != 2:
        return f"exit {p.returncode}"
    if len(lines) != 1 or not lines[0].startswith("error: ") or len(lines[0]) > 500:
        return "exit 2, not one line"
    if Path(file).name not in lines[0] or not any(w in lines[0] for w in words):
        return "exit 2, the file or field not named"
    return PASS


def _run(args: list[str], cwd: Path, store: Path) -> subprocess.CompletedProcess[str] | None:
    env = {k: v for k, v in os.environ.items() if k not in ("STATEMERGE_STORE", "STATEMERGE_CONFIG")}
    try:
        return subprocess.run([sys.executable, "-m", "statemerge", "--store", str(store), *args], cwd=cwd, env=env,
                              capture_output=True, text=True, timeout=TIMEOUT_S, preexec_fn=_limit)
    except subprocess.TimeoutExpired:
        return None


def run_mutation(m: Mutation, files: list[tuple[str, dict[str, Any]]], tmp: Path, i: int) -> dict[str, Any]:
    folder = tmp / f"case{i}"
    folder.mkdir()
    _write_project(folder, files, m)
    args = _command(m)
    p = _run(args, folder, tmp / f"store{i}")
    outcome = classify(p, m.file, m.names())
    return {"kind": m.kind, "case": m.label, "command": " ".join(args), "outcome": outcome,
            "stderr": "" if p is None else p.stderr.strip()[-400:]}


def run_set_case(case: tuple[str, str, str], files: list[tuple[str, dict[str, Any]]], tmp: Path,
                 i: int) -> dict[str, Any]:
    exp, cmd, arg = case
    folder = tmp / f"set{i}"
    folder.mkdir()
    _write_project(folder, files, None)
    p = _run([cmd, exp, "--set", arg], folder, tmp / f"sstore{i}")
    words = [w for w in arg.split("=", 1)[0].lstrip("@").split(".") if w]
    outcome = classify(p, "--set", words)
    return {"kind": "--set", "case": f"{exp}: --set {arg[:60]}", "command": f"{cmd} {exp}", "outcome": outcome,
            "stderr": "" if p is None else p.stderr.strip()[-400:]}


def _machine() -> str:
    from bench.harness import machine_info

    mi = machine_info()
    return (f"{mi.get('CPU')}, {mi.get('logical cores (os.cpu_count)')} cores, {mi.get('memory', '?')}, "
            f"{mi.get('OS')}, python {mi.get('python')}")


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sample", type=int, default=None, help="run a seeded random sample of N mutations")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="CLI processes at a time")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    load_registry(["statemerge.registry"], [str(REPO)])
    files = shrink_axes(read_config_files(REPO / "pipeline.toml"))
    all_mutations = config_mutations(files)
    mutations = all_mutations
    n_all = len(mutations)
    if args.sample is not None and args.sample < n_all:
        mutations = random.Random(args.seed).sample(mutations, args.sample)
    results: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bad_config_") as d, ThreadPoolExecutor(args.jobs) as pool:
        tmp = Path(d)
        futs = [pool.submit(run_mutation, m, files, tmp, i) for i, m in enumerate(mutations)]
        futs += [pool.submit(run_set_case, c, files, tmp, i) for i, c in enumerate(SET_CASES)]
        for k, f in enumerate(futs):
            results.append(f.result())
            if (k + 1) % 100 == 0:
                print(f"{k + 1}/{len(futs)} cases, {time.perf_counter() - t0:.0f}s", file=sys.stderr)
    t_cli = time.perf_counter() - t0
    with tempfile.TemporaryDirectory(prefix="bad_config_planner_") as d:  # every mutation, in-process
        for m in all_mutations:
            o = plan_outcome(REPO, files, m, Path(d))
            outcome = (PASS if o.ok(m) else "accepted (exit 0)" if o.status == "accepted"
                       else f"{o.status}, not one line" if not o.one_line()
                       else f"{o.status}, the file or field not named" if o.status == "exit2" else o.status)
            results.append({"kind": f"planner: {m.kind}", "case": m.label, "command": "in-process",
                            "outcome": outcome, "stderr": o.message[:400]})
    cases: dict[str, Counter[str]] = {}
    for r in results:
        cases.setdefault(r["kind"] if r["kind"].startswith("planner: ") else f"cli: {r['kind']}",
                         Counter())[r["outcome"]] += 1
    failures = [{**r, "kind": r["kind"] if r["kind"].startswith("planner: ") else f"cli: {r['kind']}"}
                for r in results if r["outcome"] != PASS]
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    doc = {
        "suite": "bad_config",
        "machine": _machine(),
        "cases": {k: {"n": sum(c.values()), "outcomes": dict(sorted(c.items()))} for k, c in sorted(cases.items())},
        "failures": failures[:100],
        "peak_rss_mb": round(peak, 1),
        "memory_limit_mb": MEMORY_LIMIT_MB,
        "wall_s": round(time.perf_counter() - t0, 1),
        "notes": [
            f"cli: {len(mutations)} of the {n_all} generated config mutations"
            + (f" (a seeded sample, seed {args.seed})" if len(mutations) < n_all else "")
            + f" and {len(SET_CASES)} --set arguments, each through the real CLI (python -m statemerge) in a "
              f"fresh folder, {args.jobs} at a time ({t_cli:.0f} s)",
            f"planner: all {n_all} mutations through the loader and planner in-process "
            f"(statemerge.pipeline.mutations.plan_outcome), as tests/test_bad_config.py does for one per field",
            "pass = exit status 2, exactly one line on stderr starting 'error: ', no traceback, naming the file "
            "(or --set) and the field; anything else is listed under failures",
            "configs with every sweep axis cut to its first value (same fields, small plans); a node's param is "
            "tried with `pipeline run EXP:NODE`, so a value refused only when the stage runs counts as well",
            f"each CLI process under RLIMIT_AS = {MEMORY_LIMIT_MB} MiB; peak RSS is the largest of them",
        ],
    }
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / "bad_config.json"
    path.write_text(json.dumps(doc, indent=1) + "\n")
    n_pass = sum(r["outcome"] == PASS for r in results)
    print(f"bad_config: {n_pass}/{len(results)} cases passed; {path}", file=sys.stderr)
    return path


if __name__ == "__main__":
    main()
