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

import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from vpenv import numerics
from vpenv.grasp.grasps import GraspSet
from vpenv.grasp.hand import HandGeometry
from vpenv.pointcloud import PointCloud

#: Channel counts GPD supports here.
CHANNEL_VARIANTS = (15, 12, 3)
#: Pixels per cell of the grid on which occluded space is sampled (5 px = 5 mm x 8 mm x 3 mm).
OCCLUSION_CELL_PIXELS = 5
#: Largest side (cells) of the range buffer behind the occlusion channels; a camera view's
#: buffer is a few hundred cells a side.
RANGE_BUFFER_MAX_SIDE = 2048
#: Grasp images dilated together (a 15-channel block of 8 is about 0.4 MB: every pass of the
#: dilation then runs in the core's cache; a chunk of 64 is about four times slower per image).
DILATION_BLOCK = 8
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


def hand_image_params(hand: HandGeometry, channels: int = 15, size: int = 60) -> ImageParams:
    """The image volume sized to ``hand`` as GPD sizes it to its own: the closing region between
    the open fingers (``inner_diameter`` along the closing direction, also the shadow length),
    ``hand_depth`` along the approach and ``hand_height`` along the hand axis. For the default
    :class:`HandGeometry` this is exactly ``ImageParams(channels=channels, size=size)`` (lengths
    are rounded to the nanometre, so 0.12 - 2 x 0.01 gives 0.10)."""
    inner = round(float(hand.inner_diameter), 9)
    return ImageParams(
        outer_diameter=inner,
        depth=round(float(hand.hand_depth), 9),
        height=round(float(hand.hand_height), 9),
        size=size,
        channels=channels,
        shadow_length=inner,
    )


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

    # Unbalanced, large leaves: quicker to build and to search here; the pairs are sorted below,
    # so the tree's shape cannot change them.
    tree = cKDTree(cloud.points, leafsize=64, balanced_tree=False, compact_nodes=False)
    # Coordinates as contiguous rows (3, N): the per-pair work below gathers 1-D arrays.
    points = np.ascontiguousarray(cloud.points.T)
    normals = np.ascontiguousarray(cloud.normals.T)
    occlusion = _RangeBuffer(cloud, params.shadow_length) if params.channels == 15 else None
    rot = grasps.poses[:, :3, :3]
    pos = grasps.poses[:, :3, 3]
    centres = pos + rot[:, :, 0] * (params.depth / 2.0)
    radius = params.bounding_radius + 1e-9
    lookup = np.empty(min(chunk_size, n_grasps) * size * size, dtype=np.intp)  # scratch, reused per chunk

    for start in range(0, n_grasps, chunk_size):
        stop = min(start + chunk_size, n_grasps)
        grasp_index, point_index = _neighbour_pairs(tree, centres[start:stop], radius)
        if len(grasp_index) == 0:
            continue  # no point near any grasp of the chunk: all-zero images (occlusion too)
        _chunk_images(
            out[start:stop],
            points,
            normals,
            rot[start:stop],
            pos[start:stop],
            grasp_index,
            point_index,
            params,
            occlusion,
            lookup,
        )
    return out


def _neighbour_pairs(tree: cKDTree, centres: NDArray, radius: float) -> tuple[NDArray, NDArray]:
    """Index pairs ``(grasp, point)`` of the points within ``radius`` of each centre.

    Sorted by grasp, then by point: the per-cell sums below then add each grasp's points in
    ascending point order, so the channel means do not depend on the tree's traversal order.
    """
    near = cKDTree(centres).sparse_distance_matrix(tree, radius, output_type="ndarray")
    mask = np.zeros(len(centres) * tree.n, dtype=bool)
    mask[near["i"] * tree.n + near["j"]] = True
    pairs = np.flatnonzero(mask)
    grasp_index = pairs // tree.n
    return grasp_index, pairs - grasp_index * tree.n


