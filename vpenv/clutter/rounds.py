"""Clutter-clearing rounds (paper Sec. VI): pour a pile, grasp until it is cleared or stuck.

:class:`ClutterConfig` holds everything a round depends on (the robot too: ``"panda"`` or
``"floating"``); :class:`ClutterSession` builds what is shared by the rounds of one process (the
two view evaluators with the robot's hand, the box map of their detector: :func:`clutter_box_map`,
the pile's object pool) and :meth:`ClutterSession.run_round` plays one round:

* the pile: ``num_objects`` of the ``pool_size`` pool, poured with the round's seed
  (``SeedSequence([seed, round]).generate_state(1)[0]``), the same for every strategy;
* the error: :class:`~vpenv.robot.ErrorModel` ``(error, seed).round(round)``, the same for
  every strategy (a paired design);
* attempt ``k`` draws from ``default_rng([seed, round, k])``: the first attempt of a round is
  the same for every strategy up to the views that differ;
* the attempts are played by a :class:`RoundPlayer`: the experiment's is the env's
  (:func:`vpenv.experiments.clutter_rounds.run_round`: each attempt one episode of
  ``ViewpointGraspClutter-v0`` on the round's pile, with the strategy's policy);
* the round ends when the pile is cleared, when the same failure type happens on the same
  object ``max_same_failures`` (3) times in a row, when ``max_empty`` (3) attempts in a row find
  no grasp, or after ``max_attempts`` grasps (default ``3 * num_objects``); with
  ``max_failures_in_row`` set (the VGN/GIGA protocol: 2), also after that many failed grasps in a
  row, whatever their types and objects (an attempt that finds no grasp neither breaks nor
  extends the run).

Every attempt is recorded (:func:`attempt_record`): strategy, round, index, outcome, failure
type, the views and their timings. Only attempts that executed a grasp count in Table II.
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from vpenv.clutter.steps import parse_strategy
from vpenv.clutter.strategy import StrategyParams, StrategyRunner
from vpenv.clutter.world import ClutterWorld, round_errors
from vpenv.grasp.resolve import DetectorSettings
from vpenv.perception.config import PerceptionConfig
from vpenv.perception.evaluator import ViewEvaluator
from vpenv.robot import ERROR_PRESETS, robot_hand
from vpenv.sim.pile import LAYOUTS, PileParams, fitting_pool, pile_pool

if TYPE_CHECKING:
    from vpenv.maps.maps import ViewpointMaps


@dataclass(frozen=True)
class ClutterConfig:
    """One clutter experiment's settings (module docstring).

    Attributes:
        num_objects, pool_size, objects, split, layout: the piles. ``objects`` ``None`` (default):
            :func:`vpenv.sim.pile.fitting_pool` of ``fit_width``, objects the Panda can grasp
            however they land (10 boxes, 10 cylinders of another generator seed, never in any
            classifier's data; 5 pybullet meshes of the training split, two of which,
            random_014 and random_074, the GPD-hand classifier saw in training, and none of which
            the Panda-hand one saw); ``"default"``: the pile's default mix
            (10 boxes, 10 cylinders, 5 pybullet meshes of ``split``, boxes up to 12 cm wide);
            else an object-set spec of ``split``.
        fit_width: the widest middle extent of the fitting pool (m; at most the hand's opening,
            the Panda's 0.08).
        error: the kinematic/calibration error preset (:data:`vpenv.robot.ERROR_PRESETS`).
        noise: the wrist camera's depth noise model.
        detector: the detector's name (built with the robot's hand).
        seed: seeds the piles, errors and attempts.
        max_attempts: grasps per round at most (``None``: ``3 * num_objects``).
        max_same_failures, max_empty: the stop rules.
        strategy: :class:`StrategyParams`.
        max_failures_in_row: end a round after this many failed grasps in a row (any type, any
            object; ``None``: no such rule). The VGN/GIGA clutter-removal protocol uses 2.
        robot: ``"panda"`` (the arm beside the table), ``"floating"`` (the floating Panda hand:
            every view and grasp above the table reachable, the VGN/GIGA setting) or
            ``"module:factory"`` (:func:`vpenv.robot.make_robot`).
        classifier: the ``gpd`` detector's weights: a weights file or a shipped name
            (:func:`vpenv.grasp.resolve.resolve_classifier`); ``None`` (default): the shipped
            default. Weights that record their hand must be the robot's hand's.
        box_map: the maps file (``.npz``, :meth:`vpenv.maps.ViewpointMaps.save`) the smart view
            ranks with; ``None`` (default): the box map paired with the ``gpd`` detector's weights
            (:func:`vpenv.maps.defaults.default_box_map_for`: the shipped one for the shipped
            weights; weights of another hand need a map of their own). See :func:`clutter_box_map`.
    """

    num_objects: int = 10
    pool_size: int = 25
    objects: str | None = None
    split: str = "test"
    layout: str = "pile"
    fit_width: float = 0.07
    error: str = "medium"
    noise: str = "none"
    detector: str = "gpd"
    seed: int = 0
    max_attempts: int | None = None
    max_same_failures: int = 3
    max_empty: int = 3
    strategy: StrategyParams = field(default_factory=StrategyParams)
    max_failures_in_row: int | None = None
    robot: str = "panda"
    classifier: str | None = None
    box_map: str | None = None

    def __post_init__(self) -> None:
        if isinstance(self.box_map, os.PathLike):
            object.__setattr__(self, "box_map", os.fspath(self.box_map))
        if self.error not in ERROR_PRESETS:
            raise ValueError(f"unknown error preset {self.error!r}; choose from {sorted(ERROR_PRESETS)}")
        if self.layout not in LAYOUTS:
            raise ValueError(f"layout must be one of {LAYOUTS}, got {self.layout!r}")
        for name in ("num_objects", "pool_size", "max_same_failures", "max_empty"):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not isinstance(self.robot, str):
            raise ValueError(f"robot must be a robot's name or 'module:factory', got {self.robot!r}")
        opening = robot_hand(self.robot).max_aperture  # ValueError for an unknown robot
        if not (np.isfinite(self.fit_width) and 0 < self.fit_width <= opening):
            raise ValueError(f"fit_width must be in (0, {opening}] m, got {self.fit_width!r}")
        if self.num_objects > self.pool_size:
            raise ValueError(f"a pile of {self.num_objects} objects needs a pool of at least that many")
        if self.max_attempts is not None and (int(self.max_attempts) != self.max_attempts or self.max_attempts < 1):
            raise ValueError(f"max_attempts must be a positive integer or None, got {self.max_attempts!r}")
        n = self.max_failures_in_row
        if n is not None and (isinstance(n, bool) or int(n) != n or n < 1):
            raise ValueError(f"max_failures_in_row must be a positive integer or None, got {n!r}")
        if self.classifier is not None and (not isinstance(self.classifier, str) or not self.classifier):
            raise ValueError(f"classifier must be a weights file, a shipped name or None, got {self.classifier!r}")
        if self.box_map is not None and (not isinstance(self.box_map, str) or not self.box_map):
            raise ValueError(f"box_map must be a maps file (.npz) or None, got {self.box_map!r}")

    @property
    def attempts_cap(self) -> int:
        return 3 * self.num_objects if self.max_attempts is None else int(self.max_attempts)

    def pile_seed(self, round_index: int) -> int:
        return int(np.random.SeedSequence([self.seed, int(round_index)]).generate_state(1)[0])

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["strategy"] = self.strategy.to_dict()
        return d


def make_pool(config: ClutterConfig) -> list:
    """The pile's object pool that ``config`` names (see :class:`ClutterConfig`)."""
    if config.objects is None:
        return fitting_pool(config.fit_width, config.pool_size)
    spec = None if config.objects == "default" else config.objects
    return pile_pool(spec, config.pool_size, config.split, config.seed)


