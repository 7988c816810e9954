"""The runner and the local store under races, corruption, write errors and dying workers.

Regression tests for issue 9's store items: D7 (a concurrent ``--force`` deleted an input
another run was about to read), integrity checked by size only (``pipeline verify``, and
inputs hash-checked on read), a full disk, and a worker process killed mid-task.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from conftest import PIPELINE, run_cli
from statemerge.pipeline import execute as execute_mod
from statemerge.pipeline.config import build_plan, load_config
from statemerge.pipeline.execute import load_registry
from statemerge.pipeline.runner import run_plan
from statemerge.pipeline.store import ArtifactStore


def _env() -> dict[str, str]:
    env = {**os.environ}
    env.pop("STATEMERGE_STORE", None)
    env.pop("STATEMERGE_FAULT", None)
    return env


def _consistent(root: Path) -> None:
    store = ArtifactStore(root)
    for art in store.iter_artifacts(broken=True):
        assert store.get(art.stage, art.key) is not None and store.verify(art) == [], art.path


def test_force_does_not_delete_an_input_a_reader_is_about_to_read_D7(toy: Path,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """Run A has found src cached and is about to read it; run B forces src meanwhile.

    On the base commit B deleted src at plan time, outside the lock, and A failed with
    'input artifact ... is missing'. Now B replaces src under the key's exclusive lock, which
    waits for A's shared read lock.
    """
    cfg = load_config(toy / "pipeline.toml")
    load_registry(cfg.registry, [str(toy)])
    root = toy / "artifacts"
    kw = {"registry": cfg.registry, "sys_path": [str(toy)], "executor": "serial"}
    plan = build_plan(cfg, "toy")
    run_plan(plan, ArtifactStore(root), plan.nodes["src"], **kw)

    b_publishing, a_read = threading.Event(), threading.Event()
    b_out: dict = {}
    real_load, real_publish = execute_mod.load_output, ArtifactStore.publish

    def run_b() -> None:
        try:
            p = build_plan(cfg, "toy")
            b_out["result"] = run_plan(p, ArtifactStore(root), p.nodes["src"], force=["src"], **kw)
        except BaseException as exc:  # reported by the main thread
            b_out["error"] = exc

    def publish(self, stage, key, *args, **kwargs):  # B: pause just before publishing the new src
        if threading.current_thread().name == "forcer":
            b_publishing.set()
            a_read.wait(5)
        return real_publish(self, stage, key, *args, **kwargs)

    def load_output(store, stage, key, *args, **kwargs):  # A: between lookup and read, B starts
        if stage == "toy_source" and "thread" not in b_out:
            b_out["thread"] = threading.Thread(target=run_b, name="forcer")
            b_out["thread"].start()
            b_publishing.wait(1.0)  # base: B has deleted src and is about to republish it
        try:
            return real_load(store, stage, key, *args, **kwargs)
        finally:
            a_read.set()

    monkeypatch.setattr(ArtifactStore, "publish", publish)
    monkeypatch.setattr(execute_mod, "load_output", load_output)
    res = run_plan(plan, ArtifactStore(root), plan.nodes["scale"][:1], **kw)  # raised StageFailed before
    b_out["thread"].join(30)
    assert "error" not in b_out, b_out.get("error")
    assert res.results[-1].status == "ran"
    assert [r.status for r in b_out["result"].results] == ["ran"] * 3  # B did recompute src
    _consistent(root)


def test_two_forced_runs_compute_each_instance_once(toy: Path) -> None:
    run_cli(toy, "run", "toy", "--set", "scale.sleep_s=0.6", "-q")
    args = [*PIPELINE, "run", "toy", "--set", "scale.sleep_s=0.6", "--force", "scale", "--json", "-j", "1"]
    procs = [subprocess.Popen(args, cwd=toy, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    runs = [json.loads(o[0]) for o in outs]
    for label in (f"scale[seed={s}]" for s in range(3)):
        statuses = sorted(next(i["status"] for i in r["instances"] if i["label"] == label) for r in runs)
        assert statuses == ["ran", "reused"], (label, statuses)
    _consistent(toy / "artifacts")


def test_verify_names_a_changed_artifact_and_reads_refuse_it(toy: Path) -> None:
    out = json.loads(run_cli(toy, "run", "toy", "--json").stdout)
    scale0 = next(i for i in out["instances"] if i["label"] == "scale[seed=0]")
    path = Path(scale0["files"]["counts"])
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one byte overwritten in place: same size
    path.write_bytes(bytes(data))
    p = run_cli(toy, "verify", check=False)
    assert p.returncode == 1 and f"corrupt toy_scale {scale0['key'][:12]} scale[seed=0]: counts: sha256 mismatch" \
        in p.stdout and "7 artifacts verified, 1 corrupt" in p.stdout, p.stdout
    assert run_cli(toy, "verify", "toy:src").returncode == 0
    # a stage reading it names the corrupt artifact, not itself
    p = run_cli(toy, "run", "toy", "--force", "sum", "-q", check=False)
    assert p.returncode == 1 and p.stderr.count("\n") == 1 and f"toy_scale/{scale0['key'][:12]}" in p.stderr \
        and "corrupt" in p.stderr, p.stderr
    p = run_cli(toy, "verify", "--remove", check=False)
    assert p.returncode == 1 and "(removed)" in p.stdout
    again = json.loads(run_cli(toy, "run", "toy", "--json").stdout)
    assert again["ran"] == 1 and run_cli(toy, "verify").returncode == 0


@pytest.mark.parametrize("fault,text", [("enospc:3", "No space left on device"), ("eio:1", "Input/output error")])
def test_write_error_is_one_line_and_store_stays_consistent(toy: Path, fault: str, text: str) -> None:
    p = run_cli(toy, "run", "toy", "-j", "1", "-q", check=False, env={"STATEMERGE_FAULT": fault})
    assert p.returncode == 1 and p.stderr.count("\n") == 1 and text in p.stderr and "nothing was published" \
        in p.stderr and "Traceback" not in p.stderr, p.stderr
    _consistent(toy / "artifacts")
    assert not list((toy / "artifacts" / ".tmp").glob("*")), "a failed write left a temp dir"
    out = json.loads(run_cli(toy, "run", "toy", "--json").stdout)
    assert out["ran"] + out["cached"] == 7
    _consistent(toy / "artifacts")


def _pool_workers(pid: int) -> list[int]:
    """Child processes of ``pid`` that are multiprocessing spawn workers (not the resource tracker)."""
    kids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid and "spawn_main" in cmd:
            kids.append(int(d.name))
    return kids


def test_killed_pool_worker_is_retried_and_the_run_completes(toy: Path) -> None:
    marker = toy / "started"
    env = {**_env(), "TOY_MARKER": str(marker)}
    proc = subprocess.Popen([*PIPELINE, "run", "toy", "--set", "scale.sleep_s=1.5", "-j", "2", "--json"], cwd=toy,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while not marker.exists() and time.time() < deadline:
        time.sleep(0.02)
    workers = _pool_workers(proc.pid)
    assert marker.exists() and workers, "no slow stage running in a pool worker"
    os.kill(workers[0], signal.SIGKILL)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert json.loads(out)["ran"] == 7
    _consistent(toy / "artifacts")


def test_a_broken_pool_leaves_no_worker_alive_and_submit_recovers() -> None:
    """The CPython 3.11 race the crash suite hit (1 of about 70 worker kills): the pool spawns workers on
    demand, and one spawned while the pool broke is missed by its terminate step, so it waits for work
    forever, the pool's manager thread joins it forever, and the runner hangs at exit. Here the missed
    worker is played by a process put into the broken pool's table: restart must kill it."""
    import multiprocessing as mp
    from concurrent.futures.process import BrokenProcessPool

    from statemerge.pipeline.runner import LocalExecutor

    ex = LocalExecutor(2, (), ())
    missed = None
    try:
        broken = ex._pool
        with pytest.raises(BrokenProcessPool):
            broken.submit(os._exit, 1).result(timeout=60)
        broken._executor_manager_thread.join(timeout=30)  # its terminate step is over
        missed = mp.get_context("spawn").Process(target=time.sleep, args=(600,))
        missed.start()
        broken._processes[missed.pid] = missed
        assert ex.submit(abs, -3).result(timeout=60) == 3  # a submit to the broken pool starts a new one
        missed.join(timeout=10)
        assert not missed.is_alive(), "a process of the broken pool survived the restart"
    finally:
        ex.shutdown()
        if missed is not None and missed.is_alive():
            missed.kill()


