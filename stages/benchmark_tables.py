"""Report stage: gathers every benchmark row and lays out thesis Tables 5.1-5.5 with our figures and baselines.

One gathering input, ``rows``: the ROWS of any number of learner and baseline nodes (wire a list,
``rows = ["true.rows", "random.rows", "eval_smtc.rows", ...]``). Every row names its own learner, so adding a
row to the tables is configuration: a learner node, its evaluation node, and one more entry in that list.
Rows learned from an exploration trace carry the trace's ``protocol`` sweep coordinate (when the experiment
has one); rows without it (true model, random actions) belong to every protocol. The optional
``exploration`` input (EXPLORATION, ground truth) gives the goal visits per trace.

Outputs: ``rows`` (TABLE_ROWS), ``summary`` (SUMMARY: per (protocol, world, learner, planner) cell mean, sd,
95% CI, z of thesis 5.4 against the simulated random baseline and against the uninformed model, bold, the
thesis's value, efficiency vs the oracle), ``tables`` (Markdown: the tables of the default protocol, the
checks of the baselines, the exploration-protocol table and the departures from the thesis),
``protocols`` (Markdown: the full tables of every protocol) and ``figure`` (PNG heat map).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np
import polars as pl

from statemerge.algorithms.evaluation import cell_stats
from statemerge.datasets.benchmark_worlds import DISPLAY_NAMES, WORLD_NAMES
from statemerge.datasets.thesis_tables import TABLE_TITLES, thesis_value
from statemerge.departures import for_experiment, render_markdown
from statemerge.pipeline import Figure, Input, Item, Param, Table, Text, stage
from statemerge.schemas.benchmark import EXPLORATION, ROWS, SUMMARY, TABLE_ROWS

PLANNER_COLS = ("AP", "MLS", "Voting", "QMDP")
_KEY = ["protocol", "world", "learner", "planner", "trial"]
_ROW_SCHEMA: Any = {"world": pl.String, "learner": pl.String, "planner": pl.String, "trial": pl.Int32,
               "reward": pl.Float64, "protocol": pl.String}
#: baselines first, then the thesis's learners in table order, then any other learner alphabetically
_BASELINE_ORDER = ("true", "true_lowest", "oracle", "uninformed", "percept_as_state", "ioalergia")


def thesis_table_of(learner: str) -> str | None:
    """Which thesis table a learner's row is compared with (SMTC variants all with Table 5.4)."""
    if learner.startswith("smtc"):
        return "5.4"
    return {"sga": "5.1", "baum_welch": "5.2", "bfmm": "5.3", "true": "5.5", "true_lowest": "5.5"}.get(learner)


def learner_order(learner: str) -> tuple[int, str, str]:
    if learner in _BASELINE_ORDER:
        return (0, f"{_BASELINE_ORDER.index(learner):02d}", learner)
    tab = thesis_table_of(learner)
    return (1, tab, learner) if tab else (2, "", learner)


def gather(items: Iterable[Item]) -> pl.DataFrame:
    """All rows, with the ``protocol`` coordinate of their item (null if none); exact duplicates kept once."""
    parts = []
    for it in items:
        df = pl.DataFrame(it.value)
        proto = it.coords.get("protocol")
        parts.append(df.with_columns(pl.lit(None if proto is None else str(proto), dtype=pl.String)
                                     .alias("protocol")).cast(_ROW_SCHEMA).select(list(_ROW_SCHEMA)))
    if not parts:
        return pl.DataFrame(schema=_ROW_SCHEMA)
    return (pl.concat(parts).unique(subset=_KEY, keep="first", maintain_order=True)
            .sort(_KEY, nulls_last=False))


