"""Thesis coverage: every algorithm, table and figure of the thesis, and where it lives in the project.

    python tools/thesis_coverage.py            # rewrites docs/thesis-coverage.md from COVERAGE
    python tools/thesis_coverage.py --check    # exit 1 if the page is stale or a reference is broken

``tests/test_thesis_coverage.py`` checks that (1) every "Algorithm N", "Table X.Y" and "Figure X.Y" named
in the thesis text has an entry, (2) every reference of an entry resolves (an importable object, a
registered stage, a defined experiment node, an existing file), (3) an entry marked "not built" names no
code, and (4) the page is the rendering of this list. So the page cannot claim what the code lacks.

Reference forms: ``py:module.attr`` (importable), ``stage:NAME`` (registered), ``exp:EXPERIMENT`` or
``exp:EXPERIMENT:NODE`` (in the config), ``file:PATH`` (relative to the repository).
"""

from __future__ import annotations

import argparse
import re
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "thesis-coverage.md"
THESIS_CANDIDATES = (ROOT.parent / "shared" / "thesis", ROOT / "tests" / "data" / "thesis")


@dataclass(frozen=True)
class Item:
    """One thesis item: id ("Table 5.1"), what it is, status ("built", "partial", "not built", "n/a"),
    where it lives (references), and a note."""

    id: str
    what: str
    status: str
    where: tuple[str, ...] = ()
    note: str = ""


