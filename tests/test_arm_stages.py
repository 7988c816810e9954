"""The arm's trace source, closed loop and MDP stages: logs, truth separation, timing, bad params."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from mcap.reader import make_reader

from conftest import run_cli
from statemerge.algorithms.avg_reward import policy_intervals
from statemerge.algorithms.features import FeatureSpec
from statemerge.algorithms.quantize import KMeansQuantizer
from statemerge.datasets import pendulum as P
from statemerge.datasets.mapping import ingest_source
from statemerge.datasets.mcap_io import resolve_source
from statemerge.pipeline import ParamError
from statemerge.pipeline.params import validate_params
from statemerge.stages.arm_mdp import arm_mdp
from statemerge.stages.arm_sim import ARM_MAPPING, arm_sim

SIM = {p.name: p.default for p in P.sim_params()}


def _sim(revs: int = 12, seed: int = 3, **kw: object) -> dict:
    return arm_sim.func(revolutions=revs, schedule="a^4 b^k", k_range=[2, 3], method="rk4", seed=seed,
                        **{**SIM, **kw})


def test_log_ingests_to_one_row_per_revolution_and_truth_stays_out_of_it(tmp_path: Path) -> None:
    out = _sim()
    p = tmp_path / "arm.mcap"
    p.write_bytes(out["log"])
    with open(p, "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert topics == {"/camera/blobs", "/action", "/arm/command"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = ingest_source(resolve_source(p), ARM_MAPPING)
    t = pl.from_arrow(res.trace)
    assert t.height == 13                                         # 12 commands + the final null
    assert t["action"].cast(pl.String).to_list() == list("aaaabbaaaabb") + [None]
    assert {f"dx_{i:02d}" for i in range(20)} <= set(t.columns) and "camera_frames" in t.columns
    assert t["camera_frames"].max() <= 20
    H0 = np.hypot(t.select("^dx_.*$").to_numpy()[0], t.select("^dy_.*$").to_numpy()[0])
    assert np.nanmax(H0) < 5                                       # row 0: the resting ball
    truth = out["truth"]
    assert truth.height == 13 and truth["t_ns"].to_list() == t["t_ns"].to_list()
    assert truth["h_mean_mm"][0] == 0.0 and truth["h_mean_mm"].max() > 50
    assert _sim()["log"] == out["log"]                           # deterministic bytes


def test_frame_timing_jitter_delays_and_drops() -> None:
    tm = P.TimingParams(delay_prob=0.05, drop_prob=0.05)
    env = P.ArmEnv([4], timing=tm)
    revs = [env.step(0.05) for _ in range(20)]
    t = np.concatenate([r.t_ns[0][r.valid[0]] for r in revs])
    assert np.all(np.diff(t) > 0)
    d = np.diff(t) / 1e6
    assert np.median(d) == pytest.approx(40.0, abs=1.0) and d.max() > 45    # 25 Hz, with stalls
    lengths = np.array([r.t_end_ns[0] - r.t_start_ns[0] for r in revs]) / 1e6
    assert lengths.min() == pytest.approx(800.0, abs=1e-6) and lengths.max() > 805
    assert sum((~r.valid).sum() for r in revs) > 0
    for r in revs:                                                  # frames lie between the commands
        v = r.t_ns[0][r.valid[0]]
        assert v.min() > r.t_start_ns[0] and v.max() < r.t_end_ns[0]


def test_an_arm_does_not_depend_on_its_batch() -> None:
    a = P.ArmEnv([5, 7])
    b = P.ArmEnv([7])
    for r in (0.05, 0.05, 0.0, 0.03):
        ra, rb = a.step(r), b.step(r)
        assert np.array_equal(ra.dx[1], rb.dx[0], equal_nan=True)


def test_bad_params_are_param_errors() -> None:
    with pytest.raises(ParamError, match="'radius_mm' must be float >= 0"):
        validate_params("arm_sim", arm_sim.params, {"radius_mm": -5.0})
    with pytest.raises(ParamError, match="frame_hz.*leaves no frame in a revolution"):
        _sim(3, frame_hz=1.0)
    with pytest.raises(ParamError, match="parameter 'dt' = 0.8 s exceeds the frame interval"):
        _sim(3, dt=0.8)
    from statemerge.stages.arm_dynamics import arm_dynamics
    with pytest.raises(ParamError, match="stage 'arm_dynamics': parameter 'dt' = 0.8: the RK4 integration diverged"):
        arm_dynamics.func(l_mm=215.0, delta=1.6, g=9.81, omega_hz=1.25, dt=0.8, grid_r_mm=[50.0, 50.0, 1.0],
                          grid_ratio=[1.0, 1.0, 1.0], settle=2, attractor_s=1.0)


def test_bad_params_exit_2_through_the_cli(tmp_path: Path) -> None:
    (tmp_path / "pipeline.toml").write_text(
        '[pipeline]\nregistry = ["statemerge.registry"]\n\n[experiments.t]\ndescription = "bad arm params"\n\n'
        '[experiments.t.nodes.sim]\nstage = "arm_sim"\nparams = { revolutions = 3 }\n\n'
        '[experiments.t.nodes.dyn]\nstage = "arm_dynamics"\nparams = { grid_r_mm = [50.0, 50.0, 1.0], '
        'grid_ratio = [1.0, 1.0, 1.0], settle = 2, attractor_s = 1.0 }\n')
    # one runtime case through the CLI (the others are ParamErrors in-process, above: the CLI exits 2 on any)
    for setting, needle in (("dyn.dt=0.8", "diverged"),):
        p = run_cli(tmp_path, "run", f"t:{setting.split('.')[0]}", "--set", setting, check=False)
        assert p.returncode == 2, p.stderr
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0] and "Traceback" not in p.stderr
    assert not (tmp_path / "artifacts" / "arm_sim").exists() and not (tmp_path / "artifacts" / "arm_dynamics").exists()


def test_interval_form_of_a_1d_policy_equals_the_cluster_policy() -> None:
    rng = np.random.default_rng(0)
    H = np.r_[rng.uniform(0, 30, 200), 2.0][:, None]
    q = KMeansQuantizer(6, n_init=3, seed=0).fit(H, ["H_mean"])
    act = np.array([0, 1, 0, 1, 1, 0])
    radius = tuple(0.05 if a == 0 else 0.0 for a in act)
    spec = FeatureSpec(("dx", "dy"), 20, 0, 1, ("H_mean",))
    cluster = P.ClusterPolicy(name="c", kind="learned", spec=spec, codebook=q.codebook_, radius_of_state=radius)
    centers = q.codebook_.centers[:, 0]
    iv = tuple((lo, hi, 0.05 if a == 0 else 0.0) for lo, hi, a in policy_intervals(centers, act))
    interval = P.IntervalPolicy(name="i", kind="learned", intervals=iv)
    res = P.run_closed_loop([cluster, interval], [1, 2], 60)
    assert np.array_equal(res.radius_mm[0], res.radius_mm[1])


def test_mdp_counts_transitions_per_action() -> None:
    s = [0, 1, 2, 1, 0, 1, 2, 2]
    a = ["a", "a", "b", "b", "a", "a", "b", None]
    h = [1.0, 10.0, 20.0, 12.0, 2.0, 11.0, 21.0, 15.0]
    tr = pl.DataFrame({"episode": [0] * 8, "step": list(range(8)), "t_ns": list(range(8)), "action": a, "obs": s,
                       "reward": [None] * 8, "H_mean": h},
                      schema_overrides={"episode": pl.Int32, "step": pl.Int32, "obs": pl.Int32, "reward": pl.Float64})
    out = arm_mdp.func(tr, height="H_mean", costs={"a": 50.0, "b": 0.0})
    from statemerge.algorithms.pomdp import from_table
    m = from_table(out["model"])
    assert m.T[0, 0, 1] == 1.0 and m.T[0, 1].tolist() == [0.0, 0.0, 1.0]     # a: 0->1 twice, 1->2 twice
    assert m.T[1, 2].tolist() == [0.0, 0.5, 0.5] and m.T[1, 1, 0] == 1.0    # b: 2->1, 2->2; 1->0
    st = out["states"]
    row = st.filter((pl.col("state") == 2) & (pl.col("action") == "b")).row(0, named=True)
    assert row["n"] == 2 and row["h_next"] == pytest.approx((12.0 + 15.0) / 2) and row["cost"] == 0.0
    assert st.filter(pl.col("state") == 0)["h_state"][0] == pytest.approx(1.5)
    with pytest.raises(ParamError, match="no cost for action 'b'"):
        arm_mdp.func(tr, height="H_mean", costs={"a": 50.0})




def test_the_config_mapping_is_the_simulators() -> None:
    import tomllib

    from conftest import REPO

    cfg = tomllib.loads((REPO / "experiments" / "arm.toml").read_text())
    src = {k: v for k, v in cfg["sources"]["arm"].items() if k != "description"}
    assert src == ARM_MAPPING
    world = cfg["worlds"]["arm"]["default"]
    assert {k: SIM[k] for k in world} == world        # the experiment runs the simulator's defaults
