"""The Franka Panda arm (pybullet_data ``franka_panda/panda.urdf``) in a :class:`~vpenv.sim.Scene`.

Set-up (docs/DESIGN.md section 11):

* **Base:** fixed, link 0's frame at world ``(-0.5, 0, 0)`` with yaw 0: on the table top (z = 0)
  at the middle of the table's -x edge (the default 1 m table spans x in [-0.5, 0.5]), facing +x,
  so the table centre, where objects are placed, is 0.5 m in front of the base.
* **Joints:** 0-6 the arm (limits read from the URDF), 9-10 the prismatic fingers (0-0.04 m each;
  a gear constraint keeps them opening and closing together, centred on the hand), link 8
  ``panda_hand``, link 11 ``panda_grasptarget`` (the tool centre point, TCP, 0.105 m along the
  hand's z). The URDF gives no rest pose; the rest pose is Franka's "ready" pose
  ``(0, -pi/4, 0, -3pi/4, 0, pi/2, pi/4)`` rad (:data:`READY`).
* **Hand frame <-> grasp frame:** a vpenv grasp pose (x approach, y closing, z hand axis, origin
  the palm centre; :mod:`vpenv.geometry`) maps onto ``panda_hand`` with approach = hand z, closing
  = hand y (the fingers' joint axis), hand axis = -hand x, and the palm centre at hand z =
  :data:`PALM_Z` (the face of the hand's collision hull between the fingers).
* **Wrist camera:** no camera link in the URDF; the camera is mounted rigidly on ``panda_hand``
  (:data:`CAMERA_MOUNT`): optical centre at hand ``(0.065, 0, 0.03)`` m (on the hand's +x side,
  level with the hand body), optical axis along the hand's z (parallel to the approach), image x
  along hand y and image y along -hand x (the fingers lie towards the bottom of the image, outside
  its 55 deg vertical field of view). Intrinsics default to :class:`~vpenv.sim.CameraIntrinsics`
  (SR300-like: 640x480, 55 deg vertical, 0.2-1.5 m).

Forward kinematics runs in numpy, vectorised over joint vectors, from the joint origins parsed from
the URDF (identical to PyBullet's own to float precision; a test checks it), so it works for any
joint vector without touching the simulation.
"""

from __future__ import annotations

import contextlib
import math
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Iterator
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from vpenv import numerics
from vpenv.geometry import invert_pose, make_pose
from vpenv.grasp.hand import PANDA_HAND
from vpenv.sim.intrinsics import CameraIntrinsics
from vpenv.sim.physics_constants import FINGER_FORCE, FINGER_SPEED
from vpenv.sim.quiet import pybullet
from vpenv.sim.scene import Scene

FloatArray = NDArray[np.float64]

#: The URDF, relative to ``pybullet_data.getDataPath()``.
PANDA_URDF = "franka_panda/panda.urdf"
#: World position (m) and yaw (rad) of the base (link 0's frame): the middle of the table's -x edge.
BASE_POSITION = (-0.5, 0.0, 0.0)
BASE_YAW = 0.0
#: PyBullet joint indices.
ARM_JOINTS = (0, 1, 2, 3, 4, 5, 6)
FINGER_JOINTS = (9, 10)
HAND_LINK = 8
TCP_LINK = 11
#: Links with collision geometry (-1 is the base, link 0 of the URDF; link 7 ``panda_link8`` has none).
COLLISION_LINKS = (-1, 0, 1, 2, 3, 4, 5, 6, 8, 9, 10)
#: Directly connected link pairs (through one joint, or through the geometry-less ``panda_link8``):
#: they touch in every configuration and are never checked against each other.
ADJACENT_PAIRS = frozenset({(-1, 0), (0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 6), (6, 8), (8, 9), (8, 10), (9, 10)})
#: Franka's "ready" pose (rad): the rest pose for IK and the arm's home.
READY = np.array([0.0, -math.pi / 4, 0.0, -3.0 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4])
#: Finger joint travel (m, each finger): fully open 0.04 (0.08 m between the pads).
FINGER_OPEN = 0.04
#: Position of the hand's palm face between the fingers along ``panda_hand`` z (m): the top of the
#: hand's collision hull (the fingers' joints sit at 0.0584, the finger tips reach 0.1122).
PALM_Z = 0.0659
#: ``panda_hand`` -> ``panda_grasptarget`` offset along hand z (m), from the URDF.
TCP_Z = 0.105

