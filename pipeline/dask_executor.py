"""Run stage instances as ``dask.distributed`` tasks (``pipeline run ... --executor dask``).

Needs the ``dask`` extra (``pip install 'statemerge[dask]'``); nothing else in the project
imports dask. With a scheduler address the executor connects to an existing cluster
(``dask scheduler`` + ``dask worker`` processes); without one it starts a ``LocalCluster``
of single-threaded worker processes, one per core.

Every worker runs :func:`statemerge.pipeline.execute.execute`: it loads the registry
itself, takes the key's lock, writes the artifact with the store's atomic protocol and
returns a plain dict. A worker that dies mid-task loses nothing that a later run could
take as valid; the scheduler reruns its tasks on another worker (``execute`` is
idempotent: it reuses an artifact that was published meanwhile), and the runner accepts
an instance only once the store holds its complete manifest.

**Batching.** A Dask task costs about a millisecond of scheduler and transfer overhead,
and our own per-instance cost (reading inputs, hashing, writing) comes on top, so
instances of a stage measured to take only milliseconds are grouped into one task
(:func:`batch_size`): at most ``TARGET_BATCH_S`` seconds of work by the running mean of the
stage's measured cost in this run, and at most ``ceil(ready / (WAVES * workers))``
instances, so that every worker still gets several tasks. A stage not yet measured goes
one instance per task (``FIRST_BATCH``): a batch returns only when all its instances are
done, which holds back their dependents, and on the benchmark sweep (instances of tens
to hundreds of milliseconds) one instance per task was the faster choice
(``bench/bench_dask.py``, BENCHMARKS.md).
"""

from __future__ import annotations

import logging
import math
import os
import threading
import uuid
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from typing import Any

from statemerge.pipeline.errors import UsageError
from statemerge.pipeline.execute import Task, execute_batch

__all__ = ["DaskExecutor", "batch_size", "TARGET_BATCH_S", "WAVES", "FIRST_BATCH", "MAX_BATCH"]

#: seconds of work aimed at per Dask task (batching only pays for stages of a few ms)
TARGET_BATCH_S = 0.05
#: at least this many tasks per worker out of one ready set (load balance)
WAVES = 4
#: instances per task of a stage whose cost has not been measured yet in this run
FIRST_BATCH = 1
#: never more instances than this in one task
MAX_BATCH = 64


def batch_size(n_ready: int, workers: int, mean_cost_s: float | None) -> int:
    """Instances per task for ``n_ready`` ready instances of one stage (see module docstring)."""
    balance = max(1, math.ceil(n_ready / (WAVES * max(1, workers))))
    if mean_cost_s is None:
        by_cost = FIRST_BATCH
    else:
        by_cost = max(1, int(TARGET_BATCH_S / max(mean_cost_s, 1e-4)))
    return max(1, min(balance, by_cost, MAX_BATCH))


class DaskExecutor:
    """The runner's executor interface over a ``distributed.Client``."""

    def __init__(self, jobs: int, registry: tuple[str, ...], sys_path: tuple[str, ...],
                 scheduler: str | None = None, batch: int | None = None, **_: Any) -> None:
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise UsageError("--executor dask needs the dask extra: pip install 'statemerge[dask]'") from None
        from statemerge.pipeline.runner import single_threaded_workers

        single_threaded_workers()
        self._cluster: Any = None
        if scheduler:
            try:
                self.client = Client(scheduler, timeout="10s")
            except (OSError, TimeoutError) as exc:
                raise UsageError(f"--scheduler {scheduler}: cannot reach the Dask scheduler ({exc})") from None
            workers = len(self.client.scheduler_info().get("workers", {})) or 1
        else:
            workers = jobs or os.cpu_count() or 1
            self._cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                         dashboard_address=None, silence_logs=logging.ERROR)
            self.client = Client(self._cluster)
        self.workers = workers
        env_batch = os.environ.get("STATEMERGE_DASK_BATCH")  # a fixed batch size (the bench compares)
        self.fixed_batch = batch or (int(env_batch) if env_batch and env_batch.isdigit() else None)
        self._cost: dict[str, tuple[float, int]] = {}  # stage -> (total wall s, count)
        self._live: set[Any] = set()
        self._mutex = threading.Lock()
        self.tasks_submitted = 0

    def _mean_cost(self, stage: str) -> float | None:
        with self._mutex:
            tot, n = self._cost.get(stage, (0.0, 0))
        return tot / n if n else None

    def _record(self, results: list[dict[str, Any]], tasks: list[Task]) -> None:
        with self._mutex:
            for t, r in zip(tasks, results):
                if r.get("status") == "ran":
                    tot, n = self._cost.get(t.stage, (0.0, 0))
                    self._cost[t.stage] = (tot + float(r.get("wall_s", 0.0)), n + 1)

    def submit(self, fn: Callable[[Task], dict[str, Any]], task: Task) -> Future:
        return self.submit_batch(fn, [task])[0]

    def submit_batch(self, fn: Callable[[Task], dict[str, Any]], tasks: Sequence[Task]) -> list[Future]:
        """Group the ready tasks by stage into batches, one Dask task each; a Future per task."""
        out: dict[int, Future] = {}
        by_stage: dict[str, list[tuple[int, Task]]] = {}
        for i, t in enumerate(tasks):
            by_stage.setdefault(t.stage, []).append((i, t))
        for stage, items in by_stage.items():
            size = self.fixed_batch or batch_size(len(items), self.workers, self._mean_cost(stage))
            for start in range(0, len(items), size):
                chunk = items[start:start + size]
                futs = self._submit_chunk([t for _, t in chunk])
                for (i, _), f in zip(chunk, futs):
                    out[i] = f
        return [out[i] for i in range(len(tasks))]

    def _submit_chunk(self, tasks: list[Task]) -> list[Future]:
        outs: list[Future] = [Future() for _ in tasks]
        name = f"{tasks[0].stage}-x{len(tasks)}-{uuid.uuid4().hex[:8]}"
        dfut = self.client.submit(execute_batch, tasks, key=name, pure=False)
        self.tasks_submitted += 1
        with self._mutex:
            self._live.add(dfut)

        def done(f: Any) -> None:
            with self._mutex:
                self._live.discard(f)
            try:
                res = f.result()
            except BaseException as exc:  # KilledWorker (died too often), cancelled, lost scheduler
                for o in outs:
                    o.set_exception(exc)
                return
            self._record(res, tasks)
            for o, r in zip(outs, res):
                o.set_result(r)

        dfut.add_done_callback(done)
        return outs

    def shutdown(self) -> None:
        with self._mutex:
            live = list(self._live)
        if live:
            self.client.cancel(live)
        self.client.close()
        if self._cluster is not None:
            self._cluster.close()
