"""Soak runs (reliability benchmarks): many steps or rounds in one process, memory and PyBullet
connections.

* :func:`soak`: ``ViewpointGrasp-v0`` steps; ``scripts/soak_env.py`` (2000 steps) and the fast
  test (100 steps).
* :func:`robot_soak`: clutter rounds with the arm (pile + physical grasps);
  ``scripts/soak_robot.py`` (200 rounds) and the fast test (5 rounds).
"""

from __future__ import annotations

import gc
import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from vpenv.sim.quiet import pybullet


def open_pybullet_connections(max_id: int = 256) -> int:
    """How many PyBullet physics clients are connected in this process."""
    gc.collect()
    return sum(bool(pybullet.getConnectionInfo(physicsClientId=i)["isConnected"]) for i in range(max_id))


def rss_mb() -> float:
    """Current resident set size of this process in MB (Linux /proc; peak RSS elsewhere)."""
    try:
        with open("/proc/self/statm") as fh:
            pages = int(fh.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except OSError:  # pragma: no cover - non-Linux
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _counter(n: int, progress: bool, desc: str, unit: str):
    """``range(n)``, behind a tqdm bar when ``progress``."""
    iterator = range(n)
    if progress:
        from tqdm import tqdm

        return tqdm(iterator, desc=desc, unit=unit)
    return iterator


def _rebuild_due(index: int, every: int) -> bool:
    """Whether step or round ``index`` closes and rebuilds what it runs (every ``every``; never for 0)."""
    return bool(every) and index > 0 and index % every == 0


def soak(
    env_kwargs: Mapping[str, Any],
    steps: int,
    seed: int = 0,
    warmup: int = 20,
    recreate_every: int = 0,
    progress: bool = False,
) -> dict[str, float]:
    """Run ``steps`` random feasible steps (resetting as episodes end) and measure.

    Memory growth is measured from after ``warmup`` steps (caches, allocator and torch warm-up)
    to the end. With ``recreate_every > 0`` the env is closed and rebuilt that often, which
    exercises construction and ``close``.

    Returns:
        ``steps``, ``rss_start_mb``, ``rss_end_mb``, ``growth_mb``, ``connections_before``,
        ``connections_during``, ``connections_after``, ``mean_step_ms``.
    """
    import time

    from vpenv.envs.viewpoint_env import ViewpointGraspEnv
    from vpenv.timing import ms_since

    if steps <= warmup:
        raise ValueError(f"steps ({steps}) must exceed warmup ({warmup})")
    rng = np.random.default_rng(seed)
    before = open_pybullet_connections()
    env = ViewpointGraspEnv(**dict(env_kwargs))
    during = open_pybullet_connections()
    obs, _ = env.reset(seed=seed)
    rss_start = rss_mb()
    step_ms = []
    try:
        for i in _counter(steps, progress, "soak", "step"):
            if _rebuild_due(i, recreate_every):
                env.close()
                env = ViewpointGraspEnv(**dict(env_kwargs))
                obs, _ = env.reset(seed=seed + i)
            action = int(rng.choice(np.flatnonzero(obs["action_mask"])))
            t0 = time.perf_counter()
            obs, _, terminated, truncated, _ = env.step(action)
            step_ms.append(ms_since(t0))
            if terminated or truncated:
                obs, _ = env.reset()
            if i + 1 == warmup:
                gc.collect()
                rss_start = rss_mb()
    finally:
        env.close()
    gc.collect()
    rss_end = rss_mb()
    return {
        "steps": float(steps),
        "rss_start_mb": rss_start,
        "rss_end_mb": rss_end,
        "growth_mb": rss_end - rss_start,
        "connections_before": float(before),
        "connections_during": float(during),
        "connections_after": float(open_pybullet_connections()),
        "mean_step_ms": float(np.mean(step_ms)),
    }


def robot_soak(
    rounds: int,
    grasps: int = 5,
    seed: int = 0,
    warmup: int = 2,
    recreate_every: int = 0,
    progress: bool = False,
) -> dict[str, float]:
    """Clutter rounds with the arm in one process: each round pours a pile (:class:`vpenv.sim.pile.Pile`,
    10 of the default 25 objects) and attempts up to ``grasps`` physical grasps
    (:class:`vpenv.robot.GraspExecutor`, a top-down grasp of the highest object not tried yet in
    the round), removing each lifted object from the pile.

    Memory growth is measured from after ``warmup`` rounds to the end; ``connections_during`` is
    counted in the first rounds (the scene and the pile's physics world). With
    ``recreate_every > 0`` the scene, the arm and the pile are closed and rebuilt that often.

    Returns:
        ``rounds``, ``attempts``, ``successes``, ``rss_start_mb``, ``rss_end_mb``, ``growth_mb``,
        ``peak_growth_mb`` (the highest resident set after a round, less the start),
        ``connections_before``, ``connections_during``, ``connections_after``, ``mean_round_s``.
    """
    import time

    from vpenv.robot import GraspExecutor, PandaArm, top_down_box_grasp
    from vpenv.sim import Scene
    from vpenv.sim.pile import Pile, pile_pool

    if rounds <= warmup:
        raise ValueError(f"rounds ({rounds}) must exceed warmup ({warmup})")
    pool = pile_pool()
    before = open_pybullet_connections()

    def build():
        scene = Scene()
        arm = PandaArm(scene)
        return scene, GraspExecutor(arm), Pile(scene, pool)

    scene, executor, pile = build()
    during = before
    attempts = successes = 0
    rss_start, round_s = rss_mb(), []
    rss_peak = rss_start
    try:
        for r in _counter(rounds, progress, "robot soak", "round"):
            if _rebuild_due(r, recreate_every):
                executor.close()  # its trial world
                pile.close()
                scene.close()
                scene, executor, pile = build()
            t0 = time.perf_counter()
            record, tried = pile.pour(seed + r), set()
            for _ in range(grasps):
                untried = [o for o in record.objects if o.body_id not in tried]
                if not untried:
                    break
                target = max(untried, key=lambda o: o.mesh_world.bounds[1, 2])
                outcome = executor.execute(top_down_box_grasp(target), target=target)
                attempts += 1
                tried.add(target.body_id)
                if outcome.success:  # the lifted object leaves; the rest settles again
                    successes += 1
                    pile.remove(target)
            round_s.append(time.perf_counter() - t0)
            during = max(during, open_pybullet_connections()) if r < 2 else during
            if r + 1 == warmup:
                gc.collect()
                rss_start = rss_peak = rss_mb()
            elif r + 1 > warmup:
                rss_peak = max(rss_peak, rss_mb())
    finally:
        executor.close()
        pile.close()
        scene.close()
    gc.collect()
    rss_end = rss_mb()
    return {
        "rounds": float(rounds),
        "attempts": float(attempts),
        "successes": float(successes),
        "rss_start_mb": rss_start,
        "rss_end_mb": rss_end,
        "growth_mb": rss_end - rss_start,
        "peak_growth_mb": max(rss_peak, rss_end) - rss_start,
        "connections_before": float(before),
        "connections_during": float(during),
        "connections_after": float(open_pybullet_connections()),
        "mean_round_s": float(np.mean(round_s)),
    }
