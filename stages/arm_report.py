"""Report stage: the arm experiment side by side (thesis 7.6, Table 7.1, Figs. 7.10, 7.12, 7.13).

Gathers the closed-loop rows of the learned policies (one ``arm_eval`` per feature choice and
k-means seed), the baselines' rows (the 16 of the thesis plus the references), the policy tables
and the exploration traces, and writes

* ``table.md``: per feature choice, Table 7.1's columns for the planned alphas (the policy as
  intervals of H, mean H, mean cost, measured R = H - alpha C with its spread over k-means seeds x
  evaluation seeds, predicted R_hat, |R_hat - R| / R); the learned alpha = 0.5 policy against each
  of the 16 baselines at alpha = 0.5; the alpha range where it beats all 16; both feature choices
  side by side;
* ``fig_7_13.png``: R against alpha in [0, 1] for every controller (dotted: open loop; dashed:
  thresholds; solid: the learned alpha = 0.5 policy per feature; markers: each learned policy at
  its own alpha);
* ``fig_7_12.png``: observed transitions of the exploration trace, mean H of revolution t + 1
  against revolution t ('o' = b, '+' = a);
* ``fig_7_10.png``: a sample path (H and the control signal) of the learned alpha = 0.5 policy;
* ``rows``: every closed-loop row, ``group`` naming the sweep coordinates of the learned ones.

Numbers quoted from the thesis are labelled as such; everything else is computed from the inputs.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import polars as pl

from statemerge.algorithms.avg_reward import policy_intervals
from statemerge.departures import for_experiment, render_markdown
from statemerge.pipeline import Figure, Input, Item, Param, Table, Text, stage
from statemerge.schemas.arm import ARM_EVAL, ARM_PATH, ARM_POLICY
from statemerge.schemas.trace import TRACE

THESIS_ARMPOLICY = "a if H < 20.83; b if H < 27.33; a if H < 30.53; else b (thesis Algorithm 4, alpha = 0.5, quoted)"


def _mean(series: pl.Series) -> float:
    """The mean of a numeric column as a float."""
    v = series.mean()
    return float(v) if isinstance(v, int | float) else float("nan")


def _label(coords: dict[str, Any]) -> str:
    parts = []
    for k, v in sorted(coords.items()):
        parts.append(f"{k}={v.get('name', v) if isinstance(v, dict) else v}")
    return ", ".join(parts)


def _coord(coords: dict[str, Any], key: str) -> str:
    v = coords.get(key, "")
    return str(v.get("name", v)) if isinstance(v, dict) else str(v)


def _intervals_text(pol: pl.DataFrame) -> str:
    if "lo" in pol.columns and pol.height and pol["lo"].null_count() == 0:   # interval states: their own bounds
        p = pol.sort("lo")
        acts = [0 if a == "a" else 1 for a in p["action"].to_list()]
        iv: list[tuple[float, float, int]] = []
        for lo, hi, a in zip(p["lo"].to_list(), p["hi"].to_list(), acts):
            if iv and iv[-1][2] == a:
                iv[-1] = (iv[-1][0], hi, a)
            else:
                iv.append((lo, hi, a))
    else:
        p = pol.filter(pl.col("h_state").is_not_null()).sort("h_state")
        if p.height == 0:
            return "-"
        iv = policy_intervals(p["h_state"].to_numpy(), np.array([0 if a == "a" else 1 for a in p["action"].to_list()]))
    parts = []
    for lo, hi, a in iv:
        lab = "ab"[a]
        if np.isinf(lo) and np.isinf(hi):
            parts.append(f"always {lab}")
        elif np.isinf(hi):
            parts.append(f"{lab} above")
        else:
            parts.append(f"{lab} < {hi:.2f}")
    return "; ".join(parts)


def _pattern(pol: pl.DataFrame) -> str:
    p = pol.filter(pl.col("h_state").is_not_null()).sort("h_state")
    return "(" + ", ".join(p["action"].to_list()) + ")"


def _example() -> tuple[dict[str, Any], dict[str, Any]]:
    rng = np.random.default_rng(0)

    def ev(names: list[str], kind: str, alpha: float | None) -> pl.DataFrame:
        rows: dict[str, list[Any]] = {k: [] for k in ARM_EVAL.arrow.names}
        for i, n in enumerate(names):
            for s in (1, 2):
                rows["controller"].append(n)
                rows["kind"].append(kind)
                rows["alpha"].append(alpha)
                rows["param"].append(None if kind == "learned" else float(10 * i))
                rows["seed"].append(s)
                rows["revolutions"].append(10)
                rows["H_mean"].append(float(20 + i + rng.normal()))
                rows["C_mean"].append(float(10 * i))
                rows["a_frac"].append(0.5)
                rows["H_sd"].append(1.0)
                rows["group"].append(None)
        return pl.DataFrame(rows, schema_overrides={"seed": pl.Int32, "revolutions": pl.Int32, "alpha": pl.Float64,
                                                    "param": pl.Float64, "group": pl.String})

    base = pl.concat([ev(["open loop r=0", "open loop r=10"], "open_loop", None),
                      ev(["threshold 5 px", "threshold 10 px"], "threshold", None)])
    pol = pl.DataFrame({"alpha": [0.5] * 3, "state": [0, 1, 2], "action": ["a", "b", "b"], "h_state": [2.0, 15.0, 25.0],
                        "gain": [9.0] * 3, "V": [0.0, 1.0, 2.0], "s0": [0] * 3, "iterations": [2] * 3,
                        "lo": [None] * 3, "hi": [None] * 3},
                       schema_overrides={"state": pl.Int32, "s0": pl.Int32, "iterations": pl.Int32,
                                         "lo": pl.Float64, "hi": pl.Float64})
    n = 12
    tr = pl.DataFrame({"episode": [0] * n, "step": list(range(n)), "t_ns": list(range(n)),
                       "action": ["a", "b"] * 5 + ["a", None], "obs": [None] * n, "reward": [None] * n,
                       "H_mean": rng.uniform(0, 30, n)},
                      schema_overrides={"episode": pl.Int32, "step": pl.Int32, "obs": pl.Int32, "reward": pl.Float64})
    path = pl.DataFrame({"controller": ["learned alpha=0.5"] * 5, "seed": [1] * 5, "revolution": list(range(5)),
                         "H": [1.0, 10.0, 20.0, 25.0, 22.0], "radius_mm": [50.0, 50.0, 50.0, 0.0, 50.0]},
                        schema_overrides={"seed": pl.Int32, "revolution": pl.Int32})
    c = [{"feature": {"name": "mean_h"}, "kseed": 0}]
    return ({"learned": [Item(c[0], ev(["learned alpha=0.5"], "learned", 0.5))], "baselines": base,
             "policies": [Item(c[0], pol)], "explore": [Item({"feature": {"name": "mean_h"}}, tr)],
             "paths": [Item(c[0], path)]}, {})


@stage(
    name="arm_report",
    kind="report",
    inputs={"learned": Input(ARM_EVAL, many=True), "baselines": Input(ARM_EVAL),
            "policies": Input(ARM_POLICY, many=True), "explore": Input(TRACE, many=True),
            "paths": Input(ARM_PATH, many=True),
            "joint": Input(ARM_EVAL, many=True, optional=True, doc="rows of the arm_joint policies (stretch)"),
            "joint_policies": Input(ARM_POLICY, many=True, optional=True)},
    params=[
        Param("alpha", float, default=0.5, ge=0.0, doc="the cost multiplier of the headline comparison (thesis 7.6)"),
        Param("height", str, default="H_mean", doc="the exploration trace's height column (Fig. 7.12)"),
        Param("feature_axis", str, default="feature", doc="the sweep axis naming the feature choice"),
        Param("path_feature", str, default="mean_h", doc="the feature choice whose sample path Fig. 7.10 shows"),
    ],
    outputs={"table": Text(suffix=".md"), "fig_7_13": Figure(), "fig_7_12": Figure(), "fig_7_10": Figure(),
             "rows": Table(ARM_EVAL)},
    example=_example,
)
def arm_report(learned: list[Item], baselines: pl.DataFrame, policies: list[Item], explore: list[Item],
               paths: list[Item], joint: list[Item] | None = None, joint_policies: list[Item] | None = None, *,
               alpha: float, height: str, feature_axis: str, path_feature: str) -> dict:
    """Table 7.1, the alpha = 0.5 comparison with the 16 baselines, Figs. 7.10, 7.12 and 7.13."""
    from matplotlib.figure import Figure as MplFigure

    lrows = pl.concat([it.value.with_columns(pl.lit(_label(it.coords)).alias("group"),
                                             pl.lit(_coord(it.coords, feature_axis)).alias("_feature"))
                       for it in learned], how="vertical") if learned else pl.DataFrame()
    pols = pl.concat([it.value.with_columns(pl.lit(_label(it.coords)).alias("group"),
                                            pl.lit(_coord(it.coords, feature_axis)).alias("_feature"))
                      for it in policies], how="vertical") if policies else pl.DataFrame()
    jname = "mean_h, boundaries chosen with the policy (stretch)"
    if joint:
        jr = pl.concat([it.value.with_columns(pl.lit("joint, " + _label(it.coords)).alias("group"),
                                              pl.lit(jname).alias("_feature")) for it in joint], how="vertical")
        lrows = pl.concat([lrows, jr], how="vertical") if lrows.height else jr
    if joint_policies:
        jp = pl.concat([it.value.with_columns(pl.lit("joint, " + _label(it.coords)).alias("group"),
                                              pl.lit(jname).alias("_feature")) for it in joint_policies],
                       how="vertical")
        pols = pl.concat([pols, jp], how="vertical") if pols.height else jp
    base = baselines
    the16 = base.filter(pl.col("kind").is_in(["open_loop", "threshold"]))
    features = sorted(set(lrows["_feature"].to_list())) if lrows.height else []

    def R(df: pl.DataFrame, a: float) -> np.ndarray:
        return (df["H_mean"] - a * df["C_mean"]).to_numpy()

    lines = ["# Under-actuated arm, thesis 7.6 (simulated), regenerated by `pipeline run arm`", "",
             "R = H - alpha C per revolution (H: mean camera H of the revolution, px; C: the support radius in mm, "
             "C(a) = 50, C(b) = 0). Every controller runs the same arms (one per evaluation seed; common random "
             "numbers) for the stated revolutions from rest. Learned results are pooled over the k-means seeds and "
             "evaluation seeds; '+-' is the sd over those runs.", ""]

    # --- baselines at alpha ------------------------------------------------------------------
    bsum = (base.with_columns((pl.col("H_mean") - alpha * pl.col("C_mean")).alias("R"))
            .group_by(["controller", "kind", "param"], maintain_order=True)
            .agg(pl.col("H_mean").mean().alias("H"), pl.col("C_mean").mean().alias("C"), pl.col("R").mean(),
                 pl.col("R").std().alias("R_sd"), pl.len().alias("runs")))
    best16 = bsum.filter(pl.col("kind").is_in(["open_loop", "threshold"])).sort("R", descending=True)
    lines += [f"## Baselines at alpha = {alpha:g}", "",
              "| controller | kind | H | C | R | sd | runs |", "|---|---|---|---|---|---|---|"]
    for r in bsum.iter_rows(named=True):
        lines.append(f"| {r['controller']} | {r['kind']} | {r['H']:.2f} | {r['C']:.2f} | {r['R']:.3f} | "
                     f"{(r['R_sd'] or 0):.3f} | {r['runs']} |")
    lines.append("")

    # --- per feature: Table 7.1 and the alpha comparison --------------------------------------
    side: list[dict[str, Any]] = []
    grid = np.linspace(0.0, 1.0, 101)
    base_lines = {c: (_mean(g["H_mean"]), _mean(g["C_mean"])) for (c,), g in the16.group_by(["controller"])}
    for feat in features:
        lf = lrows.filter(pl.col("_feature") == feat)
        pf = pols.filter(pl.col("_feature") == feat) if pols.height else pols
        lines += [f"## Feature choice: {feat}", "",
                  "Table 7.1 (simulated): for each planned alpha, the learned policy (as intervals of H; the first "
                  "k-means seed's), measured H, C, R over the closed-loop runs, predicted R_hat (mean over k-means "
                  "seeds) and the relative error |R_hat - R| / R of the pooled means.", "",
                  "| alpha | policy (intervals of H) | H | C | R | sd | R_hat | abs(R_hat - R)/R | <= 5 % |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for a in sorted(set(lf["alpha"].drop_nulls().to_list())):
            la = lf.filter(pl.col("alpha") == a)
            Ra = R(la, a)
            pa_ = pf.filter(pl.col("alpha") == a)
            groups = sorted(set(pa_["group"].to_list()))
            r_hat = float(np.mean([pa_.filter(pl.col("group") == g)["gain"][0] for g in groups])) if groups else np.nan
            iv = _intervals_text(pa_.filter(pl.col("group") == groups[0])) if groups else "-"
            rm = float(Ra.mean())
            rel = abs(r_hat - rm) / abs(rm) if rm else np.inf
            lines.append(f"| {a:g} | {iv} | {_mean(la['H_mean']):.2f} | {_mean(la['C_mean']):.2f} | {rm:.3f} | "
                         f"{Ra.std(ddof=1) if Ra.size > 1 else 0:.3f} | {r_hat:.3f} | {100 * rel:.1f} % | "
                         f"{'yes' if rel <= 0.05 else 'no'} |")
        lines.append("")
        la = lf.filter(pl.col("alpha") == alpha)
        if la.height == 0:
            continue
        Ra = R(la, alpha)
        best = best16.row(0, named=True) if best16.height else None
        H_l, C_l = _mean(la["H_mean"]), _mean(la["C_mean"])
        learned_line = H_l - grid * C_l
        best_base = np.max(np.stack([h - grid * c for h, c in base_lines.values()]), axis=0) if base_lines else grid
        dom = grid[learned_line >= best_base]
        beaten = [r["controller"] for r in best16.iter_rows(named=True) if r["R"] > Ra.mean()]
        per_group = []
        for g in sorted(set(la["group"].to_list())):
            gg = la.filter(pl.col("group") == g)
            pg = pf.filter((pl.col("group") == g) & (pl.col("alpha") == alpha))
            per_group.append((g, float(R(gg, alpha).mean()), float(pg["gain"][0]) if pg.height else np.nan,
                              _pattern(pg) if pg.height else "-", _intervals_text(pg) if pg.height else "-"))
        lines += [f"### The learned alpha = {alpha:g} policy against the 16 baselines ({feat})", "",
                  f"* learned: R = {Ra.mean():.3f} +- {Ra.std(ddof=1) if Ra.size > 1 else 0:.3f} "
                  f"(H {H_l:.2f}, C {C_l:.2f}; {Ra.size} runs)",
                  (f"* best of the 16: {best['controller']} with R = {best['R']:.3f} +- {(best['R_sd'] or 0):.3f}"
                   if best else "* no baselines"),
                  f"* at least as high as every one of the 16: **{'yes' if not beaten else 'no'}**"
                  + (f" (higher: {', '.join(beaten)})" if beaten else ""),
                  "* alpha range in [0, 1] where its mean R is >= every baseline's: "
                  + (_ranges(dom) if dom.size else "none"), "",
                  "| group | R measured | R_hat | policy (states by mean H) | intervals of H |",
                  "|---|---|---|---|---|"]
        for g, rm, rh, pat, iv in per_group:
            lines.append(f"| {g} | {rm:.3f} | {rh:.3f} | {pat} | {iv} |")
        lines += ["", f"Thesis, for comparison: {THESIS_ARMPOLICY}; pattern (a, a, a, a, b, b, a, b, b, b).", ""]
        side.append({"feature": feat, "R": Ra.mean(), "sd": Ra.std(ddof=1) if Ra.size > 1 else 0.0, "H": H_l, "C": C_l,
                     "r_hat": float(np.mean([p[2] for p in per_group])), "best": best["R"] if best else np.nan,
                     "dominates": _ranges(dom) if dom.size else "none",
                     "rest_action": _rest_actions(pf.filter(pl.col("alpha") == alpha))})
    if side:
        lines += [f"## Both feature choices side by side (alpha = {alpha:g})", "",
                  "| feature | R | sd | H | C | R_hat | best of the 16 | dominates for alpha in | action at rest |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for s in side:
            lines.append(f"| {s['feature']} | {s['R']:.3f} | {s['sd']:.3f} | {s['H']:.2f} | {s['C']:.2f} | "
                         f"{s['r_hat']:.3f} | {s['best']:.3f} | {s['dominates']} | {s['rest_action']} |")
        lines += ["", "Thesis 7.5 (quoted): the raw 16-D embedding gave a wrong policy (b in the resting state's "
                  "cluster); the mean-H feature gave a threshold policy.", ""]
        by = {x["feature"]: x for x in side}
        if jname in by and "mean_h" in by:
            j, k = by[jname], by["mean_h"]
            lines += [f"Stretch: boundaries chosen with the policy give R = {j['R']:.3f} +- {j['sd']:.3f} against "
                      f"{k['R']:.3f} +- {k['sd']:.3f} for the fixed k-means states: "
                      f"**{'better' if j['R'] > k['R'] + j['sd'] + k['sd'] else 'not clearly better'}**.", ""]

    # --- R against alpha (the numbers behind Fig. 7.13) --------------------------------------------
    alphas_t = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]
    lines += ["## R = H - alpha C against alpha (Fig. 7.13's lines; means over the runs)", "",
              "| controller | " + " | ".join(f"{a:g}" for a in alphas_t) + " |", "|---|" + "---|" * len(alphas_t)]
    table_rows = [(str(c), _mean(g["H_mean"]), _mean(g["C_mean"])) for (c,), g in base.group_by(["controller"],
                                                                                                 maintain_order=True)]
    for feat in features:
        la = lrows.filter((pl.col("_feature") == feat) & (pl.col("alpha") == alpha))
        if la.height:
            table_rows.append((f"**learned alpha={alpha:g} ({feat})**", _mean(la["H_mean"]), _mean(la["C_mean"])))
    for name, h_, c_ in table_rows:
        lines.append(f"| {name} | " + " | ".join(f"{h_ - a * c_:.2f}" for a in alphas_t) + " |")
    lines.append("")

    # --- Fig. 7.13 -----------------------------------------------------------------------------
    f13 = MplFigure(figsize=(8, 5.5))
    ax = f13.add_subplot(1, 1, 1)
    for (c,), g in sorted(the16.group_by(["controller"]), key=lambda p: str(p[0][0])):
        h, cc = _mean(g["H_mean"]), _mean(g["C_mean"])
        ls = ":" if g["kind"][0] == "open_loop" else "--"
        ax.plot(grid, h - grid * cc, ls, lw=0.9, color="0.45" if ls == ":" else "tab:blue", alpha=0.8)
        ax.annotate(str(c).replace("open loop ", "").replace("threshold ", "T="), (1.0, h - cc), fontsize=6)
    for i, feat in enumerate(features):
        lf = lrows.filter(pl.col("_feature") == feat)
        la = lf.filter(pl.col("alpha") == alpha)
        col = ["tab:red", "tab:green", "tab:purple", "tab:orange"][i % 4]
        if la.height:
            ax.plot(grid, _mean(la["H_mean"]) - grid * _mean(la["C_mean"]), "-", lw=2, color=col,
                    label=f"learned alpha={alpha:g} ({feat})")
        pts = lf.group_by("alpha").agg((pl.col("H_mean") - pl.col("alpha") * pl.col("C_mean")).mean().alias("R")) \
            .sort("alpha")
        ax.plot(pts["alpha"], pts["R"], "o", ms=4, color=col, label=f"learned for each alpha ({feat})")
    ax.set_xlabel("cost multiplier alpha")
    ax.set_ylabel("R = H - alpha C")
    ax.set_title("Fig. 7.13 (simulated): dotted open loop r = 0..70 mm, dashed thresholds 5..40 px")
    ax.legend(fontsize=7)

    # --- Fig. 7.12 -----------------------------------------------------------------------------
    f12 = MplFigure(figsize=(5.5, 5.5))
    ax12 = f12.add_subplot(1, 1, 1)
    if explore:
        tr = explore[0].value.sort(["episode", "step"])
        if height in tr.columns:
            h = tr[height].to_numpy()
            a = tr["action"].cast(pl.String).to_list()
            same = (tr["episode"].to_numpy()[1:] == tr["episode"].to_numpy()[:-1])
            # step k's H is the revolution before action k, so a_k moves H_k to H_{k+1}
            for lab, mk in (("b", "o"), ("a", "+")):
                sel = np.array([x == lab for x in a[:-1]]) & same
                ax12.plot(h[:-1][sel], h[1:][sel], mk, ms=4, mfc="none", label=lab)
            m = float(np.nanmax(h)) if h.size else 1.0
            ax12.plot([0, m], [0, m], "k-", lw=0.8)
            ax12.legend()
    ax12.set_xlabel("H(t), px")
    ax12.set_ylabel("H(t+1), px")
    ax12.set_title("Fig. 7.12 (simulated): exploration transitions")

    # --- Fig. 7.10 -----------------------------------------------------------------------------
    f10 = MplFigure(figsize=(8, 4))
    pick = [it for it in paths if _coord(it.coords, feature_axis) == path_feature] or paths
    if pick:
        pv = pick[0].value.filter(pl.col("controller") == f"learned alpha={alpha:g}")
        if pv.height:
            a1 = f10.add_subplot(2, 1, 1)
            a1.step(pv["revolution"], (pv["radius_mm"] > 0).cast(pl.Int32), where="post")
            a1.set_ylabel("a (1) / b (0)")
            a1.set_title(f"Fig. 7.10 (simulated): learned alpha={alpha:g} policy, {_label(pick[0].coords)}",
                         fontsize=9)
            a2 = f10.add_subplot(2, 1, 2)
            a2.plot(pv["revolution"], pv["H"], lw=0.8)
            a2.set_xlabel("revolution")
            a2.set_ylabel("H (px)")
    f10.tight_layout()

    all_rows = pl.concat([base.with_columns(pl.col("group").cast(pl.String)),
                          lrows.drop("_feature")] if lrows.height else [base], how="vertical")
    lines += ["", "## Departures from the thesis", "", render_markdown(for_experiment("arm"), heading_level=3)]
    return {"table": "\n".join(lines) + "\n", "fig_7_13": f13, "fig_7_12": f12, "fig_7_10": f10, "rows": all_rows}


def _ranges(xs: np.ndarray, step: float = 0.01) -> str:
    """'0.2-0.8' style text of a sorted grid subset."""
    out, start, prev = [], xs[0], xs[0]
    for x in xs[1:]:
        if x - prev > step * 1.5:
            out.append((start, prev))
            start = x
        prev = x
    out.append((start, prev))
    return ", ".join(f"{a:.2f}-{b:.2f}" if b > a else f"{a:.2f}" for a, b in out)


def _rest_actions(pol: pl.DataFrame) -> str:
    """The action of the initial state (the resting ball's cluster) per k-means seed."""
    acts = [g.filter(pl.col("state") == g["s0"][0])["action"][0] for _, g in pol.group_by("group", maintain_order=True)]
    return ", ".join(acts) if acts else "-"
