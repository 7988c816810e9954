"""Chapter 4: the two-state sources through MCAP and ingest, the policy check, the learner stages, the report."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from conftest import REPO
from statemerge.algorithms.planners import q_values
from statemerge.algorithms.pomdp import POMDP
from statemerge.algorithms.value_iteration import greedy_policy, value_iteration_q
from statemerge.datasets.chapter4 import CORRECT_POLICY, GAUSSIAN_MAPPING, two_state_model
from statemerge.pipeline import InputError, Item, ParamError
from statemerge.stages.chapter4_bw_sga import chapter4_bw_sga
from statemerge.stages.chapter4_gaussian_bw import chapter4_gaussian_bw
from statemerge.stages.chapter4_gaussian_world import chapter4_gaussian_world
from statemerge.stages.chapter4_report import chapter4_report
from statemerge.stages.chapter4_two_state import chapter4_two_state
from statemerge.stages.ingest import ingest

SOURCES = tomllib.loads((REPO / "experiments" / "chapter4.toml").read_text())["sources"]


def _ingest(log: bytes, mapping: dict, tmp_path: Path) -> pl.DataFrame:
    p = tmp_path / f"log{len(list(tmp_path.iterdir()))}.mcap"
    p.write_bytes(log)
    tr = ingest.func(p, mapping=mapping, align="hold", tolerance_ms=50.0, recover=False)["trace"]
    return pl.from_arrow(tr) if not isinstance(tr, pl.DataFrame) else tr


def _two_state(tmp_path: Path, world: str = "pomdp", steps: int = 500, obs_noise: float = 0.01, seed: int = 0):
    out = chapter4_two_state.func(world=world, steps=steps, trans_noise=0.01, obs_noise=obs_noise, seed=seed,
                                  period_ms=1000)
    return _ingest(out["log"], SOURCES["chapter4_discrete"], tmp_path), pl.DataFrame(out["truth"])


def test_two_state_source_frequencies_through_mcap(tmp_path):
    trace, truth = _two_state(tmp_path, steps=6000, obs_noise=0.2, seed=3)
    assert trace.height == 6000 and trace["action"][-1] is None and "state" not in trace.columns
    s, o = truth["state"].to_numpy(), trace["obs"].to_numpy()
    a = trace["action"].cast(pl.String).to_list()
    # P(o1 | s1) = P(o2 | s2) = 0.8 and a2 switches / a1 keeps with 0.99, within 4 standard errors
    for st, sym in ((0, 1), (1, 2)):
        p = np.mean(o[s == st] == sym)
        assert abs(p - 0.8) < 4 * np.sqrt(0.8 * 0.2 / np.sum(s == st))
    keep = np.array([a[t] == "a1" for t in range(5999)])
    same = s[1:] == s[:-1]
    assert np.mean(same[keep]) > 0.975 and np.mean(same[~keep]) < 0.025
    hmm, htruth = _two_state(tmp_path, world="hmm", steps=300)
    assert set(hmm["action"].drop_nulls().cast(pl.String)) == {"a1"}
    assert np.mean(np.diff(htruth["state"].to_numpy()) != 0) > 0.95  # the HMM alternates


def test_gaussian_source_through_mcap(tmp_path):
    assert SOURCES["chapter4_gaussian"] == GAUSSIAN_MAPPING
    out = chapter4_gaussian_world.func(steps=2000, success=0.9, variance=1.0, seed=1, period_ms=1000)
    trace = _ingest(out["log"], GAUSSIAN_MAPPING, tmp_path)
    s = pl.DataFrame(out["truth"])["state"].to_numpy()
    assert trace["obs"].null_count() == trace.height and {"x1", "x2"} <= set(trace.columns)
    np.testing.assert_array_equal(trace["reward"].to_numpy(), s.astype(float))
    x = trace.select("x1", "x2").to_numpy()
    np.testing.assert_allclose(x[s == 0].mean(axis=0), [10, 5], atol=0.15)
    np.testing.assert_allclose(x[s == 1].mean(axis=0), [5, 10], atol=0.15)
    np.testing.assert_allclose(x[s == 0].var(axis=0), [1, 1], atol=0.2)


def test_value_iteration_matches_planners_q_values():
    rng = np.random.default_rng(0)
    for _ in range(5):
        A, S = 3, 4
        T = rng.random((A, S, S))
        T /= T.sum(axis=2, keepdims=True)
        R = rng.normal(size=S)
        m = POMDP(T=T, E=np.full((S, 1), 1.0), pi=np.full(S, 1 / S))
        ref = q_values(m, R, method="value_iteration", gamma=0.8, max_iter=37, tol=0.0)
        np.testing.assert_allclose(value_iteration_q(T, R, 0.8, 37), ref, rtol=1e-12, atol=1e-12)
    assert list(greedy_policy(np.array([[1.0, 1.0], [0.0, 2.0]]))) == [-1, 1]


@pytest.mark.parametrize("obs_noise", [0.01, 0.2])
def test_true_models_have_the_thesis_policy(obs_noise):
    m = two_state_model("pomdp", 0.01, obs_noise)
    pol = greedy_policy(value_iteration_q(m.T, np.array([0.0, 100.0]), 0.9, 100))
    assert [m.action_labels[a] for a in pol] == list(CORRECT_POLICY)


def test_bw_sga_stage(tmp_path):
    trace, _ = _two_state(tmp_path, steps=300, obs_noise=0.2, seed=2)
    c = chapter4_bw_sga.func(trace, obs_noise=0.2, eta=0.03, iterations=20, seed=5, utility=[0.0, 100.0], gamma=0.9,
                             vi_steps=100)["convergence"]
    T0 = {ln: c.filter((pl.col("learner") == ln) & (pl.col("iteration") == 0) & (pl.col("kind") == "T"))["value"]
          for ln in ("bw", "sga")}
    assert T0["bw"].to_list() == T0["sga"].to_list()  # the same initialisation
    for ln in ("bw", "sga"):
        ll = c.filter((pl.col("learner") == ln) & (pl.col("kind") == "loglik")).sort("iteration")["value"].to_numpy()
        assert len(ll) == 21 and np.all(np.diff(ll) >= -1e-9)
        assert c.filter((pl.col("learner") == ln) & (pl.col("kind") == "Q")).height == 21 * 4
    bad = trace.with_columns(pl.when(pl.col("step") == 4).then(3).otherwise(pl.col("obs")).alias("obs"))
    with pytest.raises(InputError, match="percepts 1 and 2"):
        chapter4_bw_sga.func(bad, obs_noise=0.2, eta=0.03, iterations=2, seed=0, utility=[0.0, 100.0], gamma=0.9,
                             vi_steps=10)
    gap = trace.with_columns(pl.when(pl.col("step") == 9).then(None).otherwise(pl.col("action")).alias("action"))
    with pytest.raises(InputError, match="no action at episode 0, step 9"):
        chapter4_bw_sga.func(gap, obs_noise=0.2, eta=0.03, iterations=2, seed=0, utility=[0.0, 100.0], gamma=0.9,
                             vi_steps=10)


def test_gaussian_bw_stage(tmp_path):
    out = chapter4_gaussian_world.func(steps=200, success=0.9, variance=1.0, seed=4, period_ms=1000)
    trace = _ingest(out["log"], GAUSSIAN_MAPPING, tmp_path)
    params = {"columns": ["reward", "x1", "x2"], "variance": 1.0, "init": "kmeans", "k": 2, "iterations": 15,
              "seed": 0, "utility_column": "reward", "gamma": 0.7, "vi_steps": 20}
    c = chapter4_gaussian_bw.func(trace, **params)["convergence"]
    means = c.filter((pl.col("kind") == "mean") & (pl.col("iteration") == 15)).sort(["i", "j"])["value"].to_numpy()
    got = means.reshape(2, 3)
    got = got[np.argsort(got[:, 0])]
    np.testing.assert_allclose(got, [[0, 10, 5], [1, 5, 10]], atol=0.3)
    assert set(c.filter(pl.col("kind") == "var")["value"].to_list()) == {1.0}
    ll = c.filter(pl.col("kind") == "loglik").sort("iteration")["value"].to_numpy()
    assert np.all(np.diff(ll) >= -1e-9)
    with pytest.raises(ParamError, match="'utility_column'"):
        chapter4_gaussian_bw.func(trace, **{**params, "utility_column": "x3"})


def test_report_on_a_small_real_run(tmp_path):
    """Real sources, ingest and learners for 2 seeds; the report's figures agree with its per-run rows."""
    hmm = {"name": "hmm", "trans_noise": 0.01, "obs_noise": 0.01}
    ins: dict[str, list[Item]] = {k: [] for k in ("compare", "compare_trace", "compare_truth", "policy",
                                                  "policy_trace", "policy_truth", "gauss", "gauss_trace",
                                                  "gauss_truth")}
    common = {"iterations": 40, "utility": [0.0, 100.0], "gamma": 0.9, "vi_steps": 100}
    for seed in range(2):
        tr, truth = _two_state(tmp_path, world="hmm", seed=seed)
        ins["compare_trace"].append(Item({"hmm": hmm, "seed": seed}, tr))
        ins["compare_truth"].append(Item({"hmm": hmm, "seed": seed}, truth))
        for eta in (0.01, 0.3):
            c = chapter4_bw_sga.func(tr, obs_noise=0.01, eta=eta, seed=seed, **common)["convergence"]
            ins["compare"].append(Item({"hmm": hmm, "eta": eta, "seed": seed}, c))
        for on in (0.01, 0.2):
            pomdp = {"name": f"obs {on:g}", "trans_noise": 0.01, "obs_noise": on}
            tr, truth = _two_state(tmp_path, obs_noise=on, seed=seed)
            ins["policy_trace"].append(Item({"pomdp": pomdp, "seed": seed}, tr))
            ins["policy_truth"].append(Item({"pomdp": pomdp, "seed": seed}, truth))
            c = chapter4_bw_sga.func(tr, obs_noise=on, eta=0.03, seed=seed, **common)["convergence"]
            ins["policy"].append(Item({"pomdp": pomdp, "seed": seed}, c))
        gauss = {"name": "50 cases", "steps": 50, "success": 0.9, "variance": 1.0}
        out = chapter4_gaussian_world.func(steps=50, success=0.9, variance=1.0, seed=seed, period_ms=1000)
        tr = _ingest(out["log"], GAUSSIAN_MAPPING, tmp_path)
        ins["gauss_trace"].append(Item({"gauss": gauss, "seed": seed}, tr))
        ins["gauss_truth"].append(Item({"gauss": gauss, "seed": seed}, pl.DataFrame(out["truth"])))
        for init in ("random", "kmeans"):
            c = chapter4_gaussian_bw.func(tr, columns=["reward", "x1", "x2"], variance=1.0, init=init, k=2,
                                          iterations=12, seed=seed, utility_column="reward", gamma=0.7,
                                          vi_steps=20)["convergence"]
            ins["gauss"].append(Item({"gauss": gauss, "init": init, "seed": seed}, c))
    res = chapter4_report.func(**ins)
    runs, summary = res["runs"], res["summary"]

    def metric(part: str, setting: str, name: str) -> np.ndarray:
        return runs.filter((pl.col("part") == part) & (pl.col("setting") == setting)
                           & (pl.col("metric") == name)).sort("seed")["value"].to_numpy()

    per_eta = {t["eta"]: t for t in summary["bw_vs_sga"]["per_eta"]}
    for eta, t in per_eta.items():
        gaps = metric("bw_vs_sga", f"hmm eta={eta:g}", "gap_at_bw_convergence")
        assert t["at_bw_convergence"]["bw_higher"] == pytest.approx(np.mean(gaps > 1e-6))
        assert t["sga_decreased"] == int(metric("bw_vs_sga", f"hmm eta={eta:g}", "sga_decreased").sum())
    stable = [e for e, t in per_eta.items() if t["sga_decreased"] == 0 and t["sga_stopped"] == 0]
    assert summary["bw_vs_sga"]["eta"] == (max(stable) if stable else min(per_eta))
    for name, g in summary["policy_recovery"].items():
        first = metric("policy", f"{name} bw", "policy_first_correct")
        assert g["bw_first"]["median"] == pytest.approx(np.median(first[~np.isnan(first)]))
        assert np.all((first >= 1) & (first <= 40))
    # the log-likelihoods the report puts next to the learned ones are the true models' (independent recomputation)
    ll_true = metric("bw_vs_sga", "hmm eta=0.01", "loglik_true")
    assert np.all(ll_true < metric("bw_vs_sga", "hmm eta=0.01", "loglik_bw_final") + 1e-6)
    g = summary["gaussian"]["50 cases, kmeans"]
    assert g["n"] == 2 and g["counted_err"]["n"] == 2
    assert "## Departures from the thesis" in res["report"] and "Baum-Welch" in res["report"]
    assert summary["gaussian_point"]["verdict"]


def test_report_rebuilds_the_true_model_from_the_truth_table(tmp_path):
    """The true model comes from the source's truth table, not from sweep labels; a table without it is refused."""
    from statemerge.stages.chapter4_report import _example

    ins, _ = _example()
    ins["policy_truth"] = [Item(it.coords, it.value.drop("obs_noise")) for it in ins["policy_truth"]]
    with pytest.raises(InputError, match="constant column 'obs_noise'"):
        chapter4_report.func(**ins)
    out = chapter4_two_state.func(world="pomdp", steps=30, trans_noise=0.05, obs_noise=0.3, seed=0, period_ms=1000)
    truth = pl.DataFrame(out["truth"])
    assert truth["trans_noise"].unique().to_list() == [0.05] and truth["obs_noise"].unique().to_list() == [0.3]
