"""Crash safety: kill -9 the runner, and separately a worker, at random moments.

Each trial starts ``pipeline run smoke_bw_sga`` (one trial) on a fresh store, sends SIGKILL at
a moment drawn uniformly over an uninterrupted run's wall time, then checks that (1) nothing the
store would serve is corrupt, (2) a rerun exits 0, and (3) the store then holds exactly the keys
and bytes of an uninterrupted run. Kinds:

- ``runner``: the ``pipeline`` process (``-j 2``; its orphaned pool workers then exit);
- ``worker``: one of the runner's two pool processes; the runner replaces the pool and
  resubmits the lost tasks, so the run should complete by itself;
- ``runner on S3``: the runner (``-j 1``) on an S3 store (moto's server on 127.0.0.1), so kills
  land between a writer's file uploads and its conditional manifest put;
- ``dask worker``: a worker of a running LocalCluster(2) (``--scheduler``); its nanny starts a
  new one and Dask reruns the task.

    python -m bench.reliability.crash            # 50 of each local kind, 20 of each S3/Dask kind
    python -m bench.reliability.crash --n 5      # fewer
"""

from __future__ import annotations

import argparse
import os
import random
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

from bench.reliability.store_common import (
    BASE_ARGS,
    OUT,
    MotoS3,
    Report,
    cli,
    corrupt_served,
    hashes,
    pool_workers,
    popen,
    wait_gone,
)

#: a killed worker's run that has not ended this long after the kill counts as a hang (an uninterrupted run
#: takes seconds)
HANG_S = 300.0


def _reference(work: Path) -> tuple[dict, float]:
    ref = work / "ref"
    t0 = time.perf_counter()
    p = cli(ref, *BASE_ARGS, "-j", "2")
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"the uninterrupted run failed: {p.stderr[-2000:]}")
    return hashes(ref), wall


def _check(rep: Report, kind: str, store: Path | str, ref: dict, first_rc: int | None, note: str,
           rerun_args: tuple[str, ...] = ("-j", "2")) -> None:
    bad = corrupt_served(store)
    if bad:
        rep.add(kind, "corrupt artifact served", {"store": str(store), "detail": bad[:5], "note": note})
        return
    if "worker" in kind and first_rc == 0 and hashes(store) == ref:
        rep.add(kind, "run completed by itself (task rerun), identical bytes")
        return
    p = cli(store, *BASE_ARGS, *rerun_args)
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


def _finish(rep: Report, kind: str, p: subprocess.Popen, timeout_s: float, note: str) -> bool:
    """Wait for the interrupted run to end by itself; a run still alive after ``timeout_s`` is a hang,
    recorded as a failure (then killed with its workers), not a crash of the suite."""
    try:
        p.communicate(timeout=timeout_s)
        return True
    except subprocess.TimeoutExpired:
        kids = pool_workers(p.pid)
        p.kill()
        for k in kids:
            try:
                os.kill(k, signal.SIGKILL)
            except ProcessLookupError:
                pass
        p.communicate()
        rep.add(kind, "hang: the run did not end", {"timeout_s": timeout_s, "note": note})
        return False


def kill_runner(rep: Report, work: Path, i: int, delay: float, ref: dict) -> bool:
    store = work / f"r{i}"
    p = popen(store, *BASE_ARGS, "-j", "2")
    time.sleep(delay)
    if p.poll() is not None:
        rep.add("no kill (the moment drawn fell after the run)", "runner")
        return False
    kids = pool_workers(p.pid)
    os.kill(p.pid, signal.SIGKILL)
    p.communicate()
    wait_gone(kids)  # orphaned workers finish or drop their task, then exit
    _check(rep, "runner", store, ref, None, f"killed at {delay:.2f}s")
    return True


def kill_runner_s3(rep: Report, s3: MotoS3, delay: float, ref: dict) -> bool:
    url = s3.bucket()
    p = popen(url, *BASE_ARGS, "-j", "1")
    time.sleep(delay)
    if p.poll() is not None:
        rep.add("no kill (the moment drawn fell after the run)", "runner on S3")
        return False
    os.kill(p.pid, signal.SIGKILL)
    p.communicate()
    _check(rep, "runner on S3", url, ref, None, f"killed at {delay:.2f}s", ("-j", "1"))
    return True


