"""Depth noise models, seeded only by the ``rng`` passed to them.

Names (:data:`NOISE_MODELS`, the one list of them; :func:`make_noise` builds one by name):

* ``none``: the clean render.
* ``gaussian``: axial Gaussian noise whose deviation grows with depth,
  ``sigma(z) = sigma_base + sigma_quad * (z - z_ref)^2`` (the form Nguyen, Izadi & Lovell 2012
  fitted for structured-light sensors; the default numbers are chosen for a short-range
  SR300-like sensor, not fitted to one). The noise is spatially correlated like a real sensor's
  filtered output (and Dex-Net's Gaussian-process noise): unit Gaussians drawn on a grid every
  ``correlation_fraction * width`` pixels, bilinearly interpolated, times ``sigma(z)``; plus white
  noise of ``sigma_white``. Dropouts: pixels seen at grazing incidence are lost
  with a probability rising linearly from ``grazing_start_deg`` to 1 at ``grazing_end_deg``, and
  pixels on a depth edge (a neighbour farther than ``edge_jump`` in depth, or missing) are lost
  with probability ``edge_dropout``.
* ``dexnet``: the Dex-Net 2.0 / GIGA model (:class:`DexNetNoise`): one Gamma-distributed scale
  factor per image, plus, in half of the images, a smooth additive field.
* ``kinect``: the Kinect v1 model of Nguyen, Izadi & Lovell 2012 (:class:`KinectNoise`): axial
  and lateral deviations as functions of depth and incidence angle.
* ``sr300``: a short-range coded-light model of the Intel RealSense SR300
  (:class:`SR300Noise`): depth-squared axial noise, 0.125 mm depth steps, nothing nearer than
  0.2 m or farther than 1.5 m, and lost pixels at grazing incidence and on depth edges.

The incidence angle is the angle between a pixel's viewing ray and the surface normal estimated
from the depth image itself (:func:`incidence_cosine`, the same normals as
:func:`vpenv.sim.depth.estimate_normals`, computed straight from the depth differences).
Invalid input pixels (NaN) stay invalid under every model. Every model draws the same number of
values for a given image size, so a seed fixes the result. ``gaussian`` draws 16-bit integers
(:func:`_random16`): a standard normal is a lookup in a table of 65536 quantiles
(:func:`_normal_table`, unit variance, tails cut at 4.2 sigma) and a dropout uniform is
``k / 2^16``; the other models draw float32 values.

``gaussian``'s dropout probability is computed only where it can be above 0
(:func:`_dropout_sparse`): a few full-image passes over the depth steps bound each pixel's
incidence and find the edges (:func:`_dropout_candidates`), and the candidates, a few per cent
of a render, get the full-image arithmetic pixel by pixel (:func:`_dropout_exact`), so the
probabilities are the same float32 values as the full computation (:func:`_dropout_dense_into`).

Speed: a model costs a few milliseconds at 320x240 (docs/noise.md has the figures). Most of a
naive version's time goes to the kernel zeroing fresh pages for each large temporary array, so
the models work in float32 where the result allows and in per-thread scratch buffers reused
from call to call (:func:`_scratch`); only the returned image is new memory.
"""

from __future__ import annotations

import functools
import math
import threading
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vpenv.noise_names import NOISE_MODELS
from vpenv.sim.intrinsics import CameraIntrinsics

#: The noise models by name, the single list of them (``make_noise`` accepts each).

_F32 = np.float32


# ------------------------------------------------------------------------------ scratch memory
class _Scratch(threading.local):
    def __init__(self) -> None:
        self.arrays: dict[tuple, NDArray] = {}
        self.nbytes = 0


_SCRATCH = _Scratch()


def _scratch(slot: str, shape: tuple[int, ...], dtype: type | np.dtype = np.float32) -> NDArray:
    """This thread's reusable, uninitialised buffer for ``slot`` at this shape and type. Only for
    temporaries, never returned to a caller; the cache is emptied when it passes 64 MB (a caller
    keeps the buffers it already has)."""
    key = (slot, shape, dtype)
    array = _SCRATCH.arrays.get(key)
    if array is None:
        if _SCRATCH.nbytes > 64_000_000:
            _SCRATCH.arrays.clear()
            _SCRATCH.nbytes = 0
        array = np.empty(shape, dtype=dtype)
        _SCRATCH.arrays[key] = array
        _SCRATCH.nbytes += array.nbytes
    return array


def _work(index: int, shape: tuple[int, ...]) -> NDArray:
    """Shared float32 work buffer ``index`` in ``shape`` (a view of a flat buffer, so one buffer
    serves every shape of the same size). The incidence uses 0-3, the lateral resampling 0-7,
    one after the other: sharing keeps the memory a model touches, and so its cache misses, small."""
    return _scratch(f"work{index}", (math.prod(shape),)).reshape(shape)


def _quiet(function):
    """Run ``function`` with numpy's divide and invalid warnings off (NaN pixels are data here)."""

    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            return function(*args, **kwargs)

    return wrapper


def _need_rng(rng: object, name: str) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"the {name} noise model needs an rng (numpy.random.Generator) to draw from")
    return rng


def _normals(rng: np.random.Generator, outs: list[NDArray]) -> None:
    """Fill the float32 arrays ``outs`` (one shape) with standard normal values.

    Box-Muller on float32 uniforms: ``sqrt(-2 ln u1) (cos, sin)(2 pi u2)``, about three times
    faster than numpy's float32 ziggurat here; ``u1`` is at least 2^-24, so values stop at
    5.8 sigma (a tail of 1e-8)."""
    shape = outs[0].shape
    u1 = _scratch("bm_u1", shape)
    for k in range(0, len(outs), 2):
        rng.random(out=u1, dtype=_F32)
        np.subtract(_F32(1.0), u1, out=u1)  # (0, 1]
        np.log(u1, out=u1)
        u1 *= _F32(-2.0)
        np.sqrt(u1, out=u1)
        angle = outs[k]
        rng.random(out=angle, dtype=_F32)
        angle *= _F32(2.0 * math.pi)
        if k + 1 < len(outs):
            np.sin(angle, out=outs[k + 1])
            outs[k + 1] *= u1
        np.cos(angle, out=angle)
        angle *= u1