COVERAGE: tuple[Item, ...] = (
    # ---------------------------------------------------------------- algorithms
    Item("Algorithm 1", "SMTC: state merging by trajectory clustering", "built",
         ("py:statemerge.algorithms.smtc.SMTC", "py:statemerge.algorithms.smtc_fast.fast_cluster", "stage:smtc",
          "exp:benchmarks:smtc"), "reference (N x N) and exact O(N log N) implementations"),
    Item("Algorithm 2", "WALLFOLLOW: the wall-following controller", "built",
         ("py:statemerge.datasets.wallfollow.wallfollow", "stage:wallfollow_sim", "exp:perimeter")),
    Item("Algorithm 3", "period search and LEARNDISCRETEHMM (ring HMM)", "built",
         ("py:statemerge.algorithms.period.period_search", "py:statemerge.algorithms.ring_hmm.RingHMM",
          "stage:period_search", "stage:ring_hmm")),
    Item("Algorithm 4", "ARMPOLICY: the arm's policy as intervals of H", "built",
         ("py:statemerge.algorithms.avg_reward.policy_intervals", "py:statemerge.datasets.pendulum.IntervalPolicy",
          "stage:arm_report"), "learned by k-means + average-reward policy iteration (arm_plan) or with the "
         "boundaries chosen together with the policy (arm_joint)"),
    # ---------------------------------------------------------------- Chapter 3
    Item("Figure 3.1", "a DBN / influence diagram of a POMDP", "n/a",
         note="a diagram; the model is statemerge.algorithms.pomdp.POMDP"),
    # ---------------------------------------------------------------- Chapter 4
    Item("Figure 4.1", "SGA vs Baum-Welch log-likelihood, two-state HMM", "built",
         ("stage:chapter4_bw_sga", "stage:chapter4_report", "exp:chapter4:report"), "fig4_1.png of the report"),
    Item("Figure 4.2", "convergence of the transition parameters, SGA and BW", "built",
         ("stage:chapter4_bw_sga", "exp:chapter4:report"), "fig4_2.png"),
    Item("Figure 4.3", "BW convergence of the action models", "built", ("exp:chapter4:pomdp_learn",
                                                                           "exp:chapter4:report"), "fig4_3.png"),
    Item("Figure 4.4", "BW on a two-state POMDP with continuous observations", "built",
         ("py:statemerge.algorithms.baum_welch.GaussianEmission", "stage:chapter4_gaussian_bw",
          "exp:chapter4:report"), "fig4_4.png (a-d)"),
    Item("Figure 4.5", "World B of the infrared robot (k-means of IR readings)", "built",
         ("py:statemerge.algorithms.quantize.KMeansQuantizer", "stage:quantize", "stage:nomad_aliasing",
          "exp:nomad:aliasing"), "the figure is missing; the world is ours (a C-shaped corridor of 7 cells)"),
    # ---------------------------------------------------------------- Chapter 5
    Item("Figure 5.1", "the benchmark worlds Easy, Hard, Harder", "built",
         ("py:statemerge.datasets.benchmark_worlds.make_world",), "the figure is missing; defined by issue 4"),
    Item("Figure 5.2", "World A of the Nomad simulator", "built", ("py:statemerge.datasets.nomad.load_world",
                                                                      "stage:nomad_sim", "exp:nomad:explore"),
         "the figure is missing; 100 x 50 in with a chamfer in the upper-right corner"),
    Item("Table 5.1", "SGA in the 14 benchmark worlds, four planners", "built",
         ("stage:sga", "stage:benchmark_tables", "exp:benchmarks:tables")),
    Item("Table 5.2", "Baum-Welch in the benchmark worlds", "built",
         ("stage:baum_welch", "exp:benchmarks:tables")),
    Item("Table 5.3", "BFMM in the benchmark worlds", "built", ("stage:bfmm", "exp:benchmarks:tables")),
    Item("Table 5.4", "SMTC (seven similarity variants) in the benchmark worlds", "built",
         ("stage:smtc", "exp:benchmarks:tables")),
    Item("Table 5.5", "planning with the true models", "built",
         ("stage:true_model_baseline", "exp:benchmarks:tables")),
    Item("Table 5.6", "four learners and five planners on the Nomad robot", "built",
         ("stage:nomad_evaluate", "stage:nomad_baselines", "stage:nomad_table", "exp:nomad:table")),
    # ---------------------------------------------------------------- Chapter 6
    Item("Figure 6.1", "the robot Mr. Spoon", "n/a", note="a photograph; simulated by datasets/wallfollow.py"),
    Item("Figure 6.2", "the lower deck of Mr. Spoon", "n/a", note="a drawing; sensor layout in datasets/wallfollow.py"),
    Item("Figure 6.3", "the 5 m x 5 m world", "built", ("file:experiments/perimeter.toml",),
         "room office5 in [worlds.wallfollow]"),
    Item("Figure 6.4", "a compass training trace", "built", ("exp:perimeter:ingest_train",)),
    Item("Figure 6.5", "mismatch D(l) against the period (L = 424)", "built", ("stage:period_search",),
         "the D(l) curve table and PNG of every period_search artifact"),
    Item("Figure 6.6", "localization: most likely vs true state", "built",
         ("stage:localize", "stage:perimeter_report", "exp:perimeter:report")),
    Item("Figure 6.7", "the von Mises density", "n/a", note="an illustration; statemerge.algorithms.vonmises"),
    Item("Figure 6.8", "estimating the preferred direction", "built",
         ("py:statemerge.algorithms.vonmises.mean_direction",)),
    Item("Figure 6.9", "the 3 m x 3 m world", "built", ("file:experiments/perimeter.toml",),
         "room office3 in [worlds.wallfollow]"),
    Item("Figure 6.10", "the second world's trace", "built", ("exp:perimeter:ingest_train",)),
    Item("Figure 6.11", "mismatch D(l), second world (L = 547)", "built", ("stage:period_search",)),
    Item("Figure 6.12", "self-localization from step 0", "built", ("exp:perimeter:report",)),
    Item("Figure 6.13", "self-localization from step 100", "built", ("exp:perimeter:report",)),
    Item("Figure 6.14", "self-localization from step 300", "built", ("exp:perimeter:report",)),
    Item("Figure 6.15", "self-localization from step 800", "built", ("exp:perimeter:report",)),
    Item("Table 6.1", "wall-following command parameters", "built", ("py:statemerge.datasets.wallfollow.SPEEDS",)),
    # ---------------------------------------------------------------- Chapter 7
    Item("Figure 7.1", "the experimental arm", "n/a", note="a photograph"),
    Item("Figure 7.2", "spherical pendulum parametrization", "partial",
         ("py:statemerge.datasets.pendulum.bob_position", "py:statemerge.datasets.pendulum.accelerations",
          "py:statemerge.datasets.pendulum.appendix_rhs"),
         "the parametrization and the corrected equations of Appendix A; no drawing"),
    Item("Figure 7.3", "integrated motion, r = 50 mm, 1.25 Hz", "built", ("stage:arm_dynamics", "exp:arm:dynamics")),
    Item("Figure 7.4", "the attractor under periodic forcing", "built", ("stage:arm_dynamics", "exp:arm:dynamics"),
         "simulated: a stable limit cycle"),
    Item("Figure 7.5", "the overshoot at r = 120 mm", "built", ("stage:arm_dynamics", "exp:arm:dynamics")),
    Item("Figure 7.6", "steady-orbit height against r and omega/omega_0", "built",
         ("py:statemerge.datasets.pendulum.circle_grid_heights", "stage:arm_dynamics", "exp:arm:dynamics")),
    Item("Figure 7.7", "observed transitions, ellipsoidal action", "not built",
         note="the joint-space ellipse action of 7.5 is optional in the pendulum-arm issue; not simulated"),
    Item("Figure 7.8", "the LVQ codebook of a 16-D embedding", "partial", ("stage:quantize", "exp:arm:quantize"),
         "the 40-D embedding's codebook is an artifact (feature = embed); not drawn"),
    Item("Figure 7.9", "performance against the cost multiplier", "partial", ("stage:arm_report", "exp:arm:report"),
         "the 7.6 counterpart (Fig. 7.13) shows the policies learned for each alpha and the exploration schedule"),
    Item("Figure 7.10", "control signal and height under the optimal policy", "built",
         ("stage:arm_report", "exp:arm:report")),
    Item("Figure 7.11", "orbit height against the radius", "partial", ("stage:arm_baselines", "exp:arm:baselines"),
         "mean H of the open-loop circles r = 0..70 mm in the report's table; no separate figure"),
    Item("Figure 7.12", "observed transitions, circular action", "built", ("stage:arm_report", "exp:arm:report")),
    Item("Figure 7.13", "R against alpha: learned, open-loop and threshold controllers", "built",
         ("stage:arm_report", "exp:arm:report")),
    Item("Table 7.1", "predicted vs measured average reward", "built",
         ("py:statemerge.algorithms.avg_reward.policy_iteration", "stage:arm_plan", "stage:arm_eval",
          "exp:arm:report"), "for the 7.6 setting (C(a) = 50, alpha in [0, 1]), simulated"),
)