def kill_dask_worker(rep: Report, work: Path, i: int, delay: float, ref: dict, addr: str,
                     rng: random.Random) -> bool:
    from distributed import Client

    store = work / f"d{i}"
    p = popen(store, *BASE_ARGS, "--scheduler", addr)
    time.sleep(delay)
    with Client(addr, timeout="20s") as client:
        busy = [w for w, keys in client.processing().items() if keys]
        if p.poll() is not None or not busy:
            p.communicate()
            rep.add("no kill (the moment drawn fell after the run)", "dask worker")
            return False
        pids = client.run(os.getpid)
        victim = pids.get(rng.choice(busy))
        if victim:
            os.kill(victim, signal.SIGKILL)
    if not _finish(rep, "dask worker", p, HANG_S, f"killed at {delay:.2f}s"):
        return True
    _check(rep, "dask worker", store, ref, p.returncode, f"killed at {delay:.2f}s; first run exit {p.returncode}",
           ("--scheduler", addr))
    with Client(addr, timeout="20s") as client:  # the nanny's replacement worker is up again
        client.wait_for_workers(2, timeout=120)  # raises when it is not: remote() records that and stops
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
        rep.add("no kill (the moment drawn fell after the run)", "worker")
        return False
    try:
        os.kill(victim, signal.SIGKILL)
    except ProcessLookupError:
        pass
    if _finish(rep, "worker", p, HANG_S, f"worker killed at {delay:.2f}s"):
        _check(rep, "worker", store, ref, p.returncode,
               f"worker killed at {delay:.2f}s; first run exit {p.returncode}")
    return True


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.reliability.crash", description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=50, help="kills of each local kind (default 50)")
    ap.add_argument("--n-remote", type=int, default=20, help="kills of each S3 / Dask kind (default 20)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--budget-s", type=float, default=None,
                    help="stop starting trials after this many seconds (a busy machine); n says how many ran")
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
            while done < args.n and attempts < 4 * args.n and not _over(rep, args.budget_s, kind):
                attempts += 1
                delay = rng.uniform(0.2, wall)
                if kind == "runner":
                    done += kill_runner(rep, work, attempts, delay, ref)
                else:
                    done += kill_worker(rep, work, attempts, delay, ref, rng)
                shutil.rmtree(work / f"{kind[0]}{attempts}", ignore_errors=True)
        rep.notes.append("a worker kill: SIGKILL to one of the runner's pool processes; the runner replaces the "
                         "broken pool and resubmits the lost tasks (up to 2 times)")
        if args.n_remote and not _over(rep, args.budget_s, "remote"):
            try:
                remote(rep, work, args.n_remote, ref, wall, rng, args.budget_s)
            except Exception as exc:  # the cluster or the S3 server itself gave out: keep what was measured
                rep.notes.append(f"the S3 / Dask kinds stopped early: {type(exc).__name__}: {str(exc)[:200]}")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    path = rep.write(args.out)
    print(f"wrote {path}")
    return 1 if rep.failures else 0


def _over(rep: Report, budget_s: float | None, what: str) -> bool:
    if budget_s is None or time.perf_counter() - rep.t0 < budget_s:
        return False
    note = f"time budget of {budget_s:.0f}s reached: stopped before finishing ({what})"
    if note not in rep.notes:
        rep.notes.append(note)
    return True


def remote(rep: Report, work: Path, n: int, ref: dict, wall: float, rng: random.Random,
           budget_s: float | None = None) -> None:
    import logging

    try:
        from distributed import Client, LocalCluster
    except ImportError:
        rep.notes.append("S3 and Dask kinds skipped: install the test extra (dask, moto, s3fs)")
        return
    from statemerge.pipeline.runner import single_threaded_workers

    with MotoS3() as s3:
        t0 = time.perf_counter()
        assert cli(s3.bucket(), *BASE_ARGS, "-j", "1").returncode == 0
        s3_wall = time.perf_counter() - t0
        done = attempts = 0
        while done < n and attempts < 4 * n and not _over(rep, budget_s, "runner on S3"):
            attempts += 1
            done += kill_runner_s3(rep, s3, rng.uniform(0.2, s3_wall), ref)
        rep.notes.append(f"runner on S3: uninterrupted wall {s3_wall:.1f}s (-j 1, moto server on 127.0.0.1)")
    single_threaded_workers()
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.ERROR)
    try:
        addr = cluster.scheduler_address
        t0 = time.perf_counter()
        assert cli(work / "dask-warm", *BASE_ARGS, "--scheduler", addr).returncode == 0
        d_wall = time.perf_counter() - t0
        done = attempts = 0
        while done < n and attempts < 4 * n and not _over(rep, budget_s, "dask worker"):
            attempts += 1
            done += kill_dask_worker(rep, work, attempts, rng.uniform(0.5, d_wall), ref, addr, rng)
            shutil.rmtree(work / f"d{attempts}", ignore_errors=True)
        with Client(addr) as c:
            rep.notes.append(f"dask worker: LocalCluster(2), uninterrupted wall {d_wall:.1f}s; "
                             f"{len(c.scheduler_info()['workers'])} workers alive at the end")
    finally:
        cluster.close()


if __name__ == "__main__":
    raise SystemExit(main())
