"""Every registered stage and trace source goes through the shared contract checks.

Like scikit-learn's check_estimator: a new stage is checked automatically as soon as
its module is listed in the registry. A stage must declare ``example=`` for this.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from statemerge.pipeline.execute import load_registry
from statemerge.pipeline.stage import REGISTRY, StageDef
from statemerge.pipeline.testing import check_stage

REGISTRIES = ["statemerge.registry", "toyproj.registry"]
load_registry(REGISTRIES)


def _stages() -> list[StageDef]:
    return [REGISTRY[n] for n in sorted(REGISTRY)]


@pytest.mark.parametrize("sd", _stages(), ids=lambda sd: sd.name)
def test_stage_contract(sd: StageDef, tmp_path: Path) -> None:
    check_stage(sd, tmp_path, REGISTRIES)


def test_truth_is_structurally_hidden_from_learners() -> None:
    """No stage that learns may declare an input of a ground-truth schema (checked at @stage too)."""
    for sd in _stages():
        if sd.kind in ("evaluation", "report"):
            continue
        for slot, inp in sd.inputs.items():
            assert not getattr(inp.type, "truth", False), f"{sd.name}.{slot} reads ground truth"


def test_declaring_a_learner_that_reads_truth_fails() -> None:
    import pyarrow as pa

    from statemerge.pipeline import Input, Table, TableSchema, stage

    secret = TableSchema("secret_truth", (pa.field("state", pa.int32()),), truth=True)
    with pytest.raises(TypeError, match="may not read ground-truth"):
        @stage(name="cheater", kind="learner", inputs={"truth": Input(secret)}, outputs={"out": Table(secret)})
        def cheater(truth):  # pragma: no cover - never registered
            return {}
    assert "cheater" not in REGISTRY


def test_registry_stages_have_examples() -> None:
    missing = [sd.name for sd in _stages() if sd.example is None]
    assert not missing, f"stages without example= (needed by the contract checks): {missing}"


def test_stage_arguments_must_match_the_declaration() -> None:
    """@stage checks the function's arguments against its inputs and params when the decorator runs."""
    import pyarrow as pa

    from statemerge.pipeline import Input, Param, Table, TableSchema, stage

    tab = TableSchema("sig_tab", (pa.field("x", pa.int32()),))
    with pytest.raises(TypeError, match="function argument 'facter' is neither a declared input nor a param"):
        @stage(name="sig_typo", kind="transform", inputs={"t": Input(tab)}, params=[Param("factor", int, default=1)],
               outputs={"out": Table(tab)})
        def sig_typo(t, *, facter):  # pragma: no cover
            return {}
    with pytest.raises(TypeError, match="declared param 'factor' is not an argument of sig_missing"):
        @stage(name="sig_missing", kind="transform", inputs={"t": Input(tab)}, params=[Param("factor", int, default=1)],
               outputs={"out": Table(tab)})
        def sig_missing(t):  # pragma: no cover
            return {}
    with pytest.raises(TypeError, match="declared input 't' is not an argument"):
        @stage(name="sig_noinput", kind="transform", inputs={"t": Input(tab)}, outputs={"out": Table(tab)})
        def sig_noinput():  # pragma: no cover
            return {}

    @stage(name="sig_kwargs", kind="transform", inputs={"t": Input(tab)}, params=[Param("factor", int, default=1)],
           outputs={"out": Table(tab)})
    def sig_kwargs(t, **params):  # pragma: no cover - **params collects the declared params
        return {}
    assert "sig_typo" not in REGISTRY and "sig_missing" not in REGISTRY
    REGISTRY.pop("sig_kwargs")


def test_editing_one_stage_changes_only_its_own_code_version(tmp_path) -> None:
    """A docstring edit in one stage module changes that stage's code version and no other stage's."""
    import json
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    shutil.copytree(repo / "statemerge", tmp_path / "statemerge", ignore=shutil.ignore_patterns("__pycache__"))
    smtc = tmp_path / "statemerge" / "stages" / "smtc.py"
    code = ("import json, pathlib, statemerge.registry as r\n"
            "from statemerge.pipeline.codeversion import code_version\n"
            "before = {m: code_version(m)[0] for m in r.STAGES}\n"
            f"p = pathlib.Path({str(smtc)!r})\n"
            "p.write_text(p.read_text().replace('\"\"\"Learner stage:', '\"\"\"Learner stage (edited):', 1))\n"
            "after = {m: code_version(m)[0] for m in r.STAGES}\n"
            "print(json.dumps(sorted(m for m in before if before[m] != after[m])))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True,
                         env={"PYTHONPATH": str(tmp_path), "PATH": "/usr/bin:/bin"})
    assert json.loads(out.stdout) == ["statemerge.stages.smtc"], out.stdout + out.stderr
