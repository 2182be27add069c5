"""Shared settings and helpers for the environment, policy and evaluation tests."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from vpenv.bench.soak import open_pybullet_connections, rss_mb  # noqa: F401  (re-exported for the tests)

#: A small, fast env: tiny images, few views, few samples, the untrained classifier (so the
#: tests never depend on the shipped weights' quality).
SMALL: dict[str, Any] = dict(
    object_set="boxes",
    split="test",
    image_size=(160, 120),
    num_views=10,
    num_samples=60,
    target_samples=60,
    classifier="untrained",
)


def comparable_info(info: Mapping[str, Any]) -> dict[str, Any]:
    """``info`` without the wall-clock timings, arrays as lists (for equality checks)."""
    out = {}
    for key, value in info.items():
        if key == "timings":
            out[key] = sorted(value)
        elif isinstance(value, np.ndarray):
            out[key] = (value.dtype.str, value.tolist())
        else:
            out[key] = value
    return out


def comparable_obs(obs: Mapping[str, np.ndarray]) -> dict[str, Any]:
    return {k: (v.dtype.str, v.tolist()) for k, v in obs.items()}


def assert_env_checks_clean(**kwargs: Any) -> None:
    """Gymnasium's and SB3's ``check_env`` pass on ``gym.make("ViewpointGrasp-v0", **kwargs)``
    without a single warning."""
    import warnings

    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env as gym_check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    e = gym.make("ViewpointGrasp-v0", **kwargs)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            gym_check_env(e.unwrapped)
            sb3_check_env(e)
    finally:
        e.close()
