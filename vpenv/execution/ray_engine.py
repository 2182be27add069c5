"""The Ray engine: tasks of a batch of items, ``num_cpus=1`` each, retried when their worker
dies (docs/DESIGN.md section 13; the optional extra ``vpenv[ray]``)."""

from __future__ import annotations

import os
import uuid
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
    split_batches,
    start_worker,
)

#: What to install for ``--engine ray``.
RAY_INSTALL = 'pip install "vpenv[ray]"'

#: In a Ray worker process: the ``map`` call whose ``init`` already ran here (``"key"``) and the
#: state it returned (``"state"``, with ``pass_state``). A Ray worker outlives a ``map`` call: the
#: next call's first task here closes the previous state.
_STARTED: dict[str, Any] = {}


def _ray_task(job: tuple, key: str, items: list[Any], crash_once: str | None) -> list[Any]:
    """Body of one Ray task: start the job in this worker process (once per ``map`` call), run ``items``."""
    fn, init, initargs, pass_state = job
    if _STARTED.get("key") != key:
        _STARTED.pop("key", None)
        close_state(_STARTED.pop("state", None))  # a previous call's state (pass_state)
        state = start_worker(init, initargs)
        if pass_state:
            _STARTED["state"] = state
        _STARTED["key"] = key
    work = bind_state(fn, _STARTED.get("state"), pass_state)
    results = [work(item) for item in items]
    maybe_crash(crash_once)  # the injected fault: the worker dies with its work done but not returned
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
        self._requested = None if workers is None else check_workers(workers)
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

    def imap(self, fn, items, *, init=None, initargs=(), pass_state=False, chunk=1, progress=None, stop=None):
        items = list(items)
        check_state(init, pass_state)
        workers = self.workers
        batches = split_batches(items, chunk, workers)
        if not batches:
            return
        self._connect()
        ray = self._ray
        job = ray.put((fn, init, tuple(initargs), bool(pass_state)))
        key = uuid.uuid4().hex

        def wait_any(handles):
            ready, _ = ray.wait(handles, num_returns=1)
            return ready[0]

        def cancel(handles):
            for h in handles:
                ray.cancel(h)

        for batch in run_in_order(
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
