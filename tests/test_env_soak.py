"""Soak: many steps in one process leak neither memory nor PyBullet connections."""

from __future__ import annotations

import pytest
from _env_helpers import SMALL

from vpenv.envs.soak import soak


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
