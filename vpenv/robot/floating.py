"""The floating Panda hand: a gripper with a wrist camera and no arm (the VGN/GIGA setting).

VGN (Breyer et al. 2020) and GIGA (Jiang et al. 2021) evaluate grasps with a free-flying hand:
whatever pose a grasp asks for, the hand is put there. :class:`FloatingHand` is that robot for
vpenv, a :class:`~vpenv.robot.protocol.Robot` beside :class:`~vpenv.robot.PandaArm`:

* **The body:** the Panda hand and its two fingers: pybullet_data ships no separate hand URDF,
  so the package writes one at run time (:func:`hand_urdf_text`, into the temporary folder) from
  the Panda URDF's hand and finger links and joints as they are (``panda_hand`` 0.81 kg with its
  centre of mass 0.04 m along hand z; the fingers on prismatic joints at hand z 0.0584, 0-0.04 m
  each, 0.1 kg, with the URDF's finger contact parameters), so the hand meets objects as the
  arm's does; the fingers are coupled by a gear constraint as on the arm. The
  hand frame, the grasp frame, the TCP and the wrist camera mount are the arm's
  (:data:`~vpenv.robot.arm.GRASP_TO_HAND`, :data:`~vpenv.robot.arm.HAND_TO_TCP`,
  :data:`~vpenv.robot.arm.CAMERA_MOUNT`), so a view or a grasp is the same pose for either robot.
* **Joint vector:** the hand pose itself, its top three rows row-major (12 floats,
  :func:`pose_to_joints` / :func:`joints_to_pose`): forward kinematics is the commanded pose,
  exactly, and no angle is ever converted.
* **Reachability** (:class:`FloatingSolver`): every pose is reachable unless the hand there (the
  fingers open) touches the table or an object not ignored (``"table_collision"`` /
  ``"object_collision"``), or the requested frame's origin is below the table top
  (``"table_collision"`` without a check). With the clutter world's rule (the objects are left
  out of the robot's own checks) every view and grasp above the table is reachable: the camera
  housing and the hand's sweep are then checked against the believed cloud alone.
* **Grasp trials:** the executor's plan (:class:`~vpenv.robot.GraspExecutor`) with straight
  lines of the hand (exact), and no path to the pre-grasp: the hand is put there, as VGN resets
  its hand at the pre-grasp. In the trial world the hand is a dynamic body held by a fixed
  constraint to the world (``createConstraint``) whose target :meth:`FloatingHand.drive` moves
  (``changeConstraint``, at most :attr:`FloatingHand.max_force` N; VGN's 300 N); the fingers
  close under the arm's finger control.
* **Error model:** no joints, so the error model's joint bias and compliance do not apply
  (:attr:`joint_errors` false: the hand reaches the commanded pose); the camera mount error and
  the depth scale do (:mod:`vpenv.robot.errors`).
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import math
import os
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from functools import cache
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from vpenv import numerics
from vpenv.geometry import invert_pose, make_pose
from vpenv.robot.arm import (
    CAMERA_MOUNT,
    FINGER_OPEN,
    GRASP_TO_HAND,
    HAND_TO_TCP,
    PANDA_HAND,
    RenderVisibility,
    hand_from_grasp,
    urdf_path,
)
from vpenv.robot.ik import Reach, ReachParams, _as_pose
from vpenv.sim.intrinsics import CameraIntrinsics
from vpenv.sim.physics_constants import FINGER_FORCE, FINGER_SPEED
from vpenv.sim.quiet import pybullet
from vpenv.sim.scene import Scene

FloatArray = NDArray[np.float64]

#: The Panda URDF's links and joints the floating hand is made of.
HAND_LINKS = ("panda_hand", "panda_leftfinger", "panda_rightfinger")
HAND_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
#: ``panda_hand``'s centre of mass along hand z (m), from the URDF: PyBullet places and reports a
#: free body by its centre of mass.
HAND_COM_Z = 0.04
#: The floating hand's home: 0.6 m above the table centre, pointing straight down.
FLOATING_READY_POSE = make_pose(np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]), [0.0, 0.0, 0.6])
#: The drive constraint's force limit (N): VGN's.
MAX_FORCE = 300.0


def pose_to_joints(poses: ArrayLike) -> FloatArray:
    """Hand poses ``(..., 4, 4)`` -> the floating hand's joint vectors ``(..., 12)`` (the top three
    rows, row-major)."""
    poses = np.asarray(poses, dtype=np.float64)
    if poses.shape[-2:] != (4, 4):
        raise ValueError(f"expected hand poses (..., 4, 4), got shape {poses.shape}")
    return poses[..., :3, :].reshape(poses.shape[:-2] + (12,)).copy()


def joints_to_pose(joints: ArrayLike) -> FloatArray:
    """The floating hand's joint vectors ``(..., 12)`` -> hand poses ``(..., 4, 4)``."""
    q = np.asarray(joints, dtype=np.float64)
    if q.shape[-1:] != (12,):
        raise ValueError(f"expected floating-hand joint vectors of 12 values (a hand pose), got shape {q.shape}")
    out = np.zeros(q.shape[:-1] + (4, 4))
    out[..., :3, :] = q.reshape(q.shape[:-1] + (3, 4))
    out[..., 3, 3] = 1.0
    return out


