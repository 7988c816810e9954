"""The runner: resolve the DAG for the targets, run only missing artifacts, in parallel.

Executors implement the tiny :class:`Executor` interface (``submit`` returning a
``concurrent.futures.Future``, ``shutdown``); ``serial`` runs in-process, ``local``
(the default) uses a process pool, ``dask`` runs on a ``dask.distributed`` cluster
(:mod:`statemerge.pipeline.dask_executor`, imported only when asked for). An executor
may also offer ``submit_batch`` (many ready tasks at once, which Dask groups into
batches) and ``restart`` (a fresh pool after a worker died).

The runner never trusts a worker's word alone: an instance counts as done only when
the store holds its complete manifest with every file of the recorded size. A task
whose worker process died is resubmitted (up to :data:`RETRIES` times).
"""

from __future__ import annotations

import os
import signal
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any, Protocol

from statemerge.pipeline.errors import StageFailed, StoreError, UsageError
from statemerge.pipeline.execute import InputSpec, Task, execute, load_registry
from statemerge.pipeline.keys import stage_modules
from statemerge.pipeline.plan import Instance, Plan
from statemerge.pipeline.store import Store

__all__ = ["Executor", "SerialExecutor", "LocalExecutor", "EXECUTORS", "RunResult", "run_plan", "make_task",
           "RETRIES"]

#: how many times a task whose worker process died is resubmitted
RETRIES = 2


class Executor(Protocol):
    """What the runner needs from an execution engine."""

    def submit(self, fn: Callable[[Task], dict[str, Any]], task: Task) -> Future: ...

    def shutdown(self) -> None: ...


class SerialExecutor:
    """Runs each task immediately in this process (debugging, tiny plans)."""

    def submit(self, fn: Callable[[Task], dict[str, Any]], task: Task) -> Future:
        fut: Future = Future()
        fut.set_result(fn(task))
        return fut

    def shutdown(self) -> None:
        pass


def _worker_init(registry: tuple[str, ...], sys_path: tuple[str, ...], parent: int = 0) -> None:
    _die_with_parent(parent)
    load_registry(registry, sys_path)


def _die_with_parent(parent: int) -> None:
    """Linux: have the kernel kill this pool worker if the runner dies (kill -9 leaves no orphans).

    An orphaned worker would finish its task and then wait forever on the dead runner's queue;
    killing it is safe, since an artifact is published by one rename or not at all.
    """
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if parent and os.getppid() != parent:  # the runner died before prctl took effect
        os._exit(1)


class LocalExecutor:
    """A pool of worker processes on this machine (spawned: safe with polars' threads)."""

    def __init__(self, jobs: int, registry: tuple[str, ...], sys_path: tuple[str, ...], **_: Any) -> None:
        self._args = (jobs, registry, sys_path)
        self._pool = self._new_pool()

    def _new_pool(self) -> ProcessPoolExecutor:
        import multiprocessing as mp

        jobs, registry, sys_path = self._args
        single_threaded_workers()
        return ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn"),
                                   initializer=_worker_init, initargs=(registry, sys_path, os.getpid()))

    def submit(self, fn: Callable[[Task], dict[str, Any]], task: Task) -> Future:
        try:
            return self._pool.submit(fn, task)
        except BrokenProcessPool:  # it broke before the runner saw a failed future: its tasks come back too
            self.restart()
            return self._pool.submit(fn, task)

    def restart(self) -> None:
        """A fresh pool, if a worker's death broke the current one (idempotent).

        The broken pool's processes are killed: the pool spawns workers on demand, and one spawned while
        it broke is missed by its own terminate step (CPython 3.11), so it waits for work forever and the
        pool's manager thread waits for it, which hangs the runner at exit. Killing a worker is safe: an
        artifact is published by one rename or not at all, and its tasks are resubmitted.
        """
        if getattr(self._pool, "_broken", False):
            self._discard_broken()
            self._pool = self._new_pool()

    def _discard_broken(self) -> None:
        stale = list((getattr(self._pool, "_processes", None) or {}).values())
        self._pool.shutdown(wait=False, cancel_futures=True)
        for proc in stale:
            if proc.is_alive():
                proc.kill()

    def shutdown(self) -> None:
        if getattr(self._pool, "_broken", False):  # a run that ends on a broken pool must not hang at exit either
            self._discard_broken()
        else:
            self._pool.shutdown(wait=True, cancel_futures=True)


