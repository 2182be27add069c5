"""Classifier training data in clutter: grasp candidates in poured piles, labelled with the pile.

``vpenv detector generate --scenes piles`` (``GenerationConfig(scenes="piles")``). Each work item
is one pile of one split (training piles hold training-split objects only, test piles test-split
objects only):

1. **the pool**: the split's objects of ``config.objects`` (at most ``max_per_set`` per set, as
   for isolated data) whose :func:`~vpenv.sim.pile.middle_extent` is at most ``fit_width`` (the
   clutter experiment's fitting rule), drawn as the experiment's pool is mixed
   (:data:`POOL_MIX`: up to 10 boxes, 10 cylinders and 5 other objects, at random, all of a
   category that has fewer); ``pile_objects`` of them are poured with the clutter experiment's
   :class:`~vpenv.sim.pile.PileParams` (:class:`~vpenv.sim.pile.Pile`);
2. **the views** (``views_per_kind`` of each of ``view_kinds``), placed as the clutter
   strategy's views are (:mod:`vpenv.clutter.steps`, the numbers from its parameter dataclasses):

   * **1**: the camera ``FirstParams.distance`` (0.5 m) from the pour centre at an elevation
     drawn uniformly in sine between ``FirstParams.min_elevation_deg`` (45) and 90 deg, looking at
     the pour centre; the target object is a random object with at least :data:`MIN_POINTS`
     visible points, the region of interest a random visible point of it;
   * **2**: a target grasp, a true grasp of a random object (:func:`~vpenv.grasp.targets.sample_true_target`
     on the object alone, preferring one that is also true in the pile); the camera
     ``SmartParams.standoff`` (0.3 m) from its grasp centre along a random one of the smart
     view's ``SmartParams.views`` hemisphere directions, looking at the centre;
   * **3**: the same kind of target; the camera on its approach axis behind the hand at a
     random one of ``AlignParams.distances`` (0.25-0.40 m);

   a camera below ``min_camera_height`` or a view with fewer than :data:`MIN_POINTS` points of
   the target object is drawn again (at most :data:`VIEW_TRIES` times);
3. **the candidates**: the detector of the isolated data (the hand search with the table
   filter, no classifier) on the view's cloud of the ``context_radius`` (0.2 m) ball around the
   region of interest, keeping the candidates whose grasp centre lies within ``roi_radius`` of
   it, as the clutter steps detect near a target;
4. **the labels**: :class:`~vpenv.grasp.clutter_truth.ClutterGroundTruth` of the whole pile
   with the chosen hand (a hand touching a neighbour, or closing on two objects, is false);
5. at most ``max_per_class`` positives and as many negatives per view, imaged in 15 channels
   with the hand's image volume (:func:`~vpenv.grasp.images.hand_image_params`).

The arrays are those of isolated data (:data:`vpenv.training.dataset.ARRAY_KEYS`; the example's
object is the view's target object) plus :data:`~vpenv.training.dataset.PILE_KEYS`: the view kind and the
pile's number (training piles first, then test piles), so held-out piles can be split by pile.
Pile ``p`` of a split draws from ``default_rng([view_seed, split_code, PILE_STREAM, p])``; results
come back in pile order, so the data do not depend on the engine or the number of workers.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vpenv.execution import Engine, as_engine
from vpenv.training.dataset import (
    SPLIT_CODES,
    GenerationConfig,
    _cached_objects,
    finish_dataset,
)

#: The clutter experiment's pool mix (10 boxes, 10 cylinders, 5 meshes): at most this many of
#: each category in a pile's pool.
POOL_MIX = (("box", 10), ("cylinder", 10), ("other", 5))
#: Visible points of the target object a view needs.
MIN_POINTS = 30
#: Draws of a view's camera (and target) before the view is given up.
VIEW_TRIES = 5
#: Tag of the piles' random streams (isolated data use ``[view_seed, split_code, object]``).
PILE_STREAM = 7


def _fits(model, width: float) -> bool:
    """The model's middle extent is at most ``width`` (a mesh that cannot be loaded does not fit)."""
    from vpenv.sim.pile import middle_extent

    try:
        return middle_extent(model) <= width
    except ValueError:
        return False


