"""Report stage: thesis Chapter 4 (4.3, 4.4) from the learners' convergence traces, next to the truth.

Gathers every run of ``chapter4_bw_sga`` (the HMM over SGA learning rates; the POMDP at two noise
levels) and of ``chapter4_gaussian_bw``, with the traces and the true states of their sources. The
true models are rebuilt from the parameters each source wrote into its truth table. It computes:

* **BW against SGA** (HMM): per learning rate, on how many seeds BW's log-likelihood is higher than
  SGA's from the same data and initialisation -- after the number of iterations BW needs to converge
  (gain < 1e-4 nats, the learners' default tolerance), after 50 and after all iterations -- and on how
  many SGA ever lost likelihood. The headline rate is the largest one at which SGA never did.
* **Policy recovery** (POMDP): after each BW iteration, the greedy policy of the recorded value
  iteration; the first iteration at which it is the correct one, over the seeds (median, spread),
  next to the thesis's 1 (1% noise) and 7 (20% observation noise), and how often the random
  initial model already had it.
* **4.4**: learned log-likelihood against the true model's (the truth's parameters in the learner's
  family), learned transitions and means against the truth and against counting the true states of
  the same trace (the data's own ceiling), after 10 iterations and at the end, for both initialisations
  and every trace length; and the Q-values after 10 iterations.

Outputs: ``report`` (Markdown: every table, the thesis's figures beside ours, the departures),
``runs`` (RUNS: every per-run figure), ``summary`` (JSON: the must-show figures), and the figures
``fig4_1`` .. ``fig4_4`` (as the thesis's Figs. 4.1-4.4), ``fig_policy`` (policy-recovery iterations
over seeds) and ``fig_errors`` (transition error against trace length: BW and the counting ceiling).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import polars as pl
from scipy.optimize import linear_sum_assignment

from statemerge.algorithms.baum_welch import GaussianEmission, log_likelihood
from statemerge.algorithms.pomdp import POMDP
from statemerge.algorithms.trace import Trace
from statemerge.algorithms.value_iteration import value_iteration_q
from statemerge.datasets.chapter4 import CORRECT_POLICY, gaussian_world, two_state_model
from statemerge.departures import for_experiment, render_markdown
from statemerge.pipeline import Figure, Input, InputError, Item, Json, Table, Text, stage
from statemerge.schemas.chapter4 import CONVERGENCE, RUNS
from statemerge.schemas.trace import TRACE, TRUTH
from statemerge.stages._shared import read_trace

#: The thesis's policy-recovery iterations (4.3), by observation noise.
THESIS_POLICY_ITERATION = {0.01: 1, 0.2: 7}
BW_TOL = 1e-4      # nats: the learners' default convergence tolerance
TIE = 1e-6         # nats: |BW - SGA| below this is a tie
LOWER_MAX = 1e-3   # nats: a run ending this far below the other initialisation's result is at a lower maximum
TRUE_MEANS = {"reward": (0.0, 1.0), "x1": (10.0, 5.0), "x2": (5.0, 10.0)}  # per state s1, s2 (thesis 4.4)



# ------------------------------------------------------------------------------------------------
# Reading the gathered inputs
# ------------------------------------------------------------------------------------------------
def _name(v: Any) -> Any:
    return v.get("name", v) if isinstance(v, dict) else v


def _key(coords: dict[str, Any], drop: Sequence[str] = ()) -> tuple:
    return tuple((k, str(_name(v))) for k, v in sorted(coords.items()) if k not in drop)


@dataclass
class Run:
    """One learner's trajectory: ll (M+1,), T (M+1, A, K, K), optional Q (M+1, K, A), means/var (M+1, K, D)."""

    ll: np.ndarray
    T: np.ndarray
    action_labels: list[str]
    Q: np.ndarray | None = None
    R: np.ndarray | None = None
    means: np.ndarray | None = None
    var: np.ndarray | None = None
    columns: list[str] = field(default_factory=list)

    @property
    def last(self) -> int:
        return len(self.ll) - 1

    def at(self, m: int) -> int:
        """Index of iteration m, or the last one if the run stopped before m."""
        return min(int(m), self.last)


def _runs(df: pl.DataFrame) -> dict[str, Run]:
    """The trajectories of every learner of one CONVERGENCE table."""
    out: dict[str, Run] = {}
    for learner in sorted(df["learner"].unique().to_list()):
        sub = df.filter(pl.col("learner") == learner)
        parts = sub.partition_by("kind", as_dict=True)

        def get(kind: str, parts: dict = parts) -> pl.DataFrame | None:
            return parts.get((kind,))

        ll_df = get("loglik")
        if ll_df is None:
            raise InputError(f"convergence: learner '{learner}' has no loglik rows")
        ll_df = ll_df.sort("iteration")
        ll = ll_df["value"].to_numpy()
        M = len(ll)
        t_df = get("T")
        if t_df is None:
            raise InputError(f"convergence: learner '{learner}' has no transition rows")
        A, K = int(t_df["a"].to_numpy().max()) + 1, int(t_df["i"].to_numpy().max()) + 1
        T = np.full((M, A, K, K), np.nan)
        T[t_df["iteration"].to_numpy(), t_df["a"].to_numpy(), t_df["i"].to_numpy(), t_df["j"].to_numpy()] = \
            t_df["value"].to_numpy()
        labels = {int(a): str(lab) for a, lab in zip(t_df["a"].to_list(), t_df["label"].to_list())}
        run = Run(ll=ll, T=T, action_labels=[labels.get(a, f"a{a + 1}") for a in range(A)])
        q_df = get("Q")
        if q_df is not None:
            run.Q = np.full((M, K, A), np.nan)
            run.Q[q_df["iteration"].to_numpy(), q_df["i"].to_numpy(), q_df["a"].to_numpy()] = q_df["value"].to_numpy()
        r_df = get("R")
        if r_df is not None:
            run.R = np.full((M, K), np.nan)
            run.R[r_df["iteration"].to_numpy(), r_df["i"].to_numpy()] = r_df["value"].to_numpy()
        m_df = get("mean")
        if m_df is not None:
            D = int(m_df["j"].to_numpy().max()) + 1
            cols = {int(j): str(c) for j, c in zip(m_df["j"].to_list(), m_df["label"].to_list())}
            run.columns = [cols[j] for j in range(D)]
            run.means = np.full((M, K, D), np.nan)
            run.means[m_df["iteration"].to_numpy(), m_df["i"].to_numpy(), m_df["j"].to_numpy()] = \
                m_df["value"].to_numpy()
            v_df = get("var")
            if v_df is not None:
                run.var = np.full((M, K, D), np.nan)
                run.var[v_df["iteration"].to_numpy(), v_df["i"].to_numpy(), v_df["j"].to_numpy()] = \
                    v_df["value"].to_numpy()
        out[learner] = run
    return out


def _by_key(items: list[Item] | None, drop: Sequence[str] = ()) -> dict[tuple, Any]:
    return {_key(it.coords, drop): it for it in (items or [])}


def _states(truth: pl.DataFrame, ta: Any) -> np.ndarray:
    """True state of every trace step, in the trace arrays' (episode, step) order."""
    t = pl.DataFrame({"episode": ta.episode, "step": ta.step}).join(
        truth.select(pl.col("episode").cast(pl.Int64), pl.col("step").cast(pl.Int64), "state"),
        on=["episode", "step"], how="left", maintain_order="left")
    if t["state"].null_count():
        raise InputError("truth: some trace steps have no true state")
    return t["state"].to_numpy().astype(np.int64)


