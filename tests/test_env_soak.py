"""Soak: many steps in one process leak neither memory nor PyBullet connections."""

from __future__ import annotations

import pytest
from _env_helpers import SMALL

from vpenv.bench.soak import soak


def test_soak_fast_100_steps():
    result = soak(SMALL, steps=100, warmup=20, recreate_every=40)
    assert result["connections_during"] == result["connections_before"] + 1
    assert result["connections_after"] == result["connections_before"]
    assert result["growth_mb"] < 25.0, result


@pytest.mark.slow
def test_soak_full_2000_steps():
    result = soak({**SMALL, "image_size": (320, 240), "num_samples": 200}, steps=2000, warmup=50)
    assert result["connections_after"] == result["connections_before"]
    assert result["growth_mb"] < 50.0, result


def test_release_free_memory_returns_heap_pages():
    import platform
    import sys

    import numpy as np
    from _env_helpers import rss_mb

    from vpenv.envs.memory import release_free_memory

    available = release_free_memory()
    assert isinstance(available, bool)
    if not (sys.platform.startswith("linux") and platform.libc_ver()[0] == "glibc"):
        return
    assert available
    # 48 MB of heap blocks (80 KB each, below glibc's mmap threshold) freed under a live block on
    # top: free() cannot shrink the heap past it, malloc_trim gives the pages back
    blocks = [np.ones(10_000) for _ in range(600)]
    keep = np.ones(10_000)
    del blocks
    before = rss_mb()
    release_free_memory()
    after = rss_mb()
    assert before - after > 20.0, (before, after)
    del keep
