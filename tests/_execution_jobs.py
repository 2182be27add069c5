"""Toy jobs of tests/test_execution.py: module-level work items that worker processes (spawned
or Ray's) import by name; kept free of heavy imports so that a worker starts quickly."""

from __future__ import annotations

import os
import time

_STATE: dict[str, int] = {}


def init_offset(offset: int) -> None:
    """The job's per-process state: an offset added to every item."""
    _STATE["offset"] = offset


def add_offset(x: int) -> tuple[int, int]:
    """``(x + offset, pid of the process that ran it)``."""
    return x + _STATE["offset"], os.getpid()


class OffsetCounter:
    """A job's per-process state handed to its work function (``pass_state``): an offset, the
    items it has run, and (in this process) a list that :meth:`close` appends that count to."""

    def __init__(self, offset: int, closed: list[int] | None = None) -> None:
        self.offset, self.done, self.closed = offset, 0, closed

    def close(self) -> None:
        if self.closed is not None:
            self.closed.append(self.done)


def counted_offset(state: OffsetCounter, x: int) -> tuple[int, int, int]:
    """``(x + offset, pid, how many items this process's state has run, this one included)``."""
    state.done += 1
    return x + state.offset, os.getpid(), state.done


def node_after_a_second(x: int) -> str:
    """The Ray node that ran the item (each item holds its CPU for a second)."""
    import ray

    time.sleep(1.0)
    return ray.get_runtime_context().get_node_id()


def fail_on_three(x: int) -> int:
    if x == 3:
        raise ValueError("item 3 is bad")
    return x


def record_pid_and_sleep(item: tuple[str, float]) -> int:
    """Write this worker's pid into the folder ``item[0]``, then hold the CPU-free worker for
    ``item[1]`` seconds (a long work item)."""
    folder, seconds = item
    with open(os.path.join(folder, f"{os.getpid()}.pid"), "w") as f:
        f.write(str(os.getpid()))
    time.sleep(seconds)
    return os.getpid()


def exit_always(x: int) -> int:
    """A work item whose worker process always dies (as in a crash in native code)."""
    os._exit(3)


def init_that_fails(message: str) -> None:
    """A job ``init`` that refuses its setting (as a policy that does not fit the env does)."""
    raise ValueError(message)
