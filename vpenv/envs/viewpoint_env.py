"""``ViewpointGrasp-v0``: choose where a wrist depth camera looks at a target grasp from.

One episode (docs/DESIGN.md section 8, docs/ARCHITECTURE.md "The environment contract"):
``reset`` places a seeded object and picks a target grasp (:mod:`vpenv.envs.targets`);
``step(view)`` puts the camera ``standoff`` metres from the target grasp centre along the view,
and the perception pipeline (:class:`vpenv.perception.ViewEvaluator`) renders, keeps the object's
points in the ``roi_radius`` ball, detects grasps in the target's neighbourhood, labels them
against the mesh and ranks them; the reward is their top-n accuracy
(:func:`vpenv.perception.topn_accuracy`). Options: :class:`vpenv.envs.config.ViewpointGraspConfig`.

Randomness: everything comes from ``self.np_random`` (seeded by ``reset(seed=...)``). At reset an
episode seed is drawn; a view's render noise and detector sampling use a generator seeded with
``(episode seed, view)``, so :meth:`evaluate_view` gives exactly what :meth:`step` would, in any
order, and outcomes are cached within the episode.

With ``robot="panda"`` the camera rides a Franka Panda's wrist and the views it cannot reach are
masked (:mod:`vpenv.envs.robot_views` gives the rules, also for an episode with no reachable view).
"""

from __future__ import annotations

import contextlib
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from vpenv import geometry
from vpenv.envs.actions import parse_continuous, parse_discrete
from vpenv.envs.config import ViewpointGraspConfig
from vpenv.envs.episode import Episode
from vpenv.envs.memory import release_free_memory
from vpenv.envs.observation import build_observation, depth_to_uint8, encode_shape, make_observation_space
from vpenv.envs.outcome import Timings, ViewOutcome
from vpenv.envs.pickling import RebuiltWhenUnpickled
from vpenv.envs.preload import preload
from vpenv.envs.rendering import HumanWindow, ObserverCamera, draw_episode
from vpenv.envs.robot_views import ARM_OBSERVER, WristArm
from vpenv.envs.targets import FirstViewTarget, GroundTruthTarget, TargetChoice, place_with_target
from vpenv.envs.views import CandidateViews
from vpenv.grasp.resolve import UNTRAINED
from vpenv.grasp.sampler import CandidateSampler, SamplerParams
from vpenv.perception import GroundTruthCache, ViewEvaluator
from vpenv.perception.cloud import scene_cloud
from vpenv.perception.true_pool import TruePools

if TYPE_CHECKING:
    from vpenv.sim import Scene

__all__ = ["UNTRAINED", "Timings", "ViewOutcome", "ViewpointGraspEnv"]


