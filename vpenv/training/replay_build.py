"""Building a replay from live episodes (``vpenv replay build``, docs/DESIGN.md section 8b).

:func:`collect_replay` runs live episodes of ``ViewpointGrasp-v0`` on *training* objects and
records, for each, the observation and the outcome of every one of the ``K`` views
(``env.unwrapped.evaluate_view``, which is exact: a view's noise and sampling are derived from the
episode seed and the view), as :class:`~vpenv.envs.replay_data.ReplayData` with its card. The
chunks of episodes run on an engine (:mod:`vpenv.execution`); each worker builds its env once
(the engine's ``init``) and the engine hands it to every chunk the worker runs (``pass_state``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from vpenv import __version__, numerics
from vpenv.envs.replay_data import INFO_FIELDS, OUTCOME_FIELDS, ReplayData
from vpenv.execution import Engine, as_engine
from vpenv.machine import machine_facts


def _episode_outcomes(env: gym.Env, seed: int) -> tuple[dict[str, NDArray], dict[str, NDArray], float]:
    """Reset ``env`` with ``seed`` and evaluate every feasible view; returns (obs, outcomes, seconds).

    Masked views are not evaluated (the live env refuses them): they keep reward 0 and zero
    counts, with ``empty_view`` True and the view's angles from the observation.
    """
    obs, _ = env.reset(seed=int(seed))
    base: Any = env.unwrapped  # the env's own API (action masks, evaluate_view)
    num_views = int(base.action_space.n)
    mask = np.asarray(base.action_masks(), dtype=bool)
    angles = np.asarray(obs["view_angles"], dtype=np.float32).reshape(num_views, 2)
    outcomes: dict[str, NDArray] = {name: np.zeros(num_views, dtype=dtype) for name, dtype in OUTCOME_FIELDS.items()}
    outcomes["view_theta"][:] = angles[:, 0]
    outcomes["view_phi"][:] = angles[:, 1]
    outcomes["empty_view"][:] = True
    start = time.perf_counter()
    for view in np.flatnonzero(mask):
        reward, info = base.evaluate_view(int(view))
        outcomes["reward"][view] = reward
        for name in INFO_FIELDS:
            outcomes[name][view] = info[name]
    return obs, outcomes, time.perf_counter() - start


def collect_replay_from_env(
    env: gym.Env, seeds: Sequence[int], progress: Callable[[int], None] | None = None
) -> tuple[ReplayData, float]:
    """Record the episodes with reset seeds ``seeds`` from ``env`` (every view evaluated).

    Returns the data (empty card) and the seconds spent evaluating views.
    """
    if not isinstance(env.action_space, spaces.Discrete):
        raise ValueError(f"replay needs a Discrete action space, got {env.action_space}")
    if not hasattr(env.unwrapped, "evaluate_view"):
        raise TypeError("replay needs an env with evaluate_view() (ViewpointGrasp-v0)")
    observations: dict[str, list[NDArray]] = {}
    outcomes: dict[str, list[NDArray]] = {name: [] for name in OUTCOME_FIELDS}
    seconds = 0.0
    for seed in seeds:
        obs, out, took = _episode_outcomes(env, seed)
        seconds += took
        for key, value in obs.items():
            observations.setdefault(key, []).append(value)
        for name, value in out.items():
            outcomes[name].append(value)
        if progress is not None:
            progress(1)
    data = ReplayData(
        observations={k: np.stack(v) for k, v in observations.items()},
        outcomes={k: np.stack(v) for k, v in outcomes.items()},
        episode_seeds=np.asarray(list(seeds), dtype=np.int64),
    )
    return data, seconds


def _start_worker(env_id: str, env_kwargs: dict[str, Any]) -> gym.Env:
    """A worker's state for one collection (the engine's ``init``): its env, built once and handed
    to every chunk it runs; the engine closes it when done with it."""
    import vpenv  # noqa: F401 - registers the env ids in a fresh worker process

    return gym.make(env_id, **env_kwargs)


def _collect_chunk(env: gym.Env, seeds: list[int]) -> tuple[ReplayData, float]:
    """Worker: record the episodes ``seeds`` with this worker's ``env``."""
    return collect_replay_from_env(env, seeds)