#: The floating hand's home as a joint vector.
FLOATING_READY = pose_to_joints(FLOATING_READY_POSE)


def hand_urdf_text() -> str:
    """The floating hand's URDF: the Panda URDF's :data:`HAND_LINKS` and :data:`HAND_JOINTS` as
    they are there (masses, centres of mass, meshes, the fingers' contact parameters), the meshes
    named by absolute path, ``panda_hand`` the root."""
    source = urdf_path()
    root = ET.parse(source).getroot()
    robot = ET.Element("robot", name="panda_floating_hand")
    colour = next((m for m in root.iter("material") if m.find("color") is not None), None)
    if colour is not None:  # the shared material, defined once in the source (on a link left out)
        robot.append(copy.deepcopy(colour))
    links = {link.get("name"): link for link in root.findall("link")}
    joints = {joint.get("name"): joint for joint in root.findall("joint")}
    for name in HAND_LINKS:
        link = copy.deepcopy(links[name])
        for material in link.iter("material"):
            for child in list(material):
                material.remove(child)
        for mesh in link.iter("mesh"):
            mesh.set("filename", str(source.parent / mesh.attrib["filename"].removeprefix("package://")))
        robot.append(link)
    for name in HAND_JOINTS:
        robot.append(copy.deepcopy(joints[name]))
    return ET.tostring(robot, encoding="unicode")


@cache
def hand_urdf_path() -> Path:
    """Where :func:`hand_urdf_text` is written for PyBullet (the temporary folder, one name per
    content, written atomically once: PyBullet keeps every file name it loads, so every load in a
    process uses this one)."""
    text = hand_urdf_text()
    path = Path(tempfile.gettempdir()) / f"vpenv-floating-hand-{hashlib.sha256(text.encode()).hexdigest()[:16]}.urdf"
    if not path.is_file() or path.read_text() != text:
        partial = path.with_name(f"{path.name}.{os.getpid()}.part")
        partial.write_text(text)
        os.replace(partial, path)
    return path


