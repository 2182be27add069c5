"""``ViewpointGraspClutter-v0``: choose the wrist camera's next view of a target in a clutter pile,
or execute the grasp (the paper's robot experiment, Sec. VI, as a sequential decision problem).

One episode is one grasp attempt on the :class:`~vpenv.clutter.ClutterWorld` (a pile, the Panda
with its wrist camera and the round's kinematic/calibration error). Every view is a step of
:mod:`vpenv.clutter.steps`, the very steps ``vpenv experiment clutter`` plays (its rounds are
episodes of this env: :mod:`vpenv.experiments.clutter_rounds`):

* ``reset(seed=...)`` draws a round ``r`` from the env's generator (or takes
  ``options={"round": r}``), builds that round's world and pours its pile with its error
  (:meth:`ClutterSession.world`: the pile and the error of round ``r`` of ``vpenv experiment
  clutter`` with the same config), and takes view 1 with the ``first`` step (the target), with
  ``default_rng([seed, r, 0])`` as the experiment's first attempt. No reachable view 1 or no
  target: round ``r + 1`` is poured, up to ``max_pours`` piles; then the episode has **no
  target**: every view is masked, ``info["no_target"]`` is true and the only legal action,
  execute, ends it with reward 0 and ``info["no_grasp"]``.
* ``reset(options={"round": r, "continue": True, "attempt": k})`` keeps the pile of round ``r``
  as the last episode left it (no pour: the next attempt of a round) and plans attempt ``k`` with
  ``default_rng([seed, r, k])`` (or ``options["rng"]``, a ready generator); without a target the
  episode is a no-target one at once (no other pile is poured). :meth:`begin_round` pours round
  ``r`` without planning.
* Actions (``Discrete(K + 1)``): ``0..K-1`` take candidate view ``k`` of the current target:
  ``num_views`` Fibonacci-hemisphere directions (world frame) at ``standoff`` from its grasp
  centre (:class:`~vpenv.clutter.steps.DirectionStep`: the points within ``fuse_radius`` kept,
  fused with the earlier views', the best-scoring plannable positive in the ``roi_radius``
  ball), then the registered ``steps`` (default ``smart``, ``alignment``: the paper's views 2
  and 3). A candidate whose step finds no camera pose the arm reaches is masked. ``K`` executes
  the current grasp. A masked or out-of-range action is a ``ValueError``.
* A view: the step looks (misregistered by the error model, :meth:`ClutterWorld.look`) and
  chooses on what it keeps; a view that finds nothing keeps the target. Reward ``-view_cost``;
  after ``max_views`` views the episode is truncated.
* Execute: :meth:`ClutterWorld.execute` executes the grasp in physics, in the believed frame of
  the view whose step chose it; reward 1 for a success, else 0; the episode terminates.
  ``info``: ``success``, ``failure`` (``"fk"``, ``"grasp"``, ``"other"`` or ``None``),
  ``attempt`` (the :class:`~vpenv.clutter.Attempt` less its wall time), ``no_grasp``;
  :attr:`last_plan` / :attr:`last_attempt` hold the episode's plan and attempt.

Observation (:func:`vpenv.envs.clutter_views.make_observation_space`): the target's grasp centre
(world, m) and 6-D rotation, ``tanh(score / 10)`` of the current grasp, the candidate views'
directions in the target's grasp frame ``(3K,)`` (zero for a masked step), ``action_mask``
``(K + 1,)`` (execute last, always 1 while the episode runs), ``views_chosen`` ``(K,)``,
``views_taken`` ``(1,)`` and, with ``include_depth``, a top-down depth image of the fused cloud
around the target.

Options: the fields of :class:`~vpenv.envs.clutter_views.ClutterEnvOptions`, and (or a ready
``clutter=ClutterConfig``) those of :class:`~vpenv.clutter.ClutterConfig` and
:class:`~vpenv.clutter.StrategyParams`; ``registry`` (a mapping of step names, default
:data:`~vpenv.clutter.steps.DEFAULT_STEPS`) and ``session`` (a ready
:class:`~vpenv.clutter.ClutterSession` of the same config) are keyword arguments. Every draw of
an episode comes from its round and attempt, so a seeded episode repeats exactly; wall times are
kept out of ``info`` (:attr:`last_timings`).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from vpenv import geometry
from vpenv.clutter import ClutterConfig, ClutterSession
from vpenv.clutter.steps import (
    DEFAULT_STEPS,
    AlignStep,
    AttemptState,
    DirectionParams,
    DirectionStep,
    Step,
    fuse_clouds,
)
from vpenv.envs.clutter_views import (
    ExecuteByDefault,
    attempt_info,
    height_image,
    make_observation_space,
    score_feature,
    split_options,
)
from vpenv.maps.maps import ViewpointMaps
from vpenv.timing import ms_since

if TYPE_CHECKING:
    from vpenv.clutter.strategy import AttemptPlan
    from vpenv.clutter.world import Attempt, ClutterWorld

__all__ = ["ViewpointGraspClutterEnv"]


class ViewpointGraspClutterEnv(gym.Env):
    """Sequential viewpoint selection and grasp execution in clutter (module docstring).

    Args:
        clutter: a ready :class:`ClutterConfig` (else built from the keyword options).
        box_map: the map the smart step ranks views with: a ready :class:`~vpenv.maps.ViewpointMaps`,
            or a maps file (the :class:`ClutterConfig` option ``box_map``); default: the box map of
            the detector's weights (:func:`vpenv.clutter.rounds.clutter_box_map`).
        session: a ready :class:`ClutterSession` of ``clutter`` (its evaluators and pool are shared).
        registry: the step registry (default :data:`~vpenv.clutter.steps.DEFAULT_STEPS`).
        **kwargs: :class:`ClutterEnvOptions`, :class:`ClutterConfig` and :class:`StrategyParams` fields.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        clutter: ClutterConfig | None = None,
        box_map: ViewpointMaps | str | os.PathLike | None = None,
        session: ClutterSession | None = None,
        registry: Mapping[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__()
        if isinstance(box_map, (str, os.PathLike)):  # a maps file: the clutter config's option
            kwargs["box_map"], box_map = os.fspath(box_map), None
        self.world: ClutterWorld | None = None
        self.clutter, self.options, self.kwargs = split_options(clutter, kwargs)
        if session is not None and session.config != self.clutter:
            raise ValueError("session= must be a session of the env's clutter config")
        self.session = ClutterSession(self.clutter, box_map=box_map) if session is None else session
        self.runner = self.session.runner
        self.hand = self.runner.hand
        self.registry = DEFAULT_STEPS if registry is None else registry
        p, o = self.runner.params, self.options
        for name in (*o.steps, o.first):
            if name not in self.registry:
                raise ValueError(f"unknown step {name!r}; registered: {', '.join(self.registry)}")
        self.first_step: Step = self.registry[o.first](p)
        if not self.first_step.first:
            raise ValueError(f"first={o.first!r} is not a first-view step")
        directions = (
            geometry.fibonacci_hemisphere(int(o.num_views), math.radians(o.min_elevation_deg))
            if o.num_views
            else np.zeros((0, 3))
        )
        self.candidates: list[Step] = [
            DirectionStep(
                f"direction:{i}",
                DirectionParams(tuple(d), o.standoff, o.fuse_radius, p.roi_radius, p.ik_checks, p.min_camera_height),
            )
            for i, d in enumerate(directions[: int(o.num_views)])
        ]
        self.candidates += [self.registry[name](p) for name in o.steps]
        if any(step.first for step in self.candidates):
            raise ValueError(f"steps={o.steps!r}: a first-view step cannot be a later view")
        self.candidate_names = [step.name for step in self.candidates]
        self.num_candidates = len(self.candidates)
        self.execute_action = self.num_candidates
        aligned = [i for i, s in enumerate(self.candidates) if type(s) is AlignStep]
        self.alignment_index = aligned[0] if aligned else None
        self.max_views, self.view_cost = int(o.max_views), float(o.view_cost)
        self.action_space = ExecuteByDefault(self.num_candidates + 1)
        self.observation_space = make_observation_space(
            self.num_candidates, self.max_views, o.include_depth, o.depth_obs_size
        )
        self._c = self.clutter
        self._round: int | None = None
        self.last_timings: dict[str, float] = {}
        self.last_plan: AttemptPlan | None = None
        self.last_attempt: Attempt | None = None
        self._ep: dict[str, Any] | None = None
        self._closed = False

    # ------------------------------------------------------------------ properties
    def step_index(self, name: str) -> int:
        """The action of the candidate step ``name``."""
        if name not in self.candidate_names:
            raise ValueError(f"step {name!r} is no candidate of this env; candidates: {self.candidate_names}")
        return self.candidate_names.index(name)

    @property
    def target_pose(self) -> NDArray[np.float64] | None:
        """The current target grasp (believed world frame), ``None`` without one."""
        grasp = self._episode()["state"].grasp
        return None if grasp is None else grasp.copy()

    @property
    def fused_cloud(self):
        """The fused cloud of the episode's views (:class:`~vpenv.pointcloud.PointCloud`)."""
        views = self._episode()["state"].views
        return fuse_clouds([v.cloud for v in views], views[-1].position if views else np.zeros(3))

    # ------------------------------------------------------------------ gym API
    def begin_round(self, round_index: int):
        """Build round ``round_index``'s world and pour its pile (the previous world is closed);
        the world. The episodes of the round then reset with ``options={"continue": True}``."""
        if self._closed:
            raise RuntimeError("the environment is closed")
        self._ep = None
        old, self.world = self.world, None
        if old is not None:
            old.close()
        self.world = self.session.world(int(round_index))
        self._round = int(round_index)
        return self.world

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Pour a pile (or keep the round's), take view 1, pick the target; ``(obs, info)``
        (module docstring)."""
        super().reset(seed=seed)
        options = dict(options or {})
        t0 = time.perf_counter()
        first = int(self.np_random.integers(2**31))
        if "round" in options:
            first = int(options["round"])
        self._ep = None
        if options.get("continue"):
            if self.world is None or self._round != first:
                self.begin_round(first)
            attempt = int(options.get("attempt", 0))
            rng = options.get("rng")
            rng = np.random.default_rng([self._c.seed, first, attempt]) if rng is None else rng
            state = self._plan_first(rng)
            r, pours = first, 0
        else:
            for pour in range(self.options.max_pours):
                r = first + pour
                self.begin_round(r)
                state = self._plan_first(np.random.default_rng([self._c.seed, r, 0]))
                if state.grasp is not None:
                    break
            pours = pour + 1
        ep: dict[str, Any] = {"round": r, "pours": pours, "steps": 0, "over": False, "state": state}
        ep["chosen"] = np.zeros(self.num_candidates, bool)
        self._ep = ep
        self.last_plan, self.last_attempt = None, None
        self._update_views()
        self.last_timings = {"reset": ms_since(t0)}
        no_target = state.grasp is None
        assert self.world is not None  # begin_round built it
        info = {"round": r, "pours": pours, "no_target": no_target, "objects": len(self.world.objects)}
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
        updated = self.candidates[index].take(ep["state"], ep["looks"][index])
        ep["chosen"][index] = True
        self._update_views()
        ep["steps"] += 1
        truncated = ep["steps"] >= self.max_views
        ep["over"] = truncated
        if truncated:
            self.last_plan = ep["state"].plan()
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
        self._closed = True
        world, self.world = getattr(self, "world", None), None
        if world is not None:
            world.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown
            pass

    # ------------------------------------------------------------------ internals
    def _plan_first(self, rng: np.random.Generator) -> AttemptState:
        assert self.world is not None  # a round has begun
        state = AttemptState(self.world, self.runner, rng)
        self.first_step.take(state, self.first_step.where(state))
        return state

    def _episode(self) -> dict[str, Any]:
        if self._closed:
            raise RuntimeError("the environment is closed")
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
        if index < self.execute_action and not self._episode()["mask"][index]:
            legal = np.flatnonzero(self.action_masks()).tolist()
            raise ValueError(f"view {index} is masked (the arm cannot take it); legal actions now: {legal}")
        return index

    def _update_views(self) -> None:
        ep = self._episode()
        state = ep["state"]
        if state.grasp is None:
            ep["looks"] = [None] * self.num_candidates
        else:
            ep["looks"] = [step.where(state) for step in self.candidates]
        ep["mask"] = np.array([look is not None for look in ep["looks"]], dtype=np.bool_)

    def _execute(self) -> tuple[float, dict[str, Any]]:
        ep = self._episode()
        state = ep["state"]
        info: dict[str, Any] = {"view": None, "grasp_updated": False, **self._step_info()}
        self.last_plan = state.plan()
        if state.grasp is None:
            info.update(success=False, failure=None, attempt=None, no_grasp=True)
            return 0.0, info
        assert self.world is not None  # within a round
        attempt = self.world.execute(state.grasp, state.grasp_view)
        self.last_attempt = attempt
        info.update(success=bool(attempt.success), failure=attempt.failure, attempt=attempt_info(attempt))
        info["no_grasp"] = False
        return (1.0 if attempt.success else 0.0), info

    def _step_info(self) -> dict[str, Any]:
        ep = self._episode()
        return {
            "views_taken": int(ep["steps"]),
            "action_mask": np.append(ep["mask"], True),
            "grasp_score": ep["state"].score,
            "success": False,
            "failure": None,
            "attempt": None,
            "no_grasp": False,
        }

    def _directions(self, grasp: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(K, 3)`` unit directions from the target's grasp centre to the candidates' cameras in
        its grasp frame (zero for a candidate without a camera pose)."""
        out = np.zeros((self.num_candidates, 3))
        looks = self._episode()["looks"]
        centre = geometry.grasp_centre(grasp, self.hand.hand_depth)
        for i, step in enumerate(self.candidates):
            if isinstance(step, DirectionStep):
                position = centre + step.params.standoff * step.direction
            elif looks[i] is not None:
                position = looks[i].position
            else:
                continue
            out[i] = geometry.viewpoint_in_grasp_frame(grasp[None], position[None], self.hand.hand_depth)[0]
        return out

    def _observation(self) -> dict[str, NDArray]:
        ep = self._episode()
        state = ep["state"]
        grasp = state.grasp
        if grasp is None:
            assert self.world is not None  # within a round
            centre, rotation = self.world.pile_centre(), np.eye(3)
            directions = np.zeros((self.num_candidates, 3))
        else:
            centre, rotation = geometry.grasp_centre(grasp, self.hand.hand_depth), grasp[:3, :3]
            directions = self._directions(grasp)
        mask = self.action_masks()
        obs = {
            "target_position": np.clip(centre, -1.0, 1.0).astype(np.float32),
            "target_rotation": np.clip(geometry.rotation_to_6d(rotation), -1.0, 1.0).astype(np.float32),
            "grasp_score": np.array([score_feature(state.score) if grasp is not None else -1.0], np.float32),
            "view_directions": np.clip(directions, -1.0, 1.0).astype(np.float32).reshape(-1),
            "action_mask": mask.astype(np.float32),
            "views_chosen": ep["chosen"].astype(np.float32),
            "views_taken": np.array([ep["steps"]], np.float32),
        }
        if self.options.include_depth:
            points = state.seen
            radius = self.runner.params.roi_radius
            obs["depth"] = height_image(points, centre, radius, int(self.options.depth_obs_size))
        return obs