def test_shutting_down_a_broken_pool_leaves_no_worker_alive() -> None:
    """The same race when the run ends on the broken pool (its retries spent): shutdown must not wait."""
    import multiprocessing as mp
    from concurrent.futures.process import BrokenProcessPool

    from statemerge.pipeline.runner import LocalExecutor

    ex = LocalExecutor(2, (), ())
    broken = ex._pool
    with pytest.raises(BrokenProcessPool):
        broken.submit(os._exit, 1).result(timeout=60)
    broken._executor_manager_thread.join(timeout=30)
    missed = mp.get_context("spawn").Process(target=time.sleep, args=(600,))
    missed.start()
    broken._processes[missed.pid] = missed
    try:
        ex.shutdown()
        missed.join(timeout=10)
        assert not missed.is_alive(), "a process of the broken pool survived the shutdown"
    finally:
        if missed.is_alive():
            missed.kill()


@pytest.mark.skipif(sys.platform != "linux", reason="reads /proc")
def test_store_url_file_scheme(toy: Path) -> None:
    url = f"file://{toy / 'elsewhere'}"
    assert json.loads(run_cli(toy, "--store", url, "run", "toy", "--json").stdout)["ran"] == 7
    assert (toy / "elsewhere" / "toy_sum").is_dir()


def test_importing_the_project_needs_no_dask_or_fsspec() -> None:
    code = ("import sys, statemerge.pipeline.cli, statemerge.pipeline.objectstore, statemerge.registry; "
            "print([m for m in ('dask', 'distributed', 'fsspec', 's3fs') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
