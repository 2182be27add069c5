"""Seeded per-round kinematic and calibration error (docs/DESIGN.md section 11).

A round's error is drawn once per round from its own generator, in this order (a preset whose
later magnitudes are zero draws exactly what it drew before they existed):

* **Joint encoder bias** ``b`` (7,), each joint independently ``N(0, joint_sigma^2)`` rad. The
  encoders read ``q_true + b``, so when the controller reaches the commanded ``q_cmd`` the arm
  truly stands at ``q_cmd - b``: motion follows the *true* kinematics.
* **Camera mount error** ``E`` (4x4): the true mount is ``CAMERA_MOUNT @ E``, with ``E`` a
  translation of exactly ``mount_translation`` m along a uniformly random direction and a rotation
  of exactly ``mount_rotation`` rad about a uniformly random axis (both in the camera frame).
* **Joint compliance** ``c`` (7,), ``c_i ~ N(0, compliance_sigma_i^2)`` rad/(N m): the joint
  controller's steady-state deflection under the arm's own weight that the robot's gravity model
  does not predict. At commanded ``q`` joint ``i`` sags by ``c_i tau_i(q)``, ``tau(q)`` the gravity
  torques of the Panda's links (:func:`gravity_torques`, from the URDF's masses and centres of
  mass), so the arm truly stands at ``q - b - c * tau(q)``: a *configuration-dependent* error whose
  difference between two configurations grows with the distance between them.
* **Depth scale** ``s``, ``N(0, depth_scale_sigma^2)``: the camera's depth calibration. Every
  pixel's depth reads ``(1 + s)`` times the true one, so a point at range ``r`` is misplaced by
  ``s r`` along its ray (:meth:`RoundErrors.perceived_image`): a far view misplaces more than a
  near one.

Which parts apply is the robot's (:attr:`~vpenv.robot.protocol.Robot.joint_errors`): the Panda
takes them all; the floating hand (:mod:`vpenv.robot.floating`) has no joints, so the bias and the
compliance do not apply to it (it reaches the commanded pose) and only the camera mount error and
the depth scale do. The kinematic methods below take the robot and ask it
(:meth:`Robot.true_joints`).

Perception uses the *nominal* kinematics: the cloud seen from the true camera pose
``FK(true_joints(q_cmd)) @ CAMERA_MOUNT @ E`` is placed in the world with the believed pose
``FK(q_cmd) @ CAMERA_MOUNT`` (:meth:`RoundErrors.perception_transform`, rigid), its depths scaled
by ``1 + s`` (:meth:`RoundErrors.perception_map`, the exact, similarity map). With the ``"none"``
preset every part is zero and planned and executed poses are identical.

Presets (:data:`ERROR_PRESETS`): ``joint_sigma`` rad / ``mount_translation`` m /
``mount_rotation`` deg (/ ``compliance_sigma`` rad/(N m) / ``depth_scale_sigma``)

* ``none``: 0 / 0 / 0
* ``small``: 0.002 (0.11 deg) / 0.002 / 0.5
* ``medium``: 0.005 (0.29 deg) / 0.005 / 1.0
* ``large``: 0.01 (0.57 deg) / 0.010 / 2.0
* ``baxter``: :data:`BAXTER_UNIT` scaled by :data:`BAXTER_SCALE` (see :data:`BAXTER_UNIT` for the
  magnitudes and where each comes from). The one scale is calibrated on one number only:
  strategy 1's ``fk`` failure rate, 18 % on the paper's Baxter (28 of 153 attempts), with
  ``python -m vpenv.bench error-calibration``. At the calibrated scale 3.54: bias 0.016 rad, mount
  0.011 m / 3.5 deg, compliance 0.885 / k_i (Baxter's series-elastic stiffnesses), depth scale 1.8 %.

Over the arm's workspace in front of the table, a joint bias of ``joint_sigma`` moves the TCP by
roughly ``1.1 joint_sigma`` m RMS (the root sum of squares of the lever arms from the joint axes to
the TCP; ``tests/test_robot.py`` checks the Jacobian prediction over seeds): about 2, 5 and 11 mm
for the three non-zero presets, and turns it by ``sqrt(7) joint_sigma`` rad RMS (every joint
axis counts fully): 0.3, 0.8 and 1.5 deg.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field, replace
from functools import cache
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vpenv import numerics
from vpenv.geometry import invert_pose, make_pose, rotation_about_axis
from vpenv.robot.arm import _fk_frames, urdf_path
from vpenv.robot.protocol import Robot
from vpenv.sim.depth import DepthImage

FloatArray = NDArray[np.float64]

#: Gravity (m/s^2), along world -z.
GRAVITY = 9.81


def _floats(text: str | None) -> FloatArray:
    return np.array([float(v) for v in (text or "0 0 0").split()], dtype=np.float64)


@cache
def _link_masses() -> tuple[tuple[int, float, tuple[float, ...]], ...]:
    """``(frame, mass kg, centre of mass)`` of every moving link, from the URDF's ``<inertial>``:
    frames 0-6 are ``panda_link1``-``panda_link7`` (each in its own frame), 7 is ``panda_hand``
    (the hand and the two fingers at zero travel, in the hand frame; the fingers open
    symmetrically, so their joint centre of mass does not move)."""
    root = ET.parse(urdf_path()).getroot()
    links = {link.get("name"): link for link in root.findall("link")}
    joints = {joint.get("name"): joint for joint in root.findall("joint")}

    def inertial(name: str) -> tuple[float, FloatArray]:
        element = links[name].find("inertial")
        if element is None:
            return 0.0, np.zeros(3)
        origin, mass = element.find("origin"), element.find("mass")
        assert mass is not None  # an <inertial> has a <mass>
        return float(mass.attrib["value"]), _floats(None if origin is None else origin.get("xyz"))

    out = []
    for i in range(7):
        mass, com = inertial(f"panda_link{i + 1}")
        out.append((i, mass, tuple(float(v) for v in com)))
    mass, com = inertial("panda_hand")
    out.append((7, mass, tuple(float(v) for v in com)))
    for finger, joint in (("panda_leftfinger", "panda_finger_joint1"), ("panda_rightfinger", "panda_finger_joint2")):
        mass, com = inertial(finger)
        origin = joints[joint].find("origin")
        offset = _floats(None if origin is None else origin.get("xyz"))
        out.append((7, mass, tuple(float(v) for v in offset + com)))
    return tuple((frame, mass, com) for frame, mass, com in out if mass > 0)


def gravity_torques(joints: ArrayLike) -> FloatArray:
    """Torques (N m) that gravity exerts about the arm's joint axes at joint vectors ``(..., 7)``
    -> ``(..., 7)``, from the URDF's link masses and centres of mass (the hand and fingers
    included, no payload), for the Panda's upright base (any position and yaw give the same
    torques). ``tau_i = g sum_{links k after joint i} m_k (z_i x (c_k - p_i))_z`` with ``z_i``,
    ``p_i`` the joint's axis and origin: elementwise numpy, summed in a fixed order (the same
    bits on any CPU). The motors' holding torques are ``-tau`` (PyBullet's
    ``calculateInverseDynamics`` at rest; a test checks it)."""
    q = np.asarray(joints, dtype=np.float64)
    frames, hand = _fk_frames(q)
    axes = frames[..., :3, 2]  # (..., 7, 3)
    origins = frames[..., :3, 3]
    coms: list[tuple[int, float, FloatArray]] = []  # (last joint that moves it, mass, world centre)
    for frame, mass, com in _link_masses():
        if frame < 7:
            c, s = numerics.cos(q[..., frame]), numerics.sin(q[..., frame])
            x, y = c * com[0] - s * com[1], s * com[0] + c * com[1]  # Rz(q) @ com
            local = np.stack([x, y, np.broadcast_to(com[2], x.shape)], axis=-1)
            rot, pos = frames[..., frame, :3, :3], origins[..., frame, :]
        else:
            local = np.broadcast_to(np.asarray(com), q.shape[:-1] + (3,))
            rot, pos = hand[..., :3, :3], hand[..., :3, 3]
        world = (
            pos + rot[..., :, 0] * local[..., 0:1] + rot[..., :, 1] * local[..., 1:2] + rot[..., :, 2] * local[..., 2:3]
        )
        coms.append((min(frame, 6), mass, world))
    tau = np.zeros(q.shape)
    for i in range(7):
        zx, zy = axes[..., i, 0], axes[..., i, 1]
        total = np.zeros(q.shape[:-1])
        for last, mass, world in coms:
            if last < i:
                continue
            rx, ry = world[..., 0] - origins[..., i, 0], world[..., 1] - origins[..., i, 1]
            # (r x (0, 0, -m g)) . z = -m g (r_y z_x - r_x z_y)
            total = total + (-mass * GRAVITY) * (ry * zx - rx * zy)
        tau[..., i] = total
    return tau


@dataclass(frozen=True)
class ErrorPreset:
    """Magnitudes of a kinematic/calibration error model (module docstring).

    Attributes:
        joint_sigma: encoder bias per joint (rad, standard deviation).
        mount_translation, mount_rotation: camera mount error (m, rad; exact magnitudes).
        compliance_sigma: ``(7,)`` unmodelled joint compliance per joint (rad/(N m), standard
            deviation); a scalar is every joint's.
        depth_scale_sigma: the camera's depth scale error (standard deviation of ``s``).
    """

    joint_sigma: float = 0.0
    mount_translation: float = 0.0
    mount_rotation: float = 0.0
    compliance_sigma: tuple[float, ...] = (0.0,) * 7  # a scalar given is made every joint's
    depth_scale_sigma: float = 0.0

    def __post_init__(self) -> None:
        given: Any = self.compliance_sigma  # a scalar or 7 values
        if np.ndim(given) == 0:
            given = (given,) * 7
        compliance = tuple(float(v) for v in given)
        if len(compliance) != 7:
            raise ValueError(f"ErrorPreset.compliance_sigma needs 7 values, got {len(compliance)}")
        object.__setattr__(self, "compliance_sigma", compliance)
        values = {
            "joint_sigma": self.joint_sigma,
            "mount_translation": self.mount_translation,
            "mount_rotation": self.mount_rotation,
            "depth_scale_sigma": self.depth_scale_sigma,
            **{f"compliance_sigma[{i}]": v for i, v in enumerate(compliance)},
        }
        for name, value in values.items():
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"ErrorPreset.{name} must be finite and >= 0, got {value}")

    def scaled(self, factor: float) -> ErrorPreset:
        """Every magnitude times ``factor`` (>= 0): the calibration's one knob."""
        factor = float(factor)
        if not (math.isfinite(factor) and factor >= 0):
            raise ValueError(f"scale factor must be finite and >= 0, got {factor}")
        return ErrorPreset(
            self.joint_sigma * factor,
            self.mount_translation * factor,
            self.mount_rotation * factor,
            tuple(v * factor for v in self.compliance_sigma),
            self.depth_scale_sigma * factor,
        )