#: Grasp frame -> ``panda_hand`` frame: ``T_world_hand = T_world_grasp @ GRASP_TO_HAND``.
GRASP_TO_HAND = make_pose(
    np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]),  # columns: hand x, y, z in grasp axes
    [-PALM_Z, 0.0, 0.0],
)
#: ``panda_hand`` -> TCP (``panda_grasptarget``).
HAND_TO_TCP = make_pose(np.eye(3), [0.0, 0.0, TCP_Z])
#: Wrist camera mount: ``panda_hand`` -> camera (OpenCV frame: x right, y down, z optical axis).
CAMERA_MOUNT = make_pose(
    np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),  # columns: camera x, y, z in hand axes
    [0.065, 0.0, 0.03],
)
#: The arm joints' effort limits (N m), from the URDF: the trial's position control uses them.
ARM_EFFORT = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
#: The default position gain of the trial's joint control.
POSITION_GAIN = 0.3


def _rpy_matrix(rpy: ArrayLike) -> FloatArray:
    return Rotation.from_euler("xyz", np.asarray(rpy, dtype=np.float64)).as_matrix()


def _floats(text: str | None, default: str = "0 0 0") -> FloatArray:
    return np.array([float(v) for v in (text or default).split()], dtype=np.float64)


@cache
def urdf_path() -> Path:
    """Absolute path of the Panda URDF in pybullet_data."""
    import pybullet_data

    path = Path(pybullet_data.getDataPath()) / PANDA_URDF
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: pybullet_data lacks the Franka Panda")
    return path


@cache
def _chain() -> tuple[tuple[FloatArray, ...], tuple[FloatArray, ...], FloatArray, FloatArray, FloatArray]:
    """From the URDF: origins (4x4) and axes of joints 1-7, the fixed flange -> hand transform and
    the arm joints' lower / upper limits."""
    root = ET.parse(urdf_path()).getroot()
    joints = {j.get("name"): j for j in root.findall("joint")}

    def origin(joint: ET.Element) -> FloatArray:
        element = joint.find("origin")
        xyz = _floats(None if element is None else element.get("xyz"))
        rpy = _floats(None if element is None else element.get("rpy"))
        return make_pose(_rpy_matrix(rpy), xyz)

    origins, axes, lower, upper = [], [], [], []
    for i in range(1, 8):
        joint = joints[f"panda_joint{i}"]
        origins.append(origin(joint))
        axis, limit = joint.find("axis"), joint.find("limit")
        assert axis is not None and limit is not None  # the Panda URDF's arm joints have both
        axes.append(_floats(axis.get("xyz")))
        lower.append(float(limit.attrib["lower"]))
        upper.append(float(limit.attrib["upper"]))
    flange_to_hand = numerics.batched_matmul(origin(joints["panda_joint8"]), origin(joints["panda_hand_joint"]))
    return tuple(origins), tuple(axes), flange_to_hand, np.array(lower), np.array(upper)


def joint_limits() -> tuple[FloatArray, FloatArray]:
    """Lower and upper limits (rad) of arm joints 0-6, read from the URDF."""
    _, _, _, lower, upper = _chain()
    return lower.copy(), upper.copy()


