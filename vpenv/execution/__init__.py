"""One execution layer for the batch jobs: a local process pool or Ray (docs/DESIGN.md section 13).

Every batch job of vpenv (``maps build``, ``detector generate``, ``replay build``, ``evaluate``,
``experiment offline``) is a list of independent, seeded work items. A job hands them to an
:class:`Engine`::

    with make_engine("ray", workers=4, address="auto") as engine:
        results = engine.map(work, items, init=start_worker, initargs=(config,), chunk=4)

``results`` is in the order of ``items`` whatever the engine, the number of workers or the
order in which items finish, so a job's output does not depend on how it was run.

* ``work(item)`` is a module-level function of the job returning a picklable result;
* ``init(*initargs)`` (optional, module-level) builds the job's per-process state (an env, a
  collector) once per worker process, before its first item; the state lives in the job's
  module, not here. Each call of ``map`` runs ``init`` anew in every process it uses.

Engines:

* ``local`` (:class:`LocalEngine`, default): ``workers=1`` runs the items here, in this
  process (torch on one thread, as in the workers); ``workers > 1`` is a pool of spawned
  processes, one item at a time each. A pool worker that dies mid-item is replaced and the items
  that had not returned run again (``max_retries``). No Ray needed.
* ``ray`` (:class:`RayEngine`): Ray tasks of ``chunk`` items (a task should last seconds, not
  milliseconds), ``num_cpus=1`` each, at most ``workers`` at once (default: every CPU of the
  cluster). ``address`` is a running cluster (``"auto"``, ``"ray://host:10001"``, ...); without
  it a local Ray instance is started and shut down again on :meth:`Engine.close`. A worker
  that dies mid-task is retried (``max_retries``); items are seeded, so the retried result is
  the same. vpenv must be installed on every node: workers import the job's functions and read
  the shipped assets from their own installed package. Ray is the optional extra
  ``pip install "vpenv[ray]"``.

Nothing here imports vpenv: the layer sits below every job (pyproject.toml import contracts).
"""

from __future__ import annotations

import math
import os
import sys
import uuid
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

#: Engine names, as ``--engine`` takes them.
ENGINES = ("local", "ray")
#: What to install for ``--engine ray``.
RAY_INSTALL = 'pip install "vpenv[ray]"'
#: Environment variable naming a marker file: the first pool or Ray task that creates it kills its
#: worker (``os._exit(1)``) after doing its items but before returning them, to show that a dead
#: worker's task is retried with the same result (a test hook).
CRASH_ONCE_ENV = "VPENV_EXECUTION_CRASH_ONCE"


class Engine:
    """Runs a job's work items and returns their results in input order (see the module docs)."""

    #: ``"local"`` or ``"ray"``.
    name: str = ""

    @property
    def workers(self) -> int:
        """Processes (local) or tasks at once (Ray)."""
        raise NotImplementedError

    @property
    def in_process(self) -> bool:
        """True when the items run in this process (no worker rebuilds the job's state)."""
        return False

    def imap(
        self,
        fn: Callable[[Any], Any],
        items: Iterable[Any],
        *,
        init: Callable[..., None] | None = None,
        initargs: Sequence[Any] = (),
        chunk: int = 1,
        progress: Callable[[int], None] | None = None,
        stop: Callable[[], bool] | None = None,
    ) -> Iterator[Any]:
        """Results of ``fn(item)``, yielded in the order of ``items``.

        Args:
            fn: module-level function of one item.
            items: the work items (picklable).
            init: module-level function called with ``initargs`` in every process that runs
                items, before its first one.
            chunk: items per Ray task (a task should last seconds); the local pool sends items
                one at a time. Lowered so that every worker gets some.
            progress: called with the number of items finished, as they finish.
            stop: checked before each new task is started (never before the first): once it
                returns True no more are started, the running ones finish, and the results of
                the first ``n`` items are yielded (a time budget).
        """
        raise NotImplementedError

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any], **kwargs: Any) -> list[Any]:
        """``list(self.imap(fn, items, **kwargs))``: the results in input order."""
        return list(self.imap(fn, items, **kwargs))

    def connect(self) -> Engine:
        """Get ready now rather than at the first ``map`` (Ray: connect or start an instance)."""
        return self

    def close(self) -> None:
        """Release what the engine started (a local Ray instance)."""

    def __enter__(self) -> Engine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# -- what every worker process does first -------------------------------------------------------
def _single_thread() -> int | None:
    """One torch thread in this process (workers share the CPUs); returns the previous count."""
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is a dependency of vpenv
        return None
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    return threads


