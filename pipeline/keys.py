"""Cache keys: the hash of (stage, code version, canonical params, input keys), and its parts.

The code version of a stage comes from :mod:`statemerge.pipeline.codeversion` (its module and
every project module it imports); an external input file or folder is keyed by a hash of its
content, as in DVC.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

from statemerge.pipeline.codeversion import STORE_FORMAT, code_version
from statemerge.pipeline.errors import ConfigError
from statemerge.pipeline.params import canonical_json
from statemerge.pipeline.stage import StageDef

__all__ = ["instance_key", "stage_code_version", "stage_modules", "hash_external"]


class _HasKeys(Protocol):
    def keys(self) -> Any: ...


_code_cache: dict[str, tuple[str, list[str]]] = {}


def stage_code_version(sd: StageDef) -> str:
    """The code version of a stage (cached per module for the life of the process)."""
    if sd.module not in _code_cache:
        roots = ("statemerge", sd.module.split(".")[0])
        _code_cache[sd.module] = code_version(sd.module, roots)
    return _code_cache[sd.module][0]


def stage_modules(sd: StageDef) -> list[str]:
    """The project modules a stage's code version covers (recorded in its manifests)."""
    stage_code_version(sd)
    return _code_cache[sd.module][1]


_file_hash_cache: dict[tuple[str, int, int], str] = {}


def hash_external(path: Path, where: str) -> str:
    """sha256 over a file, or over a folder's files (relative names + bytes), like DVC."""
    if not path.exists():
        raise ConfigError(f"{where}: input file '{path}' not found")
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    h = hashlib.sha256()
    for f in files:
        st = f.stat()
        ck = (str(f), st.st_size, st.st_mtime_ns)
        if ck not in _file_hash_cache:
            fh = hashlib.sha256()
            with open(f, "rb") as fp:
                for chunk in iter(lambda: fp.read(1 << 20), b""):
                    fh.update(chunk)
            _file_hash_cache[ck] = fh.hexdigest()
        rel = f.name if f == path else str(f.relative_to(path))
        h.update(rel.encode() + b"\0" + _file_hash_cache[ck].encode())
    return h.hexdigest()


def instance_key(stage: str, code: str, params: Mapping[str, Any], inputs: Mapping[str, _HasKeys | None]) -> str:
    """The cache key: hash of (stage, code version, canonical params, input keys)."""
    return hashlib.sha256(canonical_json({
        "format": STORE_FORMAT,
        "stage": stage,
        "code": code,
        "params": params,
        "inputs": {s: (b.keys() if b is not None else None) for s, b in inputs.items()},
    }).encode()).hexdigest()
