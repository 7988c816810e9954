"""THE THESIS'S PUBLISHED NUMBERS (Nikovski, Tables 5.1-5.5), for side-by-side display only.

These are *not* results of this code: they are copied from the thesis text (section 5.3, exploration
traces of 200 steps, means over ten trials) so that reports can print the thesis value beside ours.
Nothing in statemerge may fit to them or use them as a result. Our own figures come from running the
algorithms (``pipeline run benchmarks``).

``THESIS_TABLES[table][world] = (AP, MLS, Voting, QMDP, Avg, Random)``; world names as in
datasets/benchmark_worlds.py. Table 5.5 is the true-model table. Known differences in the Random column
(thesis simulated it; ours is exact): Easy 8 (exact 0.520 vs the thesis's ~0.55) and Gold (the thesis's
random agent seems to choose only among the two moves: exact 0.317 / 0.220 that way, 0.496 / 0.309 with all
four actions, which is what we report).
"""

from __future__ import annotations

__all__ = ["COLUMNS", "TABLE_LEARNER", "TABLE_TITLES", "THESIS_TABLES", "thesis_value"]

COLUMNS: tuple[str, ...] = ("AP", "MLS", "Voting", "QMDP", "Avg", "Random")

#: which learner each table reports
TABLE_LEARNER: dict[str, str] = {
    "5.1": "sga", "5.2": "baum_welch", "5.3": "bfmm", "5.4": "smtc", "5.5": "true",
}

TABLE_TITLES: dict[str, str] = {
    "5.1": "Steepest gradient ascent in the log-likelihood of observations",
    "5.2": "Baum-Welch",
    "5.3": "Best-first model merging",
    "5.4": "State merging by trajectory clustering",
    "5.5": "Planning by means of the true POMDP models",
}

