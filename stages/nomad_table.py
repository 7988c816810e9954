"""Report stage: thesis Table 5.6 regenerated from the infrared grid robot's closed-loop runs, the thesis beside ours.

Inputs: the RUNS of every evaluation node (each slot gathers one node over its trials; rows name their own
learner), and optionally the quantized training traces and their truth (how aliased the k-means percepts
were, how far the robot drifted). A trial's score for a (learner, planner) is its mean reward over the start
states; a random-action run is scored the same way.

* **Table 5.6** (trials ``0..table_trials-1``, the thesis's 5): each cell ``mean +- sd / z`` over the trials,
  z the statistic of thesis 5.4 (:func:`~statemerge.algorithms.evaluation.z_statistic`, the formula as printed)
  against the random runs of those trials pooled (11 per trial: 55, as the thesis pooled 5 for each of its 11
  rows); the thesis's cell on the row below ours.
* **Over all trials**: the same cells over every trial (exploration seed) given, with 95% CIs and quantiles:
  the rewards of a learner/planner pair are far from Gaussian (thesis 5.4), so the distribution is shown.
* Best learned result, efficiency against the oracle-label model (counting on the true states with the same
  k-means percepts), the reward protocol and the z formula (see reward_protocol, Z_NOTE).

Outputs: ``table`` (Markdown), ``summary`` (TABLE_56 over the table trials), ``summary_all`` (TABLE_56 over
all trials, thesis columns null) and ``figure`` (PNG: ours vs the thesis per row and planner).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import polars as pl

from statemerge.algorithms.evaluation import cell_stats, random_baseline_exact, z_statistic
from statemerge.datasets.nomad import ROBOT_PARAMS, WORLD_PARAMS, NomadWorld, load_world, robot_from_params
from statemerge.datasets.nomad_eval import true_model
from statemerge.departures import for_experiment, render_markdown
from statemerge.pipeline import Figure, Input, Item, Param, Table, Text, stage
from statemerge.schemas.nomad import RUNS, TABLE_56
from statemerge.schemas.trace import TRACE, TRUTH

PLANNERS = ("AP", "MLS", "Voting", "QMDP")
SLOTS = ("baselines", "oracle", "smtc", "bfmm", "baum_welch", "sga")
LEARNED = ("sga", "baum_welch", "bfmm", "smtc_c", "smtc_b", "smtc_f", "smtc_cb", "smtc_cf", "smtc_bf", "smtc_cbf")
ROWS = (*LEARNED, "oracle", "percept_as_state", "uninformed", "true")
DISPLAY = {"sga": "SGA", "baum_welch": "BW", "bfmm": "BFMM", "smtc_c": "SMTC c", "smtc_b": "SMTC b",
           "smtc_f": "SMTC f", "smtc_cb": "SMTC cb", "smtc_cf": "SMTC cf", "smtc_bf": "SMTC bf",
           "smtc_cbf": "SMTC cbf", "oracle": "Oracle labels", "percept_as_state": "Percept = state",
           "uninformed": "Uninformed", "true": "True"}

#: Thesis Table 5.6 (mean, sd, z) per row and planner; where the text shows one cell for a row (SMTC cb, SMTC cbf,
#: True), it spans the four planners. Random actions: 0.269 +- 0.056 over 55 runs.
THESIS_5_6: dict[str, dict[str, tuple[float, float, float]]] = {
    "sga": {"AP": (0.32, 0.06, 4.13), "MLS": (0.25, 0.11, -1.65), "Voting": (0.26, 0.11, -0.63),
            "QMDP": (0.26, 0.11, -0.63)},
    "baum_welch": {"AP": (0.32, 0.06, 4.13), "MLS": (0.25, 0.11, -1.65), "Voting": (0.26, 0.11, -0.63),
                   "QMDP": (0.26, 0.11, -0.63)},
    "bfmm": {"AP": (0.26, 0.16, -0.40), "MLS": (0.23, 0.14, -2.52), "Voting": (0.23, 0.14, -2.52),
             "QMDP": (0.26, 0.16, -0.40)},
    "smtc_c": {"AP": (0.27, 0.14, 0.32), "MLS": (0.33, 0.11, 4.23), "Voting": (0.33, 0.11, 4.23),
               "QMDP": (0.33, 0.11, 4.23)},
    "smtc_b": {"AP": (0.22, 0.08, -4.07), "MLS": (0.17, 0.12, -7.31), "Voting": (0.17, 0.12, -7.31),
               "QMDP": (0.17, 0.12, -7.31)},
    "smtc_f": {"AP": (0.27, 0.08, 0.28), "MLS": (0.23, 0.18, -2.29), "Voting": (0.25, 0.17, -1.46),
               "QMDP": (0.23, 0.18, -2.37)},
    "smtc_cb": {p: (0.28, 0.00, 0.85) for p in PLANNERS},
    "smtc_cf": {"AP": (0.28, 0.01, 0.63), "MLS": (0.26, 0.06, -0.61), "Voting": (0.26, 0.06, -0.61),
                "QMDP": (0.26, 0.06, -0.61)},
    "smtc_bf": {"AP": (0.20, 0.11, -5.17), "MLS": (0.21, 0.09, -4.27), "Voting": (0.21, 0.09, -4.27),
                "QMDP": (0.21, 0.09, -4.27)},
    "smtc_cbf": {p: (0.33, 0.07, 4.94) for p in PLANNERS},
    "true": {p: (0.65, 0.00, 32.88) for p in PLANNERS},
}
THESIS_RANDOM = (0.269, 0.056, 55)

def shortest_actions(world: NomadWorld) -> np.ndarray:
    """Fewest noise-free actions from every grid state to the goal (S,), by breadth first search backwards."""
    S = world.n_states
    dist = np.full(S, -1, dtype=np.int64)
    dist[world.goal_state] = 0
    frontier = [world.goal_state]
    while frontier:
        nxt = []
        for t in frontier:
            for s_ in np.flatnonzero((world.next_state == t).any(axis=0)):
                if dist[s_] < 0:
                    dist[s_] = dist[t] + 1
                    nxt.append(int(s_))
        frontier = nxt
    return dist


def reward_protocol(world: NomadWorld, max_actions: int, gamma: float = 0.9) -> str:
    """The reward-protocol note, with the exact values of the true and random rows of ``world`` under both
    readings (noise-free world: breadth-first distances, and the random walk's finite-horizon expectation)."""
    d = shortest_actions(world)
    ok = d >= 0
    true_a = float(np.mean(np.where(ok, gamma ** np.where(ok, d, 0), 0.0)))
    rand_a = random_baseline_exact(true_model(world), world.goal_state, gamma=gamma, max_steps=max_actions)
    mu_r, s_r, n_r = THESIS_RANDOM
    se = s_r / math.sqrt(n_r)
    return f"""\
**Reward protocol (a choice; the same for every row).** A run that reaches the goal pose after `a` actions earns
`0.9^(a + 1)` (a start in the goal: `a = 0`, reward 0.9); no goal within {max_actions} actions earns 0. The text of
5.4 says "0.9 raised to the number of steps", the protocol of Table 5.5 (`0.9^a`, which the benchmark tables
use), but the thesis's own numbers for World A fit `a + 1`. Computed exactly in the noise-free world: the fully
observable model's shortest paths give {true_a:.3f} under `0.9^a` and {gamma * true_a:.3f} under `0.9^(a+1)`
(thesis: 0.65 +- 0.00); uniformly random actions give {rand_a:.3f} and {gamma * rand_a:.3f} (thesis: {mu_r} +-
{s_r} over {n_r} runs, a standard error of {se:.4f}: {(rand_a - mu_r) / se:.1f} standard errors from `0.9^a`,
{(gamma * rand_a - mu_r) / se:.1f} from `0.9^(a+1)`). Our simulated runs under both readings are below. (The
thesis's remark that every combination earns at least 1/12 assumes a reward of 1 for a start in the goal; under
`a + 1` the floor is {gamma / world.n_states:.3f}.)"""


Z_NOTE = """\
**z (thesis 5.4).** Ours is the formula as printed, `z = (mu - mu_r) / (s_p sqrt(1/n1 + 1/n2))` with
`n1` = the trials and `n2` = the pooled random runs. The thesis's own z values are about 2.1 times what that
formula gives from its own means and deviations (True: 15.2 by the formula from 0.65 +- 0.00 against
0.269 +- 0.056, printed 32.88); they match the formula with `(1/n1 + 1/n2)` *not* square-rooted (True: 32.6). So
the thesis's z are inflated by about sqrt(1/5 + 1/55)^-1 = 2.14; the |z| > 1.96 test should be read with ours."""


def _fmt(v: float | None, digits: int = 2, sign: bool = False) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    if isinstance(v, float) and math.isinf(v):
        return "+inf" if v > 0 else "-inf"
    return f"{v:+.{digits}f}" if sign else f"{v:.{digits}f}"


_SCORE_SCHEMA = pl.Schema({"learner": pl.String, "planner": pl.String, "trial": pl.Int32, "run": pl.Int32,
                           "score": pl.Float64})


def gather_runs(slots: dict[str, list[Item] | None]) -> pl.DataFrame:
    """All RUNS rows of all slots; duplicates (same learner, planner, trial, run, start) kept once."""
    parts = [pl.DataFrame(it.value) for items in slots.values() if items for it in items]
    if not parts:
        return pl.DataFrame(schema={f.name: pl.from_arrow(RUNS.arrow.empty_table())[f.name].dtype
                                    for f in RUNS.fields})
    key = ["learner", "planner", "trial", "run", "start"]
    return pl.concat(parts).unique(subset=key, keep="first", maintain_order=True).sort(key)


def scores(runs: pl.DataFrame, offset_shift: int = 0, gamma: float = 0.9) -> pl.DataFrame:
    """Per (learner, planner, trial, run): the mean reward over start states. ``offset_shift`` re-scores the
    runs under another protocol from their recorded actions (reward * gamma^shift where reached)."""
    r = runs
    if offset_shift:
        r = r.with_columns(pl.when(pl.col("actions").is_not_null())
                           .then(pl.col("reward") * gamma ** offset_shift).otherwise(0.0).alias("reward"))
    return (r.sort(["learner", "planner", "trial", "run", "start"])
            .group_by(["learner", "planner", "trial", "run"], maintain_order=True)
            .agg(pl.col("reward").mean().alias("score")).cast(_SCORE_SCHEMA))


def summarize(sc: pl.DataFrame, with_thesis: bool) -> pl.DataFrame:
    """TABLE_56 rows for every (learner, planner) of the scores, against the pooled random runs."""
    rand = sc.filter(pl.col("learner") == "random")["score"].to_numpy()
    cells = (sc.filter(pl.col("learner") != "random").sort(["learner", "planner", "trial"])
             .group_by(["learner", "planner"], maintain_order=True).agg(pl.col("score")))
    means = {(r["learner"], r["planner"]): float(np.mean(r["score"])) for r in cells.iter_rows(named=True)}
    out: list[dict[str, Any]] = []
    for r in cells.iter_rows(named=True):
        x = np.asarray(r["score"], dtype=float)
        cs = cell_stats(x, rand) if len(rand) else cell_stats(x, x)
        th = THESIS_5_6.get(r["learner"], {}).get(r["planner"]) if with_thesis else None
        orc = means.get(("oracle", r["planner"]))
        out.append({"learner": r["learner"], "planner": r["planner"], "n": cs.n, "mean": cs.mean, "sd": cs.sd,
                    "z": cs.z if len(rand) else None, "better": cs.better if len(rand) else None,
                    "thesis_mean": th[0] if th else None, "thesis_sd": th[1] if th else None,
                    "thesis_z": th[2] if th else None, "efficiency": cs.mean / orc if orc else None})
    if len(rand):
        out.append({"learner": "random", "planner": "Random", "n": len(rand), "mean": float(rand.mean()),
                    "sd": float(rand.std(ddof=1)) if len(rand) > 1 else 0.0, "z": None, "better": None,
                    "thesis_mean": THESIS_RANDOM[0] if with_thesis else None,
                    "thesis_sd": THESIS_RANDOM[1] if with_thesis else None, "thesis_z": None, "efficiency": None})
    schema = {f.name: pl.from_arrow(TABLE_56.arrow.empty_table())[f.name].dtype for f in TABLE_56.fields}
    order = {lrn: i for i, lrn in enumerate((*ROWS, "random"))}
    return (pl.DataFrame(out, schema=schema)
            .sort([pl.col("learner").replace_strict(order, default=len(order), return_dtype=pl.Int32), "planner"]))


def _row_order(learners: set[str]) -> list[str]:
    return [lrn for lrn in ROWS if lrn in learners] + sorted(learners - set(ROWS) - {"random"})


def table_md(summary: pl.DataFrame) -> list[str]:
    """Table 5.6 as Markdown: ours, then the thesis's cell on the next line of each row."""
    cell = {(r["learner"], r["planner"]): r for r in summary.iter_rows(named=True)}
    rnd = cell.get(("random", "Random"))
    rtxt = f"{_fmt(rnd['mean'], 3)} ± {_fmt(rnd['sd'], 3)} (n = {rnd['n']})" if rnd else "–"
    lines = ["| Method | AP | MLS | Voting | QMDP | Random |", "|---|---|---|---|---|---|"]
    for lrn in _row_order({k[0] for k in cell}):
        ours, theirs = [], []
        for p in PLANNERS:
            c = cell.get((lrn, p))
            if c is None:
                ours.append("–")
            else:
                txt = f"{_fmt(c['mean'])} ± {_fmt(c['sd'])} / {_fmt(c['z'], sign=True)}"
                ours.append(f"**{txt}**" if c["better"] else txt)
            th = THESIS_5_6.get(lrn, {}).get(p)
            theirs.append(f"{th[0]:.2f} ± {th[1]:.2f} / {th[2]:+.2f}" if th else "–")
        lines.append(f"| {DISPLAY.get(lrn, lrn)} | " + " | ".join(ours) + f" | {rtxt} |")
        if lrn in THESIS_5_6:
            lines.append("| *thesis* | " + " | ".join(f"*{t}*" if t != "–" else t for t in theirs)
                         + f" | *{THESIS_RANDOM[0]:.3f} ± {THESIS_RANDOM[1]:.3f} (n = {THESIS_RANDOM[2]})* |")
    return lines


def distribution_md(sc: pl.DataFrame, summary: pl.DataFrame) -> list[str]:
    """Per row and planner over all trials: mean ± sd, 95% CI, quantiles and z against all random runs."""
    cell = {(r["learner"], r["planner"]): r for r in summary.iter_rows(named=True)}
    cells = (sc.filter(pl.col("learner") != "random").group_by(["learner", "planner"], maintain_order=True)
             .agg(pl.col("score")))
    vals = {(r["learner"], r["planner"]): np.asarray(r["score"], dtype=float) for r in cells.iter_rows(named=True)}
    lines = ["| Method | Planner | n | mean ± sd | 95% CI | min / q25 / median / q75 / max | z | eff. vs oracle |",
             "|---|---|---|---|---|---|---|---|"]
    for lrn in _row_order({k[0] for k in cell}):
        for p in PLANNERS:
            c = cell.get((lrn, p))
            if c is None:
                continue
            x = vals[(lrn, p)]
            cs = cell_stats(x, x)
            q = np.quantile(x, [0, 0.25, 0.5, 0.75, 1.0])
            lines.append(f"| {DISPLAY.get(lrn, lrn)} | {p} | {c['n']} | {_fmt(c['mean'], 3)} ± {_fmt(c['sd'], 3)} | "
                         f"[{_fmt(cs.ci_low, 3)}, {_fmt(cs.ci_high, 3)}] | "
                         + " / ".join(_fmt(float(v), 3) for v in q)
                         + f" | {_fmt(c['z'], sign=True)} | {_fmt(c['efficiency'], 2)} |")
    rnd = cell.get(("random", "Random"))
    if rnd:
        lines.append(f"| Random | – | {rnd['n']} | {_fmt(rnd['mean'], 3)} ± {_fmt(rnd['sd'], 3)} | | | | |")
    return lines


def identical_to(runs: pl.DataFrame, reference: str) -> dict[str, tuple[int, int]]:
    """Learned learners whose runs (actions from every start, every planner) equal ``reference``'s in a trial:
    {learner: (trials equal, trials compared)} for the learners equal in at least one trial."""
    key = ["trial", "planner", "start"]
    ref = runs.filter(pl.col("learner") == reference).select(*key, pl.col("actions").alias("_ref"))
    if ref.height == 0:
        return {}
    out: dict[str, tuple[int, int]] = {}
    for lrn in LEARNED:
        j = runs.filter(pl.col("learner") == lrn).select(*key, "actions").join(ref, on=key, how="inner")
        if j.height == 0:
            continue
        eq = (j.with_columns(pl.col("actions").eq_missing(pl.col("_ref")).alias("eq"))
              .group_by("trial").agg(pl.col("eq").all()))
        k = int(eq["eq"].sum())
        if k:
            out[lrn] = (k, eq.height)
    return out


def best_learned(summary: pl.DataFrame) -> dict[str, Any] | None:
    """The learned (learner, planner) cell with the highest mean (ties: the first in row order)."""
    rows = [r for r in summary.iter_rows(named=True) if r["learner"] in LEARNED]
    if not rows:
        return None
    order = {lrn: i for i, lrn in enumerate(LEARNED)}
    rows.sort(key=lambda r: (-r["mean"], order[r["learner"]], PLANNERS.index(r["planner"])))
    return rows[0]


def percept_stats(quantized: list[Item] | None, truth: list[Item] | None) -> list[dict[str, Any]]:
    """Per trial: symbols used, symbols seen at more than one true state (aliasing), states seen with more than
    one symbol (non-repeatability), and the largest drift from the grid (truth pos_err_in)."""
    if not quantized or not truth:
        return []
    tr_by = {tuple(sorted(it.coords.items())): it.value for it in truth}
    out = []
    for it in quantized:
        key = tuple(sorted(it.coords.items()))
        if key not in tr_by:
            continue
        t = tr_by[key]
        j = (it.value.select("episode", "step", "obs")
             .join(t.select("episode", "step", "state", *(["pos_err_in"] if "pos_err_in" in t.columns else [])),
                   on=["episode", "step"], how="inner"))
        per_sym = j.group_by("obs").agg(pl.col("state").n_unique().alias("n"))
        per_state = j.group_by("state").agg(pl.col("obs").n_unique().alias("n"))
        out.append({"coords": dict(it.coords), "symbols": int(j["obs"].n_unique()),
                    "aliased_symbols": int((per_sym["n"] > 1).sum()),
                    "states": int(j["state"].n_unique()),
                    "split_states": int((per_state["n"] > 1).sum()),
                    "max_drift_in": float(j["pos_err_in"].max()) if "pos_err_in" in j.columns else float("nan")})
    return sorted(out, key=lambda d: tuple(sorted(d["coords"].items())))


def figure(summary: pl.DataFrame) -> Any:
    """Ours (bars, mean ± sd over the table trials) vs the thesis (black ticks) per row and planner."""
    from matplotlib.figure import Figure as MplFigure

    cell = {(r["learner"], r["planner"]): r for r in summary.iter_rows(named=True)}
    rows = _row_order({k[0] for k in cell})
    fig = MplFigure(figsize=(11, 4.2), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    width = 0.2
    colors = ("#4477aa", "#66ccee", "#228833", "#ccbb44")
    for j, p in enumerate(PLANNERS):
        xs = np.arange(len(rows)) + (j - 1.5) * width
        m = [cell[(r, p)]["mean"] if (r, p) in cell else np.nan for r in rows]
        s = [cell[(r, p)]["sd"] if (r, p) in cell else np.nan for r in rows]
        ax.bar(xs, m, width, yerr=s, color=colors[j], label=p, capsize=2, error_kw={"lw": 0.8})
        th = [THESIS_5_6.get(r, {}).get(p, (np.nan,))[0] for r in rows]
        ax.scatter(xs, th, marker="_", s=120, color="black", zorder=3, label="thesis" if j == 0 else None)
    rnd = cell.get(("random", "Random"))
    if rnd:
        ax.axhline(rnd["mean"], color="grey", ls="--", lw=1, label=f"random ({rnd['mean']:.3f})")
    ax.axhline(THESIS_RANDOM[0], color="black", ls=":", lw=1, label=f"thesis random ({THESIS_RANDOM[0]})")
    ax.set_xticks(np.arange(len(rows)), [DISPLAY.get(r, r) for r in rows], rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("mean reward over start states")
    ax.set_ylim(0, 1)
    ax.set_title("Table 5.6: closed-loop reward in World A, ours (bars, ± sd over trials) vs the thesis (ticks)",
                 fontsize=9)
    ax.legend(fontsize=7, ncol=4, loc="upper left")
    return fig


def _example() -> tuple[dict[str, Any], dict[str, Any]]:
    rows: dict[str, list[Any]] = {k: [] for k in ("world", "learner", "planner", "trial", "run", "start", "actions",
                                                   "reward")}
    rng = np.random.default_rng(0)
    for trial in range(2):
        for lrn, planners, runs in (("true", PLANNERS, 1), ("oracle", PLANNERS, 1), ("smtc_cbf", PLANNERS, 1),
                                    ("random", ("Random",), 3)):
            for p in planners:
                for r in range(runs):
                    for s in range(3):
                        a = int(rng.integers(-1, 5))
                        rows["world"].append("A")
                        rows["learner"].append(lrn)
                        rows["planner"].append(p)
                        rows["trial"].append(trial)
                        rows["run"].append(r)
                        rows["start"].append(s)
                        rows["actions"].append(None if a < 0 else a)
                        rows["reward"].append(0.0 if a < 0 else 0.9 ** (a + 1))
    df = pl.DataFrame(rows, schema={"world": pl.String, "learner": pl.String, "planner": pl.String,
                                    "trial": pl.Int32, "run": pl.Int32, "start": pl.Int32, "actions": pl.Int32,
                                    "reward": pl.Float64})
    items = [Item({"trial": t}, df.filter(pl.col("trial") == t)) for t in range(2)]
    return {"baselines": items}, {"table_trials": 1}


def _runs_input(doc: str) -> Input:
    return Input(RUNS, many=True, optional=True, doc=doc)


@stage(
    name="nomad_table",
    kind="report",
    inputs={"baselines": _runs_input("true, percept_as_state, uninformed and random rows"),
            "oracle": _runs_input("oracle-label rows"),
            "smtc": _runs_input("SMTC rows"), "bfmm": _runs_input("BFMM rows"),
            "baum_welch": _runs_input("Baum-Welch rows"), "sga": _runs_input("SGA rows"),
            "quantized": Input(TRACE, many=True, optional=True, doc="the quantized training traces"),
            "truth": Input(TRUTH, many=True, optional=True, doc="their truth (states, drift)")},
    params=[Param("table_trials", int, default=5, ge=1,
                  doc="Table 5.6 is laid out from trials 0..table_trials-1 (the thesis: 5)"),
            Param("max_actions", int, default=10, ge=1, doc="the runs' action budget (for the exact values)"),
            *WORLD_PARAMS, *ROBOT_PARAMS],
    outputs={"table": Text(suffix=".md"), "summary": Table(TABLE_56), "summary_all": Table(TABLE_56),
             "figure": Figure()},
    example=_example,
)
def nomad_table(*, table_trials: int, max_actions: int, world: str, worlds: dict[str, Any],
                quantized: list[Item] | None = None, truth: list[Item] | None = None, **rest: Any) -> dict[str, Any]:
    """Table 5.6 (mean ± sd / z, thesis beside ours), distributions over all trials, best result, efficiency."""
    slots = {k: rest.pop(k, None) for k in SLOTS}
    robot = rest
    runs = gather_runs(slots)
    sc_all = scores(runs)
    sc = sc_all.filter(pl.col("trial") < table_trials)
    summary = summarize(sc, with_thesis=True)
    summary_all = summarize(sc_all, with_thesis=False)
    n_trials = sc_all["trial"].n_unique()
    t_trials = sc["trial"].n_unique()
    lines = ["# Thesis Table 5.6: learning and planning with the infrared grid robot (World A)", "",
             f"Each cell: mean ± sd / z over {t_trials} trials (trials 0..{t_trials - 1}; a trial = an independent "
             "200-step exploration trace, k-means codebook, learning run and closed-loop evaluation from all 12 start "
             "states). **Bold**: significantly better than random actions (z > 1.96). The thesis's cell is on the "
             "line below ours (its z: see the note).", ""]
    lines += table_md(summary)
    lines += ["", reward_protocol(load_world(world, worlds, robot_from_params(robot)), max_actions), ""]
    alt = summarize(scores(runs.filter(pl.col("trial") < table_trials), offset_shift=-1), with_thesis=False)
    acell = {(r["learner"], r["planner"]): r for r in alt.iter_rows(named=True)}
    cell = {(r["learner"], r["planner"]): r for r in summary.iter_rows(named=True)}
    lines += ["| row | ours, 0.9^(a+1) (used) | ours, 0.9^a | thesis |", "|---|---|---|---|"]
    for lrn, p, label in (("true", "AP", "True (AP; all planners alike)"), ("random", "Random", "Random")):
        c, a = cell.get((lrn, p)), acell.get((lrn, p))
        th = THESIS_RANDOM[:2] if lrn == "random" else THESIS_5_6["true"]["AP"][:2]
        if c and a:
            lines.append(f"| {label} | {_fmt(c['mean'], 3)} ± {_fmt(c['sd'], 3)} | {_fmt(a['mean'], 3)} ± "
                         f"{_fmt(a['sd'], 3)} | {th[0]:.3f} ± {th[1]:.3f} |")
    lines += ["", Z_NOTE, ""]
    lines += ["## Departures from the thesis", "", render_markdown(for_experiment("nomad"), heading_level=3)]
    tz = [(lrn, p, v[2], z_statistic(v[0], v[1], 5, THESIS_RANDOM[0], THESIS_RANDOM[1], 55))
          for lrn, row in THESIS_5_6.items() for p, v in row.items() if p == "AP"]
    lines.append("Thesis z (AP column) printed / by the printed formula from its own means and sd: "
                 + "; ".join(f"{DISPLAY[lrn]} {z:+.2f} / {zf:+.2f}" for lrn, _, z, zf in tz) + ".")
    lines.append("")
    best = best_learned(summary)
    if best:
        tru = cell.get(("true", best["planner"]))
        orc = cell.get(("oracle", best["planner"]))
        pas = cell.get(("percept_as_state", best["planner"]))
        lines += ["## Best learned result", "",
                  f"{DISPLAY[best['learner']]} with {best['planner']}: {best['mean']:.3f} ± {best['sd']:.3f} "
                  f"(z {_fmt(best['z'], sign=True)}) over {best['n']} trials, against "
                  f"{_fmt(tru['mean'] if tru else None, 3)} for the true model and "
                  f"{_fmt(orc['mean'] if orc else None, 3)} for the oracle-label model: efficiency "
                  f"{_fmt(best['efficiency'], 2)} against the oracle, "
                  f"{_fmt(best['mean'] / tru['mean'] if tru and tru['mean'] else None, 2)} against the true model; "
                  f"the model with no hidden state (percept = state) earns {_fmt(pas['mean'] if pas else None, 3)} "
                  f"with the same planner. The thesis's best: SMTC cbf 0.33 against 0.65 true (0.51 of it).", ""]
        best_all = best_learned(summary_all)
        if best_all:
            lines += [f"Over all {n_trials} trials the best learned cell is {DISPLAY[best_all['learner']]} with "
                      f"{best_all['planner']}: {best_all['mean']:.3f} ± {best_all['sd']:.3f}, efficiency "
                      f"{_fmt(best_all['efficiency'], 2)} against the oracle.", ""]
    lines += ["## Efficiency against the oracle-label model (mean / the oracle's mean, same planner)", "",
              "| Method | " + " | ".join(PLANNERS) + " |", "|---|---|---|---|---|"]
    for lrn in [r for r in _row_order({k[0] for k in cell}) if r not in ("oracle", "true")]:
        lines.append(f"| {DISPLAY.get(lrn, lrn)} | "
                     + " | ".join(_fmt(cell[(lrn, p)]["efficiency"]) if (lrn, p) in cell else "–" for p in PLANNERS)
                     + " |")
    same = identical_to(runs, "percept_as_state")
    if same:
        lines += ["", "Learned models whose runs equal those of the percept = state model (no hidden state) from every "
                  "start state, in every trial and with every planner: "
                  + ", ".join(f"{DISPLAY.get(lrn, lrn)} ({k}/{n} trials)" for lrn, (k, n) in same.items())
                  + ". With as many k-means symbols in use as states to learn (12), SMTC's K-1 cuts of its spanning "
                  "tree are exactly the edges between different symbols, so the c, cb, cf and cbf variants return the "
                  "percept partition.", ""]
    lines += ["", f"## Distributions over all {n_trials} trials (exploration seeds)", "",
              "z against all random runs of those trials; the rewards are far from Gaussian (most runs either go "
              "straight to the goal or never reach it), so look at the quantiles.", ""]
    lines += distribution_md(sc_all, summary_all)
    ps = percept_stats(quantized, truth)
    if ps:
        alias = np.array([d["aliased_symbols"] for d in ps])
        split = np.array([d["split_states"] for d in ps])
        drift = np.array([d["max_drift_in"] for d in ps])
        lines += ["", "## How aliased the k-means percepts were", "",
                  f"Over {len(ps)} training traces: symbols seen at two or more true states (aliasing): "
                  f"median {np.median(alias):g}, range {alias.min()}-{alias.max()} (the designed aliasing of "
                  "(50,25,0)/(50,25,180) and (50,25,90)/(50,25,270) gives 2; 0 in "
                  f"{int((alias == 0).sum())} traces, where the drift from the grid made those readings "
                  "distinguishable); states seen with two or more symbols: median "
                  f"{np.median(split):g}, range {split.min()}-{split.max()}; largest drift from the grid within "
                  f"a 200-step trace: median {np.median(drift):.2f} in, max {drift.max():.2f} in (the thesis: "
                  "under 0.5 in).", "",
                  "| trial | symbols used | aliased symbols | states with >1 symbol | max drift (in) |",
                  "|---|---|---|---|---|"]
        for d in ps:
            lines.append(f"| {d['coords'].get('trial', '')} | {d['symbols']} | {d['aliased_symbols']} | "
                         f"{d['split_states']} | {d['max_drift_in']:.2f} |")
    return {"table": "\n".join(lines) + "\n", "summary": summary, "summary_all": summary_all,
            "figure": figure(summary)}