def _counted(states: np.ndarray, act: np.ndarray, lengths: np.ndarray, A: int, K: int) -> np.ndarray:
    """Transition frequencies of the true states (the data's own ceiling), (A, K, K); NaN rows unseen."""
    t = Trace(np.zeros(len(act), dtype=np.int64), act, lengths).transitions()
    C = np.zeros((A, K, K))
    np.add.at(C, (act[t], states[t], states[t + 1]), 1.0)
    tot = C.sum(axis=2, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(tot > 0, C / tot, np.nan)


def _model_actions(ta: Any, labels: Sequence[str]) -> np.ndarray:
    """The trace's action indices in the order of ``labels`` (the true model's)."""
    lut = np.array([list(labels).index(lab) if lab in labels else -2 for lab in ta.action_labels] + [-1])
    act = lut[ta.act]  # -1 (no action) maps to the appended -1
    if np.any(act == -2):
        raise InputError(f"trace: actions {list(ta.action_labels)} are not all among the true model's {list(labels)}")
    return act


def _correct(Q: np.ndarray, labels: Sequence[str]) -> np.ndarray:
    """(M,) bool: the greedy policy of every iterate is the correct one (strictly; ties are not)."""
    want = [labels.index(a) for a in CORRECT_POLICY]
    ok = np.ones(Q.shape[0], dtype=bool)
    for s, a in enumerate(want):
        others = np.delete(Q[:, s, :], a, axis=1)
        ok &= np.all(Q[:, s, a][:, None] > others, axis=1)
    return ok


def _first(mask: np.ndarray, start: int = 1) -> int | None:
    idx = np.flatnonzero(mask[start:])
    return int(idx[0]) + start if idx.size else None


def _stays(mask: np.ndarray) -> int | None:
    """First iteration from which mask holds to the end."""
    if not mask[-1]:
        return None
    bad = np.flatnonzero(~mask)
    return int(bad[-1]) + 1 if bad.size else 0


def _converged_at(ll: np.ndarray, tol: float = BW_TOL) -> int:
    gain = np.diff(ll)
    idx = np.flatnonzero(gain < tol)
    return int(idx[0]) + 1 if idx.size else len(ll) - 1


def _stats(x: Sequence[float | None]) -> dict[str, Any]:
    """n, median, quartiles, min, max of the non-null values; 'missing' = how many were null."""
    v = np.array([float(a) for a in x if a is not None and not (isinstance(a, float) and math.isnan(a))])
    out: dict[str, Any] = {"n": len(v), "missing": len(x) - len(v)}
    if len(v):
        q = np.quantile(v, [0.0, 0.25, 0.5, 0.75, 1.0])
        out.update({"min": float(q[0]), "q25": float(q[1]), "median": float(q[2]), "q75": float(q[3]),
                    "max": float(q[4]), "mean": float(v.mean())})
    return out


def _f(v: Any, nd: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, int | np.integer):
        return str(int(v))
    return f"{float(v):.{nd}f}"


def _spread(s: dict[str, Any], nd: int = 1) -> str:
    if not s.get("n"):
        return "-"
    return f"{_f(s['median'], nd)} [{_f(s['q25'], nd)}, {_f(s['q75'], nd)}] ({_f(s['min'], nd)}-{_f(s['max'], nd)})"


def _clean(v: Any) -> Any:
    """JSON-safe: NaN/inf -> None, numpy scalars -> Python."""
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, float | np.floating):
        return float(v) if math.isfinite(v) else None
    return v


class _Rows:
    def __init__(self) -> None:
        self.d: dict[str, list] = {"part": [], "setting": [], "seed": [], "metric": [], "value": []}

    def add(self, part: str, setting: str, seed: int, **metrics: float | int | None) -> None:
        for k, v in metrics.items():
            self.d["part"].append(part)
            self.d["setting"].append(setting)
            self.d["seed"].append(int(seed))
            self.d["metric"].append(k)
            self.d["value"].append(None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v))

    def frame(self) -> pl.DataFrame:
        return pl.DataFrame(self.d, schema={"part": pl.String, "setting": pl.String, "seed": pl.Int32,
                                            "metric": pl.String, "value": pl.Float64})


# ------------------------------------------------------------------------------------------------
# 4.3: BW against SGA, and policy recovery
# ------------------------------------------------------------------------------------------------
def _discrete_case(trace: pl.DataFrame, truth: pl.DataFrame | None, model: POMDP) -> dict[str, Any]:
    ta = read_trace(trace)
    if not set(ta.obs_labels) <= set(model.obs_labels):
        raise InputError(f"trace: percepts {list(ta.obs_labels)} are not the two-state world's {model.obs_labels}")
    obs = np.array([model.obs_labels.index(o) for o in ta.obs_labels])[ta.obs]
    act = _model_actions(ta, model.action_labels)
    out: dict[str, Any] = {"ll_true": log_likelihood(model, obs, act, ta.lengths)}
    if truth is not None and truth.height:
        out["T_counted"] = _counted(_states(truth, ta), act, ta.lengths, model.n_actions, model.n_states)
    return out


def _truth_param(truths: dict[tuple, Item], k: tuple, slot: str, name: str) -> float:
    """A true-model parameter the source wrote as a constant column of its truth table."""
    it = truths.get(k)
    if it is None:
        raise InputError(f"{slot}: no truth table for {dict(k)}")
    df = it.value
    if name not in df.columns or df.height == 0 or df[name].null_count() or df[name].n_unique() != 1:
        raise InputError(f"{slot}: expected a constant column '{name}' (the true model's parameter) in the truth "
                         f"table of {dict(k)}, got columns {df.columns}")
    return float(df[name][0])


def _compare_part(compare: list[Item], traces: dict[tuple, Item], truths: dict[tuple, Item],
                  rows: _Rows) -> dict[str, Any]:
    per_eta: dict[float, list[dict[str, Any]]] = {}
    for it in compare:
        k = _key(it.coords, drop=("eta",))
        m = two_state_model("hmm", _truth_param(truths, k, "compare_truth", "trans_noise"),
                            _truth_param(truths, k, "compare_truth", "obs_noise"))
        tr = traces.get(k)
        if tr is None:
            raise InputError(f"compare_trace: no trace for {dict(k)}")
        case = _discrete_case(tr.value, truths[k].value, m)
        runs = _runs(it.value)
        bw, sg = runs["bw"], runs["sga"]
        m_bw = _converged_at(bw.ll)
        eta = float(it.coords["eta"])
        seed = int(it.coords.get("seed", 0))
        r = {"seed": seed, "eta": eta, "m_bw": m_bw, "bw": bw, "sga": sg, **case,
             "gap_conv": bw.ll[bw.at(m_bw)] - sg.ll[sg.at(m_bw)],
             "gap_50": bw.ll[bw.at(50)] - sg.ll[sg.at(50)],
             "gap_final": bw.ll[bw.last] - sg.ll[sg.last],
             "sga_decreased": bool(np.any(np.diff(sg.ll) < -1e-9)),
             "sga_stopped": sg.last < bw.last}
        per_eta.setdefault(eta, []).append(r)
        rows.add("bw_vs_sga", f"hmm eta={eta:g}", seed, bw_converged_at=m_bw, loglik_true=case["ll_true"],
                 loglik_bw_final=bw.ll[bw.last], loglik_sga_final=sg.ll[sg.last],
                 gap_at_bw_convergence=r["gap_conv"], gap_at_50=r["gap_50"], gap_final=r["gap_final"],
                 sga_decreased=float(r["sga_decreased"]), sga_stopped_early=float(r["sga_stopped"]),
                 bw_p_s2_s1=bw.T[bw.last, 0, 0, 1], bw_p_s2_s2=bw.T[bw.last, 0, 1, 1],
                 sga_p_s2_s1=sg.T[sg.last, 0, 0, 1], sga_p_s2_s2=sg.T[sg.last, 0, 1, 1],
                 sga_p_s2_s1_at_bw_convergence=sg.T[sg.at(m_bw), 0, 0, 1],
                 counted_p_s2_s1=case.get("T_counted", np.full((1, 2, 2), np.nan))[0, 0, 1],
                 counted_p_s2_s2=case.get("T_counted", np.full((1, 2, 2), np.nan))[0, 1, 1])
    table: list[dict[str, Any]] = []
    for eta in sorted(per_eta):
        rs = sorted(per_eta[eta], key=lambda r: r["seed"])
        n = len(rs)

        def frac(key: str, rs: list[dict[str, Any]] = rs) -> dict[str, float]:
            g = np.array([r[key] for r in rs])
            return {"bw_higher": float(np.mean(g > TIE)), "tie": float(np.mean(np.abs(g) <= TIE)),
                    "sga_higher": float(np.mean(g < -TIE)), "median_gap": float(np.median(g))}

        table.append({"eta": eta, "n": n, "at_bw_convergence": frac("gap_conv"), "at_50": frac("gap_50"),
                      "final": frac("gap_final"), "sga_decreased": int(sum(r["sga_decreased"] for r in rs)),
                      "sga_stopped": int(sum(r["sga_stopped"] for r in rs)),
                      "bw_converged_at": _stats([r["m_bw"] for r in rs]), "runs": rs})
    stable = [t for t in table if t["sga_decreased"] == 0 and t["sga_stopped"] == 0]
    chosen = max(stable, key=lambda t: t["eta"]) if stable else (table[0] if table else None)
    return {"table": table, "chosen": chosen}


