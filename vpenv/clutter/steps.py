"""The views of a clutter attempt as steps: where to look, what to keep, which grasp to choose.

A **step** (:class:`Step`) is one view: :meth:`Step.where` says where the camera would go
(nominal kinematics, checked against what the robot has seen; no draw from the attempt's
generator except view 1's random draws), :meth:`Step.take` looks from there, keeps the points
of its crop (and, for a fusing step, those of the earlier views), and chooses the grasp on that
cloud. A **strategy** is a list of steps, a first view first (:func:`strategy_steps`):

``first``      view 1 (:class:`FirstStep`; ``StrategyParams.first_view``: random or fixed);
``random``     view 1, a random reachable view whatever ``first_view`` says; ``fixed``: the
               fixed side view;
``smart``      view 2 (:class:`SmartStep`; ``StrategyParams.smart_visibility``: the map's
               directions ranked with the target's visibility, or the map alone);
``smart-map``  view 2 by the map alone (the paper's);
``alignment``  view 3 (:class:`AlignStep`; ``StrategyParams.align_mode``: ``register`` moves
               the grasp by the registration of the new cloud, ``nearest`` takes the closest
               candidate);
``alignment-nearest``  view 3 with the closest candidate (the paper's);
``head-on``    the alignment camera, then the best-scoring positive on the fused cloud
               (:class:`HeadOnStep`).

The env's candidate views around the target are :class:`DirectionStep` s. The paper's strategies
are ``"1-2-3"`` = ``first, smart, alignment``, ``"1-2"``, ``"1-3"``, ``"1"``; any other list of
registered names is a strategy too (``"first+smart+smart"``, ``"first,head-on"`` or a Python
list). Names are looked up in a registry, a plain mapping ``name -> factory(StrategyParams) ->
Step`` passed explicitly (:data:`DEFAULT_STEPS` is the constant default). Every number of the
steps is in the module docstring of :mod:`vpenv.clutter.strategy`; each step kind has its own
parameter dataclass, made from the :class:`StrategyParams` of the experiment.

Every decision reads the believed clouds of the attempt and the nominal kinematics only
(:mod:`vpenv.clutter.belief`, :meth:`ClutterWorld.plannable`, :meth:`ClutterWorld.view_reach`).
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vpenv import geometry, numerics
from vpenv.clutter.belief import cloud_centre
from vpenv.clutter.registration import register, rejection
from vpenv.clutter.strategy import (
    ALIGN_MODES,
    ROLLS,
    STRATEGIES,
    AttemptPlan,
    StrategyParams,
    StrategyRunner,
    ViewRecord,
    target_utility,
)
from vpenv.clutter.visibility import blockers_outside, grasp_region_samples, visibility_order, visible_fraction
from vpenv.clutter.world import ClutterWorld, View
from vpenv.grasp.detector import Detection, search_candidates
from vpenv.grasp.grasps import GraspSet
from vpenv.grasp.sampler import TargetNeighbourhood
from vpenv.pointcloud import PointCloud
from vpenv.timing import ms_since

FloatArray = NDArray[np.float64]

#: The paper's strategies as step names.
PAPER_STRATEGIES: Mapping[str, tuple[str, ...]] = MappingProxyType(
    {
        "1-2-3": ("first", "smart", "alignment"),
        "1-2": ("first", "smart"),
        "1-3": ("first", "alignment"),
        "1": ("first",),
    }
)
assert tuple(PAPER_STRATEGIES) == STRATEGIES


# ------------------------------------------------------------------------------ the attempt's state
@dataclass
class Look:
    """Where a step would look: the believed camera ``position``, the point it looks at, the arm's
    ``joints`` there and the camera's ``distance`` from that point; ``visibility``: how the smart
    view with visibility ranked it (:attr:`ViewRecord.visibility`)."""

    position: FloatArray
    look_at: FloatArray
    joints: FloatArray
    distance: float
    visibility: dict[str, Any] | None = None


@dataclass
class AttemptState:
    """One attempt as the robot knows it: its views, the grasp chosen so far, the records.

    Attributes:
        world: the round's world (looked at through :meth:`ClutterWorld.look`, planned on through
            :meth:`ClutterWorld.plannable` and :meth:`ClutterWorld.view_reach` alone).
        runner: the evaluators, the box map and the params.
        rng: the attempt's generator (``default_rng([seed, round, attempt])``).
        views: the views taken, in order.
        grasp, grasp_view, score: the grasp chosen so far (believed world frame), the view whose
            step chose it, the detector's score (``None``: an unscored candidate or none).
        points: the cloud the grasp was chosen on (what its plannability was checked against).
        normals: that cloud's normals (``None``: none).
        records, fallback, ms: what the plan records (:class:`AttemptPlan`).
    """

    world: ClutterWorld
    runner: StrategyRunner
    rng: np.random.Generator
    views: list[View] = field(default_factory=list)
    grasp: FloatArray | None = None
    grasp_view: View | None = None
    score: float | None = None
    points: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    normals: FloatArray | None = None
    records: list[ViewRecord] = field(default_factory=list)
    fallback: list[int] = field(default_factory=list)
    ms: float = 0.0

    @property
    def seen(self) -> FloatArray:
        """Every point of the attempt's views (the camera housing's clearance is checked against them)."""
        return np.concatenate([v.cloud.points for v in self.views]) if self.views else np.zeros((0, 3))

    @property
    def centre(self) -> FloatArray:
        """The grasp centre of the grasp chosen so far."""
        assert self.grasp is not None  # asked once a grasp is chosen
        return geometry.grasp_centre(self.grasp, self.runner.hand.hand_depth)

    def plan(self) -> AttemptPlan:
        """The attempt's :class:`AttemptPlan` (grasp ``None``: none found)."""
        view = self.grasp_view if self.grasp is not None else (self.views[0] if self.views else None)
        grasp = None if self.grasp is None else self.grasp.copy()
        return AttemptPlan(grasp, view, list(self.records), list(self.fallback), self.ms)


