"""Closed-loop evaluation in the infrared grid robot's simulator (thesis 5.4): models drive the robot.

:func:`closed_loop` runs a batch of robots, one per start state, each driven by a planner's policy on its own
belief over a (learned) model; every observation is computed live from the robot's readings by an observer
(:func:`codebook_observer`: a k-means codebook, no refitting, for models learned on quantized readings;
:func:`state_observer`: the true grid state, for the fully observable model). :func:`score_model` does it for
every planner, :func:`random_runs` for random actions. Results are the numbers of actions taken to reach the
goal pose (-1: not within the budget); the reward protocol is applied by the stages.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import polars as pl

from statemerge.algorithms.filtering import BeliefFilter
from statemerge.algorithms.planners import PLANNERS, Policy, goal_reward, q_values, solve
from statemerge.algorithms.pomdp import POMDP
from statemerge.datasets.nomad import ACTIONS, NomadSim, NomadWorld, RobotParams, noise_free_reading, robot_from_params
from statemerge.pipeline.params import Param

__all__ = ["true_model", "closed_loop", "Observer", "label_lookup", "codebook_observer", "state_observer",
           "score_model", "random_runs", "PROTOCOL_PARAMS", "runs_frame", "score_learned", "example_codebook"]


def true_model(world: NomadWorld) -> POMDP:
    """The fully observable model of 5.4's "True" row: one state per grid pose, noise-free deterministic
    transitions, each state emitting its own label; the goal is absorbing (reaching it ends a run)."""
    S, A = world.n_states, len(ACTIONS)
    T = np.zeros((A, S, S))
    for a in range(A):
        T[a, np.arange(S), world.next_state[a]] = 1.0
    T[:, world.goal_state, :] = 0.0
    T[:, world.goal_state, world.goal_state] = 1.0
    return POMDP(T=T, E=np.eye(S), pi=np.full(S, 1.0 / S), action_labels=list(ACTIONS), obs_labels=world.labels)


#: an observer maps the simulator's robots to model observation indices (n,) (-1: a percept the model never saw)
Observer = Callable[[NomadSim], np.ndarray]


def closed_loop(world: NomadWorld, starts: Sequence[int] | np.ndarray, *, policy: Policy | None, model: POMDP | None,
                observe: Observer | None, act_map: np.ndarray | None = None, max_actions: int = 10,
                seed: int | Sequence[int] = 0, robot: RobotParams | None = None) -> np.ndarray:
    """Run one robot from each start state (a batch) until it reaches the goal state or has taken
    ``max_actions`` actions. Returns the number of actions each took to reach the goal, (n,) int64, -1 where it
    did not (a start in the goal: 0).

    Each step every robot still running picks an action: ``policy.act(belief, rng)`` with its belief over
    ``model``'s states (``BeliefFilter(model, reset="condition")``, started with ``initial(o)`` and updated on
    every observation ``observe(sim)`` of its live readings), or, with ``policy=None``, uniformly at random.
    ``act_map`` maps model actions to ACTIONS (-1: none, the robot stays). The simulator's noise and the
    action choices are independent streams of ``seed``.
    """
    start = np.asarray(starts, dtype=np.int64)
    n = len(start)
    sim_ss, act_ss = np.random.SeedSequence(seed).spawn(2)
    sim = NomadSim(world, n, np.random.default_rng(sim_ss), robot)
    rng = np.random.default_rng(act_ss)
    sim.place_states(start)
    steps = np.full(n, -1, dtype=np.int64)
    steps[start == world.goal_state] = 0
    filt = BeliefFilter(model, reset="condition") if policy is not None and model is not None else None
    beliefs: list[np.ndarray | None] = [None] * n
    if filt is not None:
        assert observe is not None
        obs = observe(sim)
        for i in range(n):
            beliefs[i] = filt.initial(int(obs[i]))[0]
    amap = np.arange(len(ACTIONS)) if act_map is None else np.asarray(act_map, dtype=np.int64)
    for k in range(1, max_actions + 1):
        running = np.flatnonzero(steps < 0)
        if running.size == 0:
            break
        chosen = np.full(n, -1, dtype=np.int64)     # model action indices
        world_act = np.full(n, -1, dtype=np.int64)
        for r in running:
            i = int(r)
            if policy is None:
                world_act[i] = int(rng.integers(len(ACTIONS)))
            else:
                b = beliefs[i]
                assert b is not None
                chosen[i] = policy.act(b, rng)[0]
                world_act[i] = int(amap[chosen[i]])
        sim.step(world_act)
        arrived = running[sim.states()[running] == world.goal_state]
        steps[arrived] = k
        if filt is not None and k < max_actions:
            assert observe is not None
            obs = observe(sim)
            for r in running:
                i = int(r)
                if steps[i] < 0:
                    b = beliefs[i]
                    assert b is not None
                    beliefs[i] = filt.update(b, int(chosen[i]), int(obs[i]))[0]
    return steps


def label_lookup(labels: Sequence[str], model_labels: Sequence[str]) -> np.ndarray:
    """Index of each of ``labels`` among ``model_labels`` (compared as strings), -1 where absent."""
    pos = {str(lab): i for i, lab in enumerate(model_labels)}
    return np.array([pos.get(str(lab), -1) for lab in labels], dtype=np.int64)


def codebook_observer(codebook: Any, model: POMDP) -> Observer:
    """Observations of a model learned on quantized readings: each live IR vector -> its codebook symbol (no
    refitting) -> the model's observation index of that symbol (-1 if the model never saw it)."""
    lut = label_lookup([str(s) for s in range(codebook.n_symbols)], model.obs_labels)

    def observe(sim: NomadSim) -> np.ndarray:
        return lut[np.asarray(codebook.transform(sim.read()), dtype=np.int64)]

    return observe


