"""Digest of every experiment's artifacts by (experiment, node, coordinates), for before/after comparisons.

    python tools/artifact_digest.py [--store DIR] [--experiments a,b] > digest.json
    python tools/artifact_digest.py --compare before.json after.json

Cache keys change whenever code changes; this names each artifact by where it sits in its experiment
instead, and records the sha256 of each output file, so two code versions can be compared for
byte-identical results. Artifacts missing from the store are listed as missing.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def digest(store_dir: str | None, experiments: list[str] | None) -> dict[str, Any]:
    from statemerge.pipeline.config import build_plan, load_config
    from statemerge.pipeline.execute import load_registry
    from statemerge.pipeline.store import ArtifactStore

    cfg = load_config()
    load_registry(cfg.registry)
    store = ArtifactStore(store_dir or cfg.store)
    out: dict[str, Any] = {}
    for exp in experiments or sorted(cfg.experiments):
        plan = build_plan(cfg, exp)
        for inst in plan.instances:
            name = f"{exp}:{inst.label}"
            art = store.get(inst.stage.name, inst.key)
            out[name] = None if art is None else {o: f["sha256"] for o, f in sorted(art.manifest["files"].items())}
    return out


def compare(a: dict[str, Any], b: dict[str, Any]) -> int:
    same = diff = 0
    for name in sorted(set(a) | set(b)):
        x, y = a.get(name), b.get(name)
        if x is None or y is None:
            print(f"missing  {name}: {'before' if x is None else 'after'}")
            continue
        for out in sorted(set(x) | set(y)):
            if x.get(out) == y.get(out):
                same += 1
            else:
                diff += 1
                print(f"differs  {name} {out}")
    print(f"{same} files identical, {diff} differ")
    return 1 if diff else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--store")
    ap.add_argument("--experiments")
    ap.add_argument("--compare", nargs=2, metavar=("BEFORE", "AFTER"))
    args = ap.parse_args()
    if args.compare:
        return compare(*(json.loads(Path(p).read_text()) for p in args.compare))
    exps = args.experiments.split(",") if args.experiments else None
    json.dump(digest(args.store, exps), sys.stdout, indent=1, sort_keys=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
