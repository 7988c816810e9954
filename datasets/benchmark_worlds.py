"""The 14 benchmark POMDP worlds of thesis section 5.3 and the exploration-trace sampler.

Figure 5.1 is missing from the text; these definitions (issue 4) are FITTED: among the readings of the prose,
they are the ones that reproduce Table 5.5 with the true model (see ``statemerge/departures.py``).
States are numbered 1..n in the thesis and indexed 0..n-1 here. Transitions are deterministic.

* ``easy{4,8}_{na,al}`` -- a ring; goal = state n. a1: s -> s+1; a2: s -> s-1, and a2 from 1 goes to
  the goal. A wrong action moves one step away.
* ``hard{4,8}_{na,al}`` -- a chain; goal = n. a1: s -> s+1 (always correct); a2: s -> 1.
* ``harder{4,8}_{na,al}`` -- a chain; goal = n. The correct action is a1 in odd states, a2 in even
  states; the correct action moves s -> s+1, the wrong one goes to state 1.
* Percepts: NA: the percept is the state number. AL: states 1 and 2 share percept 1, so the percepts are
  1 1 2 3 (n = 4) and 1 1 2 ... 7 (n = 8).
* ``gold6_na`` (R = 2 rooms) and ``gold12_al`` (R = 3): the state is (robot room r, gold location
  l in {room 1..R, hand = R+1}), thesis number (r-1)(R+1)+l. a1 moves clockwise r -> r+1, a2
  counterclockwise, a3 grasps (only if the gold lies in this room), a4 drops (only if holding it). An
  action that doesn't apply leaves the state unchanged. Goal = state 1 (robot and gold in room 1).
  Percept (r, status), status 1 = gold in this room, 2 = not in this room, 3 = in hand, numbered
  (r-1)*3 + status: 6 percepts in Gold 6 (fully observable), 9 in Gold 12 (aliased).

The goal is absorbing in the POMDP (every action loops on it): the evaluator and the exploration sampler end an
episode on entering it, so its transitions are never used for simulation; a planner given the true model
sees a goal worth R/(1-gamma), which ranks actions exactly as a terminal goal would.

Labels: percepts are the integers 1..P (``obs_labels`` = "1".."P", model observation index = percept-1);
actions are "a1".."aA" (``action_labels``), which sort in index order as the learners' trace conversion
requires.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from statemerge.algorithms.pomdp import POMDP

__all__ = [
    "WORLD_NAMES",
    "World",
    "make_world",
    "ExplorationTrace",
    "sample_exploration",
    "PROTOCOLS",
]

WORLD_NAMES: tuple[str, ...] = tuple(
    [f"{kind}{n}_{al}" for kind in ("easy", "hard", "harder") for n in (4, 8) for al in ("na", "al")]
    + ["gold6_na", "gold12_al"]
)

#: display names as in the thesis's tables ("Easy 4 NA 200" without the trace length)
DISPLAY_NAMES: dict[str, str] = {
    w: (f"{w.split('_')[0].rstrip('0123456789').capitalize()} "
        f"{''.join(c for c in w.split('_')[0] if c.isdigit())} {w.split('_')[1].upper()}")
    for w in WORLD_NAMES
}


@dataclass(frozen=True)
class World:
    """A benchmark world: the true POMDP plus what the evaluator needs to know about it.

    ``model`` uses the conventions of algorithms/pomdp.py; ``percepts[s]`` is the percept number (1..P)
    state s emits; ``goal`` is the goal state's index; ``goal_percept`` its percept number.
    """

    name: str
    model: POMDP
    goal: int
    percepts: tuple[int, ...]

    @property
    def goal_percept(self) -> int:
        return self.percepts[self.goal]

    @property
    def n_states(self) -> int:
        return self.model.n_states

    @property
    def n_actions(self) -> int:
        return self.model.n_actions

    @property
    def n_percepts(self) -> int:
        return self.model.n_obs


def _chain_next(kind: str, n: int) -> np.ndarray:
    """next[a, s] (0-based) for the Easy/Hard/Harder worlds with n states; the goal (n-1) is absorbing."""
    nxt = np.zeros((2, n), dtype=np.int64)
    for s1 in range(1, n + 1):  # thesis numbering, 1-based
        if kind == "easy":
            a1 = s1 % n + 1               # s -> s+1 (the goal is n; n itself is absorbing below)
            a2 = n if s1 == 1 else s1 - 1
        elif kind == "hard":
            a1, a2 = s1 + 1, 1
        elif kind == "harder":
            correct = 1 if s1 % 2 == 1 else 2
            a1 = s1 + 1 if correct == 1 else 1
            a2 = s1 + 1 if correct == 2 else 1
        else:
            raise ValueError(kind)
        nxt[0, s1 - 1], nxt[1, s1 - 1] = a1 - 1, a2 - 1
    nxt[:, n - 1] = n - 1
    return nxt


def _gold_next(R: int) -> tuple[np.ndarray, list[int]]:
    """next[a, s] and the percept number of each state for the Gold world with R rooms."""
    S = R * (R + 1)
    nxt = np.zeros((4, S), dtype=np.int64)
    percepts: list[int] = []
    hand = R + 1

    def idx(r: int, l: int) -> int:
        return (r - 1) * (R + 1) + l - 1

    for r in range(1, R + 1):
        for l in range(1, R + 2):
            s = idx(r, l)
            cw, ccw = r % R + 1, (r - 2) % R + 1
            nxt[0, s] = idx(cw, l)
            nxt[1, s] = idx(ccw, l)
            nxt[2, s] = idx(r, hand) if l == r else s
            nxt[3, s] = idx(r, r) if l == hand else s
            status = 1 if l == r else (3 if l == hand else 2)
            percepts.append((r - 1) * 3 + status)
    nxt[:, 0] = 0  # the goal (r=1, l=1) is absorbing
    return nxt, percepts


def make_world(name: str) -> World:
    """Build one of WORLD_NAMES as a World (true POMDP, deterministic T and E, uniform pi)."""
    if name not in WORLD_NAMES:
        raise ValueError(f"unknown benchmark world {name!r}; choose one of {', '.join(WORLD_NAMES)}")
    base, alias = name.split("_")
    if base.startswith("gold"):
        R = {"gold6": 2, "gold12": 3}[base]
        nxt, percepts = _gold_next(R)
        goal = 0
        n_percepts = 3 * R
    else:
        kind = base.rstrip("0123456789")
        n = int(base[len(kind):])
        nxt = _chain_next(kind, n)
        percepts = list(range(1, n + 1)) if alias == "na" else [1] + list(range(1, n))
        goal = n - 1
        n_percepts = max(percepts)
    A, S = nxt.shape
    T = np.zeros((A, S, S))
    for a in range(A):
        T[a, np.arange(S), nxt[a]] = 1.0
    E = np.zeros((S, n_percepts))
    E[np.arange(S), np.asarray(percepts) - 1] = 1.0
    model = POMDP(T=T, E=E, pi=np.full(S, 1.0 / S),
                  action_labels=[f"a{i + 1}" for i in range(A)],
                  obs_labels=[str(p) for p in range(1, n_percepts + 1)])
    model.check()
    return World(name=name, model=model, goal=goal, percepts=tuple(percepts))


@dataclass(frozen=True)
class ExplorationTrace:
    """A random-exploration trace.

    ``obs`` holds percept numbers (1..P), ``act`` action indices (-1 = none), ``lengths`` episode lengths
    (sum N), ``states`` the true state indices (ground truth: for the truth table only).
    """

    obs: np.ndarray
    act: np.ndarray
    lengths: np.ndarray
    states: np.ndarray


def _sample(rng: np.random.Generator, p: np.ndarray) -> int:
    """One draw from the distribution p (deterministic rows consume one uniform, like any other)."""
    c = np.cumsum(p)
    return int(min(np.searchsorted(c, rng.random() * c[-1], side="right"), len(p) - 1))


#: exploration protocols: "episodic" (a restart after the goal starts a new logged episode) and "single" (the
#: thesis's "sequence of 200 observations": one logged sequence, the restart is not marked)
PROTOCOLS: tuple[str, ...] = ("episodic", "single")


def sample_exploration(world: World, steps: int = 200, seed: int = 0, restart: str = "nongoal",
                       first_start: str = "uniform", protocol: str = "episodic") -> ExplorationTrace:
    """Uniformly random actions until ``steps`` steps are logged.

    The first episode starts in a uniformly random state (``first_start="uniform"``; ``"nongoal"`` excludes
    the goal). Entering the goal puts the robot back in a uniformly random non-goal state
    (``restart="nongoal"``) or any state (``restart="uniform"``). What the log says about it depends on
    ``protocol``:

    * ``"episodic"``: the goal step ends an episode and is logged with the goal percept and no action
      (act = -1); the restart begins the next episode (a goal start is a one-step episode);
    * ``"single"``: one sequence of ``steps`` observations. The goal step is logged with the goal percept and
      the random action the robot takes there, as at any other step; the next step is the restart state, with
      no episode boundary, so a learner sees a transition goal -> restart state under that action (the world's
      goal is absorbing: without the restart the rest of the trace would be spent at the goal).

    Shapes: all arrays (steps,) except lengths (E,).
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    if restart not in ("nongoal", "uniform") or first_start not in ("nongoal", "uniform"):
        raise ValueError("restart/first_start must be 'nongoal' or 'uniform'")
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {PROTOCOLS}, got {protocol!r}")
    rng = np.random.default_rng(seed)
    m = world.model
    S, A = m.n_states, m.n_actions
    nongoal = np.array([s for s in range(S) if s != world.goal])

    def start(rule: str) -> int:
        return int(rng.integers(S)) if rule == "uniform" else int(nongoal[rng.integers(len(nongoal))])

    obs = np.empty(steps, dtype=np.int64)
    act = np.empty(steps, dtype=np.int64)
    states = np.empty(steps, dtype=np.int64)
    lengths: list[int] = []
    s, ep_len = start(first_start), 0
    for t in range(steps):
        states[t] = s
        obs[t] = int(m.obs_labels[_sample(rng, m.E[s])])
        ep_len += 1
        if s == world.goal and protocol == "single":
            act[t] = int(rng.integers(A))
            s = start(restart)
            continue
        if s == world.goal:
            act[t] = -1
            lengths.append(ep_len)
            ep_len = 0
            s = start(restart)
            continue
        a = int(rng.integers(A))
        act[t] = a
        s = _sample(rng, m.T[a, s])
    if ep_len:
        lengths.append(ep_len)
    return ExplorationTrace(obs=obs, act=act, lengths=np.asarray(lengths, dtype=np.int64), states=states)
