"""The experiment config: finding, reading and merging files, --set, and the CLI commands built on them.

Most cases run the loader, the planner or the CLI in this process (fast); tests/test_pipeline_cli.py
runs the real command for the rest. Issue 9: config merging, --set, gc, D9-D12 and the small items.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from statemerge.pipeline import ConfigError, Param, ParamError, UsageError
from statemerge.pipeline.cli import main
from statemerge.pipeline.config import Config, find_config, load_config, parse_override
from statemerge.pipeline.execute import load_registry
from statemerge.pipeline.filetypes import describe_file, sniff
from statemerge.pipeline.params import validate_params
from statemerge.pipeline.plan import build_plan

REPO = Path(__file__).resolve().parent.parent
Cli = Callable[..., tuple[int, str, str]]


@pytest.fixture
def cli(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> Cli:
    """``pipeline ARGS`` run in this process from folder ``cwd``: (exit status, stdout, stderr)."""

    def run(cwd: Path, *args: str) -> tuple[int, str, str]:
        monkeypatch.chdir(cwd)
        for var in ("STATEMERGE_STORE", "STATEMERGE_CONFIG"):
            monkeypatch.delenv(var, raising=False)
        capsys.readouterr()
        code = 0
        try:
            main(list(args))
        except SystemExit as exc:
            code = int(exc.code or 0)
        out, err = capsys.readouterr()
        return code, out, err

    return run


@pytest.fixture(scope="module")
def real_cfg() -> Config:
    cfg = load_config(REPO / "pipeline.toml")
    load_registry(cfg.registry, [str(cfg.root)])
    return cfg


def _write(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(text)
    return (root / "pipeline.toml").resolve()


ROOT = """[pipeline]
registry = ["toyproj.registry"]
include = ["exp/*.toml"]

[sources.lab]
action = { topic = "/a", field = "x" }

