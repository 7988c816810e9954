"""Shared contract checks for every registered stage (like scikit-learn's check_estimator).

``check_stage(stage_def, tmp_path)`` runs a stage through the framework on its
declared ``example`` and asserts the contract: defaults construct, bad params give
the one-line error, outputs validate against their schemas, the same params give
the same key (a cache hit), and a seeded run gives identical bytes in a fresh store.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

from statemerge.pipeline.errors import ParamError
from statemerge.pipeline.keys import instance_key, stage_code_version
from statemerge.pipeline.params import Param
from statemerge.pipeline.plan import Binding, Instance, Plan
from statemerge.pipeline.runner import run_plan
from statemerge.pipeline.schema import validate_table
from statemerge.pipeline.stage import FileKind, Input, Item, Mcap, Output, StageDef, Table
from statemerge.pipeline.store import ArtifactStore

__all__ = ["check_stage", "bad_values", "run_example"]


def bad_values(p: Param) -> list[Any]:
    """Values that ``p`` must reject."""
    out: list[Any] = [object()]  # never a valid TOML value
    if p.type in (int, float):
        out.append("not-a-number")
        if p.ge is not None:
            out.append(p.ge - 1)
        if p.gt is not None:
            out.append(p.gt)
        if p.le is not None:
            out.append(p.le + 1)
        if p.lt is not None:
            out.append(p.lt)
    elif p.type is str:
        out.append(12345)
        if p.choices is not None:
            out.append("__no_such_choice__")
    elif p.type is bool:
        out.append("yes")
    elif p.type in (list, dict):
        out.append(3.5)
    return out


def _literal_output(decl: Input) -> Output:
    if isinstance(decl.type, FileKind):
        return Mcap()
    return Table(decl.type)


def _publish_literal(store: ArtifactStore, slot: str, decl: Input, value: Any) -> Instance:
    """Store an example input as an artifact of a pseudo-stage, return its instance."""
    out = _literal_output(decl)
    if isinstance(value, str | Path) and not isinstance(out, Table):
        value = Path(value).read_bytes()
    data, info = out.encode(value, f"example input '{slot}'")
    key = hashlib.sha256(data).hexdigest()
    sd = StageDef(name="_example_input", kind="source", func=lambda: {}, inputs={}, params=(),
                  outputs={"value": out}, module=__name__)
    if store.get(sd.name, key) is None:
        store.publish(sd.name, key, {"value": ("value" + out.suffix, data, info)}, {"params": {}, "inputs": {}})
    return Instance(node=f"example_{slot}", stage=sd, coords={}, params={}, inputs={}, key=key)


def run_example(sd: StageDef, store_root: Path, registry: list[str], sys_path: Sequence[str] = ()):
    """Run ``sd`` on its example; returns (instance, artifact, run result)."""
    assert sd.example is not None, f"stage '{sd.name}' declares no example=; every stage must"
    inputs_values, params_given = sd.example()
    params = sd.validate_params(params_given)
    store = ArtifactStore(store_root)
    inputs: dict[str, Binding | None] = {}
    ups: list[Instance] = []
    for slot, decl in sd.inputs.items():
        if slot not in inputs_values or inputs_values[slot] is None:
            assert decl.optional, f"stage '{sd.name}': example gives no value for required input '{slot}'"
            inputs[slot] = None
            continue
        v = inputs_values[slot]
        items = v if decl.many else [Item({}, v)]
        refs = []
        for n, it in enumerate(items):
            up = _publish_literal(store, f"{slot}{n}", decl, it.value)
            up.coords = dict(it.coords)
            ups.append(up)
            refs.append((up, "value"))
        inputs[slot] = Binding(refs=tuple(refs), many=decl.many)
    cv = stage_code_version(sd)
    inst = Instance(node=sd.name, stage=sd, coords={}, params=params, inputs=inputs, code_version=cv)
    inst.key = instance_key(sd.name, cv, params, inputs)
    plan = Plan(experiment="check", instances=[*ups, inst])
    result = run_plan(plan, store, [inst], registry=registry, sys_path=list(sys_path), executor="serial")
    return inst, store.get(sd.name, inst.key), result


def check_stage(sd: StageDef, tmp_path: Path, registry: list[str], sys_path: Sequence[str] = ()) -> None:
    """Assert the stage contract for ``sd`` (raises AssertionError with a reason)."""
    # 1. defaults construct
    defaults = sd.validate_params({})
    assert set(defaults) == {p.name for p in sd.params}
    # 2. bad params give the clear one-line error
    try:
        sd.validate_params({"__no_such_param__": 1})
    except ParamError as exc:
        msg = str(exc)
        assert f"stage '{sd.name}'" in msg and "__no_such_param__" in msg and "\n" not in msg, msg
    else:
        raise AssertionError(f"stage '{sd.name}' accepted an unknown parameter")
    for p in sd.params:
        for bad in bad_values(p):
            try:
                sd.validate_params({p.name: bad})
            except ParamError as exc:
                msg = str(exc)
                assert f"stage '{sd.name}'" in msg and f"'{p.name}'" in msg and "\n" not in msg, msg
            else:
                raise AssertionError(f"stage '{sd.name}': parameter '{p.name}' accepted {bad!r}")
    # 3. outputs validate against their declared schemas
    inst, art, res = run_example(sd, tmp_path / "a", registry, sys_path)
    assert art is not None, f"stage '{sd.name}': no artifact published"
    assert res.results[-1].status == "ran"
    for name, decl in sd.outputs.items():
        path = art.file(name)
        assert path.exists() and path.suffix == decl.suffix
        if isinstance(decl, Table):
            table = pq.read_table(path)
            validate_table(table, decl.schema, f"stage '{sd.name}' output '{name}'")
    # 4. same params -> same key -> cache hit
    inst2, art2, res2 = run_example(sd, tmp_path / "a", registry, sys_path)
    assert inst2.key == inst.key, f"stage '{sd.name}': same params gave a different key"
    assert res2.results[-1].status == "cached", f"stage '{sd.name}': rerun was not a cache hit"
    # 5. a seeded run gives identical bytes in a fresh store
    inst3, art3, _ = run_example(sd, tmp_path / "b", registry, sys_path)
    assert inst3.key == inst.key
    for name, f in art.manifest["files"].items():
        assert art3.manifest["files"][name]["sha256"] == f["sha256"], \
            f"stage '{sd.name}': output '{name}' differs between two identical runs"
