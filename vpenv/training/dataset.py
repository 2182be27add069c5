"""Training data for the grasp classifier: simulated views of objects, labelled by the mesh.

For each object (one PyBullet scene per object) and each of its views:

1. place the object on the table in a seeded stable pose;
2. put the camera on a random point of the hemisphere around the object (elevation
   ``[min_elevation, max_elevation]``, distance ``[min_distance, max_distance]``), looking at
   the object's centre, and render a depth image (``width x height``, optional noise);
3. ``candidates="roi"`` (default): pick a random observed object point as the region of
   interest and sample candidates in the ``roi_radius`` ball around it;
   ``candidates="target"``: draw a true target grasp as the env does
   (:func:`~vpenv.grasp.targets.sample_true_target`), aim the camera at its centre and keep
   only the candidates in its neighbourhood (``neighbourhood_distance``, ``neighbourhood_angle_deg``)
   -- the near misses among them are the hard negatives that the env's reward counts;
4. label every candidate with :class:`~vpenv.grasp.ground_truth.MeshGroundTruth`;
5. keep at most ``max_per_class`` positives and as many negatives per view (random), and
   compute their 15-channel grasp images (the 12 and 3 channel variants are slices).

``hand="gpd"`` (default) searches, images and labels candidates of the GPD hand
(:class:`~vpenv.grasp.hand.HandGeometry` defaults); ``hand="panda"`` those of the Panda gripper
(:data:`~vpenv.robot.PANDA_HAND`), imaged with the volume sized to it
(:func:`~vpenv.grasp.images.hand_image_params`). The hand is recorded in the dataset's info;
datasets of different hands are never merged. ``scenes="piles"`` renders poured piles instead
of isolated objects (:mod:`vpenv.training.pile_dataset`), in the same format plus the per-example
``view_kind`` and ``scene_index`` (:data:`PILE_KEYS`).

Objects are processed in parallel on an engine (:mod:`vpenv.execution`: local processes or
Ray); each object's random stream is ``default_rng([seed, split_code, object_index])`` and the
results come back in object order, so the data do not depend on the engine or the number of
workers. After generation each split is balanced by subsampling the larger class.
The result is one ``.npz`` (``allow_pickle=False``) with :data:`ARRAY_KEYS`.
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vpenv.execution import Engine, as_engine
from vpenv.geometry import NEIGHBOURHOOD_ANGLE_DEG, NEIGHBOURHOOD_DISTANCE
from vpenv.grasp.hand import HANDS, hand_geometry
from vpenv.npzio import save_npz

SPLIT_CODES = {"train": 0, "test": 1}
ARRAY_KEYS = (
    "images",  # (N, 15, S, S) uint8
    "labels",  # (N,) bool: mesh ground truth
    "object_index",  # (N,) int32 into object_names
    "view_index",  # (N,) int32 view number within its object
    "split",  # (N,) int8: 0 train objects, 1 test objects
    "widths",  # (N,) float32
    "object_names",  # (M,) str
    "object_categories",  # (M,) str
    "object_splits",  # (M,) str
    "config",  # () str: JSON of the GenerationConfig and the summary
)
#: Per-example arrays of pile data (``scenes="piles"``), optional in a dataset file: the view kind
#: (1, 2, 3: the clutter strategy's views; 0 for an isolated object's view) and the pile's number
#: (-1 for an isolated object's view; unique within a dataset, also after merging).
PILE_KEYS = ("view_kind", "scene_index")
#: Scene kinds (``GenerationConfig.scenes``).
SCENES = ("isolated", "piles")
#: What a dataset without a recorded hand was made with (data from before ``hand`` existed).
LEGACY_HAND = "gpd"


def clutter_pool_meshes() -> tuple[str, ...]:
    """The names of the clutter experiment's pybullet meshes (:data:`vpenv.sim.pile.FITTING_POOL_MESHES`):
    what ``exclude_objects`` leaves out to keep the experiment's objects unseen in training (its
    procedural boxes and cylinders come from another generator seed, so they are never in data
    made with seed 0)."""
    from vpenv.sim.pile import FITTING_POOL_MESHES

    return tuple(FITTING_POOL_MESHES)


@dataclass(frozen=True)
class GenerationConfig:
    """What ``vpenv detector generate`` renders (defaults: docs/DESIGN.md sections 5, 6)."""

    objects: str = "boxes,cylinders,pybullet"
    max_per_set: int | None = None
    views_per_object: int = 8
    test_views_per_object: int | None = None
    width: int = 320
    height: int = 240
    noise: str = "none"
    min_distance: float = 0.25
    max_distance: float = 0.5
    min_elevation_deg: float = 15.0
    max_elevation_deg: float = 80.0
    roi_radius: float = 0.08
    num_samples: int = 100
    max_per_class: int = 16
    image_size: int = 60
    seed: int = 0
    view_seed: int | None = None  # seeds the views only (objects from ``seed``); None = seed
    candidates: str = "roi"  # "roi": all candidates in the ROI ball; "target": a true target's neighbourhood
    neighbourhood_distance: float = NEIGHBOURHOOD_DISTANCE
    neighbourhood_angle_deg: float = NEIGHBOURHOOD_ANGLE_DEG
    target_samples: int = 60
    table_filter: bool = True  # drop hands reaching below the table top, as the env's detector does
    hand: str = "gpd"  # "gpd": HandGeometry() defaults; "panda": PANDA_HAND (search, images, labels)
    scenes: str = "isolated"  # "isolated": one object per scene; "piles": poured piles (pile_dataset)
    piles: int = 20  # piles of training objects (scenes="piles")
    test_piles: int | None = None  # piles of test objects (None: as many as piles)
    pile_objects: int = 10  # objects poured per pile
    fit_width: float = 0.07  # a pile's objects have a middle extent at most this (the clutter pool's rule)
    view_kinds: tuple[int, ...] = (1, 2, 3)  # the clutter strategy's views rendered per pile
    views_per_kind: int = 2  # views of each kind per pile
    context_radius: float = 0.20  # the cloud the hand search sees around the ROI (the clutter steps')
    exclude_objects: tuple[str, ...] = ()  # object names left out of every set (e.g. the clutter pool's meshes)

    def __post_init__(self) -> None:
        object.__setattr__(self, "view_kinds", tuple(int(k) for k in self.view_kinds))
        object.__setattr__(self, "exclude_objects", tuple(str(n) for n in self.exclude_objects))
        if self.hand not in HANDS:
            raise ValueError(f"hand must be one of {', '.join(HANDS)}, got {self.hand!r}")
        if self.scenes not in SCENES:
            raise ValueError(f"scenes must be one of {', '.join(SCENES)}, got {self.scenes!r}")
        self._check_pile_counts()
        if not (0 < self.fit_width <= 1.0):
            raise ValueError(f"fit_width must be in (0, 1] m, got {self.fit_width!r}")
        if not self.context_radius >= self.roi_radius:
            raise ValueError("context_radius must be at least roi_radius")
        if self.views_per_object < 1:
            raise ValueError(f"views_per_object must be >= 1, got {self.views_per_object}")
        if self.test_views_per_object is not None and self.test_views_per_object < 0:
            raise ValueError("test_views_per_object must be >= 0")
        if not 0.2 <= self.min_distance <= self.max_distance:
            raise ValueError("need 0.2 <= min_distance <= max_distance (camera minimum range is 0.2 m)")
        if not 0 <= self.min_elevation_deg <= self.max_elevation_deg < 90:
            raise ValueError("need 0 <= min_elevation_deg <= max_elevation_deg < 90")
        if self.candidates not in ("roi", "target"):
            raise ValueError(f"candidates must be 'roi' or 'target', got {self.candidates!r}")
        if self.max_per_class < 1 or self.num_samples < 1:
            raise ValueError("max_per_class and num_samples must be >= 1")
        if self.max_per_set is not None and self.max_per_set < 1:
            raise ValueError("max_per_set must be >= 1 or None")

    def _check_pile_counts(self) -> None:
        """The pile scenes' view kinds and counts (a one-line ValueError for the first bad one)."""
        if not self.view_kinds or any(k not in (1, 2, 3) for k in self.view_kinds):
            raise ValueError(f"view_kinds must be a non-empty list of 1, 2, 3, got {list(self.view_kinds)}")
        for name in ("piles", "pile_objects", "views_per_kind"):
            least = 0 if name == "piles" else 1
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < least:
                raise ValueError(f"{name} must be an integer >= {least}, got {value!r}")
        if self.test_piles is not None and (int(self.test_piles) != self.test_piles or self.test_piles < 0):
            raise ValueError(f"test_piles must be an integer >= 0 or None, got {self.test_piles!r}")

    def views_for(self, split: str) -> int:
        if split == "test" and self.test_views_per_object is not None:
            return self.test_views_per_object
        return self.views_per_object

    def piles_for(self, split: str) -> int:
        """Piles of ``split``'s objects (``scenes="piles"``)."""
        if split == "test" and self.test_piles is not None:
            return int(self.test_piles)
        return int(self.piles)

    def hand_geometry(self):
        """The :class:`~vpenv.grasp.hand.HandGeometry` of :attr:`hand`."""
        return hand_geometry(self.hand)


