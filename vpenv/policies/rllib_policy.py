"""A viewpoint policy trained with RLlib (``rllib:PATH``; needs the ``rllib`` extra).

``PATH`` is the checkpoint folder that ``vpenv train-policy --learner rllib`` writes
(:mod:`vpenv.training.rllib`, docs/DESIGN.md section 8d). :class:`RLlibPolicy` loads only the
RLModule from it (``learner_group/learner/rl_module/default_policy``), not the algorithm, so no
Ray cluster is started; the sidecar ``vpenv_policy.json`` beside it says which observation keys
and shapes, and how many views, the module was trained on, so a mismatching env is a clear error.

Acting: the Dict observation is flattened with ``gymnasium.spaces.flatten`` in the key order of
the env's observation space (the order ``FlattenObservation`` used in training), the module's
``forward_inference`` gives one logit per view, the views that ``obs["action_mask"]`` marks
infeasible are removed and the best remaining view is taken (deterministic).

Loading a checkpoint unpickles RLlib's files (as loading an SB3 ``.zip`` does): load only
checkpoints you trust.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from vpenv.policies.base import (
    SavedModelPolicy,
    best_feasible,
    check_observation_shapes,
    require_modules,
    space_shape,
)

INSTALL_HINT = 'pip install "vpenv[rllib]"'
#: The JSON sidecar written into the checkpoint folder by the RLlib learner.
SIDECAR_FILE = "vpenv_policy.json"
#: The file RLlib writes at the top of an algorithm checkpoint.
RLLIB_CHECKPOINT_FILE = "rllib_checkpoint.json"
#: Format tag of the sidecar.
SIDECAR_FORMAT = "vpenv-rllib-policy-1"


def require_rllib() -> None:
    """Raise a clear ImportError when RLlib (``ray[rllib]``) is not installed."""
    require_modules(("ray.rllib",), "the RLlib learner and the rllib policy need RLlib", INSTALL_HINT)


def module_path(checkpoint: str | os.PathLike) -> Path:
    """The folder of the (single-agent) RLModule inside an algorithm checkpoint."""
    require_rllib()
    from ray.rllib.core import COMPONENT_LEARNER, COMPONENT_LEARNER_GROUP, COMPONENT_RL_MODULE, DEFAULT_MODULE_ID

    return Path(checkpoint) / COMPONENT_LEARNER_GROUP / COMPONENT_LEARNER / COMPONENT_RL_MODULE / DEFAULT_MODULE_ID


def observation_record(observation_space: spaces.Space) -> dict[str, Any]:
    """What the sidecar keeps of an env's Dict observation space: keys in flattening order,
    their shapes and the flattened size."""
    if not isinstance(observation_space, spaces.Dict):
        raise ValueError(f"expected a Dict observation space, got {observation_space}")
    return {
        "observation_keys": list(observation_space.spaces),
        "observation_shapes": {key: list(space_shape(space)) for key, space in observation_space.spaces.items()},
        "observation_size": int(spaces.flatdim(observation_space)),
    }


def read_sidecar(checkpoint: str | os.PathLike) -> dict[str, Any]:
    """The sidecar of a checkpoint folder.

    Raises:
        ValueError: no sidecar, or not one of ours (names the folder).
    """
    path = Path(checkpoint) / SIDECAR_FILE
    if not path.is_file():
        raise ValueError(f"{checkpoint}: no {SIDECAR_FILE} (a checkpoint of `vpenv train-policy --learner rllib`?)")
    try:
        sidecar = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not readable JSON ({exc})") from exc
    if not isinstance(sidecar, dict) or sidecar.get("format") != SIDECAR_FORMAT:
        raise ValueError(f"{path}: not a vpenv RLlib policy sidecar (format {SIDECAR_FORMAT!r} expected)")
    return sidecar


class RLlibPolicy(SavedModelPolicy):
    """The RLModule of an RLlib PPO checkpoint acting as a viewpoint policy.

    Args:
        path: the checkpoint folder (``algo.save_to_path`` plus the vpenv sidecar).

    Raises:
        ImportError: RLlib is not installed (with the install hint).
        FileNotFoundError: ``path`` does not exist.
        ValueError: ``path`` is not an RLlib checkpoint with a vpenv sidecar, or its module
            cannot be loaded.
    """

    spec_form = "rllib:PATH"
    path_kind = "a checkpoint folder"

    def __init__(self, path: str | os.PathLike) -> None:
        require_rllib()
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"no RLlib checkpoint at {path}")
        folder = module_path(path)
        if not path.is_dir() or not (path / RLLIB_CHECKPOINT_FILE).is_file() or not folder.is_dir():
            raise ValueError(f"{path} is not an RLlib algorithm checkpoint (no {RLLIB_CHECKPOINT_FILE} or module)")
        self.path = path
        self.sidecar = read_sidecar(path)
        from ray.rllib.core.rl_module.rl_module import RLModule

        try:
            self.module = RLModule.from_checkpoint(str(folder))
        except Exception as exc:  # RLlib raises many kinds on a damaged folder
            raise ValueError(f"{path}: cannot load the RLModule from {folder} ({type(exc).__name__}: {exc})") from exc
        self.module.eval()  # type: ignore[attr-defined]  # a torch RLModule
        self.num_actions = int(self.sidecar["num_actions"])
        module_actions = getattr(self.module.action_space, "n", None)
        if module_actions is not None and int(module_actions) != self.num_actions:
            raise ValueError(f"{path}: the module has {module_actions} actions, the sidecar {self.num_actions}")
        self.observation_space: spaces.Dict | None = None

    def check_spaces(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        """Raise ValueError unless the env's spaces are those recorded in the sidecar; then
        remember ``observation_space`` for flattening."""
        if not isinstance(action_space, spaces.Discrete) or int(action_space.n) != self.num_actions:
            raise ValueError(
                f"checkpoint {self.path} picks one of {self.num_actions} views, the env acts in {action_space}"
            )
        check_observation_shapes(self.sidecar["observation_shapes"], observation_space, f"checkpoint {self.path}")
        record = observation_record(observation_space)
        module_shape = getattr(self.module.observation_space, "shape", None)
        if module_shape is not None and tuple(module_shape) != (record["observation_size"],):
            raise ValueError(
                f"checkpoint {self.path}: the module observes {tuple(module_shape)}, "
                f"the flattened env observation has {record['observation_size']} entries"
            )
        assert isinstance(observation_space, spaces.Dict)  # check_observation_shapes checked it
        self.observation_space = observation_space

    def reset(self, seed: int | None = None) -> None:
        """Start an episode (the policy is deterministic: ``seed`` is not used)."""

    def action_logits(self, obs: dict[str, NDArray]) -> NDArray[np.float64]:
        """The module's per-view logits ``(K,)`` for one observation."""
        if self.observation_space is None:
            raise RuntimeError("call check_spaces(env.observation_space, env.action_space) first (from_env does)")
        import torch
        from ray.rllib.core.columns import Columns

        flat = np.asarray(spaces.flatten(self.observation_space, obs), dtype=np.float32).reshape(1, -1)
        with torch.no_grad():
            out = self.module.forward_inference({Columns.OBS: torch.from_numpy(flat)})
        logits = out[Columns.ACTION_DIST_INPUTS]
        return logits.reshape(-1).cpu().numpy().astype(np.float64)

    def act(self, obs: dict[str, NDArray]) -> int:
        """The feasible view with the largest logit (ties: the lowest index)."""
        return best_feasible(self.action_logits(obs), obs)


__all__ = [
    "INSTALL_HINT",
    "SIDECAR_FILE",
    "SIDECAR_FORMAT",
    "RLlibPolicy",
    "module_path",
    "observation_record",
    "read_sidecar",
    "require_rllib",
]