STATUSES = ("built", "partial", "not built", "n/a")

#: the items the thesis names (checked against the thesis text when it is available, e.g. in CI)
THESIS_IDS: tuple[str, ...] = (
    "Algorithm 1",
    "Algorithm 2",
    "Algorithm 3",
    "Algorithm 4",
    "Figure 3.1",
    "Figure 4.1",
    "Figure 4.2",
    "Figure 4.3",
    "Figure 4.4",
    "Figure 4.5",
    "Figure 5.1",
    "Figure 5.2",
    "Figure 6.1",
    "Figure 6.2",
    "Figure 6.3",
    "Figure 6.4",
    "Figure 6.5",
    "Figure 6.6",
    "Figure 6.7",
    "Figure 6.8",
    "Figure 6.9",
    "Figure 6.10",
    "Figure 6.11",
    "Figure 6.12",
    "Figure 6.13",
    "Figure 6.14",
    "Figure 6.15",
    "Figure 7.1",
    "Figure 7.2",
    "Figure 7.3",
    "Figure 7.4",
    "Figure 7.5",
    "Figure 7.6",
    "Figure 7.7",
    "Figure 7.8",
    "Figure 7.9",
    "Figure 7.10",
    "Figure 7.11",
    "Figure 7.12",
    "Figure 7.13",
    "Table 5.1",
    "Table 5.2",
    "Table 5.3",
    "Table 5.4",
    "Table 5.5",
    "Table 5.6",
    "Table 6.1",
    "Table 7.1",
)


def thesis_ids(text: str) -> set[str]:
    """Every "Algorithm N", "Table X.Y" and "Figure X.Y" ("Fig." too) named in the thesis text."""
    found = re.findall(r"\b(Algorithm [0-9]+|Table [0-9]+\.[0-9]+|(?:Figure|Fig\.) [0-9]+\.[0-9]+)", text)
    return {f.replace("Fig. ", "Figure ") for f in found}


def thesis_text() -> str | None:
    for d in THESIS_CANDIDATES:
        files = sorted(d.glob("*.txt")) if d.is_dir() else []
        if files:
            return "\n".join(f.read_text(errors="replace") for f in files)
    return None


def broken_references(items: tuple[Item, ...] = COVERAGE) -> list[str]:
    """References that do not resolve, as "id: ref (why)"."""
    import importlib

    from statemerge.pipeline.config import load_config
    from statemerge.pipeline.execute import load_registry
    from statemerge.pipeline.stage import REGISTRY

    cfg = load_config(ROOT / "pipeline.toml")
    load_registry(cfg.registry)
    bad = []
    for it in items:
        if it.status not in STATUSES:
            bad.append(f"{it.id}: status {it.status!r} is not one of {STATUSES}")
        if it.status == "not built" and it.where:
            bad.append(f"{it.id}: marked 'not built' but names {it.where[0]}")
        for ref in it.where:
            kind, _, rest = ref.partition(":")
            ok = True
            if kind == "py":
                mod, _, attr = rest.rpartition(".")
                try:
                    ok = hasattr(importlib.import_module(mod), attr)
                except ImportError:
                    ok = False
            elif kind == "stage":
                ok = rest in REGISTRY
            elif kind == "exp":
                exp, _, node = rest.partition(":")
                e = cfg.experiments.get(exp)
                ok = e is not None and (not node or node in e.get("nodes", {}))
            elif kind == "file":
                ok = (ROOT / rest).exists()
            else:
                ok = False
            if not ok:
                bad.append(f"{it.id}: {ref} does not resolve")
    return bad


def render(items: tuple[Item, ...] = COVERAGE) -> str:
    counts = {s: sum(it.status == s for it in items) for s in STATUSES}
    lines = ["# Thesis coverage", "",
             "Every algorithm, table and figure of the thesis, and where it lives in the project. Generated by",
             "`python tools/thesis_coverage.py` from `tools/thesis_coverage.py`; `tests/test_thesis_coverage.py`",
             "checks that every item the thesis names is listed and that every reference resolves.", "",
             "Status: " + ", ".join(f"{n} {s}" for s, n in counts.items()) + ".", "",
             "| item | what | status | where | note |", "|---|---|---|---|---|"]
    for it in items:
        where = "<br>".join(f"`{w}`" for w in it.where) or "–"
        lines.append(f"| {it.id} | {it.what} | {it.status} | {where} | {it.note or '–'} |")
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--check", action="store_true")
    args = ap.parse_args()
    if args.check:
        problems = broken_references()
        if PAGE.read_text() != render():
            problems.append(f"{PAGE} is stale: run python tools/thesis_coverage.py")
        print("\n".join(problems) or "thesis coverage: OK")
        return 1 if problems else 0
    PAGE.write_text(render())
    print(f"wrote {PAGE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
