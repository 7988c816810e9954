"""The infrared grid robot through the stages: the k-means quantizer (deterministic, a stored codebook equals the
fit), quantize -> SMTC -> closed-loop planning end to end, the baselines' protocol against an independent
shortest-path computation, the Table 5.6 report, and another source (the wall-follower) quantized by config."""

from __future__ import annotations

import textwrap
from collections import deque

import numpy as np
import polars as pl
import pytest

from statemerge.algorithms.quantize import Codebook, KMeansQuantizer
from statemerge.datasets.mapping import ingest_source
from statemerge.datasets.mcap_io import resolve_source
from statemerge.datasets.nomad import FORWARD, LEFT, NOMAD_MAPPING, RIGHT, WORLDS, explore, world_from_dict
from statemerge.pipeline import Item
from statemerge.pipeline.cli import main
from statemerge.stages.nomad_baselines import nomad_baselines
from statemerge.stages.nomad_evaluate import nomad_evaluate
from statemerge.stages.nomad_sim import nomad_sim
from statemerge.stages.nomad_table import nomad_table
from statemerge.stages.quantize import apply_codebook, quantize
from statemerge.stages.smtc import smtc_stage

ROBOT = dict(radius_in=9.0, ir_range_in=36.0, ir_noise_in=0.1, trans_noise_in=0.01, rot_noise_deg=0.1)
PROTOCOL = dict(planners=["AP", "MLS", "Voting", "QMDP"], max_actions=10, reward_offset=1, gamma=0.9,
                q_method="qlearning", depth_limit=10)
A = world_from_dict("A", WORLDS["A"])


@pytest.fixture(scope="module")
def quantized(tmp_path_factory):
    """A 120-step World A trace: MCAP -> ingest -> quantize (12 symbols)."""
    out = nomad_sim.func(world="A", worlds={}, steps=120, seed=4, **ROBOT)
    p = tmp_path_factory.mktemp("nomad") / "a.mcap"
    p.write_bytes(out["log"])
    trace = pl.from_arrow(ingest_source(resolve_source(p), NOMAD_MAPPING).trace)
    q = quantize.func(trace, columns=["ir*"], n_symbols=12, n_init=4, seed=1, scaling="none", max_iter=300, tol=1e-4)
    return trace, q, out["truth"]


def test_quantizer_is_deterministic_and_a_stored_codebook_equals_the_fit(quantized):
    trace, q, _ = quantized
    again = quantize.func(trace, columns=["ir*"], n_symbols=12, n_init=4, seed=1, scaling="none", max_iter=300,
                          tol=1e-4)
    assert again["codebook"].equals(q["codebook"])
    assert np.array_equal(pl.DataFrame(again["trace"])["obs"].to_numpy(), pl.DataFrame(q["trace"])["obs"].to_numpy())
    cb_table = pl.from_arrow(q["codebook"])
    applied = apply_codebook.func(trace, cb_table)["trace"]
    assert np.array_equal(pl.DataFrame(applied)["obs"].to_numpy(), pl.DataFrame(q["trace"])["obs"].to_numpy())
    # live readings one at a time, through the stored codebook: the same symbols, no refitting
    cb = Codebook.from_table(cb_table)
    X = trace.select([f"ir{i:02d}" for i in range(16)]).to_numpy()
    assert [int(cb.transform(x)) for x in X[:30]] == pl.DataFrame(q["trace"])["obs"].to_list()[:30]
    # every step gets the nearest centre (an independent check of the mapping)
    d = ((X[:, None, :] - cb.centers[None]) ** 2).sum(-1)
    assert np.array_equal(d.argmin(axis=1), pl.DataFrame(q["trace"])["obs"].to_numpy())
    other = KMeansQuantizer(12, n_init=4, seed=2).fit(X)
    assert other.codebook_.centers.shape == (12, 16)