def _start_worker(init: Callable[..., None] | None, initargs: Sequence[Any]) -> None:
    """First thing in a worker process: one OpenMP and torch thread, then the job's ``init``."""
    os.environ["OMP_NUM_THREADS"] = "1"  # torch imported from now on starts with one thread
    if "torch" in sys.modules:
        _single_thread()
    if init is not None:
        init(*initargs)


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


#: In a local pool worker: the exception the job's ``init`` raised, for its tasks to re-raise.
_POOL_INIT_ERROR: dict[str, Exception] = {}


def _start_pool_worker(init: Callable[..., None] | None, initargs: Sequence[Any]) -> None:
    """First thing in a local pool worker: die with the job's process, then :func:`_start_worker`.

    An exception of the job's ``init`` is kept and raised by this worker's tasks, so the job
    fails with that error (a bad setting is not a dead worker: the pool would only break and
    be retried)."""
    _die_with_parent()
    try:
        _start_worker(init, initargs)
    except Exception as exc:  # re-raised, as itself, by every task of this worker
        _POOL_INIT_ERROR["error"] = exc


def _ordered(
    submit: Callable[[int], Any],
    wait_any: Callable[[list[Any]], Any],
    result: Callable[[Any], list[Any]],
    cancel: Callable[[list[Any]], None],
    tasks: int,
    window: int,
    progress: Callable[[int], None] | None,
    stop: Callable[[], bool] | None,
) -> Iterator[list[Any]]:
    """Run ``tasks`` tasks, at most ``window`` at once, yielding their results in task order.

    ``submit(i)`` starts task ``i`` and returns a handle; ``wait_any(handles)`` returns one that
    has finished; ``result(handle)`` its list of item results; ``cancel(handles)`` drops the rest.
    """
    pending: dict[Any, int] = {}
    finished: dict[int, list[Any]] = {}
    started = given = 0
    stopped = False
    try:
        while given < tasks:
            while not stopped and started < tasks and len(pending) < window:
                if started and stop is not None and stop():
                    stopped = True
                    break
                pending[submit(started)] = started
                started += 1
            if given in finished:
                yield finished.pop(given)
                given += 1
                continue
            if not pending:  # stopped: everything started has been given
                return
            handle = wait_any(list(pending))
            index = pending.pop(handle)
            finished[index] = result(handle)
            if progress is not None:
                progress(len(finished[index]))
    finally:
        if pending:
            cancel(list(pending))


def _batches(items: list[Any], chunk: int, workers: int) -> list[list[Any]]:
    if int(chunk) != chunk or chunk < 1:
        raise ValueError(f"chunk must be a positive integer, got {chunk}")
    size = max(1, min(int(chunk), math.ceil(len(items) / max(workers, 1))))
    return [items[i : i + size] for i in range(0, len(items), size)]


def _check_workers(workers: int) -> int:
    if int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers}")
    return int(workers)