def select_objects(config: GenerationConfig, split: str) -> list:
    """The objects of ``split`` for ``config.objects``; at most ``max_per_set`` of each set."""
    from vpenv.objects import load_object_set

    chosen = []
    excluded = set(config.exclude_objects)
    for part_index, part in enumerate(p.strip() for p in config.objects.split(",") if p.strip()):
        models = [m for m in load_object_set(part, split=split, seed=config.seed) if m.name not in excluded]
        if config.max_per_set is not None and len(models) > config.max_per_set:
            rng = np.random.default_rng([config.seed, SPLIT_CODES[split], 1000 + part_index])
            keep = np.sort(rng.choice(len(models), size=config.max_per_set, replace=False))
            models = [models[i] for i in keep]
        chosen.extend(models)
    return chosen


@lru_cache(maxsize=4)
def _cached_objects(config: GenerationConfig, split: str) -> tuple:
    """``select_objects`` memoised per process (workers receive indices, not models)."""
    return tuple(select_objects(config, split))


def random_view(rng: np.random.Generator, target: NDArray, config: GenerationConfig) -> NDArray:
    """A camera position on the hemisphere around ``target`` (uniform in azimuth and sin(elev))."""
    azimuth = rng.uniform(0.0, 2.0 * np.pi)
    lo, hi = np.sin(np.deg2rad([config.min_elevation_deg, config.max_elevation_deg]))
    elevation = np.arcsin(rng.uniform(lo, hi))
    distance = rng.uniform(config.min_distance, config.max_distance)
    direction = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
    return np.asarray(target, dtype=np.float64) + distance * direction


