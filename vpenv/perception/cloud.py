"""From a depth image to the point cloud a detector sees: the one table-removal rule.

**The rule:** keep the pixels whose segmentation is one of the scene's object bodies. The table
(and, later, the robot) is never in the cloud, wherever it is and however noisy the depth; an
object point touching the table top is kept. This replaces the height threshold (``z > 2 mm``)
that some callers used: that one also dropped the bottom 2 mm of every object and kept any table
point lifted above it by noise.

With a ``centre`` and ``radius`` only the points inside that ball are returned, and normals are
estimated only on the image window that holds them (plus a one-pixel margin). Normals come from
the immediate pixel neighbours, so the points and normals are exactly those of the full image's
cloud inside the ball, at a fraction of the cost.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numpy.typing import NDArray

from vpenv import numerics
from vpenv.pointcloud import PointCloud
from vpenv.sim.depth import DepthImage, backproject, estimate_normals


def object_pixels(image: DepthImage, object_ids: Iterable[int]) -> NDArray[np.bool_]:
    """``(H, W)`` mask of the valid pixels that show one of ``object_ids``.

    Raises:
        ValueError: when the image has no segmentation (the rule needs it).
    """
    if image.segmentation is None:
        raise ValueError("the object cloud needs the image's segmentation (DepthCamera.render gives it)")
    ids = np.fromiter((int(i) for i in object_ids), dtype=np.int32)
    shown = image.segmentation == ids[0] if len(ids) == 1 else np.isin(image.segmentation, ids)
    return shown & np.isfinite(image.depth)


def _window(mask: NDArray[np.bool_]) -> tuple[int, int, int, int] | None:
    """``(r0, r1, c0, c1)``: the rows and columns of ``mask``'s True pixels plus a one-pixel
    margin (the normals' neighbours), clipped to the mask; ``None`` when nothing is True."""
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    h, w = mask.shape
    return max(int(rows[0]) - 1, 0), min(int(rows[-1]) + 2, h), max(int(cols[0]) - 1, 0), min(int(cols[-1]) + 2, w)


def object_cloud(
    image: DepthImage,
    object_ids: Iterable[int],
    centre: NDArray[np.float64] | None = None,
    radius: float | None = None,
) -> PointCloud:
    """World-frame points, with camera-facing normals, of the pixels of ``object_ids``
    (within ``radius`` of ``centre`` when both are given). Empty cloud when nothing is there.

    Only the image window around the object's pixels is back-projected, and the ball test runs
    on it alone (a pixel outside that window is never kept): the result is exactly that of
    back-projecting the whole image.
    """
    if (centre is None) != (radius is None):
        raise ValueError("give both centre and radius, or neither")
    pose = image.pose
    rot, origin = pose[:3, :3], pose[:3, 3]
    near = object_pixels(image, object_ids)
    box = _window(near)
    if box is None:
        return PointCloud(np.zeros((0, 3)), np.zeros((0, 3)), origin.copy())
    r0, r1, c0, c1 = box
    window = backproject(image.depth, image.intrinsics, window=box)
    near = near[r0:r1, c0:c1]
    if centre is not None and radius is not None:  # both or neither (checked above)
        centre_cam = numerics.matmul(np.asarray(centre, dtype=np.float64) - origin, rot)
        with np.errstate(invalid="ignore"):
            offset = window - centre_cam
            offset *= offset
            # (dx^2 + dy^2) + dz^2: the order of np.sum over the last axis, so the ball's edge
            # pixels are decided exactly as before
            near &= offset[..., 0] + offset[..., 1] + offset[..., 2] <= float(radius) ** 2
        # The ball's pixels (and margin) inside the object's window: clipping to the window is
        # clipping to the image, since the window holds every object pixel and its margin.
        box = _window(near)
        if box is None:
            return PointCloud(np.zeros((0, 3)), np.zeros((0, 3)), origin.copy())
        r0, r1, c0, c1 = box
        window, near = window[r0:r1, c0:c1], near[r0:r1, c0:c1]
    normals = estimate_normals(window, image.intrinsics)
    keep = near & np.isfinite(normals[..., 0])
    points = numerics.matmul(window[keep], rot.T) + origin
    return PointCloud(points, numerics.matmul(normals[keep], rot.T), origin.copy())


def scene_cloud(
    image: DepthImage, scene, centre: NDArray[np.float64] | None = None, radius: float | None = None
) -> PointCloud:
    """:func:`object_cloud` of every object body of ``scene`` (what a detector sees of a scene)."""
    return object_cloud(image, (o.body_id for o in scene.objects), centre, radius)
