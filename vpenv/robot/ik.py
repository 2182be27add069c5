"""Inverse kinematics and reachability of hand, grasp and wrist-camera poses.

:class:`Reachability` asks any :class:`~vpenv.robot.protocol.Robot` (its queries, frames, camera
housing check and cache are the same for every robot); the robot's solver
(:meth:`Robot.solver`) does the cheap refusals, the IK and the collision checks. The Panda's,
:class:`PandaSolver`, follows. A pose is *reachable* for the Panda when, for one of several IK
starts,

1. PyBullet's ``calculateInverseKinematics`` (null-space form, with the URDF's joint limits and
   the start as rest pose; called repeatedly, each time from the previous solution) converges:
   the numpy forward kinematics of the solution is within ``position_tolerance`` (5 mm) and
   ``angle_tolerance_deg`` (3 deg) of the request;
2. the solution is inside the joint limits;
3. with the joints set to it (fingers open) the arm touches neither itself (non-adjacent link
   pairs), the table (the base, which stands on it, excepted) nor any object of the scene: no
   pair is closer than ``-collision_margin`` (``getClosestPoints``).

The starts are, in order: the ready pose with joint 1 turned towards the target, the ready pose,
then ``seeds - 2`` joint vectors drawn uniformly within the limits from a generator seeded with
``params.seed`` (the same draws for every query, so answers do not depend on query order).

Before IK, cheap refusals: a target behind the base (its position has base-frame x below
``min_forward``) is ``"behind_base"``; a wrist point (the flange, 0.212 m behind the TCP along the
approach) farther than ``max_wrist_reach`` from the shoulder is ``"out_of_reach"``; for camera
poses, a camera housing (a sphere of ``camera_clearance`` radius at the optical centre) that
touches the table or an object is ``"camera_in_table"`` / ``"camera_in_object"``.

Answers are cached per :class:`Reachability` (one per arm, i.e. per scene), keyed by the rounded
pose; the cache is cleared when the scene's objects change (:attr:`Scene.revision`).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from vpenv import numerics
from vpenv.geometry import FLIP_ABOUT_APPROACH, invert_pose, look_at, make_pose, rotation_angle
from vpenv.robot.arm import (
    ADJACENT_PAIRS,
    ARM_JOINTS,
    COLLISION_LINKS,
    FINGER_OPEN,
    TCP_LINK,
    PandaArm,
    hand_from_grasp,
    tcp_jacobian,
)
from vpenv.robot.protocol import HandSolver, Robot, check_robot
from vpenv.sim.quiet import pybullet

FloatArray = NDArray[np.float64]

#: Every answer's ``reason``: ``"ok"`` or one of the refusals, in the order they are tested.
REASONS = (
    "ok",
    "behind_base",
    "out_of_reach",
    "camera_in_table",
    "camera_in_object",
    "no_ik",
    "joint_limits",
    "self_collision",
    "table_collision",
    "object_collision",
)
#: Base frame -> shoulder (joint 2's axis) height (m), from the URDF.
_SHOULDER_Z = 0.333
#: TCP -> flange distance along the approach (m): 0.107 (flange) + 0.105 (TCP).
_TCP_TO_FLANGE = 0.212
_PARK = (0.0, 0.0, -50.0)


@dataclass(frozen=True)
class ReachParams:
    """Reachability settings (SI units)."""

    position_tolerance: float = 0.005
    angle_tolerance_deg: float = 3.0
    seeds: int = 6
    pybullet_calls: int = 2
    ik_iterations: int = 50
    residual: float = 1e-6
    polish_steps: int = 10
    good_position: float = 0.001
    good_angle_deg: float = 0.5
    collision_margin: float = 0.001
    camera_clearance: float = 0.02
    min_forward: float = 0.0
    max_wrist_reach: float = 0.84
    seed: int = 0
    cache_decimals: int = 6

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if name == "min_forward":
                continue
            if name in ("collision_margin", "seed"):
                if value < 0:
                    raise ValueError(f"ReachParams.{name} must be >= 0, got {value}")
            elif not value > 0:
                raise ValueError(f"ReachParams.{name} must be positive, got {value}")
        if self.seeds < 2:
            raise ValueError("ReachParams.seeds must be >= 2 (the two deterministic starts)")


@dataclass(frozen=True)
class Reach:
    """One reachability answer.

    Attributes:
        reachable: the pose passed every test.
        reason: ``"ok"`` or the refusal (see :data:`REASONS`); for IK starts that failed at
            different stages, the furthest stage reached.
        joints: ``(7,)`` the solution (also for a converged one that collides), else ``None``.
        position_error, angle_error: FK of ``joints`` against the request (m, rad); NaN if none.
        pose: the pose actually realised by ``joints`` (same kind as the request), else ``None``.
        request: the pose that was solved (for grasps possibly the 180 deg twin of the input).
    """

    reachable: bool
    reason: str
    joints: FloatArray | None = None
    position_error: float = math.nan
    angle_error: float = math.nan
    pose: FloatArray | None = None
    request: FloatArray | None = None


def _as_pose(pose: ArrayLike) -> FloatArray:
    """``pose`` as a 4x4 float array; ``ValueError`` unless it is a finite rigid transform."""
    try:
        pose = np.asarray(pose, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"pose must be a 4x4 rigid transform, got {type(pose).__name__}") from None
    if pose.shape != (4, 4):
        raise ValueError(f"pose must be a 4x4 rigid transform, got shape {pose.shape}")
    if not np.all(np.isfinite(pose)):
        raise ValueError("pose must be finite")
    rot = pose[:3, :3]
    if not (
        np.allclose(rot.T @ rot, np.eye(3), atol=1e-5)
        and np.linalg.det(rot) > 0
        and np.allclose(pose[3], [0.0, 0.0, 0.0, 1.0])
    ):
        raise ValueError("pose must be a rigid transform (rotation + translation, last row 0 0 0 1)")
    return pose


def _as_point(point: ArrayLike, name: str) -> FloatArray:
    """``point`` as a finite 3-vector; ``ValueError`` otherwise."""
    try:
        point = np.asarray(point, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a 3-vector, got {type(point).__name__}") from None
    if point.shape != (3,):
        raise ValueError(f"{name} must be a 3-vector, got shape {point.shape}")
    if not np.all(np.isfinite(point)):
        raise ValueError(f"{name} must be finite, got {point}")
    return point


class PandaSolver:
    """The Panda's IK and collision checks (module docstring), for one :class:`Reachability`.

    Args:
        arm: the :class:`PandaArm`.
        params: :class:`ReachParams` (the random IK starts are drawn from ``params.seed``).
        stats: the counters it adds its ``ik_calls`` to.
    """

    def __init__(self, arm: PandaArm, params: ReachParams, stats: dict[str, int]) -> None:
        self.arm = arm
        self.params = params
        self.stats = stats
        self._pairs = [(a, b) for a, b in itertools.combinations(COLLISION_LINKS, 2) if (a, b) not in ADJACENT_PAIRS]
        rng = np.random.default_rng(self.params.seed)
        self._random_seeds = rng.uniform(arm.lower, arm.upper, size=(self.params.seeds - 2, 7))
        span = arm.upper - arm.lower
        self._ik_limits = (
            [*arm.lower.tolist(), 0.0, 0.0],
            [*arm.upper.tolist(), FINGER_OPEN, FINGER_OPEN],
            [*span.tolist(), FINGER_OPEN, FINGER_OPEN],
        )

    # -- collision -----------------------------------------------------------------------------
    def collision(
        self,
        joints: ArrayLike,
        fingers: float | None = None,
        ignore: tuple[int, ...] = (),
        margin: float | None = None,
    ) -> str | None:
        """``None`` when the arm at ``joints`` (fingers at ``fingers``, default open) is
        collision-free, else the reason (``"self_collision"``, ``"table_collision"``,
        ``"object_collision"``). Penetrations up to ``margin`` (default ``params.collision_margin``)
        are allowed; bodies in ``ignore`` are not checked. The arm is left at ``joints``."""
        arm, client = self.arm, self.arm.client
        margin = -(self.params.collision_margin if margin is None else margin)
        arm.set_joints(joints, fingers=FINGER_OPEN if fingers is None else fingers)
        body = arm.body_id
        for a, b in self._pairs:
            points = client.getClosestPoints(body, body, 0.0, a, b)
            if any(p[8] < margin for p in points):
                return "self_collision"
        table = arm.scene.table_id
        if table is not None and table not in ignore:
            points = client.getClosestPoints(body, table, 0.0)
            if any(p[8] < margin and p[3] != -1 for p in points):
                return "table_collision"
        for placed in arm.scene.objects:
            if placed.body_id in ignore:
                continue
            points = client.getClosestPoints(body, placed.body_id, 0.0)
            if any(p[8] < margin for p in points):
                return "object_collision"
        return None

    # -- IK ------------------------------------------------------------------------------------
    def _starts(self, tcp_target: FloatArray) -> list[FloatArray]:
        arm = self.arm
        local = numerics.matvec(invert_pose(arm.base_pose), np.append(tcp_target[:3, 3], 1.0))
        turned = arm.ready.copy()
        turned[0] = np.clip(math.atan2(local[1], local[0]), arm.lower[0], arm.upper[0])
        return [turned, arm.ready.copy(), *self._random_seeds]

    def _errors(self, joints: FloatArray, tcp_target: FloatArray) -> tuple[float, float]:
        achieved = self.arm.tcp_pose(joints)
        return (
            float(np.linalg.norm(achieved[:3, 3] - tcp_target[:3, 3])),
            float(rotation_angle(achieved[:3, :3], tcp_target[:3, :3])),
        )

    def _ik_from(self, start: FloatArray, tcp_target: FloatArray) -> tuple[FloatArray, float, float]:
        """PyBullet IK from ``start`` (``pybullet_calls`` calls, each from the last solution), then a
        damped least-squares polish in numpy: the solution and its errors."""
        arm, client, p = self.arm, self.arm.client, self.params
        position = tcp_target[:3, 3].tolist()
        quat = Rotation.from_matrix(tcp_target[:3, :3]).as_quat().tolist()
        lower, upper, ranges = self._ik_limits
        rest = [*start.tolist(), FINGER_OPEN, FINGER_OPEN]
        current = start
        for _ in range(p.pybullet_calls):
            arm.set_joints(current)
            solution = client.calculateInverseKinematics(
                arm.body_id,
                TCP_LINK,
                position,
                quat,
                lowerLimits=lower,
                upperLimits=upper,
                jointRanges=ranges,
                restPoses=rest,
                maxNumIterations=p.ik_iterations,
                residualThreshold=p.residual,
            )
            self.stats["ik_calls"] += 1
            current = np.asarray(solution[: len(ARM_JOINTS)], dtype=np.float64)
        current = polish(arm, current, tcp_target, p.polish_steps)
        dp, da = self._errors(current, tcp_target)
        return current, dp, da

    def solve_tcp(self, tcp_target: ArrayLike, ignore: tuple[int, ...] = ()) -> Reach:
        """Reachability of a TCP (``panda_grasptarget``) pose (no cache, no pre-checks).

        ``ValueError`` unless ``tcp_target`` is a finite 4x4 rigid transform."""
        tcp_target = _as_pose(tcp_target)
        p, arm = self.params, self.arm
        saved = arm.joint_positions(), arm.finger_positions()
        stage_rank = {r: i for i, r in enumerate(REASONS)}
        best = Reach(False, "no_ik")
        tol_angle = math.radians(p.angle_tolerance_deg)
        try:
            for start in self._starts(tcp_target):
                joints, dp, da = self._ik_from(start, tcp_target)
                if not (dp <= p.position_tolerance and da <= tol_angle):
                    continue
                if not arm.in_limits(joints):
                    clipped = np.clip(joints, arm.lower, arm.upper)
                    dp, da = self._errors(clipped, tcp_target)
                    if dp <= p.position_tolerance and da <= tol_angle:
                        joints = clipped
                if not arm.in_limits(joints):
                    reason = "joint_limits"
                else:
                    reason = self.collision(joints, ignore=ignore) or "ok"
                answer = Reach(reason == "ok", reason, joints.copy(), dp, da, arm.tcp_pose(joints), tcp_target)
                if answer.reachable and dp <= p.good_position and da <= math.radians(p.good_angle_deg):
                    return answer
                if answer.reachable and not (best.reachable and best.position_error <= dp):
                    best = answer  # within tolerance but not tight: look on, keep the most accurate
                elif not best.reachable and stage_rank[reason] > stage_rank[best.reason]:
                    best = answer
            return best
        finally:
            arm.set_joints(saved[0])
            arm.set_finger_positions(saved[1])

    def precheck(self, position: FloatArray, tcp_target: FloatArray) -> str | None:
        """``"behind_base"`` / ``"out_of_reach"`` (module docstring), else ``None``."""
        arm, p = self.arm, self.params
        local = numerics.matvec(invert_pose(arm.base_pose), np.append(position, 1.0))
        if local[0] < p.min_forward:
            return "behind_base"
        flange = tcp_target[:3, 3] - _TCP_TO_FLANGE * tcp_target[:3, 2]
        shoulder = arm.base_pose[:3, 3] + _SHOULDER_Z * arm.base_pose[:3, 2]
        if np.linalg.norm(flange - shoulder) > p.max_wrist_reach:
            return "out_of_reach"
        return None

    # -- paths ---------------------------------------------------------------------------------
    def line(
        self, joints: FloatArray, start: FloatArray, goal: FloatArray, step: float, partial: bool = False
    ) -> FloatArray | None:
        """Joint path for a straight TCP line between two grasp poses (same orientation), a
        waypoint every ``step`` m, each polished from the previous one; when a waypoint misses
        the tolerances, ``None`` (or, with ``partial``, the waypoints before it)."""
        arm, rp = self.arm, self.params
        distance = float(np.linalg.norm(goal[:3, 3] - start[:3, 3]))
        steps = max(1, int(math.ceil(distance / step)))
        to_tcp = numerics.batched_matmul(hand_from_grasp(np.eye(4)), make_pose(np.eye(3), [0.0, 0.0, 0.105]))
        q = joints
        path: list[FloatArray] = []
        for k in range(1, steps + 1):
            pose = start.copy()
            pose[:3, 3] = start[:3, 3] + (goal[:3, 3] - start[:3, 3]) * (k / steps)
            target = numerics.batched_matmul(pose, to_tcp)
            q = polish(arm, q, target, 30)
            tcp = arm.tcp_pose(q)
            error = np.linalg.norm(tcp[:3, 3] - target[:3, 3])
            angle = rotation_angle(tcp[:3, :3], target[:3, :3])
            if error > rp.position_tolerance or angle > math.radians(rp.angle_tolerance_deg) or not arm.in_limits(q):
                return np.array(path).reshape(-1, 7) if partial else None
            path.append(q)
        return np.array(path)

    def joint_line(self, start: FloatArray, goal: FloatArray, step: float) -> FloatArray:
        """A straight line in joint space, no joint moving more than ``step`` rad between waypoints."""
        steps = max(1, int(math.ceil(np.max(np.abs(goal - start)) / step)))
        return start + (goal - start) * (np.arange(1, steps + 1)[:, None] / steps)


class Reachability:
    """Reachability queries for one robot in its scene (cached).

    Args:
        arm: the robot (:class:`~vpenv.robot.protocol.Robot`: a :class:`PandaArm`, a
            :class:`~vpenv.robot.FloatingHand`, ...); its :meth:`~Robot.solver` does the IK.
        params: :class:`ReachParams`.

    The queries, the frames (hand, grasp, camera, TCP), the camera housing's check and the cache
    are the same for every robot; the cheap refusals, the IK and the collision checks are the
    robot's solver's.
    """

    def __init__(self, arm: Robot, params: ReachParams | None = None) -> None:
        check_robot(arm, "arm")
        self.arm = arm
        self.params = ReachParams() if params is None else params
        self._cache: dict[tuple, Reach] = {}
        self._world_key: tuple | None = None
        self._probe: int | None = None
        self.stats = {"queries": 0, "cache_hits": 0, "ik_calls": 0}
        self.solver: HandSolver = arm.solver(self.params, self.stats)

    @property
    def robot(self) -> Robot:
        """The robot (the same as :attr:`arm`)."""
        return self.arm

    # -- cache ---------------------------------------------------------------------------------
    def _current_world_key(self) -> tuple:
        # the revision changes with every object added, moved or removed (body ids are reused)
        scene = self.arm.scene
        return (scene.revision, tuple(o.body_id for o in scene.objects), scene.table_id, self.arm.body_id)

    def _lookup(self, kind: str, pose: FloatArray, extra: tuple = ()) -> tuple[tuple, Reach | None]:
        world = self._current_world_key()
        if world != self._world_key:
            self._cache.clear()
            self._world_key = world
        key = (kind, np.round(pose, self.params.cache_decimals).tobytes(), extra)
        self.stats["queries"] += 1
        hit = self._cache.get(key)
        if hit is not None:
            self.stats["cache_hits"] += 1
        return key, hit

    def clear_cache(self) -> None:
        self._cache.clear()

    # -- collision -----------------------------------------------------------------------------
    def collision(
        self,
        joints: ArrayLike,
        fingers: float | None = None,
        ignore: tuple[int, ...] = (),
        margin: float | None = None,
    ) -> str | None:
        """``None`` when the robot at ``joints`` (fingers at ``fingers``, default open) is
        collision-free, else the reason (``"self_collision"``, ``"table_collision"``,
        ``"object_collision"``). Penetrations up to ``margin`` (default ``params.collision_margin``)
        are allowed; bodies in ``ignore`` are not checked. The robot is left at ``joints``."""
        return self.solver.collision(joints, fingers=fingers, ignore=ignore, margin=margin)

    def _probe_body(self) -> int:
        if self._probe is None:
            client = self.arm.client
            shape = client.createCollisionShape(pybullet.GEOM_SPHERE, radius=self.params.camera_clearance)
            self._probe = int(client.createMultiBody(0.0, shape, -1, basePosition=list(_PARK)))
            client.setCollisionFilterGroupMask(self._probe, -1, 0, 0)
        return self._probe

    def camera_blocked(self, position: ArrayLike, ignore: tuple[int, ...] = ()) -> str | None:
        """``"camera_in_table"`` / ``"camera_in_object"`` when a camera housing at ``position`` touches
        the table / an object (those in ``ignore`` not checked), else ``None``."""
        position = np.asarray(position, dtype=np.float64).reshape(3)
        client, scene = self.arm.client, self.arm.scene
        probe = self._probe_body()
        client.resetBasePositionAndOrientation(probe, position.tolist(), [0, 0, 0, 1])
        try:
            if position[2] < self.params.camera_clearance and scene.table_id is not None:
                lo, hi = client.getAABB(scene.table_id)
                if lo[0] <= position[0] <= hi[0] and lo[1] <= position[1] <= hi[1]:
                    return "camera_in_table"
            if scene.table_id is not None and client.getClosestPoints(probe, scene.table_id, 0.0):
                return "camera_in_table"
            for placed in scene.objects:
                if placed.body_id not in ignore and client.getClosestPoints(probe, placed.body_id, 0.0):
                    return "camera_in_object"
            return None
        finally:
            client.resetBasePositionAndOrientation(probe, list(_PARK), [0, 0, 0, 1])

    # -- IK ------------------------------------------------------------------------------------
    def solve_tcp(self, tcp_target: ArrayLike, ignore: tuple[int, ...] = ()) -> Reach:
        """Reachability of a TCP pose (no cache, no pre-checks): the robot's solver.

        ``ValueError`` unless ``tcp_target`` is a finite 4x4 rigid transform."""
        return self.solver.solve_tcp(tcp_target, ignore=ignore)

    def _convert(self, answer: Reach, to_tcp: FloatArray, request: FloatArray) -> Reach:
        """Express an answer for TCP poses in the requested frame (``request = tcp @ inv(to_tcp)``)."""
        back = invert_pose(to_tcp)
        pose = None if answer.pose is None else numerics.batched_matmul(answer.pose, back)
        return Reach(
            answer.reachable, answer.reason, answer.joints, answer.position_error, answer.angle_error, pose, request
        )

    def _query(self, kind: str, request: FloatArray, to_tcp: FloatArray, ignore: tuple[int, ...]) -> Reach:
        key, hit = self._lookup(kind, request, ignore)
        if hit is not None:
            return hit
        tcp_target = numerics.batched_matmul(request, to_tcp)
        reason = self.solver.precheck(request[:3, 3], tcp_target)
        if reason is None and kind == "camera":
            reason = self.camera_blocked(request[:3, 3], ignore)
        if reason is not None:
            answer = Reach(False, reason, request=request)
        else:
            answer = self._convert(self.solver.solve_tcp(tcp_target, ignore=ignore), to_tcp, request)
        # Errors are measured on the TCP; for the camera and grasp frames rotation errors are the
        # same and position errors differ by at most the lever arm times the (tiny) angle error.
        self._cache[key] = answer
        return answer

    # -- public queries --------------------------------------------------------------------------
    def hand(self, pose: ArrayLike, ignore: tuple[int, ...] = ()) -> Reach:
        """Reachability of a hand (``panda_hand``) pose."""
        return self._query("hand", _as_pose(pose), self.arm.hand_to_tcp, ignore)

    def grasp(self, pose: ArrayLike, ignore: tuple[int, ...] = (), twin: bool = True) -> Reach:
        """Reachability of a grasp pose (vpenv grasp frame). With ``twin`` the 180 deg twin about the
        approach (the same grasp for the symmetric Panda hand) is tried when the pose itself is not
        reachable; ``request`` says which one the answer is for."""
        pose = _as_pose(pose)
        to_tcp = numerics.batched_matmul(self.arm.hand_from_grasp(np.eye(4)), self.arm.hand_to_tcp)
        first = self._query("grasp", pose, to_tcp, ignore)
        if first.reachable or not twin or first.reason in ("behind_base",):
            return first
        flipped = numerics.batched_matmul(pose, make_pose(FLIP_ABOUT_APPROACH, np.zeros(3)))
        second = self._query("grasp", flipped, to_tcp, ignore)
        if second.reachable:
            return second
        rank = {r: i for i, r in enumerate(REASONS)}
        return second if rank[second.reason] > rank[first.reason] else first

    def camera(self, pose: ArrayLike, rolls: int = 1, ignore: tuple[int, ...] = ()) -> Reach:
        """Reachability of a wrist-camera pose (OpenCV frame). ``rolls > 1`` also tries the pose turned
        about its optical axis by multiples of ``360 / rolls`` deg (same viewpoint and view
        direction, image rotated) and returns the first reachable one (``request`` is that pose).
        Bodies in ``ignore`` are checked neither against the robot nor against the camera housing."""
        pose = _as_pose(pose)
        if rolls < 1:
            raise ValueError(f"rolls must be >= 1, got {rolls}")
        to_tcp = numerics.batched_matmul(invert_pose(self.arm.camera_mount), self.arm.hand_to_tcp)
        rank = {r: i for i, r in enumerate(REASONS)}
        best = None
        for k in range(rolls):
            angle = 2.0 * math.pi * k / rolls
            c, s = math.cos(angle), math.sin(angle)
            rolled = numerics.batched_matmul(
                pose, make_pose(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), np.zeros(3))
            )
            answer = self._query("camera", rolled, to_tcp, tuple(ignore))
            if answer.reachable:
                return answer
            if best is None or rank[answer.reason] > rank[best.reason]:
                best = answer
            if answer.reason in ("behind_base", "camera_in_table", "camera_in_object"):
                return answer  # the same for every roll
        assert best is not None  # rolls >= 1
        return best

    def view(self, position: ArrayLike, target: ArrayLike, rolls: int = 1, ignore: tuple[int, ...] = ()) -> Reach:
        """Reachability of the camera at ``position`` looking at ``target`` (:func:`look_at` pose)."""
        pose = look_at(_as_point(position, "position"), _as_point(target, "target"))
        return self.camera(pose, rolls=rolls, ignore=ignore)

    def views(self, positions: ArrayLike, target: ArrayLike, rolls: int = 1) -> list[Reach]:
        """:meth:`view` for each of ``positions`` ``(N, 3)``."""
        positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        return [self.view(position, target, rolls=rolls) for position in positions]

    def grasps(self, poses: ArrayLike, ignore: tuple[int, ...] = ()) -> list[Reach]:
        """:meth:`grasp` for each of ``poses`` ``(N, 4, 4)``."""
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
        return [self.grasp(pose, ignore=ignore) for pose in poses]


def polish(arm: PandaArm, joints: ArrayLike, tcp_target: ArrayLike, steps: int, damping: float = 0.01) -> FloatArray:
    """Damped least-squares steps (numpy, batched over joint vectors ``(..., 7)``) towards a TCP pose,
    clipped to the joint limits. ``damping`` is in metres (rotation errors in rad count as metres)."""
    q = np.array(joints, dtype=np.float64)
    target = np.asarray(tcp_target, dtype=np.float64)
    eye = np.eye(6) * damping**2
    for _ in range(steps):
        tcp, jac = tcp_jacobian(q, arm.base_pose)
        error = np.empty(q.shape[:-1] + (6,))
        error[..., :3] = target[..., :3, 3] - tcp[..., :3, 3]
        r = numerics.batched_matmul(target[..., :3, :3], np.swapaxes(tcp[..., :3, :3], -1, -2))
        # sin(angle) * axis of the relative rotation: the usual orientation error feedback
        error[..., 3] = 0.5 * (r[..., 2, 1] - r[..., 1, 2])
        error[..., 4] = 0.5 * (r[..., 0, 2] - r[..., 2, 0])
        error[..., 5] = 0.5 * (r[..., 1, 0] - r[..., 0, 1])
        if np.all(np.abs(error) < 1e-6):
            break
        step = numerics.solve_spd(numerics.batched_matmul(jac, np.swapaxes(jac, -1, -2)) + eye, error[..., None])
        q = np.clip(q + numerics.batched_matmul(np.swapaxes(jac, -1, -2), step)[..., 0], arm.lower, arm.upper)
    return q


def reachable_mask(answers: list[Reach]) -> NDArray[np.bool_]:
    """``(N,)`` bool: which answers are reachable."""
    return np.array([a.reachable for a in answers], dtype=bool)
