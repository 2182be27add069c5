"""Stable-Baselines3 networks for the ``ViewpointGrasp`` observation (needs the ``train`` extra).

The observation (docs/ARCHITECTURE.md, "The environment contract") describes one target grasp and
``K`` candidate views. :class:`ViewScoringExtractor` turns it into ``K`` per-view scores plus a
context vector:

* context: an MLP over the target pose (position, 6D rotation) and (unless ``use_category=False``)
  the category one-hot, joined (optionally) with a small CNN over the first-view depth image.
  Without the category the policy cannot lean on which family an object comes from, which is
  what lets it act on a family it was not trained on;
* per view: the view direction in the grasp frame, the same direction in the world frame
  (rotated by the target rotation, so the network sees where the table is), ``sin/cos theta``,
  ``phi`` and the mask bit, concatenated with the context and scored by one MLP *shared over the
  views*. Permuting the views permutes the scores the same way.

The features are ``[scores (K), context (C)]``. The policies below read the first ``K`` features
directly as logits (PPO / MaskablePPO) or Q-values (DQN), so the actor is the shared per-view
scorer; the critic is an MLP over all features.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import torch as th
from gymnasium import spaces
from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.dqn.policies import DQNPolicy, QNetwork
from torch import nn

from vpenv.policies.base import space_shape

#: Observation keys the extractor needs (``depth`` is optional).
REQUIRED_KEYS = ("target_position", "target_rotation", "category", "view_directions", "view_angles", "action_mask")
#: Number of per-view input features built in :meth:`ViewScoringExtractor.view_inputs`.
VIEW_INPUT_DIM = 10


def _mlp(sizes: list[int], activation: type[nn.Module] = nn.ReLU, last_activation: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or last_activation:
            layers.append(activation())
    return nn.Sequential(*layers)


def rotation_from_6d(rot6: th.Tensor) -> th.Tensor:
    """Rotation matrices ``(B, 3, 3)`` from the 6D encoding ``(B, 6)`` (first two columns).

    Gram-Schmidt, as in Zhou et al. 2019; inverse of :func:`vpenv.geometry.rotation_to_6d`.
    """
    a, b = rot6[..., :3], rot6[..., 3:6]
    c0 = nn.functional.normalize(a, dim=-1, eps=1e-6)
    b = b - (c0 * b).sum(-1, keepdim=True) * c0
    c1 = nn.functional.normalize(b, dim=-1, eps=1e-6)
    c2 = th.cross(c0, c1, dim=-1)
    return th.stack([c0, c1, c2], dim=-1)


class ViewScoringExtractor(BaseFeaturesExtractor):
    """Per-view scores and a context vector from the ``ViewpointGrasp`` Dict observation.

    Args:
        observation_space: the env's ``Dict`` space (keys of the environment contract).
        context_dim: size of the context vector (target, category, depth).
        hidden_dim: width of the hidden layers.
        use_depth: use the ``depth`` image when the space has one.
        cnn_channels: channels of the three conv layers of the depth CNN.
        use_category: feed the category one-hot into the context (``False``: the context sees
            only the target pose and the depth image, nothing of the object's family).
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        context_dim: int = 64,
        hidden_dim: int = 64,
        use_depth: bool = True,
        cnn_channels: tuple[int, int, int] = (16, 32, 32),
        use_category: bool = True,
    ) -> None:
        if not isinstance(observation_space, spaces.Dict):
            raise TypeError(
                f"ViewScoringExtractor needs a Dict observation space, got {type(observation_space).__name__}"
            )
        missing = [key for key in REQUIRED_KEYS if key not in observation_space.spaces]
        if missing:
            raise ValueError(f"observation space lacks keys {missing} of the ViewpointGrasp contract")
        if context_dim <= 0 or hidden_dim <= 0:
            raise ValueError(f"context_dim and hidden_dim must be positive, got {context_dim}, {hidden_dim}")
        num_views = int(space_shape(observation_space["action_mask"])[0])
        super().__init__(observation_space, features_dim=num_views + context_dim)
        self.num_views = num_views
        self.context_dim = context_dim
        self.use_depth = bool(use_depth and "depth" in observation_space.spaces)

        self.use_category = bool(use_category)
        vector_dim = 3 + 6 + (int(space_shape(observation_space["category"])[0]) if self.use_category else 0)
        self.vector_net = _mlp([vector_dim, hidden_dim, context_dim])
        if self.use_depth:
            depth_shape = space_shape(observation_space["depth"])
            if len(depth_shape) != 3:
                raise ValueError(f"depth must be channel-first (C, H, W), got shape {depth_shape}")
            c1, c2, c3 = cnn_channels
            self.depth_net = nn.Sequential(
                nn.Conv2d(depth_shape[0], c1, kernel_size=5, stride=2, padding=2),
                nn.ReLU(),
                nn.Conv2d(c1, c2, kernel_size=3, stride=2, padding=1),
                nn.ReLU(),
                nn.Conv2d(c2, c3, kernel_size=3, stride=2, padding=1),
                nn.ReLU(),
                nn.AdaptiveAvgPool2d(4),
                nn.Flatten(),
                nn.Linear(c3 * 16, context_dim),
                nn.ReLU(),
            )
            self.context_net = _mlp([2 * context_dim, context_dim])
        self.scorer = _mlp([VIEW_INPUT_DIM + context_dim, hidden_dim, hidden_dim, 1], last_activation=False)

    @property
    def score_layer(self) -> nn.Linear:
        """The last (linear) layer of the per-view scorer."""
        layer = self.scorer[-1]
        assert isinstance(layer, nn.Linear)
        return layer

    def context(self, obs: dict[str, th.Tensor]) -> th.Tensor:
        """Context vector ``(B, context_dim)``."""
        parts = [obs["target_position"], obs["target_rotation"]]
        if self.use_category:
            parts.append(obs["category"])
        vec = th.cat(parts, dim=-1)
        ctx = self.vector_net(vec)
        if self.use_depth:
            ctx = self.context_net(th.cat([ctx, self.depth_net(obs["depth"].float())], dim=-1))
        return ctx

    def view_inputs(self, obs: dict[str, th.Tensor]) -> th.Tensor:
        """Per-view input features ``(B, K, VIEW_INPUT_DIM)`` (view entries are flat, row-major)."""
        batch = obs["action_mask"].shape[0]
        directions = obs["view_directions"].reshape(batch, self.num_views, 3)
        angles = obs["view_angles"].reshape(batch, self.num_views, 2)
        rotation = rotation_from_6d(obs["target_rotation"])
        world = th.einsum("bij,bkj->bki", rotation, directions)
        theta, phi = angles[..., 0], angles[..., 1]
        mask = obs["action_mask"].unsqueeze(-1)
        return th.cat(
            [
                directions,
                world,
                th.sin(theta)[..., None],
                th.cos(theta)[..., None],
                (phi / (math.pi / 2))[..., None],
                mask,
            ],
            dim=-1,
        )

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        ctx = self.context(observations)
        views = self.view_inputs(observations)
        batch, num_views, _ = views.shape
        joint = th.cat([views, ctx.unsqueeze(1).expand(batch, num_views, ctx.shape[-1])], dim=-1)
        scores = self.scorer(joint).squeeze(-1)
        return th.cat([scores, ctx], dim=-1)


