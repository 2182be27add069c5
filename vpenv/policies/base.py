"""The viewpoint-policy protocol and a small base class shared by the baselines.

A policy sees the observation of ``ViewpointGrasp-v0`` (see ``docs/ARCHITECTURE.md``) and
returns an action: a view index for ``Discrete(K)`` envs, or ``(2,)`` float32 in ``[-1, 1]`` for
the continuous ``(theta, phi)`` action. Policies that pick one of the K candidate views work
with both action types: :meth:`BaseViewpointPolicy.view_action` converts the chosen index.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray


@runtime_checkable
class ViewpointPolicy(Protocol):
    """What ``vpenv evaluate`` needs from a policy.

    ``reset(seed)`` starts an episode (seeding any randomness of the policy itself),
    ``act(obs)`` returns the action. Policies that need the environment itself (the oracle)
    also define ``bind(env)``, which the caller invokes once before the first episode.
    """

    def reset(self, seed: int | None = None) -> None: ...

    def act(self, obs: dict[str, NDArray]) -> Any: ...


def view_arrays(obs: dict[str, NDArray]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """``(K, 3)`` view directions (grasp frame), ``(K, 2)`` angles and ``(K,)`` feasibility
    from an observation."""
    mask = np.asarray(obs["action_mask"]).reshape(-1) > 0.5
    k = mask.size
    directions = np.asarray(obs["view_directions"], dtype=np.float64).reshape(k, 3)
    angles = np.asarray(obs["view_angles"], dtype=np.float64).reshape(k, 2)
    return directions, angles, mask


def feasible_mask(obs: dict[str, NDArray], num_actions: int) -> NDArray[np.bool_]:
    """``(K,)`` the views a learned policy may take: those ``obs["action_mask"]`` marks feasible
    (every view when the observation has no mask, or when it marks none)."""
    mask = np.asarray(obs.get("action_mask", np.ones(num_actions)), dtype=np.float64).reshape(-1) > 0.5
    if mask.size != num_actions:
        raise ValueError(f"action_mask has {mask.size} entries for {num_actions} actions")
    return mask if mask.any() else np.ones_like(mask)


def best_feasible(preferences: NDArray, obs: dict[str, NDArray]) -> int:
    """The feasible view (:func:`feasible_mask`) with the largest preference (ties: the lowest index)."""
    preferences = np.asarray(preferences, dtype=np.float64).reshape(-1)
    return int(np.argmax(np.where(feasible_mask(obs, preferences.size), preferences, -np.inf)))


def space_shape(space: spaces.Space) -> tuple[int, ...]:
    """``space.shape``, which gymnasium types as optional: the spaces the policies read have one."""
    shape = space.shape
    assert shape is not None, f"{space} has no shape"
    return shape


def check_observation_shapes(shapes: Mapping[str, Sequence[int]], observation_space: spaces.Space, source: str) -> None:
    """Raise ValueError unless the env's Dict observation has exactly the keys of ``shapes``,
    with those shapes (``source`` names the trained model in the message)."""
    if not isinstance(observation_space, spaces.Dict):
        raise ValueError(f"{source} needs a Dict observation, the env has {observation_space}")
    if set(observation_space.spaces) != set(shapes):
        raise ValueError(
            f"{source} observes keys {sorted(shapes)}, the env {sorted(observation_space.spaces)} "
            "(include_depth must match)"
        )
    for key, space in observation_space.spaces.items():
        if tuple(space_shape(space)) != tuple(shapes[key]):
            raise ValueError(
                f"observation {key!r}: {source} expects shape {tuple(shapes[key])}, env gives {space.shape}"
            )


def require_modules(modules: Sequence[str], needs: str, hint: str) -> None:
    """Raise ``ImportError("{needs}: {hint} (...)")`` when one of ``modules`` does not import
    (an optional learner's policy asks before it loads anything)."""
    import importlib

    try:
        for name in modules:
            importlib.import_module(name)
    except ImportError as exc:
        raise ImportError(f"{needs}: {hint} ({exc})") from exc


class SavedModelPolicy:
    """Base of the policies a learner saved to a file or folder (``learned:PATH``, ``rllib:PATH``):
    :meth:`from_env` builds one from the spec's path and checks that it fits the env."""

    #: The spec's form and what its path names, for the error when the path is missing.
    spec_form = "NAME:PATH"
    path_kind = "a path"

    def __init__(self, path: Any) -> None:  # pragma: no cover - subclasses load their model
        raise NotImplementedError

    @classmethod
    def from_env(cls, env: Any, arg: str | None) -> Any:
        """Build from the spec's ``arg`` (the path) and check the model fits ``env``'s spaces."""
        if not arg:
            name = cls.spec_form.partition(":")[0]
            raise ValueError(f"the {name} policy needs {cls.path_kind}: {cls.spec_form}")
        policy = cls(arg)
        policy.check_spaces(env.observation_space, env.action_space)
        return policy

    def check_spaces(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        """Raise ValueError when the model was trained on other spaces than the env's."""
        raise NotImplementedError


class BaseViewpointPolicy:
    """Base for policies that choose one of the K candidate views.

    Args:
        action_space: the env's action space, ``Discrete(K)`` or ``Box(-1, 1, (2,))``.
    """

    def __init__(self, action_space: spaces.Space) -> None:
        if not isinstance(action_space, (spaces.Discrete, spaces.Box)):
            raise TypeError(f"viewpoint policies need a Discrete or Box action space, got {action_space!r}")
        if isinstance(action_space, spaces.Box) and action_space.shape != (2,):
            raise ValueError(f"a continuous viewpoint action must have shape (2,), got {action_space.shape}")
        self.action_space = action_space

    def reset(self, seed: int | None = None) -> None:
        """Start an episode (deterministic baselines ignore the seed)."""

    def act(self, obs: dict[str, NDArray]) -> Any:
        """The action for ``obs``: the chosen view as the env's action type. When no view is
        feasible (``robot="panda"`` and the arm reaches none), view 0: the env answers it with
        reward 0 and ``info["no_feasible_view"]``, so an evaluation goes on."""
        if not view_arrays(obs)[2].any():
            return self.view_action(obs, 0)
        return self.view_action(obs, self.choose_view(obs))

    def choose_view(self, obs: dict[str, NDArray]) -> int:
        """Index of the chosen candidate view (subclasses implement this)."""
        raise NotImplementedError

    def view_action(self, obs: dict[str, NDArray], index: int) -> Any:
        """Candidate view ``index`` as an action of this policy's action space."""
        _, angles, mask = view_arrays(obs)
        if not 0 <= index < mask.size:
            raise ValueError(f"view index {index} out of range [0, {mask.size})")
        if isinstance(self.action_space, spaces.Discrete):
            return int(index)
        theta, phi = angles[index]
        return np.clip(np.array([theta / np.pi, phi / (np.pi / 2.0)]), -1.0, 1.0).astype(np.float32)


def feasible_indices(obs: dict[str, NDArray]) -> NDArray[np.intp]:
    """Indices of the feasible candidate views; raises if there are none."""
    _, _, mask = view_arrays(obs)
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        raise ValueError("the observation's action_mask has no feasible view")
    return idx
