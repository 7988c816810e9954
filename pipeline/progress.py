"""Progress display for ``pipeline run``: a bar over instances, a line per stage run.

Uses rich when stderr is a terminal; plain lines otherwise (CI logs). Instance lines
are printed individually for small runs and folded into a per-node summary for sweeps.
"""

from __future__ import annotations

import sys
import time
from collections import defaultdict
from typing import Any

__all__ = ["Progress"]

_PER_LINE_LIMIT = 40


class Progress:
    def __init__(self, enabled: bool = True) -> None:
        self.enabled = enabled
        self._bar: Any = None
        self._task: Any = None
        self._per_node: dict[str, dict[str, Any]] = defaultdict(lambda: {"ran": 0, "cached": 0, "reused": 0,
                                                                         "wall": 0.0})
        self._total = 0
        self._t0 = time.perf_counter()
        self._console: Any = None

    def __enter__(self) -> Progress:
        if self.enabled:
            from rich.console import Console

            self._console = Console(stderr=True, highlight=False)
            if self._console.is_terminal:
                from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn
                from rich.progress import Progress as RichProgress

                self._bar = RichProgress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                         TimeElapsedColumn(), console=self._console, transient=True)
                self._bar.__enter__()
                self._task = self._bar.add_task("running", total=None)
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._bar is not None:
            self._bar.__exit__(*exc)
        if self.enabled and exc[0] is None and self._total > _PER_LINE_LIMIT:
            for node, c in self._per_node.items():
                self._print(f"{node:<20} ran {c['ran']:>5}  cached {c['cached']:>5}  reused {c['reused']:>3}  "
                            f"stage time {c['wall']:.2f}s")

    def _print(self, text: str) -> None:
        if self._console is not None:
            self._console.print(text, markup=False, soft_wrap=True)
        else:
            print(text, file=sys.stderr)

    def note(self, text: str) -> None:
        """A one-off line in the progress output (e.g. that numba is compiling)."""
        if self.enabled:
            self._print(text)

    def event(self, kind: str, obj: Any, done: int, total: int) -> None:
        self._total = total
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.update(self._task, total=total, completed=done,
                             description=f"{getattr(obj, 'label', None) or obj.instance.label}"[:50])
        if kind == "start":
            return
        inst = obj.instance
        c = self._per_node[inst.node]
        c[kind] += 1
        c["wall"] += obj.wall_s
        if total <= _PER_LINE_LIMIT:
            extra = f"  {obj.wall_s:.2f}s" if kind != "cached" else ""
            self._print(f"{kind:<7} {inst.label}  {inst.key[:12]}{extra}")
        for w in obj.warnings:
            self._print(f"warning {inst.label}: {w}")