class ViewpointGraspEnv(RebuiltWhenUnpickled, gym.Env):
    """Viewpoint selection for grasp detection (Gualtieri & Platt, IROS 2017) as a bandit-like env.

    Keyword arguments are the fields of :class:`~vpenv.envs.config.ViewpointGraspConfig`; or
    pass a ready ``config``.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 2}

    def __init__(self, config: ViewpointGraspConfig | None = None, **kwargs: Any) -> None:
        super().__init__()
        self._scene: Scene | None = None
        if config is not None and kwargs:
            raise TypeError("give either config or keyword options, not both")
        self.config = config if config is not None else ViewpointGraspConfig.from_kwargs(**kwargs)
        self._build(self.config)
        self._ep: Episode | None = None

    def _build(self, cfg: ViewpointGraspConfig) -> None:
        from vpenv.objects import load_object_set
        from vpenv.sim import Scene

        custom = None if isinstance(cfg.detector, str) else cfg.detector
        self.evaluator = ViewEvaluator(cfg.perception(), detector=custom)
        self.detector, self.camera, self.hand = self.evaluator.detector, self.evaluator.camera, self.evaluator.hand
        self.intrinsics = self.camera.intrinsics
        if cfg.standoff < self.intrinsics.min_range:
            raise ValueError(
                f"standoff {cfg.standoff} m is inside the camera's minimum range {self.intrinsics.min_range} m"
            )
        if cfg.standoff > self.intrinsics.max_range:
            raise ValueError(
                f"standoff {cfg.standoff} m is beyond the camera's maximum range {self.intrinsics.max_range} m"
            )
        self.views = CandidateViews(
            int(cfg.num_views), float(cfg.standoff), float(cfg.min_elevation), float(cfg.min_camera_height)
        )
        self.models = load_object_set(cfg.object_set, split=cfg.split, seed=int(cfg.object_seed))
        if not self.models:
            hint = " (try split='all')" if cfg.split != "all" else ""
            raise ValueError(f"object set {cfg.object_set!r} has no {cfg.split} objects{hint}")
        self.n_top, self.max_views, self.render_mode = int(cfg.n_top), int(cfg.max_views), cfg.render_mode
        if cfg.target == "ground_truth":
            sampler = CandidateSampler(
                self.hand, SamplerParams(num_samples=int(cfg.target_samples), hand_axis=cfg.sampler)
            )
            pools = None if cfg.target_search == "per_reset" else TruePools(sampler, cfg.target_pool_samples)
            self.targets: GroundTruthTarget | FirstViewTarget = GroundTruthTarget(sampler, cfg.roi_radius, pools=pools)
        else:
            encode = self._encode_depth if cfg.include_depth else None
            reachable = None if cfg.robot is None else self._first_view_reachable
            self.targets = FirstViewTarget(self.evaluator, self.views, cfg.roi_radius, encode, reachable=reachable)
        self.ground_truths = GroundTruthCache(self.hand, cfg.gt_cache_size)
        view: dict[str, Any] = {} if cfg.robot is None else ARM_OBSERVER  # farther back to show the arm too
        self.observer = ObserverCamera(width=int(cfg.render_size[0]), height=int(cfg.render_size[1]), **view)
        shape_points = int(cfg.shape_points) if cfg.observation == "shape" else 0
        self.observation_space = make_observation_space(
            self.views.num_views, cfg.include_depth, cfg.depth_obs_size, shape_points
        )
        k = self.views.num_views
        self.action_space = spaces.Discrete(k) if cfg.action_type == "discrete" else spaces.Box(-1, 1, (2,), np.float32)
        self._scene = Scene(table=True)
        self._scene.show_table(False)  # wrist renders need no table (Scene.show_table)
        self.robot = None if cfg.robot is None else WristArm(self._scene, cfg.robot)  # envs.robot_views
        self._window = HumanWindow("ViewpointGrasp-v0")
        self._resets = 0
        self.objects_tried = 0  # objects the last reset placed before one offered a target

    # ------------------------------------------------------------------ properties
    @property
    def kwargs(self) -> dict[str, Any]:
        """The options (what pickling rebuilds the env from)."""
        return self.config.to_kwargs()

    @property
    def current_object_name(self) -> str | None:
        return None if self._ep is None else self._ep.placed.model.name

    @property
    def target_pose(self) -> NDArray[np.float64]:
        """The target grasp pose (world); raises before the first reset."""
        return self._episode().target.pose.copy()

    @property
    def target_centre(self) -> NDArray[np.float64]:
        return self._episode().centre.copy()

    @property
    def placed_object(self):
        """The :class:`~vpenv.sim.scene.PlacedObject` of this episode."""
        return self._episode().placed

    @property
    def scene(self):
        """The PyBullet scene (raises once closed)."""
        if self._scene is None:
            raise RuntimeError("the environment is closed")
        return self._scene

    def ground_truth(self):
        """Mesh ground truth of the placed object (:class:`~vpenv.grasp.ground_truth.MeshGroundTruth`)."""
        return self.ground_truths.get(self._episode().placed)

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Place a seeded object, pick the target grasp, return ``(obs, info)``."""
        super().reset(seed=seed)
        scene = self.scene
        self._ep = None
        self._resets += 1
        if self._resets % 8 == 0:  # keeps the resident set flat over long runs (see envs.memory)
            release_free_memory()
        rng = self.np_random
        placed, model_index, placement_seed, found, self.objects_tried = place_with_target(
            scene, self.models, self.targets, self.ground_truths, rng, self.config.object_set
        )
        self._start_episode(placed, model_index, placement_seed, int(rng.integers(2**63)), found)
        self._first_view_observations(found)
        return self._observation(), self._reset_info()

    def preload(self) -> int:
        """Build what the first episode on each object would (:mod:`vpenv.envs.preload`); the
        episodes do not change. Returns the number of objects loaded. Call it before ``reset``."""
        self._ep = None
        return preload(self)

    def rewind(self):
        """Start the current episode over (same object, target, observation and view outcomes,
        no view taken): a repeat of the last seeded ``reset`` without the target search."""
        ep = self._episode()
        ep.views_taken, ep.last = 0, None
        return self._observation(), self._reset_info()

    def step(self, action: Any):
        """Look from ``action``'s view; reward = top-n accuracy near the target (module doc)."""
        ep = self._episode()
        if ep.views_taken >= self.max_views:
            raise RuntimeError(f"the episode is over ({ep.views_taken} of max_views={self.max_views} views taken)")
        outcome = self._outcome(action)
        ep.views_taken += 1
        ep.last = outcome
        info = outcome.info(ep.mask, ep.placed.model.name)
        if self.render_mode == "human":
            self.render()
        return self._observation(), float(outcome.reward), ep.views_taken >= self.max_views, False, info

    def evaluate_view(self, action: Any) -> tuple[float, dict[str, Any]]:
        """``(reward, info)`` that ``step(action)`` would give now, without advancing the episode."""
        ep = self._episode()
        outcome = self._outcome(action)
        return float(outcome.reward), outcome.info(ep.mask, ep.placed.model.name)

    def action_masks(self) -> NDArray[np.bool_]:
        """``(K,)`` feasibility of the candidate views (for sb3-contrib's MaskablePPO)."""
        return self._episode().mask.copy()

    def render(self) -> NDArray[np.uint8] | None:  # type: ignore[override]  # gymnasium's RenderFrame is unbound
        """``rgb_array``: ``(H, W, 3)`` uint8 picture; ``human``: show it with matplotlib."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        ep = self._ep
        pose = None if ep is None else ep.target.pose
        positions = None if ep is None else self.views.camera_positions(ep.centre)[ep.mask]
        last = None if ep is None else ep.last
        arm = contextlib.nullcontext() if self.robot is None else self.robot.shown(getattr(last, "arm_joints", None))
        with arm:
            image = draw_episode(self.observer, self.scene, self.hand, self.intrinsics, pose, positions, last)
        if self.render_mode == "rgb_array":
            return image
        self._window.show(image)
        return None

    def close(self) -> None:
        """Release the PyBullet connection and any figure; safe to call more than once."""
        scene, self._scene = getattr(self, "_scene", None), None
        if scene is not None:
            scene.close()
        if hasattr(self, "_window"):
            self._window.close()
        if hasattr(self, "ground_truths"):
            self.ground_truths.clear()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown
            pass

    # ------------------------------------------------------------------ internals
    def _episode(self) -> Episode:
        if self._scene is None:
            raise RuntimeError("the environment is closed")
        if self._ep is None:
            raise RuntimeError("call reset() before step(), evaluate_view() or action_masks()")
        return self._ep

    def _start_episode(self, placed, model_index: int, placement_seed: int, seed: int, target: TargetChoice) -> None:
        pose = np.asarray(target.pose, dtype=np.float64).copy()
        target = TargetChoice(pose, target.label, first_view_position=target.first_view_position)
        centre = geometry.grasp_centre(pose, self.hand.hand_depth)
        mask, reach = self.views.feasible(centre), None
        if self.robot is not None:
            mask, reach = self.robot.views(self.views.camera_positions(centre), centre, mask)
        self._ep = Episode(placed, model_index, placement_seed, seed, target, centre, mask, reach=reach)

    def _first_view_observations(self, found: TargetChoice) -> None:
        """The first view's depth image (``include_depth``) and point set (``observation="shape"``).

        ``ground_truth`` targets: one render from a random feasible candidate view serves both.
        ``first_view`` targets: the depth image is the target protocol's own first view; the point
        set comes from a render at that camera position looking at the target's grasp centre
        (its own generator, ``(episode seed, 3)``).
        """
        cfg, ep = self.config, self._ep
        assert ep is not None  # called within an episode
        shape = cfg.observation == "shape"
        if not (cfg.include_depth or shape):
            return
        if found.first_view_position is None:  # ground-truth target
            image = self._first_view_image()
            if cfg.include_depth:
                ep.depth_obs = self._encode_depth(image.depth)
        else:
            ep.depth_obs = found.depth_obs if cfg.include_depth else None
            image = None
            if shape:
                rng = np.random.default_rng([ep.seed, 3])
                image = self.camera.render(self.scene, found.first_view_position, ep.centre, rng=rng)
        if shape:
            cloud = scene_cloud(image, self.scene, ep.centre, self.config.roi_radius)
            ep.shape_obs = encode_shape(
                cloud.points, ep.target.pose, ep.centre, self.config.roi_radius, int(cfg.shape_points)
            )

    def _first_view_image(self):
        """Depth image from a random feasible candidate view of the target (ground-truth mode)."""
        ep = self._ep
        assert ep is not None  # called within an episode
        rng = np.random.default_rng([ep.seed, 2])
        index = int(rng.choice(np.flatnonzero(ep.mask if ep.mask.any() else self.views.feasible(ep.centre))))
        position = self.views.camera_positions(ep.centre)[index]
        with self.scene.table_shown():
            image = self.camera.render(self.scene, position, ep.centre, rng=rng)
        ep.target.first_view_position = position
        return image

    def _first_view_reachable(self, position, look) -> bool:
        """The wrist camera can take the first view (``robot="panda"``)."""
        assert self.robot is not None  # asked only with an arm
        return self.robot.views(np.asarray(position)[None], np.asarray(look), np.ones(1, bool))[0][0]

    def _encode_depth(self, depth: NDArray) -> NDArray[np.uint8]:
        s = self.views.standoff
        near = max(self.intrinsics.min_range, s - 0.15)
        return depth_to_uint8(depth, self.config.depth_obs_size, near, s + 0.15)

    def _outcome(self, action: Any) -> ViewOutcome:
        ep = self._ep
        assert ep is not None  # called within an episode
        if self.config.action_type == "discrete":
            key, direction, lifted = parse_discrete(action, self.views, ep.mask if ep.reach is None else None)
        else:
            key, direction, lifted = parse_continuous(action, self.views, ep.target.pose, ep.centre)
        cached = ep.outcomes.get(key)
        if cached is None:
            rng = np.random.default_rng([ep.seed, 0 if key[0] == "view" else 1, *key[1:]])
            position = ep.centre + self.views.standoff * direction
            if ep.reach is not None and not ep.mask[key[1]]:  # the arm cannot take this view
                cached = ViewOutcome.unreachable(position, ep.target.pose, self.hand.hand_depth)
            else:
                truth = self.ground_truths.get(ep.placed)
                view = self.evaluator.evaluate_target(self.scene, position, ep.target.pose, rng, truth)
                cached = ViewOutcome.from_view(view, ep.target.pose, self.hand.hand_depth, self.n_top, lifted)
                if ep.reach is not None:
                    cached.reachable, cached.arm_joints = True, ep.reach[key[1]].joints
            ep.outcomes[key] = cached
        return cached

    def _observation(self) -> dict[str, NDArray]:
        ep = self._ep
        assert ep is not None  # called within an episode
        frame_views = self.views.in_grasp_frame(ep.target.pose)
        return build_observation(
            ep.target.pose, ep.centre, ep.placed.model.category, frame_views, ep.mask, ep.depth_obs, ep.shape_obs
        )

    def _reset_info(self) -> dict[str, Any]:
        ep = self._ep
        assert ep is not None  # called within an episode
        model = ep.placed.model
        info = {"action_mask": ep.mask.copy(), "object": model.name, "category": model.category}
        info["target_is_true"] = ep.target.label
        if ep.reach is not None:  # with an arm
            info["no_feasible_view"], info["reachable_views"] = not ep.mask.any(), int(ep.mask.sum())
        return info