def summarize(rows: pl.DataFrame, random_learner: str = "random", oracle: str = "oracle",
              uninformed: str = "uninformed") -> pl.DataFrame:
    """SUMMARY rows of one protocol's rows: one per (world, learner, planner) plus an "Avg" planner."""
    avg = (rows.filter(pl.col("planner").is_in(PLANNER_COLS))
           .sort(["world", "learner", "trial", "planner"])  # a fixed summation order: byte-identical output
           .group_by(["world", "learner", "trial"], maintain_order=True).agg(pl.col("reward").mean())
           .with_columns(pl.lit("Avg").alias("planner")))
    allrows = pl.concat([rows.select(["world", "learner", "planner", "trial", "reward"]),
                         avg.select(["world", "learner", "planner", "trial", "reward"])])
    rand = {w: allrows.filter((pl.col("world") == w) & (pl.col("learner") == random_learner))["reward"].to_numpy()
            for w in allrows["world"].unique().to_list()}
    exact = {r["world"]: r["reward"] for r in rows.filter(pl.col("learner") == random_learner + "_exact")
             .iter_rows(named=True)}
    cells = (allrows.sort(["world", "learner", "planner", "trial"])
             .group_by(["world", "learner", "planner"], maintain_order=True).agg(pl.col("reward")))
    rewards = {(r["world"], r["learner"], r["planner"]): np.asarray(r["reward"], dtype=float)
               for r in cells.iter_rows(named=True)}
    out: list[dict[str, Any]] = []
    for (world, learner, planner), x in rewards.items():
        rr = rand.get(world, np.array([]))
        is_random = learner.startswith(random_learner)
        cs = cell_stats(x, rr if len(rr) and not is_random else x)
        z = cs.z if len(rr) and not is_random else None
        better = cs.better if z is not None else None
        un = rewards.get((world, uninformed, planner))
        zu = bu = None
        if un is not None and learner != uninformed and not is_random:
            cu = cell_stats(x, un)
            zu, bu = cu.z, cu.better
        bold = None if better is None else bool(better and (bu is None or bu))
        tab = thesis_table_of(learner)
        th = thesis_value(tab, world, planner) if tab else None
        orc = rewards.get((world, oracle, planner))
        eff = cs.mean / float(orc.mean()) if orc is not None and orc.mean() and not is_random else None
        out.append({"world": world, "learner": learner, "planner": planner, "n": cs.n, "mean": cs.mean,
                    "sd": cs.sd, "ci_low": cs.ci_low, "ci_high": cs.ci_high,
                    "mean_random": float(rr.mean()) if len(rr) else None, "random_exact": exact.get(world),
                    "z": z, "better": better, "z_uninformed": zu, "better_uninformed": bu, "bold": bold,
                    "thesis": th, "efficiency": eff})
    return pl.DataFrame(out, schema=_SUMMARY_SCHEMA)


_SUMMARY_SCHEMA = {"world": pl.String, "learner": pl.String, "planner": pl.String, "n": pl.Int32,
                   "mean": pl.Float64, "sd": pl.Float64, "ci_low": pl.Float64, "ci_high": pl.Float64,
                   "mean_random": pl.Float64, "random_exact": pl.Float64, "z": pl.Float64, "better": pl.Boolean,
                   "z_uninformed": pl.Float64, "better_uninformed": pl.Boolean, "bold": pl.Boolean,
                   "thesis": pl.Float64, "efficiency": pl.Float64}


def _fmt(v: float | None) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3f}"


class _Cells:
    """One protocol's SUMMARY rows by (world, learner, planner), and the trial rewards of each cell."""

    def __init__(self, summary: pl.DataFrame, raw: dict[tuple[str, str, str], np.ndarray]) -> None:
        self.raw = raw
        self.c = {(r["world"], r["learner"], r["planner"]): r for r in summary.iter_rows(named=True)}
        self.worlds = [w for w in WORLD_NAMES if any(k[0] == w for k in self.c)]
        self.learners = sorted({lrn for (_, lrn, _) in self.c}, key=learner_order)

    def get(self, w: str, lrn: str, p: str) -> dict[str, Any] | None:
        return self.c.get((w, lrn, p))


