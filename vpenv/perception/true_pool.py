"""Pools of true grasps, one per object and resting pose: ground-truth targets without a search.

The paper's offline target is a random true grasp near a random surface point. Searching and
labelling candidates for it at every episode (:func:`vpenv.grasp.targets.sample_true_target`)
is most of an episode's cost. A :class:`TruePool` does that work once per object mesh and
stable resting pose: the hand search at ``num_samples`` points drawn uniformly from the whole
(voxelised) surface cloud, and every candidate it finds labelled against the mesh. An episode
then plays the per-episode protocol on the pool (:func:`sample_pooled_target`): the pool's
samples near a random surface point stand in for a new draw of samples there, and their
labelled candidates for a new search, so the chance that a point yields a target, and which
one, follow the same rules.

Why one pool serves every placement: a placed object rests in one of its stable poses, turned
by a yaw about the vertical and shifted in xy (:func:`vpenv.sim.scene.resting_pose`). Mesh
labels do not change under such a motion (the mesh tests move with the object and the table
test only looks at heights), so the pool is built at a canonical placement and moved with the
object. A pose that is not a resting pose of the model (a user's own placement) has no pool;
the caller then searches as before.

Pools are kept in memory (LRU) and on disk (:func:`vpenv.disk_cache.cache_dir`), keyed by the
mesh's digest, the stable pose and every parameter that shapes them, so a pool is the same
whichever process or episode built it. A damaged cache file is rebuilt with a warning.
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from vpenv import numerics
from vpenv.disk_cache import cache_dir
from vpenv.grasp.ground_truth import MeshGroundTruth
from vpenv.grasp.sampler import CandidateSampler
from vpenv.npzio import load_tagged_npz, save_tagged_npz
from vpenv.objects.model import ObjectModel, mesh_digest

#: Format tag of the cache files.
POOL_FORMAT = "vpenv-true-pool-2"
#: How far a pose may be from a resting pose (rotation cosine, height in m) and still use its pool.
_TILT_TOLERANCE = 1e-9
_HEIGHT_TOLERANCE = 1e-6
_FIELDS = ("canonical", "samples", "candidate_sample", "candidate_true", "poses")


@dataclass(frozen=True)
class TruePool:
    """The labelled candidates of one object in one resting pose, at its canonical placement.

    Attributes:
        canonical: ``(4, 4)`` object-to-world pose the pool was built at: the stable pose,
            resting on z = 0 at a yaw drawn from the pool's key, the object's origin above the
            world origin.
        samples: ``(m, 3)`` the surface points the hand search started from.
        candidate_sample: ``(c,)`` the sample of each candidate the search found.
        candidate_true: ``(c,)`` its mesh label.
        poses: ``(t, 4, 4)`` the true candidates' poses, in candidate order.
    """

    canonical: NDArray[np.float64]
    samples: NDArray[np.float64]
    candidate_sample: NDArray[np.int64]
    candidate_true: NDArray[np.bool_]
    poses: NDArray[np.float64]

    def __post_init__(self) -> None:
        c = len(self.candidate_sample)
        if self.canonical.shape != (4, 4) or self.samples.ndim != 2 or self.samples.shape[1:] != (3,):
            raise ValueError("canonical must be (4, 4) and samples (m, 3)")
        if self.candidate_true.shape != (c,) or self.poses.shape != (int(self.candidate_true.sum()), 4, 4):
            raise ValueError(f"{c} candidates, {int(self.candidate_true.sum())} true, {len(self.poses)} true poses")
        if c and not 0 <= int(self.candidate_sample.min()) <= int(self.candidate_sample.max()) < len(self.samples):
            raise ValueError("a candidate's sample index is out of range")

    def __len__(self) -> int:
        """The number of true grasps."""
        return len(self.poses)


@dataclass(frozen=True)
class PlacedPool:
    """A pool moved to a placement: ``motion @ pool.canonical`` is the object's pose."""

    pool: TruePool
    motion: NDArray[np.float64]

    def samples(self) -> NDArray[np.float64]:
        """``(m, 3)`` the sample points in the world."""
        return numerics.transform(self.pool.samples, self.motion)

    def pose(self, candidate: int) -> NDArray[np.float64]:
        """World pose ``(4, 4)`` of true candidate ``candidate`` (an index among all candidates)."""
        rank = int(np.count_nonzero(self.pool.candidate_true[:candidate]))
        return numerics.batched_matmul(self.motion, self.pool.poses[rank])


def canonical_placements(model: ObjectModel) -> NDArray[np.float64]:
    """``(k, 4, 4)`` the canonical placement of each of ``model.stable_poses()``."""
    transforms, _ = model.stable_poses()
    vertices = np.asarray(model.mesh.vertices, dtype=np.float64)
    out = np.array(transforms, dtype=np.float64, copy=True)
    out[:, :3, 3] = 0.0
    out[:, 2, 3] = -np.min(np.einsum("kij,vj->kvi", out[:, :3, :3], vertices)[:, :, 2], axis=1)
    return out


