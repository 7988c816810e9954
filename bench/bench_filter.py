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
    """A callable that filters the first n steps of the n_world-step benchmark trace with ``impl``.

    ``ours`` (support tracking on), ``ours_full`` (a full pass every step), ``ours_smoothed``
    (emissions + 1e-3, renormalised: no exact zeros, so no support to track), or a numpy baseline.
    """
    band, E, obs, states = ring_world(n_world or n, seed)
    obs, states = obs[:n], states[:n]
    if impl.startswith("ours"):
        from statemerge.algorithms.filtering import filter_beliefs

        if impl == "ours_smoothed":
            E = (E + 1e-3) / (E + 1e-3).sum(axis=1, keepdims=True)
        track = impl != "ours_full"

        def run():
            r = filter_beliefs(band, E, obs, track_support=track)
            return {"n_resets": r.n_resets, "accuracy": float(np.mean(r.states == states)),
                    "sparse": r.n_sparse_steps / len(obs)}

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
    rows = []
    rates = {}
    for impl, label in (("ours", "statemerge `filter_beliefs` (default: banded + support tracking)"),
                        ("ours_full", "statemerge, `track_support=False` (full banded pass every step)"),
                        ("ours_smoothed", "statemerge, emissions smoothed (+1e-3: no exact zeros)")):
        m = measure("bench.bench_filter:setup", {"impl": impl, "n": n_ours}, repeats=REPEATS, warmup=1)
        rates[impl] = n_ours / m.median
        rows.append([label, f"{n_ours:.0e}".replace("e+0", "e"), fmt(m.median), fmt(rates[impl]), "-",
                     f"{m.peak_rss_mib:.0f}", m.info["n_resets"], f"{m.info['accuracy']:.3f}",
                     f"{m.info['sparse']:.1%}"])
    for impl, label in (("dense", "numpy dense matrix-vector"), ("csr", "scipy CSR"),
                        ("banded", "numpy banded slicing")):
        m = measure("bench.bench_filter:setup", {"impl": impl, "n": n_base, "n_world": n_ours},
                    repeats=REPEATS, warmup=0)
        rate = n_base / m.median
        rows.append([label, f"{n_base:.0e}".replace("e+0", "e"), fmt(m.median), fmt(rate),
                     f"{rates['ours'] / rate:.0f}x / {rates['ours_full'] / rate:.0f}x", f"{m.peak_rss_mib:.0f}",
                     m.info["n_resets"], f"{m.info['accuracy']:.3f}", "-"])
    err, r_fast, r_dense = accuracy_check()
    met = rates["ours"] >= 1e6

    def verdict(x: float) -> str:
        return "meets" if x >= 1e6 else "**misses**"

    body = f"""
Target (issue 5): >= 10^6 steps/s for a K = {K} ring with stay/advance/skip transitions
({P_STAY}/{P_ADV}/{P_SKIP}); {N_SYMBOLS} symbols, 3 possible per state (learned emission tables have
zeros, thesis 6.2); {CORRUPT:.1%} of the symbols corrupted (impossible observations reset the belief to
uniform). Median of {REPEATS} runs over the whole trace, each implementation in its own subprocess;
the output is the most likely state of every step. Baselines are plain numpy loops with the same
semantics on the first {n_base} steps of the same trace.

{md_table(["implementation", "steps", "s (median)", "steps/s", "ours (default / full pass) is faster by",
           "peak RSS MiB", "resets", "argmax = true state", "steps on the tracked support"], rows)}

Target {'met' if met else '**missed**'}: {fmt(rates['ours'])} steps/s with the default filter. Once
localised, the belief is non-zero on a few states only, so the default filter visits just those
(plus the band width); the full banded pass every step {verdict(rates['ours_full'])} the target at
{fmt(rates['ours_full'])} steps/s, and with all-positive (smoothed) emissions, where there is no
support to track, it runs at {fmt(rates['ours_smoothed'])} steps/s ({verdict(rates['ours_smoothed'])} it).

Agreement with the dense reference `filter_dense` on 5000 steps with extra impossible symbols:
max |belief difference| = {err:.1e} (requirement <= 1e-12); resets {r_fast} (banded) vs {r_dense} (dense).
"""
    return Section(title="Belief filter on a K = 547 ring", body=body, order=40)
