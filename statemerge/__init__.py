"""statemerge: probabilistic models of robots learned from execution traces by state aggregation.

The library API (learners, planners, the trace type, the belief filter, the quantizer) is importable from
here, e.g. ``from statemerge import SMTC, Trace, solve`` (see ``statemerge.algorithms`` and docs/api.md).
The pipeline lives under ``statemerge.pipeline`` (framework), ``statemerge.stages``, ``statemerge.datasets``
and ``statemerge.schemas``; the folders ``pipeline/``, ``stages/``, ``datasets/``, ``schemas/`` and
``algorithms/`` of the repository are those packages (``statemerge/<folder>`` is a symlink to each).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

if TYPE_CHECKING:  # pragma: no cover
    from statemerge.algorithms import *  # noqa: F403


def __getattr__(name: str) -> Any:
    # Resolved lazily, like statemerge.algorithms itself: `import statemerge.pipeline` stays light and the
    # pipeline's code versions do not depend on every algorithm module. importlib, not `from statemerge import
    # algorithms`: the latter asks this very hook for `algorithms` first (hasattr) and recurses in a fresh session.
    if name.startswith("__"):
        raise AttributeError(f"module 'statemerge' has no attribute {name!r}")
    algorithms = importlib.import_module("statemerge.algorithms")
    if name in algorithms.EXPORTS:
        return getattr(algorithms, name)
    raise AttributeError(f"module 'statemerge' has no attribute {name!r}")


def __dir__() -> list[str]:
    algorithms = importlib.import_module("statemerge.algorithms")
    return sorted(set(globals()) | set(algorithms.EXPORTS))
