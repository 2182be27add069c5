"""Pickling ``ViewpointGrasp-v0``: an env travels as its options, its generator state and the
record of its current episode, and is rebuilt from them (a PyBullet scene cannot be pickled)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from vpenv.envs.config import ViewpointGraspConfig
    from vpenv.envs.episode import Episode


class RebuiltWhenUnpickled:
    """``__getstate__``/``__setstate__`` of :class:`~vpenv.envs.viewpoint_env.ViewpointGraspEnv`:
    unpickling builds a new env from the same options, restores the generator and re-places the
    episode's object (same model and placement seed), so the episode goes on exactly."""

    if TYPE_CHECKING:  # what the env defines (gymnasium.Env's generator fields included)
        config: ViewpointGraspConfig
        models: Any
        _ep: Episode | None
        _np_random: np.random.Generator | None
        _np_random_seed: int | None

        @property
        def kwargs(self) -> dict[str, Any]: ...

        @property
        def scene(self) -> Any: ...

        def _start_episode(
            self, placed: Any, model_index: int, placement_seed: int, seed: int, target: Any
        ) -> None: ...

    def __getstate__(self) -> dict[str, Any]:
        if not isinstance(self.config.detector, str):
            raise TypeError("an env with a detector object cannot be pickled; name it as 'module:factory'")
        rng_state = None if self._np_random is None else self._np_random.bit_generator.state
        episode = None if self._ep is None else self._ep.state()
        return {"kwargs": self.kwargs, "rng": rng_state, "rng_seed": self._np_random_seed, "episode": episode}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(**state["kwargs"])  # type: ignore[misc]  # rebuild in place, as the env it is
        if state["rng"] is not None:
            bit_generator = getattr(np.random, state["rng"]["bit_generator"])()
            bit_generator.state = state["rng"]
            self._np_random, self._np_random_seed = np.random.Generator(bit_generator), state["rng_seed"]
        ep = state["episode"]
        if ep is not None:
            placed = self.scene.add_object(self.models[ep["model_index"]], np.random.default_rng(ep["placement_seed"]))
            self._start_episode(placed, ep["model_index"], ep["placement_seed"], ep["seed"], ep["target"])
            assert self._ep is not None  # _start_episode set it
            self._ep.views_taken, self._ep.depth_obs = ep["views_taken"], ep["depth_obs"]
            self._ep.shape_obs = ep.get("shape_obs")
