"""The engine interface and what both engines share: results in input order, the work of a
worker process before its first item, the injected fault of the tests (docs/DESIGN.md section 13).

Nothing in :mod:`vpenv.execution` imports the rest of vpenv: the layer sits below every job
(pyproject.toml import contracts).
"""

from __future__ import annotations

import functools
import math
import os
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

#: Engine names, as ``--engine`` takes them.
ENGINES = ("local", "ray")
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
        fn: Callable[..., Any],
        items: Iterable[Any],
        *,
        init: Callable[..., Any] | None = None,
        initargs: Sequence[Any] = (),
        pass_state: bool = False,
        chunk: int = 1,
        progress: Callable[[int], None] | None = None,
        stop: Callable[[], bool] | None = None,
    ) -> Iterator[Any]:
        """Results of ``fn(item)`` (``fn(state, item)`` with ``pass_state``), yielded in the order
        of ``items``.

        Args:
            fn: module-level function of one item.
            items: the work items (picklable).
            init: module-level function called with ``initargs`` in every process that runs
                items, before its first one.
            pass_state: hand what ``init`` returned (the process's state: an env, a collector)
                to ``fn`` as its first argument. When the engine is done with a state in a
                process that lives on (this process; a Ray worker that starts another ``map``),
                it calls the state's ``close()``, if it has one; a pool worker's state ends
                with its process.
            chunk: items per Ray task (a task should last seconds); the local pool sends items
                one at a time. Lowered so that every worker gets some.
            progress: called with the number of items finished, as they finish.
            stop: checked before each new task is started (never before the first): once it
                returns True no more are started, the running ones finish, and the results of
                the first ``n`` items are yielded (a time budget).
        """
        raise NotImplementedError

    def map(self, fn: Callable[..., Any], items: Iterable[Any], **kwargs: Any) -> list[Any]:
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
def single_thread() -> int | None:
    """One torch thread in this process (workers share the CPUs); returns the previous count."""
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is a dependency of vpenv
        return None
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    return threads


def start_worker(init: Callable[..., Any] | None, initargs: Sequence[Any]) -> Any:
    """First thing in a worker process: one OpenMP and torch thread, then the job's ``init``;
    what ``init`` returned (the process's state, ``None`` without ``init``)."""
    os.environ["OMP_NUM_THREADS"] = "1"  # torch imported from now on starts with one thread
    if "torch" in sys.modules:
        single_thread()
    return init(*initargs) if init is not None else None


def check_state(init: Callable[..., Any] | None, pass_state: bool) -> None:
    """``pass_state`` needs an ``init`` that builds the state."""
    if pass_state and init is None:
        raise ValueError("pass_state=True needs an init that returns the state")


def bind_state(fn: Callable[..., Any], state: Any, pass_state: bool) -> Callable[[Any], Any]:
    """The function of one item: ``fn`` itself, or with ``pass_state`` ``fn`` holding ``state``."""
    return functools.partial(fn, state) if pass_state else fn


def close_state(state: Any) -> None:
    """Call ``state.close()`` where the state has one (an env, a session)."""
    close = getattr(state, "close", None)
    if callable(close):
        close()


def run_in_order(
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


def split_batches(items: list[Any], chunk: int, workers: int) -> list[list[Any]]:
    if int(chunk) != chunk or chunk < 1:
        raise ValueError(f"chunk must be a positive integer, got {chunk}")
    size = max(1, min(int(chunk), math.ceil(len(items) / max(workers, 1))))
    return [items[i : i + size] for i in range(0, len(items), size)]


def check_workers(workers: int) -> int:
    if int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers}")
    return int(workers)


def maybe_crash(crash_once: str | None) -> None:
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