def fuse_clouds(clouds: Sequence[PointCloud], camera_position: FloatArray) -> PointCloud:
    """The clouds' points (and normals, when every cloud has them) as one cloud, seen from
    ``camera_position`` (the last view's camera: the detector's occlusion reference)."""
    points = np.concatenate([c.points for c in clouds]) if clouds else np.zeros((0, 3))
    normals = None
    if clouds and all(c.normals is not None for c in clouds):
        normals = np.concatenate([c.normals for c in clouds])
    return PointCloud(points, normals, np.asarray(camera_position, dtype=np.float64))


# ------------------------------------------------------------------------------ parameters
def _positive(obj: Any) -> None:
    for f in fields(obj):
        value = getattr(obj, f.name)
        if isinstance(value, (str, bool)) or value is None:
            continue
        values = np.ravel(value) if f.name == "direction" else (value if isinstance(value, tuple) else (value,))
        if f.name == "direction":
            if not (len(values) == 3 and np.all(np.isfinite(values)) and np.linalg.norm(values) > 0):
                raise ValueError(f"{type(obj).__name__}.direction must be a non-zero 3-vector, got {value!r}")
            continue
        if not values or not all(isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in values):
            raise ValueError(f"{type(obj).__name__}.{f.name} must be positive, got {value!r}")


@dataclass(frozen=True)
class FirstParams:
    """View 1 (:class:`FirstStep`): ``mode`` ``"random"`` or ``"fixed"``, the rest as the
    ``first_*`` / ``fixed_*`` fields and the target rule's weights of :class:`StrategyParams`."""

    mode: str = "random"
    fixed_azimuth_deg: float = 180.0
    fixed_elevation_deg: float = 45.0
    distance: float = 0.5
    min_elevation_deg: float = 45.0
    tries: int = 30
    radius: float = 0.35
    height_weight: float = 0.2
    height_scale: float = 0.10
    vertical_weight: float = 0.2
    ik_checks: int = 20
    min_camera_height: float = 0.05

    def __post_init__(self) -> None:
        if self.mode not in ("random", "fixed"):
            raise ValueError(f"FirstParams.mode must be 'random' or 'fixed', got {self.mode!r}")
        _positive(self)

    @classmethod
    def from_strategy(cls, p: StrategyParams, **overrides: Any) -> FirstParams:
        values = dict(
            mode=p.first_view,
            fixed_azimuth_deg=p.fixed_azimuth_deg,
            fixed_elevation_deg=p.fixed_elevation_deg,
            distance=p.first_distance,
            min_elevation_deg=p.first_min_elevation_deg,
            tries=p.first_tries,
            radius=p.first_radius,
            height_weight=p.height_weight,
            height_scale=p.height_scale,
            vertical_weight=p.vertical_weight,
            ik_checks=p.ik_checks,
            min_camera_height=p.min_camera_height,
        )
        return cls(**{**values, **overrides})


