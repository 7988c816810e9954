"""Report stage: gathers every benchmark row and lays out thesis Tables 5.1-5.5 with our figures.

Each input slot gathers the ROWS of one node (all its (world, trial) instances); the slots only group the
wiring -- every row names its own learner, and rows repeated across slots are kept once, so a slot may be
wired to any ROWS node when its learner is absent.

Outputs: ``rows`` (all rows), ``summary`` (SUMMARY: per (world, learner, planner) cell mean, sd, 95% CI, z of
thesis 5.4 against the simulated random baseline, significance, the thesis's value, efficiency vs the
oracle), ``tables`` (Markdown laid out like Tables 5.1-5.5: AP, MLS, Voting, QMDP, Avg, Random, with the
thesis's value in parentheses, bold = significantly better than random) and ``figure`` (PNG heat map of the
planner-averaged reward per learner and world).
"""

from __future__ import annotations

import math

import numpy as np
import polars as pl

from statemerge.algorithms.evaluation import cell_stats
from statemerge.datasets.benchmark_worlds import DISPLAY_NAMES, WORLD_NAMES
from statemerge.datasets.thesis_tables import TABLE_TITLES, thesis_value
from statemerge.pipeline import Figure, Input, Item, Param, Table, Text, stage
from statemerge.schemas.benchmark import ROWS, SUMMARY

PLANNER_COLS = ("AP", "MLS", "Voting", "QMDP")
SLOTS = ("true", "random", "oracle", "smtc", "bfmm", "baum_welch", "sga", "other")
_KEY = ["world", "learner", "planner", "trial"]
_ROW_SCHEMA = {"world": pl.String, "learner": pl.String, "planner": pl.String, "trial": pl.Int32,
               "reward": pl.Float64}

KNOWN_DIFFERENCES = """\
Known differences from the thesis (documented, not fitted):

* Random column: ours is the exact expectation of uniformly random actions (linear system); the thesis
  simulated it. Easy 8: exact 0.520 vs the thesis's ~0.55. Gold: the thesis's random agent seems to choose
  only among the two moves (exact 0.317 / 0.220 that way, close to its 0.30 / 0.22); ours chooses among all
  four actions (0.496 / 0.309).
* Easy 4 AL, Voting with the true model: state 2 has an exact tie (a1 and a2 both reach the goal in two
  steps); ties go to the lowest index, giving 0.860; the other choice gives 0.903 (thesis 0.885, a mix).
* z: the thesis's pooled formula (5.4), against the simulated random trials; bold = z > 1.96.
"""


def thesis_table_of(learner: str) -> str | None:
    """Which thesis table a learner's row is compared with (SMTC variants all with Table 5.4)."""
    if learner.startswith("smtc"):
        return "5.4"
    return {"sga": "5.1", "baum_welch": "5.2", "bfmm": "5.3", "true": "5.5"}.get(learner)


def gather(slots: dict[str, list[Item] | None]) -> pl.DataFrame:
    """All rows of all slots, exact duplicates (same world, learner, planner, trial) kept once."""
    parts = [pl.DataFrame(it.value).cast(_ROW_SCHEMA) for items in slots.values() if items for it in items]
    if not parts:
        return pl.DataFrame(schema=_ROW_SCHEMA)
    return pl.concat(parts).unique(subset=_KEY, keep="first", maintain_order=True).sort(_KEY)


