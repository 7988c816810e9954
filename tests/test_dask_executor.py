"""The Dask executor on a LocalCluster of 2 worker processes (one cluster for the module).

Same keys and bytes as the local pool on a smoke experiment; a worker killed mid-task is
replaced, its task rerun, and the run completes with the same bytes; workers publish to an
S3 store (a moto server) with the object-store protocol.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from moto_s3 import new_bucket, s3_server  # noqa: F401  (fixture)

from conftest import PIPELINE, REPO, run_cli

pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def cluster(s3_server: str) -> Iterator[str]:  # noqa: F811 - started after the S3 env is set, for the workers
    import logging

    from distributed import LocalCluster

    from statemerge.pipeline.runner import single_threaded_workers

    single_threaded_workers()
    lc = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=logging.ERROR)
    try:
        yield lc.scheduler_address
    finally:
        lc.close()


def _hashes(root: Path) -> dict[tuple[str, str, str], str]:
    out = {}
    for m in root.glob("*/*/manifest.json"):
        d = json.loads(m.read_text())
        for name, f in d["files"].items():
            out[(d["stage"], d["key"], name)] = f["sha256"]
    return out


def test_batch_size_choice() -> None:
    from statemerge.pipeline.dask_executor import FIRST_BATCH, MAX_BATCH, TARGET_BATCH_S, batch_size

    assert batch_size(1, 2, None) == 1
    assert batch_size(1000, 2, None) == FIRST_BATCH  # unmeasured stage
    assert batch_size(1000, 2, 0.0005) == min(MAX_BATCH, int(TARGET_BATCH_S / 0.0005))  # tiny: batched
    assert batch_size(1000, 2, TARGET_BATCH_S / 10) == 10
    assert batch_size(16, 2, 0.0001) == 2  # still 4 tasks per worker
    assert batch_size(1000, 2, 0.3) == 1  # stages of 0.1 s and more go one per task


def test_same_keys_and_bytes_as_the_local_pool(cluster: str, tmp_path: Path) -> None:
    args = ["run", "smoke_bw_sga", "--set", "axes.trial=[0]", "-q"]
    run_cli(REPO, "--store", str(tmp_path / "dask"), *args, "--scheduler", cluster, timeout=600)
    run_cli(REPO, "--store", str(tmp_path / "pool"), *args, "--executor", "local", "-j", "2", timeout=600)
    a, b = _hashes(tmp_path / "dask"), _hashes(tmp_path / "pool")
    assert a and set(a) == set(b), "Dask and the local pool produced different artifact keys"
    assert not [k for k in a if a[k] != b[k]], "Dask and the local pool produced different bytes"
    rerun = json.loads(run_cli(REPO, "--store", str(tmp_path / "dask"), "run", "smoke_bw_sga", "--set",
                               "axes.trial=[0]", "--json", "--scheduler", cluster).stdout)
    assert rerun["ran"] == 0 and rerun["cached"] == len(rerun["instances"])


def test_workers_publish_to_s3(cluster: str, s3_server: str, toy: Path) -> None:  # noqa: F811
    url = f"s3://{new_bucket(s3_server)}/st"
    out = json.loads(run_cli(toy, "--store", url, "run", "toy", "--json", "--scheduler", cluster).stdout)
    assert out["ran"] == 7
    local = json.loads(run_cli(toy, "run", "toy", "--json").stdout)
    assert {i["key"] for i in out["instances"]} == {i["key"] for i in local["instances"]}
    assert run_cli(toy, "--store", url, "verify").stdout.startswith("7 artifacts verified, 0 corrupt")
    again = json.loads(run_cli(toy, "--store", url, "run", "toy", "--json", "--scheduler", cluster).stdout)
    assert again["ran"] == 0


def test_a_worker_killed_mid_task_is_retried(cluster: str, toy: Path) -> None:
    """Last in the module: it kills one of the cluster's workers (its nanny starts a new one)."""
    from distributed import Client

    env = {**os.environ}
    env.pop("STATEMERGE_STORE", None)
    args = ["run", "toy", "--set", "scale.sleep_s=2.0", "--json"]
    proc = subprocess.Popen([*PIPELINE, *args, "--scheduler", cluster], cwd=toy, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    with Client(cluster, timeout="10s") as client:
        deadline = time.time() + 60
        busy: list[str] = []
        while time.time() < deadline and not busy:
            time.sleep(0.05)
            busy = [w for w, keys in client.processing().items() if any("toy_scale" in str(k) for k in keys)]
        assert busy, "no worker ever ran the slow stage"
        time.sleep(0.3)  # well inside its 2 s sleep
        pids = client.run(os.getpid)
        os.kill(pids[busy[0]], signal.SIGKILL)
    out, err = proc.communicate(timeout=180)
    assert proc.returncode == 0, err
    assert json.loads(out)["ran"] == 7
    dask_hashes = _hashes(toy / "artifacts")
    run_cli(toy, "--store", str(toy / "ref"), "run", *args[1:-1], "-q", "--executor", "serial")
    assert dask_hashes == _hashes(toy / "ref")
