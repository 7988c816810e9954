"""The artifact store on an object store (``s3://bucket/prefix``, any fsspec URL), for clusters.

Object stores have no rename and no flock, so publishing works differently from the local
store (:mod:`.store`) while the key layout and the manifests stay the same::

    <prefix>/<stage>/<key>/manifest.json           written last, with a conditional put
    <prefix>/<stage>/<key>/w-<token>/<file>        the files of one publish (token unique per writer)
    <prefix>/.locks/<key>.lock                     a lease: {"owner", "host", "pid", "expires"}

**The publish protocol.**
1. The writer uploads every file under its own fresh prefix ``w-<token>/`` (a single PUT per
   file; an object is visible whole or not at all). Nothing there is served yet.
2. It then writes ``manifest.json`` (the sizes and sha256 of the files, naming them
   ``w-<token>/<file>``) with ``If-None-Match: *``: the put succeeds only if no manifest
   exists. Replacing an artifact (``--force``) puts the new manifest with ``If-Match:
   <ETag of the manifest being replaced>``.
3. A writer whose conditional put fails lost a race: it reads the winner's manifest,
   deletes its own files and reuses the winner's artifact.

**Guarantees.** A manifest exists only after all the files it names were written, and at
most one writer's manifest wins for a key (S3 evaluates the condition atomically; AWS S3
has supported ``If-None-Match`` and ``If-Match`` on PutObject since 2024, and so do MinIO and
moto). Readers fetch the manifest, then check every file's size (one LIST) and, when
loading, its sha256, exactly as for the local store; a killed writer leaves only an
unreferenced ``w-<token>/`` prefix, never a manifest, so nothing partial is ever served.
Files of a replaced artifact are not deleted at once (a reader may still be fetching
them): :meth:`ObjectStore.clean_tmp` removes unreferenced writer prefixes older than its
grace period.

**Leases** make concurrent runs compute each key once, as the local flock does: a writer
creates ``.locks/<key>.lock`` with ``If-None-Match: *``, renews it every ``lease/3`` seconds
while it computes, and deletes it when done. A lease past its expiry, or held by a dead
process on this host, is taken over. Leases are an efficiency measure only: if one is
lost (a paused writer, clocks skewed by more than the lease), a key may be computed twice,
but the conditional manifest put still lets exactly one result win.

Credentials and endpoint come from the usual AWS variables (``AWS_ACCESS_KEY_ID``,
``AWS_SECRET_ACCESS_KEY``, ``AWS_ENDPOINT_URL_S3`` or ``AWS_ENDPOINT_URL`` for MinIO, Ceph,
moto, ...). Needs the ``s3`` extra (``pip install 'statemerge[s3]'``: s3fs and fsspec).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import socket
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from statemerge.pipeline.errors import StoreError, UsageError
from statemerge.pipeline.store import (
    MANIFEST,
    Artifact,
    RemotePath,
    _pid_alive,
    _problems,
    read_verified,
    store_write_error,
)

__all__ = ["ObjectStore"]

LEASE_ENV = "STATEMERGE_LEASE_S"
CACHE_ENV = "STATEMERGE_CACHE"
_HOST = socket.gethostname()


def _filesystem(url: str) -> tuple[Any, str]:
    try:
        import fsspec
    except ImportError:
        raise UsageError(f"store '{url}' is an object-store URL, which needs the s3 extra: "
                         f"pip install 'statemerge[s3]'") from None
    protocol = url.split("://", 1)[0]
    opts: dict[str, Any] = {"skip_instance_cache": True}
    if protocol in ("s3", "s3a"):
        opts["use_listings_cache"] = False  # listings must never be stale: other writers are live
        endpoint = os.environ.get("AWS_ENDPOINT_URL_S3") or os.environ.get("AWS_ENDPOINT_URL")
        if endpoint:
            opts["endpoint_url"] = endpoint
    try:
        fs, path = fsspec.core.url_to_fs(url, **opts)
    except ImportError as exc:
        raise UsageError(f"store '{url}': {exc} (pip install 'statemerge[s3]')") from None
    except ValueError as exc:
        raise UsageError(f"store '{url}': not a usable fsspec URL ({exc})") from None
    return fs, path.rstrip("/")


class ObjectStore:
    """An artifact store on an object store (see module docstring for the protocol)."""

    def __init__(self, url: str, lease_s: float | None = None) -> None:
        self.root = RemotePath(url.rstrip("/"))
        self.fs, self.prefix = _filesystem(url)
        self.lease_s = float(os.environ.get(LEASE_ENV, "60")) if lease_s is None else lease_s
        self.cache = Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "statemerge") / "objects"

    @property
    def url(self) -> str:
        return str(self.root)

    def _p(self, *parts: str) -> str:
        return "/".join((self.prefix, *parts)) if self.prefix else "/".join(parts)

    def _call(self, what: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except (FileNotFoundError, FileExistsError):
            raise
        except PermissionError as exc:
            raise StoreError(f"store {self.url}: {what}: permission denied ({exc})") from None

    # -- reading
    def _manifest(self, stage: str, key: str) -> dict[str, Any] | None:
        try:
            manifest = json.loads(self.fs.cat_file(self._p(stage, key, MANIFEST)))
        except FileNotFoundError:
            return None
        except ValueError:
            return None
        except OSError as exc:
            raise StoreError(f"store {self.url}: cannot read {stage}/{key[:12]}/{MANIFEST}: {exc}") from None
        if not isinstance(manifest, dict) or manifest.get("key") != key or not isinstance(manifest.get("files"), dict):
            return None
        return manifest

    def raw(self, stage: str, key: str) -> Artifact | None:
        m = self._manifest(stage, key)
        return None if m is None else Artifact(self.root / stage / key, m, self)

    def _sizes(self, stage: str, key: str) -> dict[str, int]:
        base = self._p(stage, key) + "/"
        try:
            found = self.fs.find(base, detail=True)
        except FileNotFoundError:
            return {}
        return {p[len(base):]: int(v.get("size", -1)) for p, v in found.items() if p.startswith(base)}

    def get(self, stage: str, key: str) -> Artifact | None:
        art = self.raw(stage, key)
        if art is None:
            return None
        sizes = self._sizes(stage, key)
        for info in art.manifest["files"].values():
            if sizes.get(str(info.get("name"))) != info.get("bytes"):
                return None
        return art

    def exists(self, stage: str, key: str) -> bool:
        return self.get(stage, key) is not None

    def read_bytes(self, art: Artifact, output: str) -> bytes:
        data: bytes = self.fs.cat_file(self._p(art.stage, art.key, art.info(output)["name"]))
        return data

    def local_copy(self, art: Artifact, output: str) -> Path:
        """The output downloaded (and hash-checked) into the local cache: ``<sha256>/<file name>``.

        The file keeps its name (``log.mcap``), as in a local store: a stage that records its
        input's name (ingest does) then writes the same bytes whichever store it reads from.
        """
        info = art.info(output)
        dest = self.cache / str(info["sha256"]) / Path(str(info["name"])).name
        try:
            if dest.stat().st_size == info["bytes"]:
                return dest
        except OSError:
            pass
        data = read_verified(self, art, output)
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = dest.with_name(f"{dest.name}.{os.getpid()}.{uuid.uuid4().hex[:6]}.part")
        tmp.write_bytes(data)
        os.replace(tmp, dest)
        return dest

    def verify(self, art: Artifact) -> list[str]:
        return _problems(art, lambda out: self.read_bytes(art, out))

    def _stage_dirs(self) -> list[str]:
        try:
            entries = self.fs.ls(self.prefix, detail=False)
        except FileNotFoundError:
            return []
        names = [e.rstrip("/").rsplit("/", 1)[-1] for e in entries]
        return sorted(n for n in names if not n.startswith("."))

    def _keys(self, stage: str) -> list[str]:
        try:
            entries = self.fs.ls(self._p(stage), detail=False)
        except FileNotFoundError:
            return []
        return sorted(e.rstrip("/").rsplit("/", 1)[-1] for e in entries)

    def iter_artifacts(self, broken: bool = False) -> Iterator[Artifact]:
        for stage in self._stage_dirs():
            for key in self._keys(stage):
                art = self.raw(stage, key) if broken else self.get(stage, key)
                if art is not None:
                    yield art

    def find(self, prefix: str) -> list[Artifact]:
        out = []
        for stage in self._stage_dirs():
            for key in self._keys(stage):
                if key.startswith(prefix):
                    art = self.get(stage, key)
                    if art is not None:
                        out.append(art)
        return out

    # -- leases
    def _stale(self, lease: dict[str, Any]) -> bool:
        if not isinstance(lease, dict) or float(lease.get("expires", 0)) < time.time():
            return True
        pid = lease.get("pid")
        return lease.get("host") == _HOST and isinstance(pid, int) and pid != os.getpid() and not _pid_alive(pid)

    @contextlib.contextmanager
    def lock(self, key: str) -> Iterator[None]:
        """Hold the key's lease (see module docstring) while computing it."""
        path = self._p(".locks", f"{key}.lock")
        owner = uuid.uuid4().hex
        body = {"owner": owner, "host": _HOST, "pid": os.getpid(), "expires": time.time() + self.lease_s}
        delay = 0.02
        while True:
            try:
                body["expires"] = time.time() + self.lease_s
                out = self._call("taking a lease", self.fs.pipe_file, path, json.dumps(body).encode(), mode="create")
                break
            except FileExistsError:
                pass
            try:
                cur = json.loads(self.fs.cat_file(path))
            except FileNotFoundError:
                continue
            except ValueError:
                cur = {}
            if self._stale(cur):
                with contextlib.suppress(FileNotFoundError):
                    self.fs.rm_file(path)
                continue
            time.sleep(delay)
            delay = min(delay * 1.5, 0.5)
        etag = [out.get("ETag") if isinstance(out, dict) else None]
        stop = threading.Event()

        def renew() -> None:
            while not stop.wait(self.lease_s / 3):
                body["expires"] = time.time() + self.lease_s
                kw = {"IfMatch": etag[0]} if etag[0] else {}
                try:
                    res = self.fs.pipe_file(path, json.dumps(body).encode(), **kw)
                    etag[0] = res.get("ETag") if isinstance(res, dict) else None
                except Exception:  # lost the lease: the conditional manifest put still protects the key
                    return

        beat = threading.Thread(target=renew, daemon=True, name=f"lease-{key[:8]}")
        beat.start()
        try:
            yield
        finally:
            stop.set()
            beat.join(timeout=5)
            with contextlib.suppress(Exception):
                if json.loads(self.fs.cat_file(path)).get("owner") == owner:
                    self.fs.rm_file(path)

    def read_lock(self, key: str) -> contextlib.AbstractContextManager[None]:
        # readers need no lock: a manifest's files are immutable and outlive a replacement
        return contextlib.nullcontext()

    # -- writing
    def publish(self, stage: str, key: str, files: dict[str, tuple[str, bytes, dict[str, Any]]],
                manifest: dict[str, Any], replace: Artifact | None = None) -> Artifact:
        from statemerge.pipeline import store as local

        token = f"w-{uuid.uuid4().hex[:16]}"
        written: list[str] = []
        try:
            finfo: dict[str, Any] = {}
            for out, (fname, data, extra) in files.items():
                path = self._p(stage, key, token, fname)
                if local.write_hook is not None:
                    local.write_hook(path, data)
                self.fs.pipe_file(path, data)
                written.append(path)
                finfo[out] = {"name": f"{token}/{fname}", "bytes": len(data),
                              "sha256": hashlib.sha256(data).hexdigest(), **extra}
            manifest = {**manifest, "key": key, "stage": stage, "files": finfo, "publish_id": token}
            mbytes = json.dumps(manifest, indent=1, sort_keys=True, default=str).encode()
            mpath = self._p(stage, key, MANIFEST)
            if local.write_hook is not None:
                local.write_hook(mpath, mbytes)
            for _ in range(20):
                try:
                    etag = self.fs.info(mpath).get("ETag")
                except FileNotFoundError:
                    etag = None
                if etag is None:
                    try:
                        self.fs.pipe_file(mpath, mbytes, mode="create")
                        return Artifact(self.root / stage / key, manifest, self)
                    except FileExistsError:
                        continue
                current = self.get(stage, key)
                if current is not None and (replace is None or current.publish_id != replace.publish_id):
                    self._delete(written)  # lost the race: reuse the winner's artifact
                    return current
                try:  # replace (--force), or supersede an incomplete leftover manifest
                    self.fs.pipe_file(mpath, mbytes, IfMatch=etag)
                    return Artifact(self.root / stage / key, manifest, self)
                except FileNotFoundError:
                    continue
                except OSError:  # 412 Precondition Failed: someone else replaced it first
                    continue
            raise StoreError(f"store {self.url}: could not publish {stage}/{key[:12]}: the manifest kept "
                             f"changing under 20 conditional puts")
        except OSError as exc:
            self._delete(written)
            raise store_write_error(self.url, stage, key, exc) from exc
        except BaseException:
            self._delete(written)
            raise

    def _delete(self, paths: list[str]) -> None:
        for p in paths:
            with contextlib.suppress(Exception):
                self.fs.rm_file(p)

    def remove(self, art: Artifact) -> None:
        """Delete an artifact: its manifest first (so it is no longer served), then its files."""
        with contextlib.suppress(FileNotFoundError):
            self.fs.rm_file(self._p(art.stage, art.key, MANIFEST))
        with contextlib.suppress(FileNotFoundError):
            self.fs.rm(self._p(art.stage, art.key), recursive=True)

    def clean_tmp(self, older_than_s: float = 0.0) -> int:
        """Remove writer prefixes no manifest names (killed or superseded writers) and stale leases."""
        n = 0
        now = time.time()
        try:
            found = self.fs.find(self.prefix + "/", detail=True)
        except FileNotFoundError:
            return 0
        base = self.prefix + "/" if self.prefix else ""
        groups: dict[tuple[str, str], dict[str, list[tuple[str, float]]]] = {}
        for path, info in found.items():
            rel = path[len(base):].split("/")
            mtime = info.get("LastModified")
            ts = mtime.timestamp() if hasattr(mtime, "timestamp") else now
            if rel[0] == ".locks" and len(rel) == 2:
                with contextlib.suppress(Exception):
                    if now - ts >= older_than_s and self._stale(json.loads(self.fs.cat_file(path))):
                        self.fs.rm_file(path)
                        n += 1
                continue
            if len(rel) == 4 and rel[2].startswith("w-"):
                groups.setdefault((rel[0], rel[1]), {}).setdefault(rel[2], []).append((path, ts))
        for (stage, key), tokens in groups.items():
            m = self._manifest(stage, key)
            keep = set() if m is None else {str(f["name"]).split("/", 1)[0] for f in m["files"].values()}
            for token, objs in tokens.items():
                if token in keep or any(now - ts < older_than_s for _, ts in objs):
                    continue
                self._delete([p for p, _ in objs])
                n += 1
        return n
