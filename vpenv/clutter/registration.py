"""Registering one believed cloud to another: the alignment view's correction of a grasp.

The alignment view (view 3) looks at the target from behind the hand, close to where the arm
will stand when it executes. Its cloud is misregistered by the error at *that* configuration,
the cloud the grasp was chosen in by the error at an earlier view's. :func:`register` finds the
rigid transform ``T`` that maps the earlier cloud onto the new one (``T @ source ~ target``), so
``T @ grasp`` is the grasp where the object appears from the camera that will execute it
(docs/DESIGN.md section 11). Only clouds are read (section 11.2).

The method is point-to-plane ICP (Chen and Medioni 1992; Rusinkiewicz and Levoy 2001): each
source point is paired with its nearest target point (a :class:`scipy.spatial.cKDTree`) within a
correspondence distance that shrinks from ``max_distance`` to ``final_distance``; the small
rotation and translation that minimise the squared distances along the target normals are solved
from the 6x6 normal equations about a ``pivot`` (the grasp centre) in the directions the pairs
pin down (a motion they leave free, such as sliding along a flat face or turning about a lone
cylinder's axis, is left out: the correction changes nothing the clouds cannot tell; the
directions from :func:`vpenv.numerics.eigh3` of the translation block and of the rotation
block's Schur complement, the step from :func:`vpenv.numerics.solve_spd`), until
an update is below ``tolerance`` and ``tolerance_angle`` at the final distance.
:func:`rejection` says why a result is not to be trusted (no convergence, too little overlap, a
correction implausibly large for a calibration error).

Everything that feeds the accept/reject decision is summed in index order with elementwise
operations or the C library's scalar functions (:mod:`vpenv.numerics`; docs/DESIGN.md
section 15), so a seed gives the same decision on every CPU.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from vpenv import numerics
from vpenv.geometry import make_pose, rotation_about_axis

FloatArray = NDArray[np.float64]

#: Fewest source points (and correspondences) a registration is tried with.
MIN_POINTS = 30
#: Neighbours of a point whose plane gives its normal when a cloud has none.
NORMAL_NEIGHBOURS = 10


@dataclass(frozen=True)
class Registration:
    """The result of :func:`register`.

    Attributes:
        transform: ``(4, 4)`` rigid transform, world frame, mapping the source onto the target.
        translation: how far ``transform`` moves the pivot (m).
        rotation_deg: its rotation angle (deg).
        fitness: the fraction of (sub-sampled) source points with a target point within
            ``inlier_distance`` after the transform (the overlap the two clouds share).
        rmse: the root mean square distance of those inliers to their nearest target point (m).
        iterations: ICP iterations run.
        converged: the last update was below the tolerances at the final correspondence distance.
        constraint_translation, constraint_rotation: how well the last iteration's pairs pin the
            translation and the rotation down (:func:`_step`; the stability of point-to-plane
            ICP, Gelfand et al. 2003): near 0, a motion the clouds leave free.
        free: directions (of 6) the last step left out as not pinned down.
        fitness_before: :attr:`fitness` without the transform.
        source_points, target_points: points used (after sub-sampling the source).
    """

    transform: FloatArray
    translation: float
    rotation_deg: float
    fitness: float
    rmse: float
    iterations: int
    converged: bool
    source_points: int
    target_points: int
    constraint_translation: float = 0.0
    constraint_rotation: float = 0.0
    free: int = 0
    fitness_before: float = 0.0

    def to_dict(self) -> dict[str, float | int | bool]:
        """The scalar fields (for the records)."""
        return {
            "translation": float(self.translation),
            "rotation_deg": float(self.rotation_deg),
            "fitness": float(self.fitness),
            "rmse": float(self.rmse),
            "iterations": int(self.iterations),
            "converged": bool(self.converged),
            "source_points": int(self.source_points),
            "target_points": int(self.target_points),
            "constraint_translation": float(self.constraint_translation),
            "constraint_rotation": float(self.constraint_rotation),
            "free": int(self.free),
            "fitness_before": float(self.fitness_before),
        }


def _points(value: ArrayLike, name: str) -> FloatArray:
    a = np.asarray(value, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must be (N, 3) points, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} holds non-finite values")
    return a


def subsample(points: NDArray, max_points: int) -> NDArray:
    """At most ``max_points`` of ``points``, every k-th in index order (deterministic)."""
    n = len(points)
    if n <= max_points:
        return points
    step = -(-n // max_points)  # ceil
    return points[::step]


def estimate_normals(points: ArrayLike, neighbours: int = NORMAL_NEIGHBOURS) -> FloatArray:
    """Unit normals ``(N, 3)`` of ``points``: the direction of least spread of each point's
    ``neighbours`` nearest points (their covariance's smallest eigenvector, :func:`numerics.eigh3`);
    the sign is arbitrary (point-to-plane distances do not read it)."""
    points = _points(points, "points")
    if len(points) < 3:
        raise ValueError(f"normals need at least 3 points, got {len(points)}")
    k = min(int(neighbours), len(points))
    _, index = cKDTree(points).query(points, k=k)
    near = points[index]  # (N, k, 3)
    centred = near - np.add.reduce(near, axis=1)[:, None, :] / k
    cov = np.add.reduce(centred[:, :, :, None] * centred[:, :, None, :], axis=1)
    _, vectors = numerics.eigh3(cov)
    return vectors[:, :, 0]


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """Row-wise cross products with elementwise operations."""
    return np.stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ],
        axis=1,
    )


def _step(
    a: FloatArray, b: FloatArray, spread: float, count: int, min_move: float, min_turn: float, damping: float
) -> tuple[FloatArray, float, float, int]:
    """One Gauss-Newton step ``(w, v)`` of the normal equations ``a x = b`` in the directions
    the pairs pin down, and how well they do: ``(x, move, turn, free)``.

    ``move``: the smallest eigenvalue of the translation block per pair (1/3 for normals spread
    evenly over three faces, 0 when the pairs leave a slide free); ``turn``: the smallest
    eigenvalue of the rotation block, with the kept translations free to compensate (its Schur
    complement), per pair over the pairs' mean squared distance from the pivot (0 when they
    leave a turn free, as about a lone cylinder's axis). Eigen-directions below ``min_move`` /
    ``min_turn`` are left out of the step (``free`` counts them), the rest solved exactly with
    ``damping`` times its diagonal added (Levenberg-Marquardt)."""
    move_values, move_vectors = numerics.eigh3(a[3:, 3:])
    kept_v = move_values / count >= min_move
    pv = move_vectors[:, kept_v]
    turning = a[:3, :3]
    if pv.shape[1]:
        coupling = numerics.matmul(a[:3, 3:], pv)  # (3, kv)
        turning = turning - numerics.matmul(coupling / move_values[kept_v], coupling.T)
    turn_values, turn_vectors = numerics.eigh3(turning)
    scale = count * spread
    kept_w = turn_values / scale >= min_turn if scale > 0 else np.zeros(3, dtype=bool)
    pw = turn_vectors[:, kept_w]
    kw, kv = pw.shape[1], pv.shape[1]
    move = float(max(0.0, move_values[0] / count))
    turn = float(max(0.0, turn_values[0] / scale)) if scale > 0 else 0.0
    free = 6 - kw - kv
    if kw + kv == 0:
        return np.zeros(6), move, turn, free
    basis = np.zeros((6, kw + kv))
    basis[:3, :kw], basis[3:, kw:] = pw, pv
    reduced = numerics.matmul(numerics.matmul(basis.T, a), basis)
    reduced = reduced + np.diag(np.diag(reduced) * damping)
    y = numerics.solve_spd(reduced, numerics.matmul(basis.T, b[:, None]))
    return numerics.matmul(basis, y)[:, 0], move, turn, free


def _angle_deg(rotation: FloatArray) -> float:
    trace = float(rotation[0, 0]) + float(rotation[1, 1]) + float(rotation[2, 2])
    return math.degrees(math.acos(min(1.0, max(-1.0, 0.5 * (trace - 1.0)))))


def register(
    source: ArrayLike,
    target: ArrayLike,
    target_normals: ArrayLike | None = None,
    *,
    source_normals: ArrayLike | None = None,
    pivot: ArrayLike | None = None,
    max_iterations: int = 40,
    max_distance: float = 0.05,
    final_distance: float = 0.008,
    shrink: float = 0.7,
    inlier_distance: float = 0.004,
    max_points: int = 2000,
    tolerance: float = 5e-5,
    tolerance_angle: float = 5e-4,
    damping: float = 0.05,
    max_normal_angle_deg: float = 45.0,
    min_move: float = 0.01,
    min_turn: float = 0.005,
) -> Registration:
    """Point-to-plane ICP of ``source`` onto ``target`` (module docstring).

    Args:
        source: ``(N, 3)`` points to move (the cloud the grasp was chosen in).
        target: ``(M, 3)`` points to move them onto (the new view's cloud).
        target_normals: ``(M, 3)`` normals of ``target`` (``None``: :func:`estimate_normals`).
        source_normals: ``(N, 3)`` normals of ``source`` (``None``: :func:`estimate_normals`).
        pivot: the point the rotation is solved about and whose displacement is
            ``translation`` (default: the source centroid).
        max_iterations: ICP iterations at most.
        max_distance, final_distance, shrink: the correspondence distance of iteration ``k`` is
            ``max(final_distance, max_distance * shrink**k)`` (m).
        inlier_distance: a source point within this of the target after the transform is an
            inlier (:attr:`Registration.fitness`).
        max_points: the source is sub-sampled to at most this many points (:func:`subsample`).
        tolerance, tolerance_angle: convergence: an update smaller than these (m, rad).
        max_normal_angle_deg: a pair whose normals (turned with the source) differ by more is
            no correspondence (either sign: a surface seen from two cameras), so a face one view
            saw and the other did not does not pull the source onto a neighbouring face.
        damping: each step's equations get ``damping`` times their diagonal added.
        min_move, min_turn: a translation or rotation direction the pairs pin down less than
            this (:func:`_step`; the slide along a flat face, the turn about a lone cylinder's
            axis) is left out of the step: the correction leaves what the clouds cannot tell.

    Returns:
        A :class:`Registration`; with fewer than :data:`MIN_POINTS` points or correspondences it
        is the identity, not converged, fitness 0.

    Raises:
        ValueError: bad shapes, non-finite values or parameters.
    """
    source = _points(source, "source")
    target = _points(target, "target")
    for name, value in (
        ("max_distance", max_distance),
        ("final_distance", final_distance),
        ("inlier_distance", inlier_distance),
        ("tolerance", tolerance),
        ("tolerance_angle", tolerance_angle),
    ):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be positive, got {value!r}")
    if not (0 < shrink <= 1) or max_iterations < 1 or max_points < 1 or not (damping >= 0):
        raise ValueError("shrink must be in (0, 1], max_iterations and max_points >= 1, damping >= 0")
    if not (min_move >= 0 and min_turn >= 0):
        raise ValueError(f"min_move and min_turn must be >= 0, got {min_move!r}, {min_turn!r}")
    if not (0 <= max_normal_angle_deg <= 90):
        raise ValueError(f"max_normal_angle_deg must be in [0, 90], got {max_normal_angle_deg!r}")
    normals = None if target_normals is None else _points(target_normals, "target_normals")
    if normals is not None and len(normals) != len(target):
        raise ValueError(f"{len(normals)} normals for {len(target)} target points")
    turned = None if source_normals is None else _points(source_normals, "source_normals")
    if turned is not None and len(turned) != len(source):
        raise ValueError(f"{len(turned)} normals for {len(source)} source points")
    identity = np.eye(4)
    if len(source) < MIN_POINTS or len(target) < MIN_POINTS:
        n = len(subsample(source, int(max_points)))
        return Registration(identity, 0.0, 0.0, 0.0, float("nan"), 0, False, n, len(target), 0.0, 0.0, 6)
    if turned is None:
        turned = estimate_normals(source)
    if normals is None:
        normals = estimate_normals(target)
    keep = subsample(np.arange(len(source)), int(max_points))
    source, turned = source[keep], turned[keep]
    min_cos = math.cos(math.radians(max_normal_angle_deg))
    c = np.add.reduce(source, axis=0) / len(source) if pivot is None else np.asarray(pivot, dtype=np.float64)
    c = c.reshape(3)
    src = source - c
    dst = target - c
    tree = cKDTree(dst)
    rotation, shift = np.eye(3), np.zeros(3)
    converged, iterations = False, 0
    move = turn = 0.0
    free = 6
    for k in range(int(max_iterations)):
        iterations = k + 1
        reach = max(final_distance, max_distance * shrink**k)
        moved = numerics.matmul(src, rotation.T) + shift
        distance, index = tree.query(moved, distance_upper_bound=reach)
        pair = np.isfinite(distance)
        near = np.minimum(index, len(dst) - 1)
        facing = np.add.reduce(numerics.matmul(turned, rotation.T) * normals[near], axis=1)
        pair &= np.abs(facing) >= min_cos
        if np.count_nonzero(pair) < MIN_POINTS:
            break
        p, q, n = moved[pair], dst[index[pair]], normals[index[pair]]
        jac = np.concatenate([_cross(p, n), n], axis=1)  # d/d(w, v) of (p + w x p + v - q) . n
        residual = np.add.reduce((q - p) * n, axis=1)
        a = np.add.reduce(jac[:, :, None] * jac[:, None, :], axis=0)
        b = np.add.reduce(jac * residual[:, None], axis=0)
        spread = float(np.add.reduce(np.add.reduce(p * p, axis=1))) / len(p)
        x, move, turn, free = _step(a, b, spread, len(p), min_move, min_turn, damping)
        w, v = x[:3], x[3:]
        angle = float(numerics.norm(w))
        step = rotation_about_axis(w / angle, angle) if angle > 0 else np.eye(3)
        rotation = numerics.matmul(step, rotation)
        shift = numerics.matvec(step, shift) + v
        if reach <= final_distance and angle < tolerance_angle and float(numerics.norm(v)) < tolerance:
            converged = True
            break
    before = int(np.count_nonzero(np.isfinite(tree.query(src, distance_upper_bound=inlier_distance)[0])))
    moved = numerics.matmul(src, rotation.T) + shift
    distance, _ = tree.query(moved, distance_upper_bound=inlier_distance)
    inlier = np.isfinite(distance)
    count = int(np.count_nonzero(inlier))
    fitness = count / len(source)
    rmse = math.sqrt(float(np.add.reduce(distance[inlier] ** 2)) / count) if count else float("nan")
    # x -> R (x - c) + c + shift in the world frame
    offset = c - numerics.matvec(rotation, c) + shift
    transform = make_pose(rotation, offset)
    return Registration(
        transform,
        float(numerics.norm(shift)),
        _angle_deg(rotation),
        float(fitness),
        rmse,
        iterations,
        converged,
        len(source),
        len(target),
        move,
        turn,
        free,
        before / len(source),
    )


def rejection(
    result: Registration, max_translation: float, max_rotation_deg: float, min_fitness: float, max_free: int = 5
) -> str | None:
    """Why ``result`` is not to be applied (``None``: it is plausible), in this order:
    ``"not_converged"``, ``"low_fitness"`` (below ``min_fitness``), ``"no_gain"`` (no more of
    the source lies on the target than without the transform: nothing to correct, or a drift
    into another fit), ``"degenerate"`` (the clouds
    left more than ``max_free`` of the six directions free), ``"large_translation"`` (the pivot
    moves more than ``max_translation`` m) or ``"large_rotation"`` (more than
    ``max_rotation_deg``)."""
    if not result.converged:
        return "not_converged"
    if not result.fitness >= min_fitness:
        return "low_fitness"
    if not result.fitness > result.fitness_before:
        return "no_gain"
    if result.free > max_free:
        return "degenerate"
    if not result.translation <= max_translation:
        return "large_translation"
    if not result.rotation_deg <= max_rotation_deg:
        return "large_rotation"
    return None


__all__ = ["MIN_POINTS", "Registration", "estimate_normals", "register", "rejection", "subsample"]