def learner_tables(cells: _Cells, random_learner: str, protocol: str | None) -> list[str]:
    """One table per learner laid out like the thesis's 5.1-5.5, with z against random and uninformed."""
    lines: list[str] = []
    for lrn in (x for x in cells.learners if not x.startswith(random_learner)):
        tab = thesis_table_of(lrn)
        title = f"Table {tab} ({TABLE_TITLES[tab]})" if tab else "no thesis table"
        n = max((v["n"] for k, v in cells.c.items() if k[1] == lrn), default=0)
        lines += [f"### {lrn} — {title}, {n} trials" + (f", protocol {protocol}" if protocol else ""), "",
                  "| World | AP | MLS | Voting | QMDP | Avg | Random |", "|---|---|---|---|---|---|---|"]
        for w in cells.worlds:
            row = [DISPLAY_NAMES[w]]
            for p in (*PLANNER_COLS, "Avg"):
                c = cells.get(w, lrn, p)
                if c is None:
                    row.append("–")
                    continue
                v = _fmt(c["mean"])
                v = f"**{v}**" if c["bold"] else v
                row.append(f"{v} ({_fmt(c['thesis'])})" if c["thesis"] is not None else v)
            rc, ex = cells.get(w, random_learner, "Random"), cells.get(w, random_learner + "_exact", "Random")
            th = thesis_value(tab, w, "Random") if tab else None
            rtxt = f"{_fmt(ex['mean']) if ex else '–'} / {_fmt(rc['mean']) if rc else '–'}"
            row.append(rtxt + (f" ({_fmt(th)})" if th is not None else ""))
            lines.append("| " + " | ".join(row) + " |")

        lines += ["", "z vs random (AP, MLS, Voting, QMDP, Avg): " + _zs(cells, lrn, "z"), ""]
        if any(c["z_uninformed"] is not None for k, c in cells.c.items() if k[1] == lrn):
            lines += ["z vs uninformed (AP, MLS, Voting, QMDP, Avg): " + _zs(cells, lrn, "z_uninformed"), ""]
    return lines


def _zs(cells: _Cells, lrn: str, key: str) -> str:
    return "; ".join(f"{DISPLAY_NAMES[w]} " + " ".join(
        "–" if (c := cells.get(w, lrn, p)) is None or c[key] is None else f"{c[key]:.1f}"
        for p in (*PLANNER_COLS, "Avg")) for w in cells.worlds)


def bold_counts(cells: _Cells, random_learner: str) -> tuple[int, int, int]:
    """(cells, bold under the thesis's rule = beats random, bold under ours = beats random and uninformed),
    over the four planners of every learner but the baselines that define the rules (random, uninformed*)."""
    n = old = new = 0
    for (_, lrn, p), c in cells.c.items():
        if p not in PLANNER_COLS or lrn.startswith(random_learner) or lrn.startswith("uninformed") \
                or c["better"] is None:
            continue
        n += 1
        old += bool(c["better"])
        new += bool(c["bold"])
    return n, old, new


def uninformed_check(cells: _Cells, random_learner: str, uninformed: str) -> list[str]:
    """The uninformed model's cells against random actions: the CI of each cell and whether it holds random."""
    if not any(k[1] == uninformed for k in cells.c):
        return []
    lines = ["| World | random (exact) | " + " | ".join(f"{p} mean [95% CI]" for p in (*PLANNER_COLS, "Avg"))
             + " | exact random inside every CI |", "|---" * 8 + "|"]
    inside_all = misses = 0
    for w in cells.worlds:
        ex = cells.get(w, random_learner + "_exact", "Random")
        r = ex["mean"] if ex else None
        row, ok = [DISPLAY_NAMES[w], _fmt(r)], True
        for p in (*PLANNER_COLS, "Avg"):
            c = cells.get(w, uninformed, p)
            if c is None:
                row.append("–")
                continue
            hit = r is not None and c["ci_low"] - 1e-12 <= r <= c["ci_high"] + 1e-12
            ok &= hit
            misses += not hit
            row.append(f"{_fmt(c['mean'])} [{_fmt(c['ci_low'])}, {_fmt(c['ci_high'])}]" + ("" if hit else " ✗"))
        inside_all += ok
        lines.append("| " + " | ".join(row) + f" | {'yes' if ok else 'no'} |")
    n_cells = sum(1 for w in cells.worlds for p in (*PLANNER_COLS, "Avg") if cells.get(w, uninformed, p))
    return [f"The uninformed model (uniform T, E, pi; the same goal percept; its Q ties exactly, under Q-learning "
            f"too, so every planner acts at random) holds the exact random value inside the 95% CI of every planner "
            f"cell in {inside_all} of {len(cells.worlds)} worlds, and inside {n_cells - misses} of its {n_cells} "
            "cells (a 95% CI misses the true mean in 5% of cells by construction; NA and AL worlds of one "
            "diagram share the uninformed row's seeds, so their rows are equal). ✗: the exact value lies outside.",
            "", *lines, ""]


