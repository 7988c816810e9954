"""Report stage: repeatability and aliasing of k-means IR labels at the robot's true poses (thesis 4.4.1).

Inputs: quantized traces of random-action runs (the ``trace`` slot gathers them over the numbers of symbols
swept, coordinate ``symbols``, and over the runs) and each run's truth (the true grid pose of every step). For
each quantization and run:

* **repeatability** -- labels per true pose: the share of the visited poses where two or more different labels
  appeared (the thesis: "less than 10% of positions"), and the share of all steps that got their pose's most
  frequent label;
* **aliasing** -- poses per label: how many poses each label appeared at (as any label, and as the pose's most
  frequent one). The thesis: "the same label appeared at several locations/orientations ... all corners look
  very much alike".

Outputs: ``table`` (Markdown), ``poses`` (POSE_LABELS, one row per (symbols, pose)) and ``figure`` (PNG: the
world's walls and, at each true pose (offset towards its heading), the labels seen there, for
``plot_symbols`` symbols).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import polars as pl

from statemerge.datasets.nomad import ROBOT_PARAMS, WORLD_PARAMS, NomadWorld, load_world, robot_from_params
from statemerge.pipeline import Figure, Input, InputError, Item, Param, Table, Text, stage
from statemerge.schemas.nomad import POSE_LABELS
from statemerge.schemas.trace import TRACE, TRUTH

_POSE_SCHEMA = {"symbols": pl.Int32, "run": pl.Int32, "state": pl.Int32, "pose": pl.String, "x_in": pl.Float64,
                "y_in": pl.Float64, "heading_deg": pl.Float64, "visits": pl.Int32, "n_labels": pl.Int32,
                "labels": pl.String, "top_share": pl.Float64, "poses_of_top": pl.Int32}


def pose_labels(trace: pl.DataFrame, truth: pl.DataFrame, world: NomadWorld, symbols: int) -> pl.DataFrame:
    """POSE_LABELS rows of one quantized trace: the labels seen at each visited true pose."""
    j = (trace.select(pl.col("episode").cast(pl.Int64), pl.col("step").cast(pl.Int64), pl.col("obs"))
         .join(truth.select(pl.col("episode").cast(pl.Int64), pl.col("step").cast(pl.Int64), pl.col("state")),
               on=["episode", "step"], how="inner"))
    if j.height == 0:
        raise InputError("truth: no step of the trace has a true state (episode, step do not match)")
    if j["obs"].null_count() or j["state"].null_count():
        raise InputError("trace/truth: 'obs' and 'state' must be set on every step (quantize the trace first)")
    st = j["state"].to_numpy()
    if st.max() >= world.n_states or st.min() < 0:
        raise InputError(f"truth: state out of range 0..{world.n_states - 1} of world '{world.name}'")
    counts = j.group_by(["state", "obs"]).len().sort(["state", "len", "obs"], descending=[False, True, False])
    rows: list[dict[str, Any]] = []
    top: dict[int, int] = {}
    for (state,), g in counts.group_by(["state"], maintain_order=True):
        labs = g["obs"].to_list()
        n = g["len"].to_list()
        top[int(state)] = int(labs[0])
        x, y, h = world.states[int(state)]
        rows.append({"symbols": symbols, "run": 0, "state": int(state), "pose": world.labels[int(state)],
                     "x_in": float(x), "y_in": float(y), "heading_deg": float(h), "visits": int(sum(n)),
                     "n_labels": len(labs), "labels": ",".join(str(v) for v in labs), "top_share": n[0] / sum(n),
                     "poses_of_top": 0})
    tops = list(top.values())
    for r in rows:
        r["poses_of_top"] = tops.count(top[r["state"]])
    return pl.DataFrame(rows, schema=_POSE_SCHEMA).sort("state")


def summary_of(poses: pl.DataFrame) -> dict[str, Any]:
    """Repeatability and aliasing figures of one quantization's POSE_LABELS rows."""
    visited = poses.height
    multi = int((poses["n_labels"] >= 2).sum())
    steps = int(poses["visits"].sum())
    agree = float((poses["visits"] * poses["top_share"]).sum()) / steps
    per_label: dict[int, set[int]] = {}
    for r in poses.iter_rows(named=True):
        for lab in r["labels"].split(","):
            per_label.setdefault(int(lab), set()).add(r["state"])
    top_counts = poses.group_by(pl.col("labels").str.split(",").list.first()).len()["len"].to_numpy()
    sizes = np.array([len(v) for v in per_label.values()])
    return {"symbols": int(poses["symbols"][0]), "visited": visited, "multi": multi, "multi_share": multi / visited,
            "agree": agree, "labels_used": len(per_label), "poses_per_label_mean": float(sizes.mean()),
            "poses_per_label_max": int(sizes.max()), "labels_multi_pose": int((sizes >= 2).sum()),
            "top_poses_per_label_mean": float(top_counts.mean()), "top_poses_per_label_max": int(top_counts.max())}


