"""The floating Panda hand (vpenv.robot.floating): its kinematics are the commanded pose, it
reaches every pose above the table where the hand touches nothing, it grasps in physics driven by
a constraint, the error model's joint offsets pass it by, and both envs and the clutter command
take ``robot="floating"``."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from _clutter_helpers import TINY
from _env_helpers import SMALL, assert_env_checks_clean

import vpenv  # noqa: F401  (registers the ids)
from vpenv.geometry import look_at, make_pose
from vpenv.objects import load_object_set
from vpenv.robot import (
    CAMERA_MOUNT,
    FLOATING_READY,
    READY,
    FloatingHand,
    GraspExecutor,
    PandaArm,
    Reachability,
    RoundErrors,
    joints_to_pose,
    place_box_with_true_grasp,
    pose_to_joints,
)
from vpenv.robot.arm import FINGER_JOINTS, HAND_TO_TCP
from vpenv.sim import Scene

FLOATING = {**SMALL, "robot": "floating", "num_views": 16}


@pytest.fixture(scope="module")
def scene():
    with Scene() as s:
        yield s


@pytest.fixture(scope="module")
def hand(scene):
    h = FloatingHand(scene)
    yield h
    h.remove()


def _down(position) -> np.ndarray:
    """A hand pose at ``position`` pointing straight down."""
    return make_pose(np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]), position)


def test_joint_vector_is_the_hand_pose_exactly(hand):
    rng = np.random.default_rng(0)
    poses = np.stack([look_at(rng.uniform(-0.4, 0.4, 3) + [0, 0, 0.6], rng.uniform(-0.1, 0.1, 3)) for _ in range(5)])
    q = pose_to_joints(poses)
    assert q.shape == (5, 12)
    np.testing.assert_array_equal(joints_to_pose(q), poses)
    np.testing.assert_array_equal(hand.hand_pose(q), poses)  # forward kinematics = the commanded pose
    np.testing.assert_allclose(hand.camera_pose(q[0]), poses[0] @ CAMERA_MOUNT, atol=1e-15)
    np.testing.assert_allclose(hand.tcp_pose(q[0]), poses[0] @ HAND_TO_TCP, atol=1e-15)
    assert hand.in_limits(q).all() and hand.num_joints == 12
    np.testing.assert_array_equal(hand.ready, FLOATING_READY)
    with pytest.raises(ValueError, match="12 values"):
        joints_to_pose(np.zeros(7))


def test_the_hand_in_the_simulation_is_the_arms_hand(scene, hand):
    """Put at the arm's hand pose, the floating hand's frame and fingers are the arm's links, with
    the arm's dynamics."""
    arm = PandaArm(scene)
    try:
        arm.set_joints(READY, fingers=0.03)
        hand.set_joints(pose_to_joints(arm.hand_pose(READY)), fingers=0.03)
        np.testing.assert_allclose(joints_to_pose(hand.joint_positions()), arm.hand_pose(READY), atol=1e-7)
        for arm_link, hand_link in zip(FINGER_JOINTS, hand.finger_links):
            np.testing.assert_allclose(hand.link_pose(hand_link), arm.link_pose(arm_link), atol=1e-7)
        np.testing.assert_allclose(hand.finger_positions(), [0.03, 0.03])
        # the trial's copy has the arm's links: masses, inertia, frictions, the fingers' contacts, margins
        client, trial = scene.client, hand.spawn(scene)
        for arm_link, hand_link in zip((8, *FINGER_JOINTS), (-1, *trial.finger_links)):
            assert client.getDynamicsInfo(arm.body_id, arm_link) == client.getDynamicsInfo(trial.body_id, hand_link)
        trial.remove()
    finally:
        arm.remove()
        hand.set_joints(hand.ready, fingers=hand.finger_open)


def test_every_view_above_the_table_is_reachable(scene, hand):
    reach = Reachability(hand)
    centre = np.array([0.0, 0.0, 0.05])
    # anywhere around the table, also behind where the arm's base stands and far away
    for position in ([-0.9, 0.0, 0.4], [0.0, 0.6, 0.3], [0.3, -0.3, 0.2], [1.5, 0.0, 1.0]):
        answer = reach.view(position, centre)
        assert answer.reachable and answer.reason == "ok", (position, answer.reason)
        np.testing.assert_allclose(hand.camera_pose(answer.joints), look_at(position, centre), atol=1e-12)
        assert answer.position_error == 0.0 and answer.angle_error == 0.0
    arm_reach = Reachability(PandaArm(scene))  # the arm cannot stand behind its own base
    assert not arm_reach.view([-0.9, 0.0, 0.4], centre).reachable
    arm_reach.arm.remove()


def test_a_hand_in_the_table_or_below_it_is_refused(scene, hand):
    reach = Reachability(hand)
    low = reach.hand(_down([0.0, 0.0, 0.05]))  # the fingers reach 0.11 m beyond the hand frame
    assert not low.reachable and low.reason == "table_collision"
    below = reach.hand(_down([0.0, 0.0, -0.3]))
    assert not below.reachable and below.reason == "table_collision"
    assert reach.hand(_down([0.0, 0.0, 0.2])).reachable


def test_an_object_in_the_hand_is_refused_unless_ignored(scene, hand):
    placed = scene.add_object(load_object_set("boxes")[0], np.random.default_rng(0))
    try:
        reach = Reachability(hand)
        top = placed.mesh_world.bounds[1, 2]
        pose = _down([*placed.position[:2], top + 0.02])  # the fingers deep in the box
        assert reach.hand(pose).reason == "object_collision"
        assert reach.hand(pose, ignore=(placed.body_id,)).reachable
    finally:
        scene.remove_object(placed)