def table_5_5(cells: _Cells) -> list[str]:
    """Table 5.5 under random ties, the lowest-index rule beside it, and the thesis."""
    if not any(k[1] == "true" for k in cells.c):
        return []
    lines = ["Each cell: random ties (lowest-index ties where they differ by more than 0.0005) [thesis].", "",
             "| World | AP | MLS | Voting | QMDP | Avg |", "|---|---|---|---|---|---|"]
    for w in cells.worlds:
        row = [DISPLAY_NAMES[w]]
        for p in (*PLANNER_COLS, "Avg"):
            c, lo = cells.get(w, "true", p), cells.get(w, "true_lowest", p)
            if c is None:
                row.append("–")
                continue
            txt = _fmt(c["mean"])
            if lo is not None and abs(lo["mean"] - c["mean"]) > 5e-4:
                txt += f" ({_fmt(lo['mean'])})"
            row.append(txt + f" [{_fmt(c['thesis'])}]")
        lines.append("| " + " | ".join(row) + " |")
    return [*lines, ""]


def peer_summary(cells: _Cells, peers: list[str], random_learner: str) -> list[str]:
    """Per aliased world: which learners beat each peer baseline significantly (z > 1.96, thesis formula)."""
    present = [p for p in peers if any(k[1] == p for k in cells.c)]
    if not present:
        return []
    skip = {random_learner, random_learner + "_exact", "true", "true_lowest", "oracle", "uninformed", *present}
    lines = ["Learners whose planner-averaged reward (Avg) beats the baseline significantly (z > 1.96 against its "
             "Avg cell, thesis 5.4 formula); in parentheses the number of the four planners in which it does.", "",
             "| World | " + " | ".join(f"beat {p}" for p in present) + " |", "|---" * (len(present) + 1) + "|"]
    for w in (w for w in cells.worlds if w.endswith("_al")):
        row = [DISPLAY_NAMES[w]]
        for peer in present:
            won = []
            for lrn in (x for x in cells.learners if x not in skip):
                a, b = cells.get(w, lrn, "Avg"), cells.get(w, peer, "Avg")
                if a is None or b is None:
                    continue
                if _beats(cells, w, lrn, peer, "Avg"):
                    k = sum(_beats(cells, w, lrn, peer, p) for p in PLANNER_COLS)
                    won.append(f"{lrn} ({k})")
            row.append(", ".join(won) or "none")
        lines.append("| " + " | ".join(row) + " |")
    return [*lines, ""]


def _beats(cells: _Cells, w: str, a: str, b: str, p: str) -> bool:
    x, y = cells.raw.get((w, a, p)), cells.raw.get((w, b, p))
    if x is None or y is None:
        return False
    return cell_stats(x, y).better


def _raw_cells(rows: pl.DataFrame) -> dict[tuple[str, str, str], np.ndarray]:
    avg = (rows.filter(pl.col("planner").is_in(PLANNER_COLS)).sort(["world", "learner", "trial", "planner"])
           .group_by(["world", "learner", "trial"], maintain_order=True).agg(pl.col("reward").mean())
           .with_columns(pl.lit("Avg").alias("planner")))
    allrows = pl.concat([rows.select(["world", "learner", "planner", "trial", "reward"]),
                         avg.select(["world", "learner", "planner", "trial", "reward"])])
    g = allrows.sort("trial").group_by(["world", "learner", "planner"], maintain_order=True).agg(pl.col("reward"))
    return {(r["world"], r["learner"], r["planner"]): np.asarray(r["reward"], float) for r in g.iter_rows(named=True)}


