"""The SB3 features extractor and view-scoring policies (policies/features.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from _replay_helpers import make_synthetic_replay
from gymnasium import spaces
from scipy.spatial.transform import Rotation

from vpenv import geometry
from vpenv.envs.observation import make_observation_space
from vpenv.policies.features import (
    MaskableViewScoringPolicy,
    ViewScoringDQNPolicy,
    ViewScoringExtractor,
    ViewScoringPolicy,
    rotation_from_6d,
)


def _batch(num_views: int, include_depth: bool = False, n: int = 5) -> tuple[spaces.Dict, dict[str, th.Tensor]]:
    data = make_synthetic_replay(n, num_views, np.random.default_rng(0), include_depth=include_depth, depth_size=40)
    space = make_observation_space(num_views, include_depth=include_depth, depth_size=40)
    obs = {k: th.as_tensor(v, dtype=th.float32) for k, v in data.observations.items()}
    if include_depth:
        obs["depth"] = obs["depth"] / 255.0  # what SB3's preprocessing does for an image space
    return space, obs


@pytest.mark.parametrize("include_depth", [False, True])
def test_extractor_output_shape(include_depth):
    space, obs = _batch(8, include_depth)
    extractor = ViewScoringExtractor(space, context_dim=16, hidden_dim=24)
    out = extractor(obs)
    assert extractor.features_dim == 8 + 16
    assert out.shape == (5, 24)
    assert th.isfinite(out).all()
    assert extractor.use_depth is include_depth


def test_scores_are_permutation_equivariant_over_views():
    space, obs = _batch(8)
    extractor = ViewScoringExtractor(space, context_dim=16, hidden_dim=24)
    perm = th.as_tensor(np.random.default_rng(3).permutation(8))
    permuted = dict(obs)
    permuted["view_directions"] = obs["view_directions"].reshape(5, 8, 3)[:, perm].reshape(5, -1)
    permuted["view_angles"] = obs["view_angles"].reshape(5, 8, 2)[:, perm].reshape(5, -1)
    permuted["action_mask"] = obs["action_mask"][:, perm]
    with th.no_grad():
        scores = extractor(obs)[:, :8]
        scores_permuted = extractor(permuted)[:, :8]
        context, context_permuted = extractor(obs)[:, 8:], extractor(permuted)[:, 8:]
    th.testing.assert_close(scores_permuted, scores[:, perm])
    th.testing.assert_close(context_permuted, context)


def test_without_the_category_the_scores_do_not_depend_on_the_family():
    space, obs = _batch(8)
    blind = ViewScoringExtractor(space, context_dim=16, hidden_dim=24, use_category=False)
    assert blind.vector_net[0].in_features == 9  # target position and 6D rotation only
    other = dict(obs)
    other["category"] = th.roll(obs["category"], 1, dims=-1)  # every object in another family
    with th.no_grad():
        th.testing.assert_close(blind(other), blind(obs))
        seeing = ViewScoringExtractor(space, context_dim=16, hidden_dim=24)
        assert not th.allclose(seeing(other), seeing(obs))


def test_rotation_from_6d_inverts_rotation_to_6d():
    rot = Rotation.random(6, random_state=np.random.default_rng(1)).as_matrix()
    six = th.as_tensor(geometry.rotation_to_6d(rot), dtype=th.float64)
    np.testing.assert_allclose(rotation_from_6d(six).numpy(), rot, atol=1e-9)


def test_extractor_rejects_foreign_spaces():
    with pytest.raises(TypeError, match="Dict"):
        ViewScoringExtractor(spaces.Box(0, 1, (3,)))
    with pytest.raises(ValueError, match="lacks keys"):
        ViewScoringExtractor(spaces.Dict({"target_position": spaces.Box(-1, 1, (3,))}))


@pytest.mark.parametrize("policy_cls", [ViewScoringPolicy, MaskableViewScoringPolicy])
def test_actor_logits_are_the_view_scores(policy_cls):
    space, obs = _batch(8)
    policy = policy_cls(space, spaces.Discrete(8), lambda _: 1e-3)
    with th.no_grad():
        features = policy.extract_features(obs, policy.pi_features_extractor)
        logits = policy.get_distribution(obs).distribution.logits
    # Categorical normalises logits: equal up to a per-row constant
    th.testing.assert_close(
        logits - logits.logsumexp(-1, keepdim=True), features[:, :8] - features[:, :8].logsumexp(-1, keepdim=True)
    )
    # the initial policy is near uniform (small gain on the scorer's last layer)
    assert float(logits.softmax(-1).max()) < 0.2
    assert not any(p is None for p in policy.optimizer.param_groups[0]["params"])
    n_params = sum(p.numel() for p in policy.parameters())
    assert sum(p.numel() for g in policy.optimizer.param_groups for p in g["params"]) == n_params


def test_dqn_q_values_are_the_view_scores():
    space, obs = _batch(8)
    policy = ViewScoringDQNPolicy(space, spaces.Discrete(8), lambda _: 1e-3)
    with th.no_grad():
        q = policy.q_net(obs)
        features = policy.q_net.extract_features(obs, policy.q_net.features_extractor)
    assert q.shape == (5, 8)
    th.testing.assert_close(q, features[:, :8])


def test_policy_argument_errors():
    space, _ = _batch(8)
    with pytest.raises(ValueError, match="8 views"):
        ViewScoringPolicy(space, spaces.Discrete(6), lambda _: 1e-3)
    with pytest.raises(TypeError, match="Discrete"):
        ViewScoringPolicy(space, spaces.Box(-1, 1, (2,)), lambda _: 1e-3)
    with pytest.raises(ValueError, match="pi"):
        ViewScoringPolicy(space, spaces.Discrete(8), lambda _: 1e-3, net_arch={"pi": [32], "vf": [32]})
    with pytest.raises(ValueError, match="net_arch"):
        ViewScoringDQNPolicy(space, spaces.Discrete(8), lambda _: 1e-3, net_arch=[64])