@lru_cache(maxsize=4)
def fitting_objects(config: GenerationConfig, split: str) -> tuple:
    """The objects of ``split`` piles are made of (module docstring, step 1), memoised per process."""
    return tuple(m for m in _cached_objects(config, split) if _fits(m, config.fit_width))


def draw_pool(models: tuple, rng: np.random.Generator) -> list[int]:
    """Indices into ``models`` of one pile's pool (:data:`POOL_MIX`), in ``models`` order."""
    chosen: list[int] = []
    for category, count in POOL_MIX:
        members = [i for i, m in enumerate(models) if m.category == category]
        if members:
            take = rng.choice(len(members), size=min(count, len(members)), replace=False)
            chosen += [members[int(i)] for i in take]
    return sorted(chosen)


def pile_truth(objects, hand):
    """:class:`~vpenv.grasp.clutter_truth.ClutterGroundTruth` of a pile's placed objects with ``hand``."""
    from vpenv.grasp.clutter_truth import ClutterGroundTruth

    return ClutterGroundTruth.from_meshes([o.model.mesh for o in objects], [o.pose for o in objects], hand)


@dataclass
class PileView:
    """One rendered view of a pile and its candidates.

    Attributes:
        kind: 1, 2 or 3 (module docstring).
        target: index of the target object in the pile.
        camera: the camera position.
        roi_centre: the centre of the region of interest.
        candidates: the candidates found near it, labelled (``candidates.labels``).
        details: the clutter ground truth's reasons for every candidate.
        cloud: the cloud the hand search saw (the grasp images' input).
    """

    kind: int
    target: int
    camera: NDArray[np.float64]
    roi_centre: NDArray[np.float64]
    candidates: Any
    details: Any
    cloud: Any


def _view_settings():
    """The clutter steps' view parameters (their defaults, from the strategy's)."""
    from vpenv.clutter.steps import AlignParams, FirstParams, SmartParams
    from vpenv.clutter.strategy import StrategyParams

    p = StrategyParams()
    return FirstParams.from_strategy(p), SmartParams.from_strategy(p), AlignParams.from_strategy(p)


def _ball(centre: NDArray[np.float64], hand_depth: float, radius: float):
    """A :class:`~vpenv.grasp.sampler.TargetNeighbourhood` of every orientation: grasp centres
    within ``radius`` of ``centre``."""
    from vpenv.grasp.sampler import TargetNeighbourhood

    pose = np.eye(4)
    pose[:3, 3] = np.asarray(centre, dtype=np.float64) - pose[:3, 0] * (hand_depth / 2.0)
    return TargetNeighbourhood(pose, hand_depth, radius, math.pi)


