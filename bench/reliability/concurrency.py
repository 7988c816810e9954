"""Concurrency: several ``pipeline run`` processes on one store at once, two of them with ``--force``.

The store first holds an uninterrupted run of ``smoke_bw_sga`` (one trial). Each trial then
starts, at the same moment, three readers (``--set`` of new learner parameters: 8 new keys whose
computation reads the cached ``ingest`` artifacts) and two forcers (the same, plus ``--force
ingest``: they replace the artifacts the readers are reading, the race of defect D7). It checks:
every process exits 0; each new key is computed by exactly one process ("ran"), the others
reuse it; each forced key is recomputed once when the two forcers overlap; the store then
verifies (every file's sha256) and the forced artifacts' bytes equal the originals.

    python -m bench.reliability.concurrency            # 20 trials
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from collections import Counter
from pathlib import Path

from bench.reliability.store_common import BASE_ARGS, OUT, Report, cli, corrupt_served, hashes, popen

READERS = 3
FORCERS = 2


def trial(rep: Report, store: Path, t: int, ref: dict) -> None:
    sets = ["--set", f"bw.max_iter={200 + t}", "--set", f"sga.max_iter={200 + t}"]
    base = [*BASE_ARGS[:-1], *sets, "--json", "-j", "1"]
    procs = [popen(store, *base) for _ in range(READERS)] + [popen(store, *base, "--force", "ingest")
                                                             for _ in range(FORCERS)]
    outs = [p.communicate(timeout=900) for p in procs]
    failed = [(p.returncode, o[1][-400:]) for p, o in zip(procs, outs) if p.returncode != 0]
    for _ in range(len(procs) - len(failed)):
        rep.add("process", "exit 0")
    for rc, err in failed:
        rep.add("process", f"exit {rc}", {"trial": t, "stderr": err})
    if failed:
        return
    runs = [json.loads(o[0]) for o in outs]
    ran: Counter[str] = Counter()
    forced: Counter[str] = Counter()
    for r in runs:
        for i in r["instances"]:
            if i["status"] == "ran":
                (forced if i["node"] == "ingest" else ran)[i["key"]] += 1
    new_keys = {i["key"] for r in runs for i in r["instances"] if i["node"] not in ("explore", "ingest")}
    for k in new_keys:
        n = ran.get(k, 0)
        rep.add("new key", "computed once" if n == 1 else f"computed {n} times",
                None if n == 1 else {"trial": t, "key": k[:12]})
    ingest_keys = {i["key"] for r in runs for i in r["instances"] if i["node"] == "ingest"}
    for k in ingest_keys:
        n = forced.get(k, 0)
        rep.add("forced key", "recomputed once" if n == 1 else
                ("recomputed by both forcers (they did not overlap)" if n == FORCERS else f"recomputed {n} times"),
                None if n in (1, FORCERS) else {"trial": t, "key": k[:12]})
    bad = corrupt_served(store)
    got = hashes(store)
    same = all(got.get(k) == v for k, v in ref.items())
    rep.add("store after trial", "verifies, original bytes" if not bad and same else "inconsistent",
            None if not bad and same else {"trial": t, "corrupt": bad[:5], "original_bytes": same})


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.reliability.concurrency", description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20, help="trials (default 20)")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--budget-s", type=float, default=None, help="stop starting trials after this many seconds")
    args = ap.parse_args(argv)
    rep = Report("concurrency")
    work = Path(tempfile.mkdtemp(prefix="sm-conc-"))
    try:
        store = work / "store"
        t0 = time.perf_counter()
        p = cli(store, *BASE_ARGS)
        if p.returncode != 0:
            raise RuntimeError(p.stderr[-2000:])
        ref = hashes(store)
        rep.notes.append(f"store: pipeline run {' '.join(BASE_ARGS[1:])} ({len(ref)} files, "
                         f"{time.perf_counter() - t0:.1f}s)"
                         f"; per trial {READERS} readers + {FORCERS} forcers (--force ingest), started together, -j 1")
        for t in range(1, args.n + 1):
            if args.budget_s is not None and time.perf_counter() - rep.t0 > args.budget_s:
                rep.notes.append(f"time budget of {args.budget_s:.0f}s reached after {t - 1} of {args.n} trials")
                break
            trial(rep, store, t, ref)
        rep.notes.append("D7 on the base commit: a forced run deleted the artifact other runs were about to read "
                         "(they exited 1); here forcers replace it under the key's exclusive lock and readers "
                         "hold the shared lock while reading")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    path = rep.write(args.out)
    print(f"wrote {path}")
    return 1 if rep.failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