def summarize(rows: pl.DataFrame, random_learner: str = "random", oracle: str = "oracle") -> pl.DataFrame:
    """SUMMARY rows: one per (world, learner, planner) plus an "Avg" planner (per-trial mean of the four)."""
    avg = (rows.filter(pl.col("planner").is_in(PLANNER_COLS))
           .sort(["world", "learner", "trial", "planner"])  # a fixed summation order: byte-identical output
           .group_by(["world", "learner", "trial"], maintain_order=True).agg(pl.col("reward").mean())
           .with_columns(pl.lit("Avg").alias("planner")).select(_ROW_SCHEMA.keys()))
    allrows = pl.concat([rows, avg.cast(_ROW_SCHEMA)])
    rand = {w: allrows.filter((pl.col("world") == w) & (pl.col("learner") == random_learner))["reward"].to_numpy()
            for w in allrows["world"].unique().to_list()}
    exact = {r["world"]: r["reward"] for r in rows.filter(pl.col("learner") == random_learner + "_exact")
             .iter_rows(named=True)}
    out: list[dict] = []
    cells = allrows.group_by(["world", "learner", "planner"], maintain_order=True).agg(pl.col("reward"))
    means = {(r["world"], r["learner"], r["planner"]): float(np.mean(r["reward"])) for r in cells.iter_rows(named=True)}
    for r in cells.sort(["world", "learner", "planner"]).iter_rows(named=True):
        x = np.asarray(r["reward"], dtype=float)
        rr = rand.get(r["world"], np.array([]))
        is_random = r["learner"].startswith(random_learner)
        if len(rr) and not is_random:
            cs = cell_stats(x, rr)
            z, better = cs.z, cs.better
            mean_r = float(rr.mean())
        else:
            cs = cell_stats(x, x)
            z, better, mean_r = None, None, (float(rr.mean()) if len(rr) else None)
        tab = thesis_table_of(r["learner"])
        col = "Random" if r["planner"] == "Random" else r["planner"]
        th = thesis_value(tab, r["world"], col) if tab else None
        orc = means.get((r["world"], oracle, r["planner"]))
        eff = cs.mean / orc if orc and not is_random else None
        out.append({"world": r["world"], "learner": r["learner"], "planner": r["planner"], "n": cs.n,
                    "mean": cs.mean, "sd": cs.sd, "ci_low": cs.ci_low, "ci_high": cs.ci_high,
                    "mean_random": mean_r, "random_exact": exact.get(r["world"]),
                    "z": z, "better": better, "thesis": th, "efficiency": eff})
    schema = {"world": pl.String, "learner": pl.String, "planner": pl.String, "n": pl.Int32, "mean": pl.Float64,
              "sd": pl.Float64, "ci_low": pl.Float64, "ci_high": pl.Float64, "mean_random": pl.Float64,
              "random_exact": pl.Float64, "z": pl.Float64, "better": pl.Boolean, "thesis": pl.Float64,
              "efficiency": pl.Float64}
    return pl.DataFrame(out, schema=schema)


def _fmt(v: float | None) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3f}"


def markdown(summary: pl.DataFrame, random_learner: str = "random") -> str:
    """Tables laid out like the thesis's 5.1-5.5, one per learner, then z and efficiency overviews."""
    cell = {(r["world"], r["learner"], r["planner"]): r for r in summary.iter_rows(named=True)}
    learners = sorted({lrn for (_, lrn, _) in cell if not lrn.startswith(random_learner)},
                      key=lambda s: (thesis_table_of(s) or "9", s))
    worlds = [w for w in WORLD_NAMES if any(k[0] == w for k in cell)]
    lines = ["# Benchmark POMDPs: thesis Tables 5.1-5.5 reproduced", "",
             "Each cell: our mean over trials (the thesis's published value in parentheses). **Bold**: "
             "significantly better than random actions (z > 1.96, thesis 5.4 formula). Random: exact "
             "expectation (ours) / simulated mean, thesis value in parentheses.", "", KNOWN_DIFFERENCES]
    for lrn in learners:
        tab = thesis_table_of(lrn)
        title = f"Table {tab} ({TABLE_TITLES[tab]})" if tab else "no thesis table"
        n = max((cell[k]["n"] for k in cell if k[1] == lrn), default=0)
        lines += [f"## {lrn} — {title}, {n} trials", "",
                  "| World | AP | MLS | Voting | QMDP | Avg | Random |", "|---|---|---|---|---|---|---|"]
        for w in worlds:
            row = [DISPLAY_NAMES[w]]
            for p in (*PLANNER_COLS, "Avg"):
                c = cell.get((w, lrn, p))
                if c is None:
                    row.append("–")
                    continue
                v = _fmt(c["mean"])
                if c["better"]:
                    v = f"**{v}**"
                row.append(f"{v} ({_fmt(c['thesis'])})" if c["thesis"] is not None else v)
            rc = cell.get((w, random_learner, "Random"))
            ex = cell.get((w, random_learner + "_exact", "Random"))
            th = thesis_value(tab, w, "Random") if tab else None
            rtxt = f"{_fmt(ex['mean']) if ex else '–'} / {_fmt(rc['mean']) if rc else '–'}"
            row.append(rtxt + (f" ({_fmt(th)})" if th is not None else ""))
            lines.append("| " + " | ".join(row) + " |")
        lines += ["", "z vs random (AP, MLS, Voting, QMDP, Avg): " + "; ".join(
            f"{DISPLAY_NAMES[w]} " + " ".join(
                ("–" if cell.get((w, lrn, p)) is None or cell[(w, lrn, p)]["z"] is None
                 else f"{cell[(w, lrn, p)]['z']:.1f}") for p in (*PLANNER_COLS, "Avg"))
            for w in worlds), ""]
    eff_learners = [lrn for lrn in learners if lrn not in ("true", "oracle")]
    if any(cell.get((w, "oracle", "Avg")) for w in worlds):
        lines += ["## Learner efficiency (planner-averaged reward / the oracle's)", "",
                  "| World | " + " | ".join(eff_learners) + " |", "|---" * (len(eff_learners) + 1) + "|"]
        for w in worlds:
            vals = [_fmt(cell[(w, lrn, "Avg")]["efficiency"]) if (w, lrn, "Avg") in cell else "–"
                    for lrn in eff_learners]
            lines.append(f"| {DISPLAY_NAMES[w]} | " + " | ".join(vals) + " |")
        lines.append("")
    return "\n".join(lines) + "\n"


