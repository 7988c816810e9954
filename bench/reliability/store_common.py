"""Shared machinery of the store/runner reliability suites (crash, concurrency, resource).

Each suite runs the real CLI (``python -m statemerge``) on the bundled ``smoke_bw_sga`` experiment
narrowed to one trial (12 instances: simulator, ingest, Baum-Welch, SGA, planners), compares
stores by the sha256 of every artifact file, and writes its figures in the shape RELIABILITY.md
is generated from::

    {"suite", "machine", "cases": {kind: {"n", "outcomes": {outcome: count}}}, "failures": [...],
     "peak_rss_mb", "memory_limit_mb", "wall_s", "notes": [...]}
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
OUT = Path(__file__).resolve().parent / "out"
PIPELINE = [sys.executable, "-m", "statemerge"]
EXPERIMENT = "smoke_bw_sga"
BASE_ARGS = ["run", EXPERIMENT, "--set", "axes.trial=[0]", "-q"]


def env(**extra: str) -> dict[str, str]:
    e = {**os.environ, **extra}
    for k in ("STATEMERGE_STORE", "STATEMERGE_CONFIG", *(() if "STATEMERGE_FAULT" in extra else ("STATEMERGE_FAULT",))):
        e.pop(k, None)
    return e


def cli(store: Path | str, *args: str, timeout: float = 600, **extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([*PIPELINE, "--store", str(store), *args], cwd=REPO, env=env(**extra),
                          capture_output=True, text=True, timeout=timeout)


def popen(store: Path | str, *args: str, **extra: str) -> subprocess.Popen:
    return subprocess.Popen([*PIPELINE, "--store", str(store), *args], cwd=REPO, env=env(**extra),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def hashes(root: Path | str) -> dict[tuple[str, str, str], str]:
    """(stage, key, output) -> sha256 of every published artifact (from the manifests); a path or URL."""
    from statemerge.pipeline.store import open_store

    out = {}
    for art in open_store(root).iter_artifacts():
        for name, f in art.manifest["files"].items():
            out[(art.stage, art.key, name)] = f["sha256"]
    return out


def corrupt_served(root: Path | str) -> list[str]:
    """Artifacts the store would serve (complete manifest, sizes right) whose bytes do not hash right."""
    from statemerge.pipeline.store import open_store

    store = open_store(root)
    return [f"{a.stage}/{a.key[:12]}: {p}" for a in store.iter_artifacts() for p in store.verify(a)]


def pool_workers(pid: int) -> list[int]:
    """Live multiprocessing spawn workers whose parent is ``pid`` (not the resource tracker)."""
    kids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[1]) == pid and fields[0] != "Z" and "spawn_main" in cmd:
            kids.append(int(d.name))
    return kids


def wait_gone(pids: list[int], timeout: float = 60) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline and any(Path(f"/proc/{p}").exists() and
                                         (Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z")
                                         for p in pids if Path(f"/proc/{p}").exists()):
        time.sleep(0.05)


def machine() -> str:
    from bench.harness import machine_info

    mi = machine_info()
    return f"{mi.get('CPU')}, {mi.get('logical cores (os.cpu_count)')} cores, {mi.get('memory', '?')}, " \
           f"{mi.get('OS')}, python {mi.get('python')}"


def peak_rss_mb() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return round(max(own, kids) / 1024.0, 1)


class Report:
    """Collects outcomes per case kind and writes the suite's JSON."""

    def __init__(self, suite: str) -> None:
        self.suite = suite
        self.t0 = time.perf_counter()
        self.cases: dict[str, Counter[str]] = {}
        self.failures: list[dict[str, Any]] = []
        self.notes: list[str] = []

    def add(self, kind: str, outcome: str, failure: dict[str, Any] | None = None) -> None:
        self.cases.setdefault(kind, Counter())[outcome] += 1
        if failure is not None:
            self.failures.append({"kind": kind, "outcome": outcome, **failure})

    def write(self, out_dir: Path = OUT) -> Path:
        out_dir.mkdir(parents=True, exist_ok=True)
        doc = {"suite": self.suite, "machine": machine(),
               "cases": {k: {"n": sum(c.values()), "outcomes": dict(sorted(c.items()))} for k, c in self.cases.items()},
               "failures": self.failures[:50], "peak_rss_mb": peak_rss_mb(), "memory_limit_mb": None,
               "wall_s": round(time.perf_counter() - self.t0, 1), "notes": self.notes}
        path = out_dir / f"{self.suite}.json"
        path.write_text(json.dumps(doc, indent=1) + "\n")
        return path


class MotoS3:
    """A real S3 API on 127.0.0.1 (moto's server) for the S3 cases; sets the AWS variables."""

    def __enter__(self) -> MotoS3:
        import logging
        import uuid

        from moto.server import ThreadedMotoServer

        logging.getLogger("werkzeug").setLevel(logging.ERROR)
        self.server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
        self.server.start()
        host, port = self.server.get_host_and_port()
        self.endpoint = f"http://{host}:{port}"
        os.environ.update(AWS_ACCESS_KEY_ID="testing", AWS_SECRET_ACCESS_KEY="testing",
                          AWS_DEFAULT_REGION="us-east-1", AWS_ENDPOINT_URL=self.endpoint)
        self._uuid = uuid
        return self

    def bucket(self) -> str:
        import s3fs

        name = f"rel-{self._uuid.uuid4().hex[:12]}"
        s3fs.S3FileSystem(endpoint_url=self.endpoint, skip_instance_cache=True).mkdir(name)
        return f"s3://{name}/store"

    def __exit__(self, *exc: object) -> None:
        self.server.stop()
