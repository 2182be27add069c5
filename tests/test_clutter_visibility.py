"""The smart view's line of sight to the target (vpenv.clutter.visibility) and the smart view
with and without it (vpenv.clutter.steps.SmartStep)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from vpenv.clutter.belief import BeliefParams
from vpenv.clutter.steps import AttemptState, SmartParams, SmartStep
from vpenv.clutter.visibility import (
    blocked_rays,
    blockers_outside,
    grasp_region_samples,
    visibility_order,
    visible_fraction,
)
from vpenv.geometry import grasp_centre, make_pose
from vpenv.pointcloud import PointCloud
from vpenv.robot import PANDA_HAND

TARGET = np.array([0.5, 0.0, 0.05])


def _wall(centre, normal, size=0.06, step=0.004) -> np.ndarray:
    """A square of points ``size`` across around ``centre``, facing ``normal``."""
    normal = np.asarray(normal, dtype=np.float64) / np.linalg.norm(normal)
    u = np.cross(normal, [0.0, 0.0, 1.0] if abs(normal[2]) < 0.9 else [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    g = np.arange(-size / 2, size / 2 + 1e-9, step)
    a, b = np.meshgrid(g, g)
    return np.asarray(centre) + a.reshape(-1, 1) * u + b.reshape(-1, 1) * v


def test_a_wall_between_camera_and_target_blocks_an_open_line_does_not():
    camera = TARGET + [-0.3, 0.0, 0.0]
    wall = _wall(TARGET + [-0.15, 0.0, 0.0], [1.0, 0.0, 0.0])
    assert blocked_rays(camera, TARGET, wall, 0.01).tolist() == [[True]]
    other = TARGET + [0.0, 0.0, 0.3]  # from above: the wall is beside the line
    assert blocked_rays(other, TARGET, wall, 0.01).tolist() == [[False]]
    assert blocked_rays(camera, TARGET, np.zeros((0, 3)), 0.01).tolist() == [[False]]
    # a wall behind the target, or behind the camera, is no obstacle
    behind = _wall(TARGET + [0.1, 0.0, 0.0], [1.0, 0.0, 0.0])
    beyond = _wall(camera + [-0.05, 0.0, 0.0], [1.0, 0.0, 0.0])
    assert not blocked_rays(camera, TARGET, np.concatenate([behind, beyond]), 0.01).any()
    # a single stray point needs min_points 1 to block, not 2
    stray = (TARGET + [-0.15, 0.0, 0.0])[None]
    assert blocked_rays(camera, TARGET, stray, 0.01)[0, 0]
    assert not blocked_rays(camera, TARGET, stray, 0.01, min_points=2)[0, 0]


def test_visible_fraction_counts_the_samples_a_camera_sees():
    camera = TARGET + [-0.3, 0.0, 0.0]
    targets = np.stack([TARGET + [0.0, 0.0, -0.03], TARGET, TARGET + [0.0, 0.0, 0.03], TARGET + [0.0, 0.0, 0.06]])
    # a low wall covers the lower two samples' lines of sight
    low = _wall(TARGET + [-0.15, 0.0, -0.03], [1.0, 0.0, 0.0], size=0.04)
    low = low[low[:, 2] <= TARGET[2] - 0.005]
    cameras = np.stack([camera, TARGET + [0.0, 0.0, 0.3]])
    np.testing.assert_array_equal(visible_fraction(cameras, targets, low, 0.01), [0.5, 1.0])


def test_the_targets_own_points_are_no_obstacle():
    points = np.concatenate([_wall(TARGET + [-0.02, 0, 0], [1, 0, 0], 0.04), _wall(TARGET + [-0.15, 0, 0], [1, 0, 0])])
    kept = blockers_outside(points, TARGET, 0.04)
    assert len(kept) == len(_wall(TARGET + [-0.15, 0, 0], [1, 0, 0]))
    assert np.all(np.linalg.norm(kept - TARGET, axis=1) > 0.04)


def test_grasp_region_samples_lie_between_the_fingers():
    rotation = np.stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]], axis=1)
    grasp = make_pose(rotation, TARGET + [0.0, 0.0, 0.03])
    samples = grasp_region_samples(grasp, PANDA_HAND)
    centre = grasp_centre(grasp, PANDA_HAND.hand_depth)
    assert samples.shape == (7, 3) and np.allclose(samples[0], centre)
    np.testing.assert_allclose(samples[1:].mean(axis=0), centre, atol=1e-12)
    local = (samples - centre) @ rotation  # grasp frame
    assert np.all(np.abs(local[:, 0]) <= 0.25 * PANDA_HAND.hand_depth + 1e-12)
    assert np.all(np.abs(local[:, 1]) <= 0.25 * PANDA_HAND.inner_diameter + 1e-12)
    assert np.all(np.abs(local[:, 2]) <= PANDA_HAND.hand_height)


def test_visibility_order_leaves_out_low_cameras_and_weighs_the_map_against_the_line_of_sight():
    values = np.array([3.0, 2.9, 1.0, 2.0, 2.95])
    visible = np.array([0.0, 1.0, 1.0, 1.0, 1.0])
    heights = np.array([0.35, 0.30, 0.40, 0.30, 0.15])
    order, score = visibility_order(values, visible, heights, 0.20, weight=1.0)
    assert 4 not in order  # below the minimum height, however good
    assert order.tolist() == [1, 3, 0, 2]  # the map's best is blocked: the next best seen first
    np.testing.assert_allclose(score[0], 1.0) and np.testing.assert_allclose(score[2], 1.0)
    # the tie of 0 and 2 (score 1.0 each) goes to the map's better one
    assert order.tolist().index(0) < order.tolist().index(2)
    # weight 0: the map's order alone (above the height)
    assert visibility_order(values, visible, heights, 0.20, weight=0.0)[0].tolist() == [0, 1, 3, 2]
    # equal map values: the line of sight decides, ties by index
    flat = visibility_order(np.ones(3), np.array([0.5, 1.0, 0.5]), np.full(3, 0.3), 0.2)[0]
    assert flat.tolist() == [1, 0, 2]
    assert visibility_order(values, visible, heights, 0.5)[0].tolist() == []
    with pytest.raises(ValueError, match="length"):
        visibility_order(values, visible[:2], heights, 0.2)
    with pytest.raises(ValueError, match="finite"):
        visibility_order(np.array([np.nan]), [1.0], [0.3], 0.2)
    with pytest.raises(ValueError, match="points"):
        blocked_rays(np.zeros((2, 2)), TARGET, np.zeros((0, 3)), 0.01)
    with pytest.raises(ValueError, match="radius"):
        blocked_rays(TARGET + 0.3, TARGET, np.zeros((0, 3)), 0.0)


# ------------------------------------------------------------------------------ the smart view
class _Map:
    """A box map that prefers directions toward the grasp frame's +y (the world's +y for the
    grasp below): low views on the neighbour's side."""

    def query_directions(self, local, map):
        return np.asarray(local)[..., 1]


