"""Replay environment for fast RL training (docs/DESIGN.md section 8b).

An episode of ``ViewpointGrasp-v0`` is a contextual bandit: one observation, one choice among
``K`` views. A replay (:mod:`vpenv.envs.replay_data`; built by
:func:`vpenv.training.replay_build.collect_replay`, ``vpenv replay build``) holds, for live episodes
on *training* objects, the observation and the outcome of every one of the ``K`` views.
:class:`ReplayViewpointEnv` (``ViewpointGraspReplay-v0``) replays those episodes with the same
observation and action spaces at thousands of steps per second. Learned policies are evaluated on
live episodes of the test split, never on the replay.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from vpenv.envs.replay_data import DEFAULT_REPLAY, INFO_FIELDS, ReplayData


class ReplayViewpointEnv(gym.Env):
    """``ViewpointGraspReplay-v0``: replays recorded episodes with the live env's spaces.

    ``reset`` draws a stored episode (uniformly, from ``self.np_random``; or the one named by
    ``options={"episode": i}``), ``step(a)`` returns view ``a``'s recorded reward and ends the
    episode. ``info`` carries the recorded counts (``detections``, ``positives``,
    ``true_positives``, ``accuracy``, ``topn_accuracy``, ``is_success``, ``empty_view``,
    ``view_theta``, ``view_phi``), ``action_mask`` and ``episode_index``; the live env's
    ``ranked_scores``/``ranked_labels`` and ``timings`` are not recorded.

    Args:
        path: a replay ``.npz`` from ``vpenv replay build``. With neither ``path`` nor ``data``,
            the shipped training replay :data:`DEFAULT_REPLAY` is used.
        data: already loaded :class:`ReplayData` (instead of ``path``).
        episodes: optional indices of the stored episodes to use (e.g. a hold-out slice).
        masked_reward: what a masked (infeasible) view gives. ``None`` (default): a ValueError,
            as in the live env; a number: that reward, with ``info["masked"] = True`` (for
            algorithms that cannot mask, such as DQN's epsilon-greedy exploration).
        observation: ``None`` (default): the stored entries; ``"default"``: without the shape
            point sets (the same episodes for a policy of the default observation);
            ``"shape"``: the point sets must be stored (:meth:`ReplayData.with_observation`).
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        path: str | os.PathLike | None = None,
        data: ReplayData | None = None,
        episodes: Sequence[int] | None = None,
        masked_reward: float | None = None,
        render_mode: str | None = None,
        observation: str | None = None,
    ) -> None:
        if path is not None and data is not None:
            raise ValueError("ReplayViewpointEnv takes path= or data=, not both")
        if path is None and data is None:
            path = DEFAULT_REPLAY
        if render_mode is not None:
            raise ValueError(f"ReplayViewpointEnv does not render (render_mode={render_mode!r})")
        self.render_mode = None
        if data is None:
            assert path is not None  # the default replay when neither is given
            data = ReplayData.load(path)
        self.data = data.with_observation(observation)
        self.path = None if path is None else str(path)
        if episodes is None:
            self._episodes = np.arange(self.data.num_episodes)
        else:
            self._episodes = np.asarray(list(episodes), dtype=np.int64)
            if self._episodes.size == 0 or self._episodes.min() < 0 or self._episodes.max() >= self.data.num_episodes:
                raise ValueError(f"episodes must be non-empty indices in [0, {self.data.num_episodes})")
        self.masked_reward = None if masked_reward is None else float(masked_reward)
        self.num_views = self.data.num_views
        self.observation_space = self.data.observation_space()
        self.action_space = spaces.Discrete(self.num_views)
        self._index: int | None = None
        self._done = True

    @property
    def num_episodes(self) -> int:
        """Episodes this env draws from."""
        return int(self._episodes.size)

    def _observation(self, index: int) -> dict[str, NDArray]:
        return {key: np.array(value[index], copy=True) for key, value in self.data.observations.items()}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, NDArray], dict[str, Any]]:
        super().reset(seed=seed)
        if options and "episode" in options:
            index = int(options["episode"])
            if not 0 <= index < self.data.num_episodes:
                raise ValueError(f"episode {index} out of range [0, {self.data.num_episodes})")
        else:
            index = int(self._episodes[int(self.np_random.integers(self._episodes.size))])
        self._index, self._done = index, False
        mask = self.action_masks()
        return self._observation(index), {
            "episode_index": index,
            "episode_seed": int(self.data.episode_seeds[index]),
            "action_mask": mask,
        }

    def action_masks(self) -> NDArray[np.bool_]:
        """Feasible views of the current episode (sb3-contrib MaskablePPO)."""
        if self._index is None:
            raise RuntimeError("call reset() before action_masks()")
        return self.data.observations["action_mask"][self._index] > 0.5

    def _action_index(self, action: Any) -> int:
        value = np.asarray(action)
        if value.size != 1:
            raise ValueError(f"action must be one integer view index, got {action!r}")
        scalar = value.reshape(-1)[0]
        if not np.issubdtype(value.dtype, np.integer) and not (
            np.issubdtype(value.dtype, np.floating) and float(scalar).is_integer()
        ):
            raise ValueError(f"action must be one integer view index, got {action!r}")
        index = int(scalar)
        if not 0 <= index < self.num_views:
            raise ValueError(f"action {index} out of range [0, {self.num_views})")
        return index

    def evaluate_view(self, action: Any) -> tuple[float, dict[str, Any]]:
        """The recorded outcome of view ``action`` in the current episode (does not advance it)."""
        if self._index is None:
            raise RuntimeError("call reset() before evaluate_view()")
        view = self._action_index(action)
        row = self._index
        out = self.data.outcomes
        mask = self.action_masks()
        if not mask[view]:
            if self.masked_reward is None:
                raise ValueError(
                    f"action {view} is masked: view {view} is infeasible in this episode; use action_masks()"
                )
            reward = self.masked_reward
            info_masked: dict[str, Any] = {name: 0 for name in ("detections", "positives", "true_positives")}
            info_masked.update(accuracy=0.0, topn_accuracy=reward, is_success=bool(reward >= 0.5), empty_view=True)
            info_masked.update(
                view_theta=float(out["view_theta"][row, view]), view_phi=float(out["view_phi"][row, view])
            )
            info_masked.update(action_mask=mask, episode_index=row, masked=True)
            return reward, info_masked
        info: dict[str, Any] = {"masked": False}
        for name in INFO_FIELDS:
            value = out[name][row, view]
            info[name] = (
                bool(value)
                if out[name].dtype == np.bool_
                else (int(value) if np.issubdtype(out[name].dtype, np.integer) else float(value))
            )
        reward = float(out["reward"][row, view])
        info["topn_accuracy"] = reward
        info["action_mask"] = mask
        info["episode_index"] = row
        return reward, info

    def step(self, action: Any) -> tuple[dict[str, NDArray], float, bool, bool, dict[str, Any]]:
        if self._index is None or self._done:
            raise RuntimeError("call reset() before step(): a replay episode is one step")
        reward, info = self.evaluate_view(action)
        self._done = True
        return self._observation(self._index), reward, True, False, info


__all__ = ["ReplayViewpointEnv"]
