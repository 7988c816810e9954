"""Shared benchmark machinery: timing, peak RSS in a subprocess, machine info, BENCHMARKS.md.

Every bench module ``bench/bench_*.py`` exposes ``run(quick: bool) -> Section | list[Section]``;
``python -m bench.run_all`` (from the repository root) collects them and rewrites
BENCHMARKS.md, so every figure in that file comes from the command, never from a hand edit.

Measurements that need a peak RSS run in a fresh interpreter::

    m = measure("bench.bench_bw:setup_ours", {"n": 10**5, "k": 12}, repeats=5)

The child imports ``module:function``, calls it with the keyword arguments (untimed setup:
data generation, model initialisation) and gets back a zero-argument callable; it calls that
``warmup`` times untimed (e.g. numba compilation), then ``repeats`` times timed, and reports
the per-run wall times, its own peak RSS (``ru_maxrss`` of the whole child, setup included)
and the callable's last return value when it is a JSON-serialisable dict.
"""

from __future__ import annotations

import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import import_module, metadata
from pathlib import Path

__all__ = ["Section", "Measurement", "Timing", "time_callable", "measure", "machine_info",
           "md_table", "fmt", "write_benchmarks", "load_average", "REPO"]

REPO = Path(__file__).resolve().parents[1]


@dataclass
class Section:
    """One part of BENCHMARKS.md: a title and a markdown body. ``order`` sorts sections."""

    title: str
    body: str
    order: int = 50
    seconds: float = 0.0  # wall time the bench took (filled in by run_all)


@dataclass
class Timing:
    """Wall times in seconds of repeated runs."""

    runs: list[float]

    @property
    def median(self) -> float:
        return statistics.median(self.runs)

    @property
    def min(self) -> float:
        return min(self.runs)

    @property
    def max(self) -> float:
        return max(self.runs)


@dataclass
class Measurement(Timing):
    """Timing of a subprocess measurement plus the child's peak RSS (MiB) and info dict."""

    peak_rss_mib: float = 0.0
    info: dict = field(default_factory=dict)


def time_callable(fn: Callable[[], object], repeats: int = 5, warmup: int = 1) -> Timing:
    """Median-able wall times (s) of ``repeats`` calls after ``warmup`` untimed ones."""
    for _ in range(warmup):
        fn()
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        runs.append(time.perf_counter() - t0)
    return Timing(runs)