# -- local -------------------------------------------------------------------------------------
def _maybe_crash(crash_once: str | None) -> None:
    """The injected fault (:data:`CRASH_ONCE_ENV`): the first caller that creates the marker file
    kills its own process, with its work done but not returned."""
    if not crash_once:
        return
    try:
        fd = os.open(crash_once, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return
    os.close(fd)
    os._exit(1)


def _pool_task(fn: Callable[[Any], Any], item: Any, crash_once: str | None) -> Any:
    """Body of one local pool task: ``fn(item)`` (then the injected fault, if one is armed)."""
    if "error" in _POOL_INIT_ERROR:
        raise _POOL_INIT_ERROR["error"]
    result = fn(item)
    _maybe_crash(crash_once)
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
        self._workers = _check_workers(workers)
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

    def imap(self, fn, items, *, init=None, initargs=(), chunk=1, progress=None, stop=None):
        items = list(items)
        _batches(items, chunk, self._workers)  # validates chunk
        if not items:
            return
        if self._workers == 1:
            yield from self._here(fn, items, init, initargs, progress, stop)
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
                    task.future = state["pool"].submit(_pool_task, fn, items[task.index], self.crash_once)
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
            for batch in _ordered(submit, wait_any, result, cancel, len(items), self._workers, progress, stop):
                yield from batch
        finally:
            state["pool"].shutdown(wait=True, cancel_futures=True)

    @staticmethod
    def _here(fn, items, init, initargs, progress, stop):
        threads = _single_thread()  # the arithmetic of the one-threaded workers
        try:
            if init is not None:
                init(*initargs)
            for i, item in enumerate(items):
                if i and stop is not None and stop():
                    return
                out = fn(item)
                if progress is not None:
                    progress(1)
                yield out
        finally:
            if threads is not None:
                import torch

                torch.set_num_threads(threads)


# -- Ray ---------------------------------------------------------------------------------------
#: In a Ray worker process: the ``map`` call whose ``init`` already ran here.
_STARTED: dict[str, str] = {}


def _ray_task(job: tuple, key: str, items: list[Any], crash_once: str | None) -> list[Any]:
    """Body of one Ray task: start the job in this worker process (once per ``map`` call), run ``items``."""
    fn, init, initargs = job
    if _STARTED.get("key") != key:
        _start_worker(init, initargs)
        _STARTED["key"] = key
    results = [fn(item) for item in items]
    _maybe_crash(crash_once)  # the injected fault: the worker dies with its work done but not returned
    return results


def require_ray():
    """The ``ray`` module, or an ``ImportError`` saying which extra to install."""
    try:
        import ray
    except ImportError as exc:
        raise ImportError(f"--engine ray needs Ray, which is not installed: {RAY_INSTALL}") from exc
    return ray


class RayEngine(Engine):
    """Ray tasks (``num_cpus=1``) of ``chunk`` items each, at most ``workers`` at once.

    Args:
        workers: tasks at once; ``None`` = every CPU of the cluster.
        address: a running Ray cluster (``"auto"``, ``"HOST:PORT"``, ``"ray://HOST:10001"``);
            ``None`` = use the Ray this process already initialised, or start a local instance
            (with ``workers`` CPUs). What the engine initialised it shuts down (disconnects from
            a cluster) on :meth:`close`.
        max_retries: retries of a task whose worker died (Ray's ``max_retries``).
        crash_once: a marker file: the first task that creates it kills its worker (a test of
            the retries; default: the ``VPENV_EXECUTION_CRASH_ONCE`` environment variable).
    """

    name = "ray"

    def __init__(
        self,
        workers: int | None = None,
        address: str | None = None,
        max_retries: int = 3,
        crash_once: str | None = None,
    ) -> None:
        self._ray = require_ray()
        self._requested = None if workers is None else _check_workers(workers)
        self.address = address
        self.max_retries = int(max_retries)
        self.crash_once = crash_once if crash_once is not None else os.environ.get(CRASH_ONCE_ENV) or None
        self._owned = False
        self._remote = None

    def connect(self) -> RayEngine:
        """Connect to ``address`` (or start a local instance) now: a ``ConnectionError`` when
        no cluster answers (``"auto"`` with no ``ray start`` on this node)."""
        self._connect()
        return self

    def _connect(self) -> None:
        ray = self._ray
        if not ray.is_initialized():
            if self.address:
                ray.init(address=self.address, logging_level="WARNING")
            else:
                ray.init(num_cpus=self._requested, include_dashboard=False, logging_level="WARNING")
            self._owned = True
        if self._remote is None:
            self._remote = ray.remote(num_cpus=1, max_retries=self.max_retries)(_ray_task)

    @property
    def workers(self) -> int:
        if self._requested is not None:
            return self._requested
        self._connect()
        return max(1, int(self._ray.cluster_resources().get("CPU", 1)))

    def imap(self, fn, items, *, init=None, initargs=(), chunk=1, progress=None, stop=None):
        items = list(items)
        workers = self.workers
        batches = _batches(items, chunk, workers)
        if not batches:
            return
        self._connect()
        ray = self._ray
        job = ray.put((fn, init, tuple(initargs)))
        key = uuid.uuid4().hex

        def wait_any(handles):
            ready, _ = ray.wait(handles, num_returns=1)
            return ready[0]

        def cancel(handles):
            for h in handles:
                ray.cancel(h)

        for batch in _ordered(
            lambda i: self._remote.remote(job, key, batches[i], self.crash_once),
            wait_any,
            ray.get,
            cancel,
            len(batches),
            workers,
            progress,
            stop,
        ):
            yield from batch

    def close(self) -> None:
        if self._owned and self._ray.is_initialized():
            self._ray.shutdown()
        self._owned = False
        self._remote = None


def make_engine(
    name: str = "local", workers: int | None = None, address: str | None = None, **ray_options: Any
) -> Engine:
    """The engine ``name`` (``"local"`` or ``"ray"``) with ``workers`` (see the classes).

    ``workers=None`` or ``0``: 1 for ``local``, every CPU of the cluster for ``ray``.
    ``address`` is Ray's only. ``--engine ray`` without Ray installed is an ``ImportError``
    naming the extra to install.
    """
    if name not in ENGINES:
        raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {name!r}")
    workers = workers or None
    if name == "local":
        if address:
            raise ValueError("--address is for --engine ray")
        return LocalEngine(1 if workers is None else workers)
    return RayEngine(workers, address=address, **ray_options)


def as_engine(engine: Engine | None, workers: int = 1) -> Engine:
    """``engine``, or a :class:`LocalEngine` with ``workers`` when it is ``None`` (the jobs' default)."""
    return engine if engine is not None else LocalEngine(workers)