def generate_object(task: tuple[int, int, str, GenerationConfig]) -> dict[str, Any]:
    """Render and label all views of one object (runs in a worker process).

    ``task`` is ``(position in the split's object list, global object index, split, config)``;
    the worker rebuilds the (deterministic) object list itself, since lazily loaded meshes
    cannot be sent between processes. An object whose mesh cannot be loaded (pybullet_data
    ships a few, e.g. ``random_urdfs/168`` with NaN vertices) gives no examples and a
    ``"skipped"`` reason, which :func:`generate_dataset` warns about and lists in its summary.
    """
    from vpenv.geometry import grasp_centre
    from vpenv.grasp.detector import GraspDetector
    from vpenv.grasp.ground_truth import MeshGroundTruth
    from vpenv.grasp.images import grasp_images, hand_image_params
    from vpenv.grasp.sampler import CandidateSampler, SamplerParams
    from vpenv.grasp.targets import sample_true_target
    from vpenv.perception import Neighbourhood, PerceptionConfig, ViewEvaluator
    from vpenv.sim import Scene

    in_split, object_index, split, config = task
    model = _cached_objects(config, split)[in_split]
    view_seed = config.seed if config.view_seed is None else config.view_seed
    rng = np.random.default_rng([view_seed, SPLIT_CODES[split], object_index])
    hand = config.hand_geometry()
    sampler = CandidateSampler(hand, SamplerParams(num_samples=config.num_samples))
    # The env's detector without a classifier: the same crop, sample draw, hand search and
    # table filter; images are computed below for the balanced subset only.
    detector = GraspDetector(sampler, None, table_height=0.0 if config.table_filter else None)
    target_sampler = CandidateSampler(hand, SamplerParams(num_samples=config.target_samples))
    params = hand_image_params(hand, channels=15, size=config.image_size)
    near = Neighbourhood(config.neighbourhood_distance, config.neighbourhood_angle_deg)
    perception = PerceptionConfig((config.width, config.height), config.noise, config.roi_radius, near)
    evaluator = ViewEvaluator(perception, detector=detector)
    out: dict[str, list] = {"images": [], "labels": [], "view_index": [], "widths": []}
    size = config.image_size
    try:
        model.mesh  # noqa: B018 - loads the (lazy) mesh: a broken file is skipped, not fatal
    except ValueError as exc:
        return {**_empty_result(object_index, split, size), "skipped": f"{model.name}: {exc}"}
    with Scene(table=True) as scene:
        placed = scene.add_object(model, rng, collision="none")
        truth = MeshGroundTruth(placed.mesh_world, hand)
        bounds = placed.mesh_world.bounds
        target: NDArray[np.float64] = bounds.mean(axis=0)
        for view in range(config.views_for(split)):
            neighbourhood, aim = None, target
            if config.candidates == "target":
                target_pose = sample_true_target(truth, target_sampler, rng, config.roi_radius, hand.hand_height / 2.0)
                if target_pose is None:
                    continue
                neighbourhood = near.around(target_pose, hand.hand_depth)
                aim = grasp_centre(target_pose, hand.hand_depth)
            position = random_view(rng, aim, config)
            _, cloud, _ = evaluator.observe(scene, position, aim, rng)  # the object's points (table dropped)
            if len(cloud) < 10:
                continue
            centre = aim if neighbourhood is not None else cloud.points[rng.integers(len(cloud))]
            detection, _ = evaluator.detect(cloud, rng, centre, config.roi_radius, neighbourhood, ground_truth=truth)
            grasps = detection.candidates
            if len(grasps) == 0:
                continue
            labels = grasps.labels
            assert labels is not None and detection.view is not None  # labelled against the mesh
            pos, neg = np.nonzero(labels)[0], np.nonzero(~labels)[0]
            take = np.concatenate(
                [
                    rng.choice(pos, size=min(len(pos), config.max_per_class), replace=False),
                    rng.choice(neg, size=min(len(neg), config.max_per_class), replace=False),
                ]
            ).astype(np.int64)
            if len(take) == 0:
                continue
            chosen = grasps.subset(np.sort(take))
            out["images"].append(grasp_images(detection.view, chosen, params))
            out["labels"].append(labels[np.sort(take)])
            out["view_index"].append(np.full(len(chosen), view, dtype=np.int32))
            out["widths"].append(chosen.widths.astype(np.float32))
    if not out["images"]:
        return _empty_result(object_index, split, size)
    return {
        **{key: np.concatenate(values) for key, values in out.items()},
        "object_index": np.int32(object_index),
        "split": np.int8(SPLIT_CODES[split]),
    }


