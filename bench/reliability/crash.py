"""Crash safety: kill -9 the runner, and separately one pool worker, at random moments.

Each trial starts ``pipeline run smoke_bw_sga`` (one trial, ``-j 2``: a pool of two workers) on
a fresh store, sends SIGKILL at a moment drawn uniformly over an uninterrupted run's wall time,
then checks that (1) nothing the store would serve is corrupt, (2) a rerun exits 0, and (3) the
store then holds exactly the keys and bytes of an uninterrupted run. A killed worker should not
even need the rerun: the runner resubmits its task to a fresh pool.

    python -m bench.reliability.crash            # 50 runner kills + 50 worker kills
    python -m bench.reliability.crash --n 5      # fewer
"""

from __future__ import annotations

import argparse
import os
import random
import shutil
import signal
import tempfile
import time
from pathlib import Path

from bench.reliability.store_common import (
    BASE_ARGS,
    OUT,
    Report,
    cli,
    corrupt_served,
    hashes,
    pool_workers,
    popen,
    wait_gone,
)


def _reference(work: Path) -> tuple[dict, float]:
    ref = work / "ref"
    t0 = time.perf_counter()
    p = cli(ref, *BASE_ARGS, "-j", "2")
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"the uninterrupted run failed: {p.stderr[-2000:]}")
    return hashes(ref), wall


def _check(rep: Report, kind: str, store: Path, ref: dict, first_rc: int | None, note: str) -> None:
    bad = corrupt_served(store)
    if bad:
        rep.add(kind, "corrupt artifact served", {"store": str(store), "detail": bad[:5], "note": note})
        return
    if kind == "worker" and first_rc == 0 and hashes(store) == ref:
        rep.add(kind, "run completed by itself (task resubmitted), identical bytes")
        return
    p = cli(store, *BASE_ARGS, "-j", "2")
    if p.returncode != 0:
        rep.add(kind, "rerun failed", {"store": str(store), "stderr": p.stderr[-500:], "note": note})
        return
    got = hashes(store)
    if got != ref:
        missing, extra = set(ref) - set(got), set(got) - set(ref)
        differ = [k for k in set(ref) & set(got) if ref[k] != got[k]]
        rep.add(kind, "rerun differs from an uninterrupted run",
                {"missing": len(missing), "extra": len(extra), "differ": len(differ), "note": note})
        return
    if corrupt_served(store):
        rep.add(kind, "corrupt artifact served after rerun", {"store": str(store)})
        return
    rep.add(kind, "rerun completed, identical bytes" if first_rc != 0 or kind == "runner"
            else "run completed, identical bytes")


def kill_runner(rep: Report, work: Path, i: int, delay: float, ref: dict) -> bool:
    store = work / f"r{i}"
    p = popen(store, *BASE_ARGS, "-j", "2")
    time.sleep(delay)
    if p.poll() is not None:
        rep.add("runner", "finished before the kill (not counted as a kill)")
        return False
    kids = pool_workers(p.pid)
    os.kill(p.pid, signal.SIGKILL)
    p.communicate()
    wait_gone(kids)  # orphaned workers finish or drop their task, then exit
    _check(rep, "runner", store, ref, None, f"killed at {delay:.2f}s")
    return True


def kill_worker(rep: Report, work: Path, i: int, delay: float, ref: dict, rng: random.Random) -> bool:
    store = work / f"w{i}"
    p = popen(store, *BASE_ARGS, "-j", "2")
    time.sleep(delay)
    victim = None
    deadline = time.time() + 5
    while victim is None and p.poll() is None and time.time() < deadline:
        kids = pool_workers(p.pid)
        if kids:
            victim = rng.choice(kids)
        else:
            time.sleep(0.02)
    if victim is None:
        p.communicate()
        rep.add("worker", "no worker alive at the moment drawn (not counted as a kill)")
        return False
    try:
        os.kill(victim, signal.SIGKILL)
    except ProcessLookupError:
        pass
    _, err = p.communicate(timeout=600)
    _check(rep, "worker", store, ref, p.returncode, f"worker killed at {delay:.2f}s; first run exit {p.returncode}")
    return True


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.reliability.crash", description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=50, help="kills of each kind (default 50)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    rng = random.Random(args.seed)
    rep = Report("crash")
    work = Path(tempfile.mkdtemp(prefix="sm-crash-"))
    try:
        ref, wall = _reference(work)
        rep.notes.append(f"experiment: pipeline run {' '.join(BASE_ARGS[1:])} -j 2 ({len(ref)} artifact files); "
                         f"uninterrupted wall {wall:.1f}s; kill moments uniform in [0.2, {wall:.1f}] s")
        for kind in ("runner", "worker"):
            done = 0
            attempts = 0
            while done < args.n and attempts < 4 * args.n:
                attempts += 1
                delay = rng.uniform(0.2, wall)
                if kind == "runner":
                    done += kill_runner(rep, work, attempts, delay, ref)
                else:
                    done += kill_worker(rep, work, attempts, delay, ref, rng)
                shutil.rmtree(work / f"{kind[0]}{attempts}", ignore_errors=True)
        rep.notes.append("a worker kill: SIGKILL to one of the runner's pool processes; the runner replaces the "
                         "broken pool and resubmits the lost tasks (up to 2 times)")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    path = rep.write(args.out)
    print(f"wrote {path}")
    return 1 if rep.failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
