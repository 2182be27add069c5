"""One worker's episode runner, shared by the evaluations (``vpenv evaluate``, both envs).

A worker (pool process, Ray worker, or this process with one local worker) builds its env and
policies once per evaluation (:func:`init_worker`, given the runner class) and keeps them here
for its episodes; :func:`run_in_worker` plays one seeded episode with every policy.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

_WORKER: dict[str, Any] = {}


def init_worker(runner_cls: type, env_kwargs: Mapping[str, Any], policies: Mapping[str, str]) -> None:
    """Build this worker's ``runner_cls(env_kwargs, policies)`` (closing the previous one: a Ray
    worker keeps its process between evaluations)."""
    close_worker()
    _WORKER["runner"] = runner_cls(env_kwargs, policies)


def run_in_worker(episode_seed: int) -> dict[str, dict]:
    """``{policy: record}`` of the episode ``episode_seed``."""
    return _WORKER["runner"].run(episode_seed)


def close_worker() -> None:
    """Close this worker's runner (its env), if any."""
    runner = _WORKER.pop("runner", None)
    if runner is not None:
        runner.close()