def _policy_part(policy: list[Item], traces: dict[tuple, Item], truths: dict[tuple, Item],
                 rows: _Rows) -> dict[str, Any]:
    groups: dict[str, dict[str, Any]] = {}
    for it in policy:
        setting = it.coords.get("pomdp", {})
        k = _key(it.coords)
        tn, on = (_truth_param(truths, k, "policy_truth", c) for c in ("trans_noise", "obs_noise"))
        name = str(_name(setting)) if setting else f"obs {on:g}"
        m = two_state_model("pomdp", tn, on)
        if k not in traces:
            raise InputError(f"policy_trace: no trace for {dict(k)}")
        case = _discrete_case(traces[k].value, truths[k].value, m)
        runs = _runs(it.value)
        seed = int(it.coords.get("seed", 0))
        g = groups.setdefault(name, {"obs_noise": on, "trans_noise": tn, "runs": []})
        rec: dict[str, Any] = {"seed": seed, **case, "bw": runs["bw"], "sga": runs.get("sga")}
        for lname, run in runs.items():
            if run.Q is None:
                raise InputError("policy: the runs have no Q-values (a world with one action?)")
            ok = _correct(run.Q, run.action_labels)
            T = run.T[:, [run.action_labels.index(a) for a in m.action_labels]]
            err = np.nanmax(np.abs(T[run.last] - m.T))
            rec[lname + "_correct"] = ok
            rec[lname + "_first"] = _first(ok)
            rec[lname + "_stays"] = _stays(ok)
            rec[lname + "_T_err"] = float(err)
            rows.add("policy", f"{name} {lname}", seed, policy_correct_at_init=float(ok[0]),
                     policy_first_correct=rec[lname + "_first"], policy_stays_correct_from=rec[lname + "_stays"],
                     transition_max_error_final=err, loglik_final=run.ll[run.last], loglik_true=case["ll_true"])
        if "T_counted" in case:
            rec["counted_T_err"] = float(np.nanmax(np.abs(case["T_counted"] - m.T)))
            rows.add("policy", f"{name} counted", seed, transition_max_error_final=rec["counted_T_err"])
        g["runs"].append(rec)
    out = {}
    for name, g in sorted(groups.items(), key=lambda kv: kv[1]["obs_noise"]):
        rs = sorted(g["runs"], key=lambda r: r["seed"])
        out[name] = {
            "obs_noise": g["obs_noise"], "trans_noise": g["trans_noise"], "n": len(rs),
            "thesis": THESIS_POLICY_ITERATION.get(round(g["obs_noise"], 6)),
            "bw_first": _stats([r["bw_first"] for r in rs]), "bw_stays": _stats([r["bw_stays"] for r in rs]),
            "sga_first": _stats([r.get("sga_first") for r in rs]),
            "init_correct": float(np.mean([r["bw_correct"][0] for r in rs])),
            "bw_T_err": _stats([r["bw_T_err"] for r in rs]),
            "counted_T_err": _stats([r.get("counted_T_err") for r in rs]),
            "bw_loglik_gap": _stats([r["bw"].ll[r["bw"].last] - r["ll_true"] for r in rs]),
            "runs": rs,
        }
    return out


# ------------------------------------------------------------------------------------------------
# 4.4: continuous observations
# ------------------------------------------------------------------------------------------------
def _align(means: np.ndarray, true_means: np.ndarray) -> np.ndarray:
    """perm with learned state perm[s] matched to true state s (least squared distance of the means)."""
    cost = ((means[None, :, :] - true_means[:, None, :]) ** 2).sum(axis=2)
    rows, cols = linear_sum_assignment(cost)
    perm = np.empty(len(rows), dtype=np.int64)
    perm[rows] = cols
    return perm