#: Baxter's series-elastic joint stiffnesses (N m/rad): the four large actuators (shoulder and
#: elbow, S0 S1 E0 E1) and the three small ones (wrist, W0 W1 W2), mapped joint for joint onto
#: the Panda's seven.
BAXTER_SEA_STIFFNESS = (843.0, 843.0, 843.0, 843.0, 250.0, 250.0, 250.0)
#: The fraction of a series-elastic joint's deflection under its gravity load that the robot's
#: gravity model leaves unpredicted, at scale 1.
BAXTER_UNMODELLED_FRACTION = 0.25

#: The ``baxter`` model at scale 1: relative magnitudes from published facts of the paper's set-up
#: (docs/DESIGN.md section 11, "The error model"):
#:
#: * ``joint_sigma`` 0.0045 rad: Baxter's stated end-effector precision of about +-5 mm; a joint
#:   bias of sigma moves the TCP by about 1.1 sigma m RMS over the workspace.
#: * ``compliance_sigma`` 0.25 / k_i rad/(N m), ``k_i`` :data:`BAXTER_SEA_STIFFNESS`: Baxter's joints
#:   are series-elastic; a quarter of a spring's deflection under the arm's weight left to its
#:   gravity model (an assumption: no published figure; it makes the configuration-dependent part
#:   about as large at the TCP as the bias, 3 mm RMS): about 5 mrad at the elbow under its mean
#:   16 N m over the workspace.
#: * mount 3 mm / 1 deg: a hand-eye calibration of a wrist camera on a printed bracket.
#: * ``depth_scale_sigma`` 0.005: the SR300's depth accuracy, of the order of 0.5 % of the range
#:   at 0.2-0.6 m (1-3 mm): 2.5 mm at strategy 1's 0.5 m view, 1.2 mm at the 0.25 m alignment view.
BAXTER_UNIT = ErrorPreset(
    joint_sigma=0.0045,
    mount_translation=0.003,
    mount_rotation=math.radians(1.0),
    compliance_sigma=tuple(BAXTER_UNMODELLED_FRACTION / k for k in BAXTER_SEA_STIFFNESS),
    depth_scale_sigma=0.005,
)
#: The ``baxter`` preset's scale of :data:`BAXTER_UNIT` (docs/DESIGN.md section 11.1): where
#: strategy 1's ``fk`` rate, interpolated between the measured 13.7 % at scale 3 and 22.2 % at 4
#: (4 rounds each, seed 0, on the world that decides only from what it sees), reaches the paper's
#: 18.3 % (``python -m vpenv.bench error-calibration --scales 1,2,3,4 --rounds 4``).
BAXTER_SCALE = 3.54

