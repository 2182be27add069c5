"""The object model shared by every object set: a mesh, a category, a split, collision pieces.

Meshes are in the object's own frame, in metres. A model may hold its mesh from the start or a
loader that reads it on first use (the ``pybullet`` set has a thousand meshes and loads lazily).
Collision pieces and stable resting poses are computed on first use and cached on the model.
"""

from __future__ import annotations

import hashlib
import os
import uuid
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import NDArray

from vpenv.disk_cache import cache_dir
from vpenv.numerics import snap

#: Object categories the smart policy distinguishes (order = the env's one-hot order).
CATEGORIES: tuple[str, ...] = ("box", "cylinder", "other")
#: Allowed values of :attr:`ObjectModel.split`.
SPLITS: tuple[str, ...] = ("train", "test")
#: A solid whose volume is at least this fraction of its convex hull's uses the hull for collision.
NEARLY_CONVEX_RATIO = 0.97
#: Mesh file extensions the loaders read.
MESH_EXTENSIONS: tuple[str, ...] = (".obj", ".stl", ".ply", ".glb", ".gltf", ".off")


class MeshError(ValueError):
    """A mesh file that cannot be read, holds no triangles or has non-finite coordinates."""


def read_mesh(path: str | os.PathLike, scale: float = 1.0) -> trimesh.Trimesh:
    """Read one mesh file (all its parts joined) and scale it to metres.

    Raises:
        MeshError: naming the file when it cannot be read or holds no triangles.
        ValueError: when ``scale`` is not positive.
    Warns:
        UserWarning: naming the file when the mesh is not watertight.
    """
    path = Path(path)
    if not scale > 0 or not np.isfinite(scale):
        raise ValueError(f"mesh scale must be a positive number, got {scale!r} for {path}")
    try:
        loaded: object = trimesh.load(str(path), force="mesh", process=True)
    except Exception as exc:  # trimesh raises many types for bad files
        raise MeshError(f"cannot read mesh file {path}: {type(exc).__name__}: {exc}") from exc
    if isinstance(loaded, trimesh.Scene):  # force='mesh' of an empty scene
        loaded = loaded.to_mesh() if len(loaded.geometry) else None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0 or len(loaded.vertices) == 0:
        raise MeshError(f"mesh file {path} is empty (no triangles)")
    mesh = trimesh.Trimesh(
        vertices=np.asarray(loaded.vertices, dtype=np.float64) * float(scale),
        faces=np.asarray(loaded.faces),
        process=True,
    )
    mesh.remove_unreferenced_vertices()
    if not np.all(np.isfinite(mesh.vertices)):
        raise MeshError(f"mesh file {path} has non-finite vertex coordinates")
    if not mesh.is_watertight:
        warnings.warn(
            f"mesh {path} is not watertight: its volume, centre of mass and stable poses are approximate",
            UserWarning,
            stacklevel=2,
        )
    return mesh


def _cache_dir() -> Path:
    return cache_dir("collision")


def mesh_digest(mesh: trimesh.Trimesh, extra: str = "") -> str:
    """A short hex digest of a mesh's vertices and faces (plus ``extra``): a key for disk caches."""
    digest = hashlib.sha1()
    digest.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    digest.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    digest.update(extra.encode())
    return digest.hexdigest()[:20]


def convex_decomposition(
    mesh: trimesh.Trimesh, resolution: int = 100_000, concavity: float = 0.0025
) -> list[trimesh.Trimesh]:
    """Convex pieces of a concave mesh via PyBullet's V-HACD, cached on disk under the temp dir.

    The result is the list of convex hulls V-HACD wrote, in the mesh's frame.
    """
    from vpenv.sim.quiet import pybullet, silence_c_output  # local: objects import no physics at import time

    params = f"vhacd:res={resolution}:concavity={concavity}"
    out_path = _cache_dir() / f"{mesh_digest(mesh, params)}.obj"
    if not out_path.exists():
        token = f"{os.getpid()}_{uuid.uuid4().hex}"
        in_path = _cache_dir() / f"in_{token}.obj"
        tmp_out = _cache_dir() / f"out_{token}.obj"
        log_path = _cache_dir() / f"log_{token}.txt"
        mesh.export(str(in_path))
        try:
            with silence_c_output(1):  # V-HACD prints its whole log to the C stdout
                pybullet.vhacd(
                    str(in_path),
                    str(tmp_out),
                    str(log_path),
                    resolution=resolution,
                    concavity=concavity,
                    maxNumVerticesPerCH=64,
                )
            if not tmp_out.exists():
                raise RuntimeError(f"V-HACD wrote no output for a mesh with {len(mesh.faces)} faces")
            os.replace(tmp_out, out_path)  # atomic: concurrent processes never read half a file
        finally:
            for path in (in_path, tmp_out, log_path):
                path.unlink(missing_ok=True)
    pieces = _read_parts(out_path)
    if not pieces:
        raise RuntimeError(f"V-HACD produced no convex pieces ({out_path})")
    return pieces


def _read_parts(path: Path) -> list[trimesh.Trimesh]:
    """Read an OBJ written by V-HACD or :func:`write_parts_obj`: one convex hull per object group."""
    loaded = trimesh.load(str(path), force=None, process=False, group_material=False, split_object=True)
    if isinstance(loaded, trimesh.Scene):
        geoms = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)]
    else:
        assert isinstance(loaded, trimesh.Trimesh)  # a single mesh when not a scene
        geoms = list(loaded.split(only_watertight=False))
    return [g.convex_hull for g in geoms if len(g.vertices) >= 4]