def _peak_rss_mib() -> float:
    # Linux reports ru_maxrss in KiB.
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def measure(target: str, kwargs: dict | None = None, repeats: int = 5, warmup: int = 1,
            timeout: float = 1800.0) -> Measurement:
    """Run ``target`` (``"module:function"``, a setup returning a callable) in a fresh python.

    Raises RuntimeError with the child's stderr tail if it fails.
    """
    spec = json.dumps({"target": target, "kwargs": kwargs or {}, "repeats": repeats, "warmup": warmup})
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run([sys.executable, "-m", "bench.harness", spec], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"{target}{kwargs} failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    return Measurement(runs=out["runs"], peak_rss_mib=out["peak_rss_mib"], info=out.get("info") or {})


def _child(spec_json: str) -> None:
    spec = json.loads(spec_json)
    mod, fn = spec["target"].split(":")
    run = getattr(import_module(mod), fn)(**spec["kwargs"])
    res = None
    for _ in range(spec["warmup"]):
        res = run()
    runs = []
    for _ in range(spec["repeats"]):
        t0 = time.perf_counter()
        res = run()
        runs.append(time.perf_counter() - t0)
    info = res if isinstance(res, dict) else {}
    print(json.dumps({"runs": runs, "peak_rss_mib": _peak_rss_mib(), "info": info}))


# --------------------------------------------------------------------------------------------
# Machine description
# --------------------------------------------------------------------------------------------
_LIBS = ("numpy", "scipy", "numba", "llvmlite", "polars", "pyarrow", "scikit-learn", "hmmlearn",
         "mcap", "statemerge")


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _mem_total_gib() -> float | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return int(line.split()[1]) / 1024**2
    except OSError:
        pass
    return None


def machine_info() -> dict[str, str]:
    """CPU, cores, memory, OS, python and library versions, BLAS (name, threads)."""
    info = {
        "CPU": _cpu_model(),
        "logical cores (os.cpu_count)": str(os.cpu_count()),
        "cores usable by this process": str(len(os.sched_getaffinity(0))) if hasattr(os, "sched_getaffinity")
        else "?",
    }
    mem = _mem_total_gib()
    if mem is not None:
        info["memory"] = f"{mem:.1f} GiB"
    info["OS"] = f"{platform.system()} {platform.release()}"
    info["python"] = platform.python_version()
    for lib in _LIBS:
        try:
            info[lib] = metadata.version(lib)
        except metadata.PackageNotFoundError:
            info[lib] = "not installed"
    try:
        import numpy  # noqa: F401  (loads BLAS so threadpoolctl can see it)
        from threadpoolctl import threadpool_info

        blas = [f"{d.get('internal_api')} {d.get('version')} ({d.get('num_threads')} threads)"
                for d in threadpool_info() if d.get("user_api") == "blas"]
        if blas:
            info["BLAS"] = "; ".join(blas)
    except Exception:  # threadpoolctl missing or failing: the BLAS line is optional
        pass
    try:
        import numba

        info["numba threads"] = str(numba.config.NUMBA_NUM_THREADS)
    except Exception:
        pass
    return info


# --------------------------------------------------------------------------------------------
# Markdown
# --------------------------------------------------------------------------------------------
def fmt(x: float, digits: int = 3) -> str:
    """A number with ``digits`` significant digits (scientific outside 1e-3..1e6)."""
    if x is None:
        return "-"
    if x == 0 or (1e-3 <= abs(x) < 1e6):
        return f"{x:.{digits}g}" if abs(x) < 10 ** digits else f"{x:.0f}"
    return f"{x:.{digits - 1}e}"


def md_table(headers: list[str], rows: list[list[object]]) -> str:
    """A GitHub markdown table."""
    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    for r in rows:
        out.append("| " + " | ".join(str(c) for c in r) + " |")
    return "\n".join(out)


def load_average() -> str:
    """The 1/5/15-minute load averages (other processes on a shared machine slow every figure)."""
    try:
        return " / ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "?"


def write_benchmarks(sections: list[Section], path: Path, command: str, total_seconds: float,
                     quick: bool, extra: dict[str, str] | None = None) -> str:
    """Rewrite ``path`` from the sections (``extra`` rows go into the machine table); returns the text."""
    mi = machine_info()
    mi.update(extra or {})
    mi["load average 1/5/15 min, at the end"] = load_average()
    parts = [
        "# Benchmarks",
        "",
        f"Generated by `{command}` on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} "
        f"in {total_seconds:.0f} s{' (quick mode: fewer sizes, not the reference figures)' if quick else ''}. "
        "Do not edit by hand: every figure below is regenerated by that command.",
        "",
        "Times are medians of the stated number of runs; peak RSS is the `ru_maxrss` of a fresh "
        "subprocess that did the setup and all runs of that measurement (so it includes the "
        "interpreter, imports and the input data); ratios are against baselines measured in the "
        "same run on the same machine.",
        "",
        "## Machine",
        "",
        md_table(["", ""], [[k, v] for k, v in mi.items()]),
        "",
    ]
    for s in sorted(sections, key=lambda s: (s.order, s.title)):
        parts += [f"## {s.title}", "", s.body.strip(), "", f"_Bench wall time: {s.seconds:.0f} s._", ""]
    text = "\n".join(parts)
    Path(path).write_text(text)
    return text


if __name__ == "__main__":
    _child(sys.argv[1])
