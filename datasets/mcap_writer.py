"""The shared MCAP writer of every simulator: log like a robot logger, ingest like a real log.

Usage (a simulator stage returns the bytes from an ``Mcap()`` output)::

    w = McapLogWriter()
    w.ros2_channel("/ir/front", "sensor_msgs/msg/Range")          # CDR, ros2msg schema registered
    w.json_channel(ACTION_TOPIC, ACTION_SCHEMA)                    # JSON, jsonschema registered
    w.write("/ir/front", t_ns, {"range": 0.42, "radiation_type": 1})
    w.write(ACTION_TOPIC, t_ns, {"label": "forward"})
    data: bytes = w.finish()

Output bytes are deterministic: same calls -> same bytes (no wall clock anywhere; channels and
schemas get ids in registration order; zstd chunks at a fixed level).

Conventions (the default ingest mappings rely on them; a real robot log needs only a mapping):

* Log times are integers in **nanoseconds** from the start of the run, at the sensor's own rate
  for sensor topics and at the control rate for the action topic.  ROS 2 messages get
  ``header.stamp`` = the log time unless the caller sets one.
* ``/action`` (:data:`ACTION_TOPIC`, JSON ``{"label": str | null}``): one message per control
  step, logged at the step's time.  The step's observation is what the sensors last reported at
  or before that time (the robot perceives o_t, then takes a_t).  ``label = null`` marks a final
  step where the robot perceived but did not act (the episode ended, e.g. in the goal).
  A wheeled robot may instead log ``geometry_msgs/msg/Twist`` on ``/cmd_vel``; the mapping then
  names the command table.
* ``/episode`` (:data:`EPISODE_TOPIC`, JSON ``{"episode": int}``): one message at the log time of
  the first step of each episode (at or before its first ``/action``).  Episodes are numbered
  0, 1, ... in order.  A log without this topic is one episode.
* ``/reward`` (:data:`REWARD_TOPIC`, JSON ``{"reward": float}``): the reward of a step, logged at
  the step's time (any time before the next step counts for that step; several are summed).
* ``/percept`` (:data:`PERCEPT_TOPIC`, JSON ``{"symbol": int, "label": str}``): a discrete
  percept (the benchmark worlds); ``label`` is optional.
* ``/camera/points`` (JSON ``{"points": [[x, y], ...]}``): camera image points, if any.
* ``/truth/...`` (JSON, e.g. ``{"state": int, "x_m": float, "y_m": float}``): simulator ground truth.
  Ingest sends it to the separate ``truth`` artifact only (learners never see it).

ROS 2 types with full definitions (dependencies included, the rosbag2 concatenated format):
``sensor_msgs/msg/Range`` (IR), ``sensor_msgs/msg/MagneticField`` and ``sensor_msgs/msg/Imu``
(compass), ``geometry_msgs/msg/Twist`` (drive command), plus ``std_msgs/msg/Header``,
``builtin_interfaces/msg/Time``, ``geometry_msgs/msg/Vector3``, ``geometry_msgs/msg/Quaternion``.

:func:`discrete_trace_mcap` writes a whole discrete trace (benchmark worlds) with these
conventions, and :data:`DISCRETE_MAPPING` is the ingest mapping that reads it back.
"""

from __future__ import annotations

import io
import json
from collections.abc import Sequence
from typing import Any

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

__all__ = [
    "McapLogWriter", "ROS2_DEFINITIONS", "ACTION_TOPIC", "EPISODE_TOPIC", "REWARD_TOPIC", "PERCEPT_TOPIC",
    "ACTION_SCHEMA", "EPISODE_SCHEMA", "REWARD_SCHEMA", "PERCEPT_SCHEMA", "POINTS_SCHEMA",
    "truth_schema", "discrete_trace_mcap", "DISCRETE_MAPPING",
]

ACTION_TOPIC = "/action"
EPISODE_TOPIC = "/episode"
REWARD_TOPIC = "/reward"
PERCEPT_TOPIC = "/percept"
TRUTH_TOPIC = "/truth/state"

_SEP = "=" * 80

_TIME = "int32 sec\nuint32 nanosec\n"
_HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
_VECTOR3 = "float64 x\nfloat64 y\nfloat64 z\n"
_QUATERNION = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"


def _concat(main: str, deps: Sequence[tuple[str, str]]) -> str:
    parts = [main]
    for name, text in deps:
        parts.append(f"{_SEP}\nMSG: {name}\n{text}")
    return "".join(parts)