def figure(poses: pl.DataFrame, world: NomadWorld, symbols: int, visits: pl.DataFrame | None = None) -> Any:
    """The world's walls and the labels seen at each true pose (text offset towards the pose's heading); with
    ``visits`` (x_in, y_in, heading_deg, obs per step), a dot per step at its true position, towards its true
    heading, coloured by its label."""
    from matplotlib.figure import Figure as MplFigure

    lo = world.boundary.min(axis=0)
    hi = world.boundary.max(axis=0)
    span = hi - lo
    fig = MplFigure(figsize=(1.0 + 5.5 * span[0] / max(span), 1.0 + 5.5 * span[1] / max(span)), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    for ring in (world.boundary, *world.obstacles):
        closed = np.vstack([ring, ring[:1]])
        ax.plot(closed[:, 0], closed[:, 1], color="black", lw=1.5)
    cmap = _cmap(symbols)
    off = 0.42 * world.robot.step_in
    if visits is not None and visits.height:
        h = np.radians(visits["heading_deg"].to_numpy())
        d = 0.2 * world.robot.step_in
        ax.scatter(visits["x_in"].to_numpy() + d * np.cos(h), visits["y_in"].to_numpy() + d * np.sin(h), s=4,
                   c=[cmap(int(o) % 10) for o in visits["obs"].to_list()], linewidths=0, zorder=2)
    for r in poses.iter_rows(named=True):
        h = math.radians(r["heading_deg"])
        px, py = r["x_in"] + off * math.cos(h), r["y_in"] + off * math.sin(h)
        top = int(r["labels"].split(",")[0])
        ax.annotate("", xy=(px, py), xytext=(r["x_in"], r["y_in"]),
                    arrowprops={"arrowstyle": "-", "color": "0.8", "lw": 0.6})
        weight = "bold" if r["n_labels"] >= 2 else "normal"
        ax.text(px, py, r["labels"] if r["n_labels"] <= 3 else r["labels"].split(",")[0] + ",...", ha="center",
                va="center", fontsize=7, color=cmap(top % 10), fontweight=weight,
                bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "red" if r["n_labels"] >= 2 else "0.7",
                      "lw": 0.6})
    pos = np.unique(world.states[:, :2], axis=0)
    ax.scatter(pos[:, 0], pos[:, 1], s=8, color="0.4", zorder=3)
    ax.set_aspect("equal")
    ax.set_xlim(lo[0] - 3, hi[0] + 3)
    ax.set_ylim(lo[1] - 3, hi[1] + 3)
    ax.set_xlabel("x (in)")
    ax.set_ylabel("y (in)")
    ax.set_title(f"World {world.name}: k-means labels ({symbols} symbols) at the true poses\n"
                 "(placed towards the heading, most frequent first, red frame: two or more labels;\n"
                 "dots: every step at its true position, towards its true heading, coloured by its label)",
                 fontsize=8)
    return fig


def _cmap(n: int) -> Any:  # noqa: ARG001
    from matplotlib import colormaps

    return colormaps["tab10"]


def _example() -> tuple[dict[str, Any], dict[str, Any]]:
    from statemerge.datasets.nomad import ACTIONS, WORLDS, explore, world_from_dict

    w = world_from_dict("B", WORLDS["B"])
    run = explore(w, 40, seed=0)
    labels = run.state % 5          # stands in for k-means labels (aliased: 28 poses, 5 labels)
    trace = pl.DataFrame({"episode": [0] * 40, "step": list(range(40)), "t_ns": [i * 10**9 for i in range(40)],
                          "action": [ACTIONS[a] for a in run.action], "obs": labels, "reward": [None] * 40},
                         schema_overrides={"episode": pl.Int32, "step": pl.Int32, "obs": pl.Int32,
                                           "reward": pl.Float64})
    truth = pl.DataFrame({"episode": [0] * 40, "step": list(range(40)), "t_ns": [i * 10**9 for i in range(40)],
                          "state": run.state}, schema_overrides={"episode": pl.Int32, "step": pl.Int32,
                                                                 "state": pl.Int32})
    return {"trace": [Item({"symbols": 5}, trace)], "truth": [Item({}, truth)]}, {"world": "B", "plot_symbols": 5}


def _run_key(coords: dict[str, Any]) -> tuple[tuple[str, Any], ...]:
    return tuple(sorted((k, v) for k, v in coords.items() if k != "symbols"))


