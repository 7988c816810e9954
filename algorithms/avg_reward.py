"""Average-reward MDPs: policy evaluation, policy iteration (thesis 7.4, Puterman 1994) and a
brute-force check.

Conventions: ``P[a, s, s2] = P(s2 | s, a)`` (A, S, S); ``R[s, a]`` the expected reward of taking a
in s (S, A); ``available[s, a]`` which actions may be taken in s (an (s, a) never experienced in
the trace has no transition estimate); a policy is an int array (S,) of action indices.

* :func:`evaluate_unichain` solves the thesis's system V(s) = R(s, pi(s)) - R_hat + sum_s2 P V(s2)
  with V(s0) = 0 (unique when the policy's chain has one recurrent class).
* :func:`evaluate_policy` is the general (multichain) evaluation: gain g = P* r, bias
  h = (I - P + P*)^-1 (I - P*) r, with the limiting matrix P* (Cesaro limit) computed by repeated
  squaring of (I + P) / 2, which has the same P* and is aperiodic.  For a unichain policy g is
  constant and V = h - h(s0) is the thesis's V.
* :func:`policy_iteration` is Puterman's multichain policy iteration (Algorithm 9.2.1): improve the
  gain first, then the bias, keeping the current action on ties; in the unichain case it is the
  thesis's (Howard's) iteration.  R_hat = g(s0).
* :func:`brute_force` enumerates every deterministic policy and takes the long-run average reward
  from s0 by Cesaro-averaging the state distribution (independent of the above; tiny MDPs only).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

__all__ = ["PolicyResult", "limiting_matrix", "evaluate_policy", "evaluate_unichain", "policy_iteration",
           "brute_force", "mean_by_state_action", "policy_intervals", "MultichainError", "IntervalModel",
           "interval_mdp", "joint_boundaries"]


class MultichainError(ValueError):
    """The policy's chain has several recurrent classes: the unichain system is singular."""


@dataclass
class PolicyResult:
    """policy (S,), gain g (S,), V (S,) = bias - bias(s0), gain_s0 = R_hat, iterations, and the
    sequence of policies visited."""

    policy: np.ndarray
    gain: np.ndarray
    V: np.ndarray
    gain_s0: float
    iterations: int
    history: list[np.ndarray]