def classifier_provenance(env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """Which classifier weights an env with ``env_kwargs`` scores with (file and sha256).

    The replay's rewards depend on them: a replay is only consistent with live episodes that
    use the same weights.
    """
    import hashlib

    choice = env_kwargs.get("classifier")
    if choice == "untrained":
        return {"classifier": "untrained"}
    if choice is None:
        from vpenv.grasp.classifier import default_channels, default_weights_path

        path = default_weights_path(default_channels())
    else:
        path = Path(choice)
    if not path.is_file():
        return {"classifier": str(path), "sha256": None}
    return {
        "classifier": str(path.name if choice is None else path),
        "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
    }


def collect_replay(
    env_kwargs: dict[str, Any] | None = None,
    episodes: int = 200,
    seed: int = 0,
    workers: int = 1,
    env_id: str = "ViewpointGrasp-v0",
    chunk_size: int = 10,
    show_progress: bool = True,
    time_budget_s: float | None = None,
    engine: Engine | None = None,
) -> ReplayData:
    """Record up to ``episodes`` live episodes of ``env_id`` on its *training* split.

    Episode ``i`` is reset with seed ``seed + i``, so the result does not depend on the engine
    (:mod:`vpenv.execution`; default: local, ``workers`` processes) or the number of workers.
    Work goes in chunks of ``chunk_size`` episodes (one task each); with ``time_budget_s`` no new
    chunk starts once the budget is spent, and the replay holds the episodes done by then (always
    the seeds ``seed .. seed + n - 1``; the card says how many).

    Raises:
        ValueError: if ``env_kwargs`` asks for any split other than ``"train"`` (the replay must
            never see test objects), or for non-positive ``episodes``/``workers``.
    """
    env_kwargs = dict(env_kwargs or {})
    split = env_kwargs.setdefault("split", "train")
    if split != "train":
        raise ValueError(f"a replay is built from training objects only, got split={split!r}")
    if env_kwargs.get("action_type", "discrete") != "discrete":
        raise ValueError("a replay needs action_type='discrete'")
    if episodes < 1 or workers < 1 or chunk_size < 1:
        raise ValueError(f"episodes, workers and chunk_size must be >= 1, got {episodes}, {workers}, {chunk_size}")
    if time_budget_s is not None and time_budget_s <= 0:
        raise ValueError(f"time_budget_s must be positive, got {time_budget_s}")
    seeds = [seed + i for i in range(episodes)]
    chunks = [seeds[i : i + chunk_size] for i in range(0, episodes, chunk_size)]
    start = time.perf_counter()

    def out_of_time() -> bool:
        return time_budget_s is not None and time.perf_counter() - start >= time_budget_s

    from tqdm.auto import tqdm

    engine = as_engine(engine, workers)
    bar = tqdm(total=episodes, desc="replay episodes", unit="ep", disable=not show_progress)
    try:
        # in chunk order: the seeds stay contiguous when the time budget stops the collection
        results: list[tuple[ReplayData, float]] = engine.map(
            _collect_chunk,
            chunks,
            init=_start_worker,
            initargs=(env_id, env_kwargs),
            pass_state=True,
            progress=lambda n: bar.update(min(n * chunk_size, episodes - bar.n)),
            stop=out_of_time,
        )
    finally:
        bar.close()
    wall = time.perf_counter() - start
    data = ReplayData.concatenate([r[0] for r in results])
    view_seconds = sum(r[1] for r in results)
    evaluated = int((data.observations["action_mask"] > 0.5).sum())
    done = data.num_episodes
    data.card = {
        "kind": "vpenv replay (DESIGN.md 8b): live episodes with every view's outcome",
        "env_id": env_id,
        "env_kwargs": env_kwargs,
        "split": "train",
        "episodes": done,
        "episodes_requested": episodes,
        "seed": seed,
        "episode_seeds": f"{seed}..{seed + done - 1}",
        "engine": engine.name,
        "workers": engine.workers,
        "time_budget_s": time_budget_s,
        "wall_time_s": round(wall, 2),
        "views_evaluated": evaluated,
        "ms_per_view_evaluation": round(1000.0 * view_seconds / max(evaluated, 1), 2),
        "classifier_weights": classifier_provenance(env_kwargs),
        "vpenv_version": __version__,
        "stream_version": numerics.STREAM_VERSION,
        "machine": machine_facts(),
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "summary": data.summary(),
    }
    return data


__all__ = ["classifier_provenance", "collect_replay", "collect_replay_from_env"]
