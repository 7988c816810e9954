"""The four planners of thesis section 3.3 / 5.3: assumptive planning (AP), MLS, Voting and Q_MDP.

The goal is a *percept* (section 5.3): a learned model's states are unknown, so AP searches for a state
whose most likely percept is the goal percept, and the MDP-based planners use the state reward
``R(s) = P(goal percept | s) = E[s, goal_obs]``.

Q of the underlying MDP (thesis eq. of 3.3): ``Q(s, a) = R(s) + gamma * sum_s' T[a, s, s'] V(s')`` with
``V(s) = max_a Q(s, a)``, computed by

* ``"qlearning"`` as the thesis: eta = 0.1, gamma = 0.9, 1000 sweeps; each sweep updates every experienced
  (s, a) once with a successor s' sampled from T[a, s] (seeded); the updates of one sweep are applied
  together (a synchronous sweep), or
* ``"value_iteration"``: exact Bellman backups to convergence.

Unexperienced (s, a) get Q = 0 (thesis 5.4) and AP never uses them. A state with *no* experienced action at
all (in a learned model: the goal, which always ended an episode) is terminal: its value is its reward,
``V(s) = R(s)`` -- without this the goal would be worth 0 and every Q would vanish. (Since R(s) does not
depend on a, Q = R(s) + gamma * Q_entry(s, a); the planners' choices are the same as with a reward
collected on entering a state.)

Ties go to the lowest index everywhere: the most likely state, the best action of a state, the vote, the
Q_MDP sum, and AP's search (actions are expanded in index order, so the plan is the lexicographically
first shortest one). These rules reproduce Table 5.5.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from statemerge.algorithms.pomdp import POMDP

__all__ = [
    "PLANNERS",
    "goal_reward",
    "q_values",
    "ap_plan_table",
    "Planner",
    "make_planner",
]

PLANNERS: tuple[str, ...] = ("AP", "MLS", "Voting", "QMDP")


def goal_reward(model: POMDP, goal_obs: int) -> np.ndarray:
    """R(s) = P(goal percept | s), shape (S,); all zeros when the model never saw the goal (goal_obs < 0)."""
    if goal_obs < 0 or goal_obs >= model.n_obs:
        return np.zeros(model.n_states)
    return model.E[:, goal_obs].astype(float, copy=True)


def q_values(model: POMDP, R: np.ndarray, method: str = "qlearning", *, gamma: float = 0.9, eta: float = 0.1,
             sweeps: int = 1000, seed: int = 0, tol: float = 1e-12, max_iter: int = 100_000) -> np.ndarray:
    """Q of the underlying MDP, shape (S, A); Q = 0 on unexperienced (s, a). See the module docstring."""
    T, X = model.T, model.experienced
    A, S, _ = T.shape
    Xs = X.T  # (S, A)
    terminal = ~Xs.any(axis=1)
    R = np.asarray(R, dtype=float)

    def value(Q: np.ndarray) -> np.ndarray:
        V = np.where(Xs, Q, -np.inf).max(axis=1)
        return np.where(terminal, R, V)

    Q = np.zeros((S, A))
    if method == "value_iteration":
        for _ in range(max_iter):
            V = value(Q)
            Qn = np.where(Xs, R[:, None] + gamma * np.einsum("ast,t->sa", T, V), 0.0)
            if np.max(np.abs(Qn - Q)) < tol:
                return Qn
            Q = Qn
        return Q
    if method != "qlearning":
        raise ValueError(f"q method must be 'qlearning' or 'value_iteration', got {method!r}")
    rng = np.random.default_rng(seed)
    # successors for every sweep, drawn up front by inverse CDF (rows of unexperienced pairs are unused)
    cdf = np.cumsum(T, axis=2).transpose(1, 0, 2)  # (S, A, S)
    # normalise so that rounding (rows summing to 1 - 1e-16) can never pick a zero-probability successor
    last = cdf[..., -1:]
    cdf = np.where(last > 0, cdf / np.where(last > 0, last, 1.0), 1.0)
    u = rng.random((sweeps, S, A))
    succ = (u[..., None] >= cdf[None]).sum(axis=3)  # (sweeps, S, A)
    np.minimum(succ, S - 1, out=succ)
    for k in range(sweeps):
        V = value(Q)
        target = R[:, None] + gamma * V[succ[k]]
        Q = np.where(Xs, (1.0 - eta) * Q + eta * target, 0.0)
    return Q


def ap_plan_table(model: POMDP, goal_obs: int, depth_limit: int = 6) -> np.ndarray:
    """First action of AP's plan from each state, shape (S,); -1 = no plan within ``depth_limit``.

    The FSA: next(s, a) = argmax_s' T[a, s, s'] for experienced (s, a) only; each state is labelled with its
    most likely percept argmax_o E[s, o]. The search (iterative deepening = breadth first with actions in
    index order) looks for a path of 1..depth_limit actions to a state labelled with the goal percept: the
    agent plans only while the goal has not been reached, so a zero-length plan is never the answer.
    """
    S = model.n_states
    plan = np.full(S, -1, dtype=np.int64)
    if goal_obs < 0 or goal_obs >= model.n_obs:
        return plan
    label = np.argmax(model.E, axis=1)
    is_goal = label == goal_obs
    nxt = np.argmax(model.T, axis=2)  # (A, S)
    X = model.experienced
    for s0 in range(S):
        # breadth-first over (state, first action); states expanded once, in the order first reached
        seen = np.zeros(S, dtype=bool)
        frontier: deque[tuple[int, int, int]] = deque()
        for a in range(model.n_actions):
            if X[a, s0]:
                frontier.append((int(nxt[a, s0]), a, 1))
        while frontier:
            s, first, d = frontier.popleft()
            if is_goal[s]:
                plan[s0] = first
                break
            if seen[s] or d >= depth_limit:
                continue
            seen[s] = True
            for a in range(model.n_actions):
                if X[a, s]:
                    frontier.append((int(nxt[a, s]), first, d + 1))
    return plan


@dataclass
class Planner:
    """A fixed planner: ``act(belief, rng) -> (action index, used_random)``.

    ``kind`` is one of PLANNERS; ``Q`` (S, A) for the MDP-based ones; ``plan`` (S,) for AP.
    """

    kind: str
    n_actions: int
    Q: np.ndarray | None = None
    plan: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.Q is not None:
            self.best = np.argmax(self.Q, axis=1)  # lowest index on ties

    def act(self, belief: np.ndarray, rng: np.random.Generator) -> tuple[int, bool]:
        if self.kind == "AP":
            a = int(self.plan[int(np.argmax(belief))])
            if a < 0:
                return int(rng.integers(self.n_actions)), True
            return a, False
        if self.kind == "MLS":
            return int(self.best[int(np.argmax(belief))]), False
        if self.kind == "Voting":
            votes = np.bincount(self.best, weights=belief, minlength=self.n_actions)
            return int(np.argmax(votes)), False
        if self.kind == "QMDP":
            return int(np.argmax(belief @ self.Q)), False
        raise ValueError(self.kind)


def make_planner(kind: str, model: POMDP, goal_obs: int, *, q: np.ndarray | None = None,
                 q_method: str = "qlearning", depth_limit: int = 6, seed: int = 0,
                 gamma: float = 0.9) -> Planner:
    """Build planner ``kind`` for ``model`` with goal percept index ``goal_obs`` (-1 if the model lacks it).

    ``q`` may be passed to share one Q among the three MDP-based planners.
    """
    if kind not in PLANNERS:
        raise ValueError(f"planner must be one of {PLANNERS}, got {kind!r}")
    if kind == "AP":
        return Planner("AP", model.n_actions, plan=ap_plan_table(model, goal_obs, depth_limit))
    if q is None:
        q = q_values(model, goal_reward(model, goal_obs), q_method, seed=seed, gamma=gamma)
    return Planner(kind, model.n_actions, Q=q)
