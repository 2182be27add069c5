"""A viewpoint policy trained with Stable-Baselines3 (``learned:PATH``; needs the ``train`` extra).

:class:`LearnedPolicy` loads a saved SB3 model (``.zip``); the algorithm (PPO, MaskablePPO, A2C or
DQN) is read from the saved policy class, so any of them loads with the same call. For a discrete
action space it computes the model's per-view preferences (logits, or Q-values for DQN), removes
the views the observation's ``action_mask`` marks infeasible, and takes the best one
(``deterministic=True``) or samples from the masked softmax with the policy's own seeded
generator. Continuous-action models act through ``model.predict``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from vpenv.policies.base import (
    SavedModelPolicy,
    best_feasible,
    check_observation_shapes,
    feasible_mask,
    require_modules,
    space_shape,
)

if TYPE_CHECKING:
    from stable_baselines3.common.base_class import BaseAlgorithm

INSTALL_HINT = 'pip install "vpenv[train]"'
#: Module prefix of the policy classes in models saved before the policies moved into ``vpenv``.
_LEGACY_PREFIX = "policies."


def require_sb3() -> None:
    """Raise a clear ImportError when Stable-Baselines3 / sb3-contrib are not installed."""
    require_modules(
        ("sb3_contrib", "stable_baselines3"), "LearnedPolicy needs Stable-Baselines3 and sb3-contrib", INSTALL_HINT
    )


def detect_algorithm(path: str | Path) -> str:
    """``"ppo_mask"``, ``"ppo"``, ``"a2c"`` or ``"dqn"``: the algorithm that saved ``path``."""
    require_sb3()
    from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.save_util import load_from_zip_file
    from stable_baselines3.dqn.policies import DQNPolicy

    data, _, _ = load_from_zip_file(
        path, load_data=True, custom_objects=legacy_custom_objects(path), device="cpu", print_system_info=False
    )
    if data is None or "policy_class" not in data:
        raise ValueError(f"{path} is not a Stable-Baselines3 model (no policy_class in its data)")
    policy_class = data["policy_class"]
    if not isinstance(policy_class, type):
        raise ValueError(f"{path}: cannot read the saved policy class ({policy_class!r})")
    if issubclass(policy_class, MaskableActorCriticPolicy):
        return "ppo_mask"
    if issubclass(policy_class, DQNPolicy):
        return "dqn"
    if issubclass(policy_class, ActorCriticPolicy):
        return "ppo" if "clip_range" in data else "a2c"
    raise ValueError(f"{path}: unsupported policy class {policy_class.__name__} (PPO, MaskablePPO, A2C or DQN models)")


def saved_policy_class_name(path: str | os.PathLike) -> tuple[str, str] | None:
    """``(module, name)`` of the policy class a saved SB3 model refers to, read from the pickle's
    opcodes without importing it; ``None`` when the file does not say."""
    import base64
    import json
    import pickletools
    import zipfile

    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
        blob = base64.b64decode(data["policy_class"][":serialized:"])
        strings = [arg for op, arg, _ in pickletools.genops(blob) if isinstance(arg, str)]
    except (OSError, KeyError, ValueError, TypeError, zipfile.BadZipFile):
        return None
    return (strings[0], strings[1]) if len(strings) >= 2 else None


def legacy_custom_objects(path: str | os.PathLike) -> dict[str, Any]:
    """``custom_objects`` for SB3's ``load`` that maps a policy class saved under the old top-level
    ``policies`` package onto :mod:`vpenv.policies` (so models trained before the move still load)."""
    import importlib

    saved = saved_policy_class_name(path)
    if saved is None or not saved[0].startswith(_LEGACY_PREFIX):
        return {}
    module = importlib.import_module("vpenv." + saved[0])
    return {"policy_class": getattr(module, saved[1])}


def algorithm_class(name: str) -> type[BaseAlgorithm]:
    """The SB3 algorithm class for ``name`` (``ppo``, ``ppo_mask``, ``a2c``, ``dqn``)."""
    require_sb3()
    from sb3_contrib import MaskablePPO
    from stable_baselines3 import A2C, DQN, PPO

    classes: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "ppo_mask": MaskablePPO, "a2c": A2C, "dqn": DQN}
    if name not in classes:
        raise ValueError(f"unknown algorithm {name!r}; known: {', '.join(sorted(classes))}")
    return classes[name]


class LearnedPolicy(SavedModelPolicy):
    """A saved SB3 model acting as a viewpoint policy.

    Args:
        path: the model's ``.zip`` (as written by ``model.save`` / ``vpenv train-policy``).
        deterministic: take the best feasible view (True) or sample from the masked policy.
        device: torch device for inference (``"cpu"`` by default).
    """

    spec_form = "learned:PATH"
    path_kind = "a model path"

    def __init__(self, path: str | os.PathLike, deterministic: bool = True, device: str = "cpu") -> None:
        require_sb3()
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no saved model at {path}")
        self.path = path
        self.deterministic = bool(deterministic)
        self.algo = detect_algorithm(path)
        self.model = algorithm_class(self.algo).load(path, custom_objects=legacy_custom_objects(path), device=device)
        self.action_space = self.model.action_space
        self.observation_space = self.model.observation_space
        self._rng = np.random.default_rng()

    def check_spaces(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        """Raise ValueError when the model was trained on other spaces than the env's."""
        if action_space != self.action_space:
            raise ValueError(f"model {self.path} acts in {self.action_space}, the env in {action_space}")
        if not isinstance(observation_space, spaces.Dict) or not isinstance(self.observation_space, spaces.Dict):
            if observation_space != self.observation_space:
                raise ValueError(f"model {self.path} observes {self.observation_space}, the env {observation_space}")
            return
        shapes = {key: space_shape(space) for key, space in self.observation_space.spaces.items()}
        check_observation_shapes(shapes, observation_space, f"model {self.path}")

    def reset(self, seed: int | None = None) -> None:
        """Start an episode; ``seed`` seeds the sampling of a stochastic policy."""
        self._rng = np.random.default_rng(seed)

    def action_preferences(self, obs: dict[str, NDArray]) -> NDArray[np.float64]:
        """Per-action logits (actor-critic) or Q-values (DQN) ``(K,)`` for one observation."""
        if not isinstance(self.action_space, spaces.Discrete):
            raise TypeError("action preferences exist only for a Discrete action space")
        import torch as th

        policy: Any = self.model.policy  # a DQNPolicy or an actor-critic policy
        obs_tensor, _ = policy.obs_to_tensor(obs)
        with th.no_grad():
            if self.algo == "dqn":
                prefs = policy.q_net(obs_tensor)
            else:
                prefs = policy.get_distribution(obs_tensor).distribution.logits
        return prefs.reshape(-1).cpu().numpy().astype(np.float64)

    def act(self, obs: dict[str, NDArray]) -> Any:
        """The view to take for ``obs`` (an ``int`` index, or a ``(2,)`` array if continuous)."""
        if not isinstance(self.action_space, spaces.Discrete):
            action, _ = self.model.predict(obs, deterministic=self.deterministic)
            return np.asarray(action, dtype=np.float32).reshape(self.action_space.shape)
        prefs = self.action_preferences(obs)
        if self.deterministic or self.algo == "dqn":
            return best_feasible(prefs, obs)
        logits = np.where(feasible_mask(obs, prefs.size), prefs, -np.inf)
        probs = np.exp(logits - logits.max())
        return int(self._rng.choice(prefs.size, p=probs / probs.sum()))


__all__ = ["INSTALL_HINT", "LearnedPolicy", "algorithm_class", "detect_algorithm", "require_sb3"]