def protocol_table(per_protocol: dict[str | None, _Cells], exploration: pl.DataFrame | None, oracle: str,
                   random_learner: str) -> list[str]:
    """Per world and protocol: goal visits per trace, the oracle ceiling and the best learner (Avg)."""
    protos = [p for p in per_protocol if p is not None]
    if not protos:
        return []
    skip = {"true", "true_lowest", oracle, random_learner, random_learner + "_exact", "uninformed"}
    lines = ["| World | protocol | goal visits / trace (mean) | traces with >= 1 | oracle Avg | best learner (Avg) "
             "| its Avg | bold |", "|---|---|---|---|---|---|---|---|"]
    for w in WORLD_NAMES:
        for proto in protos:
            cells = per_protocol[proto]
            if w not in cells.worlds:
                continue
            visits = frac = None
            if exploration is not None and exploration.height:
                e = exploration.filter((pl.col("world") == w) & (pl.col("protocol") == proto))
                if e.height:
                    g = e["goal_visits"].to_numpy()
                    visits, frac = float(g.mean()), float((g >= 1).mean())
            orc = cells.get(w, oracle, "Avg")
            cands = [(c["mean"], lrn) for lrn in cells.learners if lrn not in skip
                     and (c := cells.get(w, lrn, "Avg")) is not None]
            best = max(cands) if cands else None
            bc = cells.get(w, best[1], "Avg") if best else None
            lines.append(f"| {DISPLAY_NAMES[w]} | {proto} | {_fmt(visits)} | {_fmt(frac)} | "
                         f"{_fmt(orc['mean'] if orc else None)} | {best[1] if best else '–'} | "
                         f"{_fmt(best[0] if best else None)} | {'yes' if bc and bc['bold'] else 'no'} |")
    return [*lines, ""]


def efficiency_table(cells: _Cells, oracle: str, random_learner: str) -> list[str]:
    eff = [x for x in cells.learners if x not in ("true", "true_lowest", oracle) and not x.startswith(random_learner)]
    if not any(cells.get(w, oracle, "Avg") for w in cells.worlds):
        return []
    lines = ["| World | " + " | ".join(eff) + " |", "|---" * (len(eff) + 1) + "|"]
    for w in cells.worlds:
        vals = [_fmt(c["efficiency"]) if (c := cells.get(w, lrn, "Avg")) else "–" for lrn in eff]
        lines.append(f"| {DISPLAY_NAMES[w]} | " + " | ".join(vals) + " |")
    return [*lines, ""]


LEGEND = (
    "Each cell: our mean over trials (the thesis's published value in parentheses). **Bold**: significantly "
    "better (z > 1.96, thesis 5.4 formula) than random actions AND than the uninformed model's cell of the same "
    "world and planner. Random: exact expectation (ours) / simulated mean, thesis value in parentheses. Ties in "
    "every planner are broken at random (seeded) unless the row says otherwise (true_lowest: Table 5.5 with "
    "lowest-index ties). Baselines: uninformed = uniform T, E, pi; percept_as_state = one state per percept, T "
    "counted; ioalergia = AALpy's IOAlergia MDP learner on the same traces; oracle = counting on the true states.")


