"""The robot layer: a robot with a wrist camera beside the table (docs/DESIGN.md section 11).

* :mod:`vpenv.robot.protocol`: :class:`Robot`, what any robot offers (kinematics, hand, camera
  mount, reachability, grasp trials), and :func:`make_robot` (``"panda"``, ``"floating"``, or
  ``"module:factory"``).
* :mod:`vpenv.robot.arm`: the Franka Panda in a :class:`~vpenv.sim.Scene`, its kinematics and camera mount.
* :mod:`vpenv.robot.floating`: the floating Panda hand (no arm; every pose the hand reaches, the
  VGN/GIGA setting).
* :mod:`vpenv.robot.ik`: IK and reachability of grasp and camera poses (collision-checked, cached).
* :mod:`vpenv.robot.grasp_execution`: physical grasp execution and the :data:`PANDA_HAND` preset.
* :mod:`vpenv.robot.errors`: the seeded per-round kinematic/calibration error model (joint bias,
  joint compliance under gravity, camera mount, depth scale).
"""

from vpenv.robot.arm import (
    BASE_POSITION,
    BASE_YAW,
    CAMERA_MOUNT,
    GRASP_TO_HAND,
    PANDA_HAND,
    PANDA_URDF,
    READY,
    PandaArm,
    grasp_from_hand,
    hand_fk,
    hand_from_grasp,
    joint_limits,
    tcp_jacobian,
)
from vpenv.robot.errors import (
    BAXTER_SCALE,
    BAXTER_UNIT,
    ERROR_PRESETS,
    ErrorModel,
    ErrorPreset,
    RoundErrors,
    gravity_torques,
)
from vpenv.robot.floating import FLOATING_READY, FloatingHand, joints_to_pose, pose_to_joints
from vpenv.robot.grasp_execution import (
    CAUSES,
    ExecutionParams,
    GraspExecutor,
    GraspOutcome,
    place_box_with_true_grasp,
    top_down_box_grasp,
)
from vpenv.robot.ik import REASONS, PandaSolver, Reach, Reachability, ReachParams, reachable_mask
from vpenv.robot.protocol import ROBOTS, HandSolver, Robot, check_robot, make_robot, robot_class, robot_hand
from vpenv.sim.dynamics import mass_properties  # re-exported (the executor's masses)

__all__ = [
    "BAXTER_SCALE",
    "BAXTER_UNIT",
    "BASE_POSITION",
    "BASE_YAW",
    "CAMERA_MOUNT",
    "CAUSES",
    "ERROR_PRESETS",
    "FLOATING_READY",
    "GRASP_TO_HAND",
    "PANDA_HAND",
    "PANDA_URDF",
    "READY",
    "REASONS",
    "ROBOTS",
    "ErrorModel",
    "ErrorPreset",
    "ExecutionParams",
    "FloatingHand",
    "GraspExecutor",
    "GraspOutcome",
    "HandSolver",
    "PandaArm",
    "PandaSolver",
    "Reach",
    "ReachParams",
    "Reachability",
    "Robot",
    "RoundErrors",
    "check_robot",
    "grasp_from_hand",
    "gravity_torques",
    "hand_fk",
    "hand_from_grasp",
    "joint_limits",
    "joints_to_pose",
    "make_robot",
    "mass_properties",
    "pose_to_joints",
    "reachable_mask",
    "robot_class",
    "robot_hand",
    "tcp_jacobian",
    "place_box_with_true_grasp",
    "top_down_box_grasp",
]