def _near_target(p: StrategyParams) -> dict[str, Any]:
    """The detection-near-the-target settings the smart and alignment views share."""
    return dict(
        roi_radius=p.roi_radius,
        context_radius=p.context_radius,
        ik_checks=p.ik_checks,
        min_camera_height=p.min_camera_height,
    )


@dataclass(frozen=True)
class SmartParams:
    """View 2 (:class:`SmartStep`): ``views`` Fibonacci directions above ``min_elevation_deg`` at
    ``standoff``, ranked by the box map's ``map``; detection in the ``roi_radius`` ball on the
    cloud of the ``context_radius`` ball (with the earlier views' points when ``fuse``).

    With ``visibility`` (:mod:`vpenv.clutter.visibility`) the directions whose camera stands at
    least ``visible_min_height`` above the table are ranked by the map's preference (its values
    scaled to [0, 1]) plus ``visible_weight`` times the fraction of the target's grasp-region
    samples whose line of sight holds no seen point within ``visible_radius`` (points within
    ``visible_exclude`` of the target's grasp centre are the target itself, no obstacle)."""

    views: int = 32
    standoff: float = 0.30
    min_elevation_deg: float = 10.0
    map: str = "tp_minus_fp"
    roi_radius: float = 0.08
    context_radius: float = 0.20
    ik_checks: int = 20
    min_camera_height: float = 0.05
    fuse: bool = False
    visibility: bool = True
    visible_min_height: float = 0.20
    visible_radius: float = 0.01
    visible_exclude: float = 0.04
    visible_weight: float = 1.0

    def __post_init__(self) -> None:
        _positive(self)

    @classmethod
    def from_strategy(cls, p: StrategyParams, **overrides: Any) -> SmartParams:
        values = dict(
            views=p.smart_views,
            standoff=p.smart_standoff,
            min_elevation_deg=p.smart_min_elevation_deg,
            map=p.smart_map,
            visibility=p.smart_visibility,
        )
        return cls(**{**values, **_near_target(p), **overrides})


@dataclass(frozen=True)
class AlignParams:
    """View 3 (:class:`AlignStep`, and the camera of :class:`HeadOnStep`): the camera on the
    target's approach axis at the first of ``distances`` the arm reaches.

    ``mode="nearest"`` (the paper): candidates within ``align_distance`` / ``align_angle_deg`` of
    the target on the ``context_radius`` cloud, the closest plannable one chosen.
    ``mode="register"``: the new view's points within ``context_radius`` of the target's grasp
    centre registered to those of the cloud the target was chosen on (point-to-plane ICP,
    :func:`vpenv.clutter.registration.register`: correspondences from ``icp_max_distance``
    down to ``icp_final_distance``, at most ``icp_iterations``, inliers within
    ``icp_inlier_distance``, the source sub-sampled to ``icp_max_points``); the target moved by
    the correction keeps its score. A correction that did not converge, has fitness (inlier
    fraction) below ``min_fitness`` or no higher than without it, leaves more than ``max_free`` of the six directions free,
    moves the grasp centre more than ``max_translation`` or turns more than
    ``max_rotation_deg`` is rejected, and the target is kept. A direction the clouds pin down less than ``min_constraint_translation`` /
    ``min_constraint_rotation`` (an eigenvalue of the translation or rotation block of the
    normal equations per pair, :func:`~vpenv.clutter.registration.register`'s ``min_move`` /
    ``min_turn``) is left out of the correction."""

    distances: tuple[float, ...] = (0.25, 0.30, 0.35, 0.40)
    align_distance: float = 0.02
    align_angle_deg: float = 20.0
    roi_radius: float = 0.08
    context_radius: float = 0.20
    ik_checks: int = 20
    min_camera_height: float = 0.05
    fuse: bool = False
    mode: str = "register"
    max_translation: float = 0.05
    max_rotation_deg: float = 8.0
    min_fitness: float = 0.4
    max_free: int = 3
    min_constraint_translation: float = 0.01
    min_constraint_rotation: float = 0.005
    icp_iterations: int = 40
    icp_max_distance: float = 0.05
    icp_final_distance: float = 0.008
    icp_inlier_distance: float = 0.004
    icp_max_points: int = 2000

    def __post_init__(self) -> None:
        object.__setattr__(self, "distances", tuple(float(d) for d in self.distances))
        if self.mode not in ALIGN_MODES:
            raise ValueError(f"AlignParams.mode must be one of {ALIGN_MODES}, got {self.mode!r}")
        _positive(self)
        if self.min_fitness > 1:
            raise ValueError(f"AlignParams.min_fitness must be in (0, 1], got {self.min_fitness!r}")

    @classmethod
    def from_strategy(cls, p: StrategyParams, **overrides: Any) -> AlignParams:
        values = dict(
            distances=p.align_distances,
            align_distance=p.align_distance,
            align_angle_deg=p.align_angle_deg,
            mode=p.align_mode,
        )
        return cls(**{**values, **_near_target(p), **overrides})