def _hand_frame(points: NDArray, rot: NDArray, pos: NDArray, grasp_index: NDArray, point_index: NDArray) -> NDArray:
    """Hand-frame coordinates ``R^T (p - t)`` of the pairs (sorted by grasp), float64 rows ``(3, K)``.

    ``points`` are coordinate rows ``(3, N)``. Summed as ``(R0i d0 + R1i d1) + R2i d2`` with
    elementwise operations (no BLAS kernel, whose rounding depends on the CPU), the rotations
    repeated per pair like :func:`_local_normals`'s.
    """
    bounds = np.searchsorted(grasp_index, np.arange(len(rot) + 1))
    counts = np.diff(bounds)  # pairs per grasp (grasp_index is sorted: repeating beats gathering)
    offsets = np.empty((3, len(grasp_index)))
    for axis in range(3):
        np.take(points[axis], point_index, out=offsets[axis])
        offsets[axis] -= np.repeat(pos[:, axis], counts)
    local = np.empty_like(offsets)
    for i in range(3):
        np.multiply(np.repeat(rot[:, 0, i], counts), offsets[0], out=local[i])
        local[i] += np.repeat(rot[:, 1, i], counts) * offsets[1]
        local[i] += np.repeat(rot[:, 2, i], counts) * offsets[2]
    return local


def _chunk_images(
    result: NDArray[np.uint8],
    points: NDArray,
    normals: NDArray,
    rot: NDArray,
    pos: NDArray,
    grasp_index: NDArray,
    point_index: NDArray,
    params: ImageParams,
    occlusion: _RangeBuffer | None,
    lookup: NDArray,
) -> None:
    """Fill ``result`` (zeros, ``(n, channels, size, size)``) with the images of one chunk.

    ``points`` and ``normals`` are coordinate rows ``(3, N)``; ``(grasp_index, point_index)``
    are the chunk's neighbour pairs, sorted by grasp then point. ``lookup`` is scratch space
    of at least ``n * size * size`` integers.
    """
    n = len(rot)
    size = params.size
    local = _hand_frame(points, rot, pos, grasp_index, point_index)
    x, y, z = local
    half_od = params.outer_diameter / 2.0
    inside = (
        (x > 0.0) & (x < params.depth) & (y > -half_od) & (y < half_od) & (z > -params.height) & (z < params.height)
    )
    keep = np.flatnonzero(inside)
    if len(keep) > 0:
        _point_channels(
            result,
            local.take(keep, axis=1),
            normals,
            rot,
            grasp_index.take(keep),
            point_index.take(keep),
            params,
            lookup,
        )
    for start in range(0, n, DILATION_BLOCK):  # a few images at a time: their passes stay in cache
        block = result[start : start + DILATION_BLOCK]
        if occlusion is None:
            _dilate_in_place(block)
        else:
            _dilate_in_place(block.reshape(len(block), 3, 5, size, size)[:, :, :4])  # all but the occlusion channels
    if occlusion is not None:
        _occlusion_channels(result, rot, pos, params, occlusion)


def _point_channels(
    result: NDArray[np.uint8],
    local: NDArray,
    normals: NDArray,
    rot: NDArray,
    grasp_index: NDArray,
    point_index: NDArray,
    params: ImageParams,
    lookup: NDArray,
) -> None:
    """Write the normal and depth channels of the points inside the volumes (undilated).

    ``local`` are the points' hand-frame coordinate rows ``(3, K)``, ``(grasp_index,
    point_index)`` their pairs (sorted by grasp then point, so each cell sums its points in
    ascending point order).
    """
    size = params.size
    n = len(rot)
    points_per_grasp = np.bincount(grasp_index, minlength=n)  # grasp_index is sorted
    unit = _to_unit(local, params)
    local_normals = _local_normals(rot, normals, grasp_index, point_index, points_per_grasp)
    cell = np.minimum(np.floor(unit * size).astype(np.int64), size - 1)  # (3, K) pixel of x, y, z

    flat_result = result.reshape(-1)
    channel_stride = size * size
    image_stride = params.channels * channel_stride
    with_depth = params.channels != 3
    projections = _PROJECTION_AXES if with_depth else _PROJECTION_AXES[:1]
    groups = ((0, 3), (3, 4)) if with_depth else ((0, 3),)  # channel groups normalised together
    channel_offsets = np.arange(4 if with_depth else 3)[:, None] * channel_stride
    # Each pair's cell key ``(grasp * size + size - 1 - row cell) * size + column cell``, in
    # parts: the grasp's first cell, and the row offsets of the axes that are rows.
    grasp_cell = np.repeat(np.arange(n) * channel_stride, points_per_grasp)
    row_offset = {axis: (size - 1 - cell[axis]) * size for axis in {rows for rows, _, _ in projections}}
    for proj, (rows, cols, depth_axis) in enumerate(projections):
        key = grasp_cell + row_offset[rows]
        key += cell[cols]
        cells, inverse, counts = _occupied_cells(key, lookup)
        # Mean per occupied cell: |n_x|, |n_y|, |n_z| and the depth (near is bright).
        values = np.empty((len(channel_offsets), len(cells)))
        weights = local_normals + [unit[depth_axis]] if with_depth else local_normals
        for k, w in enumerate(weights):
            values[k] = np.bincount(inverse, weights=w, minlength=len(cells))
        values /= counts
        if with_depth:
            np.subtract(1.0, values[3], out=values[3])
        # The cells are listed grasp by grasp: each grasp's run of cells.
        cells_per_grasp = np.diff(np.searchsorted(cells, np.arange(n + 1) * channel_stride))
        base = proj * (5 if params.channels == 15 else 4)
        # Flat index of each occupied cell's pixel in the projection's first channel:
        # ``grasp * image_stride + cell % channel_stride + base * channel_stride``.
        grasp_offset = np.arange(n) * (image_stride - channel_stride) + base * channel_stride
        target = np.repeat(grasp_offset, cells_per_grasp)
        target += cells
        flat_result[target + channel_offsets] = _normalised(values, cells_per_grasp, groups)