def _evaluator(config: ClutterConfig, samples: int) -> ViewEvaluator:
    settings = DetectorSettings(
        name=config.detector, num_samples=samples, hand=robot_hand(config.robot), classifier=config.classifier
    )
    return ViewEvaluator(PerceptionConfig(noise=config.noise, roi_radius=config.strategy.roi_radius, detector=settings))


def clutter_box_map(config: ClutterConfig) -> ViewpointMaps:
    """The map the smart view of ``config``'s rounds ranks with: the file ``config.box_map``
    (:func:`vpenv.maps.defaults.load_box_map`: refused when built for another hand than the
    ``gpd`` detector's weights; any map for another detector), else the box map paired with
    those weights (:func:`vpenv.maps.defaults.default_box_map_for`; other detectors: the shipped
    box map).

    Raises:
        ValueError: one line: a missing or unreadable file, a map of another hand, weights of
            another hand without a map of their own (it names ``--box-map``).
    """
    from vpenv.maps.defaults import default_box_map_for, load_box_map

    gpd = config.detector == "gpd"
    if config.box_map is not None:
        return load_box_map(config.box_map, config.classifier, check_hand=gpd)
    return default_box_map_for(config.classifier if gpd else None)


class ClutterSession:
    """What the rounds of one process share (module docstring): the evaluators, the box map,
    the pile's pool; :meth:`run_round` plays a round with a player (the env's:
    :func:`vpenv.experiments.clutter_rounds.run_round`).

    Args:
        config: the experiment's settings.
        box_map: a ready map for the smart view instead of the config's (:func:`clutter_box_map`);
            not together with ``config.box_map``.

    Attributes:
        player: the default player of :meth:`run_round` (``None``: none set).
    """

    def __init__(self, config: ClutterConfig, box_map: ViewpointMaps | None = None) -> None:
        if box_map is not None and config.box_map is not None:
            raise ValueError(f"give the box map either as box_map= or as the config's box_map={config.box_map!r}")
        self.config = config
        chosen = clutter_box_map(config) if box_map is None else box_map  # before the detectors: fails fast
        full = _evaluator(config, config.strategy.first_samples)
        near = _evaluator(config, config.strategy.target_samples)
        self.runner = StrategyRunner(full, near, chosen, config.strategy)
        self.pool = make_pool(config)
        self.pile_params = PileParams(num_objects=config.num_objects, layout=config.layout)
        self.player: RoundPlayer | None = None

    def world(self, round_index: int) -> ClutterWorld:
        """Round ``round_index``'s world, its pile poured (the caller closes it)."""
        c = self.config
        world = ClutterWorld(
            self.pool, self.pile_params, round_errors(c.error, c.seed, round_index), self.runner.near.camera, c.robot
        )
        try:
            world.pour(c.pile_seed(round_index))
        except BaseException:
            world.close()
            raise
        return world

    def run_round(
        self, strategy: str, round_index: int, progress=None, player: RoundPlayer | None = None
    ) -> dict[str, Any]:
        """Play round ``round_index`` with ``strategy`` (:func:`~vpenv.clutter.steps.strategy_steps`)
        and ``player`` (default :attr:`player`); the round's record (module docstring).
        ``progress(attempt_record)`` is called after every attempt."""
        parse_strategy(strategy)
        player = self.player if player is None else player
        if player is None:
            raise ValueError("no player: use vpenv.experiments.clutter_rounds.run_round (the env's episodes)")
        c = self.config
        t0 = time.perf_counter()
        attempts: list[dict] = []
        with player.open_round(self, strategy, round_index) as world:
            drawn = len(world.pile.round.drawn)
            poured = len(world.objects)
            streak: tuple[str, str, int] = ("", "", 0)
            empty = 0
            failures_in_row = 0
            stop = "cleared"
            index = 0
            while True:
                if not world.objects:
                    stop = "cleared"
                    break
                executed = sum(1 for a in attempts if a["executed"])
                if executed >= c.attempts_cap:
                    stop = "max_attempts"
                    break
                rng = np.random.default_rng([c.seed, int(round_index), index])
                before = len(world.objects)
                plan, attempt = player.attempt(world, strategy, rng)
                record = attempt_record(strategy, round_index, index, plan, attempt, before)
                attempts.append(record)
                index += 1
                if progress is not None:
                    progress(record)
                if attempt is None:
                    empty += 1
                    if empty >= c.max_empty:
                        stop = "no_grasp"
                        break
                    continue
                empty = 0
                if attempt.success:
                    streak = ("", "", 0)
                    failures_in_row = 0
                    continue
                key = (attempt.failure or "", attempt.object)
                streak = (*key, streak[2] + 1) if streak[:2] == key else (*key, 1)
                if streak[2] >= c.max_same_failures:
                    stop = "same_failure"
                    break
                failures_in_row += 1
                if c.max_failures_in_row is not None and failures_in_row >= c.max_failures_in_row:
                    stop = "failures_in_row"
                    break
            pile = world.pile.round
            summary = {
                "strategy": strategy,
                "round": int(round_index),
                "pile_seed": c.pile_seed(round_index),
                "drawn": drawn,
                "poured": poured,
                "left_out": list(pile.removed),
                "grasped": list(pile.grasped),
                "lost": list(pile.lost),
                "remaining": len(world.objects),
                "stop": stop,
                "errors": {
                    "preset": world.errors.preset,
                    "joint_bias": world.errors.joint_bias.tolist(),
                    "mount_error": world.errors.mount_error.tolist(),
                },
                "seconds": time.perf_counter() - t0,
                "attempts": attempts,
            }
        return summary