@dataclass(frozen=True)
class DirectionParams:
    """An env candidate view (:class:`DirectionStep`): the camera ``standoff`` from the target's
    grasp centre along the world ``direction``; the points within ``keep_radius`` of the centre
    are kept, fused with the earlier views' (``fuse``), and the best-scoring plannable positive
    in the ``roi_radius`` ball becomes the target."""

    direction: tuple[float, float, float] = (0.0, 0.0, 1.0)
    standoff: float = 0.30
    keep_radius: float = 0.16
    roi_radius: float = 0.08
    ik_checks: int = 20
    min_camera_height: float = 0.05
    fuse: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "direction", tuple(float(v) for v in np.ravel(self.direction)))
        _positive(self)


# ------------------------------------------------------------------------------ steps
class Step:
    """One view of an attempt (module docstring). Subclasses set ``kind``, ``number`` (the
    paper's view number) and implement :meth:`where` and :meth:`choose`."""

    kind = "step"
    number = 0
    #: whether the step begins an attempt (view 1: it picks the first target)
    first = False

    def __init__(self, name: str, params: Any) -> None:
        self.name, self.params = name, params

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, {self.params!r})"

    # -- where to look -------------------------------------------------------------------------
    def where(self, state: AttemptState) -> Look | None:
        """Where the camera would go for ``state`` (``None``: nowhere the arm reaches)."""
        raise NotImplementedError

    def keep_radius(self) -> float:
        """The crop of the view's cloud around the point it looks at (m)."""
        raise NotImplementedError

    def _reach(self, state: AttemptState, position: FloatArray, look_at: FloatArray, distance: float) -> Look | None:
        if position[2] < self.params.min_camera_height:
            return None
        answer = state.world.view_reach(position, look_at, state.seen, ROLLS, state.runner.belief)
        if answer is None:
            return None
        return Look(
            np.asarray(position, dtype=np.float64), np.asarray(look_at, dtype=np.float64), answer.joints, distance
        )

    # -- look and choose -----------------------------------------------------------------------
    def take(self, state: AttemptState, look: Look | None) -> bool:
        """Look from ``look`` (``None``: the view is not reachable) and choose; whether the
        grasp changed. The record and the fallback go to ``state``."""
        t0 = time.perf_counter()
        if look is None:
            state.records.append(ViewRecord(self.number, False, step=self.name))
            if not self.first:
                state.fallback.append(self.number)
            state.ms += ms_since(t0)
            return False
        view = state.world.look(look.joints, state.rng, look.look_at, self.keep_radius())
        earlier = list(state.views)
        state.views.append(view)
        record = ViewRecord(self.number, True, look.position.tolist(), float(look.distance), len(view.cloud))
        record.step = self.name
        record.visibility = None if look.visibility is None else dict(look.visibility)
        state.records.append(record)
        fused = getattr(self.params, "fuse", False) and earlier
        cloud = fuse_clouds([v.cloud for v in [*earlier, view]], view.position) if fused else view.cloud
        chosen = self.choose(state, view, cloud, record)
        if chosen is None:
            if not self.first:
                state.fallback.append(self.number)
        else:
            state.grasp, state.score = chosen
            state.grasp_view, state.points, state.normals = view, cloud.points, cloud.normals
            record.chosen, record.score = True, state.score
        state.ms += ms_since(t0)
        return chosen is not None

    def choose(self, state: AttemptState, view: View, cloud: PointCloud, record: ViewRecord):
        """``(grasp, score or None)`` chosen on ``cloud``, else ``None``."""
        raise NotImplementedError

    # -- shared selection ----------------------------------------------------------------------
    def first_plannable(self, state: AttemptState, grasps: GraspSet, order, points: FloatArray) -> int | None:
        """The first of ``grasps`` in ``order`` (at most ``ik_checks`` asked) the robot can plan
        against ``points`` (:meth:`ClutterWorld.plannable`), else ``None``."""
        for index in order[: self.params.ik_checks]:
            if state.world.plannable(grasps.poses[index], points, state.runner.belief):
                return int(index)
        return None

    def plannable_positive(
        self,
        state: AttemptState,
        detection: Detection,
        record: ViewRecord,
        rank: Callable[[GraspSet], NDArray[np.intp]],
        points: FloatArray,
    ):
        """The first plannable of ``detection``'s positives in the order ``rank`` gives:
        ``(pose, score)``, else ``None``; ``record`` gets the candidate and positive counts."""
        positives = detection.candidates.subset(detection.positives)
        record.candidates, record.positives = len(detection.candidates), len(positives)
        if len(positives) == 0:
            return None
        index = self.first_plannable(state, positives, rank(positives), points)
        if index is None:
            return None
        assert positives.scores is not None  # positives are scored
        return positives.poses[index].copy(), float(positives.scores[index])

    def best_scoring(self, state: AttemptState, cloud: PointCloud, record: ViewRecord, roi: float, context: float):
        """The highest-scoring plannable positive whose grasp centre lies within ``roi`` of the
        target's, the hand search on the cloud within ``context``."""
        assert state.grasp is not None  # a step after the first looks at a chosen target
        centre = state.centre
        ball = TargetNeighbourhood(state.grasp, state.runner.hand.hand_depth, roi, math.pi)  # any orientation
        detection, ms = state.runner.near.detect(cloud, state.rng, centre, context, neighbourhood=ball)
        record.ms.update(ms)
        return self.plannable_positive(
            state,
            detection,
            record,
            lambda g: np.argsort(-g.scores, kind="stable"),  # type: ignore[operator]  # positives are scored
            cloud.points,
        )