def figure(summary: pl.DataFrame, random_learner: str = "random"):
    """Heat map: planner-averaged reward per learner (rows) and world (columns), annotated."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    avg = summary.filter(pl.col("planner") == "Avg")
    exact = summary.filter(pl.col("learner") == random_learner + "_exact")
    worlds = [w for w in WORLD_NAMES if w in set(summary["world"].to_list())]
    learners = sorted(set(avg["learner"].to_list()), key=lambda s: (thesis_table_of(s) or "9", s))
    names = learners + ["random (exact)"]
    M = np.full((len(names), len(worlds)), np.nan)
    for r in avg.iter_rows(named=True):
        M[learners.index(r["learner"]), worlds.index(r["world"])] = r["mean"]
    for r in exact.iter_rows(named=True):
        M[-1, worlds.index(r["world"])] = r["mean"]
    # the thesis's published Avg beside ours (SMTC variants all against Table 5.4; random: Table 5.5's)
    Th = np.full_like(M, np.nan)
    for i, lrn in enumerate(names):
        tab = "5.5" if lrn == "random (exact)" else thesis_table_of(lrn)
        col = "Random" if lrn == "random (exact)" else "Avg"
        for j, w in enumerate(worlds):
            v = thesis_value(tab, w, col) if tab else None
            Th[i, j] = np.nan if v is None else v
    fig, axes = plt.subplots(2, 1, figsize=(2.5 + 0.75 * len(worlds), 2.6 + 0.8 * len(names)), sharex=True,
                             layout="constrained")
    for ax, data, title in ((axes[0], M, "ours (mean of AP/MLS/Voting/QMDP and trials)"),
                            (axes[1], Th, "thesis, published (Tables 5.1-5.5, Avg)")):
        im = ax.imshow(data, vmin=0, vmax=1, cmap="viridis", aspect="auto")
        for i in range(data.shape[0]):
            for j in range(data.shape[1]):
                if not np.isnan(data[i, j]):
                    ax.text(j, i, f"{data[i, j]:.2f}", ha="center", va="center", fontsize=7,
                            color="white" if data[i, j] < 0.6 else "black")
        ax.set_yticks(range(len(names)), names, fontsize=8)
        ax.set_title(title, fontsize=9)
    axes[1].set_xticks(range(len(worlds)), [DISPLAY_NAMES[w] for w in worlds], rotation=45, ha="right", fontsize=8)
    fig.colorbar(im, ax=axes, fraction=0.02)
    return fig


def _example() -> tuple[dict, dict]:
    from statemerge.stages.benchmark_baselines import random_baseline, true_model_baseline

    rnd = random_baseline.func(world="hard4_al", trials=4, seed=0, moves_only=False)["rows"]
    true = true_model_baseline.func(**true_model_baseline.validate_params({"world": "hard4_al", "trials": 2}))
    return {"random": [Item({"world": "hard4_al"}, rnd)], "true": [Item({"world": "hard4_al"}, true["rows"])]}, {}


@stage(
    name="benchmark_tables",
    kind="report",
    inputs={s: Input(ROWS, many=True, optional=True, doc=f"rows of the {s} node(s)") for s in SLOTS},
    params=[Param("random_learner", str, default="random", doc="learner name of the simulated random rows"),
            Param("oracle_learner", str, default="oracle",
                  doc="learner name of the oracle (efficiency denominator)")],
    outputs={"rows": Table(ROWS), "summary": Table(SUMMARY), "tables": Text(suffix=".md"), "figure": Figure()},
    example=_example,
)
def benchmark_tables(*, random_learner: str, oracle_learner: str, **slots: list[Item] | None) -> dict:
    """Tables 5.1-5.5 side by side with the thesis: summary statistics, Markdown tables and a figure."""
    rows = gather(slots)
    summary = summarize(rows, random_learner, oracle_learner)
    return {"rows": rows, "summary": summary, "tables": markdown(summary, random_learner),
            "figure": figure(summary, random_learner)}
