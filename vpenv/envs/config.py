"""``ViewpointGrasp-v0``'s options: one dataclass that ``gym.make`` keyword arguments map onto."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from vpenv.envs.observation import OBSERVATIONS
from vpenv.geometry import NEIGHBOURHOOD_ANGLE_DEG, NEIGHBOURHOOD_DISTANCE
from vpenv.grasp.precisions import PRECISION_NAMES
from vpenv.grasp.protocol import check_detector
from vpenv.grasp.resolve import DetectorSettings
from vpenv.noise_names import NOISE_MODELS
from vpenv.perception.config import Neighbourhood, PerceptionConfig, parse_image_size
from vpenv.robot.protocol import ROBOTS as ROBOT_NAMES

TARGET_MODES = ("ground_truth", "first_view")
#: How a ground-truth target is found (:mod:`vpenv.envs.targets`).
TARGET_SEARCHES = ("pool", "per_reset")
ACTION_TYPES = ("discrete", "continuous")
SPLITS = ("train", "test", "all")
RENDER_MODES = ("rgb_array", "human")
#: Robots that can carry the wrist camera (``robot=``; :mod:`vpenv.envs.robot_views`).
ROBOTS = ROBOT_NAMES


def _positive_int(name: str, value: Any) -> int:
    if isinstance(value, bool) or int(value) != value or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _one_of(name: str, value: Any, allowed: tuple) -> None:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")


@dataclass(frozen=True)
class ViewpointGraspConfig:
    """Options of ``ViewpointGrasp-v0`` (every ``gym.make`` keyword argument is a field).

    Attributes:
        object_set: ``boxes``, ``cylinders``, ``pybullet``, ``dir:PATH`` or several, comma-joined.
        split: ``"train"``, ``"test"`` or ``"all"`` objects.
        n_top: n of the top-n accuracy reward.
        num_views: ``K`` candidate views on the upper half sphere.
        standoff: camera distance from the target grasp centre (m), within the camera's range.
        image_size: depth camera resolution ``(width, height)``.
        noise: depth noise model, one of :data:`vpenv.noise_names.NOISE_MODELS` (``"none"``,
            ``"gaussian"``, ``"dexnet"``, ``"kinect"``, ``"sr300"``; docs/noise.md).
        sampler: hand axis of the candidate search, ``"curvature"`` (GPD) or ``"normal"``.
        target: ``"ground_truth"`` or ``"first_view"`` (:mod:`vpenv.envs.targets`).
        action_type: ``"discrete"`` (``Discrete(K)``) or ``"continuous"`` (``Box(-1, 1, (2,))``
            over ``(theta, phi)`` in the target grasp frame; a camera that would be below
            ``min_camera_height`` is lifted to the lowest feasible elevation).
        include_depth: add the first view's depth image to the observation.
        depth_obs_size: side of that image.
        observation: ``"default"`` (the target pose and the candidate views) or ``"shape"``: also
            the first view's visible points near the target in its grasp frame
            (``shape_points``, ``shape_mask``; :func:`vpenv.envs.observation.encode_shape`).
        shape_points: ``N``, the size of that point set (zero-padded, with a mask).
        max_views: views (steps) per episode; each reward is for that view alone.
        num_samples: detector samples per view.
        roi_radius: detection workspace ball around the target centre (m).
        render_mode: ``None``, ``"rgb_array"`` or ``"human"``.
        classifier: weights file, ``None`` for the shipped default, ``"noise-augmented"`` (shipped
            weights trained with ``sr300`` noise), or ``"untrained"``.
        min_elevation: lowest elevation of the candidate directions (rad).
        min_camera_height: lowest feasible camera height above the table (m).
        neighbourhood_distance, neighbourhood_angle_deg: the target neighbourhood.
        target_samples: sampler samples used to find a ground-truth target at each reset
            (``target_search="per_reset"``).
        target_search: ``"pool"``: ground-truth targets are drawn from a pool of true grasps
            found once per object and resting pose (:mod:`vpenv.perception.true_pool`, kept on disk);
            ``"per_reset"``: searched and labelled at every reset (the stream before the pools existed).
        target_pool_samples: sample points of a pool's hand search over the whole object.
        object_seed: seed of the procedural object sets.
        render_size: ``(width, height)`` of the ``rgb_array`` picture.
        device: torch device of the classifier.
        gt_cache_size: object models whose mesh ground truth is kept across episodes (LRU; about
            0.6 MB each; the default holds every model of the built-in training sets).
        torch_threads: torch threads of the classifier, set for each call and restored after
            (``None``: torch's setting; 1 for each env of an async vector env).
        table_filter: the detector drops candidates whose hand reaches below the table top.
        classifier_precision: ``"float32"`` (default), ``"bfloat16"`` or ``"int8"``.
        detector: ``"gpd"`` (the CNN detector, default), ``"antipodal"`` (no CNN) or
            ``"module:factory"`` (your own; :mod:`vpenv.grasp.protocol`), or a detector object
            (then the env cannot be rebuilt in another process from its name).
        robot: ``None`` (a free-flying camera), ``"panda"``: the wrist camera rides a Franka
            Panda beside the table, and the views its IK cannot reach are masked, or
            ``"floating"``: it rides the floating Panda hand, which reaches every view whose hand
            touches neither the table nor the object (:mod:`vpenv.envs.robot_views`; discrete
            actions only).
    """

    object_set: str = "boxes"
    split: str = "train"
    n_top: int = 10
    num_views: int = 32
    standoff: float = 0.30
    image_size: tuple[int, int] = (320, 240)
    noise: str = "none"
    sampler: str = "curvature"
    target: str = "ground_truth"
    action_type: str = "discrete"
    include_depth: bool = False
    depth_obs_size: int = 64
    observation: str = "default"
    shape_points: int = 256
    max_views: int = 1
    num_samples: int = 200
    roi_radius: float = 0.08
    render_mode: str | None = None
    classifier: str | None = None
    min_elevation: float = float(np.deg2rad(10.0))
    min_camera_height: float = 0.05
    neighbourhood_distance: float = NEIGHBOURHOOD_DISTANCE
    neighbourhood_angle_deg: float = NEIGHBOURHOOD_ANGLE_DEG
    target_samples: int = 60
    target_search: str = "pool"
    target_pool_samples: int = 1000
    object_seed: int = 0
    render_size: tuple[int, int] = (320, 240)
    device: str = "cpu"
    gt_cache_size: int = 64
    table_filter: bool = True
    classifier_precision: str = "float32"
    detector: Any = "gpd"
    torch_threads: int | None = None
    robot: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.image_size, str):
            object.__setattr__(self, "image_size", tuple(self.image_size))
        object.__setattr__(self, "render_size", tuple(self.render_size))
        object.__setattr__(self, "table_filter", bool(self.table_filter))
        _one_of("split", self.split, SPLITS)
        _one_of("target", self.target, TARGET_MODES)
        _one_of("target_search", self.target_search, TARGET_SEARCHES)
        _one_of("action_type", self.action_type, ACTION_TYPES)
        _one_of("observation", self.observation, OBSERVATIONS)
        _one_of("noise", self.noise, NOISE_MODELS)
        _one_of("classifier_precision", self.classifier_precision, PRECISION_NAMES)
        if self.render_mode is not None:
            _one_of("render_mode", self.render_mode, RENDER_MODES)
        if self.robot is not None:
            _one_of("robot", self.robot, ROBOTS)
            if self.action_type != "discrete":
                raise ValueError(
                    "robot= masks the K candidate views the arm cannot reach: it needs action_type='discrete'"
                )
        for name in (
            "n_top",
            "max_views",
            "num_samples",
            "target_samples",
            "target_pool_samples",
            "gt_cache_size",
            "shape_points",
        ):
            _positive_int(name, getattr(self, name))
        if not isinstance(self.detector, str):
            check_detector(self.detector)
        self.perception()  # validates the image size, ROI, neighbourhood and detector settings

    @classmethod
    def from_kwargs(cls, **kwargs: Any) -> ViewpointGraspConfig:
        """The config of ``gym.make(..., **kwargs)``; unknown names are a ``TypeError``."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(kwargs) - known)
        if unknown:
            raise TypeError(f"ViewpointGrasp-v0 got unknown option(s) {unknown}; known: {sorted(known)}")
        return cls(**kwargs)

    def to_kwargs(self) -> dict[str, Any]:
        """The keyword arguments that rebuild this config (what pickling stores)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def detector_settings(self) -> DetectorSettings:
        return DetectorSettings(
            name=self.detector if isinstance(self.detector, str) else "gpd",
            num_samples=int(self.num_samples),
            hand_axis=self.sampler,
            table_height=0.0 if self.table_filter else None,
            classifier=self.classifier,
            precision=self.classifier_precision,
            device=self.device,
            torch_threads=self.torch_threads,
        )

    def perception(self) -> PerceptionConfig:
        """The perception pipeline's settings."""
        return PerceptionConfig(
            image_size=parse_image_size(self.image_size),
            noise=self.noise,
            roi_radius=float(self.roi_radius),
            neighbourhood=Neighbourhood(float(self.neighbourhood_distance), float(self.neighbourhood_angle_deg)),
            detector=self.detector_settings(),
            n_top=int(self.n_top),
        )