class PileViews:
    """The views of one pile (module docstring, steps 2-4), for :func:`generate_pile` and tests.

    Args:
        scene: the scene holding the poured pile (and a table).
        objects: the pile's placed objects.
        centre: the pour centre (world, on the table).
        config: the generation settings.
        rng: the pile's random stream.
    """

    def __init__(self, scene, objects, centre: NDArray[np.float64], config: GenerationConfig, rng) -> None:
        from vpenv.grasp.detector import GraspDetector
        from vpenv.grasp.sampler import CandidateSampler, SamplerParams
        from vpenv.perception import PerceptionConfig

        self.scene, self.objects, self.config, self.rng = scene, list(objects), config, rng
        self.centre = np.asarray(centre, dtype=np.float64)
        self.hand = config.hand_geometry()
        self.truth = pile_truth(self.objects, self.hand)
        sampler = CandidateSampler(self.hand, SamplerParams(num_samples=config.num_samples))
        self.detector = GraspDetector(sampler, None, table_height=0.0 if config.table_filter else None)
        self.target_sampler = CandidateSampler(self.hand, SamplerParams(num_samples=config.target_samples))
        self.camera = PerceptionConfig((config.width, config.height), config.noise, config.roi_radius).camera()
        self.first, self.smart, self.align = _view_settings()
        from vpenv.geometry import fibonacci_hemisphere

        self.directions = fibonacci_hemisphere(self.smart.views, math.radians(self.smart.min_elevation_deg))

    # -- where the camera goes ------------------------------------------------------------------
    def _first_camera(self) -> NDArray[np.float64]:
        p, rng = self.first, self.rng
        z = rng.uniform(math.sin(math.radians(p.min_elevation_deg)), 1.0)
        azimuth = rng.uniform(0.0, 2.0 * math.pi)
        r = math.sqrt(max(0.0, 1.0 - z * z))
        return self.centre + p.distance * np.array([r * math.cos(azimuth), r * math.sin(azimuth), z])

    def _target_grasp(self, index: int) -> NDArray[np.float64] | None:
        """A true grasp of object ``index`` on its own, preferably also true in the pile."""
        from vpenv.grasp.grasps import GraspSet
        from vpenv.grasp.targets import sample_true_target

        pose = None
        for _ in range(3):
            drawn = sample_true_target(
                self.truth.truths[index],
                self.target_sampler,
                self.rng,
                self.config.roi_radius,
                self.hand.hand_height / 2.0,
            )
            if drawn is None:
                continue
            pose = drawn
            if self.truth.label(GraspSet(pose[None], np.zeros(1)))[0]:
                break
        return pose

    # -- one view --------------------------------------------------------------------------------
    def view(self, kind: int) -> PileView | None:
        """One view of ``kind`` with its labelled candidates, or ``None`` when no draw gave one."""
        from vpenv.geometry import grasp_centre
        from vpenv.perception.cloud import object_cloud, scene_cloud

        rng, config = self.rng, self.config
        for _ in range(VIEW_TRIES):
            if kind == 1:
                camera, look = self._first_camera(), self.centre
                image = self.camera.render(self.scene, camera, look, rng=rng)
                counts = [len(object_cloud(image, [o.body_id], self.centre, self.first.radius)) for o in self.objects]
                visible = [i for i, n in enumerate(counts) if n >= MIN_POINTS]
                if not visible:
                    continue
                target = visible[int(rng.integers(len(visible)))]
                points = object_cloud(image, [self.objects[target].body_id], self.centre, self.first.radius).points
                roi = points[int(rng.integers(len(points)))]
            else:
                target = int(rng.integers(len(self.objects)))
                grasp = self._target_grasp(target)
                if grasp is None:
                    continue
                roi = grasp_centre(grasp, self.hand.hand_depth)
                if kind == 2:
                    camera = roi + self.smart.standoff * self.directions[int(rng.integers(len(self.directions)))]
                else:
                    distance = self.align.distances[int(rng.integers(len(self.align.distances)))]
                    camera = roi - distance * grasp[:3, 0]
                if camera[2] < self.first.min_camera_height:
                    continue
                image = self.camera.render(self.scene, camera, roi, rng=rng)
                if len(object_cloud(image, [self.objects[target].body_id], roi, config.context_radius)) < MIN_POINTS:
                    continue
            cloud = scene_cloud(image, self.scene, roi, config.context_radius)
            ball = _ball(roi, self.hand.hand_depth, config.roi_radius)
            detection = self.detector.detect(cloud, rng, roi, config.context_radius, neighbourhood=ball)
            candidates = detection.candidates
            if len(candidates) == 0:  # nothing to label (the view is still one of the pile's)
                candidates.labels = np.zeros(0, bool)
                return PileView(
                    kind, target, np.asarray(camera, dtype=np.float64), roi, candidates, None, detection.view
                )
            details = self.truth.label_details(candidates)
            candidates.labels = details.label.copy()
            return PileView(
                kind, target, np.asarray(camera, dtype=np.float64), roi, candidates, details, detection.view
            )
        return None


