"""The content-addressed artifact store (a local directory; object stores in :mod:`.objectstore`).

Layout under the root (default ``./artifacts``)::

    <stage>/<key>/manifest.json      the manifest, written last
    <stage>/<key>/<output><suffix>   one file per declared output
    .tmp/<key>.<pid>.<rand>/          an artifact being written (never served)
    .locks/<key>.lock                 flock: exclusive while a key is computed or replaced,
                                      shared while a reader loads it

An artifact is written into ``.tmp`` and published by one ``rename`` of the whole
directory, so a process killed mid-stage leaves at most a stray temp directory,
never a half-written artifact at its final path. The manifest lists every file with
its size and sha256. Looking an artifact up (:meth:`ArtifactStore.get`) checks that the
manifest parses and every file has the recorded size (a ``stat`` each); loading an input
(:func:`read_verified`) also re-hashes the bytes it reads, so a file changed in place is
named as corrupt instead of being served; :meth:`ArtifactStore.verify` re-hashes on demand
(``pipeline verify``).

Concurrency: a per-key ``flock`` makes concurrent runs compute each key once (the loser
of the race waits, then finds the artifact published and reuses it). Replacing an
artifact (``--force``) happens under the exclusive lock and swaps the directory by two
renames; readers load inputs under the shared lock, so a forced rerun never deletes an
artifact another run is reading (defect D7).

:func:`open_store` maps a store spec to a backend: a path or ``file://`` URL is this
local store; ``s3://bucket/prefix`` (or any other fsspec URL) is an
:class:`~statemerge.pipeline.objectstore.ObjectStore`.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
import shutil
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from statemerge.pipeline.errors import StoreError

__all__ = ["ArtifactStore", "Artifact", "Store", "STORE_ENV", "open_store", "is_url", "RemotePath",
           "read_verified", "CorruptArtifact", "write_hook"]

STORE_ENV = "STATEMERGE_STORE"
MANIFEST = "manifest.json"


class CorruptArtifact(StoreError):
    """A published artifact's bytes no longer match its manifest."""


class RemotePath(str):
    """A location in an object store (a URL); ``/`` joins like a path."""

    def __truediv__(self, other: str) -> RemotePath:
        return RemotePath(self.rstrip("/") + "/" + str(other))

    @property
    def name(self) -> str:
        return self.rstrip("/").rsplit("/", 1)[-1]


@dataclass(frozen=True)
class Artifact:
    """A published artifact: its location, parsed manifest and the store that holds it."""

    path: Path | RemotePath
    manifest: dict[str, Any]
    store: Store | None = field(default=None, compare=False, repr=False)

    @property
    def key(self) -> str:
        return self.manifest["key"]

    @property
    def stage(self) -> str:
        return self.manifest["stage"]

    @property
    def publish_id(self) -> str:
        """A token unique to the publish that wrote this artifact (changes when it is replaced)."""
        return str(self.manifest.get("publish_id", self.manifest.get("created", "")))

    def info(self, output: str) -> dict[str, Any]:
        try:
            return self.manifest["files"][output]
        except KeyError:
            raise StoreError(f"artifact {self.key[:12]} ({self.stage}) has no output '{output}'") from None

    def file(self, output: str) -> Path:
        """A local path holding the output's bytes (an object store downloads it to its cache)."""
        info = self.info(output)
        if self.store is not None and not isinstance(self.path, Path):
            return self.store.local_copy(self, output)
        return Path(self.path) / info["name"]


class Store(Protocol):
    """What the runner, executors and CLI need from a store backend."""

    root: Any

    @property
    def url(self) -> str: ...

    def get(self, stage: str, key: str) -> Artifact | None: ...

    def exists(self, stage: str, key: str) -> bool: ...

    def raw(self, stage: str, key: str) -> Artifact | None: ...

    def verify(self, art: Artifact) -> list[str]: ...

    def iter_artifacts(self, broken: bool = False) -> Iterator[Artifact]: ...

    def find(self, prefix: str) -> list[Artifact]: ...

    def lock(self, key: str) -> contextlib.AbstractContextManager[None]: ...

    def read_lock(self, key: str) -> contextlib.AbstractContextManager[None]: ...

    def publish(self, stage: str, key: str, files: dict[str, tuple[str, bytes, dict[str, Any]]],
                manifest: dict[str, Any], replace: Artifact | None = None) -> Artifact: ...

    def remove(self, art: Artifact) -> None: ...

    def read_bytes(self, art: Artifact, output: str) -> bytes: ...

    def local_copy(self, art: Artifact, output: str) -> Path: ...

    def clean_tmp(self, older_than_s: float = 0.0) -> int: ...


def is_url(spec: str | os.PathLike[str]) -> bool:
    s = str(spec)
    return "://" in s and not s.startswith("file://")


