"""What a robot must offer the clutter world, the reachability queries and the grasp trials.

:class:`Robot` is the one interface :class:`~vpenv.robot.Reachability`,
:class:`~vpenv.robot.GraspExecutor`, :class:`~vpenv.clutter.ClutterWorld` and the env's wrist
arm (:mod:`vpenv.envs.robot_views`) use; nothing there names a robot. Two implement it:

* ``"panda"``: :class:`~vpenv.robot.PandaArm`, the Franka Panda on a fixed base beside the table
  (7 arm joints, IK, collision checks against itself and the table, the joint error model);
* ``"floating"``: :class:`~vpenv.robot.FloatingHand`, the Panda hand alone, a free body driven
  by a constraint in the trial world (the VGN/GIGA setting): its joint vector is the hand pose
  itself, every pose is reachable where the hand touches neither the table nor an object.

A robot's *joint vector* is whatever it is commanded with (``num_joints`` floats): the Panda's
seven joint angles, the floating hand's twelve pose coordinates. Everything else speaks in world
poses: forward kinematics (:meth:`Robot.hand_pose`, :meth:`Robot.camera_pose`, ...), the hand
frame conventions (``grasp_to_hand``, ``hand_to_tcp``), the camera mount, the hand geometry the
detector and the ground truth use (``hand``).

Reachability asks the robot for a :class:`HandSolver` (:meth:`Robot.solver`): the cheap refusals,
the inverse kinematics of a TCP pose, the collision check of a joint vector and the paths a grasp
is planned along. The grasp trial asks it for a physics copy in the executor's own world
(:meth:`Robot.spawn`), which it then puts at a joint vector (:meth:`Robot.set_joints`) and
drives (:meth:`Robot.drive`: position targets for the joints, the fingers' target and force).

:func:`robot_class` and :func:`make_robot` turn a spec into a robot: a name of :data:`ROBOTS`,
``"module:factory"`` (your own, e.g. a subclass of either), or the factory itself. A factory is
called as ``factory(scene, intrinsics=...)`` and has a ``hand`` attribute (the detector's hand is
built before any scene).
"""

from __future__ import annotations

import importlib
from contextlib import AbstractContextManager
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:  # annotations only: the implementations import this module's users
    from vpenv.grasp.hand import HandGeometry
    from vpenv.robot.errors import RoundErrors
    from vpenv.robot.ik import Reach, ReachParams
    from vpenv.sim.intrinsics import CameraIntrinsics
    from vpenv.sim.scene import Scene

FloatArray = NDArray[np.float64]

#: The robots known by name (``robot=`` of the envs, ``--robot`` of ``vpenv experiment clutter``).
ROBOTS = ("panda", "floating")


@runtime_checkable
class HandSolver(Protocol):
    """A robot's inverse kinematics and collision checks in its scene (one per
    :class:`~vpenv.robot.Reachability`, made by :meth:`Robot.solver`)."""

    def precheck(self, position: FloatArray, tcp_target: FloatArray) -> str | None:
        """A refusal of :data:`~vpenv.robot.REASONS` found without IK (``position``: the
        requested frame's origin), else ``None``."""
        ...

    def solve_tcp(self, tcp_target: ArrayLike, ignore: tuple[int, ...] = ()) -> Reach:
        """Reachability of a TCP pose (IK, limits, collisions; bodies in ``ignore`` not checked).
        The robot's joints are as before afterwards."""
        ...

    def collision(
        self, joints: ArrayLike, fingers: float | None = None, ignore: tuple[int, ...] = (), margin: float | None = None
    ) -> str | None:
        """``None`` when the robot at ``joints`` (fingers at ``fingers``, default open) touches
        nothing, else the reason; leaves the robot at ``joints``."""
        ...

    def line(self, joints: FloatArray, start: FloatArray, goal: FloatArray, step: float, partial: bool = False):
        """Joint vectors ``(n, num_joints)`` along a straight line of the grasp frame from
        ``start`` (realised by ``joints``) to ``goal`` (same orientation), one every ``step`` m;
        ``None`` when a waypoint cannot be reached (with ``partial``: the waypoints before it)."""
        ...

    def joint_line(self, start: FloatArray, goal: FloatArray, step: float) -> FloatArray:
        """The joint vectors ``(n, num_joints)`` the robot passes from ``start`` to ``goal`` (goal
        last), to be collision-checked."""
        ...