def _smart_state(points: np.ndarray) -> AttemptState:
    world = SimpleNamespace(view_reach=lambda position, *a, **k: SimpleNamespace(joints=np.zeros(7)))
    runner = SimpleNamespace(hand=PANDA_HAND, belief=BeliefParams(), box_map=_Map())
    state = AttemptState(world, runner, np.random.default_rng(0))
    rotation = np.stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]], axis=1)
    state.grasp = make_pose(rotation, TARGET + [0.0, 0.0, 0.5 * PANDA_HAND.hand_depth])
    state.views = [SimpleNamespace(cloud=PointCloud(points, None, np.zeros(3)))]
    return state


def test_the_smart_view_with_visibility_looks_past_what_blocks_the_maps_best():
    """The map's best directions look from low down on the +y side, where the cloud of a tall
    neighbour stands between them and the target. With visibility, the chosen camera is at
    least 0.2 m up and sees the target; by the map alone it is the map's best direction."""
    centre = TARGET
    # a tall neighbour on the +y side, 6 cm from the target, 25 cm high
    ys, zs = np.meshgrid(np.arange(0.05, 0.09, 0.004), np.arange(0.0, 0.30, 0.004))
    xs = np.arange(-0.10, 0.10001, 0.004)
    neighbour = np.array([[centre[0] + x, centre[1] + y, z] for x in xs for y, z in zip(ys.ravel(), zs.ravel())])
    state = _smart_state(neighbour)
    plain = SmartStep("smart-map", SmartParams(visibility=False)).where(state)
    seen = SmartStep("smart", SmartParams()).where(state)
    assert plain.visibility is None and seen.visibility is not None
    assert seen.position[2] >= 0.2 and seen.visibility["visible"] == 1.0
    samples = grasp_region_samples(state.grasp, PANDA_HAND)
    blockers = blockers_outside(state.seen, grasp_centre(state.grasp, PANDA_HAND.hand_depth), 0.04)
    assert visible_fraction(seen.position, samples, blockers, 0.01)[0] == 1.0
    # the map's own best (the smart-map view) is low on the neighbour's side, and blocked
    assert plain.position[1] > centre[1] + 0.2 and plain.position[2] < 0.2
    assert visible_fraction(plain.position, samples, blockers, 0.01)[0] < 1.0
    assert seen.visibility["map_rank"] > 0 and seen.visibility["order"] == 0
    assert not np.allclose(plain.position, seen.position)
    # with no neighbour both agree where the map's best stands high enough
    empty = _smart_state(np.zeros((0, 3)))
    high = SmartStep("smart", SmartParams(visible_min_height=0.01)).where(empty)
    np.testing.assert_array_equal(high.position, SmartStep("m", SmartParams(visibility=False)).where(empty).position)
    assert high.visibility["map_rank"] == 0 and high.visibility["order"] == 0
