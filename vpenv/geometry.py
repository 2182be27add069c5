"""Rigid transforms, camera look-at poses, grasp frames and viewpoint angles.

Conventions (docs/DESIGN.md section 3):

* World frame: metres, z up, table top at z = 0.
* Poses are 4x4 homogeneous matrices (float64).
* Camera frame: OpenCV convention, x right, y down, z forward (optical axis).
* Grasp frame: rotation columns ``approach`` (x, from palm into the object), ``binormal``
  (y, closing direction) and ``axis`` (z, hand axis); the translation is the palm centre.
  The grasp centre is ``position + approach * hand_depth / 2``.
* A grasp equals itself rotated by 180 deg about its approach axis; grasp distances take the
  smaller of the two.
* Viewpoint angles: with ``d`` the unit vector from the grasp centre to the camera in the grasp
  frame, ``theta = atan2(d_y, -d_x)`` and ``phi = asin(d_z)``; head-on is ``(0, 0)``.

This module sits at the bottom of the import graph: it imports only numpy, scipy and
:mod:`vpenv.numerics` (the C library's transcendental functions, the same on every CPU).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vpenv import numerics

FloatArray = NDArray[np.float64]

#: Rotation by 180 deg about the approach (x) axis: maps a grasp to its physical twin.
FLIP_ABOUT_APPROACH = np.diag([1.0, -1.0, -1.0])


def make_pose(rotation: ArrayLike, position: ArrayLike) -> FloatArray:
    """Build a 4x4 pose (or a stack ``(..., 4, 4)``) from rotations and positions."""
    rotation = np.asarray(rotation, dtype=np.float64)
    position = np.asarray(position, dtype=np.float64)
    batch = rotation.shape[:-2]
    pose = np.zeros(batch + (4, 4))
    pose[..., :3, :3] = rotation
    pose[..., :3, 3] = position
    pose[..., 3, 3] = 1.0
    return pose


def invert_pose(pose: ArrayLike) -> FloatArray:
    """Inverse of a rigid transform (or a stack of them)."""
    pose = np.asarray(pose, dtype=np.float64)
    rot_t = np.swapaxes(pose[..., :3, :3], -1, -2)
    pos = -np.einsum("...ij,...j->...i", rot_t, pose[..., :3, 3])
    return make_pose(rot_t, pos)


def transform_points(pose: ArrayLike, points: ArrayLike) -> FloatArray:
    """Apply a 4x4 pose to ``(N, 3)`` points."""
    pose = np.asarray(pose, dtype=np.float64)
    return numerics.transform(points, pose)


def normalize(vectors: ArrayLike, eps: float = 1e-12) -> FloatArray:
    """Unit vectors along the last axis; raises on (near) zero vectors."""
    vectors = np.asarray(vectors, dtype=np.float64)
    norms = np.linalg.norm(vectors, axis=-1, keepdims=True)
    if np.any(norms < eps):
        raise ValueError("cannot normalise a zero-length vector")
    return vectors / norms


def look_at(position: ArrayLike, target: ArrayLike, up: ArrayLike = (0.0, 0.0, 1.0)) -> FloatArray:
    """Camera-to-world pose (OpenCV frame) of a camera at ``position`` looking at ``target``.

    The image's "up" follows ``up`` (default world z). When the view direction is (nearly)
    parallel to ``up`` the rule falls back to world x, then world y, so it never degenerates.

    Raises:
        ValueError: if ``position`` and ``target`` coincide (zero look direction) or the
            inputs are not finite.
    """
    position = np.asarray(position, dtype=np.float64).reshape(3)
    target = np.asarray(target, dtype=np.float64).reshape(3)
    if not (np.all(np.isfinite(position)) and np.all(np.isfinite(target))):
        raise ValueError(f"camera position {position} and target {target} must be finite")
    forward = target - position
    dist = numerics.norm(forward)
    if dist < 1e-9:
        raise ValueError("zero look direction: camera position equals its look-at target")
    forward = forward / dist
    up_candidates = [np.asarray(up, dtype=np.float64), np.array([1.0, 0, 0]), np.array([0, 1.0, 0])]
    for up_vec in up_candidates:
        right = np.cross(forward, up_vec)
        if numerics.norm(right) > 1e-3 * max(float(numerics.norm(up_vec)), 1e-12):
            break
    right = right / numerics.norm(right)
    down = np.cross(forward, right)
    return make_pose(np.stack([right, down, forward], axis=1), position)


def look_at_up_vector(position: ArrayLike, target: ArrayLike, up: ArrayLike = (0.0, 0.0, 1.0)) -> FloatArray:
    """The world "up" direction of the image that :func:`look_at` produces (= -camera y)."""
    return -look_at(position, target, up)[:3, 1]


def grasp_centre(poses: ArrayLike, hand_depth: float) -> FloatArray:
    """Centres of the closing regions of grasps ``(..., 4, 4)`` -> ``(..., 3)``."""
    poses = np.asarray(poses, dtype=np.float64)
    return poses[..., :3, 3] + poses[..., :3, 0] * (hand_depth / 2.0)


def rotation_angle(rot_a: ArrayLike, rot_b: ArrayLike) -> FloatArray:
    """Geodesic angle (rad) between rotations, broadcasting over leading axes."""
    rot_a = np.asarray(rot_a, dtype=np.float64)
    rot_b = np.asarray(rot_b, dtype=np.float64)
    trace = np.einsum("...ji,...ji->...", rot_a, rot_b)  # trace(A^T B)
    return numerics.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0))


def grasp_rotation_distance(rot_a: ArrayLike, rot_b: ArrayLike) -> FloatArray:
    """Geodesic angle between grasp orientations, symmetric under 180 deg about approach."""
    rot_b = np.asarray(rot_b, dtype=np.float64)
    direct = rotation_angle(rot_a, rot_b)
    flipped = rotation_angle(rot_a, rot_b * np.diag(FLIP_ABOUT_APPROACH))  # columns 1, 2 negated: exact
    return np.minimum(direct, flipped)


#: The target grasp's neighbourhood (paper Sec. V): grasp centres within 2 cm, orientations within
#: 20 deg (symmetric). The one source of these defaults.
NEIGHBOURHOOD_DISTANCE: float = 0.02
NEIGHBOURHOOD_ANGLE_DEG: float = 20.0


def neighbourhood_mask(
    target_pose: ArrayLike,
    poses: ArrayLike,
    hand_depth: float,
    max_distance: float = NEIGHBOURHOOD_DISTANCE,
    max_angle: float = float(np.deg2rad(NEIGHBOURHOOD_ANGLE_DEG)),
) -> NDArray[np.bool_]:
    """Which grasps ``(N, 4, 4)`` lie in the neighbourhood of ``target_pose``.

    A grasp is a neighbour when its grasp centre is within ``max_distance`` (m) of the
    target's and its orientation within ``max_angle`` (rad), symmetric as above.
    """
    target_pose = np.asarray(target_pose, dtype=np.float64)
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    if len(poses) == 0:
        return np.zeros(0, dtype=bool)
    dist = np.linalg.norm(grasp_centre(poses, hand_depth) - grasp_centre(target_pose, hand_depth), axis=-1)
    angle = grasp_rotation_distance(target_pose[:3, :3], poses[:, :3, :3])
    return (dist <= max_distance) & (angle <= max_angle)


def direction_to_angles(direction: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """(theta, phi) of unit vectors ``(..., 3)`` given in a grasp frame."""
    d = normalize(direction)
    theta = numerics.arctan2(d[..., 1], -d[..., 0])
    phi = numerics.arcsin(np.clip(d[..., 2], -1.0, 1.0))
    return theta, phi


def angles_to_direction(theta: ArrayLike, phi: ArrayLike) -> FloatArray:
    """Unit vectors ``(..., 3)`` in the grasp frame for viewpoint angles (inverse of above)."""
    theta = np.asarray(theta, dtype=np.float64)
    phi = np.asarray(phi, dtype=np.float64)
    cos_phi = numerics.cos(phi)
    return np.stack([-cos_phi * numerics.cos(theta), cos_phi * numerics.sin(theta), numerics.sin(phi)], axis=-1)


def viewpoint_in_grasp_frame(grasp_poses: ArrayLike, camera_position: ArrayLike, hand_depth: float) -> FloatArray:
    """Unit direction from each grasp centre to the camera, in that grasp's frame.

    ``grasp_poses`` is ``(4, 4)`` or ``(N, 4, 4)``; the result is ``(3,)`` or ``(N, 3)``.
    """
    grasp_poses = np.asarray(grasp_poses, dtype=np.float64)
    camera_position = np.asarray(camera_position, dtype=np.float64)
    to_camera = camera_position - grasp_centre(grasp_poses, hand_depth)
    local = np.einsum("...ji,...j->...i", grasp_poses[..., :3, :3], to_camera)
    return normalize(local)


def viewpoint_angles(
    grasp_poses: ArrayLike, camera_position: ArrayLike, hand_depth: float
) -> tuple[FloatArray, FloatArray]:
    """(theta, phi) of a camera position seen from grasps (paper Sec. IV-A)."""
    return direction_to_angles(viewpoint_in_grasp_frame(grasp_poses, camera_position, hand_depth))


def wrap_angle(angle: ArrayLike) -> FloatArray:
    """Wrap angles to [-pi, pi)."""
    angle = np.asarray(angle, dtype=np.float64)
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def rotation_to_6d(rotation: ArrayLike) -> FloatArray:
    """Continuous rotation encoding (Zhou et al. 2019): first two columns, flattened."""
    rotation = np.asarray(rotation, dtype=np.float64)
    return np.concatenate([rotation[..., :, 0], rotation[..., :, 1]], axis=-1)


def rotation_about_axis(axis: ArrayLike, angle: ArrayLike) -> FloatArray:
    """Rotation matrices ``(..., 3, 3)`` about unit ``axis`` ``(..., 3)`` by ``angle`` (Rodrigues)."""
    axis = normalize(axis)
    angle = np.asarray(angle, dtype=np.float64)
    axis, angle = np.broadcast_arrays(axis, angle[..., None])
    angle = angle[..., 0]
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    c, s = numerics.cos(angle), numerics.sin(angle)
    one_c = 1.0 - c
    rot = np.empty(angle.shape + (3, 3))
    rot[..., 0, 0] = c + x * x * one_c
    rot[..., 0, 1] = x * y * one_c - z * s
    rot[..., 0, 2] = x * z * one_c + y * s
    rot[..., 1, 0] = y * x * one_c + z * s
    rot[..., 1, 1] = c + y * y * one_c
    rot[..., 1, 2] = y * z * one_c - x * s
    rot[..., 2, 0] = z * x * one_c - y * s
    rot[..., 2, 1] = z * y * one_c + x * s
    rot[..., 2, 2] = c + z * z * one_c
    return rot


def fibonacci_hemisphere(count: int, min_elevation: float = 0.0) -> FloatArray:
    """``count`` nearly uniform unit vectors with elevation >= ``min_elevation`` (rad), z up."""
    if count <= 0:
        raise ValueError(f"count must be positive, got {count}")
    z_min = numerics.sin(min_elevation)
    i = np.arange(count, dtype=np.float64) + 0.5
    z = 1.0 - (1.0 - z_min) * i / count
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    golden = np.pi * (3.0 - np.sqrt(5.0))
    azimuth = golden * np.arange(count)
    return np.stack([r * numerics.cos(azimuth), r * numerics.sin(azimuth), z], axis=1)
