"""The robot protocol (vpenv.robot.protocol): both robots implement it, bad robots are refused in
one line, and a robot defined here (the floating hand with its camera on the other side and a low
ceiling) plugs into the clutter world by its ``module:factory`` name and plays an attempt."""

from __future__ import annotations

import numpy as np
import pytest
from _clutter_helpers import TINY

from vpenv.clutter import ClutterConfig, ClutterSession
from vpenv.envs.config import ViewpointGraspConfig
from vpenv.envs.robot_views import WristArm
from vpenv.experiments.clutter_rounds import EnvPlayer
from vpenv.geometry import make_pose
from vpenv.robot import (
    PANDA_HAND,
    ROBOTS,
    FloatingHand,
    GraspExecutor,
    PandaArm,
    Reachability,
    Robot,
    joints_to_pose,
    make_robot,
    robot_class,
    robot_hand,
)
from vpenv.robot.floating import FloatingSolver
from vpenv.sim import Scene

#: The camera on the hand's other side (-x), turned half a turn about its optical axis.
SIDE_MOUNT = make_pose(np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), [-0.065, 0.0, 0.03])
#: The test robot reaches nothing higher than this (m).
CEILING = 0.42


class CeilingSolver(FloatingSolver):
    """The floating hand's reachability under a low ceiling: a fixed rule, counted."""

    def __init__(self, hand, params, stats) -> None:
        super().__init__(hand, params, stats)
        self.refused = 0

    def precheck(self, position, tcp_target):
        if float(position[2]) > CEILING:
            self.refused += 1
            return "out_of_reach"
        return super().precheck(position, tcp_target)


class SideCameraHand(FloatingHand):
    """A test robot: the floating hand with :data:`SIDE_MOUNT` and :class:`CeilingSolver`."""

    name = "side-camera-hand"

    def __init__(self, scene, camera_mount=None, intrinsics=None, **kwargs) -> None:
        super().__init__(scene, SIDE_MOUNT if camera_mount is None else camera_mount, intrinsics, **kwargs)

    def solver(self, params, stats):
        return CeilingSolver(self, params, stats)


class NotARobot:
    hand = PANDA_HAND

    def __init__(self, scene, intrinsics=None) -> None:
        self.scene = scene


def test_both_robots_and_the_test_robot_implement_the_protocol():
    assert ROBOTS == ("panda", "floating")
    with Scene() as scene:
        for spec, cls in (
            ("panda", PandaArm),
            ("floating", FloatingHand),
            (f"{__name__}:SideCameraHand", SideCameraHand),
        ):
            robot = make_robot(spec, scene)
            assert isinstance(robot, cls) and isinstance(robot, Robot)
            assert robot.ready.shape == (robot.num_joints,) and robot.hand is PANDA_HAND
            assert robot_class(spec) is cls and robot_hand(spec) is PANDA_HAND
            np.testing.assert_allclose(
                robot.camera_pose(robot.ready), robot.hand_pose(robot.ready) @ robot.camera_mount
            )
            assert Reachability(robot).arm is robot
            robot.remove()


def test_bad_robots_are_refused_in_one_line():
    with Scene() as scene:
        for bad in (object(), scene, "panda"):
            with pytest.raises(TypeError, match="vpenv.robot.Robot"):
                Reachability(bad)
            with pytest.raises(TypeError, match="vpenv.robot.Robot"):
                GraspExecutor(bad)
        with pytest.raises(TypeError, match="not a vpenv.robot.Robot"):
            make_robot(NotARobot, scene)
    for spec, message in (
        ("baxter", "unknown robot 'baxter'"),
        ("no_such_module_here:Hand", "does not load"),
        (f"{__name__}:CEILING", "no robot factory"),
        (f"{__name__}:Missing", "does not load"),
        (3, "robot must be one of"),
    ):
        with pytest.raises(ValueError, match=message) as info:
            robot_class(spec)
        assert "\n" not in str(info.value)
    with pytest.raises(ValueError, match="unknown robot"):
        ClutterConfig(robot="baxter")
    with pytest.raises(ValueError, match="robot must be one of"):
        ViewpointGraspConfig(robot="baxter")
    with Scene() as scene, pytest.raises(ValueError, match="unknown robot"):
        WristArm(scene, "baxter")


def test_a_robot_of_your_own_plays_an_attempt_in_the_clutter_world():
    """Named ``module:factory`` in the config, the test robot is the round's robot: its camera
    mount places every view, its ceiling refuses the higher cameras, the error model's mount error
    (the only part that applies to a hand without joints) moves its true camera, and the grasp it
    plans is executed in physics."""
    config = ClutterConfig(**TINY, max_attempts=1, robot=f"{__name__}:SideCameraHand")
    session = ClutterSession(config)
    player = EnvPlayer(session)
    with player.open_round(session, "1-2-3", 0) as world:
        assert isinstance(world.arm, SideCameraHand) and isinstance(world.reach.solver, CeilingSolver)
        plan, attempt = player.attempt(world, "1-2-3", np.random.default_rng([config.seed, 0, 0]))
        assert world.reach.solver.refused > 0  # view 1's random cameras above the ceiling were refused
        cameras = [r.camera for r in plan.views if r.reachable]
        assert cameras and all(c[2] <= CEILING + 1e-9 for c in cameras)
        view = plan.view
        np.testing.assert_allclose(view.believed, joints_to_pose(view.joints) @ SIDE_MOUNT, atol=1e-12)
        np.testing.assert_allclose(view.true, view.believed @ world.errors.mount_error, atol=1e-12)
        assert attempt is not None and attempt.cause in (
            "ok",
            "not_lifted",
            "wrong_object",
            "approach_collision",
            "unreachable_pregrasp",
        )