ROS2_DEFINITIONS: dict[str, str] = {
    "sensor_msgs/msg/Range": _concat(
        "std_msgs/Header header\n"
        "uint8 ULTRASOUND=0\nuint8 INFRARED=1\n"
        "uint8 radiation_type\nfloat32 field_of_view\nfloat32 min_range\nfloat32 max_range\nfloat32 range\n",
        [("std_msgs/Header", _HEADER), ("builtin_interfaces/Time", _TIME)]),
    "sensor_msgs/msg/MagneticField": _concat(
        "std_msgs/Header header\ngeometry_msgs/Vector3 magnetic_field\nfloat64[9] magnetic_field_covariance\n",
        [("std_msgs/Header", _HEADER), ("builtin_interfaces/Time", _TIME), ("geometry_msgs/Vector3", _VECTOR3)]),
    "sensor_msgs/msg/Imu": _concat(
        "std_msgs/Header header\ngeometry_msgs/Quaternion orientation\nfloat64[9] orientation_covariance\n"
        "geometry_msgs/Vector3 angular_velocity\nfloat64[9] angular_velocity_covariance\n"
        "geometry_msgs/Vector3 linear_acceleration\nfloat64[9] linear_acceleration_covariance\n",
        [("std_msgs/Header", _HEADER), ("builtin_interfaces/Time", _TIME),
         ("geometry_msgs/Quaternion", _QUATERNION), ("geometry_msgs/Vector3", _VECTOR3)]),
    "geometry_msgs/msg/Twist": _concat(
        "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n",
        [("geometry_msgs/Vector3", _VECTOR3)]),
}


def _obj(props: dict[str, Any], required: Sequence[str], title: str) -> dict[str, Any]:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "type": "object",
            "properties": props, "required": list(required)}


ACTION_SCHEMA = ("statemerge/Action", _obj({"label": {"type": ["string", "null"]}}, ["label"], "statemerge/Action"))
EPISODE_SCHEMA = ("statemerge/Episode", _obj({"episode": {"type": "integer"}}, ["episode"], "statemerge/Episode"))
REWARD_SCHEMA = ("statemerge/Reward", _obj({"reward": {"type": "number"}}, ["reward"], "statemerge/Reward"))
PERCEPT_SCHEMA = ("statemerge/Percept", _obj({"symbol": {"type": "integer"}, "label": {"type": "string"}},
                                             ["symbol"], "statemerge/Percept"))
POINTS_SCHEMA = ("statemerge/CameraPoints",
                 _obj({"points": {"type": "array", "items": {"type": "array", "items": {"type": "number"},
                                                              "minItems": 2, "maxItems": 2}}},
                      ["points"], "statemerge/CameraPoints"))


def truth_schema(fields: dict[str, str], name: str = "statemerge/Truth") -> tuple[str, dict[str, Any]]:
    """A JSON schema for a truth topic; ``fields`` maps name -> "integer" | "number"."""
    return name, _obj({k: {"type": v} for k, v in fields.items()}, list(fields), name)