def _empty_result(object_index: int, split: str, size: int) -> dict[str, Any]:
    """What :func:`generate_object` returns for an object that gave no examples."""
    return {
        "images": np.zeros((0, 15, size, size), np.uint8),
        "labels": np.zeros(0, bool),
        "view_index": np.zeros(0, np.int32),
        "widths": np.zeros(0, np.float32),
        "object_index": np.int32(object_index),
        "split": np.int8(SPLIT_CODES[split]),
    }


def balance(labels: NDArray[np.bool_], groups: NDArray, rng: np.random.Generator) -> NDArray[np.int64]:
    """Indices that balance positives and negatives within each group value (subsampling)."""
    keep = []
    for group in np.unique(groups):
        members = np.nonzero(groups == group)[0]
        pos, neg = members[labels[members]], members[~labels[members]]
        n = min(len(pos), len(neg))
        keep.append(rng.choice(pos, size=n, replace=False))
        keep.append(rng.choice(neg, size=n, replace=False))
    return np.sort(np.concatenate(keep)) if keep else np.zeros(0, np.int64)


def generate_dataset(
    config: GenerationConfig,
    workers: int = 1,
    progress: bool = True,
    splits: tuple[str, ...] = ("train", "test"),
    engine: Engine | None = None,
) -> dict[str, NDArray]:
    """Generate all views of all objects of ``splits``; returns the arrays of :data:`ARRAY_KEYS`.

    The objects run on ``engine`` (:mod:`vpenv.execution`; default: local, ``workers``
    processes), one object per task (its views take seconds). With ``config.scenes == "piles"``
    the work items are piles (:func:`vpenv.training.pile_dataset.generate_pile_dataset`).
    """
    if config.scenes == "piles":
        from vpenv.training.pile_dataset import generate_pile_dataset

        return generate_pile_dataset(config, workers=workers, progress=progress, splits=splits, engine=engine)
    from tqdm.auto import tqdm

    tasks: list[tuple[int, int, str, GenerationConfig]] = []
    names: list[str] = []
    categories: list[str] = []
    object_splits: list[str] = []
    for split in splits:
        for position, model in enumerate(_cached_objects(config, split)):
            if config.views_for(split) == 0:
                continue
            tasks.append((position, len(names), split, config))
            names.append(model.name)
            categories.append(model.category)
            object_splits.append(split)
    engine = as_engine(engine, max(int(workers), 1))
    bar = tqdm(total=len(tasks), desc="views of objects", unit="obj", disable=not progress)
    results: list[dict] = engine.map(generate_object, tasks, progress=bar.update)
    bar.close()
    results.sort(key=lambda r: int(r["object_index"]))
    skipped = [r["skipped"] for r in results if "skipped" in r]
    for reason in skipped:
        warnings.warn(f"skipped an object whose mesh cannot be used: {reason}", stacklevel=2)
    size = config.image_size
    images = [r["images"] for r in results]
    data: dict[str, NDArray[Any]] = {
        "images": np.concatenate(images) if images else np.zeros((0, 15, size, size), np.uint8),
        "labels": np.concatenate([r["labels"] for r in results]) if results else np.zeros(0, bool),
        "view_index": np.concatenate([r["view_index"] for r in results]) if results else np.zeros(0, np.int32),
        "widths": np.concatenate([r["widths"] for r in results]) if results else np.zeros(0, np.float32),
        "object_index": np.concatenate([np.full(len(r["labels"]), r["object_index"], np.int32) for r in results])
        if results
        else np.zeros(0, np.int32),
        "split": np.concatenate([np.full(len(r["labels"]), r["split"], np.int8) for r in results])
        if results
        else np.zeros(0, np.int8),
    }
    rng = np.random.default_rng([config.seed if config.view_seed is None else config.view_seed, 99])
    return finish_dataset(data, rng, (names, categories, object_splits), config, {"skipped_objects": skipped})