def test_the_floating_hand_lifts_a_box_and_leaves_the_scene():
    with Scene() as scene:
        hand = FloatingHand(scene)
        placed, grasp = place_box_with_true_grasp(scene, load_object_set("boxes"), np.random.default_rng(0))
        before = hand.joint_positions(), placed.pose.copy()
        with GraspExecutor(hand) as executor:
            outcome = executor.execute(grasp, target=placed)
        assert outcome.success and outcome.cause == "ok", outcome.cause
        assert outcome.lift >= 0.10 and outcome.finger_contacts == 2 and outcome.held == placed.body_id
        np.testing.assert_allclose(outcome.executed, outcome.planned, atol=1e-12)  # no joints to err
        assert np.linalg.norm(outcome.measured[:3, 3] - outcome.planned[:3, 3]) < 0.005  # the constraint tracks
        np.testing.assert_allclose(hand.joint_positions(), before[0], atol=1e-9)  # the scene's hand restored
        np.testing.assert_array_equal(placed.pose, before[1])
        # a grasp inside the table is a planning refusal, as for the arm
        deep = grasp.copy()
        deep[2, 3] -= 0.2
        assert GraspExecutor(hand).execute(deep, target=placed).cause == "unreachable_grasp"


def test_joint_errors_pass_the_floating_hand_by_and_the_mount_error_applies(scene, hand):
    mount_error = make_pose(np.eye(3), [0.0, 0.01, 0.0])
    errors = RoundErrors(joint_bias=np.full(7, 0.05), mount_error=mount_error, compliance=np.full(7, 0.01))
    q = pose_to_joints(_down([0.1, 0.0, 0.4]))
    assert not hand.joint_errors
    np.testing.assert_array_equal(hand.true_joints(q, errors), q)
    np.testing.assert_array_equal(errors.executed_grasp_pose(hand, q), hand.grasp_pose(q))
    np.testing.assert_allclose(errors.true_camera_pose(hand, q), hand.camera_pose(q) @ mount_error, atol=1e-15)
    moved = errors.perception_transform(hand, q)
    assert np.linalg.norm(moved[:3, 3]) > 0.005  # the cloud is misregistered by the mount alone
    arm = PandaArm(scene)
    try:  # the arm's rule: commanded - bias - sag
        np.testing.assert_array_equal(arm.true_joints(READY, errors), errors.true_joints(READY))
        assert arm.joint_errors and np.abs(arm.true_joints(READY, errors) - READY).max() > 0.04
    finally:
        arm.remove()


def test_viewpoint_env_checkers_pass_with_the_floating_hand():
    assert_env_checks_clean(**FLOATING)


def test_viewpoint_env_masks_nothing_the_floating_hand_can_see():
    env = gym.make("ViewpointGrasp-v0", **FLOATING).unwrapped
    try:
        for seed in (0, 1):
            _, info = env.reset(seed=seed)
            feasible = env.views.feasible(env._ep.centre)
            np.testing.assert_array_equal(env.action_masks(), feasible)  # the height rule alone
            assert info["reachable_views"] == int(feasible.sum())
            index = int(np.flatnonzero(feasible)[0])
            _, _, _, _, info = env.step(index)
            assert info["view_reachable"] is True
            camera = env.robot.arm.camera_pose(env._ep.reach[index].joints)
            np.testing.assert_allclose(camera[:3, 3], env.views.camera_positions(env._ep.centre)[index], atol=1e-12)
        assert isinstance(env.robot.arm, FloatingHand)
    finally:
        env.close()


def _clutter_env():
    from vpenv.clutter import ClutterConfig

    return gym.make("ViewpointGraspClutter-v0", clutter=ClutterConfig(**TINY, robot="floating"), num_views=4)


def test_clutter_env_plays_an_episode_with_the_floating_hand():
    """The fast variant of the checkers below: spaces, a reset, views and the execute step."""
    env = _clutter_env()
    try:
        obs, info = env.reset(seed=0)
        assert env.observation_space.contains(obs)
        assert isinstance(env.unwrapped.world.arm, FloatingHand)
        while True:
            legal = np.flatnonzero(env.unwrapped.action_masks())
            obs, reward, terminated, truncated, info = env.step(int(legal[0]))
            assert env.observation_space.contains(obs) and np.isfinite(reward)
            if terminated or truncated:
                break
    finally:
        env.close()


@pytest.mark.slow
def test_clutter_env_checkers_pass_with_the_floating_hand():
    from gymnasium.utils.env_checker import check_env as gym_check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = _clutter_env()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            gym_check_env(env.unwrapped)
            sb3_check_env(env)
    finally:
        env.close()


def test_clutter_command_takes_the_robot():
    from vpenv.cli import build_parser
    from vpenv.experiments.clutter_report import protocol_config

    args = build_parser().parse_args(["experiment", "clutter", "--out", "x", "--protocol", "vgn-pile"])
    assert args.robot == "panda"
    args = build_parser().parse_args(["experiment", "clutter", "--out", "x", "--robot", "floating"])
    assert args.robot == "floating"
    config = protocol_config("vgn-pile", robot="floating")
    assert config.robot == "floating" and config.to_dict()["robot"] == "floating"
    with pytest.raises(SystemExit):
        build_parser().parse_args(["experiment", "clutter", "--out", "x", "--robot", "baxter"])