def _gauss_part(gauss: list[Item], traces: dict[tuple, Item], truths: dict[tuple, Item],
                rows: _Rows) -> dict[str, Any]:
    groups: dict[tuple[str, str], dict[str, Any]] = {}
    finals: dict[tuple[str, int], dict[str, float]] = {}
    for it in gauss:
        setting = it.coords.get("gauss", {})
        name = str(_name(setting)) if setting else "gaussian"
        init = str(it.coords.get("init", "random"))
        seed = int(it.coords.get("seed", 0))
        k = _key(it.coords, drop=("init",))
        w = gaussian_world(_truth_param(truths, k, "gauss_truth", "success"),
                           _truth_param(truths, k, "gauss_truth", "variance"))
        run = _runs(it.value)["bw"]
        if run.means is None:
            raise InputError("gauss: the runs have no Gaussian means")
        unknown = [c for c in run.columns if c not in TRUE_MEANS]
        if unknown:
            raise InputError(f"gauss: columns {unknown} have no true means (known: {sorted(TRUE_MEANS)})")
        true_means = np.array([TRUE_MEANS[c] for c in run.columns]).T  # (K, D)
        if k not in traces:
            raise InputError(f"gauss_trace: no trace for {dict(k)}")
        ta = read_trace(traces[k].value, columns=run.columns)
        act = _model_actions(ta, w.action_labels)
        var_true = np.full_like(true_means, w.variance)
        true_model = POMDP(T=w.T, E=np.zeros((2, 0)), pi=w.pi)
        ll_true = log_likelihood(true_model, ta.obs, act, ta.lengths, emission=GaussianEmission(true_means, var_true))
        counted = _counted(_states(truths[k].value, ta), act, ta.lengths, 2, 2)
        perm = _align(run.means[run.last], true_means)
        order = [run.action_labels.index(a) for a in w.action_labels]
        T = run.T[:, order][:, :, perm][:, :, :, perm]
        means = run.means[:, perm]
        Q = run.Q[:, perm][:, :, order] if run.Q is not None else None
        m10 = run.at(10)
        Q_true = value_iteration_q(w.T, w.reward, 0.7, 20)
        rec: dict[str, Any] = {
               "seed": seed, "init": init, "ll": run.ll, "ll_true": ll_true, "T": T, "means": means, "Q": Q,
               "R": run.R[:, perm] if run.R is not None else None, "T_true": w.T, "means_true": true_means,
               "counted": counted, "Q_true": Q_true, "columns": run.columns, "readings": ta.obs,
               "T_err_10": float(np.max(np.abs(T[m10] - w.T))), "T_err_final": float(np.max(np.abs(T[-1] - w.T))),
               "T_meanerr_final": float(np.mean(np.abs(T[-1] - w.T))),
               "means_err_final": float(np.max(np.abs(means[-1] - true_means))),
               "gap_10": float(run.ll[m10] - ll_true), "gap_final": float(run.ll[-1] - ll_true),
               "counted_err": float(np.nanmax(np.abs(counted - w.T))) if counted is not None else None,
               "counted_meanerr": float(np.nanmean(np.abs(counted - w.T))) if counted is not None else None,
               "bw_vs_counted": (float(np.max(np.abs(T[-1] - counted))) if counted is not None else None),
               "policy_10": (bool(_correct(Q[m10:m10 + 1], list(w.action_labels))[0]) if Q is not None else None),
               "converged": bool(abs(run.ll[-1] - run.ll[-2]) < 1e-6) if len(run.ll) > 1 else True}
        group = groups.setdefault((name, init), {"steps": ta.obs.shape[0], "variance": w.variance, "runs": []})
        group["runs"].append(rec)
        finals.setdefault((name, seed), {})[init] = float(run.ll[-1])
        rows.add("gaussian", f"{name} {init}", seed, loglik_true=ll_true, loglik_gap_at_10=rec["gap_10"],
                 loglik_gap_final=rec["gap_final"], transition_max_error_at_10=rec["T_err_10"],
                 transition_max_error_final=rec["T_err_final"], transition_mean_error_final=rec["T_meanerr_final"],
                 counted_transition_max_error=rec["counted_err"], bw_minus_counted_max=rec["bw_vs_counted"],
                 means_max_error_final=rec["means_err_final"],
                 policy_correct_at_10=None if rec["policy_10"] is None else float(rec["policy_10"]))
    out: dict[str, Any] = {}
    for (name, init), g in sorted(groups.items(), key=lambda kv: (kv[1]["variance"], kv[1]["steps"], kv[0][1])):
        rs = sorted(g["runs"], key=lambda r: r["seed"])
        lower = [finals[(name, r["seed"])][init] < max(finals[(name, r["seed"])].values()) - LOWER_MAX for r in rs]
        out[f"{name}, {init}"] = {
            "setting": name, "init": init, "steps": g["steps"], "variance": g["variance"], "n": len(rs),
            "gap_10": _stats([r["gap_10"] for r in rs]), "gap_final": _stats([r["gap_final"] for r in rs]),
            "reaches_true": float(np.mean([r["gap_final"] >= 0 for r in rs])),
            "T_err_10": _stats([r["T_err_10"] for r in rs]), "T_err_final": _stats([r["T_err_final"] for r in rs]),
            "T_meanerr_final": _stats([r["T_meanerr_final"] for r in rs]),
            "counted_err": _stats([r["counted_err"] for r in rs]),
            "counted_meanerr": _stats([r["counted_meanerr"] for r in rs]),
            "bw_vs_counted": _stats([r["bw_vs_counted"] for r in rs]),
            "means_err_final": _stats([r["means_err_final"] for r in rs]),
            "policy_10": (float(np.mean([bool(r["policy_10"]) for r in rs])) if rs and rs[0]["policy_10"] is not None
                          else None),
            "lower_maximum": float(np.mean(lower)), "converged": float(np.mean([r["converged"] for r in rs])),
            "runs": rs,
        }
    return out


