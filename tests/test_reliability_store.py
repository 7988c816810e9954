"""The store/runner reliability suites run and report in the shape RELIABILITY.md is built from.

CI runs a sliver (two injected write errors); ``make reliability`` runs them in full. The crash
and concurrency properties themselves are tested in CI by tests/test_store_runner.py,
tests/test_pipeline_cli.py and tests/test_s3_runs.py on the toy project.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bench.reliability import resource


@pytest.mark.slow
def test_resource_suite_sliver(tmp_path: Path) -> None:
    assert resource.main(["--every", "100", "--no-tmpfs", "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "resource.json").read_text())
    assert set(doc) == {"suite", "machine", "cases", "failures", "peak_rss_mb", "memory_limit_mb", "wall_s", "notes"}
    assert doc["suite"] == "resource" and doc["failures"] == []
    for kind in ("injected enospc", "injected eio"):
        assert doc["cases"][kind] == {"n": 1, "outcomes": {"one-line error, store consistent, rerun identical": 1}}
