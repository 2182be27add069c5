"""Mesh-based ground truth for grasp candidates (GPD's full antipodal test; docs/DESIGN.md section 6).

A candidate is a true grasp when, at its exact pose,

1. the hand (palm and both fingers, as boxes) holds no point of the object's densely sampled
   surface and is not buried inside the solid (checked at probe points with the sign of the
   nearest surface point's outward normal);
2. no corner of the hand lies below the table;
3. the closing region holds object points no wider than the hand's aperture, and there are at
   least ``min_viable`` points near each finger (within ``extremal_band`` of that side's extreme
   along the closing axis) whose outward normals lie inside the friction cone of the direction
   towards that finger, with the two sides' viable points overlapping along the approach and
   the hand axis (GPD ``Antipodal::evaluateGrasp``, ``FULL_GRASP``).

The surface is sampled and indexed (cKDTree) once per mesh, in the mesh's own frame; the
object's pose is a separate, settable transform, so one instance serves every episode of an
object. Labelling is vectorised over (grasp, nearby surface point) pairs.

Hand boxes in the hand frame (x approach, y closing, z hand axis, origin at the palm centre):
fingers ``0 <= x <= hand_depth``, ``inner/2 <= |y| <= outer/2``; palm
``-palm_thickness <= x <= 0``, ``|y| <= outer/2``; closing region ``0 < x < hand_depth``,
``|y| < inner/2``; all within ``|z| < hand_height`` (the height the sampler crops to).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from vpenv import numerics
from vpenv.grasp.grasps import GraspSet
from vpenv.grasp.hand import HandGeometry, lowest_hand_height
from vpenv.pointcloud import PointCloud
from vpenv.validation import require_positive

#: Half-angle (deg) of the friction cone the mesh ground truth labels with (GPD's); the antipodal
#: detector, the physics check and the Panda's grasp execution assume the same friction.
FRICTION_CONE_DEG = 20.0

FloatArray = NDArray[np.float64]

#: Grasp rotations this close to orthonormal (Frobenius norm of R^T R - I) may skip the sphere query.
_ORTHO_TOL = 1e-4


def grouped_extent(values: NDArray, count: NDArray[np.int64]) -> tuple[NDArray, NDArray, FloatArray]:
    """Per group, the minimum, the maximum and the extent (maximum - minimum, float64) of
    ``values``, which hold group 0's ``count[0]`` values first, then group 1's, and so on.

    Empty groups get ``inf``, ``-inf`` and NaN. The minimum and maximum keep ``values``' dtype. The
    mesh labels and the antipodal score use it for the closing points' spread along the closing
    axis (the grasp's width).
    """
    m = len(count)
    has = count > 0
    starts = (np.cumsum(count) - count)[has]
    low = np.full(m, np.inf, dtype=values.dtype)
    high = np.full(m, -np.inf, dtype=values.dtype)
    low[has] = np.minimum.reduceat(values, starts)
    high[has] = np.maximum.reduceat(values, starts)
    extent = np.full(m, np.nan)
    extent[has] = high[has].astype(np.float64) - low[has]
    return low, high, extent


def _grouped_bounds(
    mask: NDArray[np.bool_], group: NDArray[np.intp], values: NDArray, m: int
) -> tuple[NDArray, NDArray]:
    """Per group, the minimum and maximum ``(c, m)`` of each row of ``values`` ``(c, k)`` over the
    entries in ``mask``; ``group`` ``(k,)`` is sorted. Empty groups get ``inf`` and ``-inf``, as
    ``np.minimum.at`` / ``np.maximum.at`` into such arrays would (one ``reduceat`` each instead)."""
    sel = np.flatnonzero(mask)
    count = np.bincount(group[sel], minlength=m)
    has = count > 0
    low = np.full((len(values), m), np.inf, dtype=values.dtype)
    high = np.full((len(values), m), -np.inf, dtype=values.dtype)
    if len(sel):
        starts = (np.cumsum(count) - count)[has]
        picked = values[:, sel]
        low[:, has] = np.minimum.reduceat(picked, starts, axis=1)
        high[:, has] = np.maximum.reduceat(picked, starts, axis=1)
    return low, high


@dataclass(frozen=True)
class GroundTruthParams:
    """Ground-truth settings.

    Attributes:
        surface_spacing: target distance between surface samples (m). 2 mm labels 99.9 % of
            view candidates as 1.5 mm does (box, cylinder, sphere views) at half the cost.
        friction_deg: half-angle of the friction cone (deg).
        extremal_band: points within this distance of a side's extreme count as contacts (m).
        min_viable: viable contact points needed on each side.
        table_z: height of the table top (m).
        table_collision: reject hands reaching below ``table_z``.
        palm_thickness: depth of the palm box behind the fingers' base (m).
        seed: seed of the surface sampling (the sample set is part of the ground truth).
        max_pairs: cache budget: grasps are labelled in batches of about this many (grasp,
            nearby surface point) pairs (estimated from the surface density).
        contact_tolerance: a surface point counts as inside the palm or a finger only when it
            is deeper than this inside (m); touching is not colliding, and surface samples lie
            on the same planes as the sampler's points, so exact contact would flip at random.
    """

    surface_spacing: float = 0.002
    friction_deg: float = FRICTION_CONE_DEG
    extremal_band: float = 0.003
    min_viable: int = 6
    table_z: float = 0.0
    table_collision: bool = True
    palm_thickness: float = 0.01
    seed: int = 0
    max_pairs: int = 32_000
    contact_tolerance: float = 0.0005

    def __post_init__(self) -> None:
        require_positive(self, ("surface_spacing", "extremal_band", "palm_thickness"))
        if not 0 < self.friction_deg < 90:
            raise ValueError(f"friction_deg must be in (0, 90), got {self.friction_deg}")
        if not isinstance(self.min_viable, (int, np.integer)) or self.min_viable < 1:
            raise ValueError(f"min_viable must be a positive integer, got {self.min_viable!r}")
        if not self.contact_tolerance >= 0:
            raise ValueError(f"contact_tolerance must be >= 0, got {self.contact_tolerance}")
        if not isinstance(self.max_pairs, (int, np.integer)) or self.max_pairs < 1:
            raise ValueError(f"max_pairs must be a positive integer, got {self.max_pairs!r}")


@dataclass
class LabelDetails:
    """Per-grasp reasons behind :meth:`MeshGroundTruth.label` (all ``(N,)``)."""

    collision: NDArray[np.bool_]  # surface points inside the palm or a finger
    buried: NDArray[np.bool_]  # a hand probe lies inside the solid
    table: NDArray[np.bool_]  # a hand corner lies below the table
    closing_points: NDArray[np.int64]  # surface points in the closing region
    width: FloatArray  # extent of those points along the closing axis (NaN if none)
    viable_left: NDArray[np.int64]  # overlapping viable contacts on the -y side
    viable_right: NDArray[np.int64]  # ... and on the +y side
    label: NDArray[np.bool_]


def _surface_samples(mesh: trimesh.Trimesh, spacing: float, seed: int) -> tuple[FloatArray, FloatArray]:
    """About one surface sample per ``spacing``-sized voxel, with its face's outward normal.

    Random area-weighted samples (twice as many as needed) thinned to the first sample in each
    occupied voxel: as even as Poisson-disk sampling for this purpose, at a fraction of its cost.
    """
    area = float(mesh.area)
    if not area > 0:
        raise ValueError("the mesh has no surface area")
    count = int(math.ceil(2.0 * area / (spacing * spacing)))
    points, faces = trimesh.sample.sample_surface(mesh, count, seed=seed)
    keys = np.floor((points - points.min(axis=0)) / spacing).astype(np.int64)
    dims = keys.max(axis=0) + 1
    flat = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
    _, first = np.unique(flat, return_index=True)
    normals = np.asarray(mesh.face_normals, dtype=np.float64)[faces[first]]
    return np.asarray(points[first], dtype=np.float64), normals


class MeshGroundTruth:
    """Geometric ground-truth labels of grasps on one object mesh.

    Args:
        mesh: the object's mesh in its own frame (metres).
        hand: hand geometry of the candidates.
        params: :class:`GroundTruthParams`.
        pose: object-to-world transform (4x4); change it with :meth:`set_pose`.
    """

    def __init__(
        self,
        mesh: trimesh.Trimesh,
        hand: HandGeometry | None = None,
        params: GroundTruthParams | None = None,
        pose: ArrayLike | None = None,
    ) -> None:
        if not isinstance(mesh, trimesh.Trimesh):
            raise TypeError(f"mesh must be a trimesh.Trimesh, got {type(mesh).__name__}")
        if len(mesh.faces) == 0:
            raise ValueError("the mesh has no faces")
        self.hand = HandGeometry() if hand is None else hand
        self.params = GroundTruthParams() if params is None else params
        self.mesh = mesh
        self._points, self._normals = _surface_samples(mesh, self.params.surface_spacing, self.params.seed)
        self._tree = cKDTree(self._points)
        self._points32 = self._points.astype(np.float32)
        self._normals32 = self._normals.astype(np.float32)
        self.set_pose(np.eye(4) if pose is None else pose)
        h, p = self.hand, self.params
        # Radius around the hand box's centre that contains the whole hand.
        self._hand_centre_x = 0.5 * (h.hand_depth - p.palm_thickness)
        half = np.array([0.5 * (h.hand_depth + p.palm_thickness), 0.5 * h.outer_diameter, h.hand_height])
        self._hand_radius = float(np.linalg.norm(half))
        # For the pairs of a group of grasps without the sphere query (:meth:`_label_group`).
        self._bounds = self._points.min(axis=0), self._points.max(axis=0)
        self._points_t = np.ascontiguousarray(self._points.T)
        self._box_in_sphere = self._box_tests_within_sphere()
        # Batch size: surface points within the hand's sphere of a flat patch, per grasp.
        per_grasp = len(self._points) / float(mesh.area) * math.pi * self._hand_radius**2
        self._group_size = min(4096, max(1, int(p.max_pairs / max(per_grasp, 1.0))))
        # Probes for "buried in the solid": along the middle of each finger and of the palm.
        xs = np.array([0.2, 0.5, 0.8]) * h.hand_depth
        y_f = 0.5 * (h.inner_diameter + h.finger_width)
        fingers = [(x, sy * y_f, 0.0) for x in xs for sy in (-1.0, 1.0)]
        palm = [
            (-0.5 * p.palm_thickness, y, 0.0) for y in np.linspace(-0.5, 0.5, 5) * (h.outer_diameter - h.finger_width)
        ]
        self._probes = np.array(fingers + palm)

    def _box_tests_within_sphere(self) -> bool:
        """Whether every (grasp, point) pair that can pass a box test of :meth:`_label_group`
        (closing region, palm or finger, in float32 hand coordinates) lies inside the hand's sphere,
        for grasps whose rotation is orthonormal within ``_ORTHO_TOL``.

        Then the sphere query can be skipped: testing every point gives the same pairs. It fails
        only for a tiny ``contact_tolerance`` (the fingers' and palm's outer corners then touch the
        sphere).
        """
        h, p = self.hand, self.params
        ext_x, tol = 0.5 * (h.hand_depth + p.palm_thickness), p.contact_tolerance
        # Farthest point from the hand's centre (cx, 0, 0) of the closing region, and of the palm and
        # fingers (shrunk by the tolerance; the palm and the fingers reach equally far along x).
        reach = max(
            math.hypot(ext_x, 0.5 * h.inner_diameter, h.hand_height),
            math.hypot(ext_x - tol, 0.5 * h.outer_diameter - tol, h.hand_height - tol),
        )
        # Float32 rounding of hand coordinates (about 1e-6 (2 |p| + 0.2) m), with a wide margin.
        err = 1e-5 * (1.0 + float(np.max(np.linalg.norm(self._points, axis=1))))
        # A rotation R with R^T R = I + G, |G| <= g, maps the hand coordinates h of a point p to
        # |p - centre| <= sqrt(1 + g) (|h - (cx, 0, 0)| + g / (1 - g) |h|).
        g = _ORTHO_TOL
        bound = math.sqrt(1 + g) * (reach + err + g / (1 - g) * (abs(self._hand_centre_x) + reach + err))
        return bound < self._hand_radius * (1 - 1e-9)

    # ------------------------------------------------------------------ pose and surface
    @property
    def pose(self) -> FloatArray:
        """Object-to-world transform."""
        return self._pose.copy()

    def set_pose(self, pose: ArrayLike) -> None:
        """Move the object (the surface samples and index are reused)."""
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            raise ValueError(f"pose must be a finite 4x4 matrix, got shape {pose.shape}")
        rot = pose[:3, :3]
        if not np.allclose(rot.T @ rot, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
            raise ValueError("pose must be a rigid transform")
        self._pose = pose.copy()
        self._pose_inv = np.eye(4)  # rigid: (R^T, -R^T t), no LAPACK (its kernels depend on the CPU)
        self._pose_inv[:3, :3] = rot.T
        self._pose_inv[:3, 3] = -numerics.matvec(rot.T, pose[:3, 3])

    @property
    def num_surface_points(self) -> int:
        return len(self._points)

    def surface_cloud(self) -> PointCloud:
        """World-frame surface samples with *outward* normals.

        The sampler uses a cloud's normals as given, so candidates sampled on this cloud
        approach from outside the object. ``camera_position`` is set to the mesh's centroid:
        there is no single camera, and every normal faces away from the object's middle.
        """
        rot = self._pose[:3, :3]
        normals = numerics.matmul(self._normals, rot.T)
        centre = numerics.transform(np.asarray(self.mesh.centroid, dtype=np.float64), self._pose)
        return PointCloud(self.surface_points(), normals, centre)

    def surface_points(self) -> FloatArray:
        """``(N, 3)`` world-frame surface samples: :meth:`surface_cloud`'s points alone."""
        return numerics.transform(self._points, self._pose)

    # ------------------------------------------------------------------ labels
    def label(self, grasps: GraspSet) -> NDArray[np.bool_]:
        """``(N,)`` bool: which grasps are true grasps on this mesh."""
        return self.label_details(grasps).label

    def sample_true(self, grasps: GraspSet, rng: np.random.Generator, batch: int = 32) -> int | None:
        """Index of a uniformly random true grasp among ``grasps`` (``None`` if there is none).

        Labels the grasps in random order, ``batch`` at a time, and stops at the first batch
        holding a true grasp: picking a target grasp costs a fraction of labelling them all.
        """
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        if batch < 1:
            raise ValueError(f"batch must be positive, got {batch}")
        order = rng.permutation(len(grasps))
        for start in range(0, len(order), batch):
            chunk = order[start : start + batch]
            hits = chunk[self.label(grasps.subset(chunk))]
            if len(hits):
                return int(hits[0])
        return None

    def label_details(self, grasps: GraspSet) -> LabelDetails:
        """Labels with the reason for each (collision, table, width, viable contacts)."""
        if not isinstance(grasps, GraspSet):
            raise TypeError(f"grasps must be a GraspSet, got {type(grasps).__name__}")
        n = len(grasps)
        details = LabelDetails(
            collision=np.zeros(n, bool),
            buried=np.zeros(n, bool),
            table=np.zeros(n, bool),
            closing_points=np.zeros(n, np.int64),
            width=np.full(n, np.nan),
            viable_left=np.zeros(n, np.int64),
            viable_right=np.zeros(n, np.int64),
            label=np.zeros(n, bool),
        )
        if n == 0:
            return details
        poses = grasps.poses
        finite = np.all(np.isfinite(poses.reshape(n, -1)), axis=1)
        p = self.params
        # Table: the lowest corner of the hand's bounding box (which is part of the hand).
        if p.table_collision:
            details.table = finite & (lowest_hand_height(poses, self.hand, p.palm_thickness) < p.table_z)
        # Grasps in the object frame.
        local = np.einsum("ij,njk->nik", self._pose_inv, np.where(finite[:, None, None], poses, np.eye(4)))
        rot, pos = local[:, :3, :3], local[:, :3, 3]
        # Buried: a probe inside the solid (the nearest surface sample's normal faces it).
        probes = np.einsum("nij,kj->nki", rot, self._probes) + pos[:, None, :]
        _, nearest = self._tree.query(probes.reshape(-1, 3))
        outward = np.einsum("ij,ij->i", probes.reshape(-1, 3) - self._points[nearest], self._normals[nearest])
        details.buried = finite & np.any(outward.reshape(n, -1) < 0, axis=1)

        todo = np.nonzero(finite & ~details.table & ~details.buried)[0]
        centres = pos + rot[:, :, 0] * self._hand_centre_x
        # Rotations close enough to orthonormal for the box tests to stay inside the hand's sphere.
        gram = np.einsum("nji,njk->nik", rot, rot) - np.eye(3)
        ortho = np.sqrt(np.einsum("nij,nij->n", gram, gram)) <= _ORTHO_TOL
        for start in range(0, len(todo), self._group_size):
            group = todo[start : start + self._group_size]
            self._label_group(group, rot, pos, centres, details, self._box_in_sphere and bool(ortho[group].all()))
        viable = (details.viable_left >= p.min_viable) & (details.viable_right >= p.min_viable)
        with np.errstate(invalid="ignore"):
            width_ok = details.width <= self.hand.max_aperture
        details.label = finite & ~details.table & ~details.buried & ~details.collision & width_ok & viable
        return details

    def _label_group(
        self,
        idx: NDArray,
        rot: FloatArray,
        pos: FloatArray,
        centres: FloatArray,
        details: LabelDetails,
        box_in_sphere: bool = False,
    ) -> None:
        """Exact box tests of a batch of grasps against the surface points near each.

        The pairs tested are those within the hand's sphere (a cKDTree query); with
        ``box_in_sphere`` (:meth:`_box_tests_within_sphere`, and orthonormal rotations) every point
        in the group's bounding box is tested instead, which gives the same pairs passing a box test.
        """
        h, p = self.hand, self.params
        f32 = np.float32
        m = len(idx)
        sphere = None  # (m, U) bool: pairs inside the hand's sphere, where only the query gives them
        if box_in_sphere and m > 1:
            lo, hi = centres[idx].min(axis=0) - self._hand_radius, centres[idx].max(axis=0) + self._hand_radius
            rows: slice | NDArray[np.intp]
            if np.all(lo <= self._bounds[0]) and np.all(hi >= self._bounds[1]):
                rows = slice(None)
            else:
                pts = self._points_t
                rows = np.flatnonzero(np.all((pts >= lo[:, None]) & (pts <= hi[:, None]), axis=0))
        else:
            # One grasp needs the query's points exactly: its normal product below is a
            # matrix-vector product, whose rounding depends on the number of rows.
            pairs = cKDTree(centres[idx]).sparse_distance_matrix(self._tree, self._hand_radius, output_type="ndarray")
            if len(pairs) == 0:
                return
            used = np.zeros(len(self._points), dtype=bool)
            used[pairs["j"]] = True
            rows = np.flatnonzero(used)
            if m > 1:
                sphere = np.zeros((m, len(rows)), dtype=bool)
                sphere[pairs["i"], np.searchsorted(rows, pairs["j"])] = True
        # Hand-frame coordinates of every (point, grasp): one matrix product (columns approach,
        # binormal, axis of every grasp), minus each grasp's offset.
        points = self._points32[rows]
        u_count = len(points)
        if u_count == 0:
            return
        r32 = rot[idx].astype(f32)
        proj = points @ r32.transpose(1, 0, 2).reshape(3, 3 * m)  # (U, 3m)
        offset = np.einsum("mi,mik->mk", pos[idx].astype(f32), r32)  # (m, 3)
        off_x, off_y, off_z = np.ascontiguousarray(offset.T)
        # Both tests below (inside the palm or a finger; in the closing region) need |z| below
        # the hand's height: the other pairs are dropped before their x and y are gathered. Taken
        # grasp by grasp ((m, U) order), the pairs stay sorted by grasp.
        z_abs = np.subtract(proj.T[2::3], off_z[:, None], order="C")  # (m, U)
        near = np.abs(z_abs, out=z_abs) < f32(h.hand_height)
        if sphere is not None:
            near &= sphere
        q = np.flatnonzero(near)  # g * U + u
        g = q // u_count
        k3 = 3 * ((q - g * u_count) * m + g)  # the pair's x in proj, (U, 3m)
        x = proj.take(k3) - off_x.take(g)
        y = proj.take(k3 + 1) - off_y.take(g)
        z = proj.take(k3 + 2) - off_z.take(g)
        ay = np.abs(y)
        tol = f32(p.contact_tolerance)
        half_in, half_out = f32(0.5 * h.inner_diameter), f32(0.5 * h.outer_diameter)
        slab = np.abs(z) < f32(h.hand_height) - tol
        in_finger = (x > tol) & (x < f32(h.hand_depth) - tol) & (ay > half_in + tol) & (ay < half_out - tol)
        in_palm = (x > f32(-p.palm_thickness) + tol) & (x < -tol) & (ay < half_out - tol)
        details.collision[idx] = np.bincount(g[slab & (in_finger | in_palm)], minlength=m) > 0
        closing = np.flatnonzero((x > 0) & (x < f32(h.hand_depth)) & (ay < half_in))  # |z| < height holds
        g, x, y, z, k3 = g[closing], x[closing], y[closing], z[closing], k3[closing]
        count = np.bincount(g, minlength=m)
        details.closing_points[idx] = count
        if len(g) == 0:
            return
        y_min, y_max, details.width[idx] = grouped_extent(y, count)
        # Friction cone: the outward normal of a contact on the -y side must point to -y (towards
        # the left finger), within friction_deg; likewise +y on the right.
        n_y = (self._normals32[rows] @ r32[:, :, 1].T).take(k3 // 3)  # normal . binormal, (U, m)
        cos_fc = f32(math.cos(math.radians(p.friction_deg)))
        band = f32(p.extremal_band)
        left = (y < y_min.take(g) + band) & (-n_y > cos_fc)
        right = (y > y_max.take(g) - band) & (n_y > cos_fc)
        # Overlap of the two sides' viable points along the approach (x) and the hand axis (z).
        xz = np.stack([x, z])
        lo_l, hi_l = _grouped_bounds(left, g, xz, m)
        lo_r, hi_r = _grouped_bounds(right, g, xz, m)
        (x0, z0), (x1, z1) = np.maximum(lo_l, lo_r), np.minimum(hi_l, hi_r)
        within = (x >= x0.take(g)) & (x <= x1.take(g)) & (z >= z0.take(g)) & (z <= z1.take(g))
        details.viable_left[idx] = np.bincount(g[left & within], minlength=m)
        details.viable_right[idx] = np.bincount(g[right & within], minlength=m)