def resting_motion(canonical: NDArray[np.float64], pose: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """The yaw-and-xy motion taking ``canonical`` to ``pose``, or ``None`` if there is none."""
    rotation = numerics.batched_matmul(pose[:3, :3], canonical[:3, :3].T)
    if rotation[2, 2] < 1.0 - _TILT_TOLERANCE:
        return None
    translation = pose[:3, 3] - numerics.matvec(rotation, canonical[:3, 3])
    if abs(translation[2]) > _HEIGHT_TOLERANCE:
        return None
    motion = _turn(math.atan2(rotation[1, 0], rotation[0, 0]))
    motion[:2, 3] = translation[:2]
    return motion


def _turn(yaw: float) -> NDArray[np.float64]:
    """``(4, 4)`` rotation by ``yaw`` about the world's z axis."""
    turn = np.eye(4)
    turn[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    return turn


class TruePools:
    """Builds, caches and places :class:`TruePool` objects.

    Args:
        sampler: the target sampler (its hand and parameters, but ``num_samples``, are used).
        num_samples: sample points of a pool's hand search over the whole surface.
        size: pools kept in memory (about 0.1 MB each; the boxes' training split has 288).
        disk: also keep them in files under :func:`vpenv.disk_cache.cache_dir` (``"target_pool"``).
    """

    def __init__(self, sampler: CandidateSampler, num_samples: int = 1000, size: int = 512, disk: bool = True) -> None:
        for name, value in (("num_samples", num_samples), ("size", size)):
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        params = dataclasses.replace(sampler.params, num_samples=int(num_samples))
        self.sampler = CandidateSampler(sampler.hand, params)
        self.size, self.disk = int(size), bool(disk)
        self._memory: OrderedDict[str, TruePool] = OrderedDict()
        self._models: dict[str, tuple[ObjectModel, NDArray, dict[int, str]]] = {}  # placements, keys
        self.built = 0  # pools built by this object (not read from memory or disk)

    def place(self, model: ObjectModel, pose: NDArray, truth: MeshGroundTruth) -> PlacedPool | None:
        """The pool of ``model`` resting at ``pose`` (``truth``: its mesh ground truth), moved
        there; ``None`` when ``pose`` is not one of the model's resting poses."""
        pose = np.asarray(pose, dtype=np.float64)
        for index, canonical in enumerate(self._placements(model)):
            if resting_motion(canonical, pose) is not None:
                pool = self.get(model, index, canonical, truth)
                motion = resting_motion(pool.canonical, pose)
                assert motion is not None  # the pool's placement is this resting pose turned about z
                return PlacedPool(pool, motion)
        return None

    def get(self, model: ObjectModel, index: int, canonical: NDArray, truth: MeshGroundTruth) -> TruePool:
        """The pool of stable pose ``index`` (``canonical``: its placement at yaw 0), from
        memory, disk, or built now.

        It is built at a yaw drawn from the key: at yaw 0 a box's faces lie along the voxel
        grid, and the hand search's local frames on a flat face (where the curvature axis is
        any direction in the face) would all line up with the box's edges, which a placed
        object, at a random yaw, never does.
        """
        key = self._key(model, index, truth)
        pool = self._memory.get(key)
        if pool is None:
            seed = int(key[:15], 16)
            canonical = numerics.batched_matmul(
                _turn(float(np.random.default_rng([seed, 1]).uniform(0.0, 2.0 * np.pi))), canonical
            )
            pool = self._read(key, canonical) if self.disk else None
            if pool is None:
                pool = self._build(canonical, truth, seed=seed)
                self.built += 1
                if self.disk:
                    self._write(key, pool)
            self._memory[key] = pool
            while len(self._memory) > self.size:
                self._memory.popitem(last=False)
        else:
            self._memory.move_to_end(key)
        return pool

    def prepare(self, model: ObjectModel, truth: MeshGroundTruth) -> None:
        """Get (build or read) the pool of every resting pose of ``model`` now."""
        for index, canonical in enumerate(self._placements(model)):
            self.get(model, index, canonical, truth)

    def clear(self) -> None:
        self._memory.clear()
        self._models.clear()

    # ------------------------------------------------------------------ internals
    def _entry(self, model: ObjectModel) -> tuple[ObjectModel, NDArray, dict[int, str]]:
        """``model``'s :func:`canonical_placements` and memoised pool keys, made once per model
        object (another object under the same name starts afresh)."""
        cached = self._models.get(model.name)
        if cached is None or cached[0] is not model:
            cached = (model, canonical_placements(model), {})
            self._models[model.name] = cached
        return cached

    def _placements(self, model: ObjectModel) -> NDArray:
        return self._entry(model)[1]

    def _key(self, model: ObjectModel, index: int, truth: MeshGroundTruth) -> str:
        """The pool's cache key (memoised per model object; the truth's settings are the env's,
        fixed for the life of this object)."""
        keys = self._entry(model)[2]
        if index not in keys:
            keys[index] = self._compute_key(model, index, truth)
        return keys[index]

    def _compute_key(self, model: ObjectModel, index: int, truth: MeshGroundTruth) -> str:
        settings = {
            "format": POOL_FORMAT,
            "stable_pose": int(index),
            "sampler": dataclasses.asdict(self.sampler.params),
            "hand": dataclasses.asdict(self.sampler.hand),
            "ground_truth": dataclasses.asdict(truth.params),
            "ground_truth_hand": dataclasses.asdict(truth.hand),
        }
        return mesh_digest(model.mesh, json.dumps(settings, sort_keys=True))

    def _build(self, canonical: NDArray, truth: MeshGroundTruth, seed: int) -> TruePool:
        before = truth.pose
        truth.set_pose(canonical)
        try:
            points, normals = self.sampler.preprocess(truth.surface_cloud())
            samples = self.sampler.draw_samples(points, np.random.default_rng(seed))
            found = self.sampler.search(points, normals, samples)
            labels = np.asarray(truth.label(found.grasps), dtype=bool)
        finally:
            truth.set_pose(before)
        return TruePool(
            canonical=np.array(canonical, dtype=np.float64),
            samples=np.asarray(samples, dtype=np.float64),
            candidate_sample=np.asarray(found.sample_index, dtype=np.int64),
            candidate_true=labels,
            poses=found.grasps.poses[labels],
        )

    def _path(self, key: str) -> Path:
        return cache_dir("target_pool") / f"{key}.npz"

    def _read(self, key: str, canonical: NDArray) -> TruePool | None:
        try:
            path = self._path(key)
        except OSError as exc:  # no cache folder can be made: memory only from now on
            self._disk_failed(exc)
            return None
        if not path.is_file():
            return None
        try:
            arrays, _ = load_tagged_npz(path, POOL_FORMAT, "true-grasp pool", required=_FIELDS)
            version = arrays.get("stream_version")
            if version is None or int(version) != numerics.STREAM_VERSION:
                return None  # built by code of another episode stream (other last bits): built again, quietly
            pool = TruePool(**{name: arrays[name] for name in _FIELDS})
            if not np.allclose(pool.canonical, canonical, atol=1e-9):
                raise ValueError(f"{path} holds a pool of another placement")
        except (ValueError, TypeError) as exc:
            warnings.warn(f"rebuilding a damaged target pool: {exc}", UserWarning, stacklevel=3)
            return None
        return pool

    def _write(self, key: str, pool: TruePool) -> None:
        try:
            arrays = {name: getattr(pool, name) for name in _FIELDS}
            arrays["stream_version"] = np.array(numerics.STREAM_VERSION, dtype=np.int64)
            save_tagged_npz(self._path(key), POOL_FORMAT, arrays)
        except OSError as exc:  # a read-only or full disk: the pools stay in memory
            self._disk_failed(exc)

    def _disk_failed(self, exc: OSError) -> None:
        warnings.warn(
            f"target pools are kept in memory only: the cache folder is not writable ({exc}); "
            "set VPENV_CACHE_DIR to a writable folder",
            UserWarning,
            stacklevel=4,
        )
        self.disk = False


def sample_pooled_target(
    placed: PlacedPool,
    truth: MeshGroundTruth,
    rng: np.random.Generator,
    roi_radius: float,
    min_height: float,
    num_samples: int,
    tries: int = 3,
    chunk: int = 32,
    max_labelled: int = 128,
) -> NDArray[np.float64] | None:
    """Pose ``(4, 4)`` of a random true grasp near a random surface point, from a pool.

    The protocol of :func:`vpenv.grasp.targets.sample_true_target`, played on the pool's labelled
    candidates instead of a new search: a random surface point higher than ``min_height``;
    ``num_samples`` of the pool's samples within ``roi_radius`` of it; their candidates in random
    order, at most ``max_labelled``, looked at ``chunk`` at a time; the target is a random true
    candidate of the first chunk that holds one. ``None`` when ``tries`` points give none.
    """
    pool = placed.pool
    surface = truth.surface_points()
    above = np.flatnonzero(surface[:, 2] > min_height)
    if above.size == 0:
        return None
    samples = placed.samples()
    for _ in range(tries):
        centre = surface[int(above[int(rng.integers(above.size))])]
        offset = samples - centre
        inside = np.flatnonzero(np.einsum("ij,ij->i", offset, offset) <= roi_radius * roi_radius)
        if inside.size == 0:
            continue
        drawn = rng.choice(inside, size=min(int(num_samples), inside.size), replace=False)
        candidates = np.flatnonzero(np.isin(pool.candidate_sample, drawn))
        order = candidates[rng.permutation(candidates.size)[:max_labelled]]
        for start in range(0, order.size, chunk):
            index = order[start : start + chunk]
            hits = index[pool.candidate_true[index]]
            if hits.size:
                return placed.pose(int(rng.choice(hits)))
    return None