class ViewLogits(nn.Module):
    """Parameter-free head: the first ``num_views`` features are the logits (or Q-values)."""

    def __init__(self, num_views: int) -> None:
        super().__init__()
        self.num_views = int(num_views)

    def forward(self, latent: th.Tensor) -> th.Tensor:
        return latent[..., : self.num_views]


def _check_discrete(observation_space: gym.Space, action_space: gym.Space) -> int:
    if not isinstance(action_space, spaces.Discrete):
        raise TypeError(f"view-scoring policies need a Discrete action space, got {action_space}")
    if not isinstance(observation_space, spaces.Dict) or "action_mask" not in observation_space.spaces:
        raise ValueError("view-scoring policies need the ViewpointGrasp Dict observation (with 'action_mask')")
    num_views = int(space_shape(observation_space["action_mask"])[0])
    if int(action_space.n) != num_views:
        raise ValueError(f"action space has {action_space.n} actions but the observation has {num_views} views")
    return num_views


def _actor_critic_kwargs(kwargs: dict[str, Any]) -> dict[str, Any]:
    kwargs.setdefault("features_extractor_class", ViewScoringExtractor)
    net_arch = kwargs.get("net_arch")
    if net_arch is None:
        net_arch = {"pi": [], "vf": [64, 64]}
    if isinstance(net_arch, list):
        raise ValueError("view-scoring policies need net_arch=dict(pi=[], vf=[...]): the actor is the per-view scorer")
    if net_arch.get("pi"):
        raise ValueError(f"net_arch['pi'] must be empty for a view-scoring policy, got {net_arch['pi']}")
    kwargs["net_arch"] = {"pi": [], "vf": list(net_arch.get("vf", []))}
    return kwargs