def _random16(rng: np.random.Generator, count: int) -> NDArray[np.uint16]:
    """``count`` independent uniform 16-bit integers: full-range 64-bit draws (the generator's
    raw output, its cheapest) split into four, little-endian on every platform."""
    words = rng.integers(0, 1 << 64, size=(count + 3) // 4, dtype=np.uint64)
    return words.astype("<u8", copy=False).view("<u2")[:count]


@functools.lru_cache(maxsize=8)
def _normal_table(scale: float) -> NDArray:
    """``scale`` times the 65536 standard normal quantiles at ``(k + 1/2) / 65536`` (float32,
    read-only), rescaled to unit variance: indexed by a uniform 16-bit integer, a normal deviate
    (mean 0, deviation 1, tails cut at 4.2 sigma, a tail of 3e-5)."""
    from scipy.special import ndtri

    quantiles = ndtri((np.arange(65536) + 0.5) / 65536.0)
    quantiles /= math.sqrt(float(np.mean(quantiles * quantiles)))
    table = (quantiles * scale).astype(_F32)
    table.setflags(write=False)
    return table


# ------------------------------------------------------------------------------ shared geometry
@functools.lru_cache(maxsize=16)
def _rays(intrinsics: CameraIntrinsics) -> tuple[NDArray, NDArray, NDArray]:
    """Normalised image coordinates ``x (1, W)``, ``y (H, 1)`` and ``1 / |(x, y, 1)|`` ``(H, W)``
    (float32, read-only)."""
    x = ((np.arange(intrinsics.width) - intrinsics.cx) / intrinsics.fx)[None, :]
    y = ((np.arange(intrinsics.height) - intrinsics.cy) / intrinsics.fy)[:, None]
    arrays = (x, y, 1.0 / np.sqrt(1.0 + x * x + y * y))
    out = tuple(np.ascontiguousarray(a, dtype=_F32) for a in arrays)
    for array in out:
        array.setflags(write=False)
    return out[0], out[1], out[2]


def _check_shape(depth: NDArray, intrinsics: CameraIntrinsics) -> NDArray:
    depth = np.asarray(depth, dtype=_F32)
    if depth.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(f"depth shape {depth.shape} does not match intrinsics {intrinsics.height}x{intrinsics.width}")
    return depth


#: Stands in for a missing depth in the neighbour arithmetic: never the nearer neighbour, always
#: beyond a depth-edge limit, small enough that slopes squared stay finite in float32.
_FAR = _F32(1e10)


def _axis_slope(
    padded: NDArray,
    shape: tuple[int, int],
    limit: NDArray,
    focal: float,
    axis: int,
    valid: NDArray,
    out: NDArray,
    edges: NDArray | None,
    edge: tuple,
) -> None:
    """Along ``axis``: ``out = focal * dz / z_neighbour`` towards the nearer-in-depth neighbour
    (forward unless the backward step is strictly smaller, as
    :func:`vpenv.sim.depth.estimate_normals` chooses it); ``valid &=`` that step is within
    ``limit``. With ``edges``, also ``edges |=`` pixels whose step to a neighbour exceeds
    ``jump + per_depth * z_nearer`` (``edge = (jump, per_depth)``).

    ``padded`` is the flattened depth with missing depths replaced by ``_FAR`` and a row of
    ``_FAR`` before and after (``padded[W + p] = z[p]``), so every pass is over contiguous memory
    and the image border needs no special case: pixel ``p``'s neighbours are ``p -+ o`` (``o`` = 1
    along a row, ``W`` down a column), and ``diff[q] = z[q] - z[q - o]`` holds its backward step at
    ``q = p`` and its forward step at ``q = p + o``; the steps that would join the end of one row
    to the start of the next are ``_FAR``."""
    height, width = shape
    size = height * width
    o = 1 if axis == 1 else width
    base = width  # padded[base + p] = z[p]
    diff = np.subtract(
        padded[base : base + size + o],
        padded[base - o : base + size],
        out=_scratch("sl_diff", (size + width,))[: size + o],
    )
    if axis == 1:
        diff[width::width] = _FAR  # (row end, next row start): not neighbours
    step = np.abs(diff, out=_scratch("sl_step", (size + width,))[: size + o])
    if edges is not None:
        jump, per_depth = edge
        pairs = step[o:size]  # pair p joins pixels p and p + o
        if per_depth > 0:
            bound = np.minimum(
                padded[base : base + size - o],
                padded[base + o : base + size],
                out=_scratch("sl_bound", (size,))[: size - o],
            )
            bound *= _F32(per_depth)
            bound += _F32(jump)
        else:
            bound = _F32(jump)
        jumped = np.greater(pairs, bound, out=_scratch("sl_jumped", (size,), np.bool_)[: size - o])
        if axis == 1:
            jumped[width - 1 :: width] = False
        grid = edges.reshape(-1)
        np.logical_or(grid[:-o], jumped, out=grid[:-o])
        np.logical_or(grid[o:], jumped, out=grid[o:])
    backward, forward = step[:size], step[o:]
    back = np.less(backward, forward, out=_scratch("sl_back", (size,), np.bool_))
    slope = out.reshape(-1)
    np.copyto(slope, diff[o:])
    np.copyto(slope, diff[:size], where=back)
    near = _work(2, (size,))
    np.copyto(near, padded[base + o : base + o + size])
    np.copyto(near, padded[base - o : base - o + size], where=back)
    best = np.minimum(backward, forward, out=_work(3, (size,)))
    slope *= _F32(focal)
    slope /= near
    valid &= np.less_equal(best, limit.reshape(-1), out=back).reshape(shape)


def _geometry_into(
    depth: NDArray,
    intrinsics: CameraIntrinsics,
    angle: bool,
    out: NDArray,
    edges: NDArray | None = None,
    edge: tuple = (0.0, 0.0),
) -> None:
    """``out`` = the incidence cosine (or, with ``angle``, the angle in rad) of every pixel, NaN
    without a normal; with ``edges``, also the depth edges (``edge = (jump, per_depth)``, a step
    above ``jump + per_depth * z`` to a 4-neighbour, or a missing one) from the same steps."""
    x, y, inv_norm = _rays(intrinsics)
    shape = depth.shape
    height, width = shape
    size = height * width
    padded = _scratch("ge_padded", (size + 2 * width,))
    padded[:width] = _FAR
    padded[width + size :] = _FAR
    inner = padded[width : width + size]
    np.copyto(inner, depth.reshape(-1))
    np.copyto(inner, _FAR, where=np.isnan(inner))
    limit = np.multiply(depth, _F32(math.tan(math.radians(89.0)) / min(intrinsics.fx, intrinsics.fy)), out=out)
    valid = _scratch("ge_valid", shape, np.bool_)
    valid[...] = True
    if edges is not None:
        edges[...] = False
    gu, gv = _work(0, shape), _work(1, shape)
    _axis_slope(padded, shape, limit, intrinsics.fx, 1, valid, gu, edges, edge)
    _axis_slope(padded, shape, limit, intrinsics.fy, 0, valid, gv, edges, edge)
    nz = np.multiply(gu, x, out=out)  # the normal (-gu, -gv, 1 + gu x + gv y); its dot with the ray is 1
    nz += np.multiply(gv, y, out=inner.reshape(shape))
    nz += _F32(1.0)
    nz *= nz
    nz += np.multiply(gu, gu, out=gu)
    nz += np.multiply(gv, gv, out=gv)
    np.sqrt(nz, out=nz)
    np.divide(inv_norm, nz, out=nz)
    if angle:
        np.minimum(nz, _F32(1.0), out=nz)
        np.arccos(nz, out=nz)
    np.copyto(nz, np.nan, where=np.logical_not(valid, out=valid))


def _incidence_into(depth: NDArray, intrinsics: CameraIntrinsics, angle: bool, out: NDArray) -> None:
    """``out`` = the incidence cosine (or, with ``angle``, the angle in rad) of every pixel."""
    _geometry_into(depth, intrinsics, angle, out)


@_quiet
def incidence_cosine(depth: NDArray, intrinsics: CameraIntrinsics) -> NDArray:
    """``|cos|`` (float32) of the angle between each pixel's viewing ray and its surface normal;
    NaN where the normal is undefined (no reading, a depth edge, an isolated pixel).

    The normal is the one :func:`vpenv.sim.depth.estimate_normals` gives with
    ``max_incidence_deg=89`` (cross product of the differences to the nearer horizontal and
    vertical neighbours; a nearer neighbour still farther than a surface at 89 deg would be is
    across a depth edge) but computed in closed form from the depth image: with
    ``P = z (x, y, 1)``, a neighbour difference ``dz`` towards a neighbour of depth ``z_n`` gives
    the normal ``(-g_u, -g_v, 1 + g_u x + g_v y)`` with ``g = f dz / z_n``, whose dot product with
    the ray ``(x, y, 1)`` is exactly 1. Float32 throughout: the differences of neighbouring
    float32 depths are exact, and the cosine agrees with the float64 normals of the same image
    to about 1e-7.
    """
    depth = _check_shape(depth, intrinsics)
    out = np.empty(depth.shape, dtype=_F32)
    _incidence_into(depth, intrinsics, False, out)
    return out


@_quiet
def incidence_deg(depth: NDArray, intrinsics: CameraIntrinsics) -> NDArray:
    """Incidence angle (deg, float32) of every pixel, NaN where the normal is undefined."""
    depth = _check_shape(depth, intrinsics)
    out = np.empty(depth.shape, dtype=_F32)
    _incidence_into(depth, intrinsics, True, out)
    return np.degrees(out, out=out)


def _depth_edges_into(depth: NDArray, jump: float, out: NDArray, per_depth: float = 0.0) -> None:
    """``out`` = pixels with a 4-neighbour farther in depth than ``jump + per_depth * z`` (``z`` the
    nearer of the two), or missing."""
    out[...] = False
    height, width = depth.shape
    for axis, short in ((1, (height, width - 1)), (0, (height - 1, width))):
        lo, hi = (np.s_[:, :-1], np.s_[:, 1:]) if axis == 1 else (np.s_[:-1], np.s_[1:])
        step = np.subtract(depth[hi], depth[lo], out=_scratch(f"de_step{axis}", short))
        np.abs(step, out=step)
        if per_depth > 0:
            limit = np.minimum(depth[hi], depth[lo], out=_scratch(f"de_limit{axis}", short))
            limit *= _F32(per_depth)
            limit += _F32(jump)
        else:
            limit = _F32(jump)
        flag = np.less_equal(step, limit, out=_scratch(f"de_flag{axis}", short, np.bool_))
        np.logical_not(flag, out=flag)  # a step above the limit or to a missing neighbour
        np.logical_or(out[hi], flag, out=out[hi])
        np.logical_or(out[lo], flag, out=out[lo])


@_quiet
def depth_edges(depth: NDArray, jump: float) -> NDArray[np.bool_]:
    """Pixels with a 4-neighbour more than ``jump`` away in depth, or missing (the image border
    itself is not an edge)."""
    depth = np.asarray(depth, dtype=_F32)
    out = np.empty(depth.shape, dtype=np.bool_)
    _depth_edges_into(depth, jump, out)
    return out


def _dropout_dense_into(
    depth: NDArray,
    intrinsics: CameraIntrinsics,
    start_deg: float,
    end_deg: float,
    edge_jump: float,
    edge_dropout: float,
    out: NDArray,
    edge_per_depth: float = 0.0,
) -> None:
    """``out`` = the per-pixel probability (float32) of losing the reading: rising linearly from
    0 at ``start_deg`` incidence to 1 at ``end_deg``, 1 where there is no normal (an edge or a
    speck), at least ``edge_dropout`` on a depth edge (a step above ``edge_jump + edge_per_depth
    * z`` to a 4-neighbour, or a missing one), 0 where there is no reading anyway."""
    flag = _scratch("dp_flag", depth.shape, np.bool_)
    if edge_dropout > 0:
        _geometry_into(depth, intrinsics, True, out, flag, (edge_jump, edge_per_depth))
    else:
        _incidence_into(depth, intrinsics, True, out)
    out -= _F32(math.radians(start_deg))
    out *= _F32(1.0 / math.radians(end_deg - start_deg))
    np.clip(out, _F32(0.0), _F32(1.0), out=out)
    np.copyto(out, _F32(1.0), where=np.isnan(out))  # no normal: an edge or a speck
    if edge_dropout > 0:
        np.maximum(out, _F32(edge_dropout), out=out, where=flag)
    np.copyto(out, _F32(0.0), where=np.isnan(depth, out=flag))


# ------------------------------------------------------------------------------ sparse dropout
#: Below this many pixels on a side the dense path (:func:`_dropout_dense_into`) is used.
_SPARSE_MIN_SIDE = 3


@functools.lru_cache(maxsize=16)
def _grazing_maps(intrinsics: CameraIntrinsics, start_deg: float) -> tuple[NDArray, NDArray, NDArray, bool]:
    """For :func:`_dropout_candidates`: ``|x|`` ``(1, W)``, ``|y|`` ``(H, 1)``, the bound
    ``1 / (c^2 (1 + x^2 + y^2))`` ``(H, W)`` (float32, read-only; ``c`` the cosine of
    ``start_deg`` less 0.01 deg, a margin for float32 rounding), and whether the normal test
    must be made separately (the grazing test implies it unless ``start_deg`` is within a degree
    of 90 or the focal length is tiny)."""
    x = (np.arange(intrinsics.width) - intrinsics.cx) / intrinsics.fx
    y = (np.arange(intrinsics.height) - intrinsics.cy) / intrinsics.fy
    c = math.cos(math.radians(max(start_deg - 0.01, 0.0)))
    bound = 1.0 / (c * c * (1.0 + x[None, :] ** 2 + y[:, None] ** 2))
    maps = tuple(np.ascontiguousarray(a, dtype=_F32) for a in (np.abs(x)[None, :], np.abs(y)[:, None], bound))
    for array in maps:
        array.setflags(write=False)
    # no normal: nearer step m > z tan(89 deg) / f_min, so G = f m / (z - m) > tan(89 deg) = 57.3,
    # G^2 > 3282; or m >= z, where |G| >= f: either way above the bound, if the bound is below both
    focal = min(intrinsics.fx, intrinsics.fy)
    separate = not 1.0 / (c * c) < min(3000.0, 0.99 * focal * focal)
    return maps[0], maps[1], maps[2], separate


@functools.lru_cache(maxsize=16)
def _pixel_maps(intrinsics: CameraIntrinsics) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Per flat pixel (read-only): ``x``, ``y`` and ``1 / |(x, y, 1)|`` as :func:`_rays` has them
    (float32), and the image borders it lies on (uint8 bits: 1 first column, 2 last column, 4
    first row, 8 last row), so that :func:`_dropout_exact` gathers them for its pixels."""
    x, y, inv_norm = _rays(intrinsics)
    shape = inv_norm.shape
    border = np.zeros(shape, dtype=np.uint8)
    border[:, 0] |= 1
    border[:, -1] |= 2
    border[0, :] |= 4
    border[-1, :] |= 8
    maps = tuple(np.ascontiguousarray(np.broadcast_to(a, shape)).reshape(-1) for a in (x, y, inv_norm, border))
    for array in maps:
        array.setflags(write=False)
    return maps[0], maps[1], maps[2], maps[3]


def _near_far_steps(steps: NDArray, width: int, lo: NDArray, hi: NDArray, o: int) -> None:
    """Per flat pixel, the smaller (``lo``) and the larger (``hi``) of its two steps along one axis
    (``steps[j] = |z[j + o] - z[j]|``, ``o`` = 1 along a row, ``width`` down a column); a pixel
    on the image border has one step along that axis (a row's end and the next row's start are
    no neighbours)."""
    size = lo.size
    np.minimum(steps[:-o], steps[o:], out=lo[o:-o])
    np.maximum(steps[:-o], steps[o:], out=hi[o:-o])
    lo[:o], hi[:o] = steps[:o], steps[:o]
    lo[size - o :], hi[size - o :] = steps[size - 2 * o :], steps[size - 2 * o :]
    if o == 1:
        lo[::width], hi[::width] = steps[::width], steps[::width]
        lo[width - 1 :: width], hi[width - 1 :: width] = steps[width - 2 :: width], steps[width - 2 :: width]


def _dropout_candidates(
    depth: NDArray, intrinsics: CameraIntrinsics, start_deg: float, edge: tuple[float, float] | None
) -> NDArray:
    """The flat indices of the pixels with a reading whose dropout probability may be above 0: a
    superset of those seen at more than ``start_deg``, those without a normal and (``edge =
    (jump, per_depth)``) those on a depth edge.

    The tests bound each pixel from the steps to its neighbours alone, without choosing the
    nearer neighbour, so a few full-image passes suffice: with ``m`` the smaller step along a
    row, the slope ``g_u = f_x dz / z_n`` there is at most ``G_u = f_x m / (z - m)`` (the nearer
    neighbour is at least ``z - m`` away), so ``|n|^2 <= (1 + G_u |x| + G_v |y|)^2 + G_u^2 +
    G_v^2``; the incidence exceeds ``start_deg`` only where that bound exceeds
    ``1 / (cos^2(start) |(x, y, 1)|^2)``. A depth edge needs a step above ``(jump + per_depth z)
    / (1 + per_depth)`` (the nearer of the two pixels is at least ``z - step`` away). A pixel
    without a normal passes the grazing test (:func:`_grazing_maps`). A missing neighbour makes
    the steps NaN, and a NaN bound passes every test."""
    height, width = depth.shape
    size = height * width
    flat = depth.reshape(-1)
    ax, ay, bound, separate = _grazing_maps(intrinsics, start_deg)
    lo_u, hi_u, lo_v, hi_v = (_work(k, (size,)) for k in range(4))
    steps = _work(4, (size,))
    for o, lo, hi in ((1, lo_u, hi_u), (width, lo_v, hi_v)):
        step = np.subtract(flat[o:], flat[:-o], out=steps[: size - o])
        np.abs(step, out=step)
        _near_far_steps(step, width, lo, hi, o)
    cand = _scratch("dc_cand", (size,), np.bool_)
    test = _scratch("dc_test", (size,), np.bool_)
    work = _work(5, (size,))
    if edge is not None:
        jump, per_depth = edge
        np.maximum(hi_u, hi_v, out=hi_u)
        shrink = (1.0 - 1e-4) / (1.0 + per_depth)
        if per_depth > 0:
            limit = np.multiply(flat, _F32(per_depth * shrink), out=work)
            limit += _F32(jump * shrink)
        else:
            limit = _F32(jump * shrink)
        np.less_equal(hi_u, limit, out=cand)
        np.logical_not(cand, out=cand)  # NaN: a missing neighbour
    else:
        cand[...] = False
    if separate:  # no normal: the nearer step above z tan(89 deg) / f_min
        focal = min(intrinsics.fx, intrinsics.fy)
        limit = np.multiply(flat, _F32(0.9999 * math.tan(math.radians(89.0)) / focal), out=work)
        cand |= np.greater(np.maximum(lo_u, lo_v, out=steps), limit, out=test)
    for lo, focal in ((lo_u, intrinsics.fx), (lo_v, intrinsics.fy)):
        np.divide(lo, np.subtract(flat, lo, out=work), out=lo)
        lo *= _F32(focal)  # G along this axis
    shape = depth.shape
    total = np.multiply(lo_u.reshape(shape), ax, out=hi_u.reshape(shape)).reshape(-1)
    total += np.multiply(lo_v.reshape(shape), ay, out=work.reshape(shape)).reshape(-1)
    total += _F32(1.0)
    total *= total
    total += np.multiply(lo_u, lo_u, out=lo_u)
    total += np.multiply(lo_v, lo_v, out=lo_v)
    np.less_equal(total, bound.reshape(-1), out=test)  # NaN (a missing neighbour, or inf * 0): a candidate
    cand |= np.logical_not(test, out=test)
    index = np.flatnonzero(cand)
    return index[~np.isnan(flat[index])]


def _dropout_exact(
    depth: NDArray,
    index: NDArray,
    intrinsics: CameraIntrinsics,
    start_deg: float,
    end_deg: float,
    edge_jump: float,
    edge_dropout: float,
    edge_per_depth: float,
) -> NDArray:
    """The dropout probability of the flat pixels ``index`` (with readings): pixel by pixel the
    float32 arithmetic of :func:`_axis_slope`, :func:`_geometry_into` and
    :func:`_dropout_dense_into`, so the same values. Rows of the ``(4, n)`` arrays: the left,
    right, upper and lower neighbour (``_FAR`` where missing or outside the image)."""
    width = depth.shape[1]
    flat = depth.reshape(-1)
    x, y, inv_norm, border = _pixel_maps(intrinsics)
    z = flat[index]
    around = index + np.array([[-1], [1], [-width], [width]])
    outside = (border[index] & np.array([[1], [2], [4], [8]], dtype=np.uint8)) != 0
    near = np.fmin(np.take(flat, around, mode="clip"), _FAR)  # a missing depth: _FAR
    near[outside] = _FAR
    diff = near - z  # the backward differences z - z_b are their negatives, exactly
    step = np.abs(diff)
    limit = z * _F32(math.tan(math.radians(89.0)) / min(intrinsics.fx, intrinsics.fy))
    back = step[0::2] < step[1::2]  # (2, n): along the row, down the column
    slope = np.where(back, -diff[0::2], diff[1::2])
    slope *= np.array([[intrinsics.fx], [intrinsics.fy]], dtype=_F32)
    slope /= np.where(back, near[0::2], near[1::2])
    valid = np.all(np.minimum(step[0::2], step[1::2]) <= limit, axis=0)
    gu, gv = slope
    nz = gu * x[index]
    nz += gv * y[index]
    nz += _F32(1.0)
    nz *= nz
    nz += gu * gu
    nz += gv * gv
    np.sqrt(nz, out=nz)
    np.divide(inv_norm[index], nz, out=nz)
    np.minimum(nz, _F32(1.0), out=nz)
    prob = np.arccos(nz, out=nz)
    prob[~valid] = _F32(1.0) + _F32(math.radians(end_deg))  # no normal (an edge or a speck): 1 below
    prob -= _F32(math.radians(start_deg))
    prob *= _F32(1.0 / math.radians(end_deg - start_deg))
    np.clip(prob, _F32(0.0), _F32(1.0), out=prob)
    if edge_dropout > 0:
        if edge_per_depth > 0:
            bound = np.minimum(near, z)
            bound *= _F32(edge_per_depth)
            bound += _F32(edge_jump)
        else:
            bound = _F32(edge_jump)
        edges = np.any((step > bound) & ~outside, axis=0)
        np.maximum(prob, _F32(edge_dropout), out=prob, where=edges)
    return prob


def _dropout_sparse(
    depth: NDArray,
    intrinsics: CameraIntrinsics,
    start_deg: float,
    end_deg: float,
    edge_jump: float,
    edge_dropout: float,
    edge_per_depth: float = 0.0,
) -> tuple[NDArray, NDArray]:
    """The pixels that may be lost and their dropout probabilities: flat indices (a superset of
    those with a probability above 0) and float32 values equal to :func:`_dropout_dense_into`'s
    there. Most pixels of a render face the camera and are no edge, so most of the work is on a
    few per cent of the image (:func:`_dropout_candidates`, then :func:`_dropout_exact`)."""
    height, width = depth.shape
    if min(height, width) < _SPARSE_MIN_SIDE:
        prob = _scratch("ds_prob", depth.shape)
        _dropout_dense_into(depth, intrinsics, start_deg, end_deg, edge_jump, edge_dropout, prob, edge_per_depth)
        index = np.flatnonzero(prob)
        return index, prob.reshape(-1)[index]
    edge = (edge_jump, edge_per_depth) if edge_dropout > 0 else None
    index = _dropout_candidates(depth, intrinsics, start_deg, edge)
    prob = _dropout_exact(depth, index, intrinsics, start_deg, end_deg, edge_jump, edge_dropout, edge_per_depth)
    return index, prob


@functools.lru_cache(maxsize=64)
def _lerp_table(n_in: int, n_out: int, count: int, centred: bool) -> tuple[NDArray, NDArray, NDArray]:
    """Source indices below and above, and the weight of the upper one, for the first ``count``
    of ``n_out`` linearly interpolated samples of ``n_in``: corner-aligned
    (``scipy.ndimage.zoom(order=1, grid_mode=False)``) or pixel-centre aligned with the border
    clamped (``centred``)."""
    out = np.arange(count, dtype=np.float64)
    if n_in == 1:
        low = np.zeros(count, dtype=np.intp)
        tables = (low, low, np.zeros(count))
    else:
        if centred:
            pos = np.clip((out + 0.5) * (n_in / n_out) - 0.5, 0.0, n_in - 1.0)
        else:
            pos = out * ((n_in - 1) / (n_out - 1)) if n_out > 1 else np.zeros(count)
        low = np.minimum(np.floor(pos).astype(np.intp), n_in - 2)
        tables = (low, low + 1, pos - low)
    for table in tables:
        table.setflags(write=False)
    return tables


@functools.lru_cache(maxsize=64)
def _lerp_table_f32(n_in: int, n_out: int, count: int, centred: bool) -> tuple[NDArray, NDArray, NDArray]:
    """:func:`_lerp_table` with float32 weights."""
    low, high, weight = _lerp_table(n_in, n_out, count, centred)
    weight = weight.astype(_F32)
    weight.setflags(write=False)
    return low, high, weight


def _upsample_into(
    coarse: NDArray, full_shape: tuple[int, int], centred: bool, out: NDArray, slot: str, below: NDArray | None = None
) -> None:
    """``out`` = the bilinear upsampling of ``coarse`` to ``full_shape``, cropped to ``out``'s
    shape (columns first, on the small array; the rows are then whole-row copies); ``below`` is
    a work buffer of ``out``'s shape and type (one of its own when ``None``)."""
    (rows, cols), (full_rows, full_cols) = out.shape, full_shape
    r0, r1, rw = _lerp_table(coarse.shape[0], full_rows, rows, centred)
    c0, c1, cw = _lerp_table(coarse.shape[1], full_cols, cols, centred)
    left = np.take(coarse, c0, axis=1, out=_scratch(slot + "_l", (coarse.shape[0], cols), coarse.dtype))
    right = np.take(coarse, c1, axis=1, out=_scratch(slot + "_r", (coarse.shape[0], cols), coarse.dtype))
    right -= left
    right *= cw
    right += left
    np.take(right, r0, axis=0, out=out)
    if below is None:
        below = _scratch(slot + "_b", out.shape, coarse.dtype)
    np.take(right, r1, axis=0, out=below)
    below -= out
    below *= rw[:, None]
    out += below


def _upsample_transposed(coarse_t: NDArray, full_shape: tuple[int, int], shape: tuple[int, int]) -> NDArray:
    """A new float32 array ``shape``: the corner-aligned bilinear upsampling (what
    ``scipy.ndimage.zoom(order=1, grid_mode=False)`` gives) of the grid ``coarse_t.T`` to
    ``full_shape``, cropped. The grid comes transposed so that both passes gather whole rows
    (numpy copies rows far faster than it gathers single values along a row)."""
    (rows, cols), (full_rows, full_cols) = shape, full_shape
    r0, _, rw = _lerp_table_f32(coarse_t.shape[1], full_rows, rows, False)
    c0, _, cw = _lerp_table_f32(coarse_t.shape[0], full_cols, cols, False)
    if coarse_t.shape[0] > 1:  # along the rows (of the transposed grid): low + w (high - low)
        step = coarse_t[1:] - coarse_t[:-1]
        columns = step[c0]
        columns *= cw[:, None]
        columns += coarse_t[c0]
    else:
        columns = coarse_t[c0]
    grid = np.ascontiguousarray(columns.T)
    out = grid[r0]
    if grid.shape[0] > 1:
        below = (grid[1:] - grid[:-1])[r0]
        below *= rw[:, None]
        out += below
    return out


# ------------------------------------------------------------------------------ models
@runtime_checkable
class NoiseModel(Protocol):
    """Maps a clean depth image (NaN = no reading) to a noisy one."""

    def apply(
        self, depth: NDArray[np.float32], intrinsics: CameraIntrinsics, rng: np.random.Generator | None
    ) -> NDArray[np.float32]: ...


@dataclass(frozen=True)
class NoNoise:
    """The identity: the clean render."""

    def apply(
        self, depth: NDArray[np.float32], intrinsics: CameraIntrinsics, rng: np.random.Generator | None = None
    ) -> NDArray[np.float32]:
        return np.asarray(depth, dtype=np.float32)


class _DrawnNoise:
    """What the random models share: :meth:`apply` checks ``rng`` and the image (in this order),
    then the model's ``_noisy`` draws the noise. A model names itself for the rng error as
    ``class Model(_DrawnNoise, name="...")``."""

    _name: ClassVar[str]

    def __init_subclass__(cls, name: str = "", **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if name:
            cls._name = name

    @_quiet
    def apply(
        self, depth: NDArray[np.float32], intrinsics: CameraIntrinsics, rng: np.random.Generator | None
    ) -> NDArray[np.float32]:
        rng = _need_rng(rng, self._name)
        return self._noisy(_check_shape(depth, intrinsics), intrinsics, rng)

    def _noisy(self, depth: NDArray, intrinsics: CameraIntrinsics, rng: np.random.Generator) -> NDArray[np.float32]:
        raise NotImplementedError


class _DropoutNoise(_DrawnNoise):
    """A random model that also loses pixels: the model's ``_dropout_into`` writes the per-pixel
    probability of losing each one."""

    @_quiet
    def dropout_probability(self, depth: NDArray, intrinsics: CameraIntrinsics) -> NDArray[np.float32]:
        """Per-pixel probability of losing the reading (the model's docstring says where); 0 where
        there is no reading anyway."""
        depth = _check_shape(depth, intrinsics)
        out = np.empty(depth.shape, dtype=_F32)
        self._dropout_into(depth, intrinsics, out)
        return out

    def _dropout_into(self, depth: NDArray, intrinsics: CameraIntrinsics, out: NDArray) -> None:
        raise NotImplementedError


@dataclass(frozen=True)
class GaussianNoise(_DropoutNoise, name="gaussian"):
    """Depth-dependent Gaussian noise with grazing-angle and edge dropouts (module docstring)."""

    sigma_base: float = 0.0008
    sigma_quad: float = 0.0019
    z_ref: float = 0.4
    correlation_fraction: float = 1.0 / 160.0
    sigma_white: float = 0.0002
    grazing_start_deg: float = 70.0
    grazing_end_deg: float = 85.0
    edge_jump: float = 0.01
    edge_dropout: float = 0.5

    def __post_init__(self) -> None:
        if self.sigma_base < 0 or self.sigma_quad < 0 or self.sigma_white < 0:
            raise ValueError("noise deviations must be >= 0")
        if not 0.0 < self.correlation_fraction <= 1.0:
            raise ValueError("correlation_fraction must lie in (0, 1]")
        if not 0.0 < self.grazing_start_deg < self.grazing_end_deg <= 90.0:
            raise ValueError("need 0 < grazing_start_deg < grazing_end_deg <= 90")
        if not 0.0 <= self.edge_dropout <= 1.0:
            raise ValueError("edge_dropout must be a probability")

    def sigma(self, z: NDArray) -> NDArray:
        """Axial standard deviation (m) at depth ``z``."""
        return self.sigma_base + self.sigma_quad * (np.asarray(z) - self.z_ref) ** 2

    def _dropout_into(self, depth: NDArray, intrinsics: CameraIntrinsics, out: NDArray) -> None:
        start, end = self.grazing_start_deg, self.grazing_end_deg
        index, prob = _dropout_sparse(depth, intrinsics, start, end, self.edge_jump, self.edge_dropout)
        out[...] = 0.0  # the dense map of the sparse probabilities
        out.reshape(-1)[index] = prob

    def _noisy(self, clean: NDArray, intrinsics: CameraIntrinsics, rng: np.random.Generator) -> NDArray[np.float32]:
        shape = clean.shape
        height, width = shape
        size = height * width
        cell = max(1, int(round(self.correlation_fraction * width)))
        grid = (height // cell + 2, width // cell + 2)
        nodes = grid[0] * grid[1]
        # the random stream, 16-bit draws (_random16): coarse grid, white noise, dropout uniforms
        bits = _random16(rng, nodes + 2 * size)
        coarse_t = np.take(_normal_table(1.0), bits[:nodes]).reshape(grid[::-1])  # column by column
        if cell > 1:  # what scipy.ndimage.zoom(coarse, cell, order=1, grid_mode=False) gives, cropped
            full = (round(grid[0] * cell), round(grid[1] * cell))
            noisy = _upsample_transposed(coarse_t, full, shape)
        else:
            noisy = np.ascontiguousarray(coarse_t.T[:height, :width])
        sigma = np.subtract(clean, _F32(self.z_ref), out=_scratch("ga_sigma", shape))
        sigma *= sigma
        sigma *= _F32(self.sigma_quad)
        sigma += _F32(self.sigma_base)
        noisy *= sigma  # depth + field * sigma(depth) + white * sigma_white
        noisy += clean
        white = bits[nodes : nodes + size].reshape(shape)
        noisy += np.take(_normal_table(float(self.sigma_white)), white, out=sigma)
        start, end = self.grazing_start_deg, self.grazing_end_deg
        index, prob = _dropout_sparse(clean, intrinsics, start, end, self.edge_jump, self.edge_dropout)
        uniform = np.take(bits[nodes + size :], index).astype(_F32)
        uniform *= _F32(1.0 / 65536.0)  # k / 2^16, exact
        noisy.reshape(-1)[index[uniform < prob]] = np.nan
        return noisy


@dataclass(frozen=True)
class DexNetNoise(_DrawnNoise, name="dexnet"):
    """The Dex-Net 2.0 / GIGA depth noise: ``alpha * depth + field``.

    ``alpha ~ Gamma(shape=gamma_shape, scale=gamma_scale)`` is one factor for the whole image
    (mean ``shape * scale`` = 1, deviation ``sqrt(shape) * scale`` = 0.0316 with the defaults:
    the whole image scales by about 3 %). With probability ``gp_rate`` the image also gets
    ``field``: independent ``N(0, gp_sigma^2)`` values on a grid ``gp_scale`` times coarser than
    the image (``int(H / gp_scale) x int(W / gp_scale)`` nodes), upsampled bilinearly (pixel-centre
    aligned, border clamped), the cheap stand-in for a Gaussian process over pixel coordinates.
    Between grid nodes bilinear interpolation averages, so the field's deviation is ``gp_sigma``
    at a node and about 0.66 ``gp_sigma`` on average over the pixels at ``gp_scale`` 4. No pixel is
    lost.

    Sources: the model ``y = alpha * y_clean + epsilon`` (Gamma-distributed multiplicative noise,
    Gaussian-process additive noise) is Dex-Net 2.0's: J. Mahler et al., "Dex-Net 2.0: Deep
    Learning to Plan Robust Grasps with Synthetic Point Clouds and Analytic Grasp Metrics",
    RSS 2017. The published parameter values, used here, are the ones GIGA applies to its
    simulated depth images (Z. Jiang et al., "Synergies Between Affordance and Geometry: 6-DoF
    Grasp Detection via Implicit Representations", RSS 2021): Gamma shape 1000 and scale 0.001,
    sigma 0.005 m on a grid 4x coarser than the image, applied with probability 0.5. GIGA's
    resize pads the border with zeros, which damps the field in the outermost two pixels; here
    the border is clamped instead.
    """

    gamma_shape: float = 1000.0
    gamma_scale: float = 0.001
    gp_sigma: float = 0.005
    gp_scale: float = 4.0
    gp_rate: float = 0.5

    def __post_init__(self) -> None:
        if self.gamma_shape <= 0 or self.gamma_scale <= 0:
            raise ValueError("gamma_shape and gamma_scale must be > 0")
        if self.gp_sigma < 0:
            raise ValueError("gp_sigma must be >= 0")
        if self.gp_scale < 1:
            raise ValueError("gp_scale must be >= 1")
        if not 0.0 <= self.gp_rate <= 1.0:
            raise ValueError("gp_rate must be a probability")

    def grid_shape(self, height: int, width: int) -> tuple[int, int]:
        """Nodes of the coarse grid for an image of this size."""
        return max(1, int(height / self.gp_scale)), max(1, int(width / self.gp_scale))

    def _noisy(self, depth: NDArray, intrinsics: CameraIntrinsics, rng: np.random.Generator) -> NDArray[np.float32]:
        alpha = rng.gamma(self.gamma_shape, self.gamma_scale)
        with_field = rng.random() < self.gp_rate
        coarse = rng.standard_normal(self.grid_shape(*depth.shape), dtype=_F32)
        noisy = np.multiply(depth, _F32(alpha))
        if with_field:
            coarse *= _F32(self.gp_sigma)
            field = _scratch("dx_field", depth.shape)
            _upsample_into(coarse, depth.shape, True, field, "dx_up")
            noisy += field
        return noisy


def _lateral_resample_into(depth: NDArray, du: NDArray, dv: NDArray, jump: float, out: NDArray) -> None:
    """``out`` = the depth seen ``(du, dv)`` pixels away: bilinear inside a smooth 2x2 cell (all
    four valid, within ``jump`` of each other), the nearest pixel elsewhere, so edges stay sharp
    (jagged); a pixel without a reading keeps none. ``du`` and ``dv`` are overwritten."""
    height, width = depth.shape
    shape = depth.shape
    if height < 2 or width < 2:
        out[...] = depth
        return
    uu, vv = du, dv
    uu += np.arange(width, dtype=_F32)[None, :]
    vv += np.arange(height, dtype=_F32)[:, None]
    np.clip(uu, _F32(0.0), _F32(width - 1.001), out=uu)  # below the last column: floor <= W - 2
    np.clip(vv, _F32(0.0), _F32(height - 1.001), out=vv)
    fu = np.floor(uu, out=_work(0, shape))
    fv = np.floor(vv, out=_work(1, shape))
    corner = np.multiply(fv, _F32(width), out=_work(2, shape))
    corner += fu  # flat index of the upper-left corner, exact in float32 below 2^24 pixels
    index = _scratch("lr_index", shape, np.intp)
    np.copyto(index, corner, casting="unsafe")
    np.subtract(uu, fu, out=fu)  # fractions
    np.subtract(vv, fv, out=fv)
    flat = depth.reshape(-1)
    z00 = np.take(flat, index, out=_work(3, shape))
    index += 1
    z01 = np.take(flat, index, out=_work(4, shape))
    index += width
    z11 = np.take(flat, index, out=_work(5, shape))
    index -= 1
    z10 = np.take(flat, index, out=_work(6, shape))
    spread = np.maximum(z00, z01, out=_work(7, shape))
    np.maximum(spread, z10, out=spread)
    np.maximum(spread, z11, out=spread)
    low = np.minimum(z00, z01, out=out)
    np.minimum(low, z10, out=low)
    np.minimum(low, z11, out=low)
    spread -= low
    smooth = np.less_equal(spread, _F32(jump), out=_scratch("lr_smooth", shape, np.bool_))  # NaN: not smooth
    z01 -= z00
    z01 *= fu
    z01 += z00  # along the top row
    z11 -= z10
    z11 *= fu
    z11 += z10  # along the bottom row
    z11 -= z01
    z11 *= fv
    z11 += z01  # bilinear
    np.rint(uu, out=uu)
    np.rint(vv, out=vv)
    vv *= _F32(width)
    vv += uu
    np.copyto(index, vv, casting="unsafe")
    np.take(flat, index, out=out)  # the nearest pixel
    np.copyto(out, z11, where=smooth)
    np.copyto(out, np.nan, where=np.isnan(depth, out=smooth))


@dataclass(frozen=True)
class KinectNoise(_DrawnNoise, name="kinect"):
    """The Kinect v1 noise model of Nguyen, Izadi & Lovell 2012: axial and lateral Gaussian noise
    as functions of depth ``z`` (m) and incidence angle ``theta`` (rad).

    Axial (in depth), per pixel::

        sigma_z(z, theta) = 0.0012 + 0.0019 (z - 0.4)^2                       m, theta <= 60 deg
        sigma_z(z, theta) = 0.0012 + 0.0019 (z - 0.4)^2
                            + 0.0001 / sqrt(z) * theta^2 / (pi/2 - theta)^2    m, theta > 60 deg

    Lateral, each image axis::

        sigma_L(theta) = 0.8 + 0.035 theta / (pi/2 - theta)   px   (sigma_L z / f in metres)

    Source: C. V. Nguyen, S. Izadi, D. Lovell, "Modeling Kinect Sensor Noise for Improved 3D
    Reconstruction and Tracking", 3DIMPVT 2012, pp. 524-530, doi:10.1109/3DIMPVT.2012.84 (the
    formulas above; the angle term of the axial noise only above 60 deg, as there). The fit used
    distances from about half a metre on (docs/DESIGN.md section 12 notes 0.5-2.75 m); nearer,
    the formula is extrapolated.

    Choices made here, not in the paper: ``theta`` is the angle between the pixel's viewing ray
    and the surface normal estimated from the depth image; it is capped at ``max_angle_deg``
    (both formulas diverge at grazing incidence); where no normal exists (a depth edge, a
    speck) the angle terms are left out. Lateral noise moves where each pixel reads the
    surface: the depth ``(du, dv) ~ N(0, sigma_L^2)`` pixels away, interpolated bilinearly on a
    smooth surface and taken from the nearest pixel across an edge (``edge_jump``), so
    silhouettes become jagged; axial noise is then added. The model loses no pixel except where
    a silhouette pixel reads the empty side of its edge.
    """

    sigma_base: float = 0.0012
    sigma_quad: float = 0.0019
    z_ref: float = 0.4
    sigma_angle: float = 0.0001
    angle_threshold_deg: float = 60.0
    lateral_px: float = 0.8
    lateral_angle: float = 0.035
    max_angle_deg: float = 85.0
    edge_jump: float = 0.01

    def __post_init__(self) -> None:
        if min(self.sigma_base, self.sigma_quad, self.sigma_angle, self.lateral_px, self.lateral_angle) < 0:
            raise ValueError("noise coefficients must be >= 0")
        if not 0.0 < self.max_angle_deg < 90.0:
            raise ValueError("max_angle_deg must lie in (0, 90)")
        if self.edge_jump <= 0:
            raise ValueError("edge_jump must be > 0")

    def _theta_ratio_into(self, theta: NDArray, ratio: NDArray) -> None:
        """In place: ``theta`` capped (NaN: 0); ``ratio = theta / (pi/2 - theta)``."""
        dtype = theta.dtype.type
        np.copyto(theta, dtype(0.0), where=np.isnan(theta))
        np.minimum(theta, dtype(math.radians(self.max_angle_deg)), out=theta)
        np.subtract(dtype(0.5 * math.pi), theta, out=ratio)
        np.divide(theta, ratio, out=ratio)

    def _sigma_axial_into(
        self, z: NDArray, theta: NDArray, ratio: NDArray, out: NDArray, work: tuple[NDArray, NDArray]
    ) -> None:
        dtype = out.dtype.type
        np.subtract(z, dtype(self.z_ref), out=out)
        out *= out
        out *= dtype(self.sigma_quad)
        out += dtype(self.sigma_base)
        angle = np.multiply(ratio, ratio, out=work[0])
        angle /= np.sqrt(z, out=work[1])
        angle *= dtype(self.sigma_angle)
        steep = np.greater(theta, dtype(math.radians(self.angle_threshold_deg)))
        np.add(out, angle, out=out, where=steep)

    @_quiet
    def sigma_axial(self, z: NDArray, theta: NDArray) -> NDArray:
        """Axial deviation (m) at depth ``z`` (m) and incidence ``theta`` (rad; NaN: no angle term)."""
        z = np.asarray(z, dtype=np.float64)
        theta = np.array(np.broadcast_to(theta, z.shape), dtype=np.float64)
        ratio = np.empty_like(theta)
        self._theta_ratio_into(theta, ratio)
        out = np.empty_like(theta)
        self._sigma_axial_into(z, theta, ratio, out, (np.empty_like(theta), np.empty_like(theta)))
        return out

    @_quiet
    def sigma_lateral_px(self, theta: NDArray) -> NDArray:
        """Lateral deviation (px, each image axis) at incidence ``theta`` (rad; NaN: no angle term)."""
        theta = np.array(theta, dtype=np.float64)
        ratio = np.empty_like(theta)
        self._theta_ratio_into(theta, ratio)
        return self.lateral_px + self.lateral_angle * ratio

    def _noisy(self, depth: NDArray, intrinsics: CameraIntrinsics, rng: np.random.Generator) -> NDArray[np.float32]:
        shape = depth.shape
        out = np.empty(shape, dtype=_F32)  # the axial noise first, the result last
        du, dv = _scratch("ki_du", shape), _scratch("ki_dv", shape)
        _normals(rng, [du, dv, out])
        theta, ratio = _scratch("ki_theta", shape), _scratch("ki_ratio", shape)
        _incidence_into(depth, intrinsics, True, theta)
        self._theta_ratio_into(theta, ratio)
        sigma = _scratch("ki_sigma", shape)
        self._sigma_axial_into(depth, theta, ratio, sigma, (_work(0, shape), _work(1, shape)))
        out *= sigma
        lateral = ratio
        lateral *= _F32(self.lateral_angle)
        lateral += _F32(self.lateral_px)
        du *= lateral
        dv *= lateral
        seen = theta  # the angles are used up
        _lateral_resample_into(depth, du, dv, self.edge_jump, seen)
        out += seen
        return out


@dataclass(frozen=True)
class SR300Noise(_DropoutNoise, name="sr300"):
    """A short-range coded-light model of the Intel RealSense SR300 (the paper's sensor).

    * Axial Gaussian noise ``sigma(z) = sigma_base + sigma_quad z^2`` (m): a triangulating
      sensor's depth error grows with the square of the distance. Defaults 0.0002 + 0.003 z^2:
      0.3 mm at 0.2 m, 1.0 mm at 0.5 m, 3.2 mm at 1 m, 7 mm at 1.5 m.
    * Depth in steps of ``depth_step`` = 0.125 mm, the SR300's depth resolution.
    * Nothing nearer than ``min_range`` = 0.2 m or farther than ``max_range`` = 1.5 m.
    * Pixels at grazing incidence are lost with a probability rising linearly from 0 at
      ``grazing_start_deg`` (65) to 1 at ``grazing_end_deg`` (80): the projected code lines crowd
      together and no longer decode. Pixels on a depth edge are lost with probability
      ``edge_dropout`` (0.9), where the decoded code mixes two surfaces: a 4-neighbour farther
      away in depth than any surface the camera still sees could put it
      (:meth:`edge_step`, ``z tan(grazing_end_deg) / f``, so the rule does not depend on
      resolution or distance), or a missing one. Pixels without a normal (specks) are lost.

    Sources: the characterisation the model is meant to follow is M. Carfagni, R. Furferi,
    L. Governi, M. Servi, F. Uccheddu, Y. Volpe, "On the Performance of the Intel SR300 Depth
    Camera: Metrological and Critical Characterization", IEEE Sensors Journal 17(14):4508-4519,
    2017, doi:10.1109/JSEN.2017.2703829. Its tables could not be consulted where this was
    written, so no number here is taken from them: the form of ``sigma(z)`` is the square law of
    any triangulating sensor, and its two coefficients, the dropout angles and the edge rate are
    set by hand to the magnitudes short-range coded-light cameras show (below a millimetre near
    0.2 m, a few millimetres at 1 m). Fit ``sigma_base`` and ``sigma_quad`` to the paper's random
    error against distance (or to a measured camera) before relying on them. The range, 0.2-1.5 m
    (best 0.2-1.2 m), is Intel's specification of the camera; the coded-light principle and the
    0.125 mm depth resolution are from A. Zabatani et al., "Intel RealSense SR300 Coded Light
    Depth Camera", IEEE TPAMI 42(10):2333-2345, 2020.
    """

    sigma_base: float = 0.0002
    sigma_quad: float = 0.003
    depth_step: float = 0.000125
    min_range: float = 0.2
    max_range: float = 1.5
    grazing_start_deg: float = 65.0
    grazing_end_deg: float = 80.0
    edge_dropout: float = 0.9

    def __post_init__(self) -> None:
        if self.sigma_base < 0 or self.sigma_quad < 0 or self.depth_step < 0:
            raise ValueError("sigma_base, sigma_quad and depth_step must be >= 0")
        if not 0.0 <= self.min_range < self.max_range:
            raise ValueError("need 0 <= min_range < max_range")
        if not 0.0 < self.grazing_start_deg < self.grazing_end_deg <= 90.0:
            raise ValueError("need 0 < grazing_start_deg < grazing_end_deg <= 90")
        if not 0.0 <= self.edge_dropout <= 1.0:
            raise ValueError("edge_dropout must be a probability")

    def sigma(self, z: NDArray) -> NDArray:
        """Axial standard deviation (m) at depth ``z``."""
        z = np.asarray(z)
        return self.sigma_base + self.sigma_quad * z * z

    def edge_step(self, z: ArrayLike, intrinsics: CameraIntrinsics) -> NDArray:
        """The smallest depth step (m) to a neighbour that counts as a depth edge at depth ``z``:
        more than a surface at ``grazing_end_deg`` gives between neighbouring pixels."""
        return np.asarray(z) * (math.tan(math.radians(self.grazing_end_deg)) / min(intrinsics.fx, intrinsics.fy))

    def _dropout_into(self, depth: NDArray, intrinsics: CameraIntrinsics, out: NDArray) -> None:
        """Grazing incidence, depth edges, out of range (probability 1)."""
        per_depth = float(self.edge_step(1.0, intrinsics))
        start, end = self.grazing_start_deg, self.grazing_end_deg
        # the full-image computation: the sparse one (_dropout_sparse) gives the same values, but
        # its lower grazing angle and per-depth edges leave it 10-20 % of a render to do pixel by
        # pixel, no faster than the dense passes
        _dropout_dense_into(depth, intrinsics, start, end, 0.0, self.edge_dropout, out, edge_per_depth=per_depth)
        outside = np.less(depth, _F32(self.min_range), out=_scratch("sr_outside", depth.shape, np.bool_))
        outside |= np.greater(depth, _F32(self.max_range), out=_scratch("sr_far", depth.shape, np.bool_))
        np.copyto(out, _F32(1.0), where=outside)

    def _noisy(self, depth: NDArray, intrinsics: CameraIntrinsics, rng: np.random.Generator) -> NDArray[np.float32]:
        shape = depth.shape
        noisy = np.empty(shape, dtype=_F32)
        _normals(rng, [noisy])
        uniform = rng.random(out=_scratch("sr_uniform", shape), dtype=_F32)
        sigma = np.multiply(depth, depth, out=_scratch("sr_sigma", shape))
        sigma *= _F32(self.sigma_quad)
        sigma += _F32(self.sigma_base)
        noisy *= sigma
        noisy += depth
        if self.depth_step > 0:
            noisy *= _F32(1.0 / self.depth_step)
            np.rint(noisy, out=noisy)
            noisy *= _F32(self.depth_step)
        prob = _scratch("sr_prob", shape)
        self._dropout_into(depth, intrinsics, prob)
        np.copyto(noisy, np.nan, where=np.less(uniform, prob, out=_scratch("sr_lost", shape, np.bool_)))
        return noisy


_FACTORIES = {
    "none": NoNoise,
    "gaussian": GaussianNoise,
    "dexnet": DexNetNoise,
    "kinect": KinectNoise,
    "sr300": SR300Noise,
}
assert tuple(_FACTORIES) == NOISE_MODELS


def make_noise(noise: str | NoiseModel) -> NoiseModel:
    """A noise model from its name (one of :data:`NOISE_MODELS`) or an instance."""
    if isinstance(noise, str):
        if noise not in _FACTORIES:
            raise ValueError(f"unknown noise model {noise!r}; use one of {list(NOISE_MODELS)} or a NoiseModel")
        return _FACTORIES[noise]()
    if not isinstance(noise, NoiseModel):
        raise TypeError(
            f"noise must be a name or have an apply(depth, intrinsics, rng) method, got {type(noise).__name__}"
        )
    return noise