# ------------------------------------------------------------------------------------------------
# Figures
# ------------------------------------------------------------------------------------------------
def _fig_4_1(cmp: dict[str, Any]):
    from matplotlib.figure import Figure as MplFigure

    fig = MplFigure(figsize=(11, 4))
    ch = cmp["chosen"]
    ax = fig.add_subplot(1, 2, 1)
    if ch and ch["runs"]:
        r = ch["runs"][0]
        n = min(40, r["bw"].last) + 1
        ax.plot(np.arange(n), r["bw"].ll[:n], "+-", lw=0.7, label="Baum-Welch (+)")
        ns = min(n, r["sga"].last + 1)
        ax.plot(np.arange(ns), r["sga"].ll[:ns], "x-", lw=0.7, label=f"SGA (x), eta={ch['eta']:g}")
        ax.axhline(r["ll_true"], color="k", ls="--", lw=0.8, label="true model")
        ax.set_title(f"Fig. 4.1: HMM, seed {r['seed']}, same data and initial parameters", fontsize=9)
    ax.set_xlabel("iteration")
    ax.set_ylabel("log-likelihood (nats)")
    ax.legend(fontsize=7)
    ax = fig.add_subplot(1, 2, 2)
    for t in cmp["table"]:
        M = min(r["bw"].last for r in t["runs"])
        x = np.arange(1, M + 1)
        bwm = np.median([r["bw"].ll[1:M + 1] - r["ll_true"] for r in t["runs"]], axis=0)
        sgm = np.median([np.array([r["sga"].ll[r["sga"].at(m)] for m in x]) - r["ll_true"] for r in t["runs"]], axis=0)
        ax.plot(x, sgm, lw=0.9, label=f"SGA eta={t['eta']:g}")
        if t is cmp["table"][-1]:
            ax.plot(x, bwm, "k", lw=1.5, label="Baum-Welch")
    ax.set_xscale("log")
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_xlabel("iteration")
    ax.set_ylabel("log L - log L(true model), median over seeds")
    ax.set_title("all seeds, every learning rate", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _fig_4_2(cmp: dict[str, Any]):
    from matplotlib.figure import Figure as MplFigure

    fig = MplFigure(figsize=(11, 4))
    ch = cmp["chosen"]
    if not ch or not ch["runs"]:
        return fig
    r = ch["runs"][0]
    for p, (lname, title) in enumerate((("sga", f"(a) SGA, eta={ch['eta']:g}"), ("bw", "(b) Baum-Welch"))):
        ax = fig.add_subplot(1, 2, p + 1)
        run = r[lname]
        n = min(60, run.last) + 1
        ax.plot(np.arange(n), run.T[:n, 0, 0, 1], label="P[s2(t+1) | s1(t)]")
        ax.plot(np.arange(n), run.T[:n, 0, 1, 1], label="P[s2(t+1) | s2(t)]")
        ax.axhline(0.99, color="C0", ls="--", lw=0.8)
        ax.axhline(0.01, color="C1", ls="--", lw=0.8)
        if "T_counted" in r:
            ax.plot([n - 1], [r["T_counted"][0, 0, 1]], "C0o", ms=4, label="counted from the true states")
            ax.plot([n - 1], [r["T_counted"][0, 1, 1]], "C1o", ms=4)
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("iteration")
        ax.set_title(f"Fig. 4.2 {title}, seed {r['seed']} (true: 0.99 and 0.01, dashed)", fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _fig_4_3(pol: dict[str, Any]):
    from matplotlib.figure import Figure as MplFigure

    names = list(pol)
    fig = MplFigure(figsize=(5.5 * max(1, len(names)), 4))
    for p, name in enumerate(names):
        ax = fig.add_subplot(1, max(1, len(names)), p + 1)
        r = pol[name]["runs"][0]
        run = r["bw"]
        a1, a2 = run.action_labels.index("a1"), run.action_labels.index("a2")
        n = min(30, run.last) + 1
        x = np.arange(n)
        ax.plot(x, run.T[:n, a1, 0, 0], label="a1: P(s1 | s1)")
        ax.plot(x, run.T[:n, a1, 1, 1], label="a1: P(s2 | s2)")
        ax.plot(x, run.T[:n, a2, 0, 1], label="a2: P(s2 | s1)")
        ax.plot(x, run.T[:n, a2, 1, 0], label="a2: P(s1 | s2)")
        ax.axhline(1 - pol[name]["trans_noise"], color="k", ls="--", lw=0.8, label="true")
        if r["bw_first"] is not None:
            ax.axvline(r["bw_first"], color="g", ls=":", lw=1.0, label=f"correct policy from it. {r['bw_first']}")
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("BW iteration")
        ax.set_title(f"Fig. 4.3: POMDP, {name} noise, seed {r['seed']}", fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _fig_policy(pol: dict[str, Any]):
    from matplotlib.figure import Figure as MplFigure

    fig = MplFigure(figsize=(6, 3.5))
    ax = fig.add_subplot(1, 1, 1)
    for p, (name, g) in enumerate(pol.items()):
        v = [r["bw_first"] for r in g["runs"]]
        xs = np.array([np.nan if a is None else a for a in v], dtype=float)
        jitter = (np.arange(len(xs)) % 5 - 2) * 0.06
        ax.plot(xs, p + jitter, "o", ms=4, alpha=0.7, label=f"{name}: ours (20 seeds)" if p == 0 else f"{name}: ours")
        if g["thesis"] is not None:
            ax.plot([g["thesis"]], [p], "r*", ms=12, label="thesis" if p == 0 else None)
    ax.set_yticks(range(len(pol)), list(pol))
    ax.set_xlabel("first BW iteration with the correct policy")
    ax.set_title("Policy recovery over seeds (4.3)", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _fig_4_4(gs: dict[str, Any]):
    from matplotlib.figure import Figure as MplFigure

    fig = MplFigure(figsize=(11, 8.5))
    key = next((k for k, g in gs.items() if g["variance"] == 1.0 and g["init"] == "random"), next(iter(gs), None))
    if key is None:
        return fig
    g = gs[key]
    r = g["runs"][0]
    cols = r["columns"]
    i1, i2 = (cols.index("x1"), cols.index("x2")) if {"x1", "x2"} <= set(cols) else (0, min(1, len(cols) - 1))
    ax = fig.add_subplot(2, 2, 1)
    x = r["readings"]
    ax.plot(x[:, i1], x[:, i2], ".", color="0.6", ms=4, label="observations")
    for s in range(r["means"].shape[1]):
        ax.plot(r["means"][:, s, i1], r["means"][:, s, i2], "-o", ms=2.5, lw=0.8, label=f"learned mean of s{s + 1}")
        ax.plot([r["means_true"][s, i1]], [r["means_true"][s, i2]], "k*", ms=10)
    ax.set_xlabel(cols[i1])
    ax.set_ylabel(cols[i2])
    ax.set_title(f"(a) {key}, seed {r['seed']}: observations, means (true: stars)", fontsize=9)
    ax.legend(fontsize=7)
    ax = fig.add_subplot(2, 2, 2)
    n = len(r["ll"])
    it = np.arange(n)
    for a, lab in enumerate(("a1", "a2")):
        for s in range(2):
            nxt = s if a == 0 else 1 - s
            (ln,) = ax.plot(it, r["T"][:, a, s, nxt], lw=0.9, label=f"{lab}: P(s{nxt + 1} | s{s + 1})")
            if r["counted"] is not None:
                ax.plot([n - 1], [r["counted"][a, s, nxt]], "o", color=ln.get_color(), ms=4)
    ax.axhline(0.9, color="k", ls="--", lw=0.8, label="true (0.9)")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("BW iteration")
    ax.set_title("(b) transitions (dots: counted from the true states)", fontsize=9)
    ax.legend(fontsize=7)
    ax = fig.add_subplot(2, 2, 3)
    ax.plot(it, r["ll"], "+-", lw=0.8, label="learned model")
    ax.axhline(r["ll_true"], color="k", ls="--", lw=0.8, label="true model")
    ax.set_xlabel("BW iteration")
    ax.set_ylabel("log-likelihood (nats)")
    ax.set_title("(c) log-likelihood", fontsize=9)
    ax.legend(fontsize=7)
    ax = fig.add_subplot(2, 2, 4)
    if r["Q"] is not None:
        m10 = min(10, n - 1)
        w = 0.2
        for s in range(2):
            for a in range(2):
                xpos = s + (a - 0.5) * 2 * w
                ax.bar(xpos - w / 2, r["Q"][m10, s, a], w, color=f"C{a}",
                       label=f"learned, a{a + 1}" if s == 0 else None)
                ax.bar(xpos + w / 2, r["Q_true"][s, a], w, color=f"C{a}", alpha=0.4,
                       label=f"true model, a{a + 1}" if s == 0 else None)
        ax.set_xticks([0, 1], ["s1", "s2"])
        ax.set_ylabel("Q (20 steps of value iteration, discount 0.7)")
        ax.set_title(f"(d) Q-values after {m10} iterations", fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _fig_errors(gs: dict[str, Any]):
    from matplotlib.figure import Figure as MplFigure

    fig = MplFigure(figsize=(6.5, 4))
    ax = fig.add_subplot(1, 1, 1)
    for var in sorted({g["variance"] for g in gs.values()}):
        for init, style in (("random", "o-"), ("kmeans", "s--")):
            pts = sorted((g["steps"], g["T_err_final"]) for g in gs.values()
                         if g["variance"] == var and g["init"] == init)
            if pts:
                ax.errorbar([p[0] for p in pts], [p[1].get("median", np.nan) for p in pts],
                            yerr=[[p[1].get("median", 0) - p[1].get("q25", 0) for p in pts],
                                  [p[1].get("q75", 0) - p[1].get("median", 0) for p in pts]],
                            fmt=style, ms=4, capsize=2, label=f"BW, {init} init, variance {var:g}")
        pts = sorted((g["steps"], g["counted_err"]) for g in gs.values()
                     if g["variance"] == var and g["init"] == "random")
        if pts:
            ax.plot([p[0] for p in pts], [p[1].get("median", np.nan) for p in pts], ":",
                    color="k" if var == 1 else "0.5", marker="^", ms=7, mfc="none", zorder=5,
                    label=f"counting the true states, variance {var:g}")
    ys = [y for ln in ax.get_lines() for y in np.asarray(ln.get_ydata(), dtype=float) if np.isfinite(y) and y > 0]
    if len({g["steps"] for g in gs.values()}) > 1:
        ax.set_xscale("log")
    if len(set(ys)) > 1:
        ax.set_yscale("log")
    ax.set_xlabel("cases in the trace")
    ax.set_ylabel("max |P - P_true| over the transitions (median, IQR)")
    ax.set_title("4.4: transition error against trace length", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


# ------------------------------------------------------------------------------------------------
# The text
# ------------------------------------------------------------------------------------------------
def _markdown(cmp: dict[str, Any], pol: dict[str, Any], gs: dict[str, Any], summary: dict[str, Any]) -> str:
    L: list[str] = ["# Thesis Chapter 4: Baum-Welch, steepest gradient ascent, continuous observations", ""]
    L += ["Every figure below is computed by `pipeline run chapter4` from the runs it gathers; medians are over",
          "seeds, `[q25, q75] (min-max)` their spread. Figures: `fig4_1.png` .. `fig4_4.png` as the thesis's",
          "Figs. 4.1-4.4, `fig_policy.png`, `fig_errors.png`. Per-run figures: `runs.parquet`.", ""]
    # --- BW vs SGA
    L += ["## 4.3 Baum-Welch against SGA (the HMM, 500 cases, 1% noise)", ""]
    ch = cmp["chosen"]
    if ch:
        fr = ch["at_bw_convergence"]
        L += [f"**Headline (SGA learning rate {ch['eta']:g}, the largest swept rate at which SGA never lost likelihood "
              f"on any seed):** after as many iterations as BW needs to converge (median "
              f"{_f(ch['bw_converged_at'].get('median'), 0)}), BW's log-likelihood is higher than SGA's on "
              f"**{fr['bw_higher'] * ch['n']:.0f}/{ch['n']} seeds** ({fr['bw_higher']:.0%}; ties "
              f"{fr['tie']:.0%}, SGA higher {fr['sga_higher']:.0%}; median gap {_f(fr['median_gap'], 2)} nats). "
              f"After all iterations: BW higher on {ch['final']['bw_higher']:.0%}, ties {ch['final']['tie']:.0%} "
              f"(median gap {ch['final']['median_gap']:.2g} nats).", ""]
        L += ["Why this rate: SGA's step is eta times the case-averaged gradient (4.1); larger rates overshoot (the "
              "likelihood drops between iterations) and, near a zero probability, can take steps that the simplex "
              "projection cannot represent (the run is then stopped); smaller rates only crawl. The largest "
              "stable rate is the fairest to SGA.", ""]
        unstable = [t for t in cmp["table"] if t["sga_decreased"] or t["sga_stopped"]]
        L += [f"So BW converges in a few iterations where SGA needs tens to hundreds; given enough iterations at a "
              f"stable rate SGA reaches the same maximum (ties at the end: {ch['final']['tie']:.0%} at eta "
              f"{ch['eta']:g}). The thesis's \"SGA converged to a set of parameters much worse\" holds here only "
              "for a fixed iteration budget" + (
                  ", or for rates too large to be stable (eta " + ", ".join(f"{t['eta']:g}" for t in unstable)
                  + ": BW still higher at the end on "
                  + ", ".join(f"{t['final']['bw_higher']:.0%}" for t in unstable) + " of the seeds)"
                  if unstable else "") + ".", ""]
    L += ["| SGA eta | seeds | BW higher at BW's convergence | tie | SGA higher | median gap (nats) | BW higher at 50 "
          "| BW higher at the end | tie at the end | median gap at the end | seeds where SGA lost likelihood "
          "| seeds where SGA was stopped |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for t in cmp["table"]:
        c, f50, fe = t["at_bw_convergence"], t["at_50"], t["final"]
        L.append(f"| {t['eta']:g} | {t['n']} | {c['bw_higher']:.0%} | {c['tie']:.0%} | {c['sga_higher']:.0%} | "
                 f"{_f(c['median_gap'], 2)} | {f50['bw_higher']:.0%} | {fe['bw_higher']:.0%} | {fe['tie']:.0%} | "
                 f"{fe['median_gap']:.2g} | {t['sga_decreased']} | {t['sga_stopped']} |")
    if ch and ch["runs"]:
        rs = ch["runs"]

        nan3 = np.full((1, 2, 2), np.nan)

        def med(f: Any) -> str:
            return _f(float(np.nanmedian([f(r) for r in rs])), 3)

        L += ["", f"Learned transitions (median over seeds, eta {ch['eta']:g}) next to the truth and to counting the "
              "true states of the same trace (Fig. 4.2's pair):", "",
              "| | P[s2(t+1) &#124; s1(t)] | P[s2(t+1) &#124; s2(t)] |", "|---|---|---|",
              "| true model | 0.990 | 0.010 |",
              f"| counted from the true states | {med(lambda r: r.get('T_counted', nan3)[0, 0, 1])} "
              f"| {med(lambda r: r.get('T_counted', nan3)[0, 1, 1])} |",
              f"| Baum-Welch, end | {med(lambda r: r['bw'].T[-1, 0, 0, 1])} | "
              f"{med(lambda r: r['bw'].T[-1, 0, 1, 1])} |",
              f"| SGA at BW's convergence iteration | {med(lambda r: r['sga'].T[r['sga'].at(r['m_bw']), 0, 0, 1])} | "
              f"{med(lambda r: r['sga'].T[r['sga'].at(r['m_bw']), 0, 1, 1])} |",
              f"| SGA, end | {med(lambda r: r['sga'].T[-1, 0, 0, 1])} | {med(lambda r: r['sga'].T[-1, 0, 1, 1])} |",
              "", f"Log-likelihood (median): true model {med(lambda r: r['ll_true'])}, BW at the end "
              f"{med(lambda r: r['bw'].ll[-1])}, SGA at the end {med(lambda r: r['sga'].ll[-1])} nats.", ""]
    # --- policy
    L += ["## 4.3 Policy recovery (the POMDP, 500 cases, 1% dynamics noise)", "",
          "After each BW iteration, 100 steps of value iteration (utility 0 in s1, 100 in s2, discount 0.9) on the "
          "learned transitions; correct = pi(s1) = a2 and pi(s2) = a1. Seed k of both settings has the same state and "
          "action sequence (only the percepts differ), so the settings are paired and share the counting column.", "",
          "| observation noise | seeds | thesis | first correct iteration: median [q25, q75] (min-max) | never | "
          "stays correct from | SGA first correct | random initial model already correct | BW max transition "
          "error, end | counting the true states | BW log L - true model's |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, g in pol.items():
        L.append(f"| {name} | {g['n']} | {g['thesis'] if g['thesis'] is not None else '-'} | "
                 f"**{_spread(g['bw_first'], 0)}** | {g['bw_first']['missing']} | {_spread(g['bw_stays'], 0)} | "
                 f"{_spread(g['sga_first'], 0)} | {g['init_correct']:.0%} | {_spread(g['bw_T_err'], 3)} | "
                 f"{_spread(g['counted_T_err'], 3)} | {_spread(g['bw_loglik_gap'], 2)} |")
    # --- 4.4
    L += ["", "## 4.4 Continuous observations (reward + two Gaussian readings, variance fixed at the truth)", "",
          "| setting | init | seeds | log L - true model's, it. 10 | at the end | runs at or above the true model | "
          "max transition error, it. 10 | at the end | counting the true states | max BW - counted | "
          "max mean error, end | correct policy at it. 10 | at a lower maximum than the other init | converged |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for g in gs.values():
        pol10 = "-" if g["policy_10"] is None else f"{g['policy_10']:.0%}"
        L.append(f"| {g['setting']} | {g['init']} | {g['n']} | {_spread(g['gap_10'], 2)} | "
                 f"{_spread(g['gap_final'], 2)} | "
                 f"{g['reaches_true']:.0%} | {_spread(g['T_err_10'], 3)} | {_spread(g['T_err_final'], 3)} | "
                 f"{_spread(g['counted_err'], 3)} | {_spread(g['bw_vs_counted'], 3)} | "
                 f"{_spread(g['means_err_final'], 2)} | {pol10} | {g['lower_maximum']:.0%} | {g['converged']:.0%} |")
    th = summary.get("gaussian_point")
    if th:
        L += ["", f"**The thesis's point in 4.4** ({th['setting']}): {th['verdict']}", ""]
    noisy = sorted((g for g in gs.values() if g["variance"] > 1.0 and g["init"] == "kmeans"), key=lambda g: g["steps"])
    if noisy:
        d = math.dist((TRUE_MEANS["x1"][0], TRUE_MEANS["x2"][0]), (TRUE_MEANS["x1"][1], TRUE_MEANS["x2"][1]))
        nearer = 0.5 * math.erfc(d / (2 * math.sqrt(noisy[0]["variance"])) / math.sqrt(2))
        pairs = "; ".join(f"{_f(g['T_err_final'].get('median'))} vs {_f(g['counted_err'].get('median'))} at "
                          f"{g['steps']} cases" for g in noisy)
        L += ["With variance " + _f(noisy[0]["variance"], 0) + f" (the readings overlap: {nearer:.0%} of the cases lie "
              "nearer the other state's means) BW's own share appears: its transition error against counting the "
              "same true states is " + pairs
              + ", and " + ", ".join(f"{g['converged']:.0%}" for g in noisy) + " of the runs converged (gain < 1e-6 "
              "nats) within the iterations run: the flatter likelihood the thesis describes. Seed k of every setting "
              "has the same state and action sequence.", ""]
    if gs:
        by_var: dict[float, list[float]] = {}
        for g in gs.values():
            by_var.setdefault(g["variance"], []).append(g["lower_maximum"])
        L += ["Local maxima: the share of runs ending more than 1e-3 nats below the other initialisation on the same "
              "trace is " + "; ".join(f"at most {max(v):.0%} at variance {var:g}" for var, v in sorted(by_var.items()))
              + " (per setting and initialisation in the table).", ""]
    pol_hi = [g for g in pol.values() if g["obs_noise"] >= 0.1]
    if pol_hi:
        g = pol_hi[0]
        L += [f"The same in 4.3: at {g['obs_noise']:.0%} observation noise BW's largest transition error at the end is "
              f"{_f(g['bw_T_err'].get('median'))} (median) against {_f(g['counted_T_err'].get('median'))} for counting "
              "the true states.", ""]
    r = next((g["runs"][0] for g in gs.values() if g["variance"] == 1.0), None)
    if r is not None:
        L += [f"Seed {r['seed']} of the thesis's setting, at the end (aligned to the true states), next to the "
              "truth:", "",
              "| | learned | counted from the true states | true |", "|---|---|---|---|"]
        for a, lab in enumerate(("a1", "a2")):
            for s in range(2):
                for s2 in range(2):
                    c = "-" if r["counted"] is None else _f(r["counted"][a, s, s2])
                    L.append(f"| {lab}: P(s{s2 + 1} &#124; s{s + 1}) | {_f(r['T'][-1, a, s, s2])} | {c} | "
                             f"{_f(r['T_true'][a, s, s2])} |")
        for s in range(2):
            for j, col in enumerate(r["columns"]):
                L.append(f"| mean of {col} in s{s + 1} | {_f(r['means'][-1, s, j])} | - | "
                         f"{_f(r['means_true'][s, j])} |")
        if r["Q"] is not None:
            m10 = min(10, len(r["ll"]) - 1)
            for s in range(2):
                for a in range(2):
                    L.append(f"| Q(s{s + 1}, a{a + 1}) after {m10} iterations | {_f(r['Q'][m10, s, a])} | - | "
                             f"{_f(r['Q_true'][s, a])} |")
        L.append(f"| log-likelihood (nats) | {_f(r['ll'][-1], 2)} | - | {_f(r['ll_true'], 2)} |")
    L += ["", "## Departures from the thesis", "", render_markdown(for_experiment("chapter4"), heading_level=3)]
    return "\n".join(L) + "\n"


def _gaussian_verdict(gs: dict[str, Any]) -> dict[str, Any] | None:
    thesis = [g for g in gs.values() if g["variance"] == 1.0]
    if not thesis:
        return None
    small = min(thesis, key=lambda g: (g["steps"], g["init"] != "random"))
    large = max(thesis, key=lambda g: (g["steps"], g["init"] == "random"))
    gap = small["gap_final"].get("median", math.nan)
    err = small["T_err_final"].get("median", math.nan)
    cnt = small["counted_err"].get("median", math.nan)
    diff = small["bw_vs_counted"].get("median", math.nan)
    err_l = large["T_err_final"].get("median", math.nan)
    reaches = gap >= -0.5
    far = err >= 0.05
    sampling = math.isfinite(cnt) and math.isfinite(diff) and diff <= 0.5 * max(cnt, 1e-12)
    where = "above" if gap >= 0 else "below"
    parts = [f"over {small['n']} seeds at {small['steps']} cases the learned log-likelihood ends "
             f"{_f(abs(gap), 2)} nats (median) {where} the true model's ({small['reaches_true']:.0%} of runs at or "
             "above it), "
             f"while the largest transition error stays at {_f(err, 3)} (median)."]
    if reaches and far:
        parts.append("So the observation is reproduced.")
    else:
        parts.append("So the observation is not reproduced as stated.")
    if sampling:
        parts.append(f"But counting the true states of the same trace errs as much ({_f(cnt, 3)}), and BW's estimate "
                     f"is within {_f(diff, 3)} of that count: the distance is the sampling error of "
                     f"{small['steps']} cases (about {small['steps'] // 4} transitions per action and state), not a "
                     f"failure of BW; at {large['steps']} cases BW's error falls to {_f(err_l, 3)}.")
    else:
        parts.append(f"Counting the true states of the same trace errs by {_f(cnt, 3)} and BW's estimate differs from "
                     f"that count by {_f(diff, 3)}: part of the distance is BW's own.")
    return {"setting": f"{small['setting']}, {small['init']} init", "reproduced": bool(reaches and far),
            "explained_by_sampling": bool(sampling), "verdict": " ".join(parts)}


# ------------------------------------------------------------------------------------------------
# The stage
# ------------------------------------------------------------------------------------------------
def _example() -> tuple[dict[str, Any], dict[str, Any]]:
    """Tiny synthetic inputs: 2 seeds of each part, 4 iterations, traces from the samplers."""
    from statemerge.datasets.chapter4 import sample_gaussian, sample_two_state

    def trace(obs: Any = None, readings: Any = None, reward: Any = None, act: Any = None, labels: Any = ()) -> Any:
        n = len(act)
        d: dict[str, Any] = {"episode": [0] * n, "step": list(range(n)), "t_ns": [i * 10**9 for i in range(n)],
                             "action": [None if a < 0 else labels[a] for a in act],
                             "obs": obs.tolist() if obs is not None else [None] * n,
                             "reward": reward.tolist() if reward is not None else [None] * n}
        sch = {"episode": pl.Int32, "step": pl.Int32, "t_ns": pl.Int64, "action": pl.String, "obs": pl.Int32,
               "reward": pl.Float64}
        if readings is not None:
            d.update({"x1": readings[:, 0], "x2": readings[:, 1]})
            sch.update({"x1": pl.Float64, "x2": pl.Float64})
        return pl.DataFrame(d, schema=sch)

    def truth(states: np.ndarray, **params: float) -> pl.DataFrame:
        n = len(states)
        return pl.DataFrame({"episode": [0] * n, "step": list(range(n)), "t_ns": [i * 10**9 for i in range(n)],
                             "state": states.tolist(), **{c: [v] * n for c, v in params.items()}},
                            schema={"episode": pl.Int32, "step": pl.Int32, "t_ns": pl.Int64, "state": pl.Int32,
                                    **{c: pl.Float64 for c in params}})

    def conv(learners: Sequence[str], A: int, gaussian: bool = False) -> pl.DataFrame:
        rows: dict[str, list] = {c: [] for c in ("learner", "iteration", "kind", "a", "i", "j", "value", "label")}

        def add(*v: Any) -> None:
            for c, x in zip(rows, v):
                rows[c].append(x)

        for ln in learners:
            for it in range(5):
                add(ln, it, "loglik", None, None, None, -50.0 + (3 if ln == "bw" else 1) * min(it, 3), None)
                p = 0.5 + 0.1 * it
                for a in range(A):
                    for i in range(2):
                        stay = p if (a == 0) == (A > 1) else 1 - p
                        for j in range(2):
                            add(ln, it, "T", a, i, j, stay if i == j else 1 - stay, f"a{a + 1}")
                if A > 1:
                    for i in range(2):
                        for a in range(A):
                            add(ln, it, "Q", a, i, None, float(10 * i + (a == 1 - i)), f"a{a + 1}")
                if gaussian:
                    for i in range(2):
                        for j, c in enumerate(("reward", "x1", "x2")):
                            add(ln, it, "mean", None, i, j, TRUE_MEANS[c][i] + 0.1 * (4 - it), c)
                            add(ln, it, "var", None, i, j, 1.0, c)
                        add(ln, it, "R", None, i, None, TRUE_MEANS["reward"][i], "reward")
        return pl.DataFrame(rows, schema={"learner": pl.String, "iteration": pl.Int32, "kind": pl.String,
                                          "a": pl.Int32, "i": pl.Int32, "j": pl.Int32, "value": pl.Float64,
                                          "label": pl.String})

    hmm = {"name": "hmm", "trans_noise": 0.01, "obs_noise": 0.01}
    pomdp = {"name": "obs 20%", "trans_noise": 0.01, "obs_noise": 0.2}
    gauss = {"name": "12 cases", "steps": 12, "success": 0.9, "variance": 1.0}
    ins: dict[str, list[Item]] = {k: [] for k in ("compare", "compare_trace", "compare_truth", "policy", "policy_trace",
                                                  "policy_truth", "gauss", "gauss_trace", "gauss_truth")}
    for seed in range(2):
        h = sample_two_state(two_state_model("hmm"), steps=12, seed=seed)
        ins["compare_trace"].append(Item({"hmm": hmm, "seed": seed}, trace(obs=h.obs, act=h.act, labels=("a1",))))
        ins["compare_truth"].append(Item({"hmm": hmm, "seed": seed}, truth(h.states, trans_noise=0.01, obs_noise=0.01)))
        for eta in (0.01, 0.03):
            ins["compare"].append(Item({"hmm": hmm, "eta": eta, "seed": seed}, conv(("bw", "sga"), 1)))
        p = sample_two_state(two_state_model("pomdp", 0.01, 0.2), steps=12, seed=seed)
        ins["policy_trace"].append(Item({"pomdp": pomdp, "seed": seed},
                                        trace(obs=p.obs, act=p.act, labels=("a1", "a2"))))
        ins["policy_truth"].append(Item({"pomdp": pomdp, "seed": seed},
                                        truth(p.states, trans_noise=0.01, obs_noise=0.2)))
        ins["policy"].append(Item({"pomdp": pomdp, "seed": seed}, conv(("bw", "sga"), 2)))
        g = sample_gaussian(gaussian_world(), steps=12, seed=seed)
        ins["gauss_trace"].append(Item({"gauss": gauss, "seed": seed},
                                       trace(readings=g.readings, reward=g.reward, act=g.act, labels=("a1", "a2"))))
        ins["gauss_truth"].append(Item({"gauss": gauss, "seed": seed}, truth(g.states, success=0.9, variance=1.0)))
        for init in ("random", "kmeans"):
            ins["gauss"].append(Item({"gauss": gauss, "init": init, "seed": seed}, conv(("bw",), 2, gaussian=True)))
    return ins, {}


@stage(
    name="chapter4_report",
    kind="report",
    inputs={
        "compare": Input(CONVERGENCE, many=True, doc="chapter4_bw_sga runs on the HMM (axes: eta, seed)"),
        "compare_trace": Input(TRACE, many=True, doc="their traces"),
        "compare_truth": Input(TRUTH, many=True, doc="their true states and true-model parameters"),
        "policy": Input(CONVERGENCE, many=True, doc="chapter4_bw_sga runs on the POMDP (axes: pomdp, seed)"),
        "policy_trace": Input(TRACE, many=True, doc="their traces"),
        "policy_truth": Input(TRUTH, many=True, doc="their true states and true-model parameters"),
        "gauss": Input(CONVERGENCE, many=True, doc="chapter4_gaussian_bw runs (axes: gauss, init, seed)"),
        "gauss_trace": Input(TRACE, many=True, doc="their traces"),
        "gauss_truth": Input(TRUTH, many=True, doc="their true states and true-model parameters"),
    },
    outputs={"report": Text(suffix=".md"), "runs": Table(RUNS), "summary": Json(), "fig4_1": Figure(),
             "fig4_2": Figure(), "fig4_3": Figure(), "fig4_4": Figure(), "fig_policy": Figure(),
             "fig_errors": Figure()},
    example=_example,
)
def chapter4_report(compare: list[Item], compare_trace: list[Item], compare_truth: list[Item], policy: list[Item],
                    policy_trace: list[Item], policy_truth: list[Item], gauss: list[Item], gauss_trace: list[Item],
                    gauss_truth: list[Item]) -> dict:
    """Thesis Chapter 4 report: BW vs SGA, policy recovery, Gaussian BW against the truth; Figs. 4.1-4.4."""
    rows = _Rows()
    cmp = _compare_part(compare, _by_key(compare_trace), _by_key(compare_truth), rows)
    pol = _policy_part(policy, _by_key(policy_trace), _by_key(policy_truth), rows)
    gs = _gauss_part(gauss, _by_key(gauss_trace), _by_key(gauss_truth), rows)
    ch = cmp["chosen"]
    summary: dict[str, Any] = {
        "bw_vs_sga": {
            "eta": ch["eta"] if ch else None,
            "rule": "largest swept SGA learning rate at which SGA never lost likelihood nor was stopped on any seed",
            "seeds": ch["n"] if ch else 0,
            "bw_higher_at_bw_convergence": ch["at_bw_convergence"]["bw_higher"] if ch else None,
            "tie_at_bw_convergence": ch["at_bw_convergence"]["tie"] if ch else None,
            "bw_higher_final": ch["final"]["bw_higher"] if ch else None,
            "tie_final": ch["final"]["tie"] if ch else None,
            "per_eta": [{k: v for k, v in t.items() if k != "runs"} for t in cmp["table"]],
        },
        "policy_recovery": {name: {k: v for k, v in g.items() if k != "runs"} for name, g in pol.items()},
        "gaussian": {name: {k: v for k, v in g.items() if k != "runs"} for name, g in gs.items()},
        "gaussian_point": _gaussian_verdict(gs),
    }
    summary = _clean(summary)
    return {"report": _markdown(cmp, pol, gs, summary), "runs": rows.frame(), "summary": summary,
            "fig4_1": _fig_4_1(cmp), "fig4_2": _fig_4_2(cmp), "fig4_3": _fig_4_3(pol), "fig4_4": _fig_4_4(gs),
            "fig_policy": _fig_policy(pol), "fig_errors": _fig_errors(gs)}