def open_store(spec: str | os.PathLike[str]) -> Store:
    """The store for a path, ``file://`` URL or fsspec URL (``s3://bucket/prefix``)."""
    s = str(spec)
    if s.startswith("file://"):
        return ArtifactStore(s[len("file://"):] or "/")
    if is_url(s):
        from statemerge.pipeline.objectstore import ObjectStore

        return ObjectStore(s)
    return ArtifactStore(s)


#: Test and fault-injection hook: called with (path, data) before each file of an artifact is
#: written; it may raise OSError (e.g. ENOSPC) to simulate a full disk or an I/O error.
write_hook: Callable[[str, bytes], None] | None = None


def _fault_from_env() -> None:
    """Fault injection for the reliability suites, from ``STATEMERGE_FAULT=KIND:N``.

    KIND ``enospc``, ``eio`` or ``edquot``: every file write from the N-th on fails with that
    error (a full disk, an I/O error, a quota); ``stall``: the N-th write blocks for an hour
    (a process to kill mid-publish). Counts are per process.
    """
    spec = os.environ.get("STATEMERGE_FAULT")
    if not spec:
        return
    kind, _, n = spec.partition(":")
    code = {"enospc": errno.ENOSPC, "eio": errno.EIO, "edquot": errno.EDQUOT}.get(kind)
    if code is None and kind != "stall":
        return
    count = [0]
    limit = int(n or 1)

    def hook(path: str, data: bytes) -> None:
        count[0] += 1
        if count[0] < limit:
            return
        if code is None:
            if count[0] == limit:
                time.sleep(3600)
            return
        raise OSError(code, os.strerror(code), path)

    global write_hook
    write_hook = hook


_fault_from_env()


def store_write_error(store: str, stage: str, key: str, exc: OSError) -> StoreError:
    """The one-line error for a failed artifact write (full disk, I/O error, permissions)."""
    what = os.strerror(exc.errno) if exc.errno else str(exc)
    hint = {errno.ENOSPC: "free some space", errno.EDQUOT: "raise the quota or free some space"}.get(
        exc.errno or 0, "check the store")
    return StoreError(f"store {store}: cannot write artifact {stage}/{key[:12]}: {what} "
                      f"(errno {exc.errno}); nothing was published, {hint} and rerun")


def read_verified(store: Store, art: Artifact, output: str) -> bytes:
    """The output's bytes, checked against the manifest's size and sha256."""
    info = art.info(output)
    data = store.read_bytes(art, output)
    if len(data) != info["bytes"] or hashlib.sha256(data).hexdigest() != info["sha256"]:
        raise CorruptArtifact(
            f"artifact {art.stage}/{art.key[:12]} ({art.manifest.get('label', '?')}) output '{output}' is corrupt "
            f"in {store.url}: its bytes no longer match the manifest's sha256; run `pipeline verify --remove` "
            f"and rerun")
    return data


def _problems(art: Artifact, read: Callable[[str], bytes]) -> list[str]:
    bad = []
    for out, info in sorted(art.manifest.get("files", {}).items()):
        try:
            data = read(out)
        except (OSError, StoreError):
            bad.append(f"{out}: file missing")
            continue
        if len(data) != info.get("bytes"):
            bad.append(f"{out}: size {len(data)} != {info.get('bytes')}")
        elif hashlib.sha256(data).hexdigest() != info.get("sha256"):
            bad.append(f"{out}: sha256 mismatch")
    return bad