class FirstStep(Step):
    """View 1 and the target rule (:mod:`vpenv.clutter.strategy`)."""

    kind, number, first = "first", 1, True

    def keep_radius(self) -> float:
        return self.params.radius

    def where(self, state: AttemptState) -> Look | None:
        p = self.params
        centre = state.world.pile_centre()  # the pour centre: what the robot was told
        if p.mode == "fixed":
            azimuth, elevation = math.radians(p.fixed_azimuth_deg), math.radians(p.fixed_elevation_deg)
            direction = np.array([math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth)])
            position = centre + p.distance * np.array([*direction, math.sin(elevation)])
            return self._reach(state, position, centre, p.distance)
        low = math.sin(math.radians(p.min_elevation_deg))
        for _ in range(p.tries):
            z = state.rng.uniform(low, 1.0)
            azimuth = state.rng.uniform(0.0, 2 * math.pi)
            r = math.sqrt(max(0.0, 1.0 - z * z))
            position = centre + p.distance * np.array([r * math.cos(azimuth), r * math.sin(azimuth), z])
            look = self._reach(state, position, centre, p.distance)
            if look is not None:
                return look
        return None

    def choose(self, state: AttemptState, view: View, cloud: PointCloud, record: ViewRecord):
        p = self.params
        centre = cloud_centre(cloud.points)  # the pile centre the robot sees
        if centre is None:
            return None
        detection, ms = state.runner.full.detect(cloud, state.rng, centre, p.radius)
        record.ms.update(ms)
        hand_depth = state.runner.hand.hand_depth
        return self.plannable_positive(
            state,
            detection,
            record,
            lambda g: np.argsort(-target_utility(g, hand_depth, p), kind="stable"),
            cloud.points,
        )