def state_observer(world: NomadWorld, model: POMDP) -> Observer:
    """Observations of the fully observable model: the robot's true grid state, by its label."""
    lut = label_lookup(world.labels, model.obs_labels)

    def observe(sim: NomadSim) -> np.ndarray:
        return lut[sim.states()]

    return observe


def score_model(world: NomadWorld, model: POMDP, observe: Observer, goal_obs: int, *,
                planners: Sequence[str], seed: int, max_actions: int = 10, q_method: str = "qlearning",
                depth_limit: int = 10, gamma: float = 0.9, robot: RobotParams | None = None) -> dict[str, np.ndarray]:
    """Actions to the goal (S,) from every start state, per planner (thesis 5.4's closed loop).

    One Q of the underlying MDP (``q_method``, seeded by ``seed``) is shared by MLS, Voting and QMDP; ties are
    broken at random. Each planner's runs use their own stream derived from (``seed``, planner index).
    """
    q = None
    if any(p != "AP" for p in planners):
        q = q_values(model, goal_reward(model, goal_obs), q_method, seed=seed, gamma=gamma)
    act_map = label_lookup(model.action_labels, ACTIONS) if model.action_labels else None
    out: dict[str, np.ndarray] = {}
    starts = np.arange(world.n_states)
    for i, kind in enumerate(planners):
        pol = solve(kind, model, goal_obs, q=q, depth_limit=depth_limit, ties="random", seed=seed)
        out[kind] = closed_loop(world, starts, policy=pol, model=model, observe=observe, act_map=act_map,
                                max_actions=max_actions, seed=[seed, i], robot=robot)
    return out


def random_runs(world: NomadWorld, runs: int, *, seed: int, max_actions: int = 10,
                robot: RobotParams | None = None) -> np.ndarray:
    """Actions to the goal (runs, S) of uniformly random actions from every start state; run r uses the
    stream (``seed``, r)."""
    starts = np.arange(world.n_states)
    return np.stack([closed_loop(world, starts, policy=None, model=None, observe=None, max_actions=max_actions,
                                 seed=[seed, 1000 + r], robot=robot) for r in range(runs)])


# --- what the evaluation stages share ----------------------------------------------------------------

def _check_planners(value: list[Any]) -> None:
    if not value or any(p not in PLANNERS for p in value):
        raise ValueError(f"planners must be a non-empty list drawn from {list(PLANNERS)}")


