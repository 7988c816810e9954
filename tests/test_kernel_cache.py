"""Issue 9, D8: numba's on-disk cache must never serve machine code compiled from other sources.

numba keys a cached kernel by the timestamp and size of its own file only, so a kernel that calls
an ``@njit`` helper from another module was served stale after the helper was edited. The
framework now gives the cache one folder per code version (pipeline/codeversion.py).
"""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq

from conftest import run_cli

HELPER = '''from numba import njit


@njit(cache=True)
def _find(x):
    return x + {inc}
'''

USER = '''from numba import njit

from toyproj.kern_helper import _find


@njit(cache=True)
def bump(x):
    return _find(x) * 10
'''

STAGE = '''import polars as pl
import pyarrow as pa

from statemerge.pipeline import Param, Table, TableSchema, stage
from toyproj.kern_user import bump

OUT = TableSchema("kern_out", (pa.field("v", pa.int64(), False),))


@stage(name="kern", kind="source", params=[Param("n", int, default=1)], outputs={"out": Table(OUT)})
def kern(*, n: int) -> dict:
    """A numba kernel calling a helper of another module."""
    return {"out": pl.DataFrame({"v": [int(bump(n))]})}
'''

CONFIG = '''[pipeline]
registry = ["toyproj.kern_registry"]

[experiments.k.nodes.a]
stage = "kern"
params = { n = 1 }
'''


def _value(proj: Path, env: dict[str, str]) -> tuple[int, str]:
    out = json.loads(run_cli(proj, "run", "k", "--json", env=env).stdout)
    (inst,) = out["instances"]
    return pq.read_table(inst["files"]["out"]).column("v")[0].as_py(), inst["status"]


def test_edited_helper_kernel_is_recompiled(toy: Path, tmp_path: Path) -> None:
    pkg = toy / "toyproj"
    (pkg / "kern_helper.py").write_text(HELPER.format(inc=1))
    (pkg / "kern_user.py").write_text(USER)
    (pkg / "kern_stage.py").write_text(STAGE)
    (pkg / "kern_registry.py").write_text('STAGES = ["toyproj.kern_stage"]\n')
    (toy / "pipeline.toml").write_text(CONFIG)
    env = {"STATEMERGE_KERNEL_CACHE": str(tmp_path / "kernels")}
    assert _value(toy, env) == (20, "ran")
    # the cache is warm now; the helper changes (size too) but the file of the kernel that calls it does not
    (pkg / "kern_helper.py").write_text(HELPER.format(inc=22))
    assert _value(toy, env) == (230, "ran"), "a stale compiled kernel was served after its helper was edited"
    folders = sorted(p.name for p in (tmp_path / "kernels").iterdir())
    assert len(folders) == 2, folders  # one folder per code version of the numba modules
    assert not list(pkg.glob("__pycache__/*.nbi")), "numba cached into __pycache__, beside the sources"