class SmartStep(Step):
    """View 2: the best reachable view by the box map (with ``visibility``: by the map and the
    target's line of sight in the cloud seen so far, :class:`SmartParams`); the best-scoring
    plannable positive near the target."""

    kind, number = "smart", 2

    def __init__(self, name: str, params: SmartParams) -> None:
        super().__init__(name, params)
        self._dirs = geometry.fibonacci_hemisphere(params.views, math.radians(params.min_elevation_deg))

    def keep_radius(self) -> float:
        return self.params.context_radius

    def where(self, state: AttemptState) -> Look | None:
        p = self.params
        assert state.grasp is not None  # a step after the first looks at a chosen target
        centre = state.centre
        positions = centre + p.standoff * self._dirs
        local = geometry.viewpoint_in_grasp_frame(
            np.repeat(state.grasp[None], len(positions), 0), positions, state.runner.hand.hand_depth
        )
        values = state.runner.box_map.query_directions(local, p.map)
        if not p.visibility:
            for index in np.argsort(-values, kind="stable"):
                look = self._reach(state, positions[index], centre, p.standoff)
                if look is not None:
                    return look
            return None
        targets = grasp_region_samples(state.grasp, state.runner.hand)
        blockers = blockers_outside(state.seen, centre, p.visible_exclude)
        visible = visible_fraction(positions, targets, blockers, p.visible_radius)
        order, _ = visibility_order(values, visible, positions[:, 2], p.visible_min_height, p.visible_weight)
        map_rank = np.empty(len(values), dtype=np.intp)
        map_rank[np.argsort(-values, kind="stable")] = np.arange(len(values))
        for rank, index in enumerate(order):
            look = self._reach(state, positions[index], centre, p.standoff)
            if look is not None:
                look.visibility = {
                    "visible": float(visible[index]),
                    "map_rank": int(map_rank[index]),
                    "map_value": float(values[index]),
                    "candidates": int(len(order)),
                    "order": int(rank),
                }
                return look
        return None

    def choose(self, state: AttemptState, view: View, cloud: PointCloud, record: ViewRecord):
        return self.best_scoring(state, cloud, record, self.params.roi_radius, self.params.context_radius)


