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
import importlib.metadata
import importlib.util
import sys
from functools import lru_cache

__all__ = ["code_version", "module_closure", "library_versions", "STORE_FORMAT"]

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
        todo.extend(ast.iter_child_nodes(node))
    return out


def _imports_of(path: str, modname: str, is_pkg: bool) -> set[str]:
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
    return with_parents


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
