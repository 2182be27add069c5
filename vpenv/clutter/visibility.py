"""How well a camera position would see the target's grasp region, from the cloud already seen.

The smart view (view 2) ranks directions around the target by the box viewpoint map, which was
built for a single object: in a pile the map's best direction often looks from low down, through
the neighbours. These pure functions score candidate camera positions by the line of sight to the
target instead, from the believed cloud alone (docs/DESIGN.md section 11.2; no render):

* :func:`grasp_region_samples`: points of the region between the fingers of a grasp;
* :func:`blockers_outside`: the cloud's points away from the target (the target's own surface
  is what the camera should see, not an obstacle);
* :func:`blocked_rays`: whether the segment from each camera to each sample passes within
  ``radius`` of at least ``min_points`` blocking points (the segment is probed every ``radius``
  with a :class:`scipy.spatial.cKDTree` ball count);
* :func:`visible_fraction`: the fraction of samples each camera sees;
* :func:`visibility_order`: the candidates at or above a minimum camera height, by the map's
  preference (its values scaled to [0, 1]) plus ``weight`` times the visible fraction, ties by
  the map's own order.

Counts and exact fractions decide; the order is a stable sort with explicit tie-breaking, so a
seed gives the same view on every CPU (docs/DESIGN.md section 15). This goes beyond the paper,
whose smart view used the map alone.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from vpenv.grasp.hand import HandGeometry

FloatArray = NDArray[np.float64]


def _points(value: ArrayLike, name: str) -> FloatArray:
    a = np.asarray(value, dtype=np.float64)
    if a.ndim == 1 and a.size == 3:
        a = a.reshape(1, 3)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must be (N, 3) points, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} holds non-finite values")
    return a


def grasp_region_samples(grasp: ArrayLike, hand: HandGeometry) -> FloatArray:
    """``(7, 3)`` points of grasp ``grasp``'s closing region (world frame): its centre and the
    centre moved by a quarter of ``hand_depth`` along the approach, a quarter of the inner
    diameter along the closing direction and half ``hand_height`` along the hand axis, each way."""
    pose = np.asarray(grasp, dtype=np.float64).reshape(4, 4)
    approach, closing, axis = pose[:3, 0], pose[:3, 1], pose[:3, 2]
    centre = pose[:3, 3] + approach * (0.5 * hand.hand_depth)
    offsets = [
        approach * (0.25 * hand.hand_depth),
        closing * (0.25 * hand.inner_diameter),
        axis * (0.5 * hand.hand_height),
    ]
    out = [centre]
    for d in offsets:
        out += [centre + d, centre - d]
    return np.stack(out)


def blockers_outside(points: ArrayLike, centre: ArrayLike, radius: float) -> FloatArray:
    """The ``points`` farther than ``radius`` from ``centre`` (squared distances, elementwise)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    d = points - np.asarray(centre, dtype=np.float64).reshape(3)
    d2 = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2]
    return points[d2 > radius * radius]


def blocked_rays(
    cameras: ArrayLike, targets: ArrayLike, blockers: ArrayLike, radius: float, min_points: int = 1
) -> NDArray[np.bool_]:
    """``(C, T)``: the segment from camera ``c`` to target ``t`` passes within about ``radius``
    of at least ``min_points`` of ``blockers`` (at one probe: the segment is probed from the
    target every ``radius``, up to ``radius`` short of the camera)."""
    cameras = _points(cameras, "cameras")
    targets = _points(targets, "targets")
    blockers = np.asarray(blockers, dtype=np.float64).reshape(-1, 3)
    if not (np.isfinite(radius) and radius > 0) or int(min_points) < 1:
        raise ValueError(f"radius must be positive and min_points >= 1, got {radius!r}, {min_points!r}")
    out = np.zeros((len(cameras), len(targets)), dtype=bool)
    if len(blockers) < int(min_points) or out.size == 0:
        return out
    ray = cameras[:, None, :] - targets[None, :, :]  # (C, T, 3)
    length = np.sqrt(ray[..., 0] * ray[..., 0] + ray[..., 1] * ray[..., 1] + ray[..., 2] * ray[..., 2])
    unit = ray / np.maximum(length, 1e-12)[..., None]
    steps = int(np.ceil(float(length.max()) / radius)) + 1
    s = np.arange(steps, dtype=np.float64) * radius  # (K,)
    valid = s[None, None, :] <= (length - radius)[..., None]  # (C, T, K)
    probes = targets[None, :, None, :] + unit[:, :, None, :] * s[None, None, :, None]
    counts = np.zeros(valid.shape, dtype=np.intp)
    if np.any(valid):
        tree = cKDTree(blockers)
        counts[valid] = tree.query_ball_point(probes[valid], radius, return_length=True)
    return np.any(counts >= int(min_points), axis=2)


def visible_fraction(
    cameras: ArrayLike, targets: ArrayLike, blockers: ArrayLike, radius: float, min_points: int = 1
) -> FloatArray:
    """``(C,)`` the fraction of ``targets`` each camera sees (:func:`blocked_rays`): a count over
    the number of targets, exact in float64."""
    blocked = blocked_rays(cameras, targets, blockers, radius, min_points)
    if blocked.shape[1] == 0:
        return np.ones(blocked.shape[0])
    return np.count_nonzero(~blocked, axis=1) / blocked.shape[1]


def visibility_order(
    values: ArrayLike, visible: ArrayLike, heights: ArrayLike, min_height: float, weight: float = 1.0
) -> tuple[NDArray[np.intp], FloatArray]:
    """The candidates to try, best first, and every candidate's combined score.

    Args:
        values: ``(C,)`` the map's values (larger is better).
        visible: ``(C,)`` visible fractions (:func:`visible_fraction`).
        heights: ``(C,)`` camera heights above the table (m).
        min_height: candidates below it are left out.
        weight: the visible fraction's weight against the map's preference, which is its values
            scaled to [0, 1] over the candidates (all 0 when they are equal).

    Returns:
        ``(order, score)``: the indices at or above ``min_height`` by decreasing
        ``preference + weight * visible``, ties by the map's order (decreasing value, then
        index); ``score`` ``(C,)`` for every candidate.
    """
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    visible = np.asarray(visible, dtype=np.float64).reshape(-1)
    heights = np.asarray(heights, dtype=np.float64).reshape(-1)
    if not (len(values) == len(visible) == len(heights)):
        raise ValueError(f"values, visible and heights differ in length: {len(values)}, {len(visible)}, {len(heights)}")
    if not (np.all(np.isfinite(values)) and np.all(np.isfinite(visible)) and np.all(np.isfinite(heights))):
        raise ValueError("values, visible and heights must be finite")
    if not (np.isfinite(min_height) and np.isfinite(weight) and weight >= 0):
        raise ValueError(f"min_height must be finite and weight >= 0, got {min_height!r}, {weight!r}")
    if len(values) == 0:
        return np.zeros(0, dtype=np.intp), np.zeros(0)
    low, high = float(values.min()), float(values.max())
    preference = (values - low) / (high - low) if high > low else np.zeros_like(values)
    score = preference + weight * visible
    map_rank = np.empty(len(values), dtype=np.intp)
    map_rank[np.argsort(-values, kind="stable")] = np.arange(len(values))
    order = np.lexsort((map_rank, -score))  # by score, ties by the map's order
    keep = heights[order] >= min_height
    return order[keep].astype(np.intp), score


__all__ = ["blocked_rays", "blockers_outside", "grasp_region_samples", "visibility_order", "visible_fraction"]