@runtime_checkable
class Robot(Protocol):
    """A robot with a wrist camera in a :class:`~vpenv.sim.Scene` (module docstring).

    Attributes:
        name: the robot's name (``"panda"``, ``"floating"``, ...).
        hand: the gripper as a vpenv hand (the detector's, the ground truth's).
        scene, client, body_id: where it lives.
        num_joints: length of a joint vector.
        lower, upper: ``(num_joints,)`` joint limits.
        ready: ``(num_joints,)`` the home pose (where a round starts).
        camera_mount: ``(4, 4)`` hand -> wrist camera (OpenCV frame).
        intrinsics: the wrist camera's.
        grasp_to_hand, hand_to_tcp: ``(4, 4)`` grasp frame -> hand frame, hand frame -> TCP.
        finger_open: each finger's travel when open (m).
        finger_links: the fingers' link indices (contacts, the fingers' targets).
        friction_links: the links that get the grip friction in a trial.
        joint_errors: whether the error model's joint offsets (encoder bias, compliance) apply;
            the camera mount error and the depth scale apply to every robot.
    """

    name: str
    hand: HandGeometry
    scene: Scene
    body_id: int
    num_joints: int
    lower: FloatArray
    upper: FloatArray
    ready: FloatArray
    camera_mount: FloatArray
    intrinsics: CameraIntrinsics
    grasp_to_hand: FloatArray
    hand_to_tcp: FloatArray
    finger_open: float
    finger_links: tuple[int, ...]
    friction_links: tuple[int, ...]
    joint_errors: bool

    @property
    def client(self) -> Any: ...

    # -- state
    def set_joints(self, joints: ArrayLike, fingers: float | None = None) -> None:
        """Put the robot (kinematically) at ``joints`` and, when given, each finger at ``fingers``."""
        ...

    def set_finger_positions(self, values: ArrayLike) -> None:
        """Put each finger (kinematically) at its value of ``values``."""
        ...

    def joint_positions(self) -> FloatArray:
        """The joint vector the simulation holds now."""
        ...

    def finger_positions(self) -> FloatArray:
        """Each finger's travel now (m)."""
        ...

    def in_limits(self, joints: ArrayLike, tolerance: float = 1e-6) -> NDArray[np.bool_]:
        """Whether joint vectors ``(..., num_joints)`` respect the limits."""
        ...

    # -- kinematics (batched over joint vectors)
    def hand_pose(self, joints: ArrayLike) -> FloatArray: ...

    def tcp_pose(self, joints: ArrayLike) -> FloatArray: ...

    def grasp_pose(self, joints: ArrayLike) -> FloatArray: ...

    def camera_pose(self, joints: ArrayLike, mount: ArrayLike | None = None) -> FloatArray: ...

    def hand_from_grasp(self, grasp_poses: ArrayLike) -> FloatArray: ...

    def true_joints(self, commanded: ArrayLike, errors: RoundErrors | None) -> FloatArray:
        """Where the robot truly stands when commanded to ``commanded`` with the round's error
        (``commanded`` itself without one, or when ``joint_errors`` is false)."""
        ...

    # -- reachability and trials
    def solver(self, params: ReachParams, stats: dict[str, int]) -> HandSolver:
        """The robot's IK and collision checks (counting into ``stats``)."""
        ...

    def spawn(self, scene: Scene) -> Robot:
        """A physics copy of this robot in another world (a grasp trial's), at the same base,
        without visual shapes."""
        ...

    def drive(
        self,
        joints: ArrayLike,
        fingers: float | None = None,
        finger_force: float = ...,
        finger_speed: float = ...,
        position_gain: float = ...,
    ) -> None:
        """Position targets: the joints towards ``joints``; the fingers, when given, towards
        ``fingers`` with ``finger_force`` at ``finger_speed``."""
        ...

    # -- rendering
    @property
    def visible(self) -> bool: ...

    def show(self, visible: bool) -> None: ...

    def hidden(self) -> AbstractContextManager[None]: ...

    def remove(self) -> None: ...


class RobotFactory(Protocol):
    """A robot factory: ``factory(scene, intrinsics=...)`` -> :class:`Robot`, with a ``hand``
    attribute (a robot class is one)."""

    @property
    def hand(self) -> HandGeometry: ...

    def __call__(self, scene: Scene, *, intrinsics: CameraIntrinsics | None = None) -> Robot: ...


def robot_class(spec: str | RobotFactory) -> RobotFactory:
    """The factory a robot spec names (module docstring); a one-line ``ValueError`` for an
    unknown name, a ``module:factory`` that does not import, or a factory without ``hand``."""
    if callable(spec):
        factory = spec
    elif not isinstance(spec, str):
        raise ValueError(f"robot must be one of {ROBOTS}, 'module:factory' or a factory, got {spec!r}")
    elif spec == "panda":
        from vpenv.robot.arm import PandaArm

        factory = PandaArm
    elif spec == "floating":
        from vpenv.robot.floating import FloatingHand

        factory = FloatingHand
    elif ":" in spec:
        module, _, attribute = spec.partition(":")
        try:
            factory = getattr(importlib.import_module(module), attribute)
        except (ImportError, AttributeError) as exc:
            raise ValueError(f"robot {spec!r} does not load: {exc}") from None
    else:
        raise ValueError(f"unknown robot {spec!r}; choose from {ROBOTS} or give 'module:factory'")
    if not callable(factory) or getattr(factory, "hand", None) is None:
        raise ValueError(f"robot {spec!r} is no robot factory (a callable with a hand attribute)")
    return factory


def robot_hand(spec: str | RobotFactory) -> HandGeometry:
    """The hand geometry of the robot ``spec`` names (no scene needed)."""
    return robot_class(spec).hand


def make_robot(spec: str | RobotFactory, scene: Scene, intrinsics: CameraIntrinsics | None = None) -> Robot:
    """The robot ``spec`` names, loaded into ``scene`` (``TypeError`` when the factory's result
    is not a :class:`Robot`)."""
    robot = robot_class(spec)(scene, intrinsics=intrinsics)
    if not isinstance(robot, Robot):
        raise TypeError(f"robot {spec!r} made a {type(robot).__name__}, which is not a vpenv.robot.Robot")
    return robot


def check_robot(robot: Any, what: str = "robot") -> Robot:
    """``robot`` when it implements :class:`Robot`, else a ``TypeError``."""
    if not isinstance(robot, Robot):
        raise TypeError(f"{what} must be a vpenv.robot.Robot (e.g. a PandaArm), got {type(robot).__name__}")
    return robot


__all__ = [
    "ROBOTS",
    "HandSolver",
    "Robot",
    "RobotFactory",
    "check_robot",
    "make_robot",
    "robot_class",
    "robot_hand",
]