def finish_dataset(
    data: dict[str, NDArray],
    rng: np.random.Generator,
    objects: tuple[list, list, list],
    config: GenerationConfig,
    extra_summary: dict[str, Any],
) -> dict[str, NDArray]:
    """The last steps of a generation, shared by isolated and pile data: balance the classes
    per split with ``rng``, add the objects' names, categories and splits, and store the config
    with the summary (before-balancing counts, then ``extra_summary``)."""
    names, categories, object_splits = objects
    raw = {s: _counts(data["labels"][data["split"] == c]) for s, c in SPLIT_CODES.items()}
    keep = balance(data["labels"], data["split"], rng)
    data = {k: v[keep] for k, v in data.items()}
    data["object_names"] = np.asarray(names, dtype=str)
    data["object_categories"] = np.asarray(categories, dtype=str)
    data["object_splits"] = np.asarray(object_splits, dtype=str)
    summary = summarise(data)
    summary["before_balancing"] = raw
    summary.update(extra_summary)
    data["config"] = np.asarray(json.dumps({"generation": asdict(config), "summary": summary}))
    return data


def _counts(labels: NDArray[np.bool_]) -> dict[str, int]:
    return {"positives": int(labels.sum()), "negatives": int((~labels).sum())}


def summarise(data: dict[str, NDArray]) -> dict[str, Any]:
    """Sizes per split: objects, objects with examples, views, examples per class."""
    out: dict[str, Any] = {}
    for split, code in SPLIT_CODES.items():
        mask = data["split"] == code
        objects = np.unique(data["object_index"][mask])
        views = (
            np.unique(np.stack([data["object_index"][mask], data["view_index"][mask]]), axis=1).shape[1]
            if mask.any()
            else 0
        )
        out[split] = {
            "objects_requested": int(np.sum(np.asarray(data["object_splits"]) == split)),
            "objects_with_examples": int(len(objects)),
            "views_with_examples": int(views),
            **_counts(data["labels"][mask]),
        }
        if "view_kind" in data:
            kinds = np.asarray(data["view_kind"])[mask]
            scenes = np.asarray(data["scene_index"])[mask]
            out[split]["piles_with_examples"] = int(len(np.unique(scenes[scenes >= 0])))
            out[split]["examples_by_view_kind"] = {str(int(k)): int(np.sum(kinds == k)) for k in np.unique(kinds)}
    return out


