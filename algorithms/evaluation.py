"""Closed-loop evaluation of planners in a true world (thesis 5.3), the random baseline and the z test of 5.4.

Protocol: from every start state of the true world, the agent's belief starts uniform over the *model's*
states and is updated with the first percept; each step the planner picks an action, the true world moves,
and the agent updates its belief with the new percept. Entering the goal ends the run with reward
``gamma ** steps`` (gamma = 0.9; a start in the goal earns 1 after 0 steps); a run that has not reached the
goal after ``max_steps`` = 250 steps earns 0. The score is the mean over start states.

World and model are both POMDPs (algorithms/pomdp.py). They need not share indices: a world percept or
action is mapped to the model by its label (``obs_labels`` / ``action_labels``); a world percept the
model never saw is an impossible observation (belief reset); the model's actions are mapped back by label.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from statemerge.algorithms.filtering import BeliefFilter
from statemerge.algorithms.planners import PLANNERS, Policy, goal_reward, q_values, solve
from statemerge.algorithms.pomdp import POMDP

__all__ = [
    "label_maps",
    "rollout",
    "evaluate_planner",
    "evaluate_model",
    "random_baseline_exact",
    "random_baseline_sim",
    "z_statistic",
    "CellStats",
    "cell_stats",
]

GAMMA = 0.9
MAX_STEPS = 250


def _draw(rng: np.random.Generator, p: np.ndarray) -> int:
    """One draw from p; a one-hot row is returned without consuming randomness (deterministic worlds)."""
    nz = np.flatnonzero(p)
    if len(nz) == 1:
        return int(nz[0])
    c = np.cumsum(p)
    return int(min(np.searchsorted(c, rng.random() * c[-1], side="right"), len(p) - 1))


def _is_deterministic(world: POMDP) -> bool:
    return bool(np.all((world.T == 0) | (world.T == 1)) and np.all((world.E == 0) | (world.E == 1)))


def label_maps(world: POMDP, model: POMDP) -> tuple[np.ndarray, np.ndarray]:
    """(obs_map (O_world,): world percept index -> model obs index or -1,
    act_map (A_model,): model action index -> world action index or -1).

    Labels are compared as strings; a model without labels is taken to share the world's indices.
    """
    if model.obs_labels:
        pos = {str(lab): i for i, lab in enumerate(model.obs_labels)}
        obs_map = np.array([pos.get(str(lab), -1) for lab in world.obs_labels], dtype=np.int64)
    else:
        obs_map = np.where(np.arange(world.n_obs) < model.n_obs, np.arange(world.n_obs), -1)
    if model.action_labels:
        wpos = {str(lab): i for i, lab in enumerate(world.action_labels)}
        act_map = np.array([wpos.get(str(lab), -1) for lab in model.action_labels], dtype=np.int64)
    else:
        act_map = np.where(np.arange(model.n_actions) < world.n_actions, np.arange(model.n_actions), -1)
    return obs_map, act_map


def rollout(world: POMDP, goal: int, model: POMDP, planner: Policy, start: int, rng: np.random.Generator,
            obs_map: np.ndarray, act_map: np.ndarray, *, gamma: float = GAMMA, max_steps: int = MAX_STEPS,
            deterministic_world: bool | None = None) -> tuple[float, bool]:
    """One closed-loop run from true state ``start``. Returns (reward, used_random).

    In a deterministic world the run is a function of (true state, belief) as long as the planner takes no
    random action; when that pair repeats exactly with no random action since its last visit, the run is
    in a loop that never reaches the goal, so it stops early with reward 0 (the same result as running the
    remaining steps, only faster).
    """
    s = int(start)
    if s == goal:
        return 1.0, False
    det = _is_deterministic(world) if deterministic_world is None else deterministic_world
    seen: dict[tuple[int, bytes], int] = {}
    last_random = -1
    used_random = False
    filt = BeliefFilter(model, reset="condition")
    b, _ = filt.initial(int(obs_map[_draw(rng, world.E[s])]))
    for step in range(1, max_steps + 1):
        if det:
            key = (s, b.tobytes())
            if seen.get(key, -2) > last_random:
                return 0.0, used_random
            seen[key] = step
        a, r = planner.act(b, rng)
        if r:
            used_random, last_random = True, step
        wa = int(act_map[a])
        if wa >= 0:  # a model action the world lacks leaves the world unchanged
            s = _draw(rng, world.T[wa, s])
        if s == goal:
            return gamma ** step, used_random
        b, _ = filt.update(b, a, int(obs_map[_draw(rng, world.E[s])]))
    return 0.0, used_random


def evaluate_planner(world: POMDP, goal: int, model: POMDP, planner: Policy, *, seed: int = 0,
                     rollouts: int = 1, gamma: float = GAMMA, max_steps: int = MAX_STEPS) -> np.ndarray:
    """Mean reward of ``rollouts`` runs from each start state, shape (S_world,).

    When the world is deterministic and a run used no random action, the run is repeated no further
    (every repeat would be identical), so ``rollouts`` only costs time where randomness matters.
    """
    obs_map, act_map = label_maps(world, model)
    rng = np.random.default_rng(seed)
    det = _is_deterministic(world)
    out = np.empty(world.n_states)
    for s in range(world.n_states):
        total, n = 0.0, 0
        for _ in range(max(1, rollouts)):
            r, used = rollout(world, goal, model, planner, s, rng, obs_map, act_map, gamma=gamma,
                              max_steps=max_steps, deterministic_world=det)
            total += r
            n += 1
            if det and not used:
                break
        out[s] = total / n
    return out


def evaluate_model(world: POMDP, goal: int, goal_percept_label: str, model: POMDP, *,
                   planners: tuple[str, ...] | list[str] = PLANNERS, q_method: str = "qlearning",
                   depth_limit: int = 6, seed: int = 0, rollouts: int = 1, gamma: float = GAMMA,
                   max_steps: int = MAX_STEPS, ties: str = "random") -> dict[str, float]:
    """Score (mean over start states) of each planner using ``model`` in ``world``.

    The goal percept is given by its label (e.g. "4"); a model that never saw it gets R = 0 and no AP goal.
    ``depth_limit = 6`` is FITTED: chosen because it reproduces Table 5.5 (see ``statemerge/departures.py``).
    One Q (seeded by ``seed``) is shared by the MDP-based planners; each planner's runs use their own
    stream derived from ``seed``, which also breaks the planners' ties (``ties``, see algorithms/planners.py).
    """
    labels = [str(x) for x in model.obs_labels] if model.obs_labels else [str(x) for x in world.obs_labels]
    goal_obs = labels.index(str(goal_percept_label)) if str(goal_percept_label) in labels else -1
    q = None
    if any(p != "AP" for p in planners):
        q = q_values(model, goal_reward(model, goal_obs), q_method, seed=seed, gamma=gamma)
    out: dict[str, float] = {}
    for i, kind in enumerate(planners):
        pl = solve(kind, model, goal_obs, q=q, depth_limit=depth_limit, ties=ties)
        run_seed = int(np.random.SeedSequence([seed, i]).generate_state(1)[0])
        per_start = evaluate_planner(world, goal, model, pl, seed=run_seed, rollouts=rollouts, gamma=gamma,
                                     max_steps=max_steps)
        out[kind] = float(per_start.mean())
    return out


def random_baseline_exact(world: POMDP, goal: int, *, gamma: float = GAMMA, max_steps: int | None = None,
                          actions: list[int] | None = None) -> float:
    """Expected score of uniformly random actions (over ``actions``, default all), averaged over starts.

    ``max_steps=None`` solves the linear system V = gamma * P V (V(goal) = 1) of the untruncated walk; the
    250-step cap changes it by less than gamma**250 ~ 4e-12. An int runs the finite-horizon recursion.
    """
    acts = list(range(world.n_actions)) if actions is None else list(actions)
    P = world.T[acts].mean(axis=0)  # (S, S) random-walk transition matrix
    S = world.n_states
    ng = np.array([s for s in range(S) if s != goal])
    if max_steps is None:
        M = np.eye(len(ng)) - gamma * P[np.ix_(ng, ng)]
        v = np.linalg.solve(M, gamma * P[ng, goal])
    else:
        v = np.zeros(len(ng))
        for _ in range(max_steps):
            v = gamma * (P[ng, goal] + P[np.ix_(ng, ng)] @ v)
    V = np.ones(S)
    V[ng] = v
    return float(V.mean())


def random_baseline_sim(world: POMDP, goal: int, *, seed: int = 0, rollouts: int = 1, gamma: float = GAMMA,
                        max_steps: int = MAX_STEPS, actions: list[int] | None = None) -> np.ndarray:
    """Simulated random-action score: for each of ``rollouts`` repetitions, the mean over start states of one
    run from each; shape (rollouts,)."""
    acts = np.arange(world.n_actions) if actions is None else np.asarray(actions)
    rng = np.random.default_rng(seed)
    out = np.empty(rollouts)
    for k in range(rollouts):
        tot = 0.0
        for s0 in range(world.n_states):
            s, r = s0, 0.0
            if s == goal:
                r = 1.0
            else:
                for step in range(1, max_steps + 1):
                    s = _draw(rng, world.T[int(acts[rng.integers(len(acts))]), s])
                    if s == goal:
                        r = gamma ** step
                        break
            tot += r
        out[k] = tot / world.n_states
    return out


def z_statistic(mu: float, s: float, n1: int, mu_r: float, s_r: float, n2: int) -> float:
    """The z statistic of thesis 5.4: (mu - mu_r) / (s_p sqrt(1/n1 + 1/n2)) with the pooled deviation
    s_p = sqrt(((n1-1) s^2 + (n2-1) s_r^2) / (n1 + n2 - 1)) -- the denominator as printed in the thesis.
    +-inf when both samples have zero spread and the means differ, 0 when they are equal."""
    sp = math.sqrt(((n1 - 1) * s * s + (n2 - 1) * s_r * s_r) / (n1 + n2 - 1))
    diff = mu - mu_r
    if sp == 0.0:
        return 0.0 if diff == 0 else math.copysign(math.inf, diff)
    return diff / (sp * math.sqrt(1.0 / n1 + 1.0 / n2))


@dataclass(frozen=True)
class CellStats:
    """Summary of one (world, learner, planner) cell over trials: mean, sample sd, n, 95% CI of the mean
    (Student t), z vs random and whether it is significantly better than random (z > 1.96, 5% two-sided)."""

    mean: float
    sd: float
    n: int
    ci_low: float
    ci_high: float
    z: float
    better: bool


def cell_stats(rewards: np.ndarray, random_rewards: np.ndarray,
               z_crit: float = 1.959963984540054) -> CellStats:
    """CellStats of trial ``rewards`` (n1,) against the random baseline's samples ``random_rewards`` (n2,)."""
    from scipy import stats

    x = np.asarray(rewards, dtype=float)
    r = np.asarray(random_rewards, dtype=float)
    n1, n2 = len(x), len(r)
    mu = float(x.mean())
    s = float(x.std(ddof=1)) if n1 > 1 else 0.0
    mu_r = float(r.mean())
    s_r = float(r.std(ddof=1)) if n2 > 1 else 0.0
    half = float(stats.t.ppf(0.975, n1 - 1) * s / math.sqrt(n1)) if n1 > 1 else 0.0
    z = z_statistic(mu, s, n1, mu_r, s_r, n2) if n1 + n2 > 1 else 0.0
    return CellStats(mu, s, n1, mu - half, mu + half, z, bool(z > z_crit))