#: The closed-loop protocol of the evaluation stages (nomad_evaluate, nomad_baselines): same names, same defaults.
PROTOCOL_PARAMS: list[Param] = [
    Param("trial", int, default=0, ge=0, doc="trial index written to the rows"),
    Param("seed", int, default=0, ge=0, doc="seeds Q-learning, the planners' random ties and the simulator"),
    Param("planners", list, default=list(PLANNERS), check=_check_planners),
    Param("max_actions", int, default=10, ge=1, doc="action budget of a run (10 in 5.4)"),
    Param("reward_offset", int, default=1, choices=(0, 1),
          doc="reward = gamma^(actions + reward_offset): 1 reproduces Table 5.6's scale (see nomad_table), "
              "0 is Table 5.5's gamma^actions"),
    Param("gamma", float, default=0.9, gt=0.0, le=1.0, doc="discount of the reward"),
    Param("q_method", str, default="qlearning", choices=("qlearning", "value_iteration"),
          doc="Q of the underlying MDP: thesis Q-learning (eta 0.1, gamma 0.9, 1000 sweeps) or exact"),
    Param("depth_limit", int, default=10, ge=1, doc="AP's iterative-deepening depth (10: the action budget)"),
]

_RUN_SCHEMA = {"world": pl.String, "learner": pl.String, "planner": pl.String, "trial": pl.Int32, "run": pl.Int32,
               "start": pl.Int32, "actions": pl.Int32, "reward": pl.Float64}


def runs_frame(world: NomadWorld, learner: str, planner: str, trial: int, run: int, actions: np.ndarray,
               gamma: float, reward_offset: int) -> pl.DataFrame:
    """RUNS rows (schemas/nomad.py) of one run from every start state; ``actions`` -1 = goal not reached."""
    a = np.asarray(actions, dtype=np.int64)
    reached = a >= 0
    reward = np.where(reached, gamma ** (np.where(reached, a, 0) + reward_offset), 0.0)
    n = len(a)
    return pl.DataFrame({"world": [world.name] * n, "learner": [learner] * n, "planner": [planner] * n,
                         "trial": [trial] * n, "run": [run] * n, "start": np.arange(n),
                         "actions": pl.Series([int(x) if x >= 0 else None for x in a], dtype=pl.Int32),
                         "reward": reward}, schema=_RUN_SCHEMA)


def score_learned(world: NomadWorld, name: str, model: POMDP, codebook: Any, params: dict[str, Any]) -> pl.DataFrame:
    """RUNS of a model learned on quantized readings, every planner of ``params`` (the validated
    PROTOCOL_PARAMS and ROBOT_PARAMS of a stage). Its goal percept is the codebook symbol of the noise-free
    reading at the goal pose."""
    robot = robot_from_params(params)
    goal_symbol = int(codebook.transform(noise_free_reading(world, world.goal_state, robot)))
    goal_obs = int(label_lookup([str(goal_symbol)], model.obs_labels)[0])
    got = score_model(world, model, codebook_observer(codebook, model), goal_obs, planners=params["planners"],
                      seed=params["seed"], max_actions=params["max_actions"], q_method=params["q_method"],
                      depth_limit=params["depth_limit"], gamma=params["gamma"], robot=robot)
    return pl.concat([runs_frame(world, name, p, params["trial"], 0, got[p], params["gamma"], params["reward_offset"])
                      for p in params["planners"]])


def example_codebook(readings: np.ndarray, n: int) -> Any:
    """A small codebook without k-means, for the stages' contract examples: centres = ``n`` evenly spaced
    readings of ``readings`` (N, n_ir), columns ir00.."""
    from statemerge.algorithms.quantize import Codebook

    idx = np.linspace(0, len(readings) - 1, n).astype(int)
    d = readings.shape[1]
    return Codebook(centers=np.asarray(readings, dtype=float)[idx], offset=np.zeros(d), scale=np.ones(d),
                    columns=tuple(f"ir{i:02d}" for i in range(d)))