class McapLogWriter:
    """Writes one in-memory MCAP log; :meth:`finish` returns its bytes (deterministic).

    compression: "zstd" (default), "lz4" or "none"; chunk_size in bytes.
    """

    def __init__(self, *, compression: str = "zstd", chunk_size: int = 1024 * 1024, profile: str = "",
                 use_chunking: bool = True) -> None:
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
        self._buf = io.BytesIO()
        self._w = Writer(self._buf, chunk_size=chunk_size, compression=comp, use_chunking=use_chunking)
        # library string without versions: the bytes must not change when a dependency is upgraded
        self._w.start(profile=profile, library="statemerge")
        self._channels: dict[str, tuple[int, Any]] = {}  # topic -> (channel id, encoder)
        self._ros2_schemas: dict[str, int] = {}
        self._json_schemas: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self._done: bytes | None = None

    # channels --------------------------------------------------------------------------------
    def ros2_channel(self, topic: str, datatype: str, definition: str | None = None,
                     metadata: dict[str, str] | None = None) -> None:
        """A CDR channel of ROS 2 type ``datatype``; definition defaults to :data:`ROS2_DEFINITIONS`."""
        from mcap_ros2._dynamic import serialize_dynamic

        text = definition if definition is not None else ROS2_DEFINITIONS[datatype]
        sid = self._ros2_schemas.get(datatype)
        if sid is None:
            sid = self._w.register_schema(datatype, SchemaEncoding.ROS2, text.encode())
            self._ros2_schemas[datatype] = sid
        encoder = serialize_dynamic(datatype, text)[datatype]
        cid = self._w.register_channel(topic, MessageEncoding.CDR, sid, metadata or {})
        self._channels[topic] = (cid, ("cdr", encoder, "header" in text.split("\n", 1)[0]))

    def json_channel(self, topic: str, schema: tuple[str, dict[str, Any]] | None = None,
                     metadata: dict[str, str] | None = None) -> None:
        """A JSON channel; ``schema`` = (name, JSON schema dict) or None for schemaless."""
        sid = 0
        if schema is not None:
            name, js = schema
            sid = self._json_schemas.get(name, 0)
            if not sid:
                sid = self._w.register_schema(name, SchemaEncoding.JSONSchema,
                                              json.dumps(js, sort_keys=True, separators=(",", ":")).encode())
                self._json_schemas[name] = sid
        cid = self._w.register_channel(topic, MessageEncoding.JSON, sid, metadata or {})
        self._channels[topic] = (cid, ("json", None, False))

    # messages --------------------------------------------------------------------------------
    def write(self, topic: str, t_ns: int, msg: dict[str, Any]) -> None:
        """Log ``msg`` (a dict; nested dicts for ROS 2 sub-messages) on ``topic`` at ``t_ns`` (int ns)."""
        cid, (kind, encoder, has_header) = self._channels[topic]
        t = int(t_ns)
        if t < 0:
            raise ValueError(f"topic '{topic}': log time must be >= 0 ns (an unsigned MCAP field), got {t}")
        if kind == "cdr":
            if has_header and "header" not in msg:
                msg = {**msg, "header": {"stamp": {"sec": t // 1_000_000_000, "nanosec": t % 1_000_000_000},
                                         "frame_id": ""}}
            data = encoder(msg)
        else:
            data = json.dumps(msg, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()
        seq = self._seq.get(topic, 0)
        self._seq[topic] = seq + 1
        self._w.add_message(channel_id=cid, log_time=t, data=data, publish_time=t, sequence=seq)

    def write_raw(self, topic: str, t_ns: int, data: bytes) -> None:
        """Log already-encoded bytes on ``topic`` (replaying a log; tests of damaged messages)."""
        cid = self._channels[topic][0]
        seq = self._seq.get(topic, 0)
        self._seq[topic] = seq + 1
        self._w.add_message(channel_id=cid, log_time=int(t_ns), data=bytes(data), publish_time=int(t_ns),
                            sequence=seq)

    def metadata(self, name: str, data: dict[str, str]) -> None:
        """A Metadata record (e.g. simulator name, seed, world), all values strings."""
        self._w.add_metadata(name, {k: str(v) for k, v in data.items()})

    def finish(self) -> bytes:
        """Close the log and return its bytes."""
        if self._done is None:
            self._w.finish()
            self._done = self._buf.getvalue()
        return self._done


def discrete_trace_mcap(episode: Sequence[int], t_ns: Sequence[int], action: Sequence[str | None],
                        obs: Sequence[int], reward: Sequence[float | None] | None = None,
                        state: Sequence[int] | None = None, obs_labels: Sequence[str] | None = None,
                        percept_lead_ns: int = 0, metadata: dict[str, str] | None = None,
                        compression: str = "zstd") -> bytes:
    """A discrete trace (one entry per control step) as a robot-style MCAP log.

    Each step logs ``/percept`` at ``t_ns - percept_lead_ns``, then ``/action`` (and ``/reward``,
    ``/truth/state``) at ``t_ns``; ``/episode`` is logged before the first percept of each episode.
    :data:`DISCRETE_MAPPING` reads it back into the same trace.
    """
    w = McapLogWriter(compression=compression)
    if metadata:
        w.metadata("statemerge", metadata)
    w.json_channel(EPISODE_TOPIC, EPISODE_SCHEMA)
    w.json_channel(PERCEPT_TOPIC, PERCEPT_SCHEMA)
    w.json_channel(ACTION_TOPIC, ACTION_SCHEMA)
    if reward is not None:
        w.json_channel(REWARD_TOPIC, REWARD_SCHEMA)
    if state is not None:
        w.json_channel(TRUTH_TOPIC, truth_schema({"state": "integer"}))
    prev = None
    for k in range(len(t_ns)):
        t = int(t_ns[k])
        tp = t - int(percept_lead_ns)
        if episode[k] != prev:
            w.write(EPISODE_TOPIC, tp, {"episode": int(episode[k])})
            prev = episode[k]
        p: dict[str, Any] = {"symbol": int(obs[k])}
        if obs_labels is not None:
            p["label"] = str(obs_labels[int(obs[k])])
        w.write(PERCEPT_TOPIC, tp, p)
        if state is not None:
            w.write(TRUTH_TOPIC, t, {"state": int(state[k])})
        r = reward[k] if reward is not None else None
        if r is not None:
            w.write(REWARD_TOPIC, t, {"reward": float(r)})
        w.write(ACTION_TOPIC, t, {"label": action[k]})
    return w.finish()


# The ingest mapping for discrete_trace_mcap logs (the same table can live in a config as
# [sources.discrete]).
DISCRETE_MAPPING: dict[str, Any] = {
    "action": {"topic": ACTION_TOPIC, "field": "label"},
    "obs": {"topic": PERCEPT_TOPIC, "field": "symbol"},
    "reward": {"topic": REWARD_TOPIC, "field": "reward", "optional": True},
    "episode": {"topic": EPISODE_TOPIC, "field": "episode"},
    "truth": {"state": {"topic": TRUTH_TOPIC, "field": "state", "optional": True}},
}