def single_threaded_workers() -> None:
    """One BLAS/polars/numba thread per worker process (inherited by workers started after this).

    The workers already fill the cores, and single-threaded reductions keep results
    bit-for-bit reproducible whichever executor runs them.
    """
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "POLARS_MAX_THREADS",
                "NUMBA_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def _dask(jobs: int, registry: tuple[str, ...], sys_path: tuple[str, ...], **options: Any) -> Executor:
    from statemerge.pipeline.dask_executor import DaskExecutor

    return DaskExecutor(jobs, registry, sys_path, **options)


EXECUTORS: dict[str, Callable[..., Executor]] = {
    "serial": lambda jobs, registry, sys_path, **_: SerialExecutor(),
    "local": LocalExecutor,
    "dask": _dask,
}


@dataclass
class InstanceResult:
    instance: Instance
    status: str  # cached | ran | reused
    wall_s: float = 0.0
    path: str = ""
    warnings: list[str] = field(default_factory=list)


@dataclass
class RunResult:
    plan: Plan
    results: list[InstanceResult]
    wall_s: float

    def count(self, status: str) -> int:
        return sum(r.status == status for r in self.results)


def make_task(inst: Instance, store: Store, registry: Sequence[str], sys_path: Sequence[str],
              experiment: str, force: bool = False, replaces: str | None = None) -> Task:
    inputs: dict[str, InputSpec | None] = {}
    for slot, b in inst.inputs.items():
        if b is None:
            inputs[slot] = None
        elif b.external is not None:
            inputs[slot] = InputSpec(many=b.many, external=str(b.external.path))
        else:
            inputs[slot] = InputSpec(many=b.many, items=tuple((i.coords, i.stage.name, i.key, o) for i, o in b.refs))
    return Task(store=store.url, registry=tuple(registry), sys_path=tuple(sys_path), stage=inst.stage.name,
                node=inst.node, label=inst.label, key=inst.key, params=inst.params, inputs=inputs,
                coords=inst.coords, code_version=inst.code_version, modules=tuple(stage_modules(inst.stage)),
                input_keys={s: (b.keys() if b is not None else None) for s, b in inst.inputs.items()},
                experiment=experiment, force=force, replaces=replaces)


