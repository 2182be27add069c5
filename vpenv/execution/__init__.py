"""One execution layer for the batch jobs: a local process pool or Ray (docs/DESIGN.md section 13).

Every batch job of vpenv (``maps build``, ``detector generate``, ``replay build``, ``evaluate``,
``experiment offline``) is a list of independent, seeded work items. A job hands them to an
:class:`Engine`::

    with make_engine("ray", workers=4, address="auto") as engine:
        results = engine.map(work, items, init=start_worker, initargs=(config,), pass_state=True, chunk=4)

``results`` is in the order of ``items`` whatever the engine, the number of workers or the
order in which items finish, so a job's output does not depend on how it was run.

* ``work(item)`` is a module-level function of the job returning a picklable result;
* ``init(*initargs)`` (optional, module-level) builds the job's per-process state (an env, a
  collector) once per worker process, before its first item, and returns it; with
  ``pass_state=True`` the engine hands it to the work function, ``work(state, item)``, so the job
  keeps no state of its own (the engine closes it, ``state.close()``, when it is done with it in a
  process that lives on). Each call of ``map`` runs ``init`` anew in every process it uses.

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

Nothing here imports the rest of vpenv: the layer sits below every job (pyproject.toml import contracts).

* :mod:`vpenv.execution.engine`: :class:`Engine` and what both engines share;
* :mod:`vpenv.execution.pool`: :class:`LocalEngine`;
* :mod:`vpenv.execution.ray_engine`: :class:`RayEngine`.
"""

from __future__ import annotations

from typing import Any

from vpenv.execution.engine import CRASH_ONCE_ENV, ENGINES, Engine
from vpenv.execution.pool import LocalEngine
from vpenv.execution.ray_engine import RAY_INSTALL, RayEngine, require_ray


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


__all__ = [
    "CRASH_ONCE_ENV",
    "ENGINES",
    "RAY_INSTALL",
    "Engine",
    "LocalEngine",
    "RayEngine",
    "as_engine",
    "make_engine",
    "require_ray",
]
