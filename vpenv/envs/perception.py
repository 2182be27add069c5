"""The env's view of the target: the object's points in the ROI ball, with normals.

Equivalent to ``DepthImage.to_point_cloud()`` followed by dropping the table/background pixels
and cropping to the ROI ball, but normals are estimated only on the image window that holds the
ROI (plus a one-pixel margin): normals come from the immediate pixel neighbours, so the points
and normals are the same, at a fraction of the cost.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vpenv.pointcloud import PointCloud
from vpenv.sim.depth import DepthImage, estimate_normals


def roi_cloud(image: DepthImage, centre: NDArray[np.float64], radius: float, body_id: int | None = None) -> PointCloud:
    """World-frame points (with camera-facing normals) of ``image`` within ``radius`` of
    ``centre``; only pixels of body ``body_id`` when the image has a segmentation and an id is
    given (this drops the table). Empty cloud when nothing is there."""
    pose = image.pose
    rot, origin = pose[:3, :3], pose[:3, 3]
    cam = image.points_camera()
    centre_cam = (np.asarray(centre, dtype=np.float64) - origin) @ rot
    with np.errstate(invalid="ignore"):
        near = np.sum((cam - centre_cam) ** 2, axis=-1) <= radius * radius
    if body_id is not None and image.segmentation is not None:
        near &= image.segmentation == body_id
    rows = np.flatnonzero(near.any(axis=1))
    cols = np.flatnonzero(near.any(axis=0))
    if rows.size == 0:
        return PointCloud(np.zeros((0, 3)), np.zeros((0, 3)), origin.copy())
    h, w = near.shape
    r0, r1 = max(rows[0] - 1, 0), min(rows[-1] + 2, h)
    c0, c1 = max(cols[0] - 1, 0), min(cols[-1] + 2, w)
    window = cam[r0:r1, c0:c1]
    normals = estimate_normals(window, image.intrinsics)
    keep = near[r0:r1, c0:c1] & np.isfinite(normals[..., 0])
    points = window[keep] @ rot.T + origin
    return PointCloud(points, normals[keep] @ rot.T, origin.copy())
