"""Tables of the under-actuated arm experiment (thesis Chapter 7): the k-means MDP's per-state summary,
the average-reward policies, closed-loop evaluation rows and the Fig. 7.6 grid.

ARM_STATES, one row per (state, action) of the learned MDP (its transitions are in the MODEL table):
  state int32, action string, n_state int32 (trace steps in the state), h_state float64 (their mean H,
  px), n int32 (transitions from the state under the action), h_next / h_next_std float64 (mean / sd of
  H over the next steps of those transitions, px; null if none), cost float64 (C(a)).
ARM_POLICY, one row per (alpha, state): alpha, state, action (string), h_state, gain (R_hat = the
  policy's average reward from the initial state s0), V (V(s0) = 0), s0 int32, iterations int32, lo / hi
  (when the states are intervals [lo, hi) of the height feature, as chosen by ``arm_joint``; null for
  k-means states).
ARM_EVAL, one row per (controller, seed) of a closed-loop run: controller (name), kind ("learned",
  "open_loop", "threshold", "reference"), alpha (the cost multiplier a learned policy was planned for;
  null otherwise), param (r in mm of an open-loop circle, Theta in px of a threshold; null otherwise),
  seed, revolutions, H_mean (mean H over the revolutions, px), C_mean (mean cost), a_frac (fraction of
  revolutions with the support circling), H_sd (sd of the per-revolution mean H), group (the sweep
  coordinates of a learned controller, filled in by the report; null otherwise).
ARM_PATH, one row per revolution of a sample run: controller, seed, revolution, H (mean H of the
  revolution, px), radius_mm (the command; 0 = rest).
ARM_GRID, one row per grid point of Fig. 7.6: r_mm, omega_hz, omega_ratio (omega / omega0), h_mm (mean
  true height l + z over the circle after the settling circles).
"""

from __future__ import annotations

import pyarrow as pa

from statemerge.pipeline.schema import TableSchema

ARM_STATES = TableSchema(
    name="arm_states",
    fields=(
        pa.field("state", pa.int32(), False),
        pa.field("action", pa.string(), False),
        pa.field("n_state", pa.int32(), False),
        pa.field("h_state", pa.float64(), True),
        pa.field("n", pa.int32(), False),
        pa.field("h_next", pa.float64(), True),
        pa.field("h_next_std", pa.float64(), True),
        pa.field("cost", pa.float64(), False),
    ),
    doc="Per (state, action) of the learned arm MDP: visits, mean H of the state and of its successors, cost.",
)

ARM_POLICY = TableSchema(
    name="arm_policy",
    fields=(
        pa.field("alpha", pa.float64(), False),
        pa.field("state", pa.int32(), False),
        pa.field("action", pa.string(), False),
        pa.field("h_state", pa.float64(), True),
        pa.field("gain", pa.float64(), False),
        pa.field("V", pa.float64(), False),
        pa.field("s0", pa.int32(), False),
        pa.field("iterations", pa.int32(), False),
        pa.field("lo", pa.float64(), True),
        pa.field("hi", pa.float64(), True),
    ),
    doc="Average-reward optimal policy per cost multiplier alpha: action per state, predicted R_hat, V(s0) = 0.",
)

ARM_EVAL = TableSchema(
    name="arm_eval",
    fields=(
        pa.field("controller", pa.string(), False),
        pa.field("kind", pa.string(), False),
        pa.field("alpha", pa.float64(), True),
        pa.field("param", pa.float64(), True),
        pa.field("seed", pa.int32(), False),
        pa.field("revolutions", pa.int32(), False),
        pa.field("H_mean", pa.float64(), False),
        pa.field("C_mean", pa.float64(), False),
        pa.field("a_frac", pa.float64(), False),
        pa.field("H_sd", pa.float64(), False),
        pa.field("group", pa.string(), True),
    ),
    doc="Closed-loop runs of arm controllers in the simulator: mean H, mean cost per revolution, per seed.",
)

ARM_PATH = TableSchema(
    name="arm_path",
    fields=(
        pa.field("controller", pa.string(), False),
        pa.field("seed", pa.int32(), False),
        pa.field("revolution", pa.int32(), False),
        pa.field("H", pa.float64(), True),
        pa.field("radius_mm", pa.float64(), False),
    ),
    doc="Sample path of a closed-loop run: the mean H of every revolution and the commanded radius.",
)

ARM_GRID = TableSchema(
    name="arm_grid",
    fields=(
        pa.field("r_mm", pa.float64(), False),
        pa.field("omega_hz", pa.float64(), False),
        pa.field("omega_ratio", pa.float64(), False),
        pa.field("h_mm", pa.float64(), False),
    ),
    doc="Fig. 7.6: mean steady-orbit height of the simulated arm per support radius and circling frequency.",
)