class AlignStep(Step):
    """View 3: the camera on the target's approach axis; ``mode="register"``: the target moved by
    the registration of this view's cloud onto the one it was chosen on, its score kept;
    ``mode="nearest"``: the plannable candidate closest to the target (candidate generation only,
    no classifier). :class:`AlignParams`."""

    kind, number = "alignment", 3

    def keep_radius(self) -> float:
        return self.params.context_radius

    def where(self, state: AttemptState) -> Look | None:
        assert state.grasp is not None  # a step after the first looks at a chosen target
        centre = state.centre
        approach = state.grasp[:3, 0]
        for distance in self.params.distances:
            look = self._reach(state, centre - distance * approach, centre, distance)
            if look is not None:
                return look
        return None

    def choose(self, state: AttemptState, view: View, cloud: PointCloud, record: ViewRecord):
        if self.params.mode == "register":
            return self.registered(state, view, cloud, record)
        return self.nearest(state, view, cloud, record)

    def registered(self, state: AttemptState, view: View, cloud: PointCloud, record: ViewRecord):
        """The target moved by the correction that maps the cloud it was chosen on (its points
        within ``context_radius`` of its grasp centre) onto this view's, when the correction is
        plausible and the moved grasp plannable against ``cloud``: ``(pose, score)``; else
        ``None`` (the target stays). ``record.registration`` says what happened."""
        p = self.params
        assert state.grasp is not None  # a step after the first looks at a chosen target
        centre = state.centre
        t0 = time.perf_counter()
        old = _within_mask(state.points, centre, p.context_radius)
        old_normals = state.normals
        if old_normals is not None and len(old_normals) != len(state.points):
            old_normals = None
        near = _within_mask(view.cloud.points, centre, p.context_radius)
        normals = None if view.cloud.normals is None else view.cloud.normals[near]
        result = register(
            state.points[old],
            view.cloud.points[near],
            normals,
            source_normals=None if old_normals is None else old_normals[old],
            pivot=centre,
            max_iterations=p.icp_iterations,
            max_distance=p.icp_max_distance,
            final_distance=p.icp_final_distance,
            inlier_distance=p.icp_inlier_distance,
            max_points=p.icp_max_points,
            min_move=p.min_constraint_translation,
            min_turn=p.min_constraint_rotation,
        )
        record.ms["registration"] = ms_since(t0)
        reason = rejection(result, p.max_translation, p.max_rotation_deg, p.min_fitness, p.max_free)
        info: dict[str, Any] = {"outcome": "rejected", "reason": reason, "plannable": None, **result.to_dict()}
        record.registration = info
        belief = state.runner.belief
        if reason is None:
            moved = numerics.batched_matmul(result.transform, state.grasp)
            if state.world.plannable(moved, cloud.points, belief):
                info["outcome"] = "applied"
                return moved, state.score
            info.update(outcome="kept", reason="not_plannable")
        # the target stays (in the frame of the view it came from): can the arm still plan it here?
        info["plannable"] = bool(state.world.plannable(state.grasp, state.points, belief))
        return None

    def nearest(self, state: AttemptState, view: View, cloud: PointCloud, record: ViewRecord):
        """The paper's view 3: the plannable candidate closest to the target within its
        neighbourhood, ``(pose, None)`` (unscored), else ``None``."""
        p, runner = self.params, state.runner
        assert state.grasp is not None  # a step after the first looks at a chosen target
        target, hand_depth = state.grasp, runner.hand.hand_depth
        centre = state.centre
        near_target = TargetNeighbourhood(target, hand_depth, p.align_distance, math.radians(p.align_angle_deg))
        t0 = time.perf_counter()
        detector = runner.near.detector
        sampler = getattr(detector, "sampler", None)
        if sampler is not None:
            table = getattr(detector, "table_height", None)
            palm = getattr(detector, "palm_thickness", 0.01)
            candidates = search_candidates(
                sampler, cloud, state.rng, centre, p.context_radius, None, near_target, table, palm
            ).kept
        else:  # a detector without a candidate sampler: its candidates, scores ignored
            candidates = runner.near.detect(cloud, state.rng, centre, p.context_radius, neighbourhood=near_target)[
                0
            ].candidates
        record.ms["candidates"] = ms_since(t0)
        record.candidates = len(candidates)
        if len(candidates) == 0:
            return None
        distance = np.linalg.norm(geometry.grasp_centre(candidates.poses, hand_depth) - centre[None], axis=1)
        angle = geometry.grasp_rotation_distance(candidates.poses[:, :3, :3], target[None, :3, :3])
        close = (distance <= p.align_distance) & (angle <= math.radians(p.align_angle_deg))
        cost = distance / p.align_distance + angle / math.radians(p.align_angle_deg)
        order = np.flatnonzero(close)[np.argsort(cost[close], kind="stable")]
        index = self.first_plannable(state, candidates, order, cloud.points)
        if index is None:
            return None
        return candidates.poses[index].copy(), None


class HeadOnStep(AlignStep):
    """The alignment camera, then the best-scoring plannable positive in the ``roi_radius`` ball
    (on the fused cloud by default)."""

    kind, number = "head-on", 3

    def choose(self, state: AttemptState, view: View, cloud: PointCloud, record: ViewRecord):
        return self.best_scoring(state, cloud, record, self.params.roi_radius, self.params.context_radius)


class DirectionStep(Step):
    """An env candidate view: the camera along a fixed world direction from the target."""

    kind, number = "direction", 0

    def keep_radius(self) -> float:
        return self.params.keep_radius

    @property
    def direction(self) -> FloatArray:
        return np.asarray(self.params.direction, dtype=np.float64)

    def where(self, state: AttemptState) -> Look | None:
        centre = state.centre
        return self._reach(state, centre + self.params.standoff * self.direction, centre, self.params.standoff)

    def choose(self, state: AttemptState, view: View, cloud: PointCloud, record: ViewRecord):
        return self.best_scoring(state, cloud, record, self.params.roi_radius, self.params.keep_radius)