class _ViewScoringActorCriticMixin:
    """Replace the actor's linear head by the per-view scores (shared over views)."""

    action_net: nn.Module

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)  # type: ignore[misc]
        self.action_net = ViewLogits(self.action_space.n)  # type: ignore[attr-defined]
        extractor = self.pi_features_extractor  # type: ignore[attr-defined]
        if self.ortho_init:  # type: ignore[attr-defined]
            # a near-uniform initial policy, like SB3's 0.01 gain on its action head
            nn.init.orthogonal_(extractor.score_layer.weight, gain=0.01)
            nn.init.zeros_(extractor.score_layer.bias)
        self.optimizer = self.optimizer_class(  # type: ignore[attr-defined]
            self.parameters(),  # type: ignore[attr-defined]
            lr=lr_schedule(1),
            **self.optimizer_kwargs,  # type: ignore[attr-defined]
        )


class ViewScoringPolicy(_ViewScoringActorCriticMixin, ActorCriticPolicy):
    """PPO/A2C policy whose logits are the per-view scores of :class:`ViewScoringExtractor`."""

    def __init__(
        self, observation_space: spaces.Dict, action_space: spaces.Discrete, lr_schedule, **kwargs: Any
    ) -> None:
        _check_discrete(observation_space, action_space)
        super().__init__(observation_space, action_space, lr_schedule, **_actor_critic_kwargs(kwargs))


class MaskableViewScoringPolicy(_ViewScoringActorCriticMixin, MaskableActorCriticPolicy):
    """MaskablePPO policy whose logits are the per-view scores (masked views get zero probability)."""

    def __init__(
        self, observation_space: spaces.Dict, action_space: spaces.Discrete, lr_schedule, **kwargs: Any
    ) -> None:
        _check_discrete(observation_space, action_space)
        super().__init__(observation_space, action_space, lr_schedule, **_actor_critic_kwargs(kwargs))


class ViewScoringDQNPolicy(DQNPolicy):
    """DQN policy whose Q-values are the per-view scores of :class:`ViewScoringExtractor`."""

    def __init__(
        self, observation_space: spaces.Dict, action_space: spaces.Discrete, lr_schedule, **kwargs: Any
    ) -> None:
        _check_discrete(observation_space, action_space)
        kwargs.setdefault("features_extractor_class", ViewScoringExtractor)
        if kwargs.get("net_arch"):
            raise ValueError("ViewScoringDQNPolicy reads Q-values from the per-view scorer: leave net_arch empty")
        kwargs["net_arch"] = []
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)

    def make_q_net(self) -> QNetwork:
        q_net = super().make_q_net()
        assert isinstance(self.action_space, spaces.Discrete)  # checked in __init__
        q_net.q_net = ViewLogits(int(self.action_space.n))  # type: ignore[assignment]  # SB3 types it a Sequential
        return q_net


__all__ = [
    "MaskableViewScoringPolicy",
    "ViewLogits",
    "ViewScoringDQNPolicy",
    "ViewScoringExtractor",
    "ViewScoringPolicy",
    "rotation_from_6d",
]