def _pour(config: GenerationConfig, split: str, pile: int):
    """``(scene, placed objects, pour centre, rng, pile record)`` of pile ``pile`` of ``split``
    (the caller closes the scene)."""
    from vpenv.sim import Scene
    from vpenv.sim.pile import Pile, PileParams

    view_seed = config.seed if config.view_seed is None else config.view_seed
    rng = np.random.default_rng([view_seed, SPLIT_CODES[split], PILE_STREAM, pile])
    models = fitting_objects(config, split)
    pool = [models[i] for i in draw_pool(models, rng)]
    params = PileParams(num_objects=min(config.pile_objects, len(pool)))
    scene = Scene(table=True)
    try:
        with Pile(scene, pool, params) as poured:
            record = poured.pour(int(rng.integers(2**31)))
    except BaseException:
        scene.close()
        raise
    return scene, list(record.objects), np.array([*params.centre, 0.0]), rng, record


def generate_pile(task: tuple[int, int, str, GenerationConfig]) -> dict[str, Any]:
    """Pour, render, label and image one pile (runs in a worker process).

    ``task`` is ``(pile number within its split, global pile number, split, config)``; the
    example's object is its target object's index in the split's :func:`fitting_objects`
    (made global by :func:`generate_pile_dataset`).
    """
    from vpenv.grasp.images import grasp_images, hand_image_params

    position, scene_index, split, config = task
    size = config.image_size
    params = hand_image_params(config.hand_geometry(), channels=15, size=size)
    names = {m.name: i for i, m in enumerate(fitting_objects(config, split))}
    out: dict[str, list] = {k: [] for k in ("images", "labels", "view_index", "widths", "view_kind", "object_local")}
    scene, objects, centre, rng, record = _pour(config, split, position)
    try:
        views = PileViews(scene, objects, centre, config, rng)
        view_index = 0
        for kind in config.view_kinds:
            for _ in range(config.views_per_kind):
                view = views.view(kind)
                view_index += 1
                if view is None or len(view.candidates) == 0:
                    continue
                labels = view.candidates.labels
                pos, neg = np.flatnonzero(labels), np.flatnonzero(~labels)
                take = np.sort(
                    np.concatenate(
                        [
                            rng.choice(pos, size=min(len(pos), config.max_per_class), replace=False),
                            rng.choice(neg, size=min(len(neg), config.max_per_class), replace=False),
                        ]
                    ).astype(np.int64)
                )
                chosen = view.candidates.subset(take)
                out["images"].append(grasp_images(view.cloud, chosen, params))
                out["labels"].append(labels[take])
                out["view_index"].append(np.full(len(take), view_index - 1, np.int32))
                out["widths"].append(chosen.widths.astype(np.float32))
                out["view_kind"].append(np.full(len(take), kind, np.int8))
                out["object_local"].append(np.full(len(take), names[objects[view.target].model.name], np.int32))
    finally:
        scene.close()
    pile = {"pile_seed": int(record.seed), "objects": [o.model.name for o in objects], "left_out": list(record.removed)}
    if not out["images"]:
        empty = {
            "images": np.zeros((0, 15, size, size), np.uint8),
            "labels": np.zeros(0, bool),
            "view_index": np.zeros(0, np.int32),
            "widths": np.zeros(0, np.float32),
            "view_kind": np.zeros(0, np.int8),
            "object_local": np.zeros(0, np.int32),
        }
        return {**empty, "scene_index": np.int32(scene_index), "split": np.int8(SPLIT_CODES[split]), "pile": pile}
    return {
        **{key: np.concatenate(values) for key, values in out.items()},
        "scene_index": np.int32(scene_index),
        "split": np.int8(SPLIT_CODES[split]),
        "pile": pile,
    }


