"""The benchmark stages through the pipeline: source -> ingest -> evaluate -> tables, cached rerun."""

import textwrap

import numpy as np
import polars as pl
import pytest
from click.testing import CliRunner

from statemerge.datasets.benchmark_worlds import make_world, sample_exploration
from statemerge.pipeline.cli import cli

EXPERIMENT = """
[pipeline]
registry = ["statemerge.registry"]

[sources.benchmark]
action = { topic = "/action", field = "label" }
obs = { topic = "/percept", field = "symbol" }
episode = { topic = "/episode", field = "episode" }

[experiments.small]
[experiments.small.axes]
world = [{ name = "harder4_al", k = 4 }, { name = "gold6_na", k = 6 }]
trial = { range = [0, 2] }
protocol = ["episodic", "single"]

[experiments.small.nodes.explore]
stage = "benchmark_world"
params = { world = "${world.name}", seed = "${trial}", steps = 60, protocol = "${protocol}" }

[experiments.small.nodes.ingest]
stage = "ingest"
inputs = { log = "explore.log" }
params = { mapping = "@sources.benchmark" }

[experiments.small.nodes.model]
stage = "benchmark_true_model"
params = { world = "${world.name}" }

[experiments.small.nodes.uninformed]
stage = "uninformed"
inputs = { trace = "ingest.trace" }
params = { k = "${world.k}" }

[experiments.small.nodes.eval_uninformed]
stage = "evaluate_planners"
inputs = { model = "uninformed.model" }
params = { world = "${world.name}", trial = "${trial}", seed = "${trial}", learner = "uninformed" }

[experiments.small.nodes.evaluate]
stage = "evaluate_planners"
over = ["world", "trial", "protocol"]
inputs = { model = "model.model" }
params.world = "${world.name}"
params.trial = "${trial}"
params.seed = "${trial}"
params.learner = "given"
params.q_method = "value_iteration"

[experiments.small.nodes.true]
stage = "true_model_baseline"
params = { world = "${world.name}", trials = 2 }

[experiments.small.nodes.true_lowest]
stage = "true_model_baseline"
params = { world = "${world.name}", trials = 2, ties = "lowest", learner = "true_lowest" }

[experiments.small.nodes.random]
stage = "random_baseline"
params = { world = "${world.name}", trials = 5 }

[experiments.small.nodes.tables]
stage = "benchmark_tables"
over = []
inputs.rows = ["true.rows", "true_lowest.rows", "random.rows", "evaluate.rows", "eval_uninformed.rows", "true.rows"]
inputs.exploration = "explore.exploration"
"""


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    root = tmp_path_factory.mktemp("bench")
    (root / "pipeline.toml").write_text(textwrap.dedent(EXPERIMENT))
    return root


def run(project, *args):
    res = CliRunner().invoke(cli, ["--config", str(project / "pipeline.toml"), "--store", str(project / "store"),
                                   *args], catch_exceptions=False)
    return res


def test_pipeline_run_and_cached_rerun(project):
    res = run(project, "run", "small", "-q")
    assert res.exit_code == 0, res.output
    assert " 0 cached" in res.output
    res2 = run(project, "run", "small", "-q")
    assert res2.exit_code == 0 and " 0 ran" in res2.output
    store = project / "store"
    md = next(store.rglob("tables.md")).read_text()
    assert "### true — Table 5.5" in md and "| Harder 4 AL |" in md and "| Gold 6 NA |" in md
    assert "## Departures from the thesis" in md and "depth limit" in md.lower()
    assert "| Harder 4 AL | episodic |" in md and "| Harder 4 AL | single |" in md   # the protocol table
    assert "holds the exact random value inside" in md
    assert "## Protocol single" in next(store.rglob("protocols.md")).read_text()
    assert next(store.rglob("figure.png")).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = pl.read_parquet(next(store.rglob("summary.parquet")))
    cell = summary.filter((pl.col("world") == "harder4_al") & (pl.col("learner") == "given")
                          & (pl.col("planner") == "QMDP") & (pl.col("protocol") == "single"))
    assert cell["mean"][0] == pytest.approx((0.6561 + 0.81 + 0.9 + 1) / 4)
    assert cell["thesis"][0] is None                     # a learner name with no thesis table
    true = summary.filter((pl.col("world") == "harder4_al") & (pl.col("learner") == "true")
                          & (pl.col("planner") == "QMDP"))
    assert true.height == 2 and true["thesis"][0] == pytest.approx(0.842) and true["better"][0]
    un = summary.filter((pl.col("learner") == "uninformed") & (pl.col("planner") == "MLS"))
    assert un.height == 4 and un["bold"].to_list() == [False] * 4   # the comparator is never bold
    rows = pl.read_parquet(next(p for p in store.rglob("rows.parquet") if "benchmark_tables" in str(p)))
    # duplicates (true.rows wired twice) are kept once; rows learned from a trace carry their protocol
    assert rows.filter(pl.col("learner") == "true").height == 2 * 2 * 4
    assert rows.filter(pl.col("learner") == "true")["protocol"].null_count() == 2 * 2 * 4
    assert set(rows.filter(pl.col("learner") == "uninformed")["protocol"]) == {"episodic", "single"}


