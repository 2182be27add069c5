"""The local engine: this process, or a pool of spawned processes that replaces a worker that dies
(docs/DESIGN.md section 13)."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Sequence
from typing import Any

from vpenv.execution.engine import (
    CRASH_ONCE_ENV,
    Engine,
    bind_state,
    check_state,
    check_workers,
    close_state,
    maybe_crash,
    run_in_order,
    single_thread,
    split_batches,
    start_worker,
)


def _die_with_parent() -> None:
    """Linux: the kernel sends this process SIGTERM when its parent dies (``PR_SET_PDEATHSIG``),
    so a pool worker never outlives a killed job (it would go on burning a CPU)."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - no prctl: the worker just lives on
        return
    if os.getppid() == 1:  # the parent died before the call: nothing will signal us
        os._exit(1)


#: In a local pool worker process: what the job's ``init`` returned (``"state"``, for its tasks
#: to hand to the work function) or the exception it raised (``"error"``, for them to re-raise).
#: A pool worker lives for one ``map`` call, so this is the state of that call alone.
_POOL_WORKER: dict[str, Any] = {}


def _start_pool_worker(init: Callable[..., Any] | None, initargs: Sequence[Any]) -> None:
    """First thing in a local pool worker: die with the job's process, then :func:`start_worker`.

    An exception of the job's ``init`` is kept and raised by this worker's tasks, so the job
    fails with that error (a bad setting is not a dead worker: the pool would only break and
    be retried)."""
    _die_with_parent()
    try:
        _POOL_WORKER["state"] = start_worker(init, initargs)
    except Exception as exc:  # re-raised, as itself, by every task of this worker
        _POOL_WORKER["error"] = exc


def _pool_task(fn: Callable[..., Any], item: Any, crash_once: str | None, pass_state: bool = False) -> Any:
    """Body of one local pool task: ``fn(item)``, or ``fn(state, item)`` with ``pass_state`` (then
    the injected fault, if one is armed)."""
    if "error" in _POOL_WORKER:
        raise _POOL_WORKER["error"]
    result = bind_state(fn, _POOL_WORKER.get("state"), pass_state)(item)
    maybe_crash(crash_once)
    return result


class _PoolTask:
    """One item in the local pool: its index, its current future and the pool generation that runs it."""

    __slots__ = ("index", "future", "generation")

    def __init__(self, index: int) -> None:
        self.index = index
        self.future: Any = None
        self.generation = -1


class LocalEngine(Engine):
    """This process (``workers=1``) or a pool of ``workers`` spawned processes.

    A pool worker that dies mid-item (killed, out of memory, a crash in native code) breaks the
    pool: the engine starts a new pool and runs again every item that had not returned, at most
    ``max_retries`` times per ``map`` call (then ``RuntimeError``). Items are seeded, so the
    retried results are the same. An exception raised by the item itself is not retried: it is
    re-raised here. ``crash_once`` (default: the ``VPENV_EXECUTION_CRASH_ONCE`` environment
    variable) arms the injected fault of the tests, as for :class:`RayEngine`.
    """

    name = "local"

    def __init__(self, workers: int = 1, max_retries: int = 3, crash_once: str | None = None) -> None:
        self._workers = check_workers(workers)
        self.max_retries = int(max_retries)
        self.crash_once = crash_once if crash_once is not None else os.environ.get(CRASH_ONCE_ENV) or None
        #: Pools started again after a worker died, over every ``map`` call of this engine.
        self.restarts = 0

    @property
    def workers(self) -> int:
        return self._workers

    @property
    def in_process(self) -> bool:
        return self._workers == 1

    def imap(self, fn, items, *, init=None, initargs=(), pass_state=False, chunk=1, progress=None, stop=None):
        items = list(items)
        split_batches(items, chunk, self._workers)  # validates chunk
        check_state(init, pass_state)
        if not items:
            return
        if self._workers == 1:
            yield from self._here(fn, items, init, initargs, pass_state, progress, stop)
            return
        import multiprocessing as mp
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
        from concurrent.futures.process import BrokenProcessPool

        def new_pool() -> ProcessPoolExecutor:
            return ProcessPoolExecutor(
                max_workers=min(self._workers, len(items)),
                mp_context=mp.get_context("spawn"),
                initializer=_start_pool_worker,
                initargs=(init, tuple(initargs)),
            )

        state = {"pool": new_pool(), "generation": 0, "retries": 0}
        live: set[_PoolTask] = set()

        def start(task: _PoolTask) -> None:
            while True:
                try:
                    task.future = state["pool"].submit(_pool_task, fn, items[task.index], self.crash_once, pass_state)
                except BrokenProcessPool as exc:  # a worker died since the last result: the pool takes no more
                    restart(exc)  # moves every live task; this one (maybe not live yet) goes next
                    continue
                task.generation = state["generation"]
                return

        def submit(i: int) -> _PoolTask:
            task = _PoolTask(i)
            start(task)
            live.add(task)
            return task

        def restart(exc: BaseException) -> None:
            if state["retries"] >= self.max_retries:
                raise RuntimeError(
                    f"a local worker process died {state['retries'] + 1} times; gave up after "
                    f"{self.max_retries} retries"
                ) from exc
            state["retries"] += 1
            self.restarts += 1
            state["pool"].shutdown(wait=True, cancel_futures=True)
            state["pool"] = new_pool()
            state["generation"] += 1
            for task in live:  # every item that had not returned runs again, in the new pool
                start(task)

        def wait_any(tasks: list[_PoolTask]) -> _PoolTask:
            by_future = {t.future: t for t in tasks}
            done, _ = wait(list(by_future), return_when=FIRST_COMPLETED)
            return by_future[next(iter(done))]

        def result(task: _PoolTask) -> list[Any]:
            while True:
                try:
                    out = task.future.result()
                except BrokenProcessPool as exc:
                    if task.generation == state["generation"]:  # the first to find this pool broken
                        restart(exc)
                    else:  # pragma: no cover - restart() already moved every live task
                        start(task)
                    continue
                live.discard(task)
                return [out]

        def cancel(tasks: list[_PoolTask]) -> None:
            for task in tasks:
                task.future.cancel()

        try:
            for batch in run_in_order(submit, wait_any, result, cancel, len(items), self._workers, progress, stop):
                yield from batch
        finally:
            state["pool"].shutdown(wait=True, cancel_futures=True)

    @staticmethod
    def _here(fn, items, init, initargs, pass_state, progress, stop):
        threads = single_thread()  # the arithmetic of the one-threaded workers
        state = None
        try:
            state = init(*initargs) if init is not None else None
            work = bind_state(fn, state, pass_state)
            for i, item in enumerate(items):
                if i and stop is not None and stop():
                    return
                out = work(item)
                if progress is not None:
                    progress(1)
                yield out
        finally:
            if pass_state:  # this process lives on: the engine is done with the state
                close_state(state)
            if threads is not None:
                import torch

                torch.set_num_threads(threads)
