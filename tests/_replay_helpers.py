"""Replays for the tests: :func:`make_synthetic_replay`, the real spaces with a known reward and no
simulator (training pipelines smoke-tested in seconds)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from vpenv import geometry
from vpenv.envs.replay_data import OUTCOME_FIELDS, ReplayData


def make_synthetic_replay(
    num_episodes: int,
    num_views: int,
    rng: np.random.Generator,
    include_depth: bool = False,
    depth_size: int = 36,
    min_elevation: float = 0.2,
    masked_fraction: float = 0.2,
    shape_points: int = 0,
) -> ReplayData:
    """A replay with the real spaces whose reward is a known function of the view (no simulator).

    For smoke-testing training pipelines in seconds: random target rotations, the fixed
    hemisphere of candidate views expressed in each target's frame, a ``masked_fraction`` of the
    views masked (never view 0), and reward ``max(0, -d_x)`` for the view direction ``d`` in the grasp
    frame (head-on views are best), ``is_success = reward >= 0.5``. The card says it is synthetic.
    """
    if num_episodes < 1 or num_views < 1:
        raise ValueError(f"need at least one episode and one view, got {num_episodes}, {num_views}")
    if not 0.0 <= masked_fraction < 1.0:
        raise ValueError(f"masked_fraction must be in [0, 1), got {masked_fraction}")
    world = geometry.fibonacci_hemisphere(num_views, min_elevation)
    rot = Rotation.random(num_episodes, random_state=rng).as_matrix()
    directions = np.einsum("kj,nji->nki", world, rot)  # R^T d for each episode
    theta, phi = geometry.direction_to_angles(directions)
    mask = rng.random((num_episodes, num_views)) >= masked_fraction
    mask[:, 0] = True
    category = np.zeros((num_episodes, 3), dtype=np.float32)
    category[np.arange(num_episodes), rng.integers(0, 2, num_episodes)] = 1.0
    observations: dict[str, NDArray] = {
        "target_position": rng.uniform(-0.2, 0.2, (num_episodes, 3)).astype(np.float32),
        "target_rotation": geometry.rotation_to_6d(rot).astype(np.float32),
        "category": category,
        "view_directions": directions.reshape(num_episodes, -1).astype(np.float32),
        "view_angles": np.stack([theta, phi], axis=-1).reshape(num_episodes, -1).astype(np.float32),
        "action_mask": mask.astype(np.float32),
    }
    if include_depth:
        observations["depth"] = rng.integers(0, 256, (num_episodes, 1, depth_size, depth_size), dtype=np.uint8)
    if shape_points:
        points = rng.uniform(-0.57, 0.57, (num_episodes, shape_points, 3))
        valid = np.arange(shape_points)[None] < rng.integers(1, shape_points + 1, (num_episodes, 1))
        observations["shape_points"] = (
            np.where(valid[..., None], points, 0.0).reshape(num_episodes, -1).astype(np.float32)
        )
        observations["shape_mask"] = valid.astype(np.float32)
    reward = np.where(mask, np.clip(-directions[..., 0], 0.0, 1.0), 0.0)
    outcomes = {name: np.zeros((num_episodes, num_views), dtype=dtype) for name, dtype in OUTCOME_FIELDS.items()}
    outcomes["reward"] = reward.astype(np.float32)
    outcomes["true_positives"] = np.round(reward * 10).astype(np.int32)
    outcomes["positives"] = np.where(mask, 10, 0).astype(np.int32)
    outcomes["detections"] = outcomes["positives"].copy()
    outcomes["accuracy"] = reward.astype(np.float32)
    outcomes["is_success"] = reward >= 0.5
    outcomes["empty_view"] = ~mask
    outcomes["view_theta"] = theta.astype(np.float32)
    outcomes["view_phi"] = phi.astype(np.float32)
    card = {
        "kind": "synthetic replay (reward = max(0, -d_x)); not simulator data",
        "episodes": num_episodes,
        "env_kwargs": {},
    }
    return ReplayData(observations, outcomes, np.arange(num_episodes, dtype=np.int64), card)