[worlds.wallfollow.room1]
field_seed = 1
"""


# ---------------------------------------------------------------- finding, reading, merging

def test_included_files_merge_tables_recursively(tmp_path: Path) -> None:
    cfg_path = _write(tmp_path, {
        "pipeline.toml": ROOT,
        "exp/a.toml": '[sources.lab]\nobs = { topic = "/o", field = "s" }\n[worlds.wallfollow.room2]\nfield_seed = 2\n'
                      '[experiments.e.nodes.src]\nstage = "toy_source"\n',
        "exp/b.toml": '[worlds.wallfollow.room1]\nvertices = [[0.0, 0.0]]\n[experiments.e.nodes.scale]\n'
                      'stage = "toy_scale"\n',
    })
    cfg = load_config(cfg_path)
    assert cfg.sources["lab"] == {"action": {"topic": "/a", "field": "x"}, "obs": {"topic": "/o", "field": "s"}}
    assert cfg.data["worlds"]["wallfollow"] == {"room1": {"field_seed": 1, "vertices": [[0.0, 0.0]]},
                                                "room2": {"field_seed": 2}}
    assert list(cfg.experiments["e"]["nodes"]) == ["src", "scale"]
    exp = (tmp_path / "exp").resolve()
    assert cfg.origin("experiments", "e", "nodes", "scale") == exp / "b.toml"
    assert cfg.origin("worlds", "wallfollow", "room1", "vertices") == exp / "b.toml"
    assert cfg.origin("worlds", "wallfollow", "room1", "field_seed") == cfg_path


@pytest.mark.parametrize("text, expected", [
    ('[sources.lab.obs]\nfield = "other"\n', "'sources.lab.obs.field' is already set in {a}"),
    ('[sources.lab.action]\ntopic = "/b"\n', "'sources.lab.action.topic' is already set in {root}"),
    ('[sources]\nlab = "x"\n', "'sources.lab' is a value here but a table in {root}"),
    ("[worlds.wallfollow.room1.field_seed]\nx = 1\n", "'worlds.wallfollow.room1.field_seed' is a table here "
                                                      "but a value in {root}"),
])
def test_a_value_set_twice_names_both_files(tmp_path: Path, text: str, expected: str) -> None:
    cfg_path = _write(tmp_path, {"pipeline.toml": ROOT, "exp/a.toml": '[sources.lab]\nobs = { field = "s" }\n',
                                 "exp/c.toml": text})
    with pytest.raises(ConfigError) as ei:
        load_config(cfg_path)
    exp = (tmp_path / "exp").resolve()
    assert str(ei.value).startswith(f"{exp / 'c.toml'}: " + expected.format(a=exp / "a.toml", root=cfg_path))


def test_config_is_found_from_a_subfolder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg_path = _write(tmp_path, {"pipeline.toml": ROOT})
    sub = tmp_path / "a" / "b"
    sub.mkdir(parents=True)
    monkeypatch.chdir(sub)
    monkeypatch.delenv("STATEMERGE_CONFIG", raising=False)
    assert find_config() == cfg_path
    assert load_config().root == cfg_path.parent
    assert load_config().store == cfg_path.parent / "artifacts"  # the store sits beside the root config
    monkeypatch.setenv("STATEMERGE_CONFIG", str(tmp_path / "other.toml"))
    assert find_config() == (tmp_path / "other.toml").resolve()


def test_no_config_anywhere_is_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    if any((d / "pipeline.toml").exists() for d in (tmp_path, *tmp_path.parents)):
        pytest.skip("a pipeline.toml above the temp folder")
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("STATEMERGE_CONFIG", raising=False)
    with pytest.raises(ConfigError, match=r"^no pipeline.toml in .* or any folder above it \(give --config"):
        find_config()


@pytest.mark.parametrize("content, expected", [
    (b"\x7fELF\x02\x01\x01\x00" + bytes(range(256)), r"not UTF-8 text \(byte 0x80 at offset 136\)"),  # D9
    (b"x = " + b"[" * 3000 + b"]" * 3000, "values nested too deeply"),  # D11
    (b"[sources]\nx = " + b"[" * 40 + b"]" * 40, r"sources.x\[0\]\[0\].*: nested more than 32 levels deep"),
    (b"[a\n", "invalid TOML"),
    (b"[experiment.x]\n", r"unknown table \[experiment\] \(allowed: \[pipeline\], \[experiments\]"),
    (b"\0" * 100, "invalid TOML"),
])
def test_unreadable_config_is_one_line(tmp_path: Path, content: bytes, expected: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_bytes(content)
    with pytest.raises(ConfigError, match=expected) as ei:
        load_config(path)
    assert "\n" not in str(ei.value) and str(path) in str(ei.value) and len(str(ei.value)) < 300


def test_config_that_is_a_folder_or_endless(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="is a folder, not a TOML file"):
        load_config(tmp_path)
    if os.path.exists("/dev/zero"):
        with pytest.raises(ConfigError, match="larger than 8 MiB"):
            load_config("/dev/zero")


@pytest.mark.parametrize("pipeline, expected", [
    ('jobs = 0', r"pipeline.jobs: expected an int >= 1, found 0"),
    ('jobs = "2"', r"pipeline.jobs: expected an int >= 1, found '2'"),
    ('registry = "toyproj.registry"', r"pipeline.registry: expected a list of strings"),
    ("registry = []", r"pipeline.registry: expected at least one registry module"),
    ("store = 5", r"pipeline.store: expected a folder path \(string\), found 5"),
    ('include = ["nosuch.toml"]', r"pipeline.include: 'nosuch.toml' matches no file"),
    ("includes = []", r"unknown field 'pipeline.includes'"),
])
def test_pipeline_fields_are_checked(tmp_path: Path, pipeline: str, expected: str) -> None:
    path = _write(tmp_path, {"pipeline.toml": f"[pipeline]\n{pipeline}\n"})
    with pytest.raises(ConfigError, match=expected):
        load_config(path)


# ---------------------------------------------------------------- params and --set

def test_nan_inside_a_list_or_dict_param() -> None:  # D10
    ps = [Param("m", dict, default={}), Param("l", list, default=[])]
    with pytest.raises(ParamError, match=r"parameter 'm' must not hold nan or inf, found nan at m.a.b\[1\]"):
        validate_params("s", ps, {"m": {"a": {"b": [1.0, float("nan")]}}})
    with pytest.raises(ParamError, match=r"parameter 'l' must not hold nan or inf, found inf at l\[0\]"):
        validate_params("s", ps, {"l": [float("inf")]})


def _compass(plan, node: str) -> set[int]:  # type: ignore[no-untyped-def]
    return {i.params["mapping"]["obs"]["compass"] for i in plan.nodes[node]}


def test_nested_set_into_a_referenced_table(real_cfg: Config) -> None:
    base = build_plan(real_cfg, "perimeter")
    mine = build_plan(real_cfg, "perimeter", ["ingest_train.mapping.obs.compass=4"])
    # the node gets a private copy of @sources.wallfollow; the other nodes and the config keep 8
    assert _compass(mine, "ingest_train") == {4} and _compass(mine, "ingest_b") == {8}
    assert real_cfg.sources["wallfollow"]["obs"]["compass"] == 8
    changed = {i.node for i, j in zip(base.instances, mine.instances, strict=True) if i.key != j.key}
    assert changed == {"ingest_train", "period", "hmm", "loc_a", "loc_b", "loc_c", "report"}
    # the @ form changes the table itself, for every node that references it
    table = build_plan(real_cfg, "perimeter", ["@sources.wallfollow.obs.compass=4"])
    assert _compass(table, "ingest_b") == {4} and _compass(table, "ingest_c") == {4}
    assert [i.key for i in table.nodes["ingest_train"]] == [i.key for i in mine.nodes["ingest_train"]]
    assert real_cfg.sources["wallfollow"]["obs"]["compass"] == 8


def test_nested_set_starts_from_the_stage_default(real_cfg: Config, tmp_path: Path) -> None:
    log = tmp_path / "log.mcap"
    log.write_bytes(b"x")
    exp = {"nodes": {"ingest": {"stage": "ingest", "inputs": {"log": f"file:{log}"}}}}
    cfg = Config(real_cfg.path, {**real_cfg.data, "experiments": {"e": exp}}, real_cfg.origins)
    (inst,) = build_plan(cfg, "e", ["ingest.mapping.obs.field=sym"]).instances
    assert inst.params["mapping"]["obs"] == {"topic": "/percept", "field": "sym"}
    assert inst.params["mapping"]["action"] == {"topic": "/action", "field": "label"}
    (plain,) = build_plan(cfg, "e").instances
    assert plain.params["mapping"]["obs"]["field"] == "symbol"  # the stage's default is not changed


@pytest.mark.parametrize("override, expected", [
    ("smtc.k=0", "--set smtc.k=0: node 'smtc': stage 'smtc': parameter 'k' must be int >= 1, got 0"),
    ("explore.steps=abc", "--set explore.steps=abc: node 'explore': stage 'benchmark_world': parameter 'steps'"),
    ("ingest.mapping.obs.fieldz=1", "--set ingest.mapping.obs.fieldz=1: node 'ingest': stage 'ingest': "
                                    "parameter 'mapping': mapping.obs.fieldz: not a known key"),
    ("@sources.benchmark.obs.topic=5", "--set @sources.benchmark.obs.topic=5: node 'ingest': stage 'ingest'"),
    ('axes.world=[{name = "nosuch", k = 4}]', "--set axes.world=[{name = \"nosuch\", k = 4}]: node 'explore'"),
    ("axes.world=[5]", "--set axes.world=[5]: "),
    ("axes.trial=[]", "--set axes.trial=[]: an axis needs at least one value"),
    ("smtc.k.x=1", "--set smtc.k.x=1: 'smtc.k' is '${world.k}', not a table, so it has no key 'x'"),
    ("nosuch.k=1", "--set nosuch.k=1: experiment 'smoke_smtc_bfmm' has no node 'nosuch'"),
    ("@sources.nosuch.x=1", "--set @sources.nosuch.x=1: '@sources.nosuch' names no table of the config"),
    ("smtc.kk.x=1", "--set smtc.kk.x=1: stage 'smtc' has no parameter 'kk'"),
    ("smtc.variant=[1,", "--set smtc.variant=[1,: VALUE is not valid TOML"),
    ("bfmm.k=nan", "--set bfmm.k=nan: node 'bfmm': stage 'bfmm': parameter 'k' must be int"),
])
def test_set_errors_blame_the_set_argument(real_cfg: Config, override: str, expected: str) -> None:
    with pytest.raises(UsageError) as ei:
        build_plan(real_cfg, "smoke_smtc_bfmm", [override])
    msg = str(ei.value)
    assert msg.startswith(expected) and "\n" not in msg, msg


def test_a_config_error_is_still_blamed_on_the_file(real_cfg: Config) -> None:
    """With --set given, a param the config got wrong is still reported at its file and field."""
    exp = real_cfg.experiments["smoke_bw_sga"]
    bad = {**exp, "nodes": {**exp["nodes"], "bw": {**exp["nodes"]["bw"], "params": {"k": -2}}}}
    cfg = Config(real_cfg.path, {**real_cfg.data, "experiments": {"smoke_bw_sga": bad}}, real_cfg.origins)
    with pytest.raises(ParamError, match=r"^\S*bw_sga.toml: experiments.smoke_bw_sga.nodes.bw: "
                                         r"stage 'baum_welch': parameter 'k'"):
        build_plan(cfg, "smoke_bw_sga", ["sga.eta=0.02"])


def test_override_value_kinds() -> None:
    assert parse_override("a.b=1.5").value == 1.5
    assert parse_override("a.b={ x = [1, 2] }").value == {"x": [1, 2]}
    assert parse_override("a.b=plain text").value == "plain text"
    assert parse_override("a.b=").value == ""


# ---------------------------------------------------------------- CLI (in process)

def test_run_from_a_subfolder_and_file_paths_from_the_root(toy: Path, cli: Cli) -> None:
    (toy / "data.bin").write_bytes(b"12345")
    cfg = toy / "pipeline.toml"
    cfg.write_text(cfg.read_text().replace('registry = ["toyproj.registry"]',
                                           'registry = ["toyproj.registry"]\ninclude = ["exp/*.toml"]'))
    _write(toy, {"exp/f.toml": '[experiments.f.nodes.size]\nstage = "toy_file"\ninputs = { data = "file:data.bin" }\n'})
    code, out, err = cli(toy / "exp", "run", "f", "--json", "-j", "1")
    assert code == 0, err
    (inst,) = json.loads(out)["instances"]
    assert inst["path"].startswith(str((toy / "artifacts").resolve()))  # the store beside the root config
    assert pq.read_table(inst["files"]["size"]).column("total").to_pylist() == [5]


def test_store_that_cannot_be_a_folder_is_one_line(toy: Path, cli: Cli) -> None:  # D12
    (toy / "afile").write_text("x")
    code, _, err = cli(toy, "--store", "afile/sub", "run", "toy", "-j", "1")
    assert code == 2 and err.strip() == (f"error: --store afile/sub: the store folder 'afile/sub' would be inside "
                                         f"'{(toy / 'afile').resolve()}', which is a file, not a folder")
    cfg = toy / "pipeline.toml"
    cfg.write_text(cfg.read_text().replace("[pipeline]", '[pipeline]\nstore = "afile"'))
    code, _, err = cli(toy, "run", "toy", "-j", "1")
    assert code == 2 and "pipeline.toml: pipeline.store: the store folder" in err and "is a file" in err


def test_run_json_reports_a_failed_run(toy: Path, cli: Cli) -> None:
    code, out, err = cli(toy, "run", "toy", "--set", "scale.fail=true", "--json", "-j", "1")
    assert code == 1 and "told to fail" in err
    doc = json.loads(out)
    assert doc["status"] == "failed" and doc["exit_code"] == 1 and "told to fail" in doc["error"]
    assert doc["ran"] == len(doc["instances"]) >= 1 and all(i["status"] == "ran" for i in doc["instances"])
    code, out, _ = cli(toy, "run", "toy", "--set", "scale.factor=-1", "--json")
    assert code == 2 and json.loads(out)["error"].startswith("--set scale.factor=-1: node 'scale'")
    code, out, _ = cli(toy, "run", "toy", "--json", "-j", "1")
    assert code == 0 and json.loads(out)["status"] == "ok"


def test_ls_shows_params_and_takes_set(toy: Path, cli: Cli) -> None:
    assert cli(toy, "run", "toy", "--set", "scale.factor=5", "-j", "1")[0] == 0
    code, out, _ = cli(toy, "ls", "--stage", "toy_scale")
    assert code == 0 and out.count("factor=5 fail=false sleep_s=0.0") == 3
    code, out, _ = cli(toy, "ls", "--experiment", "toy", "--set", "scale.factor=5", "--json")
    rows = json.loads(out)
    assert len(rows) == 7 and {r["params"].get("factor") for r in rows if r["stage"] == "toy_scale"} == {5}
    assert len(json.loads(cli(toy, "ls", "--experiment", "toy", "--json")[1])) == 3  # only the sources
    code, _, err = cli(toy, "ls", "--set", "scale.factor=5")
    assert code == 2 and "ls --set needs --experiment" in err
    code, out, _ = cli(toy, "show", "toy:sum", "--set", "scale.factor=5", "--json")
    assert code == 0 and json.loads(out)["manifest"]["inputs"]
    code, _, err = cli(toy, "show", "toy:sum")
    assert code == 2 and "not computed yet" in err


def test_gc_keeps_recorded_set_runs(toy: Path, cli: Cli) -> None:
    assert cli(toy, "run", "toy", "--set", "scale.factor=7", "-j", "1")[0] == 0
    assert cli(toy, "run", "toy", "-j", "1")[0] == 0
    code, out, _ = cli(toy, "runs")
    assert code == 0 and "toy --set scale.factor=7" in out
    code, out, _ = cli(toy, "gc")
    assert code == 0 and "0 artifacts removed" in out and "1 recorded runs" in out
    assert len(json.loads(cli(toy, "ls", "--json")[1])) == 11
    code, out, _ = cli(toy, "gc", "--forget-runs")
    assert code == 0 and "4 artifacts removed" in out
    assert len(json.loads(cli(toy, "ls", "--json")[1])) == 7 and "0 recorded runs" in cli(toy, "runs")[1]


def test_gc_is_not_blocked_by_an_experiment_it_cannot_plan(toy: Path, cli: Cli) -> None:
    (toy / "data.bin").write_bytes(b"12345")
    cfg = toy / "pipeline.toml"
    cfg.write_text(cfg.read_text() + '\n[experiments.f.nodes.size]\nstage = "toy_file"\n'
                                     'inputs = { data = "file:data.bin" }\n')
    assert cli(toy, "run", "f", "-j", "1")[0] == 0
    assert cli(toy, "run", "toy", "-j", "1")[0] == 0
    assert cli(toy, "run", "toy", "--set", "scale.factor=9", "-j", "1")[0] == 0
    (toy / "data.bin").unlink()
    cfg.write_text(cfg.read_text().replace("factor = 3", "factor = 4"))  # the default run's scale/sum go
    code, out, err = cli(toy, "gc")
    assert code == 0, err
    assert "warning: experiment 'f' cannot be planned, so its artifacts are kept" in err and "data.bin" in err
    assert out.count("removed toy_scale") == 3 and out.count("removed toy_sum") == 1 and "4 artifacts removed" in out
    assert len(json.loads(cli(toy, "ls", "--json")[1])) == 1 + 3 + 4  # f's size, the sources, the --set run


def test_show_names_binary_outputs(tmp_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(2, 1), dpi=50)
    fig.savefig(tmp_path / "f.png")
    plt.close(fig)
    assert describe_file(tmp_path / "f.png") == "PNG image, 100x50 px"
    (tmp_path / "t.md").write_text("\n# A title\nbody\n")
    assert describe_file(tmp_path / "t.md") == "text: # A title"
    (tmp_path / "j.json").write_text('[1, 2, 3]')
    assert describe_file(tmp_path / "j.json") == "JSON, a list of 3 items"
    assert sniff(b"\x89MCAP0\r\n") == "an MCAP log" and sniff(bytes(range(128, 256))) == "binary data"
    assert sniff("héllo".encode()[:2]) == "text"  # a character cut at the end of the head is still text


def test_plan_names_still_import_from_config() -> None:
    """Code that imported the plan model from statemerge.pipeline.config (before the split) keeps working."""
    from statemerge.pipeline import config, keys, plan

    assert config.build_plan is plan.build_plan and config.Instance is plan.Instance
    assert config.instance_key is keys.instance_key
    with pytest.raises(AttributeError):
        _ = config.no_such_name