def _within_mask(points: FloatArray, centre: FloatArray, radius: float) -> NDArray[np.bool_]:
    """Which ``points`` lie within ``radius`` of ``centre`` (squared distances, elementwise)."""
    d = np.asarray(points, dtype=np.float64).reshape(-1, 3) - np.asarray(centre, dtype=np.float64).reshape(3)
    return d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2] <= radius * radius


# ------------------------------------------------------------------------------ the registry
StepFactory = Callable[[StrategyParams], Step]

#: The registered steps (a constant; compose your own registry as a new dict).
DEFAULT_STEPS: Mapping[str, StepFactory] = MappingProxyType(
    {
        "first": lambda p: FirstStep("first", FirstParams.from_strategy(p)),
        "random": lambda p: FirstStep("random", FirstParams.from_strategy(p, mode="random")),
        "fixed": lambda p: FirstStep("fixed", FirstParams.from_strategy(p, mode="fixed")),
        "smart": lambda p: SmartStep("smart", SmartParams.from_strategy(p)),
        "smart-map": lambda p: SmartStep("smart-map", SmartParams.from_strategy(p, visibility=False)),
        "alignment": lambda p: AlignStep("alignment", AlignParams.from_strategy(p)),
        "alignment-nearest": lambda p: AlignStep("alignment-nearest", AlignParams.from_strategy(p, mode="nearest")),
        "head-on": lambda p: HeadOnStep("head-on", AlignParams.from_strategy(p, fuse=True)),
    }
)


def strategy_steps(
    strategy: str | Sequence[str], registry: Mapping[str, StepFactory] = DEFAULT_STEPS
) -> tuple[str, ...]:
    """The step names of ``strategy``: a paper name (:data:`PAPER_STRATEGIES`), names joined by
    ``+`` or ``,`` (``"first+smart+smart"``), or a sequence of names. ``ValueError`` for an
    unknown name or a strategy that does not begin with a first view."""
    if isinstance(strategy, str):
        if strategy in PAPER_STRATEGIES:
            return PAPER_STRATEGIES[strategy]
        names = tuple(n.strip() for n in re.split(r"[+,]", strategy))
    else:
        names = tuple(strategy)
    unknown = [n for n in names if n not in registry]
    if not names or unknown:
        raise ValueError(
            f"unknown strategy {strategy!r}; choose from {', '.join(STRATEGIES)} or a list of the steps "
            f"{', '.join(registry)} joined by '+' (a first view first)"
        )
    return names


def build_steps(
    strategy: str | Sequence[str], params: StrategyParams, registry: Mapping[str, StepFactory] = DEFAULT_STEPS
) -> tuple[Step, ...]:
    """The :class:`Step` s of ``strategy`` (:func:`strategy_steps`) made with ``params``."""
    steps = tuple(registry[n](params) for n in strategy_steps(strategy, registry))
    if not steps[0].first or any(s.first for s in steps[1:]):
        raise ValueError(f"unknown strategy {strategy!r}: a strategy is one first view, then later views")
    return steps


def parse_strategy(
    strategy: str | Sequence[str], registry: Mapping[str, StepFactory] = DEFAULT_STEPS
) -> tuple[int, ...]:
    """The paper's view numbers of ``strategy``'s steps (``"1-2-3"`` -> ``(1, 2, 3)``); a clear
    ``ValueError`` for an unknown strategy (:func:`build_steps`)."""
    return tuple(s.number for s in build_steps(strategy, StrategyParams(), registry))


def strategy_name(strategy: str | Sequence[str]) -> str:
    """A strategy's name for the records: the string as given, a sequence joined by ``+``."""
    return strategy if isinstance(strategy, str) else "+".join(strategy)


__all__ = [
    "DEFAULT_STEPS",
    "PAPER_STRATEGIES",
    "AlignParams",
    "AlignStep",
    "AttemptState",
    "DirectionParams",
    "DirectionStep",
    "FirstParams",
    "FirstStep",
    "HeadOnStep",
    "Look",
    "SmartParams",
    "SmartStep",
    "Step",
    "build_steps",
    "fuse_clouds",
    "parse_strategy",
    "strategy_name",
    "strategy_steps",
]