def test_source_ingest_roundtrip(project):
    """The ingested trace of the benchmark_world log equals the sampled exploration trace."""
    store = project / "store"
    w = make_world("harder4_al")
    tr = sample_exploration(w, steps=60, seed=1)
    found = False
    for p in store.rglob("trace.parquet"):
        df = pl.read_parquet(p)
        if len(df) == 60 and np.array_equal(df["obs"].to_numpy(), tr.obs):
            acts = [None if a < 0 else f"a{a + 1}" for a in tr.act]
            assert df["action"].cast(pl.String).to_list() == acts
            assert np.array_equal(np.bincount(df["episode"].to_numpy()), tr.lengths)
            found = True
    assert found


def test_a_list_of_nodes_only_on_a_gathering_input(tmp_path):
    """A list of "node.output" wires several nodes into one input only where the input gathers (many=True)."""
    from statemerge.pipeline.config import build_plan, load_config
    from statemerge.pipeline.errors import ConfigError
    from statemerge.pipeline.execute import load_registry

    load_registry(["statemerge.registry"])
    (tmp_path / "pipeline.toml").write_text(textwrap.dedent(EXPERIMENT))
    plan = build_plan(load_config(tmp_path / "pipeline.toml"), "small")
    tables = plan.nodes["tables"][0]
    nodes = {inst.node for inst, _ in tables.inputs["rows"].refs}
    assert nodes == {"true", "true_lowest", "random", "evaluate", "eval_uninformed"}
    bad = EXPERIMENT.replace('inputs = { log = "explore.log" }', 'inputs = { log = ["explore.log"] }')
    (tmp_path / "pipeline.toml").write_text(textwrap.dedent(bad))
    with pytest.raises(ConfigError, match=r"nodes.ingest.inputs.log: expected"):
        build_plan(load_config(tmp_path / "pipeline.toml"), "small")


@pytest.mark.parametrize("name", ["benchmark_world", "evaluate_planners", "benchmark_true_model",
                                  "true_model_baseline", "random_baseline", "benchmark_tables"])
def test_stage_contract(name, tmp_path):
    from statemerge.pipeline import REGISTRY
    from statemerge.pipeline.execute import load_registry
    from statemerge.pipeline.testing import check_stage

    load_registry(["statemerge.registry"])
    check_stage(REGISTRY[name], tmp_path, ["statemerge.registry"])


def test_docs_snippet_adds_a_learner_to_the_tables(tmp_path):
    """docs/writing-stages.md: a learner node + its evaluation + one entry in tables.inputs.rows is all it takes."""
    import re
    import tomllib

    from conftest import REPO
    from statemerge.pipeline.config import build_plan, load_config
    from statemerge.pipeline.execute import load_registry

    load_registry(["statemerge.registry"])
    doc = (REPO / "docs" / "writing-stages.md").read_text()
    section = doc[doc.index("## Adding a learner to the benchmark tables"):]
    snippet = re.search(r"```toml\n(.*?)```", section, re.S).group(1).replace('stage = "mylearner"',
                                                                              'stage = "uninformed"')
    bench = (REPO / "experiments" / "benchmarks.toml").read_text()
    bench = bench.replace('"eval_smtc.rows",', '"eval_smtc.rows", "eval_mylearner.rows",')
    config = '[pipeline]\nregistry = ["statemerge.registry"]\n' + bench + "\n" + snippet
    tomllib.loads(config)
    (tmp_path / "pipeline.toml").write_text(config)
    plan = build_plan(load_config(tmp_path / "pipeline.toml"), "benchmarks",
                      ["axes.trial=[0]", "axes.world=[{name='easy4_na', k=4}]"])
    tables = plan.nodes["tables"][0]
    nodes = {inst.node for inst, _ in tables.inputs["rows"].refs}
    assert "eval_mylearner" in nodes and len(plan.nodes["mylearner"]) == 2   # both protocols