def base_pose(position: ArrayLike = BASE_POSITION, yaw: float = BASE_YAW) -> FloatArray:
    """World pose of the base (link 0's frame)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return make_pose(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), position)


def hand_fk(joints: ArrayLike, base: ArrayLike | None = None) -> FloatArray:
    """World poses of ``panda_hand`` for joint vectors ``(..., 7)`` -> ``(..., 4, 4)`` (numpy, batched).

    ``base`` is the base pose (default :func:`base_pose`).
    """
    return _fk_frames(joints, base)[1]


def _fk_frames(joints: ArrayLike, base: ArrayLike | None = None) -> tuple[FloatArray, FloatArray]:
    """Joint frames ``(..., 7, 4, 4)`` (each joint's frame before its rotation: the axis is its z)
    and the hand pose ``(..., 4, 4)``."""
    q = np.asarray(joints, dtype=np.float64)
    if q.shape[-1] != 7:
        raise ValueError(f"expected 7 arm joint values, got shape {q.shape}")
    origins, axes, flange_to_hand, _, _ = _chain()
    base = base_pose() if base is None else np.asarray(base, dtype=np.float64)
    pose = np.broadcast_to(base, q.shape[:-1] + (4, 4)).copy()
    frames = np.empty(q.shape[:-1] + (7, 4, 4))
    for i in range(7):
        angle = q[..., i]
        if axes[i][2] == 1.0:  # unit axis (0, 0, 1): every Panda joint turns about its local z
            c, s = numerics.cos(angle), numerics.sin(angle)
            step = np.zeros(q.shape[:-1] + (4, 4))
            step[..., 0, 0], step[..., 0, 1], step[..., 1, 0], step[..., 1, 1] = c, -s, s, c
            step[..., 2, 2] = step[..., 3, 3] = 1.0
        else:
            rot = Rotation.from_rotvec(angle.reshape(-1, 1) * axes[i]).as_matrix()
            step = make_pose(rot.reshape(q.shape[:-1] + (3, 3)), np.zeros(q.shape[:-1] + (3,)))
        frames[..., i, :, :] = numerics.batched_matmul(pose, origins[i])
        pose = numerics.batched_matmul(frames[..., i, :, :], step)
    return frames, numerics.batched_matmul(pose, flange_to_hand)


def tcp_jacobian(joints: ArrayLike, base: ArrayLike | None = None) -> tuple[FloatArray, FloatArray]:
    """TCP poses ``(..., 4, 4)`` and geometric Jacobians ``(..., 6, 7)`` (rows: linear velocity of the
    TCP, then angular velocity, world frame) of joint vectors ``(..., 7)``."""
    frames, hand = _fk_frames(joints, base)
    tcp = numerics.batched_matmul(hand, HAND_TO_TCP)
    axes = frames[..., :3, 2]  # (..., 7, 3)
    lever = tcp[..., None, :3, 3] - frames[..., :3, 3]
    jac = np.empty(axes.shape[:-1] + (6,))  # (..., 7, 6)
    ax, ay, az = axes[..., 0], axes[..., 1], axes[..., 2]
    lx, ly, lz = lever[..., 0], lever[..., 1], lever[..., 2]
    jac[..., 0], jac[..., 1], jac[..., 2] = ay * lz - az * ly, az * lx - ax * lz, ax * ly - ay * lx
    jac[..., 3:] = axes
    return tcp, np.swapaxes(jac, -1, -2)


def hand_from_grasp(grasp_poses: ArrayLike) -> FloatArray:
    """``panda_hand`` poses that realise grasp poses (vpenv grasp frame, palm centre)."""
    return numerics.batched_matmul(grasp_poses, GRASP_TO_HAND)


def grasp_from_hand(hand_poses: ArrayLike) -> FloatArray:
    """Grasp poses (palm centre frame) of ``panda_hand`` poses."""
    return numerics.batched_matmul(hand_poses, invert_pose(GRASP_TO_HAND))


class RenderVisibility:
    """``show`` / ``hidden`` for a robot body in a scene: a wrist camera's render should not see
    the robot, so it is hidden while rendering (TinyRenderer skips fully transparent links).
    Needs ``client``, ``body_id``, ``_visible`` and :meth:`_visual_links`."""

    client: Any
    body_id: int
    _visible: bool

    def _visual_links(self) -> Iterable[int]:
        raise NotImplementedError

    def show(self, visible: bool) -> None:
        """Make the robot visible to renders or not."""
        visible = bool(visible)
        if visible == self._visible:
            return
        alpha = 1.0 if visible else 0.0
        for link in self._visual_links():
            self.client.changeVisualShape(self.body_id, link, rgbaColor=[1.0, 1.0, 1.0, alpha])
        self._visible = visible

    @contextlib.contextmanager
    def hidden(self) -> Iterator[None]:
        """Within the block the robot is invisible to renders; then as before."""
        previous = self._visible
        self.show(False)
        try:
            yield
        finally:
            self.show(previous)


class PandaArm(RenderVisibility):
    """A Franka Panda with a wrist camera, loaded into ``scene``'s PyBullet client: a
    :class:`~vpenv.robot.protocol.Robot`.

    Args:
        scene: the world (the arm lives in its client and is removed with :meth:`remove`).
        base_position, base_yaw: base pose (default the table's -x edge, facing +x).
        camera_mount: ``panda_hand`` -> camera transform (default :data:`CAMERA_MOUNT`).
        intrinsics: wrist camera intrinsics (default SR300-like :class:`CameraIntrinsics`).
        visual: load the URDF's visual meshes; ``False`` for a physics-only world (five times
            faster to load, the same collision shapes and dynamics; renders do not see the arm).

    The arm starts at :data:`READY` with the fingers open.
    """

    name = "panda"
    hand = PANDA_HAND
    num_joints = 7
    grasp_to_hand = GRASP_TO_HAND
    hand_to_tcp = HAND_TO_TCP
    finger_open = FINGER_OPEN
    finger_links: tuple[int, ...] = FINGER_JOINTS
    friction_links: tuple[int, ...] = (*FINGER_JOINTS, *range(8))
    joint_errors = True

    def __init__(
        self,
        scene: Scene,
        base_position: ArrayLike = BASE_POSITION,
        base_yaw: float = BASE_YAW,
        camera_mount: ArrayLike | None = None,
        intrinsics: CameraIntrinsics | None = None,
        visual: bool = True,
    ) -> None:
        if not isinstance(scene, Scene):
            raise TypeError(f"scene must be a Scene, got {type(scene).__name__}")
        self.scene = scene
        self.base_pose = base_pose(base_position, base_yaw)
        self.camera_mount = CAMERA_MOUNT.copy() if camera_mount is None else np.asarray(camera_mount, float).copy()
        self.intrinsics = CameraIntrinsics() if intrinsics is None else intrinsics
        self.lower, self.upper = joint_limits()
        self.ready = READY.copy()
        client = scene.client
        quat = Rotation.from_matrix(self.base_pose[:3, :3]).as_quat()
        self.body_id = int(
            client.loadURDF(
                str(urdf_path()),
                basePosition=self.base_pose[:3, 3].tolist(),
                baseOrientation=quat.tolist(),
                useFixedBase=True,
                flags=0 if visual else pybullet.URDF_IGNORE_VISUAL_SHAPES,
            )
        )
        names = [client.getJointInfo(self.body_id, j)[1].decode() for j in range(client.getNumJoints(self.body_id))]
        expected = {0: "panda_joint1", 6: "panda_joint7", 9: "panda_finger_joint1", 11: "panda_grasptarget_hand"}
        if any(names[i] != name for i, name in expected.items()):
            raise RuntimeError(f"unexpected joint layout in {PANDA_URDF}: {names}")
        # Fingers move together (the URDF's mimic tag, which PyBullet ignores).
        self.gear_id = client.createConstraint(
            self.body_id,
            FINGER_JOINTS[0],
            self.body_id,
            FINGER_JOINTS[1],
            pybullet.JOINT_GEAR,
            [1, 0, 0],
            [0, 0, 0],
            [0, 0, 0],
        )
        client.changeConstraint(self.gear_id, gearRatio=-1, erp=0.1, maxForce=50)
        self._visible = True
        self.set_joints(self.ready, fingers=FINGER_OPEN)

    # -- state -------------------------------------------------------------------------------
    @property
    def client(self):
        return self.scene.client

    def set_joints(self, joints: ArrayLike, fingers: float | None = None) -> None:
        """Put the arm (kinematically) at ``joints`` (7,) and, when given, each finger at ``fingers`` (m)."""
        q = np.asarray(joints, dtype=np.float64).reshape(7)
        client = self.client
        for j, value in zip(ARM_JOINTS, q):
            client.resetJointState(self.body_id, j, float(value))
        if fingers is not None:
            for j in FINGER_JOINTS:
                client.resetJointState(self.body_id, j, float(fingers))

    def set_finger_positions(self, values: ArrayLike) -> None:
        """Put each finger (kinematically) at its value of ``values`` (2,)."""
        for j, value in zip(FINGER_JOINTS, np.asarray(values, dtype=np.float64).reshape(2)):
            self.client.resetJointState(self.body_id, j, float(value))

    def joint_positions(self) -> FloatArray:
        """Current arm joint values (7,)."""
        return np.array([s[0] for s in self.client.getJointStates(self.body_id, list(ARM_JOINTS))])

    def finger_positions(self) -> FloatArray:
        """Current finger joint values (2,): each finger's travel from the centre (m)."""
        return np.array([s[0] for s in self.client.getJointStates(self.body_id, list(FINGER_JOINTS))])

    def in_limits(self, joints: ArrayLike, tolerance: float = 1e-6) -> NDArray[np.bool_]:
        """Whether joint vectors ``(..., 7)`` respect the URDF limits."""
        q = np.asarray(joints, dtype=np.float64)
        return np.all((q >= self.lower - tolerance) & (q <= self.upper + tolerance), axis=-1)

    # -- kinematics --------------------------------------------------------------------------
    def hand_pose(self, joints: ArrayLike) -> FloatArray:
        """World ``panda_hand`` pose(s) of joint vector(s) ``(..., 7)`` (numpy FK)."""
        return hand_fk(joints, self.base_pose)

    def tcp_pose(self, joints: ArrayLike) -> FloatArray:
        """World TCP (``panda_grasptarget``) pose(s)."""
        return numerics.batched_matmul(self.hand_pose(joints), HAND_TO_TCP)

    def grasp_pose(self, joints: ArrayLike) -> FloatArray:
        """World grasp-frame pose(s) (palm centre, x approach, y closing) the hand realises."""
        return grasp_from_hand(self.hand_pose(joints))

    def camera_pose(self, joints: ArrayLike, mount: ArrayLike | None = None) -> FloatArray:
        """World wrist-camera pose(s) (OpenCV frame); ``mount`` overrides :attr:`camera_mount`."""
        mount = self.camera_mount if mount is None else np.asarray(mount, dtype=np.float64)
        return numerics.batched_matmul(self.hand_pose(joints), mount)

    def hand_from_grasp(self, grasp_poses: ArrayLike) -> FloatArray:
        """``panda_hand`` poses that realise grasp poses (:func:`hand_from_grasp`)."""
        return hand_from_grasp(grasp_poses)

    def true_joints(self, commanded: ArrayLike, errors=None) -> FloatArray:
        """Where the arm truly stands when commanded to ``commanded`` (``(..., 7)``): the error
        model's encoder bias and compliance sag (:meth:`RoundErrors.true_joints`), none without
        ``errors``."""
        q = np.asarray(commanded, dtype=np.float64)
        return q if errors is None else errors.true_joints(q)  # configuration-dependent (compliance)

    def link_pose(self, link: int) -> FloatArray:
        """World pose of a link's URDF frame in the simulation's current state (PyBullet FK)."""
        state = self.client.getLinkState(self.body_id, link, computeForwardKinematics=True)
        return make_pose(Rotation.from_quat(state[5]).as_matrix(), state[4])

    # -- reachability and trials -------------------------------------------------------------
    def solver(self, params, stats: dict[str, int]):
        """The arm's IK and collision checks (:class:`vpenv.robot.ik.PandaSolver`)."""
        from vpenv.robot.ik import PandaSolver  # ik builds on this module

        return PandaSolver(self, params, stats)

    def spawn(self, scene: Scene) -> PandaArm:
        """A Panda at this arm's base in another world (a grasp trial's), without visual shapes."""
        arm = PandaArm(scene, intrinsics=self.intrinsics, visual=False)
        if not np.array_equal(arm.base_pose, self.base_pose):
            quat = Rotation.from_matrix(self.base_pose[:3, :3]).as_quat()
            scene.client.resetBasePositionAndOrientation(arm.body_id, self.base_pose[:3, 3].tolist(), quat.tolist())
            arm.base_pose = self.base_pose.copy()
        return arm

    def drive(
        self,
        joints: ArrayLike,
        fingers: float | None = None,
        finger_force: float = FINGER_FORCE,
        finger_speed: float = FINGER_SPEED,
        position_gain: float = POSITION_GAIN,
    ) -> None:
        """Position control: the arm joints towards ``joints`` with the URDF's efforts
        (:data:`ARM_EFFORT`) and ``position_gain``; the fingers, when given, towards ``fingers``
        with ``finger_force`` at ``finger_speed``."""
        client = self.client
        client.setJointMotorControlArray(
            self.body_id,
            list(ARM_JOINTS),
            pybullet.POSITION_CONTROL,
            targetPositions=np.asarray(joints, dtype=np.float64).tolist(),
            forces=list(ARM_EFFORT),
            positionGains=[position_gain] * 7,
        )
        if fingers is not None:
            for j in FINGER_JOINTS:
                client.setJointMotorControl2(
                    self.body_id,
                    j,
                    pybullet.POSITION_CONTROL,
                    targetPosition=float(fingers),
                    force=finger_force,
                    maxVelocity=finger_speed,
                )

    # -- rendering ---------------------------------------------------------------------------
    @property
    def visible(self) -> bool:
        return self._visible

    def _visual_links(self) -> Iterable[int]:
        return range(-1, self.client.getNumJoints(self.body_id))

    def remove(self) -> None:
        """Take the arm out of the scene (no-op when the scene is closed)."""
        if not self.scene.is_closed:
            with contextlib.suppress(pybullet.error):
                self.client.removeConstraint(self.gear_id)
                self.client.removeBody(self.body_id)
