"""Code versions for cache keys: a stage's module plus every project module it imports.

DVC #1577 and Hamilton #1242 keyed only the function itself, so editing a helper
module silently served stale results.  Here the version of a stage is the hash of
the source of its module and of the transitive closure of the project modules it
imports (found statically from the AST, so an import inside a function counts too),
plus the versions of the numeric libraries.  The framework's own modules
(``statemerge.pipeline``) are left out: their on-disk format is versioned by
``STORE_FORMAT`` instead, so a CLI tweak does not invalidate every artifact.
"""

from __future__ import annotations

import ast
import hashlib
import importlib.machinery
import importlib.metadata
import importlib.util
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Iterable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

__all__ = ["code_version", "module_closure", "library_versions", "STORE_FORMAT", "KernelCache", "kernel_cache",
           "configure_kernel_cache", "configured_kernel_cache", "KERNEL_CACHE_ENV"]

STORE_FORMAT = "statemerge-store-1"
_FRAMEWORK = "statemerge.pipeline"
_LIBRARIES = ("numpy", "scipy", "polars", "pyarrow", "scikit-learn", "mcap", "mcap-ros2-support", "numba",
              "matplotlib")


@lru_cache(maxsize=1)
def library_versions() -> dict[str, str]:
    """Installed versions of the numeric libraries that can change results."""
    out = {"python": ".".join(map(str, sys.version_info[:3]))}
    for lib in _LIBRARIES:
        try:
            out[lib] = importlib.metadata.version(lib)
        except importlib.metadata.PackageNotFoundError:
            pass
    return out


def _is_project(name: str, roots: tuple[str, ...]) -> bool:
    return any(name == r or name.startswith(r + ".") for r in roots) and not (
        name == _FRAMEWORK or name.startswith(_FRAMEWORK + "."))


def _origin(name: str) -> str | None:
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError, AttributeError):
        return None
    if spec is None or not spec.origin or spec.origin in ("built-in", "frozen"):
        return None
    return spec.origin


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _runtime_nodes(tree: ast.AST) -> list[ast.AST]:
    """Every node of ``tree`` except the bodies of ``if TYPE_CHECKING:`` blocks, which never run: a
    package's lazy re-exports (``statemerge.algorithms``) name every module there for type checkers only."""
    out: list[ast.AST] = []
    todo = [tree]
    while todo:
        node = todo.pop()
        out.append(node)
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            todo.extend(node.orelse)
            continue
        for fld in _STATEMENT_LISTS:  # imports are statements: expressions need no visit
            children = getattr(node, fld, None)
            if isinstance(children, list):
                todo.extend(children)
    return out


_STATEMENT_LISTS = ("body", "orelse", "finalbody", "handlers", "cases")
_imports_cache: dict[tuple[str, str, bool, int, int], frozenset[str]] = {}


def _imports_of(path: str, modname: str, is_pkg: bool) -> frozenset[str]:
    """The modules ``modname`` (source at ``path``) imports when it runs, with their parent packages."""
    st = os.stat(path)
    ck = (path, modname, is_pkg, st.st_mtime_ns, st.st_size)
    if ck not in _imports_cache:
        _imports_cache[ck] = _parse_imports(path, modname, is_pkg)
    return _imports_cache[ck]