class ArtifactStore:
    """A directory of artifacts keyed by content hash (see module docstring)."""

    def __init__(self, root: str | os.PathLike[str], durable: bool | None = None) -> None:
        self.root = Path(root).resolve()
        # fsync is only needed against power loss (a killed process loses no page-cache
        # writes, and a torn file fails the size check on read); off by default for speed.
        self.durable = os.environ.get("STATEMERGE_FSYNC") == "1" if durable is None else durable

    @property
    def url(self) -> str:
        return str(self.root)

    # -- paths
    def path_for(self, stage: str, key: str) -> Path:
        return self.root / stage / key

    def _lock_path(self, key: str) -> Path:
        return self.root / ".locks" / f"{key}.lock"

    # -- reading
    def raw(self, stage: str, key: str) -> Artifact | None:
        """The artifact whose manifest parses, without checking its files."""
        path = self.path_for(stage, key)
        try:
            manifest = json.loads((path / MANIFEST).read_text())
        except (OSError, ValueError):
            return None
        if not isinstance(manifest, dict) or manifest.get("key") != key or not isinstance(manifest.get("files"), dict):
            return None
        return Artifact(path, manifest, self)

    def get(self, stage: str, key: str) -> Artifact | None:
        """The published artifact, or None if absent or incomplete (a file missing or of the wrong size)."""
        art = self.raw(stage, key)
        if art is None:
            return None
        for info in art.manifest["files"].values():
            try:
                if (art.path / info["name"]).stat().st_size != info["bytes"]:
                    return None
            except (OSError, KeyError, TypeError):
                return None
        return art

    def exists(self, stage: str, key: str) -> bool:
        return self.get(stage, key) is not None

    def read_bytes(self, art: Artifact, output: str) -> bytes:
        return (Path(art.path) / art.info(output)["name"]).read_bytes()

    def local_copy(self, art: Artifact, output: str) -> Path:
        return Path(art.path) / art.info(output)["name"]

    def verify(self, art: Artifact) -> list[str]:
        """Problems found by re-hashing every file (empty list: intact)."""
        return _problems(art, lambda out: self.read_bytes(art, out))

    def iter_artifacts(self, broken: bool = False) -> Iterator[Artifact]:
        """Published artifacts; ``broken=True`` also yields those whose files fail the size check."""
        if not self.root.is_dir():
            return
        for stage_dir in sorted(self.root.iterdir()):
            if stage_dir.name.startswith(".") or not stage_dir.is_dir():
                continue
            for d in sorted(stage_dir.iterdir()):
                art = self.raw(stage_dir.name, d.name) if broken else self.get(stage_dir.name, d.name)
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

    # -- locking
    @contextlib.contextmanager
    def _flock(self, key: str, mode: int) -> Iterator[None]:
        lp = self._lock_path(key)
        try:
            lp.parent.mkdir(parents=True, exist_ok=True)
            fh = open(lp, "a+")
        except OSError as exc:
            raise StoreError(f"store {self.root}: cannot open lock file {lp}: {exc.strerror}") from None
        with fh:
            fcntl.flock(fh.fileno(), mode)
            try:
                yield
            finally:
                fcntl.flock(fh.fileno(), fcntl.LOCK_UN)

    def lock(self, key: str) -> contextlib.AbstractContextManager[None]:
        """Exclusive per-key lock across processes (released by the kernel if we die)."""
        return self._flock(key, fcntl.LOCK_EX)

    def read_lock(self, key: str) -> contextlib.AbstractContextManager[None]:
        """Shared per-key lock: held while loading an artifact, so it is not replaced mid-read."""
        return self._flock(key, fcntl.LOCK_SH)

    # -- writing
    def publish(self, stage: str, key: str, files: dict[str, tuple[str, bytes, dict[str, Any]]],
                manifest: dict[str, Any], replace: Artifact | None = None) -> Artifact:
        """Write files + manifest into a temp dir, then rename it into place atomically.

        files: output name -> (file name, bytes, extra manifest info). ``replace``: the
        artifact to supersede (``--force``; the caller holds the key's exclusive lock).
        A write error (full disk, I/O error) raises :class:`StoreError` and publishes nothing.
        """
        tmp_root = self.root / ".tmp"
        tmp = tmp_root / f"{key}.{os.getpid()}.{uuid.uuid4().hex[:8]}"
        try:
            tmp_root.mkdir(parents=True, exist_ok=True)
            tmp.mkdir()
            finfo: dict[str, Any] = {}
            for out, (fname, data, extra) in files.items():
                self._write(tmp / fname, data)
                finfo[out] = {"name": fname, "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest(),
                              **extra}
            manifest = {**manifest, "key": key, "stage": stage, "files": finfo, "publish_id": uuid.uuid4().hex}
            self._write(tmp / MANIFEST, json.dumps(manifest, indent=1, sort_keys=True, default=str).encode())
            final = self.path_for(stage, key)
            final.parent.mkdir(parents=True, exist_ok=True)
            if final.exists():
                current = self.get(stage, key)
                if current is not None and (replace is None or current.publish_id != replace.publish_id):
                    shutil.rmtree(tmp, ignore_errors=True)  # someone else published it meanwhile
                    return current
                # the artifact being replaced, or a corrupt leftover (e.g. edited by hand): move it aside
                self._discard(final)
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
        except OSError as exc:
            shutil.rmtree(tmp, ignore_errors=True)
            raise store_write_error(str(self.root), stage, key, exc) from exc
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return Artifact(final, manifest, self)

    def _write(self, path: Path, data: bytes) -> None:
        if write_hook is not None:
            write_hook(str(path), data)
        with open(path, "wb") as fh:
            fh.write(data)
            if self.durable:
                fh.flush()
                os.fsync(fh.fileno())

    def _discard(self, path: Path) -> None:
        # rename first so a concurrent lock-free reader never sees a half-deleted artifact as valid
        doomed = self.root / ".tmp" / f"rm.{path.name}.{uuid.uuid4().hex[:8]}"
        doomed.parent.mkdir(parents=True, exist_ok=True)
        os.rename(path, doomed)
        shutil.rmtree(doomed, ignore_errors=True)

    def remove(self, art: Artifact) -> None:
        """Delete an artifact, under its exclusive lock (waits for readers holding the shared lock)."""
        with self.lock(art.key):
            if Path(art.path).exists():
                self._discard(Path(art.path))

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
            try:
                old = now - d.stat().st_mtime >= older_than_s
            except OSError:
                continue
            if not alive and old:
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
