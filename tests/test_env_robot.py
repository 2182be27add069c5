"""``ViewpointGrasp-v0(robot="panda")``: the wrist camera on a Franka Panda (vpenv.envs.robot_views)."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
from _env_helpers import SMALL, assert_env_checks_clean

import vpenv  # noqa: F401  (registers the ids)
from vpenv.envs.robot_views import WristArm
from vpenv.policies import make_policy
from vpenv.robot import BASE_POSITION

ROBOT = {**SMALL, "robot": "panda", "num_views": 16}


@pytest.fixture(scope="module")
def env():
    e = gym.make("ViewpointGrasp-v0", **ROBOT).unwrapped
    yield e
    e.close()


def test_gymnasium_and_sb3_check_env_without_warnings():
    assert_env_checks_clean(**ROBOT)


def test_the_mask_is_the_reachable_views(env):
    obs, info = env.reset(seed=0)
    ep = env._ep
    mask = env.action_masks()
    feasible = env.views.feasible(ep.centre)
    assert isinstance(env.robot, WristArm)
    assert 0 < mask.sum() < feasible.sum()  # some views are out of the arm's reach, not all
    assert not (mask & ~feasible).any()
    assert info["no_feasible_view"] is False and info["reachable_views"] == int(mask.sum())
    np.testing.assert_array_equal(obs["action_mask"] > 0.5, mask)
    for index, answer in enumerate(ep.reach):
        if feasible[index]:
            assert answer.reachable == mask[index] and (answer.reason == "ok") == mask[index]
            if answer.reachable:  # the camera realised by the joints is at the view, looking at the centre
                camera = env.robot.arm.camera_pose(answer.joints)
                position = env.views.camera_positions(ep.centre)[index]
                assert np.linalg.norm(camera[:3, 3] - position) <= 0.005
                look = (ep.centre - position) / np.linalg.norm(ep.centre - position)
                assert camera[:3, 2] @ look >= np.cos(np.radians(3.0))
        else:
            assert answer is None
    # the far, low views (across the object from the arm) are the ones out of reach
    positions = env.views.camera_positions(ep.centre)
    assert positions[~mask & feasible, 0].mean() > positions[mask, 0].mean()


def test_views_behind_the_robot_are_masked():
    e = gym.make("ViewpointGrasp-v0", **{**ROBOT, "standoff": 0.7}).unwrapped
    try:
        e.reset(seed=1)
        positions = e.views.camera_positions(e.target_centre)
        behind = positions[:, 0] < BASE_POSITION[0]
        assert behind.any()
        assert not e.action_masks()[behind].any()
        assert all(e._ep.reach[i].reason == "behind_base" for i in np.flatnonzero(behind))
    finally:
        e.close()


def test_policies_choose_among_reachable_views(env):
    obs, _ = env.reset(seed=2)
    mask = env.action_masks()
    for spec in ("head-on", "oracle", "smart", "random"):
        policy = make_policy(spec, env)
        policy.reset(seed=0)
        assert mask[int(policy.act(obs))], spec


def test_an_unreachable_view_gives_reward_0_and_no_exception(env):
    env.reset(seed=0)
    mask = env.action_masks()
    masked = int(np.flatnonzero(~mask)[0])
    reward, info = env.evaluate_view(masked)
    assert reward == 0.0 and info["view_reachable"] is False and info["detections"] == 0
    _, reward, terminated, _, info = env.step(masked)
    assert reward == 0.0 and terminated and info["view_reachable"] is False and not info["no_feasible_view"]
    env.reset(seed=0)
    _, _, _, _, info = env.step(int(np.flatnonzero(mask)[0]))
    assert info["view_reachable"] is True and info["no_feasible_view"] is False
    env.reset(seed=0)
    with pytest.raises(ValueError, match="out of range"):
        env.step(99)  # a malformed action is still an error


def test_no_reachable_view_ends_the_episode_with_reward_0():
    # at 1.5 m every view in front of the base is beyond the wrist's reach, the others behind it
    e = gym.make("ViewpointGrasp-v0", **{**ROBOT, "standoff": 1.5, "include_depth": True}).unwrapped
    try:
        obs, info = e.reset(seed=0)
        assert info["no_feasible_view"] is True and info["reachable_views"] == 0
        assert not obs["action_mask"].any() and not e.action_masks().any()
        assert obs in e.observation_space  # the depth observation comes from a view above the table
        _, reward, terminated, truncated, info = e.step(0)
        assert reward == 0.0 and terminated and not truncated
        assert info["no_feasible_view"] is True and info["view_reachable"] is False
        with pytest.raises(RuntimeError, match="episode is over"):
            e.step(0)
    finally:
        e.close()


def test_the_arm_is_never_in_a_wrist_render_nor_in_the_cloud(env):
    env.reset(seed=0)
    index = int(np.flatnonzero(env.action_masks())[0])
    arm = env.robot.arm
    position = env.views.camera_positions(env.target_centre)[index]
    joints = env._ep.reach[index].joints
    with env.robot.shown(joints):  # even with the arm visible and holding the camera there
        image = env.camera.render(env.scene, position, env.target_centre)
    assert not (image.segmentation == arm.body_id).any()  # the fingers stay out of the field of view
    hidden = env.camera.render(env.scene, env.views.camera_positions(env.target_centre)[index], env.target_centre)
    assert not (hidden.segmentation == arm.body_id).any()
    assert arm.body_id not in {o.body_id for o in env.scene.objects}  # so never in the detector's cloud


def test_rgb_array_shows_the_arm_at_the_last_view():
    e = gym.make("ViewpointGrasp-v0", **ROBOT, render_mode="rgb_array").unwrapped
    try:
        e.reset(seed=0)
        ready = e.render()
        index = int(np.flatnonzero(e.action_masks())[0])
        e.step(index)
        after = e.render()
        assert ready.shape == after.shape == (240, 320, 3)
        assert (np.abs(ready.astype(int) - after.astype(int)).sum(axis=2) > 30).mean() > 0.01  # the arm moved
        assert not e.robot.arm.visible  # shown only while the picture is drawn
        np.testing.assert_allclose(e.robot.arm.joint_positions(), e.robot.arm.ready, atol=1e-9)
    finally:
        e.close()


def test_pickled_robot_env_repeats_the_episode(env):
    env.reset(seed=4)
    clone = pickle.loads(pickle.dumps(env))
    try:
        np.testing.assert_array_equal(clone.action_masks(), env.action_masks())
        index = int(np.flatnonzero(env.action_masks())[0])
        assert clone.evaluate_view(index)[0] == env.evaluate_view(index)[0]
    finally:
        clone.close()


def test_robot_option_errors():
    with pytest.raises(ValueError, match="robot"):
        gym.make("ViewpointGrasp-v0", **{**SMALL, "robot": "baxter"})
    with pytest.raises(ValueError, match="discrete"):
        gym.make("ViewpointGrasp-v0", **{**SMALL, "robot": "panda", "action_type": "continuous"})


def test_first_view_target_is_taken_from_a_view_the_arm_reaches():
    env = gym.make("ViewpointGrasp-v0", **{**ROBOT, "target": "first_view"}).unwrapped
    checked = 0
    try:
        for seed in range(3):
            env.reset(seed=seed)
            position = env._ep.target.first_view_position
            if position is None:  # no target at all is a defined outcome too
                continue
            look = np.asarray(env._scene.objects[0].mesh_world.bounds).mean(axis=0)
            assert env.robot.reach.view(np.asarray(position), look, rolls=4).reachable
            checked += 1
        assert checked
    finally:
        env.close()
