"""Synthetic test clouds: camera views of trimesh meshes by ray casting (no PyBullet needed)."""

from __future__ import annotations

import numpy as np
import trimesh

from vpenv.geometry import look_at, make_pose
from vpenv.pointcloud import PointCloud


def box_mesh(extents=(0.06, 0.10, 0.18), on_table: bool = True) -> trimesh.Trimesh:
    """A box (metres) standing on the table (bottom face at z = 0) or centred at the origin."""
    mesh = trimesh.creation.box(extents=extents)
    if on_table:
        mesh.apply_translation([0.0, 0.0, extents[2] / 2.0])
    return mesh


def cylinder_mesh(radius: float = 0.03, height: float = 0.15, sections: int = 64) -> trimesh.Trimesh:
    """A cylinder with its axis along z, standing on the table."""
    mesh = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
    mesh.apply_translation([0.0, 0.0, height / 2.0])
    return mesh


def view_cloud(
    mesh: trimesh.Trimesh,
    camera_position,
    target,
    width: int = 80,
    height: int = 60,
    fov_y_deg: float = 55.0,
) -> PointCloud:
    """The points of ``mesh`` a pinhole camera sees (first ray hits), normals facing the camera."""
    pose = look_at(camera_position, target)
    f = 0.5 * height / np.tan(np.radians(fov_y_deg) / 2.0)
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    dirs_cam = np.stack([(u - width / 2.0) / f, (v - height / 2.0) / f, np.ones_like(u)], axis=-1).reshape(-1, 3)
    dirs = dirs_cam @ pose[:3, :3].T
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    origins = np.tile(pose[:3, 3], (len(dirs), 1))
    locations, ray_idx, tri_idx = mesh.ray.intersects_location(origins, dirs, multiple_hits=False)
    normals = mesh.face_normals[tri_idx]
    to_cam = np.asarray(camera_position, dtype=np.float64) - locations
    flip = np.einsum("ij,ij->i", normals, to_cam) < 0
    normals[flip] *= -1.0
    return PointCloud(locations, normals, np.asarray(camera_position, dtype=np.float64))


def top_down_grasp(closing, centre_xy=(0.0, 0.0), palm_z=0.21) -> np.ndarray:
    """A hand pose approaching straight down, closing along ``closing`` (horizontal), palm at ``palm_z``."""
    approach = np.array([0.0, 0.0, -1.0])
    binormal = np.asarray(closing, dtype=np.float64)
    binormal = binormal / np.linalg.norm(binormal)
    axis = np.cross(approach, binormal)
    return make_pose(np.stack([approach, binormal, axis], axis=1), [centre_xy[0], centre_xy[1], palm_z])
