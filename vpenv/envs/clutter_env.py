"""``ViewpointGraspClutter-v0``: choose the wrist camera's next view of a target in a clutter pile,
or execute the grasp (the paper's robot experiment, Sec. VI, as a sequential decision problem).

One episode is one grasp attempt on the :class:`~vpenv.clutter.ClutterWorld` (a pile, the Panda
with its wrist camera and the round's kinematic/calibration error):

* ``reset(seed=...)`` draws a round ``r`` from the env's generator (or takes
  ``options={"round": r}``), pours that round's pile with that round's error
  (:meth:`ClutterConfig.pile_seed`, :func:`~vpenv.clutter.world.round_errors`: the pile and the
  error of round ``r`` of ``vpenv experiment clutter`` with the same config), takes view 1 and
  picks the target (:meth:`StrategyRunner.first_view`, :meth:`StrategyRunner.choose_target`, with
  ``default_rng([seed, r, 0])`` as the experiment's first attempt). No reachable view 1 or no
  target: round ``r + 1`` is poured, up to ``max_pours`` piles; then the episode has **no
  target**: every view is masked, ``info["no_target"]`` is true and the only legal action,
  execute, ends it with reward 0 and ``info["no_grasp"]``.
* Actions (``Discrete(K + 1)``): ``0..K-1`` take candidate view ``k`` of the current target:
  ``num_views`` Fibonacci-hemisphere directions (world frame) at ``standoff`` from its grasp
  centre, plus (``alignment=True``) the alignment view, last; the views the arm cannot reach (or
  whose camera is below ``min_camera_height``) are masked. ``K`` executes the current grasp.
  A masked or out-of-range action is a ``ValueError``.
* A view: the wrist camera renders (misregistered by the error model, :meth:`ClutterWorld.look`),
  the clouds of all views so far are concatenated (the fused cloud) and the ``near`` detector
  runs in the ``roi_radius`` ball around the target; the highest-scoring positive the executor can
  plan from the arm's pose (at most ``ik_checks`` asked) becomes the target, else the target
  stays. Reward ``-view_cost``; after ``max_views`` views the episode is truncated.
* Execute: :meth:`ClutterWorld.execute` plans and executes the grasp in physics, in the believed
  frame of the view at whose step it was chosen; reward 1 for a success, else 0; the episode
  terminates. ``info``: ``success``, ``failure`` (``"fk"``, ``"grasp"``, ``"other"`` or ``None``),
  ``attempt`` (the :class:`~vpenv.clutter.Attempt` less its wall time), ``no_grasp``.

Observation (:func:`vpenv.envs.clutter_views.make_observation_space`): the target's grasp centre
(world, m) and 6-D rotation, ``tanh(score / 10)`` of the current grasp, the candidate views'
directions in the target's grasp frame ``(3K,)``, ``action_mask`` ``(K + 1,)`` (execute last,
always 1 while the episode runs), ``views_chosen`` ``(K,)``, ``views_taken`` ``(1,)`` and, with
``include_depth``, a top-down depth image of the fused cloud around the target.

Options: the fields of :class:`~vpenv.envs.clutter_views.ClutterEnvOptions`, and (or a ready
``clutter=ClutterConfig``) those of :class:`~vpenv.clutter.ClutterConfig` and
:class:`~vpenv.clutter.StrategyParams`. Every draw of an episode comes from its round, so a seeded
episode repeats exactly; wall times are kept out of ``info`` (:attr:`last_timings`).
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from vpenv import geometry
from vpenv.clutter import ClutterConfig, ClutterSession
from vpenv.clutter.world import round_errors
from vpenv.envs.clutter_views import (
    ExecuteByDefault,
    TargetViews,
    attempt_info,
    fuse_clouds,
    height_image,
    make_observation_space,
    score_feature,
    split_options,
)
from vpenv.timing import ms_since

__all__ = ["ViewpointGraspClutterEnv"]


class ViewpointGraspClutterEnv(gym.Env):
    """Sequential viewpoint selection and grasp execution in clutter (module docstring).

    Args:
        clutter: a ready :class:`ClutterConfig` (else built from the keyword options).
        box_map: the map the ``1-2-3``/``1-2`` policies rank views with is the session's; pass
            one to skip loading the shipped maps.
        **kwargs: :class:`ClutterEnvOptions`, :class:`ClutterConfig` and :class:`StrategyParams` fields.
    """

    metadata = {"render_modes": []}

    def __init__(self, clutter: ClutterConfig | None = None, box_map=None, **kwargs: Any) -> None:
        super().__init__()
        self.world = None
        self.clutter, self.options, self.kwargs = split_options(clutter, kwargs)
        self.session = ClutterSession(self.clutter, box_map=box_map)
        self.runner = self.session.runner
        self.hand = self.runner.hand
        p = self.runner.params
        self.views = TargetViews(self.options, p.align_distances, p.min_camera_height, self.hand.hand_depth)
        self.num_candidates = self.views.count
        self.execute_action = self.num_candidates
        self.alignment_index = self.views.alignment_index
        self.max_views, self.view_cost = int(self.options.max_views), float(self.options.view_cost)
        self.action_space = ExecuteByDefault(self.num_candidates + 1)
        self.observation_space = make_observation_space(
            self.num_candidates, self.max_views, self.options.include_depth, self.options.depth_obs_size
        )
        self._c = self.clutter
        self.world = self.session.world(0)  # one world for every episode: each reset pours again
        self.last_timings: dict[str, float] = {}
        self._ep: dict[str, Any] | None = None

    # ------------------------------------------------------------------ properties
    @property
    def target_pose(self) -> NDArray[np.float64] | None:
        """The current target grasp (believed world frame), ``None`` without one."""
        grasp = self._episode()["grasp"]
        return None if grasp is None else grasp.copy()

    @property
    def fused_cloud(self):
        """The fused cloud of the episode's views (:class:`~vpenv.pointcloud.PointCloud`)."""
        views = self._episode()["views"]
        return fuse_clouds([v.cloud for v in views], views[-1].position if views else np.zeros(3))

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Pour a pile, take view 1, pick the target; ``(obs, info)`` (module docstring)."""
        super().reset(seed=seed)
        world = self._live_world()
        t0 = time.perf_counter()
        first = int(self.np_random.integers(2**31))
        if options and "round" in options:
            first = int(options["round"])
        self._ep = None
        view = grasp = None
        for pour in range(self.options.max_pours):
            r = first + pour
            world.errors = round_errors(self._c.error, self._c.seed, r)
            world.pour(self._c.pile_seed(r))
            rng = np.random.default_rng([self._c.seed, r, 0])
            view, record = self.runner.first_view(world, rng)
            if view is not None:
                grasp = self.runner.choose_target(world, view, record, rng)
                if grasp is not None:
                    break
        ep: dict[str, Any] = {"round": r, "pours": pour + 1, "views": [], "steps": 0, "over": False}
        ep.update(chosen=np.zeros(self.num_candidates, bool), grasp=grasp, grasp_view=view, score=None)
        if grasp is not None:
            ep["views"].append(view)
            ep["score"] = record.score
        self._ep = ep
        self._update_views()
        self.last_timings = {"reset": ms_since(t0)}
        info = {"round": r, "pours": ep["pours"], "no_target": grasp is None, "objects": len(world.objects)}
        info.update(self._step_info())
        return self._observation(), info

    def step(self, action: Any):
        """Take candidate view ``action`` or execute (``action == K``); module docstring."""
        ep = self._episode()
        if ep["over"]:
            raise RuntimeError("the episode is over; call reset()")
        index = self._check_action(action)
        t0 = time.perf_counter()
        if index == self.execute_action:
            reward, info = self._execute()
            ep["over"] = True
            self.last_timings = {"execute": ms_since(t0)}
            return self._observation(), reward, True, False, info
        updated = self._take_view(index)
        ep["steps"] += 1
        truncated = ep["steps"] >= self.max_views
        ep["over"] = truncated
        self.last_timings = {"view": ms_since(t0)}
        info = {"view": index, "grasp_updated": updated, **self._step_info()}
        return self._observation(), -self.view_cost, False, truncated, info

    def action_masks(self) -> NDArray[np.bool_]:
        """``(K + 1,)`` legal actions (for sb3-contrib's MaskablePPO); none once the episode is over."""
        ep = self._episode()
        if ep["over"]:
            return np.zeros(self.num_candidates + 1, bool)
        return np.append(ep["mask"], True)

    def close(self) -> None:
        """Release the world's PyBullet connections; safe to call more than once."""
        world, self.world = getattr(self, "world", None), None
        if world is not None:
            world.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown
            pass

    # ------------------------------------------------------------------ internals
    def _live_world(self):
        if self.world is None:
            raise RuntimeError("the environment is closed")
        return self.world

    def _episode(self) -> dict[str, Any]:
        self._live_world()
        if self._ep is None:
            raise RuntimeError("call reset() before step() or action_masks()")
        return self._ep

    def _check_action(self, action: Any) -> int:
        value = np.asarray(action)
        if value.size != 1 or not np.issubdtype(value.dtype, np.integer):
            raise ValueError(f"an action is one integer in [0, {self.execute_action}], got {action!r}")
        index = int(value.reshape(()))
        if not 0 <= index <= self.execute_action:
            raise ValueError(
                f"action {index} is out of range [0, {self.execute_action}]: 0..{self.execute_action - 1} take a "
                f"candidate view, {self.execute_action} executes the grasp"
            )
        if index < self.execute_action and not self._ep["mask"][index]:
            legal = np.flatnonzero(self.action_masks()).tolist()
            raise ValueError(f"view {index} is masked (the arm cannot take it); legal actions now: {legal}")
        return index

    def _update_views(self) -> None:
        ep = self._ep
        if ep["grasp"] is None:
            ep["positions"], ep["mask"] = np.zeros((self.num_candidates, 3)), np.zeros(self.num_candidates, bool)
            ep["joints"] = [None] * self.num_candidates
            return
        ep["positions"], ep["mask"], ep["joints"] = self.views.reach(self.world, ep["grasp"])

    def _take_view(self, index: int) -> bool:
        """Look from candidate ``index``, detect on the fused cloud; whether the grasp changed."""
        ep, p = self._ep, self.runner.params
        rng = np.random.default_rng([self._c.seed, ep["round"], 0, 1 + ep["steps"]])
        centre = geometry.grasp_centre(ep["grasp"], self.hand.hand_depth)
        view = self.world.look(ep["joints"][index], rng, centre, self.options.fuse_radius)
        ep["views"].append(view)
        ep["chosen"][index] = True
        cloud = fuse_clouds([v.cloud for v in ep["views"]], view.position)
        detection, _ = self.runner.near.detect(cloud, rng, centre, p.roi_radius)
        positives = detection.candidates.subset(detection.positives)
        i = self.runner.first_plannable(self.world, view, positives, np.argsort(-positives.scores, kind="stable"))
        updated = i is not None
        if updated:
            ep["grasp"], ep["grasp_view"], ep["score"] = positives.poses[i].copy(), view, float(positives.scores[i])
        self._update_views()
        return updated

    def _execute(self) -> tuple[float, dict[str, Any]]:
        ep = self._ep
        info: dict[str, Any] = {"view": None, "grasp_updated": False, **self._step_info()}
        if ep["grasp"] is None:
            info.update(success=False, failure=None, attempt=None, no_grasp=True)
            return 0.0, info
        attempt = self.world.execute(ep["grasp"], ep["grasp_view"])
        info.update(success=bool(attempt.success), failure=attempt.failure, attempt=attempt_info(attempt))
        info["no_grasp"] = False
        return (1.0 if attempt.success else 0.0), info

    def _step_info(self) -> dict[str, Any]:
        ep = self._ep
        return {
            "views_taken": int(ep["steps"]),
            "action_mask": np.append(ep["mask"], True),
            "grasp_score": ep["score"],
            "success": False,
            "failure": None,
            "attempt": None,
            "no_grasp": False,
        }

    def _observation(self) -> dict[str, NDArray]:
        ep = self._ep
        grasp = ep["grasp"]
        if grasp is None:
            centre, rotation = self.world.pile_centre(), np.eye(3)
            directions = np.zeros((self.num_candidates, 3))
        else:
            centre, rotation = geometry.grasp_centre(grasp, self.hand.hand_depth), grasp[:3, :3]
            directions = self.views.in_grasp_frame(grasp, ep["positions"])
        mask = self.action_masks()
        obs = {
            "target_position": np.clip(centre, -1.0, 1.0).astype(np.float32),
            "target_rotation": np.clip(geometry.rotation_to_6d(rotation), -1.0, 1.0).astype(np.float32),
            "grasp_score": np.array([score_feature(ep["score"]) if grasp is not None else -1.0], np.float32),
            "view_directions": np.clip(directions, -1.0, 1.0).astype(np.float32).reshape(-1),
            "action_mask": mask.astype(np.float32),
            "views_chosen": ep["chosen"].astype(np.float32),
            "views_taken": np.array([ep["steps"]], np.float32),
        }
        if self.options.include_depth:
            points = np.concatenate([v.cloud.points for v in ep["views"]]) if ep["views"] else np.zeros((0, 3))
            radius = self.runner.params.roi_radius
            obs["depth"] = height_image(points, centre, radius, int(self.options.depth_obs_size))
        return obs