@stage(
    name="nomad_aliasing",
    kind="report",
    inputs={"trace": Input(TRACE, many=True, doc="the quantized traces, gathered over 'symbols' (and runs)"),
            "truth": Input(TRUTH, many=True, doc="each run's truth (true grid state per step)")},
    params=[*WORLD_PARAMS, Param("plot_symbols", int, default=12, ge=1, doc="the quantization to plot"),
            *ROBOT_PARAMS],
    outputs={"table": Text(suffix=".md"), "poses": Table(POSE_LABELS), "figure": Figure()},
    example=_example,
)
def nomad_aliasing(trace: list[Item], truth: list[Item], *, world: str, worlds: dict[str, Any], plot_symbols: int,
                   **robot: Any) -> dict[str, Any]:
    """Labels per true pose (repeatability) and poses per label (aliasing) of k-means IR labels; the PNG.

    A quantized trace is matched to the truth item with the same coordinates apart from ``symbols`` (its run);
    ``run`` in the output numbers the runs in sweep order."""
    w = load_world(world, worlds, robot_from_params(robot))
    runs = {_run_key(it.coords): (i, it.value) for i, it in enumerate(truth)}
    parts = []
    for it in trace:
        key = _run_key(it.coords)
        if key not in runs:
            raise InputError(f"trace {dict(it.coords)}: no truth with the coordinates {dict(key)}")
        k = it.coords.get("symbols")
        if k is None:
            k = int(it.value["obs"].max()) + 1 if it.value["obs"].null_count() < it.value.height else 0
        run, tr = runs[key]
        parts.append(pose_labels(it.value, tr, w, int(k)).with_columns(pl.lit(run, pl.Int32).alias("run")))
    poses = pl.concat(parts).select(list(_POSE_SCHEMA)).sort(["symbols", "run", "state"])
    ks = sorted(set(poses["symbols"].to_list()))
    stats = {k: [summary_of(poses.filter((pl.col("symbols") == k) & (pl.col("run") == r)))
                 for r in sorted(set(poses.filter(pl.col("symbols") == k)["run"].to_list()))] for k in ks}
    steps = sorted({it.value.height for it in truth})
    n_pos, n_head = len(np.unique(w.states[:, :2], axis=0)), len(np.unique(w.states[:, 2]))

    def dist(vals: list[float], pct: bool = False, digits: int = 2) -> str:
        v = np.asarray(vals, dtype=float) * (100 if pct else 1)
        unit = "%" if pct else ""
        if len(v) == 1:
            return f"{v[0]:.{0 if pct else digits}f}{unit}"
        return (f"{np.median(v):.{0 if pct else digits}f}{unit} [{v.min():.{0 if pct else digits}f}-"
                f"{v.max():.{0 if pct else digits}f}]")

    n_runs = len(truth)
    lines = [f"# World {w.name}: repeatability and aliasing of k-means IR labels (thesis 4.4.1)", "",
             f"{n_runs} random-action run(s) of {'/'.join(map(str, steps))} steps (independent seeds); {w.n_states} "
             f"reachable poses ({n_pos} positions x {n_head} headings). The thesis: two or more labels at fewer than "
             "10% of the poses (highly repeatable), and the same label at several poses (aliasing: corners look "
             "alike). Each figure: the median over the runs [min-max].", "",
             "| symbols | poses visited | poses with >= 2 labels | steps with their pose's usual label | "
             "poses per label (mean) | poses per label (max) | labels at >= 2 poses | poses per usual label (mean) |",
             "|---|---|---|---|---|---|---|---|"]
    for k in ks:
        st = stats[k]
        cells = [dist([s["visited"] for s in st], digits=0), dist([s["multi_share"] for s in st], True),
                 dist([s["agree"] for s in st], True), dist([s["poses_per_label_mean"] for s in st]),
                 dist([s["poses_per_label_max"] for s in st], digits=0),
                 dist([s["labels_multi_pose"] for s in st], digits=0),
                 dist([s["top_poses_per_label_mean"] for s in st])]
        lines.append(f"| {k} | " + " | ".join(cells) + " |")
    if plot_symbols not in ks:
        plot_symbols = ks[0]
    plot = poses.filter((pl.col("symbols") == plot_symbols) & (pl.col("run") == 0))
    if plot.height == 0:
        plot = poses.filter(pl.col("symbols") == plot_symbols)
        plot = plot.filter(pl.col("run") == plot["run"].min())
    run0 = int(plot["run"][0])
    lines += ["", f"## Labels per pose, {plot_symbols} symbols, run {run0}", "",
              "| pose | visits | labels (most frequent first) | share of the most frequent | poses sharing it |",
              "|---|---|---|---|---|"]
    for r in plot.iter_rows(named=True):
        lines.append(f"| {r['pose']} | {r['visits']} | {r['labels']} | {r['top_share']:.2f} | {r['poses_of_top']} |")
    tr0 = truth[run0].value
    item = next(it for it in trace if it.coords.get("symbols", plot_symbols) == plot_symbols
                and runs[_run_key(it.coords)][0] == run0)
    cols = [c for c in ("x_in", "y_in", "heading_deg") if c in tr0.columns]
    visits = None
    if len(cols) == 3:
        visits = (item.value.select(pl.col("episode").cast(pl.Int64), pl.col("step").cast(pl.Int64), "obs")
                  .join(tr0.select(pl.col("episode").cast(pl.Int64), pl.col("step").cast(pl.Int64), *cols),
                        on=["episode", "step"], how="inner"))
    return {"table": "\n".join(lines) + "\n", "poses": poses, "figure": figure(plot, w, plot_symbols, visits)}
