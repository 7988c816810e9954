"""A helper module imported by a toy stage (tests edit it to check code versions)."""

import numpy as np


def noisy_counts(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, 10, size=n)