def _check(P: np.ndarray, R: np.ndarray, available: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    P = np.asarray(P, dtype=float)
    R = np.asarray(R, dtype=float)
    if P.ndim != 3 or P.shape[1] != P.shape[2]:
        raise ValueError(f"P must have shape (A, S, S), got {P.shape}")
    A, S = P.shape[0], P.shape[1]
    if R.shape != (S, A):
        raise ValueError(f"R must have shape ({S}, {A}), got {R.shape}")
    av = np.ones((S, A), dtype=bool) if available is None else np.asarray(available, dtype=bool)
    if av.shape != (S, A):
        raise ValueError(f"available must have shape ({S}, {A}), got {av.shape}")
    if not av.any(axis=1).all():
        raise ValueError(f"states {np.flatnonzero(~av.any(axis=1)).tolist()} have no available action")
    rows = P.sum(axis=2).T  # (S, A)
    if np.any(np.abs(rows[av] - 1.0) > 1e-9) or np.any(P < 0):
        raise ValueError("every available (s, a) needs a probability row P[a, s] summing to 1")
    return P, R, av


def _policy_matrix(P: np.ndarray, R: np.ndarray, policy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    S = P.shape[1]
    idx = np.arange(S)
    return P[policy, idx], R[idx, policy]


def limiting_matrix(Pp: np.ndarray, squarings: int = 64) -> np.ndarray:
    """P* = lim (1/n) sum_{t<n} P^t of a stochastic matrix (S, S), via (I + P)/2 squared repeatedly."""
    S = Pp.shape[0]
    M = 0.5 * (np.eye(S) + Pp)
    for _ in range(squarings):
        M2 = M @ M
        M2 /= M2.sum(axis=1, keepdims=True)  # keep rows stochastic: rounding would grow with every squaring
        done = np.abs(M2 - M).max() < 1e-14
        M = M2
        if done:
            break
    return M


def evaluate_policy(P: np.ndarray, R: np.ndarray, policy: np.ndarray, s0: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Gain g (S,) and V = bias - bias(s0) (S,) of ``policy`` (any chain structure)."""
    Pp, r = _policy_matrix(P, R, np.asarray(policy, dtype=np.int64))
    S = Pp.shape[0]
    Ps = limiting_matrix(Pp)
    g = Ps @ r
    h = np.linalg.solve(np.eye(S) - Pp + Ps, r - g)  # (I - P + P*)^-1 (I - P*) r, as P* r = g
    return g, h - h[s0]


def evaluate_unichain(P: np.ndarray, R: np.ndarray, policy: np.ndarray, s0: int = 0) -> tuple[float, np.ndarray]:
    """The thesis's evaluation: solve V = r - R_hat + P V with V(s0) = 0; returns (R_hat, V).

    Raises MultichainError when the system is singular (several recurrent classes)."""
    Pp, r = _policy_matrix(P, R, np.asarray(policy, dtype=np.int64))
    S = Pp.shape[0]
    M = np.eye(S) - Pp
    M[:, s0] = 1.0  # the unknown in V(s0)'s place is R_hat
    if np.linalg.cond(M) > 1e12:
        raise MultichainError("the policy's chain has more than one recurrent class")
    x = np.linalg.solve(M, r)
    V = x.copy()
    V[s0] = 0.0
    return float(x[s0]), V


def _argmax_keep(values: np.ndarray, allowed: np.ndarray, current: np.ndarray, tol: float) -> np.ndarray:
    """Per row, an argmax over the allowed columns, keeping ``current`` when it is within tol of the max."""
    v = np.where(allowed, values, -np.inf)
    best = v.max(axis=1)
    keep = v[np.arange(v.shape[0]), current] >= best - tol
    return np.where(keep, current, np.argmax(v >= (best - tol)[:, None], axis=1))


def policy_iteration(P: np.ndarray, R: np.ndarray, s0: int = 0, *, available: np.ndarray | None = None,
                     init: np.ndarray | None = None, seed: int = 0, max_iter: int = 1000,
                     tol: float = 1e-10) -> PolicyResult:
    """Multichain average-reward policy iteration (Puterman 9.2.1) from ``init`` (default: a random
    available action per state, seeded, as in the thesis)."""
    P, R, av = _check(P, R, available)
    S, A = R.shape
    if init is None:
        rng = np.random.default_rng(seed)
        pol = np.array([rng.choice(np.flatnonzero(av[s])) for s in range(S)], dtype=np.int64)
    else:
        pol = np.asarray(init, dtype=np.int64).copy()
        if pol.shape != (S,) or not av[np.arange(S), pol].all():
            raise ValueError("init must be an available action index per state")
    scale = max(1.0, float(np.abs(R[av]).max()))
    history = [pol.copy()]
    for it in range(1, max_iter + 1):
        g, V = evaluate_policy(P, R, pol, s0)
        Pg = np.einsum("asj,j->sa", P, g)
        new = _argmax_keep(Pg, av, pol, tol * scale)
        if np.array_equal(new, pol):
            best_g = Pg[np.arange(S), pol]
            allowed = av & (Pg >= best_g[:, None] - tol * scale)
            Q = R + np.einsum("asj,j->sa", P, V)
            new = _argmax_keep(Q, allowed, pol, tol * scale)
            if np.array_equal(new, pol):
                return PolicyResult(pol, g, V, float(g[s0]), it, history)
        pol = new
        history.append(pol.copy())
    raise RuntimeError(f"policy iteration did not converge in {max_iter} iterations")


def brute_force(P: np.ndarray, R: np.ndarray, s0: int = 0, *, available: np.ndarray | None = None,
                horizon: int = 20000) -> tuple[np.ndarray, float, dict[tuple[int, ...], float]]:
    """Every deterministic policy's long-run average reward from s0, (1/T) sum_t d_t r with
    d_0 = e_s0, d_{t+1} = d_t P; returns (a best policy, its value, all values)."""
    P, R, av = _check(P, R, available)
    S = R.shape[0]
    pols = np.array(list(itertools.product(*[np.flatnonzero(av[s]).tolist() for s in range(S)])), dtype=np.int64)
    Pp = P[pols, np.arange(S)[None, :]]          # (n_policies, S, S)
    r = R[np.arange(S)[None, :], pols]           # (n_policies, S)
    d = np.zeros((len(pols), S))
    d[:, s0] = 1.0
    total = np.zeros(len(pols))
    for _ in range(horizon):
        total += np.einsum("ps,ps->p", d, r)
        d = np.einsum("ps,psj->pj", d, Pp)
    avg = total / horizon
    values = {tuple(int(a) for a in p): float(v) for p, v in zip(pols, avg)}
    k = int(np.argmax(avg))
    return pols[k], float(avg[k]), values


def mean_by_state_action(states: np.ndarray, actions: np.ndarray, values: np.ndarray, n_states: int,
                         n_actions: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean (S, A) and count (S, A) of ``values`` over the transitions (state, action); NaN where none."""
    s = np.asarray(states, dtype=np.int64)
    a = np.asarray(actions, dtype=np.int64)
    v = np.asarray(values, dtype=float)
    cnt = np.zeros((n_states, n_actions))
    tot = np.zeros((n_states, n_actions))
    np.add.at(cnt, (s, a), 1.0)
    np.add.at(tot, (s, a), v)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(cnt > 0, tot / np.maximum(cnt, 1), np.nan), cnt


def policy_intervals(centers: np.ndarray, actions: np.ndarray) -> list[tuple[float, float, int]]:
    """A policy over 1-D cluster centres as intervals of the feature (ARMPOLICY): the action changes
    halfway between adjacent centres with different actions.  Returns [(lo, hi, action), ...] in
    increasing order, lo = -inf for the first and hi = inf for the last."""
    c = np.asarray(centers, dtype=float)
    a = np.asarray(actions, dtype=np.int64)
    order = np.argsort(c, kind="stable")
    c, a = c[order], a[order]
    out: list[tuple[float, float, int]] = []
    lo = -np.inf
    for i in range(len(c)):
        if i == len(c) - 1 or a[i + 1] != a[i]:
            hi = np.inf if i == len(c) - 1 else 0.5 * (c[i] + c[i + 1])
            out.append((float(lo), float(hi), int(a[i])))
            lo = hi
    return out


# --- stretch: state boundaries chosen together with the policy (end of thesis 7.6) ----------------

@dataclass
class IntervalModel:
    """An MDP over intervals of a 1-D feature: bounds (m,) sorted, P (A, S, S), R (S, A), available (S, A),
    the state of every step (N,), s0."""

    bounds: np.ndarray
    P: np.ndarray
    R: np.ndarray
    available: np.ndarray
    states: np.ndarray
    s0: int


def interval_mdp(h: np.ndarray, act: np.ndarray, transitions_at: np.ndarray, bounds: np.ndarray, cost: np.ndarray,
                 alpha: float, s0: int | None = None) -> IntervalModel:
    """Count the MDP whose states are the intervals of ``h`` cut at ``bounds``: transitions t -> t + 1 for t in
    ``transitions_at`` (act[t] >= 0), R(s, a) = mean h[t + 1] - alpha cost[a].  A state left by no transition is
    absorbing, earning its own mean h.  s0 = the state of step 0 unless given."""
    b = np.sort(np.asarray(bounds, dtype=float))
    st = np.searchsorted(b, h, side="right")
    S, A = b.size + 1, cost.size
    t = np.asarray(transitions_at, dtype=np.int64)
    P = np.zeros((A, S, S))
    np.add.at(P, (act[t], st[t], st[t + 1]), 1.0)
    mean, cnt = mean_by_state_action(st[t], act[t], h[t + 1], S, A)
    av = cnt > 0
    rows = P.sum(axis=2, keepdims=True)
    P = np.divide(P, rows, out=np.zeros_like(P), where=rows > 0)
    R = np.where(av, np.nan_to_num(mean), 0.0) - alpha * cost[None, :]
    for s in np.flatnonzero(~av.any(axis=1)):
        av[s] = True
        P[:, s, :] = 0.0
        P[:, s, s] = 1.0
        own = h[st == s]
        R[s] = (own.mean() if own.size else 0.0) - alpha * cost
    return IntervalModel(b, P, R, av, st, int(st[0]) if s0 is None else int(s0))


def joint_boundaries(h: np.ndarray, act: np.ndarray, cost: np.ndarray, alpha: float, init_bounds: np.ndarray, *,
                     candidates: np.ndarray, folds: np.ndarray | None = None, sweeps: int = 4, seed: int = 0
                     ) -> tuple[IntervalModel, PolicyResult, float, int]:
    """Choose interval boundaries of a 1-D feature together with the policy, by coordinate ascent from
    ``init_bounds`` (e.g. the midpoints between sorted k-means centres) over ``candidates``.

    The score of a set of boundaries is the average reward from s0 of the policy-iteration policy,
    cross-validated when ``folds`` (N - 1,) labels each transition t -> t + 1 with a fold: the policy is
    planned on the other folds' counts and evaluated on this fold's, averaged over folds (the in-sample
    gain rewards boundaries that only fit noise); without folds, the in-sample gain.  Returns the model
    and policy on all transitions with the chosen boundaries, the final score and the sweeps made.
    """
    h = np.asarray(h, dtype=float)
    act = np.asarray(act, dtype=np.int64)
    ok = np.flatnonzero(act[:-1] >= 0)
    fold_ids = [] if folds is None else sorted(set(np.asarray(folds)[ok].tolist()))

    def score(bounds: np.ndarray) -> float:
        if not fold_ids:
            m = interval_mdp(h, act, ok, bounds, cost, alpha)
            return policy_iteration(m.P, m.R, m.s0, available=m.available, seed=seed).gain_s0
        total = 0.0
        for f in fold_ids:
            ev = ok[np.asarray(folds)[ok] == f]
            fit = ok[np.asarray(folds)[ok] != f]
            mf = interval_mdp(h, act, fit, bounds, cost, alpha)
            pol = policy_iteration(mf.P, mf.R, mf.s0, available=mf.available, seed=seed).policy.copy()
            me = interval_mdp(h, act, ev, bounds, cost, alpha, s0=mf.s0)
            for s in range(pol.size):  # an action this fold never tried there: its tried one
                if not me.available[s, pol[s]]:
                    pol[s] = int(np.flatnonzero(me.available[s])[0])
            g, _ = evaluate_policy(me.P, me.R, pol, me.s0)
            total += float(g[me.s0])
        return total / len(fold_ids)

    b = np.sort(np.asarray(init_bounds, dtype=float))
    cand = np.unique(np.asarray(candidates, dtype=float))
    best = score(b)
    done = 0
    for _ in range(sweeps):
        done += 1
        improved = False
        for i in range(b.size):
            for v in cand:
                trial = b.copy()
                trial[i] = v
                if np.unique(trial).size < trial.size:
                    continue
                sc = score(np.sort(trial))
                if sc > best + 1e-9:
                    best, b, improved = sc, np.sort(trial), True
        if not improved:
            break
    m = interval_mdp(h, act, ok, b, cost, alpha)
    res = policy_iteration(m.P, m.R, m.s0, available=m.available, seed=seed)
    return m, res, best, done