def save_dataset(path: str | os.PathLike, data: dict[str, NDArray]) -> Path:
    """Write the arrays to a compressed ``.npz``, atomically (:func:`~vpenv.npzio.save_npz`)."""
    missing = [k for k in ARRAY_KEYS if k not in data]
    if missing:
        raise ValueError(f"dataset is missing arrays {missing}")
    return save_npz(path, {k: data[k] for k in (*ARRAY_KEYS, *PILE_KEYS) if k in data})


def load_dataset(path: str | os.PathLike, images: bool = True) -> dict[str, NDArray]:
    """Read a dataset written by :func:`save_dataset` (``allow_pickle=False``).

    With ``images=False`` the images are not read: ``data["images"]`` is a zero-argument
    callable that reads them and ``data["image_shape"]`` their shape (for
    :func:`load_datasets`, which streams several files into one array).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: dataset file not found")
    try:
        with np.load(path, allow_pickle=False) as npz:
            data = {k: npz[k] for k in npz.files if k != "images" or images}
            files = npz.files
            shape, dtype = _npz_array_header(path, "images") if not images and "images" in files else (None, None)
    except Exception as exc:  # truncated, corrupt, pickled, not an .npz: one error naming the file
        raise ValueError(f"{path}: cannot read dataset ({exc})") from exc
    missing = [k for k in ARRAY_KEYS if k not in files]
    if missing:
        raise ValueError(f"{path}: not a vpenv detector dataset (missing {missing})")
    if images:
        shape, dtype = data["images"].shape, data["images"].dtype
    assert shape is not None  # "images" is among the keys checked above
    if len(shape) != 4 or shape[1] != 15 or dtype != np.uint8:
        raise ValueError(f"{path}: images must be (N, 15, S, S) uint8, got {shape} {dtype}")
    n = shape[0]
    for key in ("labels", "object_index", "view_index", "split", "widths", *(k for k in PILE_KEYS if k in data)):
        if len(data[key]) != n:
            raise ValueError(f"{path}: {key} has {len(data[key])} entries for {n} images")
    data["labels"] = data["labels"].astype(bool)
    if not images:
        data["image_shape"] = tuple(shape)
        data["images"] = lambda: _read_images(path, n)
    return data


def _npz_array_header(path: Path, key: str) -> tuple[tuple[int, ...], np.dtype]:
    """Shape and dtype of one array of an ``.npz`` without reading its data."""
    import zipfile

    with zipfile.ZipFile(path) as archive, archive.open(f"{key}.npy") as member:
        version = np.lib.format.read_magic(member)
        read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, _, dtype = read_header(member)
    return tuple(shape), np.dtype(dtype)


def _read_images(path: Path, n: int) -> NDArray[np.uint8]:
    with np.load(path, allow_pickle=False) as npz:
        images = npz["images"]
    if len(images) != n:
        raise ValueError(f"{path}: changed while being read ({len(images)} images, expected {n})")
    return images


def split_indices(data: dict[str, NDArray], split: str) -> NDArray[np.int64]:
    """Indices of the examples of one split (``"train"`` or ``"test"``)."""
    return np.nonzero(np.asarray(data["split"]) == SPLIT_CODES[split])[0]


def dataset_info(data: dict[str, NDArray]) -> dict[str, Any]:
    """The JSON stored in ``config`` (generation settings and summary)."""
    return json.loads(str(data["config"]))


def dataset_hand(data: dict[str, Any]) -> str:
    """The hand a dataset was generated for (:data:`HANDS`; :data:`LEGACY_HAND` when its info
    records none, as data made before the option).

    Raises:
        ValueError: a merged dataset whose parts record different hands.
    """
    hands = {_info_hand(info) for info in _leaf_infos(dataset_info(data))}
    if len(hands) > 1:
        raise ValueError(f"the dataset mixes hands ({', '.join(sorted(hands))})")
    return hands.pop() if hands else LEGACY_HAND


def _info_hand(info: dict[str, Any]) -> str:
    return str((info.get("generation") or {}).get("hand") or LEGACY_HAND)


def _leaf_infos(info: dict[str, Any]) -> list[dict[str, Any]]:
    """The generation runs behind an info (merges of merges flattened)."""
    parts = info.get("parts")
    return [leaf for part in parts for leaf in _leaf_infos(part)] if parts else [info]


def set_dataset_info(data: dict[str, Any], info: dict[str, Any]) -> None:
    """Store ``info`` as the dataset's ``config`` JSON (what :func:`dataset_info` reads)."""
    data["config"] = np.asarray(json.dumps(info))


