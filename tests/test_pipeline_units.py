"""Unit tests of the framework pieces: params, schemas, store, code versions, plan expansion, layers."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import polars as pl
import pyarrow as pa
import pytest

from statemerge.pipeline import ConfigError, Param, ParamError, SchemaError, TableSchema
from statemerge.pipeline.codeversion import module_closure
from statemerge.pipeline.config import load_config, parse_override
from statemerge.pipeline.params import validate_params
from statemerge.pipeline.plan import build_plan
from statemerge.pipeline.schema import validate_table
from statemerge.pipeline.store import ArtifactStore

REPO = Path(__file__).resolve().parent.parent


def test_param_errors_name_stage_param_constraint_value() -> None:
    ps = [Param("k", int, default=3, ge=1), Param("mode", str, default="a", choices=("a", "b")),
          Param("rate", float, default=0.5, gt=0.0, le=1.0)]
    assert validate_params("s", ps, {}) == {"k": 3, "mode": "a", "rate": 0.5}
    assert validate_params("s", ps, {"rate": 1})["rate"] == 1.0  # ints widen to float
    with pytest.raises(ParamError, match=r"stage 's': parameter 'k' must be int >= 1, got 0"):
        validate_params("s", ps, {"k": 0})
    with pytest.raises(ParamError, match=r"parameter 'k' must be int >= 1, got True"):
        validate_params("s", ps, {"k": True})  # bools are not ints
    with pytest.raises(ParamError, match=r"parameter 'mode' must be one of \['a', 'b'\], got 'c'"):
        validate_params("s", ps, {"mode": "c"})
    with pytest.raises(ParamError, match=r"parameter 'rate' must be float > 0.0 <= 1.0, got 1.5"):
        validate_params("s", ps, {"rate": 1.5})
    with pytest.raises(ParamError, match=r"unknown parameter 'kk' \(allowed: k, mode, rate\)"):
        validate_params("s", ps, {"kk": 1})


def test_param_check_hook() -> None:
    def needs_topic(v: dict) -> dict:
        if "topic" not in v:
            raise ValueError("field 'topic' is required")
        return v

    p = [Param("mapping", dict, default={"topic": "/a"}, check=needs_topic)]
    with pytest.raises(ParamError, match=r"parameter 'mapping': field 'topic' is required"):
        validate_params("ingest", p, {"mapping": {}})


def _ov(text: str) -> tuple:
    o = parse_override(text)
    return (o.target, *o.path, o.value)


def test_override_parsing() -> None:
    assert _ov("smtc.k=5") == ("smtc", "k", 5)
    assert _ov("smtc.variant=cb") == ("smtc", "variant", "cb")
    assert _ov("axes.trial=[0, 1]") == ("axes", "trial", [0, 1])
    assert _ov('a.b="x y"') == ("a", "b", "x y")
    assert _ov("ingest.mapping.obs.compass=4") == ("ingest", "mapping", "obs", "compass", 4)
    assert _ov('ingest.mapping."a.b"=1') == ("ingest", "mapping", "a.b", 1)
    assert _ov("@sources.wallfollow.obs.compass=4") == ("@", "sources", "wallfollow", "obs", "compass", 4)
    with pytest.raises(ConfigError, match="NODE.PARAM=VALUE"):
        parse_override("nodot=1")
    with pytest.raises(ConfigError, match=r"^--set smtc.k=\[1,: VALUE is not valid TOML"):
        parse_override("smtc.k=[1,")
    with pytest.raises(ConfigError, match="whole axis"):
        parse_override("axes.world.k=3")
    with pytest.raises(ConfigError, match=r"^--set a.b=.*nested too deeply"):
        parse_override("a.b=" + "[" * 3000 + "]" * 3000)


def test_validate_table_casts_and_rejects() -> None:
    s = TableSchema("t", (pa.field("a", pa.int32(), False), pa.field("lab", pa.dictionary(pa.int32(), pa.string()))),
                    extra=pa.float64())
    t = validate_table(pl.DataFrame({"lab": ["x", "y"], "a": [1, 2], "z": [0.5, 1.0]}), s, "w")
    assert t.column_names == ["a", "lab", "z"] and t.schema.field("lab").type == pa.dictionary(pa.int32(), pa.string())
    with pytest.raises(SchemaError, match="requires column 'a'"):
        validate_table(pl.DataFrame({"lab": ["x"]}), s, "w")
    with pytest.raises(SchemaError, match="must not be null"):
        validate_table(pa.table({"a": pa.array([None], pa.int32()), "lab": ["x"]}), s, "w")
    strict = TableSchema("u", (pa.field("a", pa.int64()),))
    with pytest.raises(SchemaError, match="allows no extra columns"):
        validate_table(pl.DataFrame({"a": [1], "b": [2]}), strict, "w")
    with pytest.raises(SchemaError, match="must be int64"):
        validate_table(pl.DataFrame({"a": ["nope"]}), strict, "w")


def test_store_publish_is_atomic_and_checked(tmp_path: Path) -> None:
    store = ArtifactStore(tmp_path)
    art = store.publish("st", "k" * 64, {"out": ("out.bin", b"hello", {})}, {"params": {}})
    assert store.get("st", "k" * 64) is not None and store.verify(art) == []
    (art.path / "out.bin").write_bytes(b"hell")  # truncated: size check fails -> not served
    assert store.get("st", "k" * 64) is None
    (art.path / "out.bin").write_bytes(b"jello")  # same size, other bytes: verify catches it
    assert store.verify(store.get("st", "k" * 64)) == ["out: sha256 mismatch"]
    # a dead writer's temp dir is never an artifact and is cleaned
    (tmp_path / ".tmp" / "abc.999999.deadbeef").mkdir(parents=True)
    assert store.clean_tmp() == 1


def test_code_version_follows_project_imports() -> None:
    closure = module_closure("statemerge.pipeline.testing")
    assert "statemerge.pipeline.testing" in closure
    assert all(not m.startswith("statemerge.pipeline.") or m == "statemerge.pipeline.testing" for m in closure)


def test_plan_gathers_and_maps(toy: Path) -> None:
    sys.path.insert(0, str(toy))
    try:
        cfg = load_config(toy / "pipeline.toml")
        from statemerge.pipeline.execute import load_registry

        load_registry(cfg.registry, [str(toy)])
        plan = build_plan(cfg, "toy")
        assert [len(plan.nodes[n]) for n in ("src", "scale", "sum")] == [3, 3, 1]
        (summ,) = plan.nodes["sum"]
        assert [i.coords for i, _ in summ.inputs["parts"].refs] == [{"seed": 0}, {"seed": 1}, {"seed": 2}]
        scale1 = plan.nodes["scale"][1]
        assert scale1.inputs["counts"].refs[0][0] is plan.nodes["src"][1]
        with pytest.raises(ConfigError, match="no node 'nosuch'"):
            build_plan(cfg, "toy", ["nosuch.x=1"])
    finally:
        sys.path.remove(str(toy))


def _lint_imports(root: Path) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("lint-imports")
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.run([str(exe), "--no-cache"], cwd=root, capture_output=True, text=True, env=env)


def test_layer_contract_passes_and_can_fail(tmp_path: Path) -> None:
    """import-linter (the `make lint` layer check) passes here and fails on a copy with a violation."""
    p = _lint_imports(REPO)
    assert p.returncode == 0, p.stdout + p.stderr
    shutil.copytree(REPO / "statemerge", tmp_path / "statemerge", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO / "pyproject.toml", tmp_path / "pyproject.toml")
    bad = tmp_path / "statemerge" / "pipeline" / "bad.py"
    bad.write_text("def f():\n    from statemerge.stages import smtc\n")
    p = _lint_imports(tmp_path)
    assert p.returncode == 1 and "statemerge.pipeline.bad -> statemerge.stages" in p.stdout, p.stdout
    bad.unlink()
    stage = tmp_path / "statemerge" / "stages" / "bfmm.py"
    stage.write_text(stage.read_text() + "\nfrom statemerge.stages.smtc import smtc_stage  # noqa\n")
    p = _lint_imports(tmp_path)
    assert p.returncode == 1 and "statemerge.stages.bfmm -> statemerge.stages.smtc" in p.stdout, p.stdout