def markdown(per_protocol: dict[str | None, _Cells], default: str | None, exploration: pl.DataFrame | None, *,
             random_learner: str, oracle: str, uninformed: str, peers: list[str]) -> tuple[str, str]:
    """(tables.md, protocols.md)."""
    main_key = default if default in per_protocol else next(iter(per_protocol))
    cells = per_protocol[main_key]
    n, old, new = bold_counts(cells, random_learner)
    lines = ["# Benchmark POMDPs: thesis Tables 5.1-5.5 reproduced, with baselines", "",
             f"Exploration protocol of these tables: **{main_key}**" if main_key else "", "", LEGEND, "",
             f"Bold cells (the four planners of every learner, protocol {main_key}): {new} of {n} beat random and "
             f"the uninformed model; {old} of {n} beat random (the thesis's rule alone).", ""]
    for proto, c in per_protocol.items():
        if proto != main_key:
            n2, o2, b2 = bold_counts(c, random_learner)
            lines += [f"Protocol {proto}: {b2} of {n2} bold ({o2} beat random alone); its full tables are in "
                      "protocols.md.", ""]
    lines += ["## The uninformed model against random actions", "", *uninformed_check(cells, random_learner,
                                                                                      uninformed)]
    lines += ["## Table 5.5 (the true models) under random and lowest-index ties", "", *table_5_5(cells)]
    lines += ["## Aliased worlds: who learns hidden state the baselines lack", "",
              *peer_summary(cells, peers, random_learner)]
    lines += ["## Exploration protocols", "", *protocol_table(per_protocol, exploration, oracle, random_learner)]
    lines += ["## The learners' tables", "", *learner_tables(cells, random_learner, main_key)]
    lines += ["## Learner efficiency (planner-averaged reward / the oracle's)", "",
              *efficiency_table(cells, oracle, random_learner)]
    lines += ["## Departures from the thesis", "",
              render_markdown(for_experiment("benchmarks"), heading_level=3)]
    proto_lines = ["# Benchmark tables per exploration protocol", "", LEGEND, ""]
    for proto, c in per_protocol.items():
        n2, o2, b2 = bold_counts(c, random_learner)
        proto_lines += [f"## Protocol {proto}: {b2} of {n2} cells bold ({o2} beat random alone)", "",
                        *learner_tables(c, random_learner, proto)]
    return "\n".join(lines) + "\n", "\n".join(proto_lines) + "\n"


