"""Collect viewpoint-map data (paper Sec. IV-B): many views of each training object.

For every object of the set: place it on the table (:class:`vpenv.sim.Scene`), pick ``views``
of the BigBIRD-like grid of hemisphere viewpoints (5 elevations x 120 azimuths) with the
seeded generator, render each (camera looking at the object's centre from 0.30-0.45 m), detect
grasps on the object and label them against its mesh, and record per detection the viewpoint's
``(theta, phi)`` in that grasp's frame, its score and its label. For exposure normalisation,
a fixed set of ground-truth grasps of the object (sampled once on its mesh surface) gives, for
each view, the relative directions that view exposed.

Objects are independent: each gets its own generator ``default_rng([seed, object_index])``,
so the result does not depend on the engine (:mod:`vpenv.execution`: local processes or Ray),
the number of workers or on resuming. Each finished object comes back to this process and is
written to ``<out>.parts/NNN.npz``; a restarted build skips those and merges all at the end.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vpenv import numerics
from vpenv.execution import Engine, as_engine
from vpenv.geometry import NEIGHBOURHOOD_ANGLE_DEG, NEIGHBOURHOOD_DISTANCE, neighbourhood_mask, viewpoint_angles
from vpenv.maps.data import MapRecords
from vpenv.maps.defaults import classifier_sha256

#: BigBIRD-like view grid: elevations (deg) and number of turntable azimuths.
DEFAULT_ELEVATIONS_DEG: tuple[float, ...] = (10.0, 27.5, 45.0, 62.5, 80.0)
DEFAULT_AZIMUTHS = 120


@dataclass(frozen=True)
class BuildConfig:
    """What to collect (saved with the data; a resumed build must use the same).

    Attributes:
        object_set: object-set spec.
        split: which of its objects: ``"train"`` (default), ``"test"`` or ``"all"``.
        sampler: hand axis of the candidate sampler, ``curvature`` or ``normal``.
        views: views per object, drawn without replacement from the view grid.
        seed: base seed.
        max_objects: use at most this many objects of the split (a seeded subset); 0 = all.
        width, height: image size.
        distance: (min, max) camera distance from the object's centre (m).
        elevations_deg, azimuths: the view grid.
        num_samples: candidate-sampler samples per view.
        noise: depth-camera noise model name.
        exposure_grasps: ground-truth grasps per object used for exposure.
        exposure_samples: sampler samples per round when drawing those on the mesh surface.
        object_margin: candidates whose grasp centre lies farther than this (m) outside the
            object's bounding box are dropped (grasps on the table are not the object's).
        channels: classifier channel variant (``None`` = the shipped default).
        classifier: a classifier weights file instead of the shipped one (``None``).
        set_seed: seed of the object set.
        neighbourhood_only: score (image, classify, label) only the candidates in the
            neighbourhood of one of the ground-truth grasps: enough for the neighbourhood maps
            and several times faster, but the detection records then cover only those.
        neighbourhood_distance, neighbourhood_angle_deg: the neighbourhood (as the env's).
        detector: ``"gpd"`` (the CNN, default), ``"antipodal"`` or ``"module:factory"``
            (:mod:`vpenv.grasp.resolve`): the map is the map of this detector.
        hand: the hand of the candidates, the images and the labels, ``"gpd"`` (default, what the
            shipped classifier was trained for) or ``"panda"`` (:data:`vpenv.grasp.hand.HANDS`; weights
            trained for the Panda hand need it).
    """

    object_set: str = "boxes"
    sampler: str = "curvature"
    views: int = 80
    seed: int = 0
    max_objects: int = 0
    width: int = 320
    height: int = 240
    distance: tuple[float, float] = (0.30, 0.45)
    elevations_deg: tuple[float, ...] = DEFAULT_ELEVATIONS_DEG
    azimuths: int = DEFAULT_AZIMUTHS
    num_samples: int = 200
    noise: str = "none"
    exposure_grasps: int = 64
    exposure_samples: int = 100
    object_margin: float = 0.01
    channels: int | None = None
    classifier: str | None = None
    set_seed: int = 0
    neighbourhood_only: bool = False
    neighbourhood_distance: float = NEIGHBOURHOOD_DISTANCE
    neighbourhood_angle_deg: float = NEIGHBOURHOOD_ANGLE_DEG
    split: str = "train"
    detector: str = "gpd"
    hand: str = "gpd"

    def __post_init__(self) -> None:
        if self.sampler not in ("curvature", "normal"):
            raise ValueError(f"sampler must be 'curvature' or 'normal', got {self.sampler!r}")
        if self.split not in ("train", "test", "all"):
            raise ValueError(f"split must be 'train', 'test' or 'all', got {self.split!r}")
        if not isinstance(self.detector, str):
            raise TypeError(
                f"detector must be a spec string ('gpd', 'antipodal', 'module:factory'), got {self.detector!r}"
            )
        self.detector_settings()  # an unknown detector name is a ValueError here
        grid = len(self.elevations_deg) * self.azimuths
        if not 1 <= self.views <= grid:
            raise ValueError(f"views must be in [1, {grid}] (the view grid), got {self.views}")
        if self.max_objects < 0:
            raise ValueError(f"max_objects must be >= 0, got {self.max_objects}")
        lo, hi = self.distance
        if not 0 < lo <= hi:
            raise ValueError(f"distance must be (min, max) with 0 < min <= max, got {self.distance}")
        if min(self.exposure_grasps, self.exposure_samples, self.num_samples) < 1:
            raise ValueError("exposure_grasps, exposure_samples and num_samples must be positive")
        object.__setattr__(self, "distance", (float(lo), float(hi)))
        object.__setattr__(self, "elevations_deg", tuple(float(e) for e in self.elevations_deg))

    def detector_settings(self):
        """What the detector is built from (:class:`vpenv.grasp.resolve.DetectorSettings`).

        As the env's detector: the table (top at z = 0) is known, hands reaching below it are dropped.
        """
        from vpenv.grasp.hand import hand_geometry
        from vpenv.grasp.resolve import DetectorSettings

        return DetectorSettings(
            name=self.detector,
            num_samples=self.num_samples,
            hand_axis=self.sampler,
            table_height=0.0,
            classifier=self.classifier,
            channels=self.channels,
            hand=hand_geometry(self.hand),
        )

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["distance"] = list(self.distance)
        d["elevations_deg"] = list(self.elevations_deg)
        return d

    def digest(self) -> str:
        """Hash of the configuration (parts of a different configuration are not mixed in).

        The defaults ``split="train"``, ``detector="gpd"`` and ``hand="gpd"`` are left out, so a
        default build keeps the digest it had before those fields existed and resumes its existing
        parts folder.
        """
        d = self.to_dict()
        for name, default in (("split", "train"), ("detector", "gpd"), ("hand", "gpd")):
            if d[name] == default:
                del d[name]
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def view_grid(elevations_deg: Sequence[float], azimuths: int) -> np.ndarray:
    """``(E * A, 3)`` unit directions (world, z up) of the hemisphere view grid."""
    elev = np.deg2rad(np.asarray(elevations_deg, dtype=np.float64))
    azim = np.arange(azimuths) * (2 * np.pi / azimuths)
    e, a = np.meshgrid(elev, azim, indexing="ij")
    return np.stack(
        [numerics.cos(e) * numerics.cos(a), numerics.cos(e) * numerics.sin(a), numerics.sin(e)], axis=-1
    ).reshape(-1, 3)


def select_objects(config: BuildConfig) -> list:
    """The objects of ``config.split`` this configuration uses (a seeded subset when ``max_objects``).

    A chosen object whose mesh cannot be read (``pybullet_data``'s ``random_urdfs/168`` holds no
    triangles) is left out with a warning, so the build has one object fewer.
    """
    import warnings

    from vpenv.objects import require_object_set
    from vpenv.objects.model import MeshError

    models = require_object_set(config.object_set, split=config.split, seed=config.set_seed)
    if config.max_objects and config.max_objects < len(models):
        rng = np.random.default_rng([config.seed, 7919])
        keep = np.sort(rng.choice(len(models), size=config.max_objects, replace=False))
        models = [models[i] for i in keep]
    readable = []
    for model in models:
        try:
            model.mesh  # noqa: B018 - reads (and caches) the mesh
        except MeshError as exc:
            warnings.warn(f"maps build: skipping object {model.name}: {exc}", UserWarning, stacklevel=2)
            continue
        readable.append(model)
    return readable


class ObjectCollector:
    """Renders and detects on one object at a time (one per worker process)."""

    def __init__(self, config: BuildConfig) -> None:
        from vpenv.grasp.sampler import CandidateSampler, SamplerParams
        from vpenv.perception import PerceptionConfig, ViewEvaluator

        self.config = config
        settings = config.detector_settings()
        perception = PerceptionConfig(image_size=(config.width, config.height), noise=config.noise, detector=settings)
        self.evaluator = ViewEvaluator(perception)
        self.hand = self.evaluator.hand
        self.exposure_sampler = CandidateSampler(
            self.hand, SamplerParams(num_samples=config.exposure_samples, hand_axis=config.sampler)
        )
        self.grid = view_grid(config.elevations_deg, config.azimuths)

    def exposure_grasps(self, ground_truth, rng: np.random.Generator):
        """Up to ``exposure_grasps`` true grasps sampled on the object's mesh surface."""
        from vpenv.grasp.grasps import GraspSet

        surface = ground_truth.surface_cloud()
        found: list = []
        for _ in range(4):  # a few rounds in case one draw yields too few true grasps
            candidates = self.exposure_sampler.sample(surface, rng)
            if len(candidates):
                labels = np.asarray(ground_truth.label(candidates), dtype=bool)
                found.append(candidates.subset(labels))
            if sum(len(g) for g in found) >= self.config.exposure_grasps:
                break
        grasps = GraspSet.concatenate(found)
        if len(grasps) > self.config.exposure_grasps:
            grasps = grasps.subset(np.sort(rng.choice(len(grasps), self.config.exposure_grasps, replace=False)))
        return grasps

    def collect(self, model, object_index: int, progress: Callable[[], None] | None = None) -> MapRecords:
        """All records of one object (``object_index`` seeds its generator)."""
        from vpenv.grasp.ground_truth import MeshGroundTruth
        from vpenv.sim import Scene

        cfg = self.config
        rng = np.random.default_rng([cfg.seed, int(object_index)])
        start = time.perf_counter()
        det: dict[str, list] = {k: [] for k in ("theta", "phi", "score", "label", "view")}
        exp: dict[str, list] = {"theta": [], "phi": [], "pos": [], "tp": []}
        with Scene() as scene:
            placed = scene.add_object(model, rng)
            mesh = placed.mesh_world
            lo, hi = mesh.bounds
            centre = 0.5 * (lo + hi)
            radius = 0.5 * float(np.linalg.norm(hi - lo)) + cfg.object_margin
            ground_truth = MeshGroundTruth(mesh, self.hand)
            gt_grasps = self.exposure_grasps(ground_truth, rng)
            view_index = np.sort(rng.choice(len(self.grid), size=cfg.views, replace=False))
            distances = rng.uniform(cfg.distance[0], cfg.distance[1], size=cfg.views)
            margin = cfg.object_margin
            hand_depth = self.hand.hand_depth

            max_angle = float(np.deg2rad(cfg.neighbourhood_angle_deg))

            def near(target, grasps):
                return neighbourhood_mask(target, grasps.poses, hand_depth, cfg.neighbourhood_distance, max_angle)

            def on_object(grasps):
                c = grasps.positions + grasps.approaches * (hand_depth / 2.0)
                keep = np.all((c >= lo - margin) & (c <= hi + margin), axis=1)
                if cfg.neighbourhood_only:
                    close = np.zeros(len(grasps), bool)
                    for target in gt_grasps.poses:
                        close |= near(target, grasps)
                    keep &= close
                return keep

            for v, (gi, dist) in enumerate(zip(view_index, distances)):
                position = centre + dist * self.grid[gi]
                view = self.evaluator.evaluate_region(
                    scene, position, centre, centre, radius, rng, ground_truth=ground_truth, keep=on_object
                )
                detection = view.detection
                grasps = detection.candidates
                if len(grasps):
                    theta, phi = viewpoint_angles(grasps.poses, position, hand_depth)
                    det["theta"].append(theta)
                    det["phi"].append(phi)
                    det["score"].append(grasps.scores)
                    det["label"].append(grasps.labels)
                    det["view"].append(np.full(len(grasps), v))
                if len(gt_grasps):
                    theta, phi = viewpoint_angles(gt_grasps.poses, position, hand_depth)
                    exp["theta"].append(theta)
                    exp["phi"].append(phi)
                    positive = detection.positives
                    true_pos = positive & (grasps.labels if grasps.labels is not None else False)
                    counts = np.zeros((2, len(gt_grasps)), np.int32)
                    if positive.any():
                        for j, target in enumerate(gt_grasps.poses):
                            close = near(target, grasps)
                            counts[:, j] = (close & positive).sum(), (close & true_pos).sum()
                    exp["pos"].append(counts[0])
                    exp["tp"].append(counts[1])
                if progress is not None:
                    progress()

        def cat(xs: list[NDArray], dtype: Any = np.float64) -> NDArray[Any]:
            return np.concatenate(xs).astype(dtype) if xs else np.zeros(0, dtype)

        n_det = sum(len(x) for x in det["theta"])
        return MapRecords(
            det_theta=cat(det["theta"]),
            det_phi=cat(det["phi"]),
            det_score=cat(det["score"]),
            det_label=cat(det["label"], bool),
            det_object=np.zeros(n_det, np.int32),
            det_view=cat(det["view"], np.int32),
            exp_theta=cat(exp["theta"]),
            exp_phi=cat(exp["phi"]),
            exp_object=np.zeros(sum(len(x) for x in exp["theta"]), np.int32),
            object_names=np.asarray([model.name]),
            object_views=np.asarray([cfg.views], np.int32),
            object_gt_grasps=np.asarray([len(gt_grasps)], np.int32),
            meta={
                "category": model.category,
                "seconds": time.perf_counter() - start,
                "threshold": self.evaluator.threshold,
            },
            exp_positives=cat(exp["pos"], np.int32),
            exp_true_positives=cat(exp["tp"], np.int32),
        )


# -- worker processes ------------------------------------------------------------------------
# A worker (a pool process, a Ray worker, or this process with one local worker) builds its
# collector and the object list once per build (:func:`_init_worker`) and keeps them here.
_WORKER: dict[str, Any] = {}

#: Objects per Ray task (an object is ``views`` renders and detections: seconds).
OBJECTS_PER_TASK = 1


def _init_worker(config_dict: dict[str, Any]) -> None:
    config = _config_from_dict(config_dict)
    _WORKER["collector"] = ObjectCollector(config)
    _WORKER["objects"] = select_objects(config)


def _collect_in_worker(index: int) -> MapRecords:
    """The records of object ``index`` (saved by the caller: a worker may be on another node)."""
    return _WORKER["collector"].collect(_WORKER["objects"][index], index)


def _config_from_dict(d: dict[str, Any]) -> BuildConfig:
    d = dict(d)
    d["distance"] = tuple(d["distance"])
    d["elevations_deg"] = tuple(d["elevations_deg"])
    return BuildConfig(**d)


def parts_dir(out: str | os.PathLike) -> Path:
    """Folder of the per-object partial results of a build writing ``out``."""
    out = Path(out)
    return out.with_name(out.name + ".parts")


def build_records(
    config: BuildConfig,
    parts: str | os.PathLike,
    workers: int = 1,
    progress: bool = True,
    engine: Engine | None = None,
) -> tuple[MapRecords, dict[str, Any]]:
    """Collect (or resume collecting) the records of ``config`` in the folder ``parts``.

    Finished objects (``parts/NNN.npz``) are skipped. The folder's ``config.json`` must match
    ``config``; a different configuration raises instead of mixing data.

    The objects run on ``engine`` (:mod:`vpenv.execution`; default: local, ``workers``
    processes); each comes back here and is saved as it finishes, in object order, so a killed
    build resumes under either engine.

    Workers rebuild the detector from ``config.detector``; it is checked here first (an unknown
    name: ``ValueError``; a ``module:factory`` that does not import: ``ImportError``; when the
    objects run in workers, one that fails to build raises its error here), so the error is
    one clear message instead of every worker failing.

    Returns:
        The merged records and build statistics (objects, skipped, seconds, worker count).
    """
    from vpenv.grasp.resolve import check_detector_spec

    if int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers}")
    engine = as_engine(engine, workers)
    check_detector_spec(config.detector_settings(), build=not engine.in_process)
    models = select_objects(config)  # an empty split fails before any folder is made
    parts = Path(parts)
    parts.mkdir(parents=True, exist_ok=True)
    config_path = parts / "config.json"
    if config_path.is_file():
        previous = json.loads(config_path.read_text())
        if previous.get("digest") != config.digest():
            raise ValueError(
                f"{parts} holds partial results of a different configuration ({previous.get('config')}); "
                "remove the folder or choose another --out"
            )
    else:
        config_path.write_text(json.dumps({"digest": config.digest(), "config": config.to_dict()}, indent=1))
    paths = [parts / f"{i:03d}.npz" for i in range(len(models))]
    todo = [i for i, p in enumerate(paths) if not p.is_file()]
    start = time.perf_counter()
    if todo:
        from tqdm import tqdm

        bar = tqdm(
            total=len(todo) * config.views,
            desc=f"{config.object_set}/{config.sampler} views",
            unit="view",
            disable=not progress,
        )
        try:
            results = engine.imap(
                _collect_in_worker,
                todo,
                init=_init_worker,
                initargs=(config.to_dict(),),
                chunk=OBJECTS_PER_TASK,
                progress=lambda n: bar.update(n * config.views),
            )
            for i, records in zip(todo, results):
                records.save(paths[i])
        finally:
            _WORKER.clear()  # what this process built when it ran the objects itself
        bar.close()
    seconds = time.perf_counter() - start
    loaded = [MapRecords.load(p) for p in paths]
    categories = sorted({r.meta.get("category", "?") for r in loaded})
    thresholds = sorted({float(r.meta.get("threshold", 0.0)) for r in loaded})
    if len(thresholds) > 1:
        raise ValueError(f"{parts} holds parts scored with different detector thresholds {thresholds}")
    weights = classifier_sha256(config.classifier, config.channels) if config.detector == "gpd" else None
    meta = {
        "category": categories[0] if len(categories) == 1 else ",".join(categories),
        "sampler": config.sampler,
        "config": config.to_dict(),
        "threshold": thresholds[0] if thresholds else 0.0,
        # the weights that scored the detections: what pairs the map with them (vpenv.maps.defaults)
        "classifier_sha256": weights,
    }
    records = MapRecords.concatenate(loaded, meta=meta)
    worker_seconds = float(sum(r.meta.get("seconds", 0.0) for r in loaded))
    stats = {
        "objects": len(models),
        "skipped": len(models) - len(todo),
        "collected": len(todo),
        "seconds": seconds,
        "worker_seconds": worker_seconds,
        "workers": int(engine.workers),
        "engine": engine.name,
    }
    return records, stats