def check_piles(config: GenerationConfig, splits: tuple[str, ...] = ("train", "test")) -> None:
    """Raise a one-line ``ValueError`` when a split with piles to pour has fewer than two objects
    that fit (before any pile is poured)."""
    for split in splits:
        models = fitting_objects(config, split)
        if config.piles_for(split) and len(models) < 2:
            raise ValueError(
                f"the {split} split of {config.objects!r} has {len(models)} object(s) at most {config.fit_width} m "
                "across; a pile needs at least 2"
            )


def generate_pile_dataset(
    config: GenerationConfig,
    workers: int = 1,
    progress: bool = True,
    splits: tuple[str, ...] = ("train", "test"),
    engine: Engine | None = None,
) -> dict[str, NDArray]:
    """Every pile of ``splits`` (``config.piles_for(split)`` each); the arrays of
    :data:`~vpenv.training.dataset.ARRAY_KEYS` and :data:`~vpenv.training.dataset.PILE_KEYS`,
    balanced per split as isolated data are.

    Raises:
        ValueError: a split with piles to pour has fewer fitting objects than a pile needs.
    """
    from tqdm.auto import tqdm

    check_piles(config, splits)
    names: list[str] = []
    categories: list[str] = []
    object_splits: list[str] = []
    offsets: dict[str, int] = {}
    tasks: list[tuple[int, int, str, Any]] = []
    for split in splits:
        models = fitting_objects(config, split)
        offsets[split] = len(names)
        names += [m.name for m in models]
        categories += [m.category for m in models]
        object_splits += [split] * len(models)
        first = len(tasks)  # piles are numbered across the splits: training piles, then test piles
        tasks += [(p, first + p, split, config) for p in range(config.piles_for(split))]
    engine = as_engine(engine, max(int(workers), 1))
    bar = tqdm(total=len(tasks), desc="piles", unit="pile", disable=not progress)
    results: list[dict] = engine.map(generate_pile, tasks, progress=bar.update)
    bar.close()
    results.sort(key=lambda r: int(r["scene_index"]))
    size = config.image_size
    split_names = {code: name for name, code in SPLIT_CODES.items()}

    def joined(key: str, dtype, per_result=None) -> NDArray:
        values = [per_result(r) if per_result else r[key] for r in results]
        return np.concatenate(values).astype(dtype) if values else np.zeros(0, dtype)

    data: dict[str, NDArray[Any]] = {
        "images": np.concatenate([r["images"] for r in results])
        if results
        else np.zeros((0, 15, size, size), np.uint8),
        "labels": joined("labels", bool),
        "view_index": joined("view_index", np.int32),
        "widths": joined("widths", np.float32),
        "view_kind": joined("view_kind", np.int8),
        "object_index": joined(
            "object_index", np.int32, lambda r: r["object_local"] + offsets[split_names[int(r["split"])]]
        ),
        "split": joined("split", np.int8, lambda r: np.full(len(r["labels"]), r["split"], np.int8)),
        "scene_index": joined("scene_index", np.int32, lambda r: np.full(len(r["labels"]), r["scene_index"], np.int32)),
    }
    # views are numbered within their pile: make (object, view) pairs unique across piles
    per_pile = max(1, len(config.view_kinds) * config.views_per_kind)
    data["view_index"] = (data["scene_index"] * per_pile + data["view_index"]).astype(np.int32)
    view_seed = config.seed if config.view_seed is None else config.view_seed
    rng = np.random.default_rng([view_seed, 99, PILE_STREAM])
    empty = [int(r["scene_index"]) for r in results if len(r["labels"]) == 0]
    if empty:
        warnings.warn(f"{len(empty)} pile(s) gave no examples: {empty}", stacklevel=2)
    piles = [{"scene_index": int(r["scene_index"]), **r["pile"]} for r in results]
    return finish_dataset(data, rng, (names, categories, object_splits), config, {"piles": piles})