def run_plan(plan: Plan, store: Store, targets: Sequence[Instance], *, registry: Sequence[str],
             sys_path: Sequence[str] = (), executor: str = "local", jobs: int | None = None,
             on_event: Callable[[str, InstanceResult | Instance, int, int], None] | None = None,
             force: Sequence[str] = (), executor_options: dict[str, Any] | None = None) -> RunResult:
    """Run everything the targets need that is not already in the store.

    on_event(kind, obj, done, total) is called with kind "cached", "start", "ran", "reused".
    force: node names whose instances are recomputed even if cached. The old artifact is
    replaced atomically under the key's lock when the new one is ready (never deleted
    first: a concurrent run may be reading it), and a forced instance that a concurrent
    forced run has already recomputed is reused, not computed twice.
    """
    t0 = time.perf_counter()
    todo = plan.closure(targets)
    total = len(todo)
    results: dict[int, InstanceResult] = {}
    pending: list[Instance] = []
    replaces: dict[int, str | None] = {}
    done = 0
    for inst in todo:
        art = store.get(inst.stage.name, inst.key)
        if art is not None and inst.node not in force:
            results[id(inst)] = InstanceResult(inst, "cached", path=str(art.path))
            done += 1
            if on_event:
                on_event("cached", results[id(inst)], done, total)
        else:
            replaces[id(inst)] = None if art is None else art.publish_id
            pending.append(inst)
    if pending:
        jobs = jobs or os.cpu_count() or 1
        kind = executor
        if kind == "local" and (jobs == 1 or len(pending) == 1):
            kind = "serial"  # a pool's start-up costs more than it saves here
        if kind not in EXECUTORS:
            raise UsageError(f"unknown executor '{executor}' (known: {', '.join(EXECUTORS)})")
        ex = EXECUTORS[kind](jobs, tuple(registry), tuple(sys_path), **(executor_options or {}))
        waiting = {id(i): sum(1 for u in set(map(id, i.upstream())) if u not in results) for i in pending}
        dependents: dict[int, list[Instance]] = {}
        for i in pending:
            for u in {id(x) for x in i.upstream()}:
                dependents.setdefault(u, []).append(i)
        ready = [i for i in pending if waiting[id(i)] == 0]
        running: dict[Future, Instance] = {}
        attempts: dict[int, int] = {}
        failure: tuple[Instance, dict[str, Any]] | None = None

        def task_of(inst: Instance) -> Task:
            return make_task(inst, store, registry, sys_path, plan.experiment, force=inst.node in force,
                             replaces=replaces.get(id(inst)))

        try:
            while ready or running:
                if ready and failure is None:
                    batch, ready = ready, []
                    if on_event:
                        for inst in batch:
                            on_event("start", inst, done, total)
                    submit_batch = getattr(ex, "submit_batch", None)
                    if submit_batch is not None and len(batch) > 1:
                        futs = submit_batch(execute, [task_of(i) for i in batch])
                    else:
                        futs = [ex.submit(execute, task_of(i)) for i in batch]
                    running.update(zip(futs, batch))
                if not running:
                    break
                finished, _ = wait(list(running), return_when=FIRST_COMPLETED)
                for fut in finished:
                    inst = running.pop(fut)
                    try:
                        out = fut.result()
                    except BaseException as exc:  # the worker process itself died
                        n = attempts[id(inst)] = attempts.get(id(inst), 0) + 1
                        if n <= RETRIES and failure is None and isinstance(exc, BrokenProcessPool | OSError):
                            getattr(ex, "restart", lambda: None)()
                            ready.append(inst)
                            continue
                        out = {"status": "error", "usage": False, "message": f"worker died: {exc!r}",
                               "traceback": ""}
                    if out["status"] != "error" and store.get(inst.stage.name, inst.key) is None:
                        out = {"status": "error", "usage": False, "store": True, "traceback": "",
                               "message": f"the worker reported {inst.stage.name}/{inst.key[:12]} published, but "
                                          f"{store.url} holds no complete manifest for it"}
                    if out["status"] == "error":
                        failure = failure or (inst, out)
                        continue
                    res = InstanceResult(inst, out["status"], out["wall_s"], out["path"], out["warnings"])
                    results[id(inst)] = res
                    done += 1
                    if on_event:
                        on_event(out["status"], res, done, total)
                    for d in dependents.get(id(inst), []):
                        waiting[id(d)] -= 1
                        if waiting[id(d)] == 0:
                            ready.append(d)
        finally:
            ex.shutdown()
        if failure is not None:
            inst, out = failure
            if out.get("usage"):
                err = UsageError(f"{inst.label}: {out['message']}")
                err.tb = out.get("traceback", "")  # type: ignore[attr-defined]
                raise err
            if out.get("store"):
                serr = StoreError(f"{inst.label}: {out['message']}")
                serr.tb = out.get("traceback", "")  # type: ignore[attr-defined]
                raise serr
            raise StageFailed(inst.stage.name, inst.label, out["message"], out.get("traceback", ""))
    ordered = [results[id(i)] for i in todo if id(i) in results]
    return RunResult(plan, ordered, time.perf_counter() - t0)
