"""The framework's must-shows, exercised through the real CLI on a toy project."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from conftest import PIPELINE, run_cli


def _run_json(cwd: Path, *args: str) -> dict:
    return json.loads(run_cli(cwd, "run", *args, "--json").stdout)


def test_second_run_executes_nothing(toy: Path) -> None:
    first = _run_json(toy, "toy")
    assert first["ran"] == 7 and first["cached"] == 0
    second = _run_json(toy, "toy")
    assert second["ran"] == 0 and second["cached"] == 7


def test_set_reruns_exactly_downstream(toy: Path) -> None:
    _run_json(toy, "toy")
    out = _run_json(toy, "toy", "--set", "scale.factor=5")
    ran = sorted(i["node"] for i in out["instances"] if i["status"] == "ran")
    assert ran == ["scale", "scale", "scale", "sum"]
    # the source is untouched; changing an axis reruns only the affected coordinate's chain
    out = _run_json(toy, "toy", "--set", "scale.factor=5", "--set", "axes.seed=[0, 1, 2, 3]")
    ran = sorted(i["label"] for i in out["instances"] if i["status"] == "ran")
    assert ran == ["scale[seed=3]", "src[seed=3]", "sum"]


def test_target_runs_only_upstream(toy: Path) -> None:
    out = _run_json(toy, "toy:scale[seed=1]")
    assert sorted(i["label"] for i in out["instances"]) == ["scale[seed=1]", "src[seed=1]"]


def test_bad_param_is_one_line_exit_2(toy: Path) -> None:
    p = run_cli(toy, "run", "toy", "--set", "scale.factor=-1", check=False)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr
    assert "stage 'toy_scale'" in lines[0] and "'factor'" in lines[0] and ">= 0" in lines[0] and "-1" in lines[0]
    p = run_cli(toy, "run", "toy", "--set", "scale.nope=1", check=False)
    assert p.returncode == 2 and "unknown parameter 'nope'" in p.stderr
    p = run_cli(toy, "run", "nosuch", check=False)
    assert p.returncode == 2 and "unknown experiment 'nosuch'" in p.stderr
    assert not (toy / "artifacts" / "toy_scale").exists()


def test_failed_stage_exit_1_one_line(toy: Path) -> None:
    p = run_cli(toy, "run", "toy", "--set", "scale.fail=true", check=False)
    assert p.returncode == 1
    err = [ln for ln in p.stderr.strip().splitlines() if ln.startswith("error")]
    assert err and "stage 'toy_scale'" in err[0] and "told to fail" in err[0]
    assert "Traceback" not in p.stderr
    p = run_cli(toy, "--debug", "run", "toy", "--set", "scale.fail=true", check=False)
    assert p.returncode == 1 and "Traceback" in p.stderr


def test_bad_config_field(toy: Path) -> None:
    cfg = toy / "pipeline.toml"
    cfg.write_text(cfg.read_text().replace('stage = "toy_scale"', 'stage = "toy_scale"\nparms = {}'))
    p = run_cli(toy, "run", "toy", check=False)
    assert p.returncode == 2 and "unknown field 'parms'" in p.stderr and "experiments.toy.nodes.scale" in p.stderr
    cfg.write_text("this is [not toml")
    p = run_cli(toy, "run", "toy", check=False)
    assert p.returncode == 2 and "invalid TOML" in p.stderr


def _store_is_consistent(root: Path) -> None:
    """Every published artifact passes a full re-hash."""
    from statemerge.pipeline.store import ArtifactStore

    store = ArtifactStore(root)
    for art in store.iter_artifacts():
        assert store.verify(art) == [], art.path


def test_sigkill_mid_stage_then_rerun(toy: Path) -> None:
    marker = toy / "started"
    env = {**os.environ, "TOY_MARKER": str(marker)}
    env.pop("STATEMERGE_STORE", None)
    proc = subprocess.Popen([*PIPELINE, "run", "toy", "--set", "scale.sleep_s=30", "-j", "1"], cwd=toy, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 60
    while not marker.exists() and time.time() < deadline:
        time.sleep(0.05)
    assert marker.exists(), "the slow stage never started"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    # nothing half-written is visible as an artifact of the killed stage
    from statemerge.pipeline.store import ArtifactStore

    store = ArtifactStore(toy / "artifacts")
    assert not [a for a in store.iter_artifacts() if a.stage == "toy_scale"]
    _store_is_consistent(toy / "artifacts")
    out = _run_json(toy, "toy", "--set", "scale.sleep_s=0.01")
    assert out["ran"] >= 4
    _store_is_consistent(toy / "artifacts")
    assert not list((toy / "artifacts" / ".tmp").iterdir()), "stale temp dirs were not cleaned"


def test_two_concurrent_runs(toy: Path) -> None:
    env = {**os.environ}
    env.pop("STATEMERGE_STORE", None)
    args = [*PIPELINE, "run", "toy", "--set", "scale.sleep_s=1.0", "--json", "-j", "2"]
    a = subprocess.Popen(args, cwd=toy, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    b = subprocess.Popen(args, cwd=toy, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    outs = [p.communicate(timeout=120) for p in (a, b)]
    assert a.returncode == 0 and b.returncode == 0, outs
    ja, jb = (json.loads(o[0]) for o in outs)
    for label in {i["label"] for i in ja["instances"]}:
        sa = next(i["status"] for i in ja["instances"] if i["label"] == label)
        sb = next(i["status"] for i in jb["instances"] if i["label"] == label)
        # each artifact computed exactly once: exactly one run "ran" it
        assert sorted([sa, sb]).count("ran") == 1, (label, sa, sb)
    _store_is_consistent(toy / "artifacts")


def _keys(toy: Path) -> dict[str, str]:
    out = json.loads(run_cli(toy, "run", "toy", "--json", "-j", "1").stdout)
    return {i["label"]: i["key"] for i in out["instances"]}


def test_editing_imported_helper_changes_key(toy: Path) -> None:
    k0 = _keys(toy)
    (toy / "toyproj" / "unrelated.py").write_text("VALUE = 2\n")
    assert _keys(toy) == k0, "editing a module no stage imports changed a key"
    helpers = toy / "toyproj" / "helpers.py"
    helpers.write_text(helpers.read_text() + "\n# an edit\n")
    k2 = _keys(toy)
    # toy_source imports helpers -> its key (and everything downstream) changes
    assert all(k2[lab] != k0[lab] for lab in k0), (k0, k2)


def test_show_and_ls_json(toy: Path) -> None:
    run_cli(toy, "run", "toy")
    rows = json.loads(run_cli(toy, "ls", "--json").stdout)
    assert len(rows) == 7
    for r in rows:
        assert {"key", "stage", "label", "created", "path", "files"} <= set(r)
        for f in r["files"].values():
            assert Path(f["path"]).exists()
    only = json.loads(run_cli(toy, "ls", "--json", "--stage", "toy_sum").stdout)
    assert [r["stage"] for r in only] == ["toy_sum"]
    doc = json.loads(run_cli(toy, "show", "toy:sum", "--json").stdout)
    m = doc["manifest"]
    for field in ("stage", "key", "params", "inputs", "code_version", "files", "created", "wall_time_s",
                  "libraries", "modules"):
        assert field in m, field
    assert doc["tables"]["total"]["rows"] == 1 and doc["tables"]["total"]["head"][0]["total"] > 0
    assert len(doc["lineage"]) == 6
    by_prefix = json.loads(run_cli(toy, "show", m["key"][:10], "--json").stdout)
    assert by_prefix["manifest"]["key"] == m["key"]
    text = run_cli(toy, "show", "toy:src[seed=1]").stdout
    assert "toy_source" in text and "lineage: (source)" in text
    dag = json.loads(run_cli(toy, "dag", "toy", "--json").stdout)
    assert [n["node"] for n in dag["nodes"]] == ["src", "scale", "sum"]
    assert all(n["cached"] == n["instances"] for n in dag["nodes"])


def test_gc_keeps_set_runs_until_forgotten(toy: Path) -> None:
    run_cli(toy, "run", "toy", "--set", "scale.factor=7")
    run_cli(toy, "run", "toy")
    assert "0 artifacts removed" in run_cli(toy, "gc").stdout  # the --set run is recorded: its sweep is kept
    out = run_cli(toy, "gc", "--forget-runs").stdout
    assert "forgot run: toy --set scale.factor=7" in out and "4 artifacts removed" in out
    assert len(json.loads(run_cli(toy, "ls", "--json").stdout)) == 7


def test_cli_ignores_a_foreign_datasets_package(toy: Path, tmp_path: Path) -> None:
    """A top-level `datasets` (e.g. Hugging Face's) on the path must not matter: ours is statemerge.datasets."""
    fake = tmp_path / "fake_site" / "datasets"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ImportError('this is the foreign datasets package')\n")
    env = {"PYTHONPATH": str(tmp_path / "fake_site")}
    p = run_cli(toy, "run", "toy", env=env)
    assert "7 ran" in p.stdout
    p = subprocess.run([sys.executable, "-c", "import statemerge.datasets, statemerge.stages"],
                       env={**os.environ, **env}, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
