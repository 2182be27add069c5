"""Grasp detector = candidate sampler + grasp images + classifier (+ optional mesh labels).

Stages, each timed in milliseconds in :attr:`Detection.timings`:

``preprocess``  crop to the workspace ball, voxelise, normals (:meth:`CandidateSampler.preprocess`)
``sampling``    draw the samples and run the hand search (:meth:`CandidateSampler.search`); with a
                ``table_height``, drop the hands that reach below the table top
``keep``        the caller's filter on the candidates (e.g. the env's target neighbourhood)
``images``      grasp images of the kept candidates
``classification``  classifier scores of the kept candidates
``ground_truth``    mesh labels of the kept candidates (only when ``ground_truth`` is given)
``total``       everything above

Only the kept candidates get images, scores and labels: a ``keep`` filter that rejects a
candidate before it is imaged saves the cost of everything after it, and what it rejects can
never be reported, so the caller's statistics over kept candidates are unchanged.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from vpenv.grasp.classifier import GraspClassifier
from vpenv.grasp.grasps import GraspSet
from vpenv.grasp.hand import HandGeometry, lowest_hand_height
from vpenv.grasp.images import ImageParams, grasp_images
from vpenv.grasp.protocol import KeepFilter
from vpenv.grasp.sampler import CandidateSampler, TargetNeighbourhood
from vpenv.pointcloud import PointCloud
from vpenv.timing import ms_since

STAGES = ("preprocess", "sampling", "keep", "images", "classification", "ground_truth", "total")


@dataclass
class Detection:
    """Result of one :meth:`GraspDetector.detect` call.

    Attributes:
        candidates: the kept candidates, in the sampler's order, with ``scores`` (when a
            classifier is set) and ``labels`` (when ground truth is given).
        num_points: points the hand search saw (after crop and voxelisation).
        num_samples: sample points drawn.
        num_found: candidates the hand search found (before ``keep``, after the table test;
            with ``neighbourhood``, those inside it).
        num_kept: candidates left after ``keep`` (= ``len(candidates)``).
        threshold: score above which a candidate is a positive.
        timings: milliseconds per stage (see module docstring).
        images: the kept candidates' grasp images when ``return_images`` was set.
        view: the cloud the hand search saw (cropped, voxelised, with normals; the cloud grasp
            images of these candidates are computed on), ``None`` for an empty result.
        hints_applied: the detector applied the caller's ``keep`` and ``neighbourhood`` itself
            (every detector built on :func:`search_candidates` does), so the perception
            pipeline need not test them again.
    """

    candidates: GraspSet
    num_points: int = 0
    num_samples: int = 0
    num_found: int = 0
    num_kept: int = 0
    threshold: float = 0.0
    timings: dict[str, float] = field(default_factory=lambda: {s: 0.0 for s in STAGES})
    images: NDArray[np.uint8] | None = None
    view: PointCloud | None = None
    hints_applied: bool = False

    @property
    def positives(self) -> NDArray[np.bool_]:
        """Which kept candidates the classifier accepts (score > threshold)."""
        if self.candidates.scores is None:
            return np.zeros(len(self.candidates), dtype=bool)
        return self.candidates.scores > self.threshold

    @property
    def num_positives(self) -> int:
        return int(self.positives.sum())

    @property
    def num_true_positives(self) -> int:
        """Positives that the ground truth confirms (0 without labels)."""
        if self.candidates.labels is None:
            return 0
        return int((self.positives & self.candidates.labels).sum())

    def ranked(self) -> GraspSet:
        """Positives sorted by score, best first (stable for ties)."""
        pos = np.nonzero(self.positives)[0]
        scores = self.candidates.scores  # None: no positives
        order = pos[np.argsort(-scores[pos], kind="stable")] if len(pos) and scores is not None else pos
        return self.candidates.subset(order)


class GraspDetector:
    """GPD-style detector.

    Args:
        sampler: the candidate sampler (hand geometry, sampling parameters).
        classifier: scores candidates; ``None`` skips images and classification.
        image_params: grasp image geometry; its ``channels`` must match the classifier's.
        threshold: positives are candidates with score > threshold (GPD: 0).
        table_height: height of a known table top (m) or ``None``. The clouds the detector sees
            have the table removed, so the hand search cannot find collisions with it (GPD finds
            them among the table's points); with a height, a candidate whose hand (palm and
            fingers' bounding box) reaches below it is dropped with the other colliding hands.
        palm_thickness: the palm's depth behind the fingers for that test (m).
    """

    def __init__(
        self,
        sampler: CandidateSampler,
        classifier: GraspClassifier | None = None,
        image_params: ImageParams | None = None,
        threshold: float = 0.0,
        table_height: float | None = None,
        palm_thickness: float = 0.01,
    ) -> None:
        if not isinstance(sampler, CandidateSampler):
            raise TypeError(f"sampler must be a CandidateSampler, got {type(sampler).__name__}")
        if classifier is not None and not isinstance(classifier, GraspClassifier):
            raise TypeError(f"classifier must be a GraspClassifier or None, got {type(classifier).__name__}")
        if image_params is None:
            image_params = ImageParams(channels=classifier.channels if classifier is not None else 15)
        if classifier is not None and (
            classifier.channels != image_params.channels or classifier.image_size != image_params.size
        ):
            raise ValueError(
                f"classifier expects {classifier.channels}x{classifier.image_size}x{classifier.image_size} images, "
                f"image_params give {image_params.channels}x{image_params.size}x{image_params.size}"
            )
        self.sampler = sampler
        self.classifier = classifier
        self.image_params = image_params
        self.threshold = float(threshold)
        if table_height is not None and not np.isfinite(table_height):
            raise ValueError(f"table_height must be a finite height or None, got {table_height!r}")
        self.table_height = None if table_height is None else float(table_height)
        self.palm_thickness = float(palm_thickness)

    @property
    def hand(self) -> HandGeometry:
        """The hand geometry the candidates are made for (the sampler's)."""
        return self.sampler.hand

    @classmethod
    def default(
        cls, channels: int | None = None, device: str = "cpu", precision: str = "float32", **sampler_params
    ) -> GraspDetector:
        """Detector with the default hand, sampler settings (overridable) and shipped weights,
        classifying in ``precision`` (float32, bfloat16 or int8; see the classifier card)."""
        from vpenv.grasp.classifier import load_default_classifier
        from vpenv.grasp.sampler import SamplerParams

        classifier = load_default_classifier(channels, device=device, precision=precision)
        return cls(CandidateSampler(params=SamplerParams(**sampler_params)), classifier)

    def detect(
        self,
        cloud: PointCloud,
        rng: np.random.Generator,
        centre: NDArray | None = None,
        radius: float | None = None,
        keep: KeepFilter | None = None,
        ground_truth=None,
        return_images: bool = False,
        neighbourhood: TargetNeighbourhood | None = None,
    ) -> Detection:
        """Sample candidates on ``cloud``, filter, image, score and (optionally) label them.

        Args:
            cloud: the view's point cloud (world frame, camera position set).
            rng: drives the sample draw.
            centre, radius: workspace ball (both or neither).
            keep: optional ``GraspSet -> bool mask`` applied to the candidates before any
                image, score or label is computed.
            ground_truth: optional object with ``label(GraspSet) -> bool array``
                (:class:`vpenv.grasp.ground_truth.MeshGroundTruth`).
            return_images: keep the grasp images in the result.
            neighbourhood: optional target neighbourhood: the hand search skips the hands that
                cannot land in it and returns only candidates inside it (the same candidates
                as searching everything and filtering with ``neighbourhood.mask``).

        Returns an empty :class:`Detection` (never raises from deep inside numpy) for an empty
        cloud, a cloud of NaNs, a single point, or a cloud without normals.
        """
        search = search_candidates(
            self.sampler, cloud, rng, centre, radius, keep, neighbourhood, self.table_height, self.palm_thickness
        )
        images = None
        if self.classifier is not None:
            kept, view = search.kept, search.view
            t0 = time.perf_counter()
            images = grasp_images(view, kept, self.image_params) if view is not None else _no_images(self.image_params)
            search.timings["images"] = ms_since(t0)
            t0 = time.perf_counter()
            kept.scores = self.classifier.scores(images).astype(np.float64)
            search.timings["classification"] = ms_since(t0)
        return finish_detection(search, self.threshold, ground_truth, images if return_images else None)


@dataclass
class CandidateSearch:
    """The ``preprocess``, ``sampling`` and ``keep`` stages of one detection (:func:`search_candidates`).

    Attributes:
        points, normals: the cloud the hand search saw (cropped, voxelised, with normals).
        view: that cloud as a :class:`PointCloud` (``None`` when it has no point).
        num_samples: sample points drawn.
        found: candidates the hand search found (after the table test).
        kept: those the ``keep`` filter left (``found`` itself without a filter).
        timings: milliseconds per stage so far (every stage of :data:`STAGES` present).
        start: :func:`time.perf_counter` reading at the start (for ``total``).
    """

    points: NDArray
    normals: NDArray
    view: PointCloud | None
    num_samples: int
    found: GraspSet
    kept: GraspSet
    timings: dict[str, float]
    start: float


def search_candidates(
    sampler: CandidateSampler,
    cloud: PointCloud,
    rng: np.random.Generator,
    centre: NDArray | None,
    radius: float | None,
    keep: KeepFilter | None,
    neighbourhood: TargetNeighbourhood | None,
    table_height: float | None,
    palm_thickness: float,
) -> CandidateSearch:
    """Preprocess ``cloud``, draw the samples, run the hand search (dropping the hands that reach
    below ``table_height`` when it is not ``None``) and apply ``keep``: the stages every detector
    built on a :class:`CandidateSampler` shares (:meth:`GraspDetector.detect`,
    :meth:`vpenv.grasp.antipodal.AntipodalDetector.detect`)."""
    timings = {s: 0.0 for s in STAGES}
    t_start = time.perf_counter()

    t0 = time.perf_counter()
    points, normals = sampler.preprocess(cloud, centre, radius)
    timings["preprocess"] = ms_since(t0)

    t0 = time.perf_counter()
    samples = sampler.draw_samples(points, rng)
    if len(samples):
        found = sampler.search(points, normals, samples, neighbourhood).grasps
        if table_height is not None and len(found):
            above = lowest_hand_height(found.poses, sampler.hand, palm_thickness) >= table_height
            found = found.subset(above)
    else:
        found = GraspSet.empty()
    timings["sampling"] = ms_since(t0)

    t0 = time.perf_counter()
    kept = found
    if keep is not None and len(found):
        mask = np.asarray(keep(found), dtype=bool).reshape(-1)
        if mask.shape != (len(found),):
            raise ValueError(f"keep returned a mask of shape {mask.shape} for {len(found)} candidates")
        kept = found.subset(mask)
    timings["keep"] = ms_since(t0)

    view = PointCloud(points, normals, cloud.camera_position) if len(points) else None
    return CandidateSearch(points, normals, view, len(samples), found, kept, timings, t_start)


def finish_detection(
    search: CandidateSearch, threshold: float, ground_truth=None, images: NDArray[np.uint8] | None = None
) -> Detection:
    """Label ``search.kept`` with ``ground_truth`` (when given; the ``ground_truth`` stage), stop
    the clock and make the :class:`Detection` (``images``: the grasp images it keeps, if any)."""
    kept, timings = search.kept, search.timings
    if ground_truth is not None:
        t0 = time.perf_counter()
        kept.labels = np.asarray(ground_truth.label(kept), dtype=bool).reshape(-1) if len(kept) else np.zeros(0, bool)
        timings["ground_truth"] = ms_since(t0)

    timings["total"] = ms_since(search.start)
    return Detection(
        candidates=kept,
        num_points=len(search.points),
        num_samples=search.num_samples,
        num_found=len(search.found),
        num_kept=len(kept),
        threshold=threshold,
        timings=timings,
        images=images,
        view=search.view,
        hints_applied=True,
    )


def _no_images(params: ImageParams) -> NDArray[np.uint8]:
    return np.zeros((0, params.channels, params.size, params.size), dtype=np.uint8)
