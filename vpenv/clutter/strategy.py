"""The paper's viewing strategies (Sec. VI): their rules and numbers, the target rule, the records.

The views themselves are the steps of :mod:`vpenv.clutter.steps` (``first``, ``smart``,
``alignment``, ...); a strategy is a list of steps, always starting with a first view. The
paper's (:data:`STRATEGIES`):

``1``      random reachable view of the pile, full detection, target by :func:`target_utility`;
           the target is executed.
``1-2``    then the smart view of the target; the best-scoring reachable grasp near the target.
``1-3``    then the alignment view of the target; the target registered to it (the paper: the
           candidate closest to it).
``1-2-3``  smart, then alignment of the grasp the smart view gave.

The exact rules (all distances in metres, angles in degrees; :class:`StrategyParams`):

* **View 1.** ``first_view="fixed"`` (the VGN/GIGA protocol's fixed side view): the camera
  ``first_distance`` from the pour centre on the table (where the pile was poured; it does not
  follow the pile) at azimuth ``fixed_azimuth_deg`` (180: the robot's
  side) and elevation ``fixed_elevation_deg`` (45), or no view when the arm cannot reach it.
  ``"random"`` (the paper): directions drawn uniformly on the spherical cap of elevations
  ``[first_min_elevation, 90]`` around the pour centre (where the robot was told the pile was
  poured), the camera ``first_distance`` from it, looking at it; the first of up to
  ``first_tries`` draws the arm reaches (:meth:`ClutterWorld.view_reach`, 4 rolls) is taken; its
  points within ``first_radius`` of the pour centre are kept. Detection (``first_samples``
  samples) in the ball of ``first_radius`` around the centroid of those points (the pile centre
  the robot sees).
* **Target.** Among the positives (score above the detector's threshold), by decreasing
  :func:`target_utility` (score relative to the best, plus height in the pile, plus how close
  to vertical the approach is), the first the robot can plan (at most ``ik_checks`` asked;
  :meth:`ClutterWorld.plannable` against the cloud the grasp was found on). None: the attempt
  finds no grasp.
* **View 2 (smart).** ``smart_views`` directions of the Fibonacci hemisphere (above
  ``smart_min_elevation``) at ``smart_standoff`` from the target's grasp centre, ranked by the
  box map's TP - FP value at their angles in the target's grasp frame (the paper used the box
  map for every object in clutter); the best the arm reaches. With ``smart_visibility`` (the
  default; beyond the paper) only directions whose camera stands at least 0.2 m above the
  table are tried, by the map's value scaled to [0, 1] over the directions plus the fraction
  of 7 points of the target's closing region whose line of sight holds no point the robot has
  seen within 1 cm (points within 4 cm of the target's grasp centre are the target itself;
  :mod:`vpenv.clutter.visibility`); without it (step ``smart-map``) the map alone. Detection
  in the ``roi_radius`` (8 cm) ball around the target's centre (candidates whose grasp centre
  lies in it), the hand search checking collisions against the cloud of the
  ``context_radius`` (0.2 m) ball, so a hand near the edge of the 8 cm ball still sees the
  neighbours it would hit;
  ``target_samples`` (1000) samples are drawn in the 0.2 m ball and those that cannot give a
  hand in the 8 cm ball are skipped. The highest-scoring plannable positive is the new
  target. No reachable view or no reachable positive: the target stays (``fallback``).
* **View 3 (alignment).** The camera on the target's approach axis, behind the hand, looking at
  the grasp centre, at the first of ``align_distances`` the arm reaches (the first is the 0.2 m
  minimum range plus 5 cm, so the target's surface stays beyond the minimum range).
  ``align_mode="register"`` (the default; step ``alignment``): the new cloud's points within
  ``context_radius`` of the target's grasp centre registered to those of the cloud the target
  was chosen on (point-to-plane ICP, :mod:`vpenv.clutter.registration`); the target moved by
  the correction (the rigid transform that maps the old cloud onto the new one: where the
  object appears from the camera that will execute) keeps its score, when the correction is
  plausible (converged, inlier fraction at least 0.4 and above the fraction without it, at
  most 5 cm and 8 deg at the grasp centre, at most 3 of the 6 directions left free) and the moved grasp is plannable against
  the new cloud; otherwise the target stays. ``align_mode="nearest"`` (the paper; step
  ``alignment-nearest``): candidate generation only (no classifier), on the cloud of the
  ``context_radius`` ball; among the candidates within the target's neighbourhood
  (2 cm / 20 deg) the one closest to the target (``distance / 2 cm + angle / 20 deg``) that
  the robot can plan. None: the target stays.

Every choice reads the attempt's believed clouds and the nominal kinematics only (docs/DESIGN.md
section 11.2). The grasp is executed from the last view's pose (the arm stands where it took its
last view), in the believed frame of the view the grasp came from; that view decides how its
misregistration is undone for the failure attribution (:meth:`ClutterWorld.execute`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vpenv import geometry
from vpenv.clutter.belief import BeliefParams
from vpenv.clutter.world import View
from vpenv.grasp.grasps import GraspSet
from vpenv.maps.maps import ViewpointMaps
from vpenv.perception.evaluator import ViewEvaluator

FloatArray = NDArray[np.float64]

#: The paper's strategies, best first.
STRATEGIES = ("1-2-3", "1-2", "1-3", "1")
ROLLS = 4
#: How view 1 is chosen: a random reachable view, or one fixed side view (the VGN/GIGA protocol).
FIRST_VIEWS = ("random", "fixed")
#: How view 3 treats the target: ``register`` (move it by the registration of the new cloud onto
#: the one it was chosen in) or ``nearest`` (the paper: the closest plannable candidate).
ALIGN_MODES = ("register", "nearest")


@dataclass(frozen=True)
class StrategyParams:
    """The view and selection rules of the module docstring."""

    first_view: str = "random"
    fixed_azimuth_deg: float = 180.0
    fixed_elevation_deg: float = 45.0
    first_distance: float = 0.5
    first_min_elevation_deg: float = 45.0
    first_tries: int = 30
    first_radius: float = 0.35
    first_samples: int = 400
    target_samples: int = 1000
    height_weight: float = 0.2
    height_scale: float = 0.10
    vertical_weight: float = 0.2
    ik_checks: int = 20
    smart_views: int = 32
    smart_standoff: float = 0.30
    smart_min_elevation_deg: float = 10.0
    smart_map: str = "tp_minus_fp"
    roi_radius: float = 0.08
    context_radius: float = 0.20
    align_distances: tuple[float, ...] = (0.25, 0.30, 0.35, 0.40)
    align_distance: float = 0.02
    align_angle_deg: float = 20.0
    min_camera_height: float = 0.05
    align_mode: str = "register"
    smart_visibility: bool = True

    def __post_init__(self) -> None:
        from vpenv.maps.maps import MAP_NAMES

        if self.smart_map not in MAP_NAMES:
            raise ValueError(f"StrategyParams.smart_map must be one of {MAP_NAMES}, got {self.smart_map!r}")
        if self.first_view not in FIRST_VIEWS:
            raise ValueError(f"StrategyParams.first_view must be one of {FIRST_VIEWS}, got {self.first_view!r}")
        if self.align_mode not in ALIGN_MODES:
            raise ValueError(f"StrategyParams.align_mode must be one of {ALIGN_MODES}, got {self.align_mode!r}")
        if not isinstance(self.smart_visibility, bool):
            raise ValueError(f"StrategyParams.smart_visibility must be a bool, got {self.smart_visibility!r}")
        for name, value in asdict(self).items():
            if name in ("smart_map", "first_view", "align_mode", "smart_visibility"):
                continue
            values = value if isinstance(value, tuple) else (value,)
            if not values or not all(isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in values):
                raise ValueError(f"StrategyParams.{name} must be positive, got {value!r}")

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


def target_utility(grasps: GraspSet, hand_depth: float, params: StrategyParams) -> FloatArray:
    """``score / max score + height_weight * (z - z_max) / height_scale + vertical_weight *
    (cos(angle to straight down) - 1)``: 1 for the best-scoring, highest, vertical grasp; ``z`` is
    the grasp centre's height and ``z_max`` the highest among ``grasps``."""
    if len(grasps) == 0:
        return np.zeros(0)
    scores = np.asarray(grasps.scores, dtype=np.float64)
    best = float(np.max(scores))
    relative = scores / best if best > 0 else scores - best + 1.0
    z = geometry.grasp_centre(grasps.poses, hand_depth)[:, 2]
    down = -grasps.poses[:, 2, 0]  # approach . (0, 0, -1)
    return relative + params.height_weight * (z - z.max()) / params.height_scale + params.vertical_weight * (down - 1)


