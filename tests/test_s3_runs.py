"""`pipeline run` on an S3 store (a real moto server on 127.0.0.1): a run, a rerun that executes
nothing, two concurrent runs on the same bucket, and a writer killed mid-publish."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

from moto_s3 import s3_server, s3_url  # noqa: F401  (fixtures)

from conftest import PIPELINE, run_cli
from statemerge.pipeline.store import open_store


def _env(**extra: str) -> dict[str, str]:
    env = {**os.environ, **extra}
    env.pop("STATEMERGE_STORE", None)
    return env


def _consistent(url: str) -> int:
    store = open_store(url)
    arts = list(store.iter_artifacts(broken=True))
    for art in arts:
        assert store.get(art.stage, art.key) is not None and store.verify(art) == [], art.path
    return len(arts)


def test_run_rerun_and_show_on_s3(toy: Path, s3_url: str) -> None:  # noqa: F811
    first = json.loads(run_cli(toy, "--store", s3_url, "run", "toy", "--json", "-j", "1").stdout)
    assert first["ran"] == 7
    local = json.loads(run_cli(toy, "run", "toy", "--json", "-j", "1").stdout)
    assert [i["key"] for i in first["instances"]] == [i["key"] for i in local["instances"]]
    again = json.loads(run_cli(toy, "--store", s3_url, "run", "toy", "--json").stdout)
    assert again["ran"] == 0 and again["cached"] == 7
    shown = json.loads(run_cli(toy, "--store", s3_url, "show", "toy:sum", "--json").stdout)
    assert shown["tables"]["total"]["rows"] == 1 and shown["path"].startswith(s3_url)
    assert _consistent(s3_url) == 7


def test_two_concurrent_runs_on_one_bucket(toy: Path, s3_url: str) -> None:  # noqa: F811
    args = [*PIPELINE, "--store", s3_url, "run", "toy", "--set", "scale.sleep_s=0.5", "--json", "-j", "2"]
    procs = [subprocess.Popen(args, cwd=toy, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    ja, jb = (json.loads(o[0]) for o in outs)
    for a in ja["instances"]:
        b = next(i for i in jb["instances"] if i["label"] == a["label"])
        assert sorted([a["status"], b["status"]]).count("ran") == 1, (a["label"], a["status"], b["status"])
    assert _consistent(s3_url) == 7


def test_writer_killed_mid_publish_leaves_nothing_served(toy: Path, s3_url: str) -> None:  # noqa: F811
    # the 3rd write is the first artifact's manifest (toy_source writes counts, truth, manifest):
    # the fault hook stalls it there, with both data files uploaded, and we kill -9
    proc = subprocess.Popen([*PIPELINE, "--store", s3_url, "run", "toy", "-j", "1", "-q"], cwd=toy,
                            env=_env(STATEMERGE_FAULT="stall:3"), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    store = open_store(s3_url)
    deadline = time.time() + 60
    uploaded: list[str] = []
    while time.time() < deadline and len(uploaded) < 2:
        time.sleep(0.05)
        try:
            uploaded = [p for p in store.fs.find(store.prefix) if "/w-" in p]  # type: ignore[attr-defined]
        except FileNotFoundError:
            pass
    assert len(uploaded) == 2, "the writer never uploaded its files"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert _consistent(s3_url) == 0  # files without a manifest are not an artifact
    # gc cannot tell a fresh upload from a live writer's: it leaves uploads younger than an hour alone
    run_cli(toy, "--store", s3_url, "gc")
    assert sorted(p for p in store.fs.find(store.prefix) if "/w-" in p) == sorted(uploaded)  # type: ignore
    out = json.loads(run_cli(toy, "--store", s3_url, "run", "toy", "--json").stdout)
    assert out["ran"] == 7 and _consistent(s3_url) == 7
    assert store.clean_tmp() == 1  # the killed writer's unreferenced w- prefix
    assert not [p for p in store.fs.find(store.prefix) if any(p.endswith(u) for u in uploaded)]  # type: ignore


def test_file_inputs_give_the_same_bytes_as_a_local_store(s3_url: str, tmp_path: Path) -> None:  # noqa: F811
    """ingest records its log's file name: the downloaded copy must keep it (it was <sha256>.mcap)."""
    from conftest import REPO

    args = ["run", "smoke_bw_sga:ingest", "--set", "axes.trial=[0]", "-q", "-j", "1"]
    run_cli(REPO, "--store", s3_url, *args, env={"STATEMERGE_CACHE": str(tmp_path / "cache")})
    run_cli(REPO, "--store", str(tmp_path / "local"), *args)

    def hashes(url: str) -> dict:
        return {(a.stage, a.key, o): f["sha256"] for a in open_store(url).iter_artifacts()
                for o, f in a.manifest["files"].items()}

    a, b = hashes(s3_url), hashes(str(tmp_path / "local"))
    assert a and a == b
