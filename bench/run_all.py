"""Run every ``bench/bench_*.py`` and rewrite BENCHMARKS.md.

Usage (from the repository root; this is what ``make bench`` runs)::

    python -m bench.run_all                # full sizes, writes BENCHMARKS.md
    python -m bench.run_all --quick        # small sizes (smoke test), writes bench/last_run.md
    python -m bench.run_all --only bw,filter --out /tmp/B.md

Only a full run of every bench writes BENCHMARKS.md by default, so that the file never mixes
figures of different runs; ``--quick`` or ``--only`` default to ``bench/last_run.md``.

Each module exposes ``run(quick: bool) -> Section | list[Section]``.  A bench that raises
still gets a section (with the error), and the command exits 1 after writing the file.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
import time
import traceback
from pathlib import Path

from bench.harness import REPO, Section, load_average, write_benchmarks


def discover() -> list[str]:
    """Names of the bench modules (``bench_<name>``), sorted."""
    pkg = Path(__file__).resolve().parent
    return sorted(m.name for m in pkgutil.iter_modules([str(pkg)]) if m.name.startswith("bench_"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.run_all", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, for a smoke test")
    ap.add_argument("--only", default="", help="comma-separated bench names, e.g. bw,filter")
    ap.add_argument("--out", default=None,
                    help="output markdown file (default: BENCHMARKS.md for a full run, else bench/last_run.md)")
    args = ap.parse_args(argv)
    names = discover()
    if args.only:
        want = {f"bench_{n.strip().removeprefix('bench_')}" for n in args.only.split(",") if n.strip()}
        unknown = want - set(names)
        if unknown:
            print(f"unknown bench(es): {', '.join(sorted(unknown))}; have {', '.join(names)}", file=sys.stderr)
            return 2
        names = [n for n in names if n in want]
    if args.out is None:
        args.out = str(REPO / ("bench/last_run.md" if (args.quick or args.only) else "BENCHMARKS.md"))
    sections: list[Section] = []
    load_start = load_average()
    failed = False
    t_all = time.perf_counter()
    for name in names:
        t0 = time.perf_counter()
        print(f"[bench] {name} ...", file=sys.stderr, flush=True)
        try:
            out = importlib.import_module(f"bench.{name}").run(quick=args.quick)
            got = out if isinstance(out, list) else [out]
        except Exception:
            failed = True
            got = [Section(title=f"{name}: FAILED", body="```\n" + traceback.format_exc()[-4000:] + "\n```",
                           order=99)]
        dt = time.perf_counter() - t0
        for s in got:
            s.seconds = dt / len(got)
        sections += got
        print(f"[bench] {name} done in {dt:.0f} s", file=sys.stderr, flush=True)
    cmd = "python -m bench.run_all" + (" --quick" if args.quick else "") + (f" --only {args.only}" if args.only else "")
    write_benchmarks(sections, Path(args.out), cmd, time.perf_counter() - t_all, args.quick,
                     extra={"load average 1/5/15 min, at the start": load_start})
    print(f"[bench] wrote {args.out}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