@dataclass
class ViewRecord:
    """What one view of an attempt did (for the per-attempt records); ``view``: the paper's view
    number of its step (1, 2, 3; 0 for the env's direction views), ``step``: the step's name,
    ``score``: the detector's score of the grasp the view chose (``None``: none chosen, or view
    3's unscored candidate). ``registration`` (view 3 in ``register`` mode, else ``None``):
    ``outcome`` (``"applied"``: the grasp moved by the correction; ``"rejected"``: the
    registration was not trusted, the grasp kept; ``"kept"``: the moved grasp was not plannable,
    the grasp kept), ``reason`` (why rejected or kept), ``plannable`` (whether the grasp kept is
    plannable from this view's pose; ``None`` when applied), ``translation`` (m, of the grasp
    centre), ``rotation_deg``, ``fitness`` (inlier fraction), ``rmse``, ``iterations``,
    ``converged``, ``source_points``, ``target_points``. ``visibility`` (view 2 with
    visibility, else ``None``): the chosen camera's ``visible`` fraction of the target's samples,
    its ``map_rank`` (0: the map's best direction), ``map_value``, ``candidates`` (directions at or
    above the minimum height) and ``order`` (their rank in the combined order)."""

    view: int
    reachable: bool
    camera: list[float] = field(default_factory=list)
    distance: float = float("nan")
    points: int = 0
    candidates: int = 0
    positives: int = 0
    chosen: bool = False
    score: float | None = None
    ms: dict[str, float] = field(default_factory=dict)
    step: str = ""
    registration: dict[str, Any] | None = None
    visibility: dict[str, Any] | None = None


@dataclass
class AttemptPlan:
    """An attempt's views and the grasp it chose (``grasp`` ``None``: none found)."""

    grasp: FloatArray | None
    view: View | None
    views: list[ViewRecord]
    fallback: list[int] = field(default_factory=list)
    ms: float = 0.0


class StrategyRunner:
    """What the views of an attempt share (:mod:`vpenv.clutter.steps` makes the views).

    Args:
        full: evaluator of view 1 (its detector samples ``first_samples``).
        near: evaluator of the later views (``target_samples``; its sampler generates view 3's
            candidates).
        box_map: the map that ranks smart views.
        params: :class:`StrategyParams`.
        belief: :class:`~vpenv.clutter.belief.BeliefParams` of the plannability checks.
    """

    def __init__(
        self,
        full: ViewEvaluator,
        near: ViewEvaluator,
        box_map: ViewpointMaps,
        params: StrategyParams | None = None,
        belief: BeliefParams | None = None,
    ) -> None:
        self.full, self.near = full, near
        self.box_map = box_map
        self.params = StrategyParams() if params is None else params
        self.belief = BeliefParams() if belief is None else belief
        self.hand = near.hand
