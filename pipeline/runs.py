"""Run records: which (experiment, --set overrides) have been run on a store, like DVC's experiment refs.

``pipeline run EXP --set ...`` records its overrides under ``<store>/.runs/``; ``pipeline gc`` keeps
every artifact that the config's experiments *or any recorded run* reach, so a ``--set`` sweep
survives a gc. ``pipeline gc --forget-runs`` drops the records first; ``pipeline runs`` lists them.
A run with no overrides needs no record: the config itself reaches it. Records are kept for stores
on a local filesystem (a store whose root is not a local path records nothing).
"""

from __future__ import annotations

import hashlib
import json
import os
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

__all__ = ["RunRecord", "record_run", "recorded_runs", "forget_run", "RUNS_DIR"]

RUNS_DIR = ".runs"


@dataclass(frozen=True)
class RunRecord:
    """One recorded (experiment, overrides) pair."""

    experiment: str
    overrides: tuple[str, ...]
    config: str
    first: str
    last: str
    path: Path

    @property
    def label(self) -> str:
        return " ".join([self.experiment, *(f"--set {o}" for o in self.overrides)])


def _record_path(store_root: Path, experiment: str, overrides: Sequence[str]) -> Path:
    ident = hashlib.sha256(json.dumps([experiment, list(overrides)]).encode()).hexdigest()[:16]
    return store_root / RUNS_DIR / f"{ident}.json"


def record_run(store_root: Path, experiment: str, overrides: Sequence[str], config: Path) -> RunRecord | None:
    """Record a run with overrides (atomically: written aside, then renamed). None if nothing to record."""
    if not overrides or not isinstance(store_root, Path):
        return None
    path = _record_path(store_root, experiment, overrides)
    now = datetime.now(UTC).isoformat(timespec="seconds")
    first = now
    old = _read(path)
    if old is not None:
        first = old.first
    doc = {"experiment": experiment, "overrides": list(overrides), "config": str(config), "first": first,
           "last": now}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}")
    tmp.write_text(json.dumps(doc, indent=1, sort_keys=True))
    os.replace(tmp, path)
    return _read(path)


def _read(path: Path) -> RunRecord | None:
    try:
        doc: dict[str, Any] = json.loads(path.read_text())
        return RunRecord(str(doc["experiment"]), tuple(str(o) for o in doc["overrides"]), str(doc.get("config", "")),
                         str(doc.get("first", "")), str(doc.get("last", "")), path)
    except (OSError, ValueError, KeyError, TypeError):
        return None


def recorded_runs(store_root: Path) -> list[RunRecord]:
    """Every readable run record of the store, oldest first."""
    if not isinstance(store_root, Path):
        return []
    folder = store_root / RUNS_DIR
    if not folder.is_dir():
        return []
    recs = [r for r in (_read(p) for p in sorted(folder.glob("*.json"))) if r is not None]
    return sorted(recs, key=lambda r: (r.first, r.label))


def forget_run(rec: RunRecord) -> None:
    rec.path.unlink(missing_ok=True)
