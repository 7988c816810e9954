"""The bad-config suite (issue 9): every field of the real experiment config, given a wrong value,
gets the one-line exit 2 naming the file and the field.

The mutations are generated from the project's own config files (statemerge/pipeline/mutations.py):
``[pipeline]``, each experiment's axes and nodes, each node's stage, params (from the stage's
declared params), inputs and over, the ``[sources]`` mappings, the ``[worlds]`` tables, ``@``
references, templates, files that collide when merged, and whole files that are not TOML. Here one
mutation per field runs through the loader and planner in this process, on the configs with every
axis cut to one value (same fields, tiny plans); a few run through the real CLI.
``bench/reliability/bad_config.py`` runs them through the real CLI (all, or a seeded sample).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from conftest import run_cli
from statemerge.pipeline.execute import load_registry
from statemerge.pipeline.mutations import (
    Mutation,
    apply_mutation,
    config_mutations,
    one_per_field,
    plan_outcome,
    read_config_files,
    shrink_axes,
    to_toml,
)

REPO = Path(__file__).resolve().parent.parent
load_registry(["statemerge.registry"], [str(REPO)])
FILES = shrink_axes(read_config_files(REPO / "pipeline.toml"))
MUTATIONS = one_per_field(config_mutations(FILES))


def test_the_suite_covers_every_kind_of_field() -> None:
    every = config_mutations(FILES)
    assert {m.kind for m in every} >= {
        "pipeline.registry", "pipeline.store", "pipeline.include", "pipeline.jobs", "experiment", "experiment.axes",
        "node", "node.stage", "node.params", "node.inputs", "node.over", "node.templates", "references", "sources",
        "worlds", "merge", "file"}
    assert {(m.file, m.path) for m in MUTATIONS} == {(m.file, m.path) for m in every} and len(MUTATIONS) > 500


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("mutated")


@pytest.mark.parametrize("m", MUTATIONS, ids=lambda m: m.label[:90])
def test_a_wrong_value_is_a_one_line_exit_2(m: Mutation, workdir: Path) -> None:
    out = plan_outcome(REPO, FILES, m, workdir)
    assert out.status == "exit2", (out.status, out.message)
    assert out.one_line(), out.message
    assert out.names(m), f"the error names neither the file nor the field: {out.message}"


def test_toml_writer_round_trips_the_real_configs() -> None:
    import tomllib

    for _, data in read_config_files(REPO / "pipeline.toml"):
        assert tomllib.loads(to_toml(data)) == data


# ---------------------------------------------------------------- the real CLI, a representative few

def _project(tmp_path: Path, m: Mutation | None = None) -> Path:
    """A copy of the project's config files (not its code) with ``m`` applied."""
    files = apply_mutation(FILES, m) if m is not None and m.raw is None else FILES
    for name, data in files:
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(to_toml(data))
    if m is not None and m.raw is not None:
        (tmp_path / m.file).write_bytes(m.raw)
    return tmp_path


def _one_line_exit_2(p, *needles: str) -> None:  # type: ignore[no-untyped-def]
    assert p.returncode == 2, (p.returncode, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in p.stderr, p.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])


def test_cli_binary_config_file(tmp_path: Path) -> None:  # D9
    bad = tmp_path / "bin.toml"
    bad.write_bytes(b"\x7fELF\x02\x01\x01\x00" + bytes(range(256)) * 64)  # an executable's first bytes
    _one_line_exit_2(run_cli(tmp_path, "--config", str(bad), "experiments", check=False), "bin.toml", "not UTF-8")


def test_cli_deeply_nested_toml_in_an_included_file(tmp_path: Path) -> None:  # D11
    m = Mutation("file", "experiments/perimeter.toml", (), raw=b"x = " + b"[" * 3000 + b"]" * 3000)
    _one_line_exit_2(run_cli(_project(tmp_path, m), "dag", "perimeter", check=False), "perimeter.toml", "nested")


def test_cli_nan_inside_a_dict_param(tmp_path: Path) -> None:  # D10
    m = Mutation("worlds", "experiments/perimeter.toml", ("worlds", "wallfollow", "office3", "vertices"),
                 [[0.0, 0.0], [float("nan"), 1.0], [1.0, 1.0]], "perimeter")
    p = run_cli(_project(tmp_path, m), "run", "perimeter:sim_train", check=False)
    _one_line_exit_2(p, "perimeter.toml", "'worlds' must not hold nan", "office3.vertices[1][0]")


def test_cli_store_under_a_regular_file(toy: Path) -> None:  # D12
    (toy / "afile").write_text("")
    p = run_cli(toy, "--store", "afile/store", "run", "toy", check=False)
    _one_line_exit_2(p, "--store afile/store", "is a file, not a folder")
