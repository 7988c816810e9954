"""Ingest throughput (issue 3 target: >= 0.7 of a raw ``iter_messages`` + decode loop).

The log: 10^6 ROS 2 CDR messages as a robot logger writes them -- ``sensor_msgs/msg/Range`` at
50 Hz (half the messages), ``sensor_msgs/msg/MagneticField`` at 25 Hz and
``geometry_msgs/msg/Twist`` drive commands at 25 Hz, zstd chunks of 1 MiB (the writer's
default).  Ingest maps every topic (Twist -> nearest named command, magnetometer heading -> 8
compass sectors, the IR range as a float column), so both sides decode every message.

Raw baseline: ``mcap.reader.make_reader(f).iter_messages()`` (the library's own indexed,
log-time-ordered iteration) and one call of the channel's decoder (built once per channel, from
the same decoder factories) per message -- nothing else.  Ours: the whole ``ingest`` computation
(reader layer + decode + field extraction + alignment + the Arrow trace table), without the
framework's Parquet write.  A second raw loop iterates in file order (no log-time merge), the
cheapest thing mcap offers.  All run alternately in one subprocess on the same file, 5 runs each
after one untimed warm-up of each; the figures are ratios of medians.
"""

from __future__ import annotations

import math
import statistics
import tempfile
import time
from pathlib import Path

from bench.harness import Section, fmt, md_table, measure

MAPPING = {
    "action": {"topic": "/base/cmd_vel", "twist": {"forward": [0.3, 0.0], "turn_left": [0.0, 1.0],
                                                    "turn_right": [0.0, -1.0]}},
    "obs": {"topic": "/sensors/mag", "fields": ["magnetic_field.x", "magnetic_field.y"], "heading": "atan2",
            "compass": 8},
    "continuous": {"ir_front": {"topic": "/sensors/ir_front", "field": "range"}},
}


def make_log(n: int) -> Path:
    """The bench log of ``n`` messages (cached in the temp dir; the writer is deterministic)."""
    path = Path(tempfile.gettempdir()) / f"statemerge_bench_ingest_{n}.mcap"
    if path.exists():
        return path
    from statemerge.datasets.mcap_writer import McapLogWriter

    w = McapLogWriter()
    w.ros2_channel("/sensors/ir_front", "sensor_msgs/msg/Range")
    w.ros2_channel("/sensors/mag", "sensor_msgs/msg/MagneticField")
    w.ros2_channel("/base/cmd_vel", "geometry_msgs/msg/Twist")
    cmds = [(0.3, 0.0), (0.0, 1.0), (0.3, 0.0), (0.0, -1.0)]
    k = m = 0
    while m < n:
        t = 1_000_000_000 + k * 20_000_000  # 50 Hz
        w.write("/sensors/ir_front", t, {"range": 0.5 + 0.3 * math.sin(k / 7.0), "radiation_type": 1})
        m += 1
        if m < n and k % 2 == 0:
            a = k / 400.0
            w.write("/sensors/mag", t + 1_000, {"magnetic_field": {"x": 2e-5 * math.cos(a), "y": 2e-5 * math.sin(a)}})
            m += 1
        if m < n and k % 2 == 1:
            lin, ang = cmds[(k // 50) % 4]
            w.write("/base/cmd_vel", t + 2_000, {"linear": {"x": lin + 0.01}, "angular": {"z": ang - 0.01}})
            m += 1
        k += 1
    tmp = path.with_suffix(".part")
    tmp.write_bytes(w.finish())
    tmp.rename(path)
    return path


def raw_loop(path: Path, log_time_order: bool = True) -> int:
    """The baseline: iterate and decode every message with mcap's reader and decoder factories."""
    from mcap.reader import make_reader

    from statemerge.datasets.mcap_io import decoder_factories

    factories = decoder_factories()
    decoders: dict[int, object] = {}
    n = 0
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=log_time_order):
            dec = decoders.get(channel.id)
            if dec is None:
                dec = next(d for fac in factories if (d := fac.decoder_for(channel.message_encoding, schema)))
                decoders[channel.id] = dec
            dec(message.data)
            n += 1
    return n


def ours(path: Path) -> int:
    """The ingest computation; returns the number of messages it read."""
    from statemerge.datasets.mapping import ingest_source
    from statemerge.datasets.mcap_io import resolve_source

    res = ingest_source(resolve_source(path), MAPPING)
    return sum(res.report["message_counts"].values())


def setup_pair(n: int):
    """Harness setup: the log, then a callable timing raw and ours alternately (one each per call)."""
    import mcap_protobuf.decoder  # noqa: F401  imports outside the timed region
    import mcap_ros2.decoder  # noqa: F401

    path = make_log(n)
    times: dict[str, list[float]] = {"raw": [], "raw_file_order": [], "ours": []}
    counts: dict[str, int] = {}

    def raw_file_order(p: Path) -> int:
        return raw_loop(p, log_time_order=False)

    def run() -> dict:
        for name, fn in (("raw", raw_loop), ("raw_file_order", raw_file_order), ("ours", ours)):
            t0 = time.perf_counter()
            counts[name] = fn(path)
            times[name].append(time.perf_counter() - t0)
        return {"times": times, "counts": counts, "bytes": path.stat().st_size}

    return run


def run(quick: bool = False) -> Section:
    n = 10**5 if quick else 10**6
    repeats = 5
    m = measure("bench.bench_ingest:setup_pair", {"n": n}, repeats=repeats, warmup=1)
    info = m.info
    t = {k: v[1:] for k, v in info["times"].items()}  # the first entry of each is the warm-up
    assert set(info["counts"].values()) == {n}, info["counts"]
    med = {k: statistics.median(v) for k, v in t.items()}
    ratio = med["raw"] / med["ours"]  # throughput ratio ours / raw
    ratio_fo = med["raw_file_order"] / med["ours"]
    labels = {"raw": "raw `iter_messages()` (log-time order, the default) + decode",
              "raw_file_order": "raw `iter_messages(log_time_order=False)` + decode",
              "ours": "`ingest` (reader layer, decode, align, trace table)"}
    rows = [[labels[k], fmt(med[k]), fmt(min(t[k])), fmt(max(t[k])), fmt(n / med[k] / 1e3),
             fmt(med["raw"] / med[k])] for k in ("raw", "raw_file_order", "ours")]
    body = "\n".join([
        f"`bench/bench_ingest.py`: a {n:,}-message ROS 2 CDR log ({info['bytes'] / 2**20:.1f} MiB, zstd chunks): "
        "Range at 50 Hz, MagneticField and Twist at 25 Hz; ingest maps all three topics. Both sides decode "
        f"every message; they run alternately in one subprocess, median of {repeats} runs each after a warm-up. "
        f"Peak RSS of that subprocess: {m.peak_rss_mib:.0f} MiB.",
        "",
        md_table(["", "median s", "min s", "max s", "k msgs/s", "throughput vs raw"], rows),
        "",
        f"Target: >= 0.7 of raw. Measured: **{ratio:.2f}** ({'met' if ratio >= 0.7 else 'NOT met'}); "
        f"against the cheaper file-order raw loop: {ratio_fo:.2f}.",
    ])
    return Section(title="Ingest throughput (issue 3)", body=body, order=30)


if __name__ == "__main__":
    import sys

    print(run(quick="--quick" in sys.argv).body)
