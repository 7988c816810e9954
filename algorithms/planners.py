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

AP's search depth defaults to ``depth_limit = 6`` actions: a FITTED constant, chosen because it reproduces
Table 5.5 (the thesis gives no limit); see ``statemerge/departures.py``.

Unexperienced (s, a) get Q = 0 (thesis 5.4) and AP never uses them. A state with *no* experienced action at
all (in a learned model: the goal, which always ended an episode) is terminal: its value is its reward,
``V(s) = R(s)`` -- without this the goal would be worth 0 and every Q would vanish. (Since R(s) does not
depend on a, Q = R(s) + gamma * Q_entry(s, a); the planners' choices are the same as with a reward
collected on entering a state.)

Planners are policy objects (POMDPs.jl's ``solve`` -> ``action``): :func:`solve` (or the classes
:class:`APPolicy`, :class:`MLSPolicy`, :class:`VotingPolicy`, :class:`QMDPPolicy`) builds one from a model
and the goal percept, and ``policy.action(belief)`` returns an action index. Beliefs come from the one
filter, :class:`~statemerge.algorithms.filtering.BeliefFilter`.

Ties, ``ties="random"`` (the default): every argmax a planner takes -- the most likely state, the best
action of a state, each state's vote in Voting, the Q_MDP sum, and AP's choice among the first actions of
equally short plans -- picks uniformly at random among the values within ``TIE_RTOL`` of the maximum,
drawn from the policy's seeded generator, so a model that has learned nothing (all-zero Q) acts at random
instead of always taking a1. ``ties="lowest"`` takes the lowest index everywhere (AP: the lexicographically
first shortest plan) -- the earlier rule, which reproduces Table 5.5's lowest-index reading and is kept so
that the difference can be shown.
"""

from __future__ import annotations

from collections import deque
from typing import Any, ClassVar

import numpy as np

from statemerge.algorithms.pomdp import POMDP

__all__ = [
    "PLANNERS",
    "TIES",
    "TIE_RTOL",
    "goal_reward",
    "q_values",
    "ap_plan_table",
    "ap_first_actions",
    "argmax",
    "Policy",
    "APPolicy",
    "MLSPolicy",
    "VotingPolicy",
    "QMDPPolicy",
    "solve",
]

PLANNERS: tuple[str, ...] = ("AP", "MLS", "Voting", "QMDP")
TIES: tuple[str, ...] = ("random", "lowest")
#: values within this relative distance of the maximum count as tied (exact ties are the common case:
#: all-zero Q, equally likely aliased states, equal path lengths)
TIE_RTOL = 1e-9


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


def ap_first_actions(model: POMDP, goal_obs: int, depth_limit: int = 6) -> np.ndarray:
    """Every first action of a shortest AP plan, shape (S, A) bool; an all-False row = no plan.

    Same FSA and search as :func:`ap_plan_table` (plans of 1..depth_limit actions to a state labelled with
    the goal percept), computed as distances: ``g(s)`` = fewest actions from s to a goal-labelled state
    (0 at one), and a from s is a first action iff ``1 + g(next(s, a))`` is the shortest plan length.
    The lowest such action is :func:`ap_plan_table`'s plan.
    """
    S, A = model.n_states, model.n_actions
    first = np.zeros((S, A), dtype=bool)
    if goal_obs < 0 or goal_obs >= model.n_obs:
        return first
    is_goal = np.argmax(model.E, axis=1) == goal_obs
    nxt = np.argmax(model.T, axis=2)  # (A, S)
    X = model.experienced
    inf = np.iinfo(np.int64).max // 2
    g = np.where(is_goal, 0, inf).astype(np.int64)
    for _ in range(S):  # Bellman-Ford on unit edges: S rounds suffice
        via = np.where(X, g[nxt] + 1, inf).min(axis=0)  # (S,)
        g_new = np.where(is_goal, 0, np.minimum(g, via))
        if np.array_equal(g_new, g):
            break
        g = g_new
    plan_len = np.where(X, g[nxt] + 1, inf)  # (A, S): length of the best plan starting with a
    best = plan_len.min(axis=0)
    ok = best <= depth_limit
    first = ((plan_len == best[None, :]) & ok[None, :]).T
    return np.ascontiguousarray(first)


def argmax(values: np.ndarray, rng: np.random.Generator, ties: str) -> tuple[int, bool]:
    """(index of the maximum, whether randomness was used): lowest index, or uniform among the tied."""
    if ties == "lowest":
        return int(np.argmax(values)), False
    top = values.max()
    tied = np.flatnonzero(values >= top - TIE_RTOL * max(abs(float(top)), 1e-300))
    if tied.size == 1:
        return int(tied[0]), False
    return int(tied[rng.integers(tied.size)]), True


class Policy:
    """A planner's policy: ``action(belief (S,)) -> action index`` (POMDPs.jl's ``action``).

    ``act(belief, rng)`` is the same choice drawing from a given generator and also says whether any
    randomness was used (a tie broken at random, or AP's random action when it has no plan); closed-loop
    evaluation uses it to share one seeded stream with the simulated world.
    """

    kind: ClassVar[str] = ""

    def __init__(self, n_actions: int, *, ties: str = "random", seed: int | np.random.Generator | None = 0) -> None:
        if ties not in TIES:
            raise ValueError(f"ties must be one of {TIES}, got {ties!r}")
        self.n_actions = int(n_actions)
        self.ties = ties
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)

    def action(self, belief: np.ndarray) -> int:
        return self.act(np.asarray(belief, dtype=float), self.rng)[0]

    def act(self, belief: np.ndarray, rng: np.random.Generator) -> tuple[int, bool]:  # pragma: no cover
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}(n_actions={self.n_actions}, ties={self.ties!r})"


class APPolicy(Policy):
    """Assumptive planning (3.3): plan from the most likely state in the FSA of the model's argmax
    transitions; a random action when there is no plan within the depth limit."""

    kind = "AP"

    def __init__(self, first: np.ndarray, **kw: Any) -> None:
        first = np.asarray(first, dtype=bool)
        super().__init__(first.shape[1], **kw)
        self.first = first
        # ties="lowest": the lexicographically first shortest plan, as ap_plan_table's search finds it
        self.plan = np.where(first.any(axis=1), np.argmax(first, axis=1), -1)

    @classmethod
    def from_model(cls, model: POMDP, goal_obs: int, *, depth_limit: int = 6, **kw: Any) -> APPolicy:
        return cls(ap_first_actions(model, goal_obs, depth_limit), **kw)

    def act(self, belief: np.ndarray, rng: np.random.Generator) -> tuple[int, bool]:
        s, r1 = argmax(belief, rng, self.ties)
        if self.plan[s] < 0:
            return int(rng.integers(self.n_actions)), True
        if self.ties == "lowest":
            return int(self.plan[s]), r1
        cand = np.flatnonzero(self.first[s])
        if cand.size == 1:
            return int(cand[0]), r1
        return int(cand[rng.integers(cand.size)]), True


class _QPolicy(Policy):
    """A policy on Q of the underlying MDP, shape (S, A)."""

    def __init__(self, Q: np.ndarray, **kw: Any) -> None:
        Q = np.asarray(Q, dtype=float)
        super().__init__(Q.shape[1], **kw)
        self.Q = Q
        self.best = np.argmax(Q, axis=1)  # the lowest best action of each state

    @classmethod
    def from_model(cls, model: POMDP, goal_obs: int, *, q_method: str = "qlearning", gamma: float = 0.9,
                   q_seed: int = 0, **kw: Any) -> _QPolicy:
        return cls(q_values(model, goal_reward(model, goal_obs), q_method, seed=q_seed, gamma=gamma), **kw)

    def _best_action(self, s: int, rng: np.random.Generator) -> tuple[int, bool]:
        if self.ties == "lowest":
            return int(self.best[s]), False
        return argmax(self.Q[s], rng, self.ties)


class MLSPolicy(_QPolicy):
    """Most likely state (3.3): the best action of the most likely state."""

    kind = "MLS"

    def act(self, belief: np.ndarray, rng: np.random.Generator) -> tuple[int, bool]:
        s, r1 = argmax(belief, rng, self.ties)
        a, r2 = self._best_action(s, rng)
        return a, r1 or r2


class VotingPolicy(_QPolicy):
    """Voting (3.3): every state votes for its best action with its belief; the heaviest vote wins."""

    kind = "Voting"

    def act(self, belief: np.ndarray, rng: np.random.Generator) -> tuple[int, bool]:
        used = False
        if self.ties == "lowest":
            choice = self.best
        else:
            choice = self.best.copy()
            for s in np.flatnonzero(belief > 0):
                choice[s], r = self._best_action(int(s), rng)
                used |= r
        votes = np.bincount(choice, weights=belief, minlength=self.n_actions)
        a, r = argmax(votes, rng, self.ties)
        return a, used or r


class QMDPPolicy(_QPolicy):
    """Q_MDP (3.3): the action maximising sum_s b(s) Q(s, a)."""

    kind = "QMDP"

    def act(self, belief: np.ndarray, rng: np.random.Generator) -> tuple[int, bool]:
        return argmax(belief @ self.Q, rng, self.ties)


_POLICIES: dict[str, type[Policy]] = {"AP": APPolicy, "MLS": MLSPolicy, "Voting": VotingPolicy, "QMDP": QMDPPolicy}


def solve(kind: str, model: POMDP, goal_obs: int, *, q: np.ndarray | None = None, q_method: str = "qlearning",
          depth_limit: int = 6, q_seed: int = 0, gamma: float = 0.9, ties: str = "random",
          seed: int | np.random.Generator | None = 0) -> Policy:
    """The policy of planner ``kind`` (one of PLANNERS) for ``model`` and goal percept index ``goal_obs``
    (-1 if the model never saw it). ``q`` (S, A) may be given to share one Q among the MDP-based planners;
    otherwise it is computed by ``q_method`` seeded by ``q_seed``. ``seed`` seeds the policy's own choices
    (random ties, AP's random action) when it is used through ``action``."""
    if kind not in PLANNERS:
        raise ValueError(f"planner must be one of {PLANNERS}, got {kind!r}")
    if kind == "AP":
        return APPolicy.from_model(model, goal_obs, depth_limit=depth_limit, ties=ties, seed=seed)
    cls = _POLICIES[kind]
    assert issubclass(cls, _QPolicy)
    if q is None:
        return cls.from_model(model, goal_obs, q_method=q_method, gamma=gamma, q_seed=q_seed, ties=ties, seed=seed)
    return cls(q, ties=ties, seed=seed)
