"""The content-addressed artifact store.

Layout under the root (default ``./artifacts``)::

    <stage>/<key>/manifest.json      the manifest, written last
    <stage>/<key>/<output><suffix>   one file per declared output
    .tmp/<key>.<pid>.<rand>/          an artifact being written (never served)
    .locks/<key>.lock                 flock held while a key is being computed

An artifact is written into ``.tmp`` and published by one ``rename`` of the whole
directory, so a process killed mid-stage leaves at most a stray temp directory,
never a half-written artifact at its final path.  Reading an artifact checks that
its manifest parses and that every listed file exists with the recorded size.
A per-key ``flock`` makes concurrent runs on one store compute each key once: the
loser of the race waits, then finds the artifact published and reuses it.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import shutil
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from statemerge.pipeline.errors import StoreError

__all__ = ["ArtifactStore", "Artifact", "STORE_ENV"]

STORE_ENV = "STATEMERGE_STORE"
MANIFEST = "manifest.json"


@dataclass(frozen=True)
class Artifact:
    """A published artifact: its directory and parsed manifest."""

    path: Path
    manifest: dict[str, Any]

    @property
    def key(self) -> str:
        return self.manifest["key"]

    @property
    def stage(self) -> str:
        return self.manifest["stage"]

    def file(self, output: str) -> Path:
        try:
            return self.path / self.manifest["files"][output]["name"]
        except KeyError:
            raise StoreError(f"artifact {self.key[:12]} ({self.stage}) has no output '{output}'") from None


class ArtifactStore:
    """A directory of artifacts keyed by content hash (see module docstring)."""

    def __init__(self, root: str | os.PathLike[str], durable: bool | None = None) -> None:
        self.root = Path(root).resolve()
        # fsync is only needed against power loss (a killed process loses no page-cache
        # writes, and a torn file fails the size check on read); off by default for speed.
        self.durable = os.environ.get("STATEMERGE_FSYNC") == "1" if durable is None else durable

    # -- paths
    def path_for(self, stage: str, key: str) -> Path:
        return self.root / stage / key

    def _lock_path(self, key: str) -> Path:
        return self.root / ".locks" / f"{key}.lock"

    # -- reading
    def get(self, stage: str, key: str) -> Artifact | None:
        """The published artifact, or None if absent or incomplete."""
        path = self.path_for(stage, key)
        mpath = path / MANIFEST
        try:
            manifest = json.loads(mpath.read_text())
        except (FileNotFoundError, NotADirectoryError):
            return None
        except (json.JSONDecodeError, UnicodeDecodeError, OSError):
            return None
        if manifest.get("key") != key:
            return None
        for info in manifest.get("files", {}).values():
            f = path / info["name"]
            try:
                if f.stat().st_size != info["bytes"]:
                    return None
            except OSError:
                return None
        return Artifact(path, manifest)

    def exists(self, stage: str, key: str) -> bool:
        return self.get(stage, key) is not None

    def verify(self, art: Artifact) -> list[str]:
        """Problems found by re-hashing every file (empty list: intact)."""
        bad = []
        for out, info in art.manifest.get("files", {}).items():
            data = (art.path / info["name"]).read_bytes()
            if hashlib.sha256(data).hexdigest() != info["sha256"]:
                bad.append(f"{out}: sha256 mismatch")
        return bad

    def iter_artifacts(self) -> Iterator[Artifact]:
        if not self.root.is_dir():
            return
        for stage_dir in sorted(self.root.iterdir()):
            if stage_dir.name.startswith(".") or not stage_dir.is_dir():
                continue
            for d in sorted(stage_dir.iterdir()):
                art = self.get(stage_dir.name, d.name)
                if art is not None:
                    yield art

    def find(self, prefix: str) -> list[Artifact]:
        """Artifacts whose key starts with ``prefix``."""
        if not self.root.is_dir():
            return []
        out = []
        for d in sorted(self.root.glob(f"[!.]*/{prefix}*")):
            art = self.get(d.parent.name, d.name)
            if art is not None:
                out.append(art)
        return out

    # -- writing
    @contextlib.contextmanager
    def lock(self, key: str) -> Iterator[None]:
        """Exclusive per-key lock across processes (released by the kernel if we die)."""
        lp = self._lock_path(key)
        lp.parent.mkdir(parents=True, exist_ok=True)
        with open(lp, "a+") as fh:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh.fileno(), fcntl.LOCK_UN)

    def publish(self, stage: str, key: str, files: dict[str, tuple[str, bytes, dict[str, Any]]],
                manifest: dict[str, Any]) -> Artifact:
        """Write files + manifest into a temp dir, then rename it into place atomically.

        files: output name -> (file name, bytes, extra manifest info).
        """
        tmp_root = self.root / ".tmp"
        tmp_root.mkdir(parents=True, exist_ok=True)
        tmp = tmp_root / f"{key}.{os.getpid()}.{uuid.uuid4().hex[:8]}"
        tmp.mkdir()
        try:
            finfo: dict[str, Any] = {}
            for out, (fname, data, extra) in files.items():
                with open(tmp / fname, "wb") as fh:
                    fh.write(data)
                    if self.durable:
                        fh.flush()
                        os.fsync(fh.fileno())
                finfo[out] = {"name": fname, "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest(),
                              **extra}
            manifest = {**manifest, "key": key, "stage": stage, "files": finfo}
            with open(tmp / MANIFEST, "w") as fh:
                json.dump(manifest, fh, indent=1, sort_keys=True, default=str)
                if self.durable:
                    fh.flush()
                    os.fsync(fh.fileno())
            final = self.path_for(stage, key)
            final.parent.mkdir(parents=True, exist_ok=True)
            if final.exists():
                if self.get(stage, key) is not None:  # someone else published it meanwhile
                    shutil.rmtree(tmp, ignore_errors=True)
                    return self.get(stage, key)  # type: ignore[return-value]
                # a corrupt leftover at the final path (e.g. edited by hand): move it aside
                shutil.rmtree(final, ignore_errors=True)
            try:
                os.rename(tmp, final)
            except OSError:
                winner = self.get(stage, key)  # lost a race with an unlocked writer
                if winner is None:
                    raise
                shutil.rmtree(tmp, ignore_errors=True)
                return winner
            if self.durable:
                _fsync_dir(final.parent)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return Artifact(final, manifest)

    def remove(self, art: Artifact) -> None:
        # rename first so a concurrent reader never sees a half-deleted artifact as valid
        doomed = self.root / ".tmp" / f"rm.{art.key}.{uuid.uuid4().hex[:8]}"
        doomed.parent.mkdir(parents=True, exist_ok=True)
        os.rename(art.path, doomed)
        shutil.rmtree(doomed, ignore_errors=True)

    def clean_tmp(self, older_than_s: float = 0.0) -> int:
        """Remove temp dirs of dead writers. Returns how many were removed."""
        tmp_root = self.root / ".tmp"
        if not tmp_root.is_dir():
            return 0
        n = 0
        now = time.time()
        for d in tmp_root.iterdir():
            parts = d.name.split(".")
            pid = int(parts[1]) if len(parts) >= 3 and parts[1].isdigit() else None
            alive = pid is not None and _pid_alive(pid) and pid != os.getpid()
            if not alive and now - d.stat().st_mtime >= older_than_s:
                shutil.rmtree(d, ignore_errors=True)
                n += 1
        return n


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
