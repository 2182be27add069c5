"""The replay format (docs/DESIGN.md section 8b): episodes of ``ViewpointGrasp-v0`` with the
outcome of every one of their ``K`` views, and the card that says how they were made.

Storage is one ``.npz`` (no pickle): ``obs__<key>`` ``(N, ...)`` arrays, ``outcome__<name>``
``(N, K)`` arrays (``reward`` and the info counts), ``episode_seeds`` ``(N,)`` and ``card_json``
(a JSON string: env id and kwargs, split, episodes, seed, wall time, summary figures).

Any observation entry the live env gives is stored and served as it is: the first view's depth
image (``include_depth``) and the shape point set (``observation="shape"``: ``shape_points``
``(N, 3P)`` and ``shape_mask`` ``(N, P)``, about 4 KB an episode for ``P = 256``).

:class:`ReplayData` reads, writes, validates and joins such files;
:class:`vpenv.envs.replay.ReplayViewpointEnv` replays them; :mod:`vpenv.training.replay_build`
records them from live episodes.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from vpenv.envs.observation import OBSERVATION_KEYS, OBSERVATIONS, SHAPE_KEYS, make_observation_space
from vpenv.npzio import load_npz, save_npz

#: Per-view outcome arrays stored for every episode, with their dtypes.
OUTCOME_FIELDS: dict[str, type] = {
    "reward": np.float32,
    "detections": np.int32,
    "positives": np.int32,
    "true_positives": np.int32,
    "accuracy": np.float32,
    "is_success": np.bool_,
    "empty_view": np.bool_,
    "view_theta": np.float32,
    "view_phi": np.float32,
}
#: ``info`` entries of a replayed step copied from the stored outcomes (``reward`` is ``topn_accuracy``).
INFO_FIELDS = (
    "detections",
    "positives",
    "true_positives",
    "accuracy",
    "is_success",
    "empty_view",
    "view_theta",
    "view_phi",
)
REPLAY_FORMAT = "vpenv-replay-1"
#: The shipped training replay (boxes and cylinders), used when neither ``path`` nor ``data`` is given.
DEFAULT_REPLAY = Path(__file__).resolve().parent.parent / "assets" / "replay_boxes_cylinders.npz"


@dataclass
class ReplayData:
    """Episodes with the outcome of every view.

    Attributes:
        observations: observation key -> ``(N, ...)`` array (dtype of the observation space).
        outcomes: name in :data:`OUTCOME_FIELDS` -> ``(N, K)`` array.
        episode_seeds: ``(N,)`` reset seeds of the live episodes.
        card: provenance and summary (JSON-serialisable).
    """

    observations: dict[str, NDArray]
    outcomes: dict[str, NDArray]
    episode_seeds: NDArray[np.int64]
    card: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        missing = [key for key in OBSERVATION_KEYS if key not in self.observations]
        if missing:
            raise ValueError(f"replay data lacks observation entries {missing}")
        shape_keys = [key for key in SHAPE_KEYS if key in self.observations]
        if shape_keys and len(shape_keys) != len(SHAPE_KEYS):
            raise ValueError(f"replay data has {shape_keys} but a shape observation needs all of {list(SHAPE_KEYS)}")
        missing = [name for name in OUTCOME_FIELDS if name not in self.outcomes]
        if missing:
            raise ValueError(f"replay data lacks outcome entries {missing}")
        n = len(self.episode_seeds)
        if n == 0:
            raise ValueError("replay data holds no episodes")
        k = self.outcomes["reward"].shape[1] if self.outcomes["reward"].ndim == 2 else -1
        for key, value in {**self.observations, **self.outcomes}.items():
            if value.shape[0] != n:
                raise ValueError(f"replay entry {key!r} has {value.shape[0]} episodes, expected {n}")
        for name, value in self.outcomes.items():
            if value.shape != (n, k):
                raise ValueError(f"outcome {name!r} must have shape ({n}, K), got {value.shape}")
        if self.observations["action_mask"].shape != (n, k):
            raise ValueError(f"action_mask must have shape ({n}, {k}), got {self.observations['action_mask'].shape}")

    def with_observation(self, observation: str | None) -> ReplayData:
        """These episodes as an env of observation ``observation`` sees them: ``None`` as stored,
        ``"default"`` without the shape entries (:data:`~vpenv.envs.observation.SHAPE_KEYS`; a
        replay built with ``observation="shape"`` then trains a policy of the default
        observation on the same episodes), ``"shape"`` only if the shape entries are stored.

        Raises:
            ValueError: an unknown observation, or ``"shape"`` of a replay without the point sets.
        """
        if observation is None:
            return self
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {', '.join(OBSERVATIONS)} or None, got {observation!r}")
        if observation == "shape":
            if not self.shape_points:
                raise ValueError("observation 'shape' needs a replay built with observation=shape (no point sets here)")
            return self
        kept = {key: value for key, value in self.observations.items() if key not in SHAPE_KEYS}
        return replace(self, observations=kept)

    @property
    def num_episodes(self) -> int:
        return int(len(self.episode_seeds))

    @property
    def num_views(self) -> int:
        return int(self.outcomes["reward"].shape[1])

    @property
    def include_depth(self) -> bool:
        return "depth" in self.observations

    @property
    def depth_size(self) -> int:
        return int(self.observations["depth"].shape[-1]) if self.include_depth else 64

    @property
    def shape_points(self) -> int:
        """``N`` of the stored shape point sets (``observation="shape"``), 0 when there are none."""
        return int(self.observations["shape_mask"].shape[-1]) if "shape_mask" in self.observations else 0

    def observation_space(self) -> spaces.Dict:
        """The observation space of the live env these episodes came from."""
        return make_observation_space(
            self.num_views, include_depth=self.include_depth, depth_size=self.depth_size, shape_points=self.shape_points
        )

    def summary(self) -> dict[str, float]:
        """Mean reward of a uniformly random feasible view, of the best view (oracle) and of the
        best single fixed view index; the oracle's success rate."""
        reward = self.outcomes["reward"].astype(np.float64)
        mask = self.observations["action_mask"] > 0.5
        feasible_reward = np.where(mask, reward, 0.0)
        random_mean = float(np.mean(feasible_reward.sum(axis=1) / np.maximum(mask.sum(axis=1), 1)))
        success = np.where(mask, self.outcomes["is_success"], False)
        return {
            "episodes": self.num_episodes,
            "num_views": self.num_views,
            "mean_reward_random_view": random_mean,
            "mean_reward_oracle": float(feasible_reward.max(axis=1).mean()),
            "mean_reward_best_fixed_view": float(feasible_reward.mean(axis=0).max()),
            "success_rate_oracle": float(success.any(axis=1).mean()),
        }

    def save(self, path: str | os.PathLike) -> Path:
        """Write the ``.npz`` (compressed, no pickle; atomically, :func:`vpenv.npzio.save_npz`) and
        return its path."""
        path = Path(path)
        if path.suffix != ".npz":
            raise ValueError(f"replay files are .npz, got {path}")
        arrays: dict[str, NDArray] = {f"obs__{k}": v for k, v in self.observations.items()}
        arrays.update({f"outcome__{k}": v for k, v in self.outcomes.items()})
        card = {"format": REPLAY_FORMAT, **self.card}
        arrays["episode_seeds"] = np.asarray(self.episode_seeds, dtype=np.int64)
        arrays["card_json"] = np.array(json.dumps(card, sort_keys=True))
        return save_npz(path, arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> ReplayData:
        """Read a file written by :meth:`save` (no pickle; a truncated or corrupt file raises a
        ``ValueError`` naming it, :func:`vpenv.npzio.load_npz`)."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"replay file {path} does not exist (build one with `vpenv replay build`)")
        data = load_npz(path, "replay")
        if "card_json" not in data:
            raise ValueError(f"{path} is not a vpenv replay file (no card_json)")
        try:
            card = json.loads(str(data["card_json"]))
        except ValueError as exc:
            raise ValueError(f"{path}: the replay card is not valid JSON ({exc})") from exc
        if card.get("format") != REPLAY_FORMAT:
            raise ValueError(f"{path}: unsupported replay format {card.get('format')!r}, expected {REPLAY_FORMAT}")
        observations = {k[len("obs__") :]: v for k, v in data.items() if k.startswith("obs__")}
        outcomes = {k[len("outcome__") :]: v for k, v in data.items() if k.startswith("outcome__")}
        seeds = data["episode_seeds"]
        return cls(observations=observations, outcomes=outcomes, episode_seeds=seeds, card=card)

    @classmethod
    def concatenate(cls, parts: Sequence[ReplayData], card: dict[str, Any] | None = None) -> ReplayData:
        """Join replay data with the same spaces (episodes in order)."""
        if not parts:
            raise ValueError("nothing to concatenate")
        keys = set(parts[0].observations)
        for part in parts[1:]:
            if set(part.observations) != keys or part.num_views != parts[0].num_views:
                raise ValueError("cannot concatenate replay data with different observation spaces")
        return cls(
            observations={k: np.concatenate([p.observations[k] for p in parts]) for k in parts[0].observations},
            outcomes={k: np.concatenate([p.outcomes[k] for p in parts]) for k in OUTCOME_FIELDS},
            episode_seeds=np.concatenate([p.episode_seeds for p in parts]),
            card=dict(card if card is not None else parts[0].card),
        )


def replay_env_kwargs(data: ReplayData, split: str = "test") -> dict[str, Any]:
    """Live-env kwargs matching a replay's (same spaces and detector), on ``split``."""
    kwargs = dict(data.card.get("env_kwargs", {}))
    kwargs["split"] = split
    return kwargs


__all__ = [
    "DEFAULT_REPLAY",
    "INFO_FIELDS",
    "OUTCOME_FIELDS",
    "REPLAY_FORMAT",
    "ReplayData",
    "replay_env_kwargs",
]
