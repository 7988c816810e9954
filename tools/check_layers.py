"""Import-layer check (run by `make lint`).

The folders are mapped onto one namespace (pipeline/ -> statemerge.pipeline, ...),
which import-linter's graph builder cannot follow, so this small AST check enforces
the same contract: a layer may import only itself and the layers below it, and the
framework (statemerge.pipeline) imports nothing else of the project. Imports inside
functions count too. Exit status 1 with one line per violation.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: highest first; each may import only itself and what is below it
LAYERS = ["stages", "datasets", "algorithms", "schemas", "pipeline"]
PACKAGE = {name: f"statemerge.{name}" for name in LAYERS}


def imported_modules(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.extend((node.lineno, a.name) for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.lineno, node.module))
    return out


def layer_of(module: str) -> str | None:
    for name, pkg in PACKAGE.items():
        if module == pkg or module.startswith(pkg + "."):
            return name
    return None


def main(root: Path = ROOT) -> int:
    bad = []
    for i, layer in enumerate(LAYERS):
        allowed = set(LAYERS[i:])
        for path in sorted((root / layer).rglob("*.py")):
            for lineno, mod in imported_modules(path):
                target = layer_of(mod)
                if mod == "statemerge.registry" or mod.startswith("statemerge.registry."):
                    target = "registry"
                if target is not None and target not in allowed:
                    bad.append(f"{path.relative_to(root)}:{lineno}: layer '{layer}' must not import '{mod}' "
                               f"(allowed: {', '.join(sorted(allowed))})")
    for line in bad:
        print(line)
    print(f"import layers: {'OK' if not bad else f'{len(bad)} violation(s)'} "
          f"({' > '.join(LAYERS)})")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