THESIS_TABLES: dict[str, dict[str, tuple[float, float, float, float, float, float]]] = {
    "5.1": {
        "easy4_na": (0.898, 0.855, 0.855, 0.855, 0.866, 0.794),
        "easy4_al": (0.877, 0.885, 0.881, 0.903, 0.886, 0.780),
        "easy8_na": (0.720, 0.730, 0.730, 0.730, 0.728, 0.553),
        "easy8_al": (0.759, 0.781, 0.781, 0.781, 0.776, 0.542),
        "hard4_na": (0.854, 0.783, 0.783, 0.783, 0.801, 0.618),
        "hard4_al": (0.856, 0.860, 0.860, 0.860, 0.859, 0.605),
        "hard8_na": (0.649, 0.712, 0.712, 0.712, 0.696, 0.224),
        "hard8_al": (0.501, 0.664, 0.664, 0.664, 0.624, 0.223),
        "harder4_na": (0.722, 0.783, 0.783, 0.783, 0.768, 0.603),
        "harder4_al": (0.817, 0.797, 0.793, 0.821, 0.807, 0.597),
        "harder8_na": (0.458, 0.569, 0.569, 0.569, 0.541, 0.239),
        "harder8_al": (0.553, 0.561, 0.557, 0.557, 0.557, 0.232),
        "gold6_na": (0.716, 0.674, 0.674, 0.674, 0.685, 0.304),
        "gold12_al": (0.398, 0.542, 0.542, 0.538, 0.505, 0.216),
    },
    "5.2": {
        "easy4_na": (0.898, 0.894, 0.898, 0.903, 0.898, 0.794),
        "easy4_al": (0.864, 0.881, 0.890, 0.894, 0.882, 0.780),
        "easy8_na": (0.769, 0.793, 0.792, 0.794, 0.787, 0.553),
        "easy8_al": (0.770, 0.810, 0.813, 0.817, 0.802, 0.542),
        "hard4_na": (0.827, 0.852, 0.856, 0.860, 0.849, 0.618),
        "hard4_al": (0.783, 0.860, 0.860, 0.860, 0.841, 0.605),
        "hard8_na": (0.417, 0.606, 0.606, 0.606, 0.559, 0.224),
        "hard8_al": (0.412, 0.710, 0.712, 0.712, 0.636, 0.223),
        "harder4_na": (0.773, 0.860, 0.860, 0.860, 0.838, 0.603),
        "harder4_al": (0.705, 0.667, 0.678, 0.678, 0.682, 0.597),
        "harder8_na": (0.408, 0.655, 0.664, 0.664, 0.598, 0.239),
        "harder8_al": (0.365, 0.555, 0.601, 0.611, 0.533, 0.232),
        "gold6_na": (0.720, 0.833, 0.833, 0.833, 0.804, 0.304),
        "gold12_al": (0.427, 0.534, 0.549, 0.548, 0.515, 0.216),
    },
    "5.3": {
        "easy4_na": (0.894, 0.898, 0.903, 0.903, 0.899, 0.794),
        "easy4_al": (0.873, 0.894, 0.903, 0.903, 0.893, 0.780),
        "easy8_na": (0.745, 0.811, 0.817, 0.817, 0.797, 0.553),
        "easy8_al": (0.763, 0.817, 0.817, 0.817, 0.803, 0.542),
        "hard4_na": (0.803, 0.860, 0.860, 0.860, 0.846, 0.618),
        "hard4_al": (0.765, 0.854, 0.860, 0.860, 0.835, 0.605),
        "hard8_na": (0.477, 0.664, 0.675, 0.712, 0.632, 0.224),
        "hard8_al": (0.428, 0.650, 0.712, 0.712, 0.625, 0.223),
        "harder4_na": (0.780, 0.860, 0.860, 0.860, 0.840, 0.603),
        "harder4_al": (0.783, 0.690, 0.692, 0.692, 0.714, 0.597),
        "harder8_na": (0.421, 0.652, 0.660, 0.675, 0.602, 0.239),
        "harder8_al": (0.406, 0.624, 0.614, 0.616, 0.565, 0.232),
        "gold6_na": (0.801, 0.833, 0.833, 0.833, 0.825, 0.304),
        "gold12_al": (0.425, 0.589, 0.597, 0.605, 0.554, 0.216),
    },
    "5.4": {
        "easy4_na": (0.903, 0.903, 0.903, 0.903, 0.903, 0.794),
        "easy4_al": (0.890, 0.882, 0.880, 0.882, 0.884, 0.780),
        "easy8_na": (0.728, 0.699, 0.699, 0.699, 0.706, 0.553),
        "easy8_al": (0.751, 0.719, 0.719, 0.719, 0.727, 0.542),
        "hard4_na": (0.860, 0.821, 0.821, 0.821, 0.831, 0.618),
        "hard4_al": (0.860, 0.860, 0.860, 0.860, 0.860, 0.605),
        "hard8_na": (0.558, 0.547, 0.547, 0.547, 0.550, 0.224),
        "hard8_al": (0.710, 0.712, 0.712, 0.712, 0.711, 0.223),
        "harder4_na": (0.726, 0.803, 0.803, 0.803, 0.784, 0.603),
        "harder4_al": (0.678, 0.690, 0.678, 0.690, 0.684, 0.597),
        "harder8_na": (0.528, 0.558, 0.558, 0.558, 0.551, 0.239),
        "harder8_al": (0.579, 0.579, 0.579, 0.579, 0.579, 0.232),
        "gold6_na": (0.626, 0.699, 0.699, 0.699, 0.681, 0.304),
        "gold12_al": (0.368, 0.402, 0.396, 0.389, 0.389, 0.216),
    },
    "5.5": {
        "easy4_na": (0.903, 0.903, 0.903, 0.903, 0.903, 0.774),
        "easy4_al": (0.903, 0.903, 0.885, 0.903, 0.898, 0.803),
        "easy8_na": (0.817, 0.817, 0.817, 0.817, 0.817, 0.550),
        "easy8_al": (0.817, 0.817, 0.817, 0.817, 0.817, 0.549),
        "hard4_na": (0.860, 0.860, 0.860, 0.860, 0.860, 0.600),
        "hard4_al": (0.860, 0.860, 0.860, 0.860, 0.860, 0.575),
        "hard8_na": (0.707, 0.712, 0.712, 0.712, 0.711, 0.225),
        "hard8_al": (0.697, 0.712, 0.712, 0.712, 0.708, 0.270),
        "harder4_na": (0.860, 0.860, 0.860, 0.860, 0.860, 0.606),
        "harder4_al": (0.475, 0.475, 0.475, 0.842, 0.567, 0.578),
        "harder8_na": (0.708, 0.712, 0.712, 0.712, 0.711, 0.235),
        "harder8_al": (0.691, 0.586, 0.586, 0.706, 0.642, 0.253),
        "gold6_na": (0.833, 0.833, 0.833, 0.833, 0.833, 0.301),
        "gold12_al": (0.767, 0.767, 0.765, 0.767, 0.767, 0.221),
    },
}


def thesis_value(table: str, world: str, column: str) -> float | None:
    """The thesis's published value of one cell, or None if the table/world/column is not in the thesis."""
    row = THESIS_TABLES.get(table, {}).get(world)
    if row is None or column not in COLUMNS:
        return None
    return row[COLUMNS.index(column)]
