"""The smallest models of thesis Chapter 4: two-state worlds sampled by logical sampling, logged as MCAP.

States are s1, s2 in the thesis and 0, 1 here; percepts are the symbols 1 (o1) and 2 (o2); actions are
"a1", "a2" (an HMM has the single action "a1": it only marks that a transition follows).

* ``hmm`` (4.3): ``P(s2 | s1) = P(s1 | s2) = 1 - trans_noise`` (the state alternates), and
  ``P(o1 | s1) = P(o2 | s2) = 1 - obs_noise``.  The thesis: both noises 0.01.
* ``pomdp`` (4.3): a1 keeps the state with probability ``1 - trans_noise``, a2 switches it with that
  probability; emissions as the HMM's.  The thesis's settings: 1% noise in both, and 20% observation
  noise (``P(o1 | s1) = P(o2 | s2) = 0.8``) with the dynamics at 1%.  Utility 100 in s2 and 0 in s1,
  so the correct policy is pi(s1) = a2, pi(s2) = a1 (:data:`CORRECT_POLICY`).
* ``gaussian`` (4.4): the pomdp's dynamics with each action succeeding with probability ``success``
  (0.9); three continuous observations per step: the reward (0 in s1, 1 in s2, exact) and two
  Gaussian readings ``x1, x2`` with means (10, 5) in s1 and (5, 10) in s2 and variance ``variance``
  (1).  (The caption of Fig. 4.4 swaps the two means; the states are symmetric, so it does not matter.)

Logical sampling (4.3): every step draws the observation given the state, then the action uniformly at
random (one per step, the exploration policy), then the next state given both; the first state is
uniform.  A trace is one episode; its last step has no action (nothing follows it).

Logs follow ``datasets/mcap_writer.py``: the discrete worlds use :func:`discrete_trace_mcap`; the
Gaussian world logs ``/sensors`` (JSON ``{"x1": float, "x2": float}``, in the readings' units),
``/reward`` and ``/action``.  :data:`GAUSSIAN_MAPPING` reads it back (it equals the config's
``[sources.chapter4_gaussian]``).  The true states go to the truth table only, never to the log.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from statemerge.algorithms.pomdp import POMDP
from statemerge.datasets.mcap_writer import (
    ACTION_SCHEMA,
    ACTION_TOPIC,
    EPISODE_SCHEMA,
    EPISODE_TOPIC,
    REWARD_SCHEMA,
    REWARD_TOPIC,
    McapLogWriter,
)

__all__ = [
    "TWO_STATE_WORLDS", "CORRECT_POLICY", "SENSOR_TOPIC", "GAUSSIAN_MAPPING", "GaussianWorld", "Trace",
    "two_state_model", "given_emission", "gaussian_world", "sample_two_state", "sample_gaussian",
    "gaussian_trace_mcap",
]

TWO_STATE_WORLDS: tuple[str, ...] = ("hmm", "pomdp")
#: The correct MDP policy of the two-action worlds: pi(s1) = a2, pi(s2) = a1 (utility 100 in s2).
CORRECT_POLICY: tuple[str, ...] = ("a2", "a1")
SENSOR_TOPIC = "/sensors"
GAUSSIAN_COLUMNS: tuple[str, ...] = ("x1", "x2")


def _keep_switch(noise: float) -> tuple[np.ndarray, np.ndarray]:
    keep = np.array([[1.0 - noise, noise], [noise, 1.0 - noise]])
    return keep, keep[::-1].copy()


def given_emission(obs_noise: float) -> np.ndarray:
    """E[s, o] of the two-state worlds: ``P(o1 | s1) = P(o2 | s2) = 1 - obs_noise``, shape (2, 2)."""
    return np.array([[1.0 - obs_noise, obs_noise], [obs_noise, 1.0 - obs_noise]])


def two_state_model(world: str, trans_noise: float = 0.01, obs_noise: float = 0.01) -> POMDP:
    """The true ``hmm`` or ``pomdp`` model of 4.3 (labels "a1"[, "a2"] and "1", "2")."""
    if world not in TWO_STATE_WORLDS:
        raise ValueError(f"unknown two-state world {world!r}; choose one of {', '.join(TWO_STATE_WORLDS)}")
    for name, v in (("trans_noise", trans_noise), ("obs_noise", obs_noise)):
        if not 0.0 <= v <= 1.0:
            raise ValueError(f"{name} must lie in [0, 1], got {v}")
    keep, switch = _keep_switch(trans_noise)
    T = switch[None] if world == "hmm" else np.stack([keep, switch])
    labels = ["a1"] if world == "hmm" else ["a1", "a2"]
    m = POMDP(T=T, E=given_emission(obs_noise), pi=np.full(2, 0.5), action_labels=labels, obs_labels=["1", "2"])
    m.check()
    return m


@dataclass(frozen=True)
class GaussianWorld:
    """The two-state POMDP of 4.4: T (2, 2, 2), pi (2,), and per state the reward and the means of
    ``x1, x2`` (means (2, 2)) with a common variance (readings' units squared)."""

    T: np.ndarray
    pi: np.ndarray
    reward: np.ndarray
    means: np.ndarray
    variance: float
    action_labels: tuple[str, ...] = ("a1", "a2")


def gaussian_world(success: float = 0.9, variance: float = 1.0) -> GaussianWorld:
    """The 4.4 world: a1 keeps and a2 switches the state with probability ``success``."""
    if not 0.0 <= success <= 1.0 or not variance > 0.0:
        raise ValueError(f"need 0 <= success <= 1 and variance > 0, got {success}, {variance}")
    keep, switch = _keep_switch(1.0 - success)
    return GaussianWorld(T=np.stack([keep, switch]), pi=np.full(2, 0.5), reward=np.array([0.0, 1.0]),
                         means=np.array([[10.0, 5.0], [5.0, 10.0]]), variance=float(variance))


@dataclass(frozen=True)
class Trace:
    """A sampled trace: ``states`` (N,) true state (truth table only), ``act`` (N,) action index (-1 on
    the last step); ``obs`` (N,) percept symbols 1..2 (discrete worlds) or ``readings`` (N, 2) and
    ``reward`` (N,) (the Gaussian world)."""

    states: np.ndarray
    act: np.ndarray
    obs: np.ndarray | None = None
    readings: np.ndarray | None = None
    reward: np.ndarray | None = None


def _draw(rng: np.random.Generator, p: np.ndarray) -> int:
    """One draw from the distribution p, one uniform per draw."""
    return min(int(np.searchsorted(np.cumsum(p), rng.random(), side="right")), len(p) - 1)


def sample_two_state(model: POMDP, steps: int = 500, seed: int = 0) -> Trace:
    """Logical sampling of ``steps`` steps of a two-state world (observation, action, next state)."""
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    rng = np.random.default_rng(seed)
    states = np.empty(steps, dtype=np.int64)
    obs = np.empty(steps, dtype=np.int64)
    act = np.empty(steps, dtype=np.int64)
    s = _draw(rng, model.pi)
    for t in range(steps):
        states[t] = s
        obs[t] = _draw(rng, model.E[s]) + 1
        act[t] = int(rng.integers(model.n_actions))
        s = _draw(rng, model.T[act[t], s])
    act[-1] = -1
    return Trace(states=states, act=act, obs=obs)


def sample_gaussian(world: GaussianWorld, steps: int = 50, seed: int = 0) -> Trace:
    """Logical sampling of the 4.4 world: readings (N, 2), reward (N,), actions, true states."""
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    rng = np.random.default_rng(seed)
    sd = float(np.sqrt(world.variance))
    states = np.empty(steps, dtype=np.int64)
    act = np.empty(steps, dtype=np.int64)
    readings = np.empty((steps, world.means.shape[1]))
    s = _draw(rng, world.pi)
    for t in range(steps):
        states[t] = s
        readings[t] = world.means[s] + sd * rng.standard_normal(world.means.shape[1])
        act[t] = int(rng.integers(len(world.action_labels)))
        s = _draw(rng, world.T[act[t], s])
    act[-1] = -1
    return Trace(states=states, act=act, readings=readings, reward=world.reward[states])


def gaussian_trace_mcap(t_ns: np.ndarray, action: list[str | None], readings: np.ndarray, reward: np.ndarray,
                        metadata: dict[str, str] | None = None) -> bytes:
    """The Gaussian world's trace as a robot-style log: per step ``/sensors`` {x1, x2}, ``/reward``,
    ``/action`` at the step's time (ns); one ``/episode`` message first."""
    w = McapLogWriter()
    if metadata:
        w.metadata("statemerge", metadata)
    props = {c: {"type": "number"} for c in GAUSSIAN_COLUMNS}
    sensor_schema = ("statemerge/Chapter4Sensors",
                     {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": "statemerge/Chapter4Sensors",
                      "type": "object", "properties": props, "required": list(GAUSSIAN_COLUMNS)})
    w.json_channel(EPISODE_TOPIC, EPISODE_SCHEMA)
    w.json_channel(SENSOR_TOPIC, sensor_schema)
    w.json_channel(REWARD_TOPIC, REWARD_SCHEMA)
    w.json_channel(ACTION_TOPIC, ACTION_SCHEMA)
    for k in range(len(t_ns)):
        t = int(t_ns[k])
        if k == 0:
            w.write(EPISODE_TOPIC, t, {"episode": 0})
        w.write(SENSOR_TOPIC, t, {c: float(readings[k, i]) for i, c in enumerate(GAUSSIAN_COLUMNS)})
        w.write(REWARD_TOPIC, t, {"reward": float(reward[k])})
        w.write(ACTION_TOPIC, t, {"label": action[k]})
    return w.finish()


#: The ingest mapping of :func:`gaussian_trace_mcap` logs (= ``[sources.chapter4_gaussian]``).
GAUSSIAN_MAPPING: dict[str, Any] = {
    "action": {"topic": ACTION_TOPIC, "field": "label"},
    "episode": {"topic": EPISODE_TOPIC, "field": "episode"},
    "reward": {"topic": REWARD_TOPIC, "field": "reward"},
    "continuous": {c: {"topic": SENSOR_TOPIC, "field": c} for c in GAUSSIAN_COLUMNS},
}
