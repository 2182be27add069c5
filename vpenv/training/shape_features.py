"""A features extractor that sees the object's shape: PointNet over the shape observation.

``observation="shape"`` (``ViewpointGraspShape-v0``) adds ``shape_points``, up to ``N`` points the
first view saw within the ROI ball, in the target's grasp frame, and ``shape_mask``
(docs/DESIGN.md section 8). :class:`PointNetViewScoringExtractor` is the view-scoring extractor
of :mod:`vpenv.policies.features` whose context vector also holds a PointNet encoding of that
set: one MLP shared over the points (``(x, y, z)`` -> ``point_dims``), a max-pool over the real
points only (padding never wins; an empty set pools to zeros), and a linear layer to the context
size, joined with the target-pose context. The per-view scorer is unchanged, so the policy is
still equivariant to permuting the views, and the encoding is invariant to permuting the points.

Select it in a config's ``policy_kwargs`` by its dotted name
(``features_extractor_class='vpenv.training.shape_features.PointNetViewScoringExtractor'``;
``vpenv/training/configs/ppo_shapes.yml``); :func:`vpenv.training.sb3.build_model` imports it.
A saved model refers to this class by name, so ``learned:PATH`` loads it like any other.
"""

from __future__ import annotations

from typing import Any

import torch as th
from gymnasium import spaces
from torch import nn

from vpenv.policies.base import space_shape
from vpenv.policies.features import ViewScoringExtractor


class PointNetViewScoringExtractor(ViewScoringExtractor):
    """:class:`~vpenv.policies.features.ViewScoringExtractor` plus a PointNet over the shape points.

    Args:
        observation_space: the env's ``Dict`` space; ``shape_points`` and ``shape_mask`` are used
            when present (without them this is the plain view-scoring extractor).
        point_dims: widths of the shared per-point MLP (the last is the pooled feature's size).
        use_shape: set ``False`` to ignore the shape entries (an ablation with the same spaces).
        **kwargs: the view-scoring extractor's (``context_dim``, ``hidden_dim``, ``use_depth``,
            ``cnn_channels``, ``use_category``).
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        point_dims: tuple[int, ...] | list[int] = (64, 128),
        use_shape: bool = True,
        **kwargs: Any,
    ) -> None:
        super().__init__(observation_space, **kwargs)
        has_shape = "shape_points" in observation_space.spaces and "shape_mask" in observation_space.spaces
        self.use_shape = bool(use_shape and has_shape)
        if not self.use_shape:
            return
        dims = [int(d) for d in point_dims]
        if not dims or min(dims) <= 0:
            raise ValueError(f"point_dims must be positive widths, got {point_dims}")
        self.num_points = int(space_shape(observation_space["shape_mask"])[0])
        if int(space_shape(observation_space["shape_points"])[0]) != 3 * self.num_points:
            raise ValueError(
                f"shape_points must hold 3 x {self.num_points} values, got {observation_space['shape_points'].shape}"
            )
        layers: list[nn.Module] = []
        width = 3
        for dim in dims:
            layers += [nn.Linear(width, dim), nn.ReLU()]
            width = dim
        self.point_net = nn.Sequential(*layers)
        # the pooled feature and the fraction of real points (how much of the target the view saw)
        self.shape_head = nn.Sequential(nn.Linear(width + 1, self.context_dim), nn.ReLU())
        self.shape_context_net = nn.Sequential(nn.Linear(2 * self.context_dim, self.context_dim), nn.ReLU())

    def shape_encoding(self, obs: dict[str, th.Tensor]) -> th.Tensor:
        """``(B, context_dim)``: the PointNet encoding of the shape point set."""
        mask = obs["shape_mask"]
        batch = mask.shape[0]
        points = obs["shape_points"].reshape(batch, self.num_points, 3)
        features = self.point_net(points)
        real = (mask > 0.5).unsqueeze(-1)
        pooled = th.where(real, features, th.full_like(features, -th.inf)).amax(dim=1)
        pooled = th.where(real.any(dim=1), pooled, th.zeros_like(pooled))  # an empty set: zeros
        fraction = mask.mean(dim=1, keepdim=True)
        return self.shape_head(th.cat([pooled, fraction], dim=-1))

    def context(self, obs: dict[str, th.Tensor]) -> th.Tensor:
        """Context ``(B, context_dim)``: the view-scoring context joined with the shape encoding."""
        ctx = super().context(obs)
        if self.use_shape:
            ctx = self.shape_context_net(th.cat([ctx, self.shape_encoding(obs)], dim=-1))
        return ctx


__all__ = ["PointNetViewScoringExtractor"]