ERROR_PRESETS: dict[str, ErrorPreset] = {
    "none": ErrorPreset(),
    "small": ErrorPreset(0.002, 0.002, math.radians(0.5)),
    "medium": ErrorPreset(0.005, 0.005, math.radians(1.0)),
    "large": ErrorPreset(0.01, 0.010, math.radians(2.0)),
    "baxter": BAXTER_UNIT.scaled(BAXTER_SCALE),
}


def resolve_preset(preset: str | ErrorPreset) -> tuple[str, ErrorPreset]:
    """``(name, preset)`` of a preset name or an :class:`ErrorPreset` (named ``"custom"``);
    ``ValueError`` on an unknown name."""
    if isinstance(preset, ErrorPreset):
        return "custom", preset
    if not isinstance(preset, str) or preset not in ERROR_PRESETS:
        raise ValueError(f"unknown error preset {preset!r}; choose from {sorted(ERROR_PRESETS)}")
    return preset, ERROR_PRESETS[preset]


def _unit(rng: np.random.Generator) -> FloatArray:
    v = rng.normal(size=3)
    return v / numerics.norm(v)  # not np.linalg.norm: a BLAS dot, whose last bits depend on the CPU


@dataclass(frozen=True)
class RoundErrors:
    """One round's true kinematics and camera calibration relative to the nominal ones.

    Attributes:
        joint_bias: ``(7,)`` encoder bias (rad): true joints = commanded - bias - compliance sag.
        mount_error: ``(4, 4)`` true camera mount = nominal mount @ ``mount_error``.
        preset: the preset it was drawn from (``"custom"`` when built directly).
        compliance: ``(7,)`` unmodelled joint compliance (rad/(N m)): joint ``i`` sags by
            ``compliance_i * gravity_torques(q)_i``.
        depth_scale: ``s``: perceived depth = ``(1 + s)`` x true depth.
    """

    joint_bias: FloatArray = field(default_factory=lambda: np.zeros(7))
    mount_error: FloatArray = field(default_factory=lambda: np.eye(4))
    preset: str = "custom"
    compliance: FloatArray = field(default_factory=lambda: np.zeros(7))
    depth_scale: float = 0.0

    def __post_init__(self) -> None:
        bias = np.asarray(self.joint_bias, dtype=np.float64).reshape(7)
        mount = np.asarray(self.mount_error, dtype=np.float64).reshape(4, 4)
        compliance = np.asarray(self.compliance, dtype=np.float64).reshape(7)
        scale = float(self.depth_scale)
        if not (np.all(np.isfinite(bias)) and np.all(np.isfinite(mount)) and np.all(np.isfinite(compliance))):
            raise ValueError("RoundErrors needs finite joint_bias, mount_error and compliance")
        if not (math.isfinite(scale) and scale > -1.0):
            raise ValueError(f"RoundErrors.depth_scale must be finite and > -1, got {scale}")
        object.__setattr__(self, "joint_bias", bias)
        object.__setattr__(self, "mount_error", mount)
        object.__setattr__(self, "compliance", compliance)
        object.__setattr__(self, "depth_scale", scale)

    @classmethod
    def none(cls) -> RoundErrors:
        return cls(preset="none")

    @classmethod
    def sample(cls, preset: str | ErrorPreset, rng: np.random.Generator) -> RoundErrors:
        """Draw a round's error: joint bias, mount translation direction, rotation axis, then the
        joint compliances and the depth scale (after the older draws: a preset without the later
        parts draws what it always drew)."""
        name, preset = resolve_preset(preset)
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        bias = rng.normal(0.0, preset.joint_sigma, size=7) if preset.joint_sigma > 0 else np.zeros(7)
        translation = preset.mount_translation * _unit(rng)
        rotation = rotation_about_axis(_unit(rng), preset.mount_rotation)
        compliance = np.zeros(7)
        if any(preset.compliance_sigma):
            compliance = np.asarray(preset.compliance_sigma) * rng.standard_normal(7)
        scale = preset.depth_scale_sigma * float(rng.standard_normal()) if preset.depth_scale_sigma > 0 else 0.0
        return cls(bias, make_pose(rotation, translation), name, compliance, scale)

    @property
    def is_zero(self) -> bool:
        return (
            not np.any(self.joint_bias)
            and np.array_equal(self.mount_error, np.eye(4))
            and not np.any(self.compliance)
            and self.depth_scale == 0.0
        )

    # -- kinematics -------------------------------------------------------------------------------
    def joint_offset(self, commanded: ArrayLike) -> FloatArray:
        """``commanded - true_joints(commanded)`` ``(..., 7)``: the bias plus the compliance sag."""
        q = np.asarray(commanded, dtype=np.float64)
        if not np.any(self.compliance):
            return np.broadcast_to(self.joint_bias, q.shape).copy()
        return self.joint_bias + self.compliance * gravity_torques(q)

    def true_joints(self, commanded: ArrayLike) -> FloatArray:
        """Where the arm truly is when its (biased) encoders read ``commanded`` ``(..., 7)``."""
        q = np.asarray(commanded, dtype=np.float64)
        if not np.any(self.compliance):
            return q - self.joint_bias
        return q - self.joint_offset(q)

    def frozen_at(self, commanded: ArrayLike) -> RoundErrors:
        """This error with the compliance sag of configuration ``commanded`` folded into a constant
        joint bias (for code that reads only ``joint_bias``: exact at ``commanded``, and within
        the change of the sag elsewhere, e.g. along a 0.1 m approach)."""
        offset = self.joint_offset(np.asarray(commanded, dtype=np.float64).reshape(7))
        return replace(self, joint_bias=offset, compliance=np.zeros(7))

    def true_mount(self, arm: Robot) -> FloatArray:
        return numerics.batched_matmul(arm.camera_mount, self.mount_error)

    def executed_tcp_pose(self, arm: Robot, commanded: ArrayLike) -> FloatArray:
        """The TCP pose the arm reaches when commanded to ``commanded`` (true kinematics)."""
        return arm.tcp_pose(arm.true_joints(commanded, self))

    def executed_grasp_pose(self, arm: Robot, commanded: ArrayLike) -> FloatArray:
        """The grasp-frame pose the hand reaches when commanded to ``commanded``."""
        return arm.grasp_pose(arm.true_joints(commanded, self))

    def true_camera_pose(self, arm: Robot, commanded: ArrayLike) -> FloatArray:
        """Where the wrist camera truly is (render from here)."""
        return numerics.batched_matmul(arm.hand_pose(arm.true_joints(commanded, self)), self.true_mount(arm))

    @staticmethod
    def believed_camera_pose(arm: Robot, commanded: ArrayLike) -> FloatArray:
        """Where perception believes the camera is (nominal kinematics and mount)."""
        return arm.camera_pose(commanded)

    # -- perception -------------------------------------------------------------------------------
    def perceived_image(self, image: DepthImage) -> DepthImage:
        """The depth image as the round's camera reports it: every depth times ``1 + s`` (the
        same object when ``s`` is 0). Form the cloud from this image, rendered at
        :meth:`true_camera_pose` and placed at :meth:`believed_camera_pose`."""
        if self.depth_scale == 0.0:
            return image
        depth = (image.depth.astype(np.float64) * (1.0 + self.depth_scale)).astype(np.float32)
        return DepthImage(depth=depth, pose=image.pose, intrinsics=image.intrinsics, segmentation=image.segmentation)

    def perception_transform(self, arm: Robot, commanded: ArrayLike, near: ArrayLike | None = None) -> FloatArray:
        """``believed @ inv(true)``: the rigid part of the misregistration (the whole of it when
        the depth scale is 0): maps true world points to where perception places them.

        With ``near`` (a true world point) and a depth scale, the rigid transform that is exact
        at ``near``: the depth scale's shift ``s p`` of that point (``p`` in the true camera
        frame) added in the camera frame; a point ``d`` away from it is off by ``|s| d``."""
        believed, true = self.believed_camera_pose(arm, commanded), self.true_camera_pose(arm, commanded)
        true_inv = invert_pose(true)
        if near is not None and self.depth_scale != 0.0:
            shift = np.eye(4)
            shift[:3, 3] = self.depth_scale * numerics.transform(
                np.asarray(near, dtype=np.float64).reshape(3), true_inv
            )
            return numerics.batched_matmul(believed, numerics.batched_matmul(shift, true_inv))
        return numerics.batched_matmul(believed, true_inv)

    def perception_map(self, arm: Robot, commanded: ArrayLike) -> FloatArray:
        """``believed @ diag(1+s, 1+s, 1+s, 1) @ inv(true)``: where perception places a true
        world point, exactly (a similarity, not rigid, when ``s`` is not 0)."""
        scale = np.diag([1.0 + self.depth_scale] * 3 + [1.0])
        true_inv = invert_pose(self.true_camera_pose(arm, commanded))
        return numerics.batched_matmul(
            self.believed_camera_pose(arm, commanded), numerics.batched_matmul(scale, true_inv)
        )

    def perceived_points(self, arm: Robot, commanded: ArrayLike, points: ArrayLike) -> FloatArray:
        """True world points ``(..., 3)`` -> where a view at ``commanded`` places them."""
        return numerics.transform(points, self.perception_map(arm, commanded))

    def true_pose(self, arm: Robot, commanded: ArrayLike, pose: ArrayLike) -> FloatArray:
        """The true world pose of a pose ``(4, 4)`` in the believed frame of the view at
        ``commanded`` (the view's misregistration undone): its position through the inverse of
        :meth:`perception_map`, its orientation through the rigid part (a depth scale keeps
        directions in the camera frame). ``inv(perception_transform) @ pose`` when ``s`` is 0."""
        pose = np.asarray(pose, dtype=np.float64).reshape(4, 4)
        if self.depth_scale == 0.0:
            return numerics.batched_matmul(invert_pose(self.perception_transform(arm, commanded)), pose)
        believed, true = self.believed_camera_pose(arm, commanded), self.true_camera_pose(arm, commanded)
        in_camera = numerics.batched_matmul(invert_pose(believed), pose)
        in_camera[:3, 3] = in_camera[:3, 3] / (1.0 + self.depth_scale)
        return numerics.batched_matmul(true, in_camera)


class ErrorModel:
    """A preset plus a seed: ``ErrorModel("medium", seed=3).round(k)`` is round ``k``'s error.

    Rounds draw from ``np.random.default_rng([seed, round])``: independent of each other and of
    the order in which they are asked for.
    """

    def __init__(self, preset: str | ErrorPreset = "none", seed: int = 0) -> None:
        resolve_preset(preset)
        self.preset = preset
        self.seed = int(seed)

    def round(self, index: int) -> RoundErrors:
        return RoundErrors.sample(self.preset, np.random.default_rng([self.seed, int(index)]))
