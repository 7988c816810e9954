"""Same parameters, byte-identical artifacts: whichever executor, whichever store.

Runs the bundled smoke experiments (real sources, ingest, learners, planners) once in-process
(serial, the numeric libraries' default threads) and once in a pool of two worker processes,
each into its own fresh store, and compares every file's sha256.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from conftest import REPO, run_cli


def _hashes(store: Path) -> dict[tuple[str, str, str], str]:
    out = {}
    for m in store.glob("*/*/manifest.json"):
        d = json.loads(m.read_text())
        for name, f in d["files"].items():
            out[(d["stage"], d["key"], name)] = f["sha256"]
    return out


@pytest.mark.parametrize("experiment", ["smoke_smtc_bfmm", "smoke_bw_sga"])
def test_serial_and_pool_give_identical_bytes(experiment: str, tmp_path: Path) -> None:
    args = ["run", experiment, "--set", "axes.trial=[0]", "-q"]
    run_cli(REPO, "--store", str(tmp_path / "serial"), *args, "--executor", "serial", timeout=600)
    run_cli(REPO, "--store", str(tmp_path / "pool"), *args, "--executor", "local", "-j", "2", timeout=600)
    a, b = _hashes(tmp_path / "serial"), _hashes(tmp_path / "pool")
    assert a and set(a) == set(b), "the two runs produced different artifact keys"
    differ = sorted(k for k in a if a[k] != b[k])
    assert not differ, f"{len(differ)} files differ, e.g. {differ[:3]}"
