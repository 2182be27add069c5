"""Shared settings and helpers for the environment, policy and evaluation tests."""

from __future__ import annotations

import gc
from collections.abc import Mapping
from typing import Any

import numpy as np
import pybullet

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


def open_pybullet_connections(max_id: int = 256) -> int:
    """How many PyBullet physics clients are connected in this process."""
    gc.collect()
    return sum(bool(pybullet.getConnectionInfo(physicsClientId=i)["isConnected"]) for i in range(max_id))


def rss_mb() -> float:
    """Current resident set size of this process (MB), from /proc (Linux) or getrusage."""
    try:
        with open("/proc/self/statm") as fh:
            pages = int(fh.read().split()[1])
        import os

        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except OSError:  # pragma: no cover - non-Linux
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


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
