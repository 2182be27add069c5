"""Throughput of one-step envs (``vpenv replay info --steps-per-second``): resets and steps per
second with random feasible actions."""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np


def steps_per_second(env: gym.Env, steps: int = 1000, seed: int = 0) -> float:
    """Raw reset+step throughput of a one-step env with uniformly random feasible actions."""
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    start = time.perf_counter()
    for i in range(steps):
        if i:
            env.reset()
        unwrapped: Any = env.unwrapped  # the env's own API (action masks)
        mask = unwrapped.action_masks()
        env.step(int(rng.choice(np.flatnonzero(mask))) if mask.any() else 0)
    return steps / max(time.perf_counter() - start, 1e-9)


__all__ = ["steps_per_second"]
