"""Depth images: back-projection, normals from the organised image, point clouds.

Normals: at each pixel the tangent vectors are the differences to the horizontal and vertical
neighbours, taking the forward or backward neighbour whichever is closer in depth; a pixel whose
closer neighbour is still farther away in depth than a surface at ``max_incidence_deg`` to the ray
would be (a depth edge), or that has no valid neighbour, gets no normal. Optionally the unit
normals are averaged over a ``normal_window`` x ``normal_window`` block. Normals face the camera.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.ndimage import uniform_filter

from vpenv import numerics
from vpenv.geometry import invert_pose, transform_points
from vpenv.pointcloud import PointCloud
from vpenv.sim.intrinsics import CameraIntrinsics


def backproject(
    depth: NDArray, intrinsics: CameraIntrinsics, window: tuple[int, int, int, int] | None = None
) -> NDArray[np.float64]:
    """Camera-frame points ``(H, W, 3)`` (OpenCV frame) of a depth image; NaN where depth is NaN.

    With ``window=(r0, r1, c0, c1)`` only that block of pixels is back-projected: the result
    equals ``backproject(depth, intrinsics)[r0:r1, c0:c1]`` (the same values, bit for bit).
    """
    depth = np.asarray(depth)
    if depth.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(f"depth shape {depth.shape} does not match intrinsics {intrinsics.height}x{intrinsics.width}")
    u = (np.arange(intrinsics.width) - intrinsics.cx) / intrinsics.fx
    v = (np.arange(intrinsics.height) - intrinsics.cy) / intrinsics.fy
    if window is not None:
        r0, r1, c0, c1 = (int(i) for i in window)
        depth, u, v = depth[r0:r1, c0:c1], u[c0:c1], v[r0:r1]
    depth = np.asarray(depth, dtype=np.float64)
    points = np.empty(depth.shape + (3,))
    points[..., 0] = u[None, :] * depth
    points[..., 1] = v[:, None] * depth
    points[..., 2] = depth
    return points


def _pick_tangent(x: NDArray, y: NDArray, z: NDArray, limit: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Difference to the nearer-in-depth neighbour along the second axis of the ``(R, C)``
    coordinate planes ``x, y, z``: ``(tx, ty, tz, valid)``, where ``valid`` says whether that
    neighbour is close enough (the tangent is undefined elsewhere)."""
    rows, cols = z.shape
    dz = z[:, 1:] - z[:, :-1]  # P[j + 1] - P[j] at j
    step = np.abs(dz)
    step[np.isnan(step)] = np.inf
    best = np.empty((rows, cols))  # depth step to the chosen neighbour
    best[:, :-1] = step  # forward
    best[:, -1] = np.inf
    use_bwd = step < best[:, 1:]  # at columns 1..: backward step smaller than forward
    np.copyto(best[:, 1:], step, where=use_bwd)
    tangent = []
    for plane in (x, y, None):
        diff = dz if plane is None else plane[:, 1:] - plane[:, :-1]
        t = np.empty((rows, cols), dtype=diff.dtype)
        t[:, :-1] = diff
        t[:, -1] = np.nan
        np.copyto(t[:, 1:], diff, where=use_bwd)
        tangent.append(t)
    return tangent[0], tangent[1], tangent[2], best <= limit


def estimate_normals(
    points: NDArray, intrinsics: CameraIntrinsics, max_incidence_deg: float = 85.0, normal_window: int = 1
) -> NDArray[np.float64]:
    """Unit normals ``(H, W, 3)`` in the camera frame, facing the camera; NaN where undefined.

    Args:
        points: camera-frame points ``(H, W, 3)`` from :func:`backproject`.
        intrinsics: the camera's intrinsics (pixel footprint sets the depth-edge threshold).
        max_incidence_deg: neighbours whose depth step exceeds what a surface this oblique to the
            ray would give are treated as across a depth edge.
        normal_window: odd block size for averaging normals (1 = no averaging). Averaging
            lowers noise on flat faces but also blurs creases (box edges) by ``window // 2`` px.

    The arithmetic runs on the three coordinate planes (each contiguous); every value is the
    one the per-pixel formulas give (tests/test_step_exact.py holds the outputs of an ``(H, W, 3)``
    reference).
    """
    if normal_window < 1 or normal_window % 2 == 0:
        raise ValueError(f"normal_window must be a positive odd integer, got {normal_window}")
    if not 0.0 < max_incidence_deg < 90.0:
        raise ValueError(f"max_incidence_deg must lie in (0, 90), got {max_incidence_deg}")
    px, py, pz = (np.ascontiguousarray(points[..., c]) for c in range(3))
    limit = pz * (math.tan(math.radians(max_incidence_deg)) / min(intrinsics.fx, intrinsics.fy))
    with np.errstate(invalid="ignore"):
        ax, ay, az, a_ok = _pick_tangent(px, py, pz, limit)
        bx, by, bz, b_ok = (v.T for v in _pick_tangent(px.T, py.T, pz.T, limit.T))
        normals = np.empty(pz.shape + (3,), dtype=ax.dtype)
        n0 = ay * bz - az * by
        n1 = az * bx - ax * bz
        n2 = ax * by - ay * bx
        normals[..., 0], normals[..., 1], normals[..., 2] = n0, n1, n2
        # face the camera (at the origin): dot(n, -p) >= 0
        facing = n0 * px + n1 * py + n2 * pz
        norm = np.sqrt(np.einsum("hwc,hwc->hw", normals, normals))
        ok = a_ok & b_ok & np.isfinite(norm) & (norm > 0)
        scale = np.where(ok, -np.sign(facing) / np.where(ok, norm, 1.0), 0.0)
        scale[ok & (facing == 0)] = 1.0 / norm[ok & (facing == 0)]
        if normal_window == 1:  # NaN where undefined, in the same multiplication
            normals *= np.where(ok, scale, np.nan)[..., None]
            return normals
        normals *= scale[..., None]
        normals[~ok] = 0.0
        if normal_window > 1:
            summed = np.stack(
                [uniform_filter(normals[..., c], size=normal_window, mode="constant") for c in range(3)], -1
            )
            norm = np.sqrt(np.einsum("hwc,hwc->hw", summed, summed))
            ok &= norm > 1e-9
            normals = summed / np.where(ok, norm, 1.0)[..., None]
    normals[~ok] = np.nan
    return normals