def test_quantize_smtc_plan_end_to_end(quantized):
    trace, q, truth = quantized
    qt = pl.DataFrame(q["trace"])
    learned = smtc_stage.func(qt, k=12, variant="cbf", method="fast", smoothing=0.0)
    cb = pl.from_arrow(q["codebook"])
    runs = nomad_evaluate.func([Item({"variant": "cbf"}, pl.from_arrow(learned["model"]))], cb,
                               learner="smtc_{variant}", world="A", worlds={}, trial=0, seed=0, **PROTOCOL, **ROBOT)
    runs = pl.DataFrame(runs["runs"])
    assert runs.height == 4 * 12 and set(runs["learner"]) == {"smtc_cbf"}
    got = runs.filter(pl.col("actions").is_not_null())
    assert (got["actions"] <= 10).all()
    np.testing.assert_allclose(got["reward"].to_numpy(), 0.9 ** (got["actions"].to_numpy() + 1))
    assert runs.filter(pl.col("actions").is_null())["reward"].sum() == 0
    goal = runs.filter(pl.col("start") == A.goal_state)
    assert goal["actions"].to_list() == [0] * 4


def shortest_actions(world) -> list[int]:
    """Breadth-first distances to the goal over the noise-free successor table (independent of the planners)."""
    S = world.n_states
    prev: list[list[int]] = [[] for _ in range(S)]
    for a in (FORWARD, LEFT, RIGHT):
        for s in range(S):
            prev[int(world.next_state[a, s])].append(s)
    dist = [-1] * S
    dist[world.goal_state] = 0
    queue = deque([world.goal_state])
    while queue:
        t = queue.popleft()
        for s in prev[t]:
            if dist[s] < 0:
                dist[s] = dist[t] + 1
                queue.append(s)
    return dist


def test_baselines_true_row_is_the_shortest_path_and_the_report(quantized):
    trace, q, truth = quantized
    out = nomad_baselines.func(pl.DataFrame(q["trace"]), pl.from_arrow(q["codebook"]), world="A", worlds={}, k=12,
                               random_runs=3, trial=0, seed=0, **PROTOCOL, **ROBOT)
    runs = pl.DataFrame(out["runs"])
    dist = shortest_actions(A)
    assert sorted(dist) == [0, 1, 1, 2, 3, 4, 4, 4, 5, 5, 5, 6]
    for p in PROTOCOL["planners"]:
        got = runs.filter((pl.col("learner") == "true") & (pl.col("planner") == p)).sort("start")
        assert got["actions"].to_list() == dist, p
    assert runs.filter(pl.col("learner") == "random")["run"].unique().sort().to_list() == [0, 1, 2]
    assert set(runs.filter(pl.col("learner") == "uninformed")["planner"]) == set(PROTOCOL["planners"])
    assert set(runs.filter(pl.col("learner") == "percept_as_state")["planner"]) == set(PROTOCOL["planners"])
    # the report over two "trials" (the same rows relabelled), with the thesis's rows beside ours
    items = [Item({"trial": t}, runs.with_columns(pl.lit(t, pl.Int32).alias("trial"))) for t in (0, 1)]
    rep = nomad_table.func(baselines=items, table_trials=2, max_actions=10, world="A", worlds={},
                           quantized=[Item({"trial": 0}, pl.DataFrame(q["trace"]))], truth=[Item({"trial": 0}, truth)],
                           **ROBOT)
    md = rep["table"]
    assert "| True | **0.65 ± 0.00" in md and "| *thesis* | *0.65 ± 0.00 / +32.88*" in md
    true_mean = float(np.mean(0.9 ** (np.array(dist) + 1)))
    row = pl.DataFrame(rep["summary"]).filter((pl.col("learner") == "true") & (pl.col("planner") == "AP"))
    assert row["mean"][0] == pytest.approx(true_mean) and row["thesis_mean"][0] == 0.65
    assert f"| True (AP; all planners alike) | {true_mean:.3f}" in md
    assert f"{float(np.mean(0.9 ** np.array(dist))):.3f} ± 0.000 | 0.650" in md   # the 0.9^a reading
    assert "shortest paths give 0.718 under `0.9^a` and 0.646 under `0.9^(a+1)`" in md