class RoundPlayer(Protocol):
    """Plays the attempts of a round for :meth:`ClutterSession.run_round`.

    ``open_round(session, strategy, round_index)``: a context manager giving the round's
    :class:`ClutterWorld`, its pile poured; ``attempt(world, strategy, rng)``: one attempt,
    ``(AttemptPlan, Attempt or None)`` (``None``: no grasp found)."""

    def open_round(self, session: ClutterSession, strategy: str, round_index: int) -> Any: ...

    def attempt(self, world: ClutterWorld, strategy: str, rng: np.random.Generator) -> tuple[Any, Any]: ...


def attempt_record(strategy: str, round_index: int, index: int, plan, attempt, objects_before: int) -> dict[str, Any]:
    """One attempt as plain JSON-able data.

    Keys: ``strategy``, ``round``, ``index`` (the attempt's number in the round), ``objects`` (on
    the table before it), ``executed``, ``fallback`` (views that kept the grasp planned so far),
    ``views`` (each view's :class:`~vpenv.clutter.strategy.ViewRecord` plus ``height``: its
    believed camera position's height over the table top, m; ``None`` when not reached),
    ``plan_ms``; from the plan: ``grasp_view`` (the view whose grasp was executed), ``grasp_score``
    (the detector's score of that grasp; ``None`` when view 3 chose an unscored candidate),
    ``replaced_score`` (view 3 chose the grasp: the score of the grasp before it), ``view3``
    (``"registered"``: the alignment view moved the grasp by its registration, the score kept;
    ``"replaced"``: view 3 took another grasp, e.g. the paper's closest candidate; ``"kept"``: the
    grasp planned so far; ``None`` without view 3 or without a grasp), ``camera_pose`` (the believed pose of
    the camera of ``grasp_view``, row-major 4x4) and ``grasp_pose`` (the executed grasp in that
    view's believed frame); then the :class:`~vpenv.clutter.world.Attempt` fields, ``no_grasp``,
    ``grasp_ms`` and, for an executed grasp that is false on the meshes (``intended_true``
    false), ``false_reason``: ``"no_single_object"`` (no object, or several, between the fingers)
    or ``"object_between"`` (one object between the fingers, but the table, a collision or the
    contacts make it false).
    """
    views = []
    for v in plan.views:
        row = asdict(v)
        camera = row.get("camera") or []
        row["height"] = float(camera[2]) if len(camera) == 3 else None
        views.append(row)
    chosen = [v for v in plan.views if v.chosen]
    grasp_view = int(chosen[-1].view) if chosen and plan.grasp is not None else None
    scored = [v for v in chosen if v.score is not None]
    numbers = [int(v.view) for v in plan.views]
    record: dict[str, Any] = {
        "strategy": strategy,
        "round": int(round_index),
        "index": int(index),
        "objects": int(objects_before),
        "executed": attempt is not None,
        "fallback": list(plan.fallback),
        "views": views,
        "plan_ms": float(plan.ms),
        "grasp_view": grasp_view,
        "grasp_score": float(chosen[-1].score) if grasp_view is not None and chosen[-1].score is not None else None,
        "replaced_score": float(scored[-1].score) if grasp_view == 3 and scored else None,
        "view3": None if 3 not in numbers or grasp_view is None else _view3(chosen[-1]) if grasp_view == 3 else "kept",
        "camera_pose": _matrix(plan.view.believed) if grasp_view is not None and plan.view is not None else None,
        "grasp_pose": _matrix(plan.grasp) if grasp_view is not None else None,
    }
    if attempt is None:
        record.update(success=False, failure=None, no_grasp=True)
        return record
    record.update(asdict(attempt))
    record["no_grasp"] = False
    record["grasp_ms"] = float(attempt.seconds * 1e3)
    if not attempt.intended_true:
        record["false_reason"] = "object_between" if attempt.object else "no_single_object"
    return record


def _view3(record: Any) -> str:
    """``"registered"`` when view record ``record`` (a view 3 that chose the grasp) applied its
    registration, else ``"replaced"``."""
    registration = getattr(record, "registration", None) or {}
    return "registered" if registration.get("outcome") == "applied" else "replaced"


def _matrix(value) -> list[float]:
    """A 4x4 pose as 16 row-major floats."""
    return [float(x) for x in np.asarray(value, dtype=np.float64).reshape(16)]