#: Unit-cube axes ``(vertical, horizontal, depth)`` of each projection. GPD's projections swap
#: coordinate rows ``(0, 2)`` then ``(1, 2)``: (x, y, z) -> (z, y, x) -> (z, x, y); the
#: vertical axis gives the row ``size - 1 - cell`` (unit 0 at the bottom).
_PROJECTION_AXES = ((0, 1, 2), (2, 1, 0), (2, 0, 1))


def _occupied_cells(key: NDArray, lookup: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """The distinct ``key`` values (cells), the cell of each key and the number of keys per cell.

    Like ``np.unique(key, return_inverse=True, return_counts=True)`` without a sort: each cell
    is represented by one of its positions in ``key`` and the cells are listed in the order of
    their representatives (so a key sequence sorted by grasp keeps the cells sorted by grasp).
    ``lookup`` is scratch space (contents ignored) indexable by every key.
    """
    positions = np.arange(len(key))
    lookup[key] = positions  # one position per cell survives (whichever: all are equivalent)
    representatives = np.flatnonzero(lookup.take(key) == positions)
    cells = key.take(representatives)
    lookup[cells] = np.arange(len(cells))
    inverse = lookup.take(key)
    return cells, inverse, np.bincount(inverse, minlength=len(cells))


def _local_normals(
    rot: NDArray, normals: NDArray, grasp_index: NDArray, point_index: NDArray, counts: NDArray | None = None
) -> list[NDArray]:
    """``|R^T n|`` of each pair's normal in its grasp's frame, as three rows ``(K,)``.

    ``normals`` are coordinate rows ``(3, N)``. Summed as ``(R0i n0 + R1i n1) + R2i n2``
    without fused multiply-add, as ``np.einsum`` does. ``counts``: the pairs of each grasp when
    ``grasp_index`` is sorted (the rotations are then repeated rather than gathered).
    """
    n = [normals[j].take(point_index) for j in range(3)]

    def per_pair(values: NDArray) -> NDArray:
        return values.take(grasp_index) if counts is None else np.repeat(values, counts)

    out = []
    for i in range(3):
        value = per_pair(rot[:, 0, i]) * n[0]
        value += per_pair(rot[:, 1, i]) * n[1]
        value += per_pair(rot[:, 2, i]) * n[2]
        out.append(np.abs(value, out=value))
    return out


def _normalised(values: NDArray, cells_per_grasp: NDArray, groups: tuple[tuple[int, int], ...]) -> NDArray[np.uint8]:
    """Per-cell channel values ``(m, K)`` (>= 0) mapped to 0..255, per grasp and channel group.

    Each grasp's channel group (rows ``start:stop``) is divided by its maximum (GPD's min-max
    normalisation, with the minimum taken as 0: every grasp image has empty pixels, value 0).
    The cells are listed grasp by grasp, ``cells_per_grasp`` of each (zeros allowed).
    """
    first = (np.cumsum(cells_per_grasp) - cells_per_grasp)[cells_per_grasp > 0]  # first cell of each grasp with cells
    cells_per_grasp = cells_per_grasp[cells_per_grasp > 0]
    peaks = np.maximum.reduceat(values, first, axis=1)  # (m, grasps with cells)
    pixels = np.empty(values.shape, dtype=np.uint8)
    for start, stop in groups:
        peak = peaks[start:stop].max(axis=0)
        scale = np.where(peak > 0, 255.0 / np.where(peak > 0, peak, 1.0), 0.0)
        scaled = values[start:stop] * np.repeat(scale, cells_per_grasp)
        pixels[start:stop] = np.rint(scaled, out=scaled)
    return pixels


def _to_unit(local: NDArray, params: ImageParams) -> NDArray:
    """Hand-frame coordinate rows ``(3, K)`` -> unit-cube rows (GPD's transformPointsToUnitImage).

    Clipped into ``[0, 1)`` against rounding at the faces (GPD's strict bounds, expressed in
    unit coordinates).
    """
    scale = np.array([[1.0 / params.depth], [1.0 / params.outer_diameter], [0.5 / params.height]])
    shift = np.array([[0.0], [0.5], [0.5]])
    unit = local * scale
    unit += shift
    np.maximum(unit, 0.0, out=unit)
    np.minimum(unit, np.nextafter(1.0, 0.0), out=unit)
    return unit


def _dilate_in_place(images: NDArray[np.uint8]) -> None:
    """3x3 grey dilation (maximum) over the last two axes, zero outside the image.

    ``images`` may be a view (the last two axes contiguous). Works on each image as one flat
    row (long contiguous runs instead of ``size``-pixel rows): a horizontal 3-maximum whose
    wrap-around at the row ends is then corrected, followed by a vertical 3-maximum as the
    maximum of row pairs.
    """
    size = images.shape[-1]
    flat = images.reshape(images.shape[:-2] + (-1,))
    if not np.may_share_memory(flat, images):
        raise ValueError("_dilate_in_place needs images whose last two axes are contiguous")
    across = flat.copy()
    np.maximum(across[..., 1:], flat[..., :-1], out=across[..., 1:])
    np.maximum(across[..., :-1], flat[..., 1:], out=across[..., :-1])
    across_square = across.reshape(images.shape)
    np.maximum(images[..., 0], images[..., 1], out=across_square[..., 0])  # no left neighbour
    np.maximum(images[..., -2], images[..., -1], out=across_square[..., -1])  # no right neighbour
    pairs = np.maximum(across[..., :-size], across[..., size:])  # rows (r, r + 1)
    np.maximum(pairs[..., :-size], pairs[..., size:], out=flat[..., size:-size])
    flat[..., :size] = pairs[..., :size]
    flat[..., -size:] = pairs[..., -size:]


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
        cam = numerics.matmul(rel, self.basis.T)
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
            # distance to the nearest other point (k=[2]: the second nearest, the first is itself);
            # an unbalanced tree builds faster and gives the same distances
            spacing, _ = cKDTree(tangent, balanced_tree=False, compact_nodes=False).query(tangent, k=[2])
            pitch = 1.5 * float(np.median(spacing[:, 0]))
        else:
            pitch = 0.0
        # At most RANGE_BUFFER_MAX_SIDE cells a side: a degenerate cloud (duplicated points, points
        # almost beside the camera) would otherwise ask for a buffer of many GiB.
        extent = float(np.max(tangent.max(axis=0) - tangent.min(axis=0)))
        self.pitch = max(pitch, 1e-4, extent / (RANGE_BUFFER_MAX_SIDE - 3))
        self.origin = tangent.min(axis=0) - self.pitch
        cells = np.floor((tangent - self.origin) / self.pitch).astype(np.int64)
        self.shape = tuple(cells.max(axis=0) + 2)
        buffer = np.full(self.shape[0] * self.shape[1], np.inf)
        np.minimum.at(buffer, cells[:, 0] * self.shape[1] + cells[:, 1], ranges)
        self.buffer = buffer.astype(np.float32)
        # The buffer inside a one-cell border of "no observation" (inf): lookups clip to it.
        self.padded = np.full((self.shape[0] + 2) * (self.shape[1] + 2), np.inf, dtype=np.float32)
        self.padded.reshape(self.shape[0] + 2, -1)[1:-1, 1:-1] = self.buffer.reshape(self.shape)

    def occluded_local(self, rot: NDArray, pos: NDArray, local: NDArray) -> NDArray[np.bool_]:
        """Occlusion ``(G, K)`` of hand-frame points ``local (K, 3)`` of grasps ``(rot, pos)``.

        A point is occluded when it lies behind an observed point on its ray (by more than a
        3 mm margin, so the surface itself is free) and at most ``shadow_length`` behind it.
        """
        n, k = len(rot), len(local)
        if self.empty or n == 0:
            return np.zeros((n, k), dtype=bool)
        to_cam = np.einsum("ab,gbc->gac", self.basis, rot).astype(np.float32)  # hand -> virtual camera
        offset = numerics.matmul(pos - self.camera, self.basis.T).astype(np.float32)
        # (n, 3, k): coordinates as contiguous rows. The same float32 products as
        # ``local @ to_cam^T`` (each coordinate is one dot product over the hand axes).
        cam = np.matmul(to_cam, local.astype(np.float32).T)
        cam += offset[:, :, None]
        x, y, z = cam[:, 0], cam[:, 1], cam[:, 2]
        in_front = z > 1e-6
        inv = np.divide(1.0, np.where(in_front, z, np.float32(1.0)))  # float32; unused behind the camera
        cell = self._padded_cell(x * inv, 0)
        cell *= self.shape[1] + 2
        cell += self._padded_cell(y * inv, 1)
        cell *= in_front  # behind the camera: the border cell 0 (no observation)
        nearest = self.padded.take(cell.astype(np.intp))
        ranges = x * x
        ranges += y * y
        ranges += z * z
        np.sqrt(ranges, out=ranges)
        margin = 0.003  # the observed surface itself is not occluded space
        occluded = ranges > nearest + margin
        occluded &= ranges <= nearest + self.shadow_length
        return occluded

    def _padded_cell(self, tangent: NDArray[np.float32], axis: int) -> NDArray:
        """Cell of ``tangent`` along ``axis`` in the padded buffer (float64, integral values).

        Cells outside the grid clip to the border (0 or ``shape[axis] + 1``), which holds inf.
        """
        cell = np.subtract(tangent, self.origin[axis])  # float64, as the grid was built
        cell /= self.pitch
        np.floor(cell, out=cell)
        np.clip(cell, -1.0, float(self.shape[axis]), out=cell)
        cell += 1.0
        return cell

    def occluded(self, world: NDArray) -> NDArray[np.bool_]:
        """Whether each world point ``(N, 3)`` is occluded (see :meth:`occluded_local`)."""
        return self.occluded_local(np.eye(3)[None], np.zeros((1, 3)), np.asarray(world, dtype=np.float64))[0]


def _occlusion_channels(
    result: NDArray[np.uint8], rot: NDArray, pos: NDArray, params: ImageParams, occlusion: _RangeBuffer
) -> None:
    """Fill channels 4, 9, 14 of ``result`` with the occluded space of each grasp's volume.

    The unit cube is sampled on a ``cells^3`` grid (``cells = size / OCCLUSION_CELL_PIXELS``);
    each projection's pixel shows the fraction of its column (along that projection's viewing
    axis) that is occluded, normalised like the other channels, upsampled to ``size`` by
    repetition and dilated (3x3 maximum): the channels are written dilated already.
    """
    n = len(rot)
    cells, local = _occlusion_samples(params)
    occ = occlusion.occluded_local(rot, pos, local).reshape(n, cells, cells, cells)  # (g, x, y, z)
    # Occluded samples along each projection's depth axis, as (rows, cols) images.
    # Projection 1: rows = x, cols = y (depth z); 2: rows = z, cols = y (depth x);
    # 3: rows = z, cols = x (depth y). Rows are flipped so unit 0 is the bottom row (GPD).
    occ = occ.view(np.uint8)
    counts = (
        np.einsum("gxyz->gxy", occ),  # uint8 sums (at most ``cells``)
        np.einsum("gxyz->gzy", occ),
        np.einsum("gxyz->gzx", occ),
    )
    table = _fraction_table(cells)
    for proj, count in enumerate(counts):
        count = count[:, ::-1, :]
        peak = count.max(axis=(1, 2))
        _upsample_dilated(table[peak[:, None, None], count], result[:, proj * 5 + 4])


def _upsample_dilated(grid: NDArray[np.uint8], out: NDArray[np.uint8]) -> None:
    """``out (n, size, size)``: grid images ``(n, cells, cells)`` upsampled by repetition, then
    dilated (3x3 maximum, zero outside), computed from the grid cells around each pixel.

    Pixel ``r`` lies in grid cell ``min(r * cells // size, cells - 1)`` (non-decreasing), so
    the pixels ``r - 1 .. r + 1`` (clipped to the image) lie in the cells ``nearby[:, r]``.
    """
    cells, size = grid.shape[-1], out.shape[-1]
    if size % cells == 0:  # every cell is k pixels wide (60 pixels, 12 cells: k = 5)
        _upsample_dilated_blocks(grid, out, size // cells)
        return
    pixel_cell = np.minimum((np.arange(size) * cells) // size, cells - 1)
    nearby = pixel_cell[np.clip(np.arange(size) + np.array([[-1], [0], [1]]), 0, size - 1)]
    across = np.maximum(grid.take(nearby[0], axis=2), grid.take(nearby[1], axis=2))
    np.maximum(across, grid.take(nearby[2], axis=2), out=across)  # (n, cells, size)
    np.maximum(across.take(nearby[0], axis=1), across.take(nearby[1], axis=1), out=out)
    np.maximum(out, across.take(nearby[2], axis=1), out=out)


def _upsample_dilated_blocks(grid: NDArray[np.uint8], out: NDArray[np.uint8], k: int) -> None:
    """:func:`_upsample_dilated` when every grid cell is ``k`` pixels wide: each cell's block of
    pixels repeats its value, then the first pixel of a block also sees the previous cell and the
    last pixel the next one (a pixel's 3x3 neighbourhood reaches one pixel past its block)."""
    across = np.repeat(grid, k, axis=2)  # (n, cells, size): columns upsampled, then dilated
    np.maximum(across[:, :, k::k], grid[:, :, :-1], out=across[:, :, k::k])
    np.maximum(across[:, :, k - 1 : -1 : k], grid[:, :, 1:], out=across[:, :, k - 1 : -1 : k])
    np.copyto(out, np.repeat(across, k, axis=1))  # rows likewise
    np.maximum(out[:, k::k], across[:, :-1], out=out[:, k::k])
    np.maximum(out[:, k - 1 : -1 : k], across[:, 1:], out=out[:, k - 1 : -1 : k])


@functools.lru_cache(maxsize=8)
def _occlusion_samples(params: ImageParams) -> tuple[int, NDArray]:
    """Cells per side and hand-frame centres ``(cells^3, 3)`` (read-only) of the occlusion grid."""
    cells = max(2, int(math.ceil(params.size / OCCLUSION_CELL_PIXELS)))
    axis = (np.arange(cells) + 0.5) / cells
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    local = np.empty_like(grid)
    local[:, 0] = grid[:, 0] * params.depth
    local[:, 1] = grid[:, 1] * params.outer_diameter - params.outer_diameter / 2.0
    local[:, 2] = grid[:, 2] * 2.0 * params.height - params.height
    local.flags.writeable = False
    return cells, local


@functools.lru_cache(maxsize=8)
def _fraction_table(cells: int) -> NDArray[np.uint8]:
    """``table[peak, k]``: the pixel of an occluded fraction ``k / cells`` in an image whose
    largest fraction is ``peak / cells``, normalised to 0..255 like every channel group.

    The fractions are evaluated exactly as a mean over the ``cells`` samples would give them.
    """
    fraction = np.arange(cells + 1) / cells
    scale = np.where(fraction > 0, 255.0 / np.where(fraction > 0, fraction, 1.0), 0.0)
    table = np.rint(fraction[None, :] * scale[:, None]).astype(np.uint8)
    table.flags.writeable = False
    return table