def write_parts_obj(parts: list[trimesh.Trimesh], path: str | os.PathLike) -> None:
    """Write convex pieces to one OBJ, one ``o`` group each (PyBullet makes a compound of hulls)."""
    lines: list[str] = []
    offset = 1
    for index, part in enumerate(parts):
        lines.append(f"o part_{index}")
        lines.extend(f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in part.vertices)
        lines.extend(f"f {a + offset} {b + offset} {c + offset}" for a, b, c in part.faces)
        offset += len(part.vertices)
    Path(path).write_text("\n".join(lines) + "\n")


class ObjectModel:
    """One graspable object.

    Attributes:
        name: unique within its set, e.g. ``"box_007"``.
        category: one of :data:`CATEGORIES`.
        mesh: trimesh in the object frame, metres (read on first access for lazy models).
        split: ``"train"`` or ``"test"``.
        source: where it came from (set name, file path).
        params: generator parameters (e.g. box ``size``, cylinder ``radius``/``height``).
    """

    def __init__(
        self,
        name: str,
        category: str,
        mesh: trimesh.Trimesh | None = None,
        split: str = "train",
        source: str = "",
        *,
        loader: Callable[[], trimesh.Trimesh] | None = None,
        params: dict | None = None,
    ) -> None:
        if category not in CATEGORIES:
            raise ValueError(f"category must be one of {CATEGORIES}, got {category!r}")
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        if (mesh is None) == (loader is None):
            raise TypeError("give exactly one of mesh= or loader=")
        if mesh is not None and not isinstance(mesh, trimesh.Trimesh):
            raise TypeError(f"mesh must be a trimesh.Trimesh, got {type(mesh).__name__}")
        self.name = name
        self.category = category
        self.split = split
        self.source = source
        self.params = dict(params or {})
        self._mesh = mesh
        self._loader = loader
        self._parts: list[trimesh.Trimesh] | None = None
        self._stable: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None

    def __repr__(self) -> str:
        return (
            f"ObjectModel(name={self.name!r}, category={self.category!r}, split={self.split!r}, source={self.source!r})"
        )

    @property
    def mesh(self) -> trimesh.Trimesh:
        """The object's mesh (object frame, metres)."""
        if self._mesh is None:
            assert self._loader is not None
            self._mesh = self._loader()
            self._loader = None
        return self._mesh

    @property
    def is_loaded(self) -> bool:
        """Whether the mesh has been read (always true for procedural models)."""
        return self._mesh is not None

    @property
    def extents(self) -> NDArray[np.float64]:
        """Axis-aligned bounding box size of the mesh in its own frame (m)."""
        return np.asarray(self.mesh.extents, dtype=np.float64)

    @property
    def center_mass(self) -> NDArray[np.float64]:
        """Centre of mass (uniform density); the hull's for non-watertight meshes."""
        mesh = self.mesh
        source = mesh if mesh.is_watertight else mesh.convex_hull
        return np.asarray(source.center_mass, dtype=np.float64)

    def is_nearly_convex(self) -> bool:
        """True when the convex hull stands in well for the mesh (volume ratio test)."""
        mesh = self.mesh
        if mesh.is_convex:
            return True
        if not mesh.is_watertight:
            return False
        hull_volume = mesh.convex_hull.volume
        return hull_volume > 0 and mesh.volume / hull_volume >= NEARLY_CONVEX_RATIO

    def collision_parts(self) -> list[trimesh.Trimesh]:
        """Convex pieces for PyBullet: the hull for (nearly) convex meshes, else a V-HACD decomposition.

        Computed on first call and cached (on the model, and decompositions on disk).
        """
        if self._parts is None:
            if self.is_nearly_convex():
                self._parts = [self.mesh.convex_hull]
            else:
                self._parts = convex_decomposition(self.mesh)
        return self._parts

    def pose_mesh(self) -> trimesh.Trimesh:
        """The mesh whose hull :meth:`stable_poses` rests on: the mesh itself (a procedural set
        may give a coarser hull of the same surface; its search costs time per hull face)."""
        return self.mesh

    def stable_poses(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Resting poses on a plane: ``(transforms (n, 4, 4), probabilities (n,))``, most probable first.

        Each transform maps the object frame to a frame in which the mesh rests on z = 0.
        Deterministic (trimesh's quasi-static analysis without centre-of-mass sampling).
        """
        if self._stable is None:
            transforms, probs = trimesh.poses.compute_stable_poses(
                self.pose_mesh(), center_mass=self.center_mass, sigma=0.0, n_samples=1, seed=0
            )
            transforms = np.asarray(transforms, dtype=np.float64).reshape(-1, 4, 4)
            probs = np.asarray(probs, dtype=np.float64).reshape(-1)
            if len(transforms) == 0:  # degenerate (flat) meshes: keep the model frame
                transforms, probs = np.eye(4)[None], np.ones(1)
            # trimesh's probabilities come from float64 arccos/arctan (last bits per SIMD kernel)
            # and it orders them with an unstable sort: snap them and order ties by the resting
            # face's normal, so the poses and their order are the same on every CPU
            probs = snap(probs / probs.sum())
            normals = np.round(transforms[:, 2, :3], 6)
            order = np.lexsort((normals[:, 2], normals[:, 1], normals[:, 0], -probs))
            self._stable = (transforms[order], probs[order])
        return self._stable