@dataclass
class DepthImage:
    """A rendered depth image.

    Attributes:
        depth: ``(H, W)`` float32 metres along the optical axis, NaN where invalid.
        pose: ``(4, 4)`` camera-to-world pose (OpenCV camera frame).
        intrinsics: the camera intrinsics.
        segmentation: ``(H, W)`` int32 PyBullet body id seen at each pixel (-1 background),
            from the noise-free render; ``None`` when not rendered.
    """

    depth: NDArray[np.float32]
    pose: NDArray[np.float64]
    intrinsics: CameraIntrinsics
    segmentation: NDArray[np.int32] | None = None

    def __post_init__(self) -> None:
        self.depth = np.asarray(self.depth, dtype=np.float32)
        self.pose = np.asarray(self.pose, dtype=np.float64).reshape(4, 4)
        if self.depth.shape != (self.intrinsics.height, self.intrinsics.width):
            raise ValueError(f"depth shape {self.depth.shape} does not match the intrinsics' resolution")

    @property
    def camera_position(self) -> NDArray[np.float64]:
        return self.pose[:3, 3].copy()

    @property
    def valid_mask(self) -> NDArray[np.bool_]:
        """Pixels with a depth reading."""
        return np.isfinite(self.depth)

    def points_camera(self) -> NDArray[np.float64]:
        """``(H, W, 3)`` camera-frame points, NaN where invalid."""
        return backproject(self.depth, self.intrinsics)

    def points_world(self) -> NDArray[np.float64]:
        """``(H, W, 3)`` world-frame points, NaN where invalid."""
        cam = self.points_camera()
        return numerics.transform(cam.reshape(-1, 3), self.pose).reshape(cam.shape)

    @overload
    def to_point_cloud(
        self,
        min_height: float | None = ...,
        max_incidence_deg: float = ...,
        normal_window: int = ...,
        return_index: Literal[False] = ...,
    ) -> PointCloud: ...

    @overload
    def to_point_cloud(
        self,
        min_height: float | None = ...,
        max_incidence_deg: float = ...,
        normal_window: int = ...,
        *,
        return_index: Literal[True],
    ) -> tuple[PointCloud, NDArray[np.int64]]: ...

    @overload
    def to_point_cloud(
        self,
        min_height: float | None = ...,
        max_incidence_deg: float = ...,
        normal_window: int = ...,
        return_index: bool = ...,
    ) -> PointCloud | tuple[PointCloud, NDArray[np.int64]]: ...

    def to_point_cloud(
        self,
        min_height: float | None = None,
        max_incidence_deg: float = 85.0,
        normal_window: int = 1,
        return_index: bool = False,
    ) -> PointCloud | tuple[PointCloud, NDArray[np.int64]]:
        """World-frame point cloud of the valid pixels that have a normal.

        Args:
            min_height: keep only points with world z above this (e.g. 0.002 drops the table).
            max_incidence_deg, normal_window: see :func:`estimate_normals`.
            return_index: also return the flat pixel index (``row * W + col``) of each point.
        """
        cam = self.points_camera()
        normals = estimate_normals(
            cam, self.intrinsics, max_incidence_deg=max_incidence_deg, normal_window=normal_window
        )
        keep = np.isfinite(cam[..., 2]) & np.isfinite(normals[..., 0])
        index = np.flatnonzero(keep)
        rot = self.pose[:3, :3]
        points = numerics.transform(cam.reshape(-1, 3)[index], self.pose)
        world_normals = numerics.matmul(normals.reshape(-1, 3)[index], rot.T)
        if min_height is not None:
            above = points[:, 2] > min_height
            points, world_normals, index = points[above], world_normals[above], index[above]
        cloud = PointCloud(points, world_normals, self.camera_position)
        return (cloud, index) if return_index else cloud

    def project(self, points_world: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Image coordinates ``(N, 2)`` as ``(u, v)`` and camera depth ``(N,)`` of world points."""
        cam = transform_points(invert_pose(self.pose), np.asarray(points_world, dtype=np.float64).reshape(-1, 3))
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.intrinsics.fx * cam[:, 0] / z + self.intrinsics.cx
            v = self.intrinsics.fy * cam[:, 1] / z + self.intrinsics.cy
        return np.stack([u, v], axis=1), z
