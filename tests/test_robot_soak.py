"""Robot soak: clutter rounds with physical grasps leak neither memory nor PyBullet connections."""

from __future__ import annotations

import pytest

from vpenv.bench.soak import robot_soak


def test_robot_soak_fast_5_rounds():
    result = robot_soak(5, grasps=5, warmup=2, recreate_every=3)
    assert result["attempts"] >= 10
    # the scene, the pile's world and the executor's trial world (reset before every attempt)
    assert result["connections_during"] == result["connections_before"] + 3
    assert result["connections_after"] == result["connections_before"]
    assert result["growth_mb"] < 25.0 and result["peak_growth_mb"] >= result["growth_mb"], result


@pytest.mark.slow
def test_robot_soak_full_200_rounds():
    result = robot_soak(200, grasps=5, warmup=5)
    assert result["connections_after"] == result["connections_before"]
    assert result["growth_mb"] < 50.0 and result["peak_growth_mb"] < 50.0, result
