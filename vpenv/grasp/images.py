"""GPD grasp images: the closing volume of each hand, projected three ways (ten Pas et al. 2017).

For each grasp the points inside the image volume (hand frame, palm at the origin:
``0 < x < depth``, ``|y| < outer_diameter / 2``, ``|z| < height``) are normalised to the unit
cube and binned on a ``size x size`` grid in three projections, as GPD's ``ImageStrategy`` does:

* projection 1 looks along the hand axis z (rows = approach x, columns = closing y),
* projection 2 looks along the approach x (rows = hand axis z, columns = closing y),
* projection 3 looks along the closing y (rows = hand axis z, columns = approach x).

Each projection gives five channels: the mean absolute normal components ``|n_x|, |n_y|, |n_z|``
in the hand frame (3), the mean depth along the viewing axis reversed so near is bright (1), and
the occluded space (1). Every channel group is dilated with a 3x3 maximum and min-max normalised
to ``[0, 255]`` per image, like GPD. Channel layout of the 15-channel image:
``[p1: nx ny nz depth occ, p2: ..., p3: ...]``; 12 channels drop the three occlusion channels;
3 channels are the normals of projection 1. :func:`select_channels` slices a 15-channel image
into either variant, and gives exactly what :func:`grasp_images` computes for it directly.

Occluded space (an approximation of GPD's ``calculateShadow``): GPD extrudes every observed point
away from the camera by ``shadow_length`` and voxelises the result at 3 mm. Here a range buffer
of the cloud is built once per call on a tangent-plane grid of a virtual camera at
``cloud.camera_position``; a point of the image volume is occluded when some observed point lies
on its ray in front of it, at most ``shadow_length`` nearer to the camera. The image volume is
sampled on a regular ``ceil(size/3)^3`` grid in the hand frame (one sample every third pixel,
which the 3x3 dilation closes), so the channel has the 3x3-pixel texture of GPD's voxel shadows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from vpenv.grasp.grasps import GraspSet
from vpenv.pointcloud import PointCloud

#: Channel counts GPD supports here.
CHANNEL_VARIANTS = (15, 12, 3)
#: Pixels per cell of the grid on which occluded space is sampled (5 px = 5 mm x 8 mm x 3 mm).
OCCLUSION_CELL_PIXELS = 5
#: Indices into a 15-channel image for each variant.
CHANNEL_INDEX: dict[int, tuple[int, ...]] = {
    15: tuple(range(15)),
    12: (0, 1, 2, 3, 5, 6, 7, 8, 10, 11, 12, 13),
    3: (0, 1, 2),
}


@dataclass(frozen=True)
class ImageParams:
    """Grasp image geometry (GPD's ``image_geometry`` defaults, metres).

    Attributes:
        outer_diameter: extent of the image volume along the closing direction.
        depth: extent along the approach direction, from the palm.
        height: half extent along the hand axis.
        size: image side in pixels.
        channels: 15, 12 or 3 (see module docstring).
        shadow_length: how far behind an observed point space counts as occluded (GPD uses the
            image's outer diameter).
    """

    outer_diameter: float = 0.10
    depth: float = 0.06
    height: float = 0.02
    size: int = 60
    channels: int = 15
    shadow_length: float = 0.10

    def __post_init__(self) -> None:
        for name in ("outer_diameter", "depth", "height", "shadow_length"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"ImageParams.{name} must be a positive number, got {value!r}")
        if not isinstance(self.size, (int, np.integer)) or self.size < 4:
            raise ValueError(f"ImageParams.size must be an integer >= 4, got {self.size!r}")
        if self.channels not in CHANNEL_VARIANTS:
            raise ValueError(f"ImageParams.channels must be one of {CHANNEL_VARIANTS}, got {self.channels!r}")

    @property
    def bounding_radius(self) -> float:
        """Radius of the sphere around the volume's centre that contains the whole volume."""
        return math.sqrt((self.depth / 2) ** 2 + (self.outer_diameter / 2) ** 2 + self.height**2)


def select_channels(images: NDArray, channels: int) -> NDArray:
    """Slice 15-channel images ``(N, 15, S, S)`` into the 15, 12 or 3 channel variant."""
    if channels not in CHANNEL_INDEX:
        raise ValueError(f"channels must be one of {CHANNEL_VARIANTS}, got {channels!r}")
    images = np.asarray(images)
    if images.ndim != 4 or images.shape[1] != 15:
        raise ValueError(f"expected 15-channel images (N, 15, S, S), got shape {images.shape}")
    if channels == 15:
        return images
    return images[:, list(CHANNEL_INDEX[channels])]


#: 15-channel indices whose pixels swap columns when the scene is mirrored in the hand's x-z
#: plane (closing direction y -> -y): projections 1 and 2 have the closing direction as columns.
MIRROR_FLIPPED_CHANNELS = frozenset(range(10))
#: Channels the stored image cannot be mirrored from: projection 3's depth along y changes in
#: value, and the occlusion channels are sampled on grids (range buffer, 3-pixel cells) that are
#: not symmetric under the reflection.
MIRROR_INEXACT_CHANNELS = frozenset({4, 9, 13, 14})


def mirror_grasp_images(images: NDArray, channels: int) -> NDArray:
    """The grasp images of the scene mirrored in the hand's approach/hand-axis plane (y -> -y).

    A mirror image of a grasp is a grasp of the mirror image of the object: the antipodal test
    and the hand's collisions are invariant under the reflection, so the label carries over and
    the mirror is a label-preserving augmentation. Projections 1 and 2 swap their columns;
    projection 3 keeps its pixels, but its depth channel (along y) changes in value, and the
    occlusion channels are sampled on grids that are not mirror-symmetric; neither can be
    recovered from the stored image. So only channel sets without them (the 3-channel
    variant) can be mirrored exactly.

    Raises:
        ValueError: for a variant holding projection 3's depth channel (12 and 15 channels).
    """
    if channels not in CHANNEL_INDEX:
        raise ValueError(f"channels must be one of {CHANNEL_VARIANTS}, got {channels!r}")
    index = CHANNEL_INDEX[channels]
    if MIRROR_INEXACT_CHANNELS & set(index):
        raise ValueError(f"the {channels}-channel variant cannot be mirrored exactly (projection 3's depth along y)")
    images = np.asarray(images)
    if images.ndim != 4 or images.shape[1] != len(index):
        raise ValueError(f"expected {channels}-channel images (N, {channels}, S, S), got shape {images.shape}")
    out = images.copy()
    flip = [i for i, c in enumerate(index) if c in MIRROR_FLIPPED_CHANNELS]
    out[:, flip] = images[:, flip, :, ::-1]
    return out


def grasp_images(
    cloud: PointCloud,
    grasps: GraspSet,
    params: ImageParams = ImageParams(),
    chunk_size: int = 64,
) -> NDArray[np.uint8]:
    """Grasp images ``(N, params.channels, size, size)`` uint8 for ``grasps`` on ``cloud``.

    ``cloud`` needs normals (facing its camera); the cloud the candidates were sampled from
    (cropped, voxelised) is the intended input. Grasps whose volume holds no point get an
    all-zero image. Work is vectorised over grasps and points, in chunks of ``chunk_size``
    grasps to bound memory.

    Raises:
        ValueError: if the cloud has no normals or holds non-finite values.
    """
    n_grasps = len(grasps)
    size = int(params.size)
    out = np.zeros((n_grasps, params.channels, size, size), dtype=np.uint8)
    if n_grasps == 0 or cloud.is_empty:
        return out
    if cloud.normals is None:
        raise ValueError("grasp_images needs a cloud with normals (estimate them first)")
    if not (np.all(np.isfinite(cloud.points)) and np.all(np.isfinite(cloud.normals))):
        raise ValueError("grasp_images: the cloud holds non-finite points or normals")
    if not np.all(np.isfinite(grasps.poses)):
        raise ValueError("grasp_images: the grasps hold non-finite poses")

    points = cloud.points
    normals = cloud.normals
    tree = cKDTree(points)
    occlusion = _RangeBuffer(cloud, params.shadow_length) if params.channels == 15 else None
    rot = grasps.poses[:, :3, :3]
    pos = grasps.poses[:, :3, 3]
    centres = pos + rot[:, :, 0] * (params.depth / 2.0)
    neighbours = tree.query_ball_point(centres, params.bounding_radius + 1e-9, return_sorted=False)

    for start in range(0, n_grasps, chunk_size):
        stop = min(start + chunk_size, n_grasps)
        out[start:stop] = _chunk_images(
            points, normals, rot[start:stop], pos[start:stop], neighbours[start:stop], params, occlusion
        )
    return out


def _chunk_images(
    points: NDArray,
    normals: NDArray,
    rot: NDArray,
    pos: NDArray,
    neighbours: NDArray,
    params: ImageParams,
    occlusion: "_RangeBuffer | None",
) -> NDArray[np.uint8]:
    n = len(rot)
    size = params.size
    counts = np.fromiter((len(nb) for nb in neighbours), dtype=np.int64, count=n)
    result = np.zeros((n, params.channels, size, size), dtype=np.uint8)
    if counts.sum() == 0:
        return result
    # The chunk's grasps are transformed against the union of their neighbourhoods at once
    # (dense batched matmul); candidates come grouped by sample, so the union stays small.
    union = np.unique(np.concatenate([np.asarray(nb, dtype=np.int64) for nb in neighbours]))
    sub_points = points[union]
    local = np.matmul(sub_points[None] - pos[:, None, :], rot)  # R^T (p - t), float64
    x, y, z = local[..., 0], local[..., 1], local[..., 2]
    half_od = params.outer_diameter / 2.0
    inside = (x > 0.0) & (x < params.depth) & (y > -half_od) & (y < half_od) & (z > -params.height) & (z < params.height)
    grasp_index, sub_index = np.nonzero(inside)
    unit = _to_unit(local[grasp_index, sub_index], params)
    # Guard against rounding at the faces: GPD's strict bounds, expressed in unit coordinates.
    unit = np.clip(unit, 0.0, np.nextafter(1.0, 0.0))
    point_index = union[sub_index]
    local_normals = np.abs(np.einsum("kji,kj->ki", rot[grasp_index], normals[point_index]))

    projections = 1 if params.channels == 3 else 3
    flat_result = result.reshape(n, params.channels, size * size)
    for proj in range(projections):
        rows, cols, depth = _project(unit, proj, size)
        key = (grasp_index * size + rows) * size + cols
        cells, inverse, counts_per_cell = np.unique(key, return_inverse=True, return_counts=True)
        owner = cells // (size * size)
        pixel = cells % (size * size)
        normal_means = np.stack(
            [np.bincount(inverse, weights=local_normals[:, k], minlength=len(cells)) for k in range(3)], axis=1
        ) / counts_per_cell[:, None]
        base = proj * (5 if params.channels == 15 else 4)
        _scatter(flat_result, owner, pixel, normal_means, base, n)
        if params.channels == 3:
            break
        mean_depth = np.bincount(inverse, weights=depth, minlength=len(cells)) / counts_per_cell
        _scatter(flat_result, owner, pixel, (1.0 - mean_depth)[:, None], base + 3, n)
    if occlusion is not None:
        _occlusion_channels(result, rot, pos, params, occlusion)
    _dilate_in_place(result)
    return result


def _scatter(
    flat_result: NDArray[np.uint8], owner: NDArray, pixel: NDArray, values: NDArray, channel: int, n: int
) -> None:
    """Write per-cell values ``(K, m)`` into channels ``channel..channel+m``, scaled per grasp.

    Each grasp's channel group is divided by its maximum and mapped to 0..255 (GPD's min-max
    normalisation, with the minimum taken as 0: every grasp image has empty pixels, value 0).
    """
    if len(owner) == 0:
        return
    peak = np.zeros(n)
    np.maximum.at(peak, owner, values.max(axis=1))
    scale = np.where(peak > 0, 255.0 / np.where(peak > 0, peak, 1.0), 0.0)[owner]
    scaled = np.rint(values * scale[:, None]).astype(np.uint8)
    for k in range(values.shape[1]):
        flat_result[owner, channel + k, pixel] = scaled[:, k]


def _to_unit(local: NDArray, params: ImageParams) -> NDArray:
    """Hand-frame points ``(..., 3)`` -> unit-cube coordinates (GPD's transformPointsToUnitImage)."""
    scale = np.array([1.0 / params.depth, 1.0 / params.outer_diameter, 0.5 / params.height], dtype=local.dtype)
    shift = np.array([0.0, 0.5, 0.5], dtype=local.dtype)
    return local * scale + shift


def _project(unit: NDArray, proj: int, size: int) -> tuple[NDArray, NDArray, NDArray]:
    """Pixel rows, columns and depth value of unit-cube points in projection ``proj``.

    GPD's projections swap coordinate rows ``(0, 2)`` then ``(1, 2)``: (x, y, z) -> (z, y, x)
    -> (z, x, y); the first coordinate is vertical (row ``size - 1 - cell``), the second
    horizontal and the third the depth.
    """
    order = ((0, 1, 2), (2, 1, 0), (2, 0, 1))[proj]
    vertical = np.minimum(np.floor(unit[:, order[0]] * size).astype(np.int64), size - 1)
    horizontal = np.minimum(np.floor(unit[:, order[1]] * size).astype(np.int64), size - 1)
    return size - 1 - vertical, horizontal, unit[:, order[2]]


def _dilate_in_place(images: NDArray[np.uint8]) -> None:
    """3x3 grey dilation (maximum) over the last two axes, zero outside the image."""
    original = images.copy()
    np.maximum(images[..., :-1], original[..., 1:], out=images[..., :-1])
    np.maximum(images[..., 1:], original[..., :-1], out=images[..., 1:])
    np.copyto(original, images)
    np.maximum(images[..., :-1, :], original[..., 1:, :], out=images[..., :-1, :])
    np.maximum(images[..., 1:, :], original[..., :-1, :], out=images[..., 1:, :])


class _RangeBuffer:
    """Nearest observed range per ray of a virtual camera at the cloud's camera position."""

    def __init__(self, cloud: PointCloud, shadow_length: float) -> None:
        self.shadow_length = shadow_length
        self.camera = cloud.camera_position
        rel = cloud.points - self.camera
        forward = rel.mean(axis=0)
        norm = np.linalg.norm(forward)
        forward = forward / norm if norm > 1e-9 else np.array([0.0, 0.0, 1.0])
        helper = np.array([0.0, 0.0, 1.0]) if abs(forward[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        right = np.cross(forward, helper)
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        self.basis = np.stack([right, down, forward], axis=0)  # world -> virtual camera
        cam = rel @ self.basis.T
        valid = cam[:, 2] > 1e-6
        cam = cam[valid]
        self.empty = len(cam) == 0
        if self.empty:
            return
        tangent = cam[:, :2] / cam[:, 2:3]
        ranges = np.linalg.norm(cam, axis=1)
        # Grid pitch: 1.5x the median angular spacing of neighbouring points (no holes inside
        # the surface, edges still sharp).
        if len(tangent) > 1:
            spacing, _ = cKDTree(tangent).query(tangent, k=2)
            pitch = 1.5 * float(np.median(spacing[:, 1]))
        else:
            pitch = 0.0
        self.pitch = max(pitch, 1e-4)
        self.origin = tangent.min(axis=0) - self.pitch
        cells = np.floor((tangent - self.origin) / self.pitch).astype(np.int64)
        self.shape = tuple(cells.max(axis=0) + 2)
        buffer = np.full(self.shape[0] * self.shape[1], np.inf)
        np.minimum.at(buffer, cells[:, 0] * self.shape[1] + cells[:, 1], ranges)
        self.buffer = buffer.astype(np.float32)

    def occluded_local(self, rot: NDArray, pos: NDArray, local: NDArray) -> NDArray[np.bool_]:
        """Occlusion ``(G, K)`` of hand-frame points ``local (K, 3)`` of grasps ``(rot, pos)``.

        A point is occluded when it lies behind an observed point on its ray (by more than a
        3 mm margin, so the surface itself is free) and at most ``shadow_length`` behind it.
        """
        n, k = len(rot), len(local)
        if self.empty or n == 0:
            return np.zeros((n, k), dtype=bool)
        to_cam = np.einsum("ab,gbc->gac", self.basis, rot).astype(np.float32)  # hand -> virtual camera
        offset = ((pos - self.camera) @ self.basis.T).astype(np.float32)
        cam = np.matmul(local.astype(np.float32)[None], to_cam.transpose(0, 2, 1))
        cam += offset[:, None, :]
        x, y, z = cam[..., 0], cam[..., 1], cam[..., 2]
        in_front = z > 1e-6
        inv = np.where(in_front, 1.0 / np.where(in_front, z, 1.0), 0.0).astype(np.float32)
        col = np.floor((x * inv - self.origin[0]) / self.pitch).astype(np.int64)
        row = np.floor((y * inv - self.origin[1]) / self.pitch).astype(np.int64)
        ok = in_front & (col >= 0) & (col < self.shape[0]) & (row >= 0) & (row < self.shape[1])
        flat = np.where(ok, col * self.shape[1] + row, 0)
        nearest = np.where(ok, self.buffer[flat], np.inf)
        ranges = np.sqrt(x * x + y * y + z * z)
        margin = 0.003  # the observed surface itself is not occluded space
        return (ranges > nearest + margin) & (ranges <= nearest + self.shadow_length)

    def occluded(self, world: NDArray) -> NDArray[np.bool_]:
        """Whether each world point ``(N, 3)`` is occluded (see :meth:`occluded_local`)."""
        return self.occluded_local(np.eye(3)[None], np.zeros((1, 3)), np.asarray(world, dtype=np.float64))[0]


def _occlusion_channels(
    result: NDArray[np.uint8], rot: NDArray, pos: NDArray, params: ImageParams, occlusion: _RangeBuffer
) -> None:
    """Fill channels 4, 9, 14 of ``result`` with the occluded space of each grasp's volume.

    The unit cube is sampled on a ``cells^3`` grid (``cells = size / OCCLUSION_CELL_PIXELS``);
    each projection's pixel shows the fraction of its column (along that projection's viewing
    axis) that is occluded, upsampled to ``size`` by repetition, then dilated and normalised
    like the other channels.
    """
    n = len(rot)
    size = params.size
    cells = max(2, int(math.ceil(size / OCCLUSION_CELL_PIXELS)))
    axis = (np.arange(cells) + 0.5) / cells
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    local = np.empty_like(grid)
    local[:, 0] = grid[:, 0] * params.depth
    local[:, 1] = grid[:, 1] * params.outer_diameter - params.outer_diameter / 2.0
    local[:, 2] = grid[:, 2] * 2.0 * params.height - params.height
    occ = occlusion.occluded_local(rot, pos, local).reshape(n, cells, cells, cells)  # (g, x, y, z)
    # Fraction occluded along each projection's depth axis, as (rows, cols) images.
    # Projection 1: rows = x, cols = y (depth z); 2: rows = z, cols = y (depth x);
    # 3: rows = z, cols = x (depth y). Rows are flipped so unit 0 is the bottom row (GPD).
    fractions = (
        occ.mean(axis=3),  # (g, x, y)
        occ.mean(axis=1).transpose(0, 2, 1),  # (g, z, y)
        occ.mean(axis=2).transpose(0, 2, 1),  # (g, z, x)
    )
    rows = np.minimum((np.arange(size) * cells) // size, cells - 1)
    for proj, frac in enumerate(fractions):
        frac = frac[:, ::-1, :]
        peak = frac.max(axis=(1, 2), keepdims=True)
        scaled = np.rint(frac * np.where(peak > 0, 255.0 / np.where(peak > 0, peak, 1.0), 0.0)).astype(np.uint8)
        result[:, proj * 5 + 4] = scaled[:, rows][:, :, rows]
