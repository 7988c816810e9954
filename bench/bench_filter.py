"""Belief filtering on a Chapter-6-style ring HMM (issue 5 target: >= 10^6 steps/s at K = 547).

The ring: K = 547 states, each stays / advances one / skips one with probabilities
0.2 / 0.7 / 0.1; 12 symbols, every state emits 3 of them (so most symbols are impossible in a
given state, like the learned emission tables of 6.2).  The trace is a walk on the true ring
with 0.1% of the symbols replaced by uniformly random ones, which makes some observations
impossible and exercises the reset-to-uniform rule.  Baselines are plain numpy loops with the
same semantics (dense matrix-vector product, scipy CSR, banded slicing), measured in the same
run on a shorter prefix of the same trace.
"""

from __future__ import annotations

import numpy as np

from bench.harness import Section, fmt, md_table, measure

K = 547
N_SYMBOLS = 12
P_STAY, P_ADV, P_SKIP = 0.2, 0.7, 0.1
CORRUPT = 1e-3
REPEATS = 5


def ring_world(n: int, seed: int = 0):
    """(band, E, obs (n,), true states (n,)) of the benchmark ring."""
    from statemerge.algorithms.filtering import ring_band

    rng = np.random.default_rng(seed)
    E = np.zeros((K, N_SYMBOLS))
    for s in range(K):
        E[s, rng.choice(N_SYMBOLS, 3, replace=False)] = rng.random(3) + 0.05
    E /= E.sum(axis=1, keepdims=True)
    steps = rng.choice(3, size=n, p=[P_STAY, P_ADV, P_SKIP])
    steps[0] = 0
    states = (int(rng.integers(K)) + np.cumsum(steps)) % K
    cum = np.cumsum(E, axis=1)
    obs = np.minimum((rng.random(n)[:, None] > cum[states]).sum(axis=1), N_SYMBOLS - 1)
    bad = rng.random(n) < CORRUPT
    obs[bad] = rng.integers(0, N_SYMBOLS, int(bad.sum()))
    return ring_band(K, P_STAY, P_ADV, P_SKIP), E, obs.astype(np.int64), states


def _numpy_filter(obs, E, predict):
    """The reference loop with a pluggable prediction b -> b @ T; returns (argmax, resets)."""
    b = np.full(K, 1.0 / K)
    out = np.empty(obs.shape[0], dtype=np.int64)
    resets = 0
    for t, o in enumerate(obs):
        b = (b if t == 0 else predict(b)) * E[:, o]
        z = b.sum()
        if z > 0:
            b /= z
        else:
            b = np.full(K, 1.0 / K)
            resets += 1
        out[t] = np.argmax(b)
    return out, resets


def setup(impl: str, n: int, n_world: int | None = None, seed: int = 0):
    """A callable that filters the first n steps of the n_world-step benchmark trace with ``impl``."""
    band, E, obs, states = ring_world(n_world or n, seed)
    obs, states = obs[:n], states[:n]
    if impl == "ours":
        from statemerge.algorithms.filtering import filter_beliefs

        def run():
            r = filter_beliefs(band, E, obs)
            return {"n_resets": r.n_resets, "accuracy": float(np.mean(r.states == states))}

        return run
    T = band.dense()[0]
    if impl == "dense":
        predict = lambda b: b @ T
    elif impl == "csr":
        import scipy.sparse as sp

        Tt = sp.csr_matrix(T.T)
        predict = lambda b: Tt @ b
    elif impl == "banded":
        p = band.values[0]  # p[d, s]: probability of s -> s + d

        def predict(b):
            out = b * p[0]
            for d in (1, 2):
                w = b * p[d]
                out[d:] += w[:-d]
                out[:d] += w[-d:]
            return out
    else:
        raise ValueError(impl)

    def run():
        st, resets = _numpy_filter(obs, E, predict)
        return {"n_resets": resets, "accuracy": float(np.mean(st == states))}

    return run


def accuracy_check(n: int = 5000) -> tuple[float, int, int]:
    """max |banded - dense| over all n beliefs, and the two reset counts."""
    from statemerge.algorithms.filtering import filter_beliefs, filter_dense

    band, E, obs, _ = ring_world(n, seed=1)
    obs = obs.copy()
    obs[::97] = (obs[::97] + 5) % N_SYMBOLS  # more impossible symbols than the timed trace
    a = filter_beliefs(band, E, obs, return_beliefs=True)
    b = filter_dense(band, E, obs)
    return float(np.max(np.abs(a.beliefs - b.beliefs))), a.n_resets, b.n_resets


def run(quick: bool = False) -> Section:
    n_ours = 10**5 if quick else 10**6
    n_base = 2000 if quick else 20000
    ours = measure("bench.bench_filter:setup", {"impl": "ours", "n": n_ours}, repeats=REPEATS, warmup=1)
    ours_rate = n_ours / ours.median
    rows = [["statemerge `filter_beliefs` (banded, numba)", f"{n_ours:.0e}".replace("e+0", "e"),
             fmt(ours.median), fmt(ours_rate), "1.00x", f"{ours.peak_rss_mib:.0f}",
             ours.info["n_resets"], f"{ours.info['accuracy']:.3f}"]]
    for impl, label in (("dense", "numpy dense matrix-vector"), ("csr", "scipy CSR"),
                        ("banded", "numpy banded slicing")):
        m = measure("bench.bench_filter:setup", {"impl": impl, "n": n_base, "n_world": n_ours},
                    repeats=REPEATS, warmup=0)
        rate = n_base / m.median
        rows.append([label, f"{n_base:.0e}".replace("e+0", "e"), fmt(m.median), fmt(rate),
                     f"{ours_rate / rate:.0f}x", f"{m.peak_rss_mib:.0f}", m.info["n_resets"],
                     f"{m.info['accuracy']:.3f}"])
    err, r_fast, r_dense = accuracy_check()
    met = ours_rate >= 1e6
    body = f"""
Target (issue 5): >= 10^6 steps/s for a K = {K} ring with stay/advance/skip transitions
({P_STAY}/{P_ADV}/{P_SKIP}); {N_SYMBOLS} symbols, 3 possible per state; {CORRUPT:.1%} of the symbols
corrupted (impossible observations reset the belief to uniform). Median of {REPEATS} runs over the
whole trace, each implementation in its own subprocess; the output is the most likely state of every
step. Baselines run on the first {n_base} steps of the same trace.

{md_table(["implementation", "steps", "s (median)", "steps/s", "ours is faster by", "peak RSS MiB",
           "resets", "argmax = true state"], rows)}

Target {'met' if met else '**missed**'}: {fmt(ours_rate)} steps/s.

Agreement with the dense reference `filter_dense` on 5000 steps with extra impossible symbols:
max |belief difference| = {err:.1e} (requirement <= 1e-12); resets {r_fast} (banded) vs {r_dense} (dense).
"""
    return Section(title="Belief filter on a K = 547 ring", body=body, order=40)
