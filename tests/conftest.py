"""Shared fixtures: a toy project in a temp dir, and a CLI runner."""
# ruff: noqa: E402 - the thread variables must be set before numpy and numba are imported

from __future__ import annotations

import os

# One numeric thread per test process, as the CLI pins it (statemerge/__main__.py) before numpy and numba
# load. numba's thread pool cannot change size once launched and numba re-reads the environment at every
# compilation, so the value must be fixed from the start: the local executor sets it later (setdefault),
# and a test that restores os.environ would drop that and make the next compilation fail.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from statemerge.pipeline.codeversion import configure_kernel_cache
from statemerge.registry import STAGES

TESTS = Path(__file__).parent
REPO = TESTS.parent
if str(TESTS) not in sys.path:
    sys.path.insert(0, str(TESTS))  # makes `toyproj` importable for in-process tests

PIPELINE = [sys.executable, "-m", "statemerge"]

# numba compiles into the folder of the current code version, as the CLI does (issue 9, D8); this
# must happen before a test module imports numba
configure_kernel_cache(STAGES)

TOY_CONFIG = """
[pipeline]
registry = ["toyproj.registry"]

[experiments.toy]
description = "three seeds, scaled, summed"
axes = { seed = [0, 1, 2] }

[experiments.toy.nodes.src]
stage = "toy_source"
params = { n = 6, seed = "${seed}" }

[experiments.toy.nodes.scale]
stage = "toy_scale"
params = { factor = 3 }

[experiments.toy.nodes.sum]
stage = "toy_sum"
over = []
inputs = { parts = "scale.counts" }
"""


@pytest.fixture
def toy(tmp_path: Path) -> Path:
    """A project dir holding a copy of tests/toyproj and a pipeline.toml."""
    shutil.copytree(TESTS / "toyproj", tmp_path / "toyproj", ignore=shutil.ignore_patterns("__pycache__"))
    (tmp_path / "pipeline.toml").write_text(TOY_CONFIG)
    return tmp_path


def run_cli(cwd: Path, *args: str, check: bool = True, env: dict | None = None,
            timeout: float = 120) -> subprocess.CompletedProcess:
    full_env = {**os.environ, **(env or {})}
    full_env.pop("STATEMERGE_STORE", None)
    full_env.pop("STATEMERGE_CONFIG", None)
    p = subprocess.run([*PIPELINE, *args], cwd=cwd, capture_output=True, text=True, env=full_env, timeout=timeout)
    if check and p.returncode != 0:
        raise AssertionError(f"pipeline {' '.join(args)} exited {p.returncode}\n{p.stdout}\n{p.stderr}")
    return p