def _parse_imports(path: str, modname: str, is_pkg: bool) -> frozenset[str]:
    with open(path, "rb") as fh:
        tree = ast.parse(fh.read(), filename=path)
    found: set[str] = set()
    package = modname if is_pkg else modname.rpartition(".")[0]
    for node in _runtime_nodes(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                found.add(alias.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1] if node.level > 1 else base
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            found.add(mod)
            for alias in node.names:  # `from pkg import submodule`
                found.add(f"{mod}.{alias.name}")
    # importing a.b.c also executes a and a.b
    with_parents = set()
    for name in found:
        parts = name.split(".")
        for i in range(1, len(parts) + 1):
            with_parents.add(".".join(parts[:i]))
    return frozenset(with_parents)


def module_closure(modname: str, roots: tuple[str, ...] = ("statemerge",)) -> dict[str, str]:
    """Map of project module name -> source path for ``modname`` and all it imports."""
    seen: dict[str, str] = {}
    todo = [modname]
    while todo:
        name = todo.pop()
        if name in seen or not (_is_project(name, roots) or name == modname):
            continue
        path = _origin(name)
        if path is None or not path.endswith(".py"):
            continue
        seen[name] = path
        is_pkg = path.endswith("__init__.py")
        todo.extend(sorted(_imports_of(path, name, is_pkg)))
    return seen


def code_version(modname: str, roots: tuple[str, ...] = ("statemerge",)) -> tuple[str, list[str]]:
    """(hex digest, sorted module names) for a stage module and its project imports."""
    closure = module_closure(modname, roots)
    h = hashlib.sha256(STORE_FORMAT.encode())
    for name in sorted(closure):
        with open(closure[name], "rb") as fh:
            h.update(name.encode() + b"\0" + hashlib.sha256(fh.read()).digest())
    for lib, ver in sorted(library_versions().items()):
        h.update(f"{lib}={ver};".encode())
    return h.hexdigest(), sorted(closure)


# ---------------------------------------------------------------- the compiled-kernel cache (numba)
#
# numba's own on-disk cache (``@njit(cache=True)``) checks only the timestamp and size of the file
# that defines a function: a kernel compiled against a helper in another module is served stale
# after the helper is edited (issue 9, D8: ``_find`` in algorithms/smtc.py, used by smtc_fast.py).
# So the cache is given a folder per code version: named by a hash of the source of every project
# module that uses numba and of every project module those import, plus the library versions.
# Any edit there starts an empty folder (one cold compile); an edit elsewhere keeps the kernels.

KERNEL_CACHE_ENV = "STATEMERGE_KERNEL_CACHE"
_KERNEL_KEEP_DAYS = 30


@dataclass(frozen=True)
class KernelCache:
    """Where numba caches compiled kernels for the current code."""

    path: Path                   # the folder (NUMBA_CACHE_DIR)
    modules: tuple[str, ...]     # the project modules that use numba
    cold: bool                   # nothing was compiled into it yet: the first run compiles


_configured: KernelCache | None = None


def _static_origin(name: str) -> str | None:
    """Source path of module ``name`` found without importing it or its packages (unlike find_spec,
    which imports the parents, and so numba, before the cache folder is chosen)."""
    parts = name.split(".")
    try:
        top = sys.modules.get(parts[0])
        spec = top.__spec__ if top is not None and top.__spec__ is not None else importlib.util.find_spec(parts[0])
        for i in range(1, len(parts)):
            if spec is None or not spec.submodule_search_locations:
                return None
            spec = importlib.machinery.PathFinder.find_spec(".".join(parts[: i + 1]),
                                                            list(spec.submodule_search_locations))
    except (ImportError, ValueError, AttributeError):
        return None
    if spec is None or not spec.origin or not spec.origin.endswith(".py"):
        return None
    return spec.origin


def _import_graph(modnames: Iterable[str]) -> dict[str, tuple[str, frozenset[str]]]:
    """Project module -> (source path, project modules it imports), for ``modnames`` and all they import."""
    graph: dict[str, tuple[str, frozenset[str]]] = {}
    todo = [(m, ("statemerge", m.split(".")[0])) for m in modnames]
    while todo:
        name, roots = todo.pop()
        if name in graph:
            continue
        path = _static_origin(name)
        if path is None:
            continue
        imports = _imports_of(path, name, path.endswith("__init__.py"))
        graph[name] = (path, imports)
        todo.extend((m, roots) for m in sorted(imports) if _is_project(m, roots) and m not in graph)
    return graph


def kernel_cache(stage_modules: Iterable[str], root: Path | None = None) -> KernelCache:
    """The compiled-kernel folder for the stage modules' current code (not created here)."""
    graph = _import_graph(stage_modules)
    uses = sorted(n for n, (_, imps) in graph.items() if any(i == "numba" or i.startswith("numba.") for i in imps))
    covered: set[str] = set()
    todo = list(uses)
    while todo:
        n = todo.pop()
        if n in covered or n not in graph:
            continue
        covered.add(n)
        todo.extend(graph[n][1])
    h = hashlib.sha256(b"statemerge-kernels-1")
    for name in sorted(covered):
        with open(graph[name][0], "rb") as fh:
            h.update(name.encode() + b"\0" + hashlib.sha256(fh.read()).digest())
    versions = dict(library_versions())
    try:
        versions["llvmlite"] = importlib.metadata.version("llvmlite")
    except importlib.metadata.PackageNotFoundError:
        pass
    for lib, ver in sorted(versions.items()):
        h.update(f"{lib}={ver};".encode())
    folder = (root or kernel_cache_root()) / h.hexdigest()[:20]
    cold = not (folder.is_dir() and any(folder.rglob("*.nbi")))
    return KernelCache(folder, tuple(uses), cold)


def kernel_cache_root() -> Path:
    """``$STATEMERGE_KERNEL_CACHE``, else ``$XDG_CACHE_HOME/statemerge/kernels`` (``~/.cache/...``)."""
    env = os.environ.get(KERNEL_CACHE_ENV)
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "statemerge" / "kernels"


def configure_kernel_cache(stage_modules: Iterable[str]) -> KernelCache | None:
    """Point numba's cache (NUMBA_CACHE_DIR) at this code version's folder, before any kernel is decorated.

    The first call of a process decides; later calls change nothing. If a project module with kernels
    was imported already (a notebook, a test module) nothing is changed either: a kernel keeps the
    cache folder it was decorated with, and moving it midway would mix folders. Returns what this
    process uses, or None if it was not chosen here.
    """
    global _configured
    if _configured is not None:
        return _configured
    kc = kernel_cache(stage_modules)
    if any(m in sys.modules for m in kc.modules):
        return None
    try:
        kc.path.mkdir(parents=True, exist_ok=True)
        os.utime(kc.path)
        if not os.access(kc.path, os.W_OK | os.X_OK):
            raise PermissionError(str(kc.path))
    except OSError:  # an unwritable cache dir would make numba fall back to __pycache__ (stale again)
        kc = kernel_cache(stage_modules, Path(tempfile.gettempdir()) / f"statemerge-kernels-{os.getuid()}")
        kc.path.mkdir(parents=True, exist_ok=True)
    os.environ["NUMBA_CACHE_DIR"] = str(kc.path)
    numba_config = sys.modules.get("numba.core.config")
    if numba_config is not None:  # numba imported already (no project kernel yet): tell it directly
        numba_config.CACHE_DIR = str(kc.path)  # type: ignore[attr-defined]
    _prune(kc.path.parent, keep=kc.path)
    _configured = kc
    return kc


def configured_kernel_cache() -> KernelCache | None:
    """What :func:`configure_kernel_cache` chose in this process (None if it was not called)."""
    return _configured


def _prune(root: Path, keep: Path) -> None:
    """Remove kernel folders of code versions unused for a month."""
    cutoff = time.time() - _KERNEL_KEEP_DAYS * 86400
    try:
        olds = [d for d in root.iterdir() if d.is_dir() and d != keep and d.stat().st_mtime < cutoff]
    except OSError:
        return
    for d in olds:
        shutil.rmtree(d, ignore_errors=True)