def figure(summary: pl.DataFrame, random_learner: str = "random") -> Any:
    """Heat map: planner-averaged reward per learner (rows) and world (columns), annotated."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    avg = summary.filter(pl.col("planner") == "Avg")
    exact = summary.filter(pl.col("learner") == random_learner + "_exact")
    worlds = [w for w in WORLD_NAMES if w in set(summary["world"].to_list())]
    learners = [x for x in sorted(set(avg["learner"].to_list()), key=learner_order)]
    names = learners + ["random (exact)"]
    M = np.full((len(names), len(worlds)), np.nan)
    for r in avg.iter_rows(named=True):
        M[learners.index(r["learner"]), worlds.index(r["world"])] = r["mean"]
    for r in exact.iter_rows(named=True):
        M[-1, worlds.index(r["world"])] = r["mean"]
    fig, ax = plt.subplots(figsize=(2.5 + 0.75 * len(worlds), 1.5 + 0.35 * len(names)), layout="constrained")
    im = ax.imshow(M, vmin=0, vmax=1, cmap="viridis", aspect="auto")
    for i in range(M.shape[0]):
        for j in range(M.shape[1]):
            if not np.isnan(M[i, j]):
                ax.text(j, i, f"{M[i, j]:.2f}", ha="center", va="center", fontsize=6,
                        color="white" if M[i, j] < 0.6 else "black")
    ax.set_yticks(range(len(names)), names, fontsize=7)
    ax.set_xticks(range(len(worlds)), [DISPLAY_NAMES[w] for w in worlds], rotation=45, ha="right", fontsize=7)
    ax.set_title("planner-averaged reward (mean of AP/MLS/Voting/QMDP and trials)", fontsize=9)
    fig.colorbar(im, ax=ax, fraction=0.02)
    return fig


def _example() -> tuple[dict[str, Any], dict[str, Any]]:
    rows = []
    rng = np.random.default_rng(0)
    for learner, base in (("random", 0.6), ("uninformed", 0.6), ("true", 0.86), ("true_lowest", 0.86),
                          ("smtc_cbf", 0.8), ("percept_as_state", 0.7)):
        planners = ["Random"] if learner == "random" else list(PLANNER_COLS)
        for t in range(4):
            for p in planners:
                rows.append({"world": "hard4_al", "learner": learner, "planner": p, "trial": t,
                             "reward": float(base + 0.02 * rng.standard_normal())})
    rows.append({"world": "hard4_al", "learner": "random_exact", "planner": "Random", "trial": -1, "reward": 0.6})
    df = pl.DataFrame(rows, schema={k: v for k, v in _ROW_SCHEMA.items() if k != "protocol"})
    base_rows = df.filter(pl.col("learner").is_in(["random", "random_exact", "true", "true_lowest"]))
    learned = df.filter(~pl.col("learner").is_in(["random", "random_exact", "true", "true_lowest"]))
    expl = pl.DataFrame({"world": ["hard4_al"] * 4, "trial": [0, 1, 2, 3], "steps": [200] * 4,
                         "episodes": [3, 4, 2, 5], "goal_visits": [2, 3, 1, 4]},
                        schema={"world": pl.String, "trial": pl.Int32, "steps": pl.Int32, "episodes": pl.Int32,
                                "goal_visits": pl.Int32})
    return ({"rows": [Item({"world": "hard4_al"}, base_rows),
                      Item({"world": "hard4_al", "protocol": "episodic"}, learned)],
             "exploration": [Item({"world": "hard4_al", "protocol": "episodic"}, expl)]}, {})


@stage(
    name="benchmark_tables",
    kind="report",
    inputs={"rows": Input(ROWS, many=True, doc="rows of every learner and baseline (wire a list of nodes)"),
            "exploration": Input(EXPLORATION, many=True, optional=True,
                                 doc="goal visits per exploration trace (benchmark_world.exploration)")},
    params=[Param("random_learner", str, default="random", doc="learner name of the simulated random rows"),
            Param("oracle_learner", str, default="oracle",
                  doc="learner name of the oracle (efficiency denominator)"),
            Param("uninformed_learner", str, default="uninformed",
                  doc="learner name of the uninformed model (a bold cell must beat it)"),
            Param("peers", list, default=["percept_as_state", "ioalergia"],
                  doc="baselines of the aliased-world summary (who beats them significantly)"),
            Param("default_protocol", str, default="episodic",
                  doc="exploration protocol of the main tables (the others are in protocols.md)")],
    outputs={"rows": Table(TABLE_ROWS), "summary": Table(SUMMARY), "tables": Text(suffix=".md"),
             "protocols": Text(suffix=".md"), "figure": Figure()},
    example=_example,
)
def benchmark_tables(rows: list[Item], exploration: list[Item] | None, *, random_learner: str,
                     oracle_learner: str, uninformed_learner: str, peers: list[str],
                     default_protocol: str) -> dict[str, Any]:
    """Tables 5.1-5.5 side by side with the thesis and the baselines: statistics, Markdown and a figure."""
    allrows = gather(rows)
    protos: list[str | None] = sorted({p for p in allrows["protocol"].to_list() if p is not None}) or [None]
    per: dict[str | None, _Cells] = {}
    parts = []
    for proto in protos:
        sub = allrows.filter(pl.col("protocol").is_null() | (pl.col("protocol") == proto)) if proto else allrows
        s = summarize(sub, random_learner, oracle_learner, uninformed_learner)
        parts.append(s.with_columns(pl.lit(proto, dtype=pl.String).alias("protocol")).select(SUMMARY.arrow.names))
        per[proto] = _Cells(s, _raw_cells(sub))
    summary = pl.concat(parts)
    expl = None
    if exploration:
        expl = pl.concat([pl.DataFrame(it.value).with_columns(
            pl.lit(str(it.coords.get("protocol", "")), dtype=pl.String).alias("protocol")) for it in exploration])
    tables, protocols = markdown(per, default_protocol, expl, random_learner=random_learner, oracle=oracle_learner,
                                 uninformed=uninformed_learner, peers=list(peers))
    main = default_protocol if default_protocol in per else protos[0]
    fig_summary = summary.filter(pl.col("protocol").is_null() | (pl.col("protocol") == main)) if main else summary
    return {"rows": allrows.select(TABLE_ROWS.arrow.names), "summary": summary, "tables": tables,
            "protocols": protocols, "figure": figure(fig_summary, random_learner)}