def _image_shape(part: dict[str, Any]) -> tuple[int, ...]:
    return tuple(part["images"].shape) if hasattr(part["images"], "shape") else tuple(part["image_shape"])


def _concatenate_images(parts: list[dict[str, Any]]) -> NDArray[np.uint8]:
    """The parts' images in one array; a part's ``images`` may be a zero-argument callable
    that loads them (see :func:`load_datasets`), so only one part's images are held twice."""
    shapes = [_image_shape(p) for p in parts]
    out = np.empty((sum(s[0] for s in shapes), *shapes[0][1:]), dtype=np.uint8)
    start = 0
    for part, shape in zip(parts, shapes):
        images = part["images"]() if callable(part["images"]) else part["images"]
        out[start : start + shape[0]] = images
        start += shape[0]
        del images
    return out


def load_datasets(paths: Sequence[str | os.PathLike]) -> dict[str, NDArray]:
    """Several dataset files merged (:func:`merge_datasets`), reading one file's images at a
    time into the merged array: the peak memory is the merged images plus one file's."""
    if len(paths) == 1:
        return load_dataset(paths[0])
    return merge_datasets([load_dataset(path, images=False) for path in paths])


def load_dataset_files(paths: Sequence[str | os.PathLike]) -> dict[str, NDArray]:
    """One dataset file, or several merged in memory (:func:`load_datasets`) with each part of
    the merged ``config`` naming the file it came from."""
    if len(paths) == 1:
        return load_dataset(paths[0])
    merged = load_datasets(paths)
    info = dataset_info(merged)
    for part, name in zip(info["parts"], paths):
        part.setdefault("file", name)
    set_dataset_info(merged, info)
    return merged


