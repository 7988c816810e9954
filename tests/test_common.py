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
