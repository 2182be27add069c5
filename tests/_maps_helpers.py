"""Shared settings of the map-building tests."""

from __future__ import annotations

from typing import Any

#: A small, fast ``BuildConfig``: two objects of a 10-box set, few views, tiny images, few samples.
TINY_BUILD: dict[str, Any] = dict(
    object_set="boxes?n=10",
    views=5,
    max_objects=2,
    width=160,
    height=120,
    num_samples=25,
    exposure_grasps=16,
    exposure_samples=40,
)


def save_box_map(path, hand: str = "gpd", peak: tuple[float, float] = (1.0, 0.3), **info: Any):
    """Save a small hand-made box map to ``path`` (its path): a coarse grid, TP - FP peaked at
    ``peak`` (theta, phi); its info says it was built with ``hand`` (plus ``info``)."""
    import numpy as np

    from vpenv.geometry import angles_to_direction
    from vpenv.maps.maps import MapParams, ViewpointMaps, angle_grid

    theta, phi = angle_grid(0.2)
    tt, pp = np.meshgrid(theta, phi)
    bump = np.exp(-4 * np.arccos(np.clip(angles_to_direction(tt, pp) @ angles_to_direction(*peak), -1, 1)) ** 2)
    maps = {"all": bump + 0.1, "tp": bump, "fp": 0.1 + 0 * bump, "accuracy": bump / (bump + 0.1)}
    maps["tp_minus_fp"] = bump - 0.1
    meta = {"category": "box", "sampler": "curvature", "config": {"hand": hand}, **info}
    params = MapParams(resolution=0.2, normalisation="neighbourhood")
    return ViewpointMaps(theta, phi, maps, np.ones_like(bump), params, meta).save(path)