def merge_datasets(parts: list[dict[str, NDArray]]) -> dict[str, NDArray]:
    """Concatenate datasets: more views of the same objects (another ``view_seed``) or other
    objects (another ``max_per_set`` or object list).

    Objects are matched by name and split; the merged object list is the union, in order of
    first appearance, and every ``object_index`` is remapped to it. All parts must come from
    the same object-set seed (``seed``), since the procedural sets reuse names across seeds.

    Raises:
        ValueError: on no parts, different image shapes or object-set seeds, or one object
            name with two splits or categories.
    """
    if not parts:
        raise ValueError("nothing to merge")
    first = parts[0]
    seeds = {(dataset_info(p).get("generation") or {}).get("seed") for p in parts}
    if len(seeds) > 1:
        raise ValueError(f"datasets to merge must share the object-set seed (got seeds {sorted(map(str, seeds))})")
    hands = [dataset_hand(p) for p in parts]
    if len(set(hands)) > 1:
        raise ValueError(
            f"datasets to merge must be of one hand (got {', '.join(sorted(set(hands)))}): "
            "a classifier scores the candidates of the hand it was trained on"
        )
    names: list[str] = []
    categories: list[str] = []
    splits: list[str] = []
    position: dict[str, int] = {}
    remaps = []
    for part in parts:
        if _image_shape(part)[1:] != _image_shape(first)[1:]:
            raise ValueError("datasets to merge must have the same image shape")
        remap = np.empty(len(part["object_names"]), dtype=np.int32)
        for i, (name, category, split) in enumerate(
            zip(part["object_names"].tolist(), part["object_categories"].tolist(), part["object_splits"].tolist())
        ):
            if name not in position:
                position[name] = len(names)
                names.append(name)
                categories.append(category)
                splits.append(split)
            j = position[name]
            if (categories[j], splits[j]) != (category, split):
                raise ValueError(
                    f"object {name!r} is {categories[j]}/{splits[j]} in one dataset and {category}/{split} in another"
                )
            remap[i] = j
        remaps.append(remap)
    merged = {k: np.concatenate([p[k] for p in parts]) for k in ("labels", "split", "widths")}
    merged["images"] = _concatenate_images(parts)
    merged["object_index"] = np.concatenate([r[p["object_index"]] for p, r in zip(parts, remaps)]).astype(np.int32)
    # View numbers are per part; offset them so (object, view) stays unique after merging.
    offsets = np.cumsum([0] + [int(p["view_index"].max()) + 1 if len(p["view_index"]) else 0 for p in parts[:-1]])
    merged["view_index"] = np.concatenate([p["view_index"] + off for p, off in zip(parts, offsets)]).astype(np.int32)
    if any(k in p for p in parts for k in PILE_KEYS):
        merged.update(_merged_pile_keys(parts))
    merged["object_names"] = np.asarray(names)
    merged["object_categories"] = np.asarray(categories)
    merged["object_splits"] = np.asarray(splits)
    infos = [dataset_info(p) for p in parts]
    summary = summarise(merged)
    set_dataset_info(merged, {"parts": infos, "summary": summary, "generation": infos[0].get("generation")})
    return merged


def _merged_pile_keys(parts: list[dict[str, Any]]) -> dict[str, NDArray]:
    """:data:`PILE_KEYS` of the merged parts: an isolated part's examples get view kind 0 and
    pile -1; pile numbers are offset per part so that they stay unique."""
    kinds, scenes, offset = [], [], 0
    for part in parts:
        n = len(part["labels"])
        kinds.append(np.asarray(part.get("view_kind", np.zeros(n, np.int8)), dtype=np.int8))
        scene = np.asarray(part.get("scene_index", np.full(n, -1, np.int32)), dtype=np.int32)
        scenes.append(np.where(scene >= 0, scene + offset, -1).astype(np.int32))
        offset += int(scene.max()) + 1 if n and scene.max() >= 0 else 0
    return {"view_kind": np.concatenate(kinds), "scene_index": np.concatenate(scenes)}