class FloatingSolver:
    """The floating hand's reachability (module docstring): the hand realises every pose; a pose
    is refused where the hand would touch the table or an object."""

    def __init__(self, hand: FloatingHand, params: ReachParams, stats: dict[str, int]) -> None:
        self.hand = hand
        self.params = params
        self.stats = stats

    def precheck(self, position: FloatArray, tcp_target: FloatArray) -> str | None:
        """``"table_collision"`` when ``position`` is below the table top, else ``None``."""
        if self.hand.scene.table_id is not None and float(position[2]) < 0.0:
            return "table_collision"
        return None

    def collision(
        self,
        joints: ArrayLike,
        fingers: float | None = None,
        ignore: tuple[int, ...] = (),
        margin: float | None = None,
    ) -> str | None:
        """``"table_collision"`` / ``"object_collision"`` when the hand at ``joints`` (fingers at
        ``fingers``, default open) penetrates the table / an object not in ``ignore`` deeper than
        ``margin`` (default ``params.collision_margin``), else ``None``. The hand stays at ``joints``."""
        hand, client = self.hand, self.hand.client
        margin = -(self.params.collision_margin if margin is None else margin)
        hand.set_joints(joints, fingers=FINGER_OPEN if fingers is None else fingers)
        table = hand.scene.table_id
        touching = table is not None and table not in ignore
        if touching and any(p[8] < margin for p in client.getClosestPoints(hand.body_id, table, 0.0)):
            return "table_collision"
        for placed in hand.scene.objects:
            if placed.body_id in ignore:
                continue
            if any(p[8] < margin for p in client.getClosestPoints(hand.body_id, placed.body_id, 0.0)):
                return "object_collision"
        return None

    def solve_tcp(self, tcp_target: ArrayLike, ignore: tuple[int, ...] = ()) -> Reach:
        """The hand at ``tcp_target`` (exactly: zero errors), refused only by a collision."""
        tcp_target = _as_pose(tcp_target)
        hand = self.hand
        joints = pose_to_joints(numerics.batched_matmul(tcp_target, invert_pose(hand.hand_to_tcp)))
        saved = hand.joint_positions(), hand.finger_positions()
        try:
            reason = self.collision(joints, ignore=ignore) or "ok"
        finally:
            hand.set_joints(saved[0])
            hand.set_finger_positions(saved[1])
        return Reach(reason == "ok", reason, joints, 0.0, 0.0, hand.tcp_pose(joints), tcp_target)

    def line(
        self, joints: FloatArray, start: FloatArray, goal: FloatArray, step: float, partial: bool = False
    ) -> FloatArray | None:
        """The hand along the straight line of grasp poses from ``start`` to ``goal`` (start
        excluded), a waypoint every ``step`` m: always reachable."""
        distance = float(np.linalg.norm(goal[:3, 3] - start[:3, 3]))
        steps = max(1, int(math.ceil(distance / step)))
        path = []
        for k in range(1, steps + 1):
            pose = start.copy()
            pose[:3, 3] = start[:3, 3] + (goal[:3, 3] - start[:3, 3]) * (k / steps)
            path.append(pose_to_joints(self.hand.hand_from_grasp(pose)))
        return np.array(path)

    def joint_line(self, start: FloatArray, goal: FloatArray, step: float) -> FloatArray:
        """The goal alone: the floating hand is put there, it does not travel."""
        return np.asarray(goal, dtype=np.float64).reshape(1, 12).copy()


