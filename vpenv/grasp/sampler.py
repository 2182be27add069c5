"""GPD-style grasp candidate sampler (ten Pas et al., IJRR 2017; docs/DESIGN.md section 6).

Pipeline: crop (ball), voxel grid, normals (the cloud's own, or PCA flipped to the camera),
uniform samples, local frames from the normals' covariance, then the hand search: at every
sample the hand is rotated about the chosen hand axis, finger placements are checked against
the points, the middle free placement is pushed forward as far as it stays free, and it is kept
when its closing region holds points no wider than the hand's aperture.

The hand search is vectorised over (sample, neighbour) pairs: the neighbours of every sample
are gathered once (points within the search radius, and for the ``curvature`` axis already
cropped to the hand's height since rotating about that axis leaves height unchanged), and each
orientation is a handful of array passes with per-sample segment reductions. Python loops run
only over orientations, finger-overlap offsets and chunks of samples.

Near-target search (:class:`TargetNeighbourhood`): a hand's rotation is fixed by its sample's
local frame and its orientation before the finger-placement and push-forward search, which only
move it along its binormal and approach. Hands whose rotation is farther than the
neighbourhood's angle from the target (symmetric under 180 deg about the approach), or whose
grasp centre cannot reach the target's whatever placement and depth the search picks, are
dropped before any collision test; the survivors are searched as usual and filtered with
:func:`vpenv.geometry.neighbourhood_mask`. Every hand is searched independently of the others,
so the result equals the full search followed by that filter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from vpenv import numerics
from vpenv.geometry import (
    FLIP_ABOUT_APPROACH,
    NEIGHBOURHOOD_ANGLE_DEG,
    NEIGHBOURHOOD_DISTANCE,
    grasp_centre,
    make_pose,
    neighbourhood_mask,
)
from vpenv.grasp.grasps import GraspSet
from vpenv.grasp.hand import HandGeometry
from vpenv.grasp.local_frames import LocalFrames, compute_local_frames, estimate_normals, finite_rows, voxelize
from vpenv.pointcloud import PointCloud
from vpenv.validation import require_positive

FloatArray = NDArray[np.float64]

HAND_AXES = ("curvature", "normal")


@dataclass(frozen=True)
class SamplerParams:
    """Candidate-sampler settings (GPD defaults; docs/DESIGN.md section 6).

    Attributes:
        voxel_size: voxel-grid cell (m); 0 disables voxelisation.
        normal_radius: PCA radius for normals when the cloud has none (m).
        nn_radius: radius of the normals used for each local frame (m).
        num_samples: sample points drawn uniformly (without replacement) from the cloud.
        num_orientations: hand rotations about the hand axis, evenly over [-90, 90) deg.
        num_finger_placements: lateral hand offsets tried per orientation.
        hand_axis: ``"curvature"`` (GPD: rotate about the curvature axis) or ``"normal"``
            (the Kappler et al. variant: rotate about the surface normal / approach).
        deepen_step: forward step when pushing the hand onto the object (m).
        search_radius: neighbourhood of a sample checked for collisions (m); ``None`` uses
            GPD's ``max(outer_diameter - finger_width, hand_depth, hand_height / 2)``.
        max_pairs: cache budget: samples are processed in chunks of about this many
            (neighbour, orientation) elements.
    """

    voxel_size: float = 0.003
    normal_radius: float = 0.03
    nn_radius: float = 0.01
    num_samples: int = 200
    num_orientations: int = 8
    num_finger_placements: int = 10
    hand_axis: str = "curvature"
    deepen_step: float = 0.005
    search_radius: float | None = None
    max_pairs: int = 30_000

    def __post_init__(self) -> None:
        if self.hand_axis not in HAND_AXES:
            raise ValueError(f"hand_axis must be one of {HAND_AXES}, got {self.hand_axis!r}")
        if self.voxel_size < 0:
            raise ValueError(f"voxel_size must be >= 0, got {self.voxel_size}")
        require_positive(self, ("normal_radius", "nn_radius", "deepen_step"))
        for name in ("num_samples", "num_orientations", "num_finger_placements", "max_pairs"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"SamplerParams.{name} must be a positive integer, got {value!r}")
        if self.search_radius is not None and not self.search_radius > 0:
            raise ValueError(f"search_radius must be positive or None, got {self.search_radius}")


#: Slack on the prefilter's bounds (rad, m): far above float64 rounding, far below any real
#: margin, so a hand at the neighbourhood's boundary is never dropped by rounding.
_PREFILTER_SLACK = 1e-9


class TargetNeighbourhood:
    """The neighbourhood of a target grasp (:func:`vpenv.geometry.neighbourhood_mask`).

    Given to :meth:`CandidateSampler.sample` / :meth:`CandidateSampler.search`, the hand search
    only returns candidates inside it (and skips the hands that cannot end up inside it). It is
    also a ``GraspSet -> bool mask`` callable, usable as a detector ``keep`` filter.

    Args:
        target_pose: ``(4, 4)`` target hand pose (world).
        hand_depth: hand depth that places the grasp centre (``HandGeometry.hand_depth``).
        max_distance: grasp-centre distance (m).
        max_angle: orientation angle (rad), symmetric under 180 deg about the approach.
    """

    def __init__(
        self,
        target_pose: NDArray,
        hand_depth: float,
        max_distance: float = NEIGHBOURHOOD_DISTANCE,
        max_angle: float = float(np.deg2rad(NEIGHBOURHOOD_ANGLE_DEG)),
    ) -> None:
        pose = np.array(target_pose, dtype=np.float64)
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            raise ValueError(f"target_pose must be a finite (4, 4) pose, got shape {pose.shape}")
        for name, value in (("hand_depth", hand_depth), ("max_distance", max_distance), ("max_angle", max_angle)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"TargetNeighbourhood.{name} must be positive, got {value}")
        self.target_pose = pose
        self.hand_depth = float(hand_depth)
        self.max_distance = float(max_distance)
        self.max_angle = float(max_angle)
        self.centre = grasp_centre(pose, self.hand_depth)

    def __repr__(self) -> str:
        return (
            f"TargetNeighbourhood(centre={np.round(self.centre, 4).tolist()}, max_distance={self.max_distance}, "
            f"max_angle={self.max_angle:.4f}, hand_depth={self.hand_depth})"
        )

    def mask(self, grasps: GraspSet) -> NDArray[np.bool_]:
        """Which of ``grasps`` lie in the neighbourhood (exact test)."""
        return neighbourhood_mask(self.target_pose, grasps.poses, self.hand_depth, self.max_distance, self.max_angle)

    __call__ = mask


@dataclass
class SearchResult:
    """Hand-search output: the grasps and, for each, its sample and orientation index."""

    grasps: GraspSet
    sample_index: NDArray[np.int64]
    orientation_index: NDArray[np.int64]
    frames: LocalFrames = field(repr=False)


def _segment_min(values: FloatArray, starts: NDArray[np.int64], nonempty: NDArray[np.bool_]) -> FloatArray:
    """Minimum of ``values`` over contiguous segments (``+inf`` for empty segments)."""
    out = np.full(len(starts), np.inf, dtype=values.dtype)
    if len(values):
        out[nonempty] = np.minimum.reduceat(values, starts[nonempty])
    return out


def _segments(seg: NDArray[np.int64], n_seg: int) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    counts = np.bincount(seg, minlength=n_seg)
    starts = np.cumsum(counts) - counts
    return starts, counts > 0


class CandidateSampler:
    """Samples grasp candidates from a point cloud with GPD's geometric hand search."""

    def __init__(self, hand: HandGeometry | None = None, params: SamplerParams | None = None) -> None:
        self.hand = HandGeometry() if hand is None else hand
        self.params = SamplerParams() if params is None else params
        if not isinstance(self.hand, HandGeometry):
            raise TypeError(f"hand must be a HandGeometry, got {type(self.hand).__name__}")
        if not isinstance(self.params, SamplerParams):
            raise TypeError(f"params must be SamplerParams, got {type(self.params).__name__}")
        h, p = self.hand, self.params
        n = p.num_finger_placements
        # GPD's finger spacing: left fingers' outer edges and right fingers' inner edges.
        spread = h.outer_diameter - h.finger_width
        base = np.linspace(0.0, spread, n)
        self._left_lo = base - spread  # left finger i spans (left_lo[i], left_lo[i] + fw)
        self._right_lo = base  # right finger i spans (right_lo[i], right_lo[i] + fw)
        self._step = spread / (n - 1) if n > 1 else spread + h.finger_width
        self._n_sub = max(1, int(math.ceil(h.finger_width / self._step - 1e-9)))
        self._radius = (
            p.search_radius
            if p.search_radius is not None
            else max(h.outer_diameter - h.finger_width, h.hand_depth, h.hand_height / 2.0)
        )
        self._angles = np.linspace(-np.pi / 2.0, np.pi / 2.0, p.num_orientations + 1)[:-1]
        self._k_max = int(math.floor((h.hand_depth - h.init_bite) / p.deepen_step + 1e-9))
        if self._k_max > 120:
            raise ValueError("hand_depth / deepen_step is too large (more than 120 deepen steps)")
        # Lateral grid coordinates of neighbours stay inside the padded grid unless the search
        # radius exceeds the grid's half-width.
        self._clip_t = self._radius > spread + 0.5 * self._step
        # Rows mapping base-frame (x, y, z, 1) to u (bite level) and t (finger grid) per orientation.
        self._cos, self._sin = numerics.cos(self._angles), numerics.sin(self._angles)
        cos, sin = self._cos, self._sin
        zero, one = np.zeros_like(cos), np.ones_like(cos)
        u0, t0 = 1.0 - h.init_bite / p.deepen_step, 1.0 - self._left_lo[0] / self._step
        if p.hand_axis == "curvature":  # about the hand axis: x_h = c x + s y, y_h = c y - s x
            u_rows = np.stack([cos / p.deepen_step, sin / p.deepen_step, zero, one * u0], 1)
            t_rows = np.stack([-sin / self._step, cos / self._step, zero, one * t0], 1)
        else:  # about the approach: x_h = x, y_h = c y + s z, z_h = c z - s y
            u_rows = np.stack([one / p.deepen_step, zero, zero, one * u0], 1)
            t_rows = np.stack([zero, cos / self._step, sin / self._step, one * t0], 1)
        self._ut_rows = np.concatenate([u_rows, t_rows]).astype(np.float32)
        self._z_rows = np.stack([zero, -sin, cos, zero], 1).astype(np.float32)
        # Rotation of each orientation in the base hand frame (as in _poses).
        rot = np.zeros((p.num_orientations, 3, 3))
        if p.hand_axis == "curvature":
            rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = cos, -sin, sin, cos, 1.0
        else:
            rot[:, 0, 0], rot[:, 1, 1], rot[:, 1, 2], rot[:, 2, 1], rot[:, 2, 2] = 1.0, cos, -sin, sin, cos
        self._orientation_rotations = rot
        # Where the palm can end up relative to the sample, in the hand frame: x (bottom) over the
        # push-forward steps 0..k_max, y (lateral) over the finger placements, z = 0.
        self._bottom_range = (h.init_bite - h.hand_depth, h.init_bite + self._k_max * p.deepen_step - h.hand_depth)
        lateral = self._left_lo + 0.5 * (h.finger_width + self._step * (n - 1))
        self._lateral_range = (float(lateral.min()), float(lateral.max()))

    @property
    def search_radius(self) -> float:
        """Neighbourhood radius of the hand search (m)."""
        return self._radius

    # ------------------------------------------------------------------ preprocessing
    def preprocess(
        self, cloud: PointCloud, centre: NDArray | None = None, radius: float | None = None
    ) -> tuple[FloatArray, FloatArray]:
        """Crop, voxelise and (if missing) estimate normals: the points the hand search sees.

        Non-finite points (and points whose normal is non-finite or zero) are dropped. Normals
        present in the cloud are used as given (camera-facing for a camera view, outward for a
        mesh surface cloud); missing ones are estimated and flipped towards
        ``cloud.camera_position``.
        """
        if not isinstance(cloud, PointCloud):
            raise TypeError(f"cloud must be a PointCloud, got {type(cloud).__name__}")
        if (centre is None) != (radius is None):
            raise ValueError("centre and radius must be given together")
        pts = cloud.points
        normals = cloud.normals
        keep = finite_rows(pts)
        if normals is not None:
            keep &= finite_rows(normals) & (np.einsum("ij,ij->i", normals, normals) > 0)
        if centre is not None and radius is not None:  # both or neither (checked above)
            centre = np.asarray(centre, dtype=np.float64).reshape(3)
            if not np.all(np.isfinite(centre)):
                raise ValueError(f"centre must be finite, got {centre}")
            if not radius > 0:
                raise ValueError(f"radius must be positive, got {radius}")
            with np.errstate(invalid="ignore"):
                offset = pts - centre
                keep &= np.einsum("ij,ij->i", offset, offset) <= radius * radius
        if not (self.params.voxel_size > 0 and keep.all()):  # voxelize copies anyway
            pts = pts[keep]
            normals = None if normals is None else normals[keep]
        if len(pts) == 0:
            return np.zeros((0, 3)), np.zeros((0, 3))
        if self.params.voxel_size > 0:
            pts, normals = voxelize(pts, normals, self.params.voxel_size)
        elif normals is not None:
            normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
        if normals is None:
            normals = estimate_normals(pts, self.params.normal_radius, cloud.camera_position)
        return pts, normals

    def draw_samples(self, points: FloatArray, rng: np.random.Generator) -> FloatArray:
        """``params.num_samples`` of the (preprocessed) ``points``, drawn uniformly without
        replacement, in their order in ``points`` (all of them when there are fewer; ``rng`` is
        not used when there are none)."""
        n_samples = min(self.params.num_samples, len(points))
        index = np.sort(rng.choice(len(points), size=n_samples, replace=False)) if n_samples else np.zeros(0, np.int64)
        return points[index]

    # ------------------------------------------------------------------ public API
    def sample(
        self,
        cloud: PointCloud,
        rng: np.random.Generator,
        centre: NDArray | None = None,
        radius: float | None = None,
        neighbourhood: TargetNeighbourhood | None = None,
    ) -> GraspSet:
        """Grasp candidates on ``cloud`` (optionally only within ``radius`` of ``centre``):
        :meth:`preprocess`, :meth:`draw_samples`, then :meth:`search` (whose result also holds each
        grasp's sample index and the local frames).

        With ``neighbourhood``, only the candidates inside it are returned (exactly those the
        full search followed by ``neighbourhood.mask`` gives; hands that cannot be inside it are
        never searched). Returns an empty :class:`GraspSet` when nothing usable is left (empty
        cloud, all NaN, nothing inside the crop, no collision-free hand).
        """
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        pts, normals = self.preprocess(cloud, centre, radius)
        return self.search(pts, normals, self.draw_samples(pts, rng), neighbourhood).grasps

    def search(
        self,
        points: FloatArray,
        normals: FloatArray,
        samples: FloatArray,
        neighbourhood: TargetNeighbourhood | None = None,
    ) -> SearchResult:
        """Local frames and hand search at ``samples`` over the (preprocessed) ``points``.

        With ``neighbourhood``, only hands that can land inside it are searched and only the
        candidates inside it are returned (see the module docstring); the result's ``frames``
        are then NaN for the samples that :meth:`reachable_samples` rules out (never computed).
        """
        if neighbourhood is not None and not isinstance(neighbourhood, TargetNeighbourhood):
            raise TypeError(f"neighbourhood must be a TargetNeighbourhood or None, got {type(neighbourhood).__name__}")
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
        samples = np.asarray(samples, dtype=np.float64).reshape(-1, 3)
        if neighbourhood is None or len(samples) == 0 or len(points) == 0:
            frames = compute_local_frames(points, normals, samples, self.params.nn_radius)
            if len(samples) == 0 or len(points) == 0:
                return SearchResult(GraspSet.empty(), np.zeros(0, np.int64), np.zeros(0, np.int64), frames)
            return self._hand_search(points, frames)
        # Frames only where a hand may reach the target (each frame depends on its sample alone).
        near = np.nonzero(self.reachable_samples(samples, neighbourhood))[0]
        near_frames = compute_local_frames(points, normals, samples[near], self.params.nn_radius)
        frames = LocalFrames(samples, *(np.full((len(samples), 3), np.nan) for _ in range(3)))
        frames.normals[near], frames.binormals[near], frames.curvature_axes[near] = (
            near_frames.normals,
            near_frames.binormals,
            near_frames.curvature_axes,
        )
        if len(near) == 0:
            return SearchResult(GraspSet.empty(), np.zeros(0, np.int64), np.zeros(0, np.int64), frames)
        found = self._hand_search(points, near_frames, self.reachable_hands(near_frames, neighbourhood))
        index = np.nonzero(neighbourhood.mask(found.grasps))[0]
        return SearchResult(
            found.grasps.subset(index), near[found.sample_index[index]], found.orientation_index[index], frames
        )

    def hand_rotations(self, frames: LocalFrames) -> FloatArray:
        """``(S, O, 3, 3)`` rotation of every (sample, orientation) hand (fixed before the search)."""
        return np.einsum("sij,ojk->soik", frames.hand_base_rotations(), self._orientation_rotations)

    def _centre_rectangle(self, hand_depth: float) -> tuple[float, float, float, float]:
        """``(x_lo, x_hi, y_lo, y_hi)``: the grasp centres the search can give, in the hand frame
        relative to the sample (``z = 0``): x over the push-forward steps, y over the placements."""
        x_lo, x_hi = (b + hand_depth / 2.0 for b in self._bottom_range)
        return x_lo, x_hi, self._lateral_range[0], self._lateral_range[1]

    def reachable_samples(self, samples: FloatArray, neighbourhood: TargetNeighbourhood) -> NDArray[np.bool_]:
        """``(S,)``: which samples may have a hand inside ``neighbourhood`` (before their frames).

        A hand within ``max_angle`` of the target's rotation ``R_t`` (or of ``R_t`` turned 180 deg
        about the approach, ``R_t F``) moves any hand-frame offset ``v`` by at most
        ``2 sin(max_angle / 2) |v|`` from ``R_t v`` (``R_t F v``). So a sample whose centre
        rectangle, placed with ``R_t`` and with ``R_t F``, stays farther than
        ``max_distance + 2 sin(max_angle / 2) max|v|`` from the target centre has no hand inside.
        """
        nb = neighbourhood
        x_lo, x_hi, y_lo, y_hi = self._centre_rectangle(nb.hand_depth)
        reach = math.hypot(max(abs(x_lo), abs(x_hi)), max(abs(y_lo), abs(y_hi)))
        bound = nb.max_distance + 2.0 * math.sin(min(nb.max_angle, math.pi) / 2.0) * reach + _PREFILTER_SLACK
        local = numerics.matmul(
            nb.centre - np.asarray(samples, dtype=np.float64).reshape(-1, 3), nb.target_pose[:3, :3]
        )
        dx = np.maximum(np.maximum(x_lo - local[:, 0], local[:, 0] - x_hi), 0.0)
        gap2 = dx * dx + local[:, 2] ** 2
        best = np.full(len(local), np.inf)
        for lo, hi in ((y_lo, y_hi), (-y_hi, -y_lo)):  # R_t and R_t F (F negates y and z; z = 0 stays)
            dy = np.maximum(np.maximum(lo - local[:, 1], local[:, 1] - hi), 0.0)
            best = np.minimum(best, dy * dy)
        return gap2 + best <= bound * bound

    def reachable_hands(self, frames: LocalFrames, neighbourhood: TargetNeighbourhood) -> NDArray[np.bool_]:
        """``(S, O)``: which hands can end up inside ``neighbourhood`` (a conservative test).

        A hand is kept when its rotation is within ``max_angle`` of the target's (symmetric) and
        the target's grasp centre lies within ``max_distance`` of the set of grasp centres its
        finger placements and push-forward steps can give: ``sample + R (x, y, 0)`` with ``x``
        from the shallowest to the deepest bite plus half the hand depth and ``y`` over the
        placements' lateral offsets (a rectangle containing every centre the search can pick).
        Both bounds carry a 1e-9 slack, so rounding never drops a hand on the boundary.
        """
        nb = neighbourhood
        # A hand's rotation is B Q (base frame B of its sample, orientation Q). With M = B^T T
        # (T the target's rotation), trace(T^T B Q) = sum_ij M_ij Q_ij, and the flipped target's
        # (T F, F = diag(1, -1, -1)) is the same sum over Q F: two small matrix products instead of
        # the (S, O, 3, 3) rotations. The angle (arccos, decreasing) is that of the larger trace.
        # Rounding differs from grasp_rotation_distance by ~1e-16, far inside the 1e-9 slack.
        base = frames.hand_base_rotations()  # (S, 3, 3)
        q = self._orientation_rotations  # (O, 3, 3)
        n_s, n_o = len(base), len(q)
        m = np.einsum("sji,jk->sik", base, nb.target_pose[:3, :3]).reshape(n_s, 9)
        flip = np.diag(FLIP_ABOUT_APPROACH)
        trace = np.maximum(numerics.matmul(m, q.reshape(n_o, 9).T), numerics.matmul(m, (q * flip).reshape(n_o, 9).T))
        angle = numerics.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0))
        # Target centre in each hand frame: (B Q)^T (c - p) = Q^T (B^T (c - p)).
        offset = np.einsum("sji,sj->si", base, nb.centre - frames.samples)  # (S, 3)
        local = numerics.matmul(offset, q.transpose(1, 0, 2).reshape(3, n_o * 3)).reshape(n_s, n_o, 3)
        x_lo, x_hi, y_lo, y_hi = self._centre_rectangle(nb.hand_depth)
        dx = np.maximum(np.maximum(x_lo - local[..., 0], local[..., 0] - x_hi), 0.0)
        dy = np.maximum(np.maximum(y_lo - local[..., 1], local[..., 1] - y_hi), 0.0)
        gap2 = dx * dx + dy * dy + local[..., 2] ** 2
        return (angle <= nb.max_angle + _PREFILTER_SLACK) & (gap2 <= (nb.max_distance + _PREFILTER_SLACK) ** 2)

    # ------------------------------------------------------------------ hand search
    def _hand_search(
        self, points: FloatArray, frames: LocalFrames, allowed: NDArray[np.bool_] | None = None
    ) -> SearchResult:
        """Hand search of every (sample, orientation) hand, or of those ``allowed`` ``(S, O)``."""
        base = frames.hand_base_rotations()  # (S, 3, 3)
        active = np.arange(len(base)) if allowed is None else np.nonzero(allowed.any(axis=1))[0]
        if len(active) == 0:
            return SearchResult(GraspSet.empty(), np.zeros(0, np.int64), np.zeros(0, np.int64), frames)
        # Only samples with a hand to search take part (all of them without a filter).
        act_samples, act_base = frames.samples[active], base[active]
        act_allowed = None if allowed is None else np.ascontiguousarray(allowed[active].T)  # (O, S_active)
        n_s, n_p = len(active), len(points)
        n_o = len(self._angles)
        points32 = np.ascontiguousarray(points.T, dtype=np.float32)
        # Samples per dense neighbour search: (samples x points x 3) float32 stays below ~0.5 MB
        # (larger temporaries are several times slower per element on the machines measured).
        dense_chunk = max(1, (4 * self.params.max_pairs) // (3 * max(n_p, 1)))
        # Pairs per sub-chunk: each pair is evaluated in every orientation; rotating about the
        # normal, only about a third of the (uncropped) pairs lie within the hand's height.
        per_chunk = max(1, self.params.max_pairs // (n_o if self.params.hand_axis == "curvature" else max(1, n_o // 3)))
        found = []
        for start in range(0, n_s, dense_chunk):
            stop = min(start + dense_chunk, n_s)
            seg, coords = self._neighbours(points32, act_samples[start:stop], act_base[start:stop])
            # Split into sub-chunks of about max_pairs (pair, orientation) elements, so that the
            # per-pair arrays stay in cache.
            counts = np.bincount(seg, minlength=stop - start)
            bounds = np.concatenate([[0], np.cumsum(counts)])
            first = 0
            while first < stop - start:
                limit = bounds[first] + per_chunk
                last = max(first + 1, int(np.searchsorted(bounds, limit, side="right")) - 1)
                last = min(last, stop - start)
                lo, hi = bounds[first], bounds[last]
                sl = slice(start + first, start + last)
                sub_allowed = None if act_allowed is None else act_allowed[:, sl]
                for s_idx, *rest in self._evaluate(
                    seg[lo:hi] - first, coords[:, lo:hi], act_samples[sl], act_base[sl], sub_allowed
                ):
                    found.append((active[s_idx + start + first], *rest))
                first = last
        if not found:
            return SearchResult(GraspSet.empty(), np.zeros(0, np.int64), np.zeros(0, np.int64), frames)
        s_idx, o_idx, steps, chosen, width = (np.concatenate(col) for col in zip(*found))
        order = np.lexsort((o_idx, s_idx))
        s_idx, o_idx, steps, chosen, width = s_idx[order], o_idx[order], steps[order], chosen[order], width[order]
        return SearchResult(
            GraspSet(self._poses(frames, base, s_idx, o_idx, steps, chosen), width), s_idx, o_idx, frames
        )

    def _poses(
        self, frames: LocalFrames, base: FloatArray, s_idx: NDArray, o_idx: NDArray, steps: NDArray, chosen: NDArray
    ) -> FloatArray:
        """Hand poses: base frame rotated by the orientation, palm at the deepest bite."""
        h, p = self.hand, self.params
        c, s = self._cos[o_idx], self._sin[o_idx]
        rot = np.zeros((len(s_idx), 3, 3))
        if p.hand_axis == "curvature":
            rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
        else:
            rot[:, 0, 0], rot[:, 1, 1], rot[:, 1, 2], rot[:, 2, 1], rot[:, 2, 2] = 1.0, c, -s, s, c
        rotation = numerics.batched_matmul(base[s_idx], rot)
        bottom = h.init_bite + steps * p.deepen_step - h.hand_depth
        lateral = self._left_lo[chosen] + 0.5 * (h.finger_width + self._step * (p.num_finger_placements - 1))
        local = np.stack([bottom, lateral, np.zeros(len(s_idx))], axis=1)
        position = frames.samples[s_idx] + np.einsum("sij,sj->si", rotation, local)
        return make_pose(rotation, position)

    def _neighbours(self, points: NDArray, samples: FloatArray, base: FloatArray) -> tuple[NDArray, NDArray]:
        """(sample, point) pairs within the search radius, in each sample's base hand frame.

        ``points`` is float32 ``(3, N)``. Returns ``seg`` (sample index of each pair, sorted)
        and float32 ``(4, P)`` coordinates with a row of ones. For the curvature axis the pairs are also cropped
        to the hand height, which rotating about that axis leaves unchanged.
        """
        f32 = np.float32
        n_s = len(samples)
        coords = (base.transpose(0, 2, 1).reshape(-1, 3).astype(f32) @ points).reshape(n_s, 3, -1)
        coords -= np.einsum("si,sik->sk", samples, base).astype(f32)[:, :, None]
        x_all, y_all, z_all = coords[:, 0], coords[:, 1], coords[:, 2]
        near = x_all * x_all + y_all * y_all + z_all * z_all < f32(self._radius**2)
        if self.params.hand_axis == "curvature":
            near &= np.abs(z_all) < f32(self.hand.hand_height)
        # Flat gathers (several times faster than 2-D boolean indexing): pair (s, k) is element
        # s * n_p + k of ``near`` and its x, y, z are elements s * 3 n_p + (0, 1, 2) n_p + k.
        n_p = coords.shape[2]
        flat = np.flatnonzero(near)
        seg = flat // n_p
        at = flat + seg * (2 * n_p)
        coords_flat = coords.reshape(-1)
        xyz1 = np.empty((4, len(seg)), dtype=f32)
        for row in range(3):
            np.take(coords_flat, at, out=xyz1[row])
            at += n_p
        xyz1[3] = 1.0
        return seg, xyz1

    def _evaluate(
        self, seg: NDArray, xyz1: NDArray, samples: FloatArray, base: FloatArray, allowed: NDArray | None = None
    ) -> list:
        """Hand search for a few samples, all orientations at once, from their neighbour pairs.

        Every (orientation ``o``, sample ``s``, neighbour) triple is reduced to two numbers:
        its bite level ``u = (x_h - init_bite) / deepen_step + 1`` (a point inside a finger at
        level ``floor(u) = q`` collides at bite ``init_bite + j * deepen_step`` iff ``j >= q``)
        and its lateral position ``t`` on GPD's finger grid (left finger ``i`` is slot ``i``,
        right finger ``i`` slot ``n - 1 + i``: the two finger rows share one grid of pitch
        ``(outer_diameter - finger_width) / (n - 1)``). A histogram over (o, s, slot, level)
        then gives every finger's collision-free depth. ``xyz1`` is float32 ``(4, P)``: the pairs'
        base-frame coordinates and a row of ones. ``allowed`` ``(O, S)`` (optional) restricts the
        search to those hands; each hand's result is the same with or without it.
        """
        h, p = self.hand, self.params
        f32 = np.float32
        n_s = len(samples)
        n = p.num_finger_placements
        n_slots = 2 * n - 1
        n_pad = n_slots + 2  # slot -1 and slot n_slots collect points outside the grid
        k_max = self._k_max
        n_lvl = k_max + 2
        n_o = len(self._angles)
        init_bite, depth, dstep, step = h.init_bite, h.hand_depth, p.deepen_step, self._step
        ratio = h.finger_width / step
        about_curvature = p.hand_axis == "curvature"
        n_pairs = len(seg)
        if n_pairs == 0:
            return []
        n_os = n_o * n_s
        # One matrix product gives u and t for every orientation (rows of u, then of t). The
        # (orientation, sample) pairs are laid out flat, each (o, s) segment contiguous.
        ut = self._ut_rows @ xyz1
        os_grid = (np.arange(n_o, dtype=np.int32) * n_s)[:, None] + seg.astype(np.int32)[None, :]  # (O, P)
        if about_curvature and allowed is None:
            u, t = ut[:n_o].ravel(), ut[n_o:].ravel()
            os_index = os_grid.ravel()
            counts = np.tile(np.bincount(seg, minlength=n_s), n_o)
        else:  # rotating about the approach moves points in and out of the hand's height
            take = (
                allowed[:, seg]
                if about_curvature and allowed is not None
                else np.abs(self._z_rows @ xyz1) < f32(h.hand_height)
            )
            if not about_curvature and allowed is not None:
                take &= allowed[:, seg]
            # (o, p) in row-major order, as np.nonzero(take); flat gathers from the (2 O, P) ut.
            flat = np.flatnonzero(take)
            ut_flat = ut.reshape(-1)
            u, t = ut_flat[flat], ut_flat[flat + n_o * n_pairs]
            os_index = os_grid.reshape(-1)[flat]
            counts = np.bincount(os_index, minlength=n_os)
        has_pairs = counts > 0
        starts = (np.cumsum(counts) - counts)[has_pairs]
        if len(u) == 0:
            return []

        # Palm: a point behind the palm at the initial bite rules the orientation out; at least
        # one point must lie in front of the initial fingertip line.
        u_min = np.full(n_os, np.inf)
        u_min[has_pairs] = np.minimum.reduceat(u, starts)
        min_x = init_bite + (u_min - 1.0) * dstep
        usable = (min_x >= init_bite - depth) & (min_x < init_bite)
        if not np.any(usable):
            return []
        # Histogram of (o, s, slot, level) over the points inside a finger slot.
        np.clip(u, 0, k_max + 1, out=u)
        lvl = u.astype(np.int8)
        if self._clip_t:  # a search radius beyond the finger grid
            np.clip(t, 0, n_pad - 0.5, out=t)
        whole = np.floor(t)
        slot = whole.astype(np.int32)  # padded slot = grid slot + 1
        frac = t - whole
        stride = n_pad * n_lvl
        key = os_index * np.int32(stride)
        key += lvl
        trash = np.int32(n_os * stride)
        # Points between fingers are moved to a second block of bins (arithmetic masking is
        # several times faster than np.where here).
        if self._n_sub == 1:
            key += slot * np.int32(n_lvl)
            key += (frac >= ratio) * trash
            keys = key
        else:  # overlapping fingers: a point can sit in several slots
            keys = np.concatenate(
                [
                    key + np.maximum(slot - j, 0) * np.int32(n_lvl) + (frac + j >= ratio) * trash
                    for j in range(self._n_sub)
                ]
            )
        hist = np.bincount(keys, minlength=2 * int(trash))
        hist = hist[:trash].reshape(n_os, n_pad, n_lvl)[:, 1:-1]
        hist[:, :, k_max + 1] = 1  # sentinel: an empty slot never collides
        slot_lvl = np.argmax(hist > 0, axis=2)  # first bite level at which the slot collides
        left_lvl, right_lvl = slot_lvl[:, :n], slot_lvl[:, n - 1 :]
        free = (left_lvl > 0) & (right_lvl > 0) & usable[:, None]
        count = free.sum(axis=1)
        ok = count > 0
        if not np.any(ok):
            return []
        # Middle free placement (GPD: the ceil(count / 2)-th one).
        rank = np.cumsum(free, axis=1)
        chosen = np.argmax(free & (rank == ((count + 1) // 2)[:, None]), axis=1)
        rows = np.arange(n_os)
        # Push forward: deepest level with the chosen fingers free and nothing behind the palm.
        with np.errstate(invalid="ignore"):
            palm_lvl = np.floor((min_x + depth - init_bite) / dstep + 1e-6)
        palm_lvl = np.where(np.isfinite(palm_lvl), palm_lvl, 0.0)
        steps = np.minimum(np.minimum(left_lvl[rows, chosen], right_lvl[rows, chosen]) - 1, palm_lvl)
        steps = np.where(ok, np.clip(steps, 0, k_max), -1).astype(np.intp)
        # Closing region: between the inner faces (t in (chosen + 1 + ratio, chosen + n)), from
        # the palm to the fingertips (level <= steps).
        mid = (chosen + 0.5 * (1.0 + ratio + n)).astype(f32)
        inside = np.abs(t - np.repeat(mid, counts)) < f32(0.5 * (n - 1.0 - ratio))
        inside &= lvl <= np.repeat(steps.astype(np.int8), counts)
        outside = (~inside) * f32(1e9)  # t lies in [0, n_pad]: 1e9 marks "not in the region"
        t_min = np.full(n_os, np.inf)
        t_max = np.full(n_os, -np.inf)
        t_min[has_pairs] = np.minimum.reduceat(t + outside, starts)
        t_max[has_pairs] = np.maximum.reduceat(t - outside, starts)
        t_min[t_min > 1e8] = np.inf
        t_max[t_max < -1e8] = -np.inf
        width = (t_max - t_min) * step
        with np.errstate(invalid="ignore"):
            keep = ok & np.isfinite(width) & (width <= h.max_aperture)
        idx = np.nonzero(keep)[0]
        if len(idx) == 0:
            return []
        o_idx, s_idx = np.divmod(idx, n_s)
        return [(s_idx, o_idx, steps[idx], chosen[idx], width[idx])]