def test_another_source_is_quantized_by_config_alone(tmp_path, capsys):
    """The wall-follower's three IR columns -> quantize -> SMTC, with no code: only a config."""
    from statemerge.stages.wallfollow_sim import WALLFOLLOW_MAPPING

    mapping = "\n".join(f"continuous.{k} = {{ topic = \"{v['topic']}\", field = \"range\" }}"
                        for k, v in WALLFOLLOW_MAPPING["continuous"].items())
    (tmp_path / "pipeline.toml").write_text(textwrap.dedent("""
        [pipeline]
        registry = ["statemerge.registry"]
        [sources.wf]
        action = { topic = "/action", field = "label" }
        """) + mapping + textwrap.dedent("""
        [experiments.wf.nodes.sim]
        stage = "wallfollow_sim"
        params = { world = "office3", speed = "v13", steps = 150, seed = 1 }
        [experiments.wf.nodes.ingest]
        stage = "ingest"
        params = { mapping = "@sources.wf" }
        [experiments.wf.nodes.quantize]
        stage = "quantize"
        params = { columns = ["ir*"], n_symbols = 5, n_init = 2, seed = 0, scaling = "standard" }
        [experiments.wf.nodes.smtc]
        stage = "smtc"
        inputs = { trace = "quantize.trace" }
        params = { k = 6 }
        """))
    with pytest.raises(SystemExit) as exc:
        main(["--config", str(tmp_path / "pipeline.toml"), "--store", str(tmp_path / "s"), "run", "wf", "-q",
              "--executor", "serial"])
    assert exc.value.code in (0, None), capsys.readouterr()
    cb = pl.read_parquet(next((tmp_path / "s").glob("quantize/*/codebook.parquet")))
    assert sorted(set(cb["column"])) == ["ir1", "ir2", "ir3"] and cb["symbol"].max() == 4
    tr = pl.read_parquet(next((tmp_path / "s").glob("quantize/*/trace.parquet")))
    assert tr["obs"].null_count() == 0 and set(tr["obs"].unique()) <= set(range(5))
    assert next((tmp_path / "s").glob("smtc/*/model.parquet")).exists()


def test_exploration_is_deterministic_and_uses_every_action():
    a, b = explore(A, 150, seed=7), explore(A, 150, seed=7)
    assert np.array_equal(a.ir, b.ir) and np.array_equal(a.action, b.action)
    assert set(a.action.tolist()) == {0, 1, 2}
    assert not np.array_equal(a.ir, explore(A, 150, seed=8).ir)


def test_labels_per_pose_and_poses_per_label_on_a_hand_made_trace():
    from statemerge.stages.nomad_aliasing import nomad_aliasing

    B = world_from_dict("B", WORLDS["B"])
    states = [0, 0, 1, 1, 2, 1, 3]
    obs = [5, 5, 6, 5, 5, 6, 7]
    n = len(states)
    key = {"episode": [0] * n, "step": list(range(n)), "t_ns": list(range(n))}
    trace = pl.DataFrame({**key, "action": ["forward"] * n, "obs": obs, "reward": [None] * n},
                         schema_overrides={"episode": pl.Int32, "step": pl.Int32, "obs": pl.Int32,
                                           "reward": pl.Float64})
    truth = pl.DataFrame({**key, "state": states}, schema_overrides={"episode": pl.Int32, "step": pl.Int32,
                                                                       "state": pl.Int32})
    out = nomad_aliasing.func([Item({"symbols": 8}, trace)], [Item({}, truth)], world="B", worlds={},
                              plot_symbols=8, **ROBOT)
    poses = pl.DataFrame(out["poses"]).sort("state")
    assert poses["state"].to_list() == [0, 1, 2, 3]
    assert poses["n_labels"].to_list() == [1, 2, 1, 1]
    assert poses["labels"].to_list() == ["5", "6,5", "5", "7"]          # most frequent first
    assert poses["top_share"].to_list() == pytest.approx([1.0, 2 / 3, 1.0, 1.0])
    assert poses["poses_of_top"].to_list() == [2, 1, 2, 1]               # label 5 is the usual label of 0 and 2
    assert poses["pose"][0] == B.labels[0]
    # 1 of 4 poses with two labels; 6 of 7 steps got their usual label; label 5 at 3 poses, 6 and 7 at one each
    assert "| 8 | 4 | 25% | 86% | 1.67 | 3 | 1 | 1.33 |" in out["table"]
