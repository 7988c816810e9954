"""THE ONE LIST of the places where statemerge departs from (or has to fill a gap in) the thesis.

Every entry names the chapter and experiment it concerns, the choice we made, the thesis's own text, the
reason, and whether a constant was *fitted* (chosen because it reproduces a published number). The benchmark
tables (``stages/benchmark_tables.py``) and the README's "Departures from the thesis" block are both rendered
from this list by :func:`render_markdown` (``python tools/render_departures.py`` rewrites the README block, and
a test fails when it is stale), so the two cannot drift.

Add an entry for any chapter with :func:`departure`; keep ``thesis`` a short quote or paraphrase of the text it
departs from ("(not specified)" where the thesis is silent). This module lives at the package root, outside the
layered subpackages, and imports nothing of the project, so stages and tools may both import it.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

__all__ = ["Departure", "DEPARTURES", "departure", "render_markdown", "for_experiment"]


@dataclass(frozen=True)
class Departure:
    """One departure: where (``chapter``, ``experiment``), what we do, what the thesis says, why, and
    whether a constant was fitted to a published number (``fitted``); ``where`` points at the code."""

    chapter: str
    experiment: str
    choice: str
    thesis: str
    reason: str
    fitted: bool = False
    where: str = ""


DEPARTURES: list[Departure] = []


def departure(chapter: str, experiment: str, choice: str, thesis: str, reason: str, *, fitted: bool = False,
              where: str = "") -> Departure:
    """Register (and return) one entry of the list."""
    d = Departure(chapter, experiment, choice, thesis, reason, fitted, where)
    DEPARTURES.append(d)
    return d


def for_experiment(experiment: str, entries: Iterable[Departure] | None = None) -> list[Departure]:
    """The entries of one experiment (e.g. "benchmarks", "perimeter")."""
    return [d for d in (DEPARTURES if entries is None else entries) if d.experiment == experiment]


def _cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def render_markdown(entries: Iterable[Departure] | None = None, *, heading_level: int = 3) -> str:
    """The entries as Markdown: one table per (chapter, experiment), in the order they were added."""
    entries = list(DEPARTURES if entries is None else entries)
    groups: dict[tuple[str, str], list[Departure]] = {}
    for d in entries:
        groups.setdefault((d.chapter, d.experiment), []).append(d)
    n_fit = sum(d.fitted for d in entries)
    out = [f"{len(entries)} departures ({n_fit} with a constant fitted to a published number), generated from "
           "`statemerge/departures.py`.", ""]
    for (chapter, experiment), ds in groups.items():
        out += [f"{'#' * heading_level} {chapter}: `{experiment}`", "",
                "| choice | the thesis | reason | fitted | where |", "|---|---|---|---|---|"]
        for d in ds:
            out.append(f"| {_cell(d.choice)} | {_cell(d.thesis)} | {_cell(d.reason)} | "
                       f"{'**yes**' if d.fitted else 'no'} | {_cell(d.where) and f'`{_cell(d.where)}`'} |")
        out.append("")
    return "\n".join(out)


# ------------------------------------------------------------------ Chapters 3 and 5: the benchmark worlds
_B = "benchmarks"
departure(
    "Ch. 5.3", _B,
    "The 14 worlds (transition diagrams, aliasing, Gold layout) are reconstructed: Figure 5.1 is missing from the "
    "text, so each diagram was chosen among the readings of the prose that reproduce Table 5.5 with the true model.",
    "Figure 5.1: Test worlds (not in the text); \"a wrong action takes the agent back to the state farthest from "
    "the goal\".",
    "No other source of the worlds exists; Table 5.5 (the true model's scores) is the only check of a reading.",
    fitted=True, where="datasets/benchmark_worlds.py")
departure(
    "Ch. 5.3", _B,
    "Exploration protocol, default episodic: entering the goal ends a logged episode and the robot restarts in a "
    "uniformly random non-goal state. The thesis's single sequence is implemented as protocol = \"single\" and "
    "reported beside it (the exploration-protocol table).",
    "\"Each experiment used a sequence of 200 observations.\"",
    "The restart is a fact of the exploration that the robot (or whoever carries it back) knows; marking it "
    "keeps the learners from modelling a transition goal -> anywhere that the world does not have. The measured "
    "goal visits and oracle ceilings of both protocols are in the tables; the choice was made on this argument, "
    "not on which protocol lands closer to the thesis.",
    where="datasets/benchmark_worlds.py: sample_exploration")
departure(
    "Ch. 5.3", _B,
    "In the single sequence the goal behaves like any state for logging (its percept and a random action are "
    "logged) and the next step is the restart state, with no episode boundary.",
    "(not specified) -- the worlds' goal has no outgoing transitions in the prose.",
    "Our goal is absorbing: without a restart the rest of a 200-step sequence would sit at the goal (Easy 4 "
    "reaches it within a few steps), which cannot be what the thesis learned from.",
    where="datasets/benchmark_worlds.py: sample_exploration")
departure(
    "Ch. 3.3, 5.3", _B,
    "AP re-plans at every step from the most likely state; when it has no plan within the depth limit it takes "
    "a uniformly random action.",
    "\"the planner is invoked again to find a new plan based on the latest estimate of the most likely state\" "
    "(when the percepts differ from the expected ones); nothing on what to do without a plan.",
    "Re-planning every step gives the same actions as re-planning on a surprise while the plan holds, and is "
    "simpler; a random action is the exploration policy's own choice when the model gives none.",
    where="algorithms/planners.py: APPolicy")
departure(
    "Ch. 3.3, 5.3", _B,
    "AP's iterative deepening is limited to 6 actions.",
    "\"iterative deepening\" (no limit given).",
    "Chosen because it reproduces Table 5.5 (Hard 8 / Harder 8 AP below the optimum: the 7-step plan from the "
    "first state is out of reach). The effect is tested on a constructed case, not against the table.",
    fitted=True, where="stages/_benchmark.py: depth_limit")
departure(
    "Ch. 3.3, 5.3", _B,
    "A state with no experienced action (in a learned model: the goal, which ended every episode) is terminal: "
    "V(s) = R(s).",
    "Q(s, a) = R(s) + gamma sum_s' T V(s'); unexperienced (s, a) get Q = 0 (nothing about states with none).",
    "Otherwise the goal would be worth 0 and every Q would vanish; since R does not depend on a, the planners' "
    "choices are those of a reward collected on entering the goal.",
    where="algorithms/planners.py: q_values")
departure(
    "Ch. 3.3, 5.3", _B,
    "Every planner's argmax (most likely state, best action, Voting's vote, the Q_MDP sum, AP's choice among "
    "equally short plans) breaks ties uniformly at random, seeded by the evaluation's seed; ties = \"lowest\" "
    "is kept as an option and Table 5.5 is shown under both (row true_lowest).",
    "(not specified); Easy 4 AL Voting 0.885 lies between the two tie outcomes 0.860 and 0.903.",
    "With lowest-index ties a model that learned nothing (all-zero Q) always takes a1, which is the correct "
    "action in the Easy and Hard worlds: it scored the optimum. Random ties make it act at random.",
    where="algorithms/planners.py: argmax")
departure(
    "Ch. 5.3", _B,
    "Q of the underlying MDP by the thesis's Q-learning (eta 0.1, gamma 0.9, 1000 synchronous sweeps, seeded) in "
    "the tables; exact value iteration (q_method = \"value_iteration\") in the correctness tests and as an option.",
    "\"solved the underlying MDP of the learned POMDP by Q-learning, sweeping each state in turn and sampling "
    "successive states\".",
    "Q-learning is what the thesis ran; value iteration is the independent exact reference the tests compare "
    "with. Our sweep applies the updates of one sweep together (synchronous) so that it is vectorised.",
    where="algorithms/planners.py: q_values")
departure(
    "Ch. 5.3", _B,
    "The true model's goal is absorbing (every action loops on it); a planner given the true model sees a goal "
    "worth R / (1 - gamma).",
    "(not specified)",
    "Ranks actions exactly as a terminal goal would; the evaluator ends a run on entering the goal.",
    where="datasets/benchmark_worlds.py")
departure(
    "Ch. 5.4", _B,
    "z is the thesis's formula as printed, with the pooled deviation's denominator n1 + n2 - 1.",
    "s_p = sqrt(((n1 - 1) s^2 + (n2 - 1) s_r^2) / (n1 + n2 - 1))",
    "Kept as printed (the textbook pooled variance divides by n1 + n2 - 2; the difference is small at n = 10).",
    where="algorithms/evaluation.py: z_statistic")
departure(
    "Ch. 5.3", _B,
    "Bold = significantly better (z > 1.96) than random actions AND than the uninformed model's cell of the same "
    "world and planner.",
    "\"the results that were significantly better than random walk at the 5% error level are shown in bold\".",
    "Beating random is not enough to show learning when a model that knows nothing can beat it by luck of the "
    "tie rule; the bold counts under both rules are reported.",
    where="stages/benchmark_tables.py")
departure(
    "Ch. 5.3", _B,
    "The Random column is the exact expectation of uniformly random actions (a linear system) beside our "
    "simulated trials; Easy 8: exact 0.520, thesis ~0.55.",
    "Random: a simulated baseline (\"random choice of actions\").",
    "The exact value has no sampling noise; the simulated trials are what z is computed against.",
    where="algorithms/evaluation.py: random_baseline_exact")
departure(
    "Ch. 5.3", _B,
    "The Gold worlds' random agent chooses among all four actions (exact 0.496 / 0.309); the thesis's seems to "
    "choose only among the two moves (exact 0.317 / 0.220 that way, close to its 0.30 / 0.22). "
    "random_baseline(moves_only = true) gives the two-move agent.",
    "Random: 0.304 / 0.216 (Gold 6 / Gold 12).",
    "All four actions is the exploration policy's random agent; the two-move reading is available to compare.",
    where="stages/benchmark_baselines.py: random_baseline")
departure(
    "Ch. 5.3", _B,
    "After the goal an episode restarts in a uniformly random non-goal state; the first starts anywhere.",
    "(not specified)",
    "A goal start would be a one-step episode that teaches nothing.",
    where="datasets/benchmark_worlds.py: sample_exploration")

# ------------------------------------------------------------------ Chapter 6: the perimeter robot
_P = "perimeter"
departure(
    "Ch. 6.5", _P,
    "The stochastic ring's transition prior is ours: stay 0.1, advance 0.8, skip 0.1 (ring_hmm params).",
    "\"the transition function can have a stochastic element, allowing for the HMM to stay at the current state "
    "(position) with some small probability, or even advance past the next state\" (no values given).",
    "Absorbs the non-integer period and the corner negotiation; the values are a plausible prior, not fitted.",
    where="algorithms/ring_hmm.py: ring_transitions")
departure(
    "Ch. 6.6, 6.8", _P,
    "Every figure is reported as the median and interquartile range over >= 5 noise seeds per setting.",
    "One run per test case.",
    "A single row's median error moves by 1-3 steps and t_loc by hundreds of steps from one noise seed to "
    "another, so no single run settles pass or fail.",
    where="experiments/perimeter.toml")
departure(
    "Ch. 6.5", _P,
    "The period search warns (in the manifest) when the minimum of D(l) lies on the edge of the searched range "
    "without standing out (D(L) above a quarter of the median D).",
    "Algorithm 3 returns argmin D(l) over [N/(n+1), N/n].",
    "On a trace that is not periodic the argmin sits on an edge of the range and means nothing.",
    where="algorithms/period.py: period_search")

# ------------------------------------------------------------------ Chapter 4: likelihood ascent
_C4 = "chapter4"
departure(
    "Ch. 4.3", _C4,
    "BW and SGA start from the same seeded random transitions (rows uniform on [0.001, 1.001), normalised), a "
    "uniform initial distribution held fixed, and the true emissions held fixed.",
    "(not specified): \"on the same data set, initial configuration of parameters\".",
    "The comparison needs one shared, reproducible start; 4.3 learns only the transition probabilities.",
    where="stages/chapter4_bw_sga.py")
departure(
    "Ch. 4.1, 4.3", _C4,
    "SGA's learning rate is the largest of 0.003, 0.01, 0.03, 0.1 at which it never lost likelihood on any seed "
    "(0.03); the gradient is averaged over the cases and each step is projected back onto the simplex.",
    "The learning rate is not given; \"the estimates for the same probability in all time slices are averaged\".",
    "A rule stated in advance instead of a rate picked to make either learner look good; the projection keeps "
    "the probabilities valid, which the thesis does not say how it did.",
    where="stages/chapter4_report.py")
departure(
    "Ch. 4.3", _C4,
    "The policy check after every BW iteration runs 100 value-iteration steps with discount 0.9; a tie between "
    "actions counts as not correct.",
    "\"100 steps of value iteration\" (no discount given).",
    "A discount is needed for a finite value; a tie is not a policy.",
    where="algorithms/value_iteration.py")
departure(
    "Ch. 4.3, 4.4", _C4,
    "Every run has a fixed length (300 iterations in 4.3, 30 in 4.4), and each setting runs over 20 seeds.",
    "Single runs; the figures show fewer iterations.",
    "Equal lengths make the curves comparable; seeds show the spread the single runs hide.",
    where="experiments/chapter4.toml")
departure(
    "Ch. 4.4", _C4,
    "The reward (exactly 0 or 1) is the third observation column, modelled like x1 and x2 as a Gaussian with the "
    "fixed variance; its learned mean is the learned utility. State 1 has means (10, 5) as in the text.",
    "Three continuous observation variables, the reward among them; the caption swaps the means to (5, 10).",
    "One emission family for all three columns, as the text describes; the states are symmetric, so the swap "
    "changes nothing.",
    where="datasets/chapter4.py")
departure(
    "Ch. 4.4", _C4,
    "Beyond the thesis: 500 and 5000 cases and a variance of 9 beside the 50 cases with variance 1, and the "
    "transition estimate of counting the true states of the same trace as the data's own ceiling.",
    "50 cases, variance 1.",
    "Separates sampling error (what counting the true states also makes) from the learner's own error.",
    where="experiments/chapter4.toml")

# ------------------------------------------------------------------ Chapters 4.4.1 and 5.4: the infrared grid robot
_N = "nomad"
departure(
    "Ch. 5.4", _N,
    "A run that reaches the goal pose after a actions earns 0.9^(a + 1) (a start in the goal earns 0.9), for every "
    "row; reward_offset = 0 gives Table 5.5's 0.9^a.",
    "\"0.9 raised to the number of steps\"; the true model scores 0.65.",
    "The thesis's numbers fit +1: computed exactly, shortest paths give 0.718 under 0.9^a and 0.646 under "
    "0.9^(a+1); random actions give 0.293 and 0.264, the thesis's 0.269 being 3.2 and 0.7 standard errors away.",
    where="datasets/nomad_eval.py")
departure(
    "Ch. 5.4", _N,
    "z is the formula as printed, as in the benchmark tables.",
    "The printed z values of Table 5.6 are about 2.14 times what the printed formula gives from the printed "
    "means and deviations (True: 15.2 by the formula, printed 32.88).",
    "They match the formula with (1/n1 + 1/n2) not square-rooted; we keep the formula and report the finding.",
    where="algorithms/evaluation.py: z_statistic")
departure(
    "Ch. 5.4", _N,
    "Random baseline: 11 random runs per trial x 5 trials = 55 pooled runs.",
    "55 random runs pooled.",
    "The thesis's count, so the z statistics are comparable.",
    where="stages/nomad_baselines.py")
departure(
    "Ch. 4.4.1, 5.4", _N,
    "Our simulator replaces the commercial Nomad 150 simulator: disc robot of radius 9 in, 16 IR sensors on the "
    "rim reading 0-36 in with Gaussian noise of 0.1 in and a 5 degree field of view; forward 25 in, turns of 90 "
    "degrees, noise 0.01 in and 0.1 degree per action.",
    "A Nomad 150 simulator (sensor model not given beyond 0-36 in, low noise, high repeatability).",
    "The robot's geometry and the noise model are our choices within the text's description.",
    where="datasets/nomad.py")
departure(
    "Ch. 4.4.1, 5.4", _N,
    "World A: the 100 x 50 in room with a 12 in chamfer in the upper-right corner (out of sensor reach from the "
    "middle position, so the designed aliased pairs still read the same). World B: a C-shaped corridor of seven "
    "25 in cells in a 75 x 100 in box.",
    "Figures 4.5 and 5.2 are missing; the text gives the sizes and the numbers of poses (12 and 28).",
    "The smallest changes that give the stated numbers of states and the stated aliasing.",
    where="experiments/nomad.toml")
departure(
    "Ch. 5.4", _N,
    "k-means (scikit-learn) fills all 12 clusters, so every symbol labels some pose; the goal percept of a "
    "learned model is the codebook symbol of the noise-free reading at the goal pose.",
    "Some k-means symbols labelled no state.",
    "That is what k-means with 12 clusters on these readings gives; it is why SMTC's cuts fall between symbols "
    "and SMTC equals the percept-as-state model here.",
    where="stages/quantize.py")
departure(
    "Ch. 5.4", _N,
    "AP's depth limit is 10 (the action budget); planners break ties at random; each trial is an independent "
    "exploration trace with its own codebook and learner seed.",
    "(not specified)",
    "The budget bounds any useful plan; ties as in the benchmark tables.",
    where="experiments/nomad.toml")
departure(
    "Ch. 4.4.1", _N,
    "World B is analysed at 8, 12, 16 and 28 symbols over 10 runs of 500 steps (12 plotted).",
    "One 500-step run; the number of clusters is not given.",
    "The repeatability and aliasing figures depend on the number of symbols.",
    where="stages/nomad_aliasing.py")

# ------------------------------------------------------------------ Chapter 7 and Appendix A: the arm
_A = "arm"
departure(
    "Ch. 7.2, App. A", _A,
    "The canonical equations are derived anew from the appendix's T and U: the printed theta'' has the gravity "
    "term (g/l) sin theta cos theta / cos^2 phi instead of (g/l) sin theta / cos phi, and the printed phi'' lacks "
    "the 1/l of its forcing term.",
    "The equations printed in 7.2 and at the end of Appendix A.",
    "Energy drifts 17% with the printed equations at rest and < 1e-7 with ours; against a Cartesian bob under "
    "the rod constraint the printed ones are off by 0.18-0.38 m, ours by < 1e-5 m.",
    where="datasets/pendulum.py")
departure(
    "Ch. 7.2", _A,
    "Starting and stopping the support are impulses that keep the bob's absolute velocity (phi' jumps to -r "
    "omega / l when circling begins); the support circle passes through the rest point.",
    "The ball starts at rest; switching between actions is not modelled.",
    "The generalised support acceleration makes rest and switching exact; the velocity jump is the physical "
    "limit of a fast start.",
    where="datasets/pendulum.py")
departure(
    "Ch. 7.3", _A,
    "Camera focal length 280 px (fitted: always-a gives a steady H of about 27 px, Table 7.1's alpha = 0 row has "
    "28.4); patch radius 60 mm so that 10% misclassified pixels shrink H by about 11%; offset, tilt, yaw, centroid "
    "noise 0.4 px chosen.",
    "An uncalibrated overhead camera, 160 x 120 px; about 10% of the ball's pixels classified as the patch's.",
    "The thesis gives no calibration; H in pixels is only comparable with its numbers at a matched scale.",
    fitted=True, where="datasets/pendulum.py")
departure(
    "Ch. 7.3", _A,
    "Timing: a stall with probability 0.002 per tick lasting 10-60 ms (the arm holds), a lost frame with "
    "probability 0.001, each frame captured 2 ms before its control tick.",
    "\"rare longer delays\".",
    "Chosen values for rare events; each lost frame is a NaN slot in the trace and counted.",
    where="datasets/pendulum.py")
departure(
    "Ch. 7.4", _A,
    "Figure 7.4: with the corrected equations the attractor under periodic forcing is a stable limit cycle "
    "(83.7 mm), not chaotic; Figure 7.6 averages the step-start states of circle 9.",
    "An attractor of a chaotic-looking shape.",
    "Possibly the printed (erroneous) equations were integrated; ours are checked against independent formulations.",
    where="stages/arm_dynamics.py")
departure(
    "Ch. 7.6", _A,
    "Exploration is one continuous run of about 1000 revolutions (four passes of a^4 b^k a^k b^10, k = 1..10); "
    "Table 7.1 is redone for the 7.6 setting (C(a) = 50); a state with no outgoing transition is absorbing and "
    "earns its own mean H.",
    "Several exploration runs; Table 7.1 for the ellipse setting of 7.5.",
    "One trace per seed keeps the pipeline's trace a single log; the optional joint-space ellipse is not built.",
    where="experiments/arm.toml")
departure(
    "Ch. 7.6", _A,
    "In our simulator the open-loop circle r = 30 mm is efficient (R = 8.66 at alpha = 0.5) and beats every a/b "
    "controller, learned or threshold, at alpha = 0.5.",
    "The learned policy beats all 16 baselines at alpha = 0.5.",
    "Reported as measured: the idealised dynamics reach a high orbit at r = 30 mm cheaply (the jump of Figure "
    "7.6 lies between r = 16 and 32 mm at omega / omega_0 = 1.16); no constant was tuned to change it.",
    where="stages/arm_report.py")