class FloatingHand(RenderVisibility):
    """The Panda hand as a free-flying robot with a wrist camera, in ``scene`` (module docstring).

    Args:
        scene: the world (the hand lives in its client).
        camera_mount: hand -> camera (default the arm's :data:`~vpenv.robot.arm.CAMERA_MOUNT`).
        intrinsics: wrist camera intrinsics (default :class:`CameraIntrinsics`).
        visual: give the hand its visual meshes (renders and pictures see it when shown).
        dynamic: a dynamic body held by the drive constraint (a grasp trial's hand,
            :meth:`spawn`); else a static body (planning and rendering: nothing moves it).
        ready: the home joint vector (default :data:`FLOATING_READY`).

    The hand starts at ``ready`` with the fingers open.
    """

    name = "floating"
    hand = PANDA_HAND
    num_joints = 12
    grasp_to_hand = GRASP_TO_HAND
    hand_to_tcp = HAND_TO_TCP
    finger_open = FINGER_OPEN
    finger_links: tuple[int, ...] = (0, 1)
    friction_links: tuple[int, ...] = (0, 1, -1)
    joint_errors = False
    max_force = MAX_FORCE

    def __init__(
        self,
        scene: Scene,
        camera_mount: ArrayLike | None = None,
        intrinsics: CameraIntrinsics | None = None,
        visual: bool = True,
        dynamic: bool = False,
        ready: ArrayLike | None = None,
    ) -> None:
        if not isinstance(scene, Scene):
            raise TypeError(f"scene must be a Scene, got {type(scene).__name__}")
        self.scene = scene
        self.camera_mount = CAMERA_MOUNT.copy() if camera_mount is None else np.asarray(camera_mount, float).copy()
        self.intrinsics = CameraIntrinsics() if intrinsics is None else intrinsics
        self.ready = FLOATING_READY.copy() if ready is None else np.asarray(ready, dtype=np.float64).reshape(12).copy()
        joints_to_pose(self.ready)  # a shape check
        self.lower = np.full(12, -np.inf)
        self.upper = np.full(12, np.inf)
        self.dynamic = bool(dynamic)
        self._com = make_pose(np.eye(3), [0.0, 0.0, HAND_COM_Z])  # hand frame -> base inertial frame
        client = scene.client
        self.body_id = int(
            client.loadURDF(
                str(hand_urdf_path()),
                useFixedBase=not self.dynamic,
                flags=0 if visual else pybullet.URDF_IGNORE_VISUAL_SHAPES,
            )
        )
        names = [client.getJointInfo(self.body_id, j)[1].decode() for j in range(client.getNumJoints(self.body_id))]
        if names != list(HAND_JOINTS):
            raise RuntimeError(f"unexpected joint layout of the floating hand: {names}")
        # the fingers move together, as on the arm
        self.gear_id = client.createConstraint(
            self.body_id, 0, self.body_id, 1, pybullet.JOINT_GEAR, [1, 0, 0], [0, 0, 0], [0, 0, 0]
        )
        client.changeConstraint(self.gear_id, gearRatio=-1, erp=0.1, maxForce=50)
        self.drive_id: int | None = None
        if self.dynamic:  # the hand frame held at a world pose (the constraint's child frame)
            self.drive_id = client.createConstraint(
                self.body_id,
                -1,
                -1,
                -1,
                pybullet.JOINT_FIXED,
                [0.0, 0.0, 0.0],
                [0.0, 0.0, -HAND_COM_Z],
                [0.0, 0.0, 0.0],
            )
        self._visible = True
        self.set_joints(self.ready, fingers=FINGER_OPEN)

    # -- state -------------------------------------------------------------------------------
    @property
    def client(self):
        return self.scene.client

    def set_joints(self, joints: ArrayLike, fingers: float | None = None) -> None:
        """Put the hand (kinematically, at rest) at the pose ``joints`` (12,) and, when given, each
        finger at ``fingers`` (m); a dynamic hand's drive target goes with it."""
        pose = joints_to_pose(np.asarray(joints, dtype=np.float64).reshape(12))
        base = numerics.batched_matmul(pose, self._com)
        quat = Rotation.from_matrix(base[:3, :3]).as_quat().tolist()
        client = self.client
        client.resetBasePositionAndOrientation(self.body_id, base[:3, 3].tolist(), quat)
        if self.dynamic:
            client.resetBaseVelocity(self.body_id, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
            self._target(pose)
        if fingers is not None:
            self.set_finger_positions([fingers, fingers])

    def set_finger_positions(self, values: ArrayLike) -> None:
        """Put each finger (kinematically) at its value of ``values`` (2,)."""
        for j, value in zip(self.finger_links, np.asarray(values, dtype=np.float64).reshape(2)):
            self.client.resetJointState(self.body_id, j, float(value))

    def joint_positions(self) -> FloatArray:
        """The hand pose the simulation holds now, as a joint vector (12,)."""
        position, quat = self.client.getBasePositionAndOrientation(self.body_id)
        base = make_pose(Rotation.from_quat(quat).as_matrix(), position)
        return pose_to_joints(numerics.batched_matmul(base, invert_pose(self._com)))

    def finger_positions(self) -> FloatArray:
        """Each finger's travel from the centre now (2,), m."""
        return np.array([s[0] for s in self.client.getJointStates(self.body_id, list(self.finger_links))])

    def in_limits(self, joints: ArrayLike, tolerance: float = 1e-6) -> NDArray[np.bool_]:
        """Every hand pose is within the floating hand's limits."""
        q = np.asarray(joints, dtype=np.float64)
        return np.ones(q.shape[:-1], dtype=bool)

    # -- kinematics --------------------------------------------------------------------------
    def hand_pose(self, joints: ArrayLike) -> FloatArray:
        """The hand pose(s) of joint vector(s) ``(..., 12)``: the commanded pose itself."""
        return joints_to_pose(joints)

    def tcp_pose(self, joints: ArrayLike) -> FloatArray:
        return numerics.batched_matmul(self.hand_pose(joints), HAND_TO_TCP)

    def grasp_pose(self, joints: ArrayLike) -> FloatArray:
        return numerics.batched_matmul(self.hand_pose(joints), invert_pose(GRASP_TO_HAND))

    def camera_pose(self, joints: ArrayLike, mount: ArrayLike | None = None) -> FloatArray:
        """World wrist-camera pose(s) (OpenCV frame); ``mount`` overrides :attr:`camera_mount`."""
        mount = self.camera_mount if mount is None else np.asarray(mount, dtype=np.float64)
        return numerics.batched_matmul(self.hand_pose(joints), mount)

    def hand_from_grasp(self, grasp_poses: ArrayLike) -> FloatArray:
        return hand_from_grasp(grasp_poses)

    def true_joints(self, commanded: ArrayLike, errors=None) -> FloatArray:
        """The commanded pose: the floating hand has no joints to err (module docstring)."""
        return np.asarray(commanded, dtype=np.float64)

    # -- reachability and trials -------------------------------------------------------------
    def solver(self, params: ReachParams, stats: dict[str, int]) -> FloatingSolver:
        return FloatingSolver(self, params, stats)

    def spawn(self, scene: Scene) -> FloatingHand:
        """A dynamic, constraint-driven copy in another world (a grasp trial's), no visual shapes."""
        return type(self)(
            scene,
            camera_mount=self.camera_mount,
            intrinsics=self.intrinsics,
            visual=False,
            dynamic=True,
            ready=self.ready,
        )

    def _target(self, pose: FloatArray) -> None:
        quat = Rotation.from_matrix(pose[:3, :3]).as_quat().tolist()
        self.client.changeConstraint(
            self.drive_id,
            jointChildPivot=pose[:3, 3].tolist(),
            jointChildFrameOrientation=quat,
            maxForce=self.max_force,
        )

    def drive(
        self,
        joints: ArrayLike,
        fingers: float | None = None,
        finger_force: float = FINGER_FORCE,
        finger_speed: float = FINGER_SPEED,
        position_gain: float = 0.3,
    ) -> None:
        """The drive constraint's target to the pose ``joints`` (``position_gain`` is the arm's:
        the constraint has none); the fingers, when given, towards ``fingers`` with
        ``finger_force`` at ``finger_speed``. ``RuntimeError`` for a static hand."""
        if self.drive_id is None:
            raise RuntimeError("a static floating hand cannot be driven: spawn() a dynamic one")
        self._target(joints_to_pose(np.asarray(joints, dtype=np.float64).reshape(12)))
        if fingers is not None:
            for j in self.finger_links:
                self.client.setJointMotorControl2(
                    self.body_id,
                    j,
                    pybullet.POSITION_CONTROL,
                    targetPosition=float(fingers),
                    force=finger_force,
                    maxVelocity=finger_speed,
                )

    def link_pose(self, link: int) -> FloatArray:
        """World pose of a link's frame (-1: the hand) in the simulation's current state."""
        if link == -1:
            return joints_to_pose(self.joint_positions())
        state = self.client.getLinkState(self.body_id, link, computeForwardKinematics=True)
        return make_pose(Rotation.from_quat(state[5]).as_matrix(), state[4])

    # -- rendering ---------------------------------------------------------------------------
    @property
    def visible(self) -> bool:
        return self._visible

    def _visual_links(self) -> Iterable[int]:
        return (-1, *self.finger_links)

    def remove(self) -> None:
        """Take the hand out of the scene (no-op when the scene is closed)."""
        if not self.scene.is_closed:
            with contextlib.suppress(pybullet.error):
                if self.drive_id is not None:
                    self.client.removeConstraint(self.drive_id)
                self.client.removeConstraint(self.gear_id)
                self.client.removeBody(self.body_id)


__all__ = [
    "FLOATING_READY",
    "FLOATING_READY_POSE",
    "MAX_FORCE",
    "FloatingHand",
    "FloatingSolver",
    "joints_to_pose",
    "pose_to_joints",
]
