"""Physical grasp execution with any :class:`~vpenv.robot.protocol.Robot` (docs/DESIGN.md section 11).

One :meth:`GraspExecutor.execute` plans in the scene and runs the trial in the executor's own
physics world. The steps below are the Panda's; the robot's solver (:meth:`Robot.solver`) does the
IK, the straight lines and the collision checks, and its physics copy (:meth:`Robot.spawn`,
:meth:`Robot.drive`) moves in the trial, so the floating hand (:mod:`vpenv.robot.floating`) runs
the same plan with its own rules (no path to the pre-grasp: the hand is put there):

1. **Plan** (nominal kinematics, on the scene as it is), for the grasp pose and else its 180 deg
   twin about the approach: IK of the grasp (:class:`Reachability`, the object to grasp excepted);
   a Cartesian straight retreat from it to the pre-grasp ``pregrasp_distance`` = 0.10 m back along
   the approach (a waypoint every ``cartesian_step``, each polished from the last, so the approach
   stays on the grasp's IK branch), whose reverse is the approach; a joint-space straight line
   from the arm's current configuration to the pre-grasp (via a pose ``via_height`` above the
   pre-grasp when the direct line collides). Every configuration is collision-checked
   (:meth:`Reachability.collision`, fingers open; on the approach penetrations up to
   ``approach_margin`` are tolerated). The lift path is ``lift_height`` = 0.15 m straight up.
2. **Build the trial's world:** the executor's PyBullet world is reset to a new world's state
   (:meth:`~vpenv.sim.Scene.reset_simulation`: no contact cache, solver or broadphase state of an
   earlier trial survives), then gets, in this order, the scene's table, a Panda at the arm's
   base and a dynamic twin of every scene object (scene order) at its pose: the same convex
   collision pieces, mass = mesh volume x density, with the mesh's inertia, and the pile's
   contacts (:class:`~vpenv.sim.pile.ContactParams`: density 400 kg/m^3, friction 0.9, rolling
   friction 0.002, spinning friction 0.001, damping 0.3 / 1.0 1/s, table 1.0), so an object
   moves as it did when the pile settled (the Panda without its visual meshes: nothing renders
   this world). A trial depends on its inputs alone (the scene's
   poses, the arm's joints, the grasp, the errors), whatever ran before in the process. The
   fingers and links get ``grip_friction / contact.friction``, so a finger-object contact has
   ``grip_friction`` = ``tan(20 deg)`` = 0.364 (the friction cone of the mesh ground truth).
   Gravity -9.81 m/s^2, time step 1/240 s.
3. **Move:** the arm is put kinematically at the pre-grasp, then every motion is physical: the
   arm's joints follow the planned joint path under position control with the URDF's effort
   limits (87 / 12 N m), the fingers close under position control with ``finger_force`` (20 N
   each, the URDF's effort) towards zero at ``finger_speed``, kept centred by the arm's gear
   constraint; then the arm lifts 0.15 m and holds for ``hold_time`` = 1 s.
4. **Judge:** success when an object (the ``target`` when given) touches both fingers and its
   centre of mass is at least ``success_height`` = 0.10 m above where it started.
5. **Report:** the twins' final poses; the scene and its arm were not touched by the physics
   (the planner restores the arm's joints), so they are as before the trial.

With a :class:`~vpenv.robot.errors.RoundErrors`, the commands are planned on the nominal
kinematics but the arm physically reaches ``errors.true_joints(commanded)`` (its encoders are
biased and, with compliance, it sags under gravity by an amount that depends on the configuration):
:meth:`Robot.true_joints` (the floating hand has no joints to err: it reaches what it is commanded).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import trimesh
from numpy.typing import ArrayLike, NDArray

from vpenv import numerics
from vpenv.geometry import FLIP_ABOUT_APPROACH, make_pose
from vpenv.grasp.ground_truth import FRICTION_CONE_DEG
from vpenv.grasp.hand import HandGeometry
from vpenv.robot.arm import ARM_EFFORT, PANDA_HAND  # noqa: F401  (re-exported: their old home)
from vpenv.robot.ik import Reach, Reachability, _as_pose
from vpenv.robot.protocol import Robot, check_robot
from vpenv.sim.physics_constants import FINGER_FORCE, FINGER_SPEED, TIME_STEP
from vpenv.sim.pile import ContactParams
from vpenv.sim.scene import PlacedObject, Scene

FloatArray = NDArray[np.float64]

#: Every :attr:`GraspOutcome.cause`: ``"ok"`` then the failures, planning ones first.
CAUSES = (
    "ok",
    "unreachable_grasp",
    "unreachable_pregrasp",
    "path_collision",
    "approach_collision",
    "not_lifted",
    "wrong_object",
)


@dataclass(frozen=True)
class ExecutionParams:
    """Grasp execution settings (SI units). The objects' and the table's contacts are the
    pile's (:class:`~vpenv.sim.pile.ContactParams`, given to :class:`GraspExecutor`);
    ``grip_friction`` is the friction coefficient of a finger-object contact."""

    pregrasp_distance: float = 0.10
    lift_height: float = 0.15
    hold_time: float = 1.0
    success_height: float = 0.10
    grip_friction: float = math.tan(math.radians(FRICTION_CONE_DEG))
    finger_force: float = FINGER_FORCE
    finger_speed: float = FINGER_SPEED
    close_time: float = 0.6
    approach_speed: float = 0.1
    lift_speed: float = 0.1
    settle_time: float = 0.1
    time_step: float = TIME_STEP
    joint_step: float = 0.05
    cartesian_step: float = 0.01
    via_height: float = 0.15
    approach_margin: float = 0.003
    contact_distance: float = 0.003
    position_gain: float = 0.3

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not value > 0:
                raise ValueError(f"ExecutionParams.{name} must be positive, got {value}")
        if self.success_height > self.lift_height:
            raise ValueError("success_height cannot exceed lift_height")


@dataclass
class GraspOutcome:
    """One execution.

    Attributes:
        success: an object (the target when given) ended between the fingers and raised enough.
        cause: ``"ok"`` or the failure (:data:`CAUSES`).
        planned: ``(4, 4)`` the requested grasp pose (or its 180 deg twin that IK reached).
        commanded_joints: ``(7,)`` arm joints commanded at the grasp (``None`` if unplanned).
        executed: ``(4, 4)`` grasp pose the arm reaches with the commanded joints and its true
            kinematics (equals ``planned`` up to IK accuracy without kinematic error).
        measured: ``(4, 4)`` grasp pose in the simulation at the end of the approach (adds
            position-control tracking error and any push by contacts).
        held: static body id of the object found between the fingers, else ``None``.
        lift: rise of that object's (else the target's) centre of mass (m).
        finger_contacts: fingers touching the held (else target) object at the end (0-2).
        opening: distance between the finger pads at the end (m).
        object_poses: final pose of every object's twin, by the static body id.
        steps: physics steps run; seconds: wall time of the whole trial.
    """

    success: bool
    cause: str
    planned: FloatArray
    commanded_joints: FloatArray | None = None
    executed: FloatArray | None = None
    measured: FloatArray | None = None
    held: int | None = None
    lift: float = 0.0
    finger_contacts: int = 0
    opening: float = math.nan
    object_poses: dict[int, FloatArray] = field(default_factory=dict)
    steps: int = 0
    seconds: float = 0.0
    physics_seconds: float = 0.0


class GraspExecutor:
    """Executes grasps with ``arm`` in its scene (see the module docstring).

    Args:
        arm: the robot (:class:`~vpenv.robot.protocol.Robot`: a :class:`PandaArm`, a
            :class:`~vpenv.robot.FloatingHand`, ...): its solver plans the paths, its physics copy
            (:meth:`Robot.spawn`) runs the trial.
        reach: a :class:`Reachability` for the arm (one is made when ``None``).
        params: :class:`ExecutionParams`.
        contact: the objects' and the table's contacts (:class:`~vpenv.sim.pile.ContactParams`;
            a pile's ``params.contact``, the default one when ``None``).

    The trial world is a PyBullet connection of the executor's own: :meth:`close` (or leaving
    ``with GraspExecutor(...)``) closes it.
    """

    def __init__(
        self,
        arm: Robot,
        reach: Reachability | None = None,
        params: ExecutionParams | None = None,
        contact: ContactParams | None = None,
    ):
        self.arm = check_robot(arm, "arm")
        self.reach = Reachability(arm) if reach is None else reach
        if self.reach.arm is not arm:
            raise ValueError("reach belongs to another arm")
        self.params = ExecutionParams() if params is None else params
        self.contact = ContactParams() if contact is None else contact
        if not isinstance(self.contact, ContactParams):
            raise TypeError(f"contact must be a ContactParams, got {type(self.contact).__name__}")
        self._world: Scene | None = None

    def close(self) -> None:
        """Close the trial world (the arm's scene stays); safe to call twice."""
        world, self._world = self._world, None
        if world is not None:
            world.close()

    def __enter__(self) -> GraspExecutor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- planning ------------------------------------------------------------------------------
    def _path_clear(self, path: FloatArray, margin: float | None = None, ignore: tuple[int, ...] = ()) -> bool:
        return all(self.reach.collision(q, ignore=ignore, margin=margin) is None for q in path)

    def plan(
        self, grasp_pose: ArrayLike, target: PlacedObject | None = None, ignore: tuple[int, ...] = ()
    ) -> tuple[str, dict]:
        """Plan a grasp: ``("ok", plan)`` or ``(cause, partial plan)``. ``plan`` holds ``planned``
        (4x4), ``pregrasp`` / ``grasp`` (joints), ``to_pregrasp``, ``approach``, ``lift`` (joint paths).

        The grasp pose and then its 180 deg twin about the approach are tried; for each, IK of
        the grasp, then a Cartesian retreat from it to the pre-grasp (so the approach stays on the
        grasp's IK branch), then the collision checks. The first twin that passes is planned;
        otherwise the cause of the one that got furthest is returned. Bodies in ``ignore`` are left
        out of every collision check (a planner that knows its obstacles otherwise)."""
        pose = _as_pose(grasp_pose)  # ValueError for a non-finite or non-rigid pose, before any work
        saved = self.arm.joint_positions(), self.arm.finger_positions()
        best: tuple[str, dict] = ("unreachable_grasp", {"planned": pose})
        try:
            for candidate in (pose, numerics.batched_matmul(pose, make_pose(FLIP_ABOUT_APPROACH, np.zeros(3)))):
                cause, plan = self._plan_one(candidate, target, saved[0], tuple(ignore))
                if cause == "ok":
                    return cause, plan
                if CAUSES.index(cause) > CAUSES.index(best[0]):
                    best = (cause, plan)
            return best
        finally:
            self.arm.set_joints(saved[0])
            self.arm.set_finger_positions(saved[1])

    def _plan_one(
        self, pose: FloatArray, target: PlacedObject | None, start: FloatArray, others: tuple[int, ...] = ()
    ) -> tuple[str, dict]:
        p, solver = self.params, self.reach.solver
        ignore = others if target is None else (*others, target.body_id)
        plan: dict = {"planned": pose}
        answer: Reach = self.reach.grasp(pose, ignore=ignore, twin=False)
        if not answer.reachable:
            return "unreachable_grasp", plan
        assert answer.joints is not None  # a reachable answer has joints
        pre = pose.copy()
        pre[:3, 3] -= pose[:3, 0] * p.pregrasp_distance
        retreat = solver.line(answer.joints, pose, pre, p.cartesian_step)
        if retreat is None or self.reach.collision(retreat[-1], ignore=others) is not None:
            return "unreachable_pregrasp", plan
        q_pre = retreat[-1]
        plan["pregrasp"] = q_pre
        path = solver.joint_line(start, q_pre, p.joint_step)
        if not self._path_clear(path, ignore=others):
            via = pre.copy()
            via[2, 3] += p.via_height
            via_answer = self.reach.grasp(via, ignore=others, twin=False)
            if not via_answer.reachable:
                return "path_collision", plan
            assert via_answer.joints is not None
            path = np.concatenate(
                [
                    solver.joint_line(start, via_answer.joints, p.joint_step),
                    solver.joint_line(via_answer.joints, q_pre, p.joint_step),
                ]
            )
            if not self._path_clear(path, ignore=others):
                return "path_collision", plan
        plan["to_pregrasp"] = path
        approach = np.concatenate([retreat[::-1][1:], answer.joints[None]])
        if not self._path_clear(approach, margin=p.approach_margin, ignore=others):
            return "approach_collision", plan
        plan["grasp"] = answer.joints
        plan["approach"] = approach
        lifted = pose.copy()
        lifted[2, 3] += p.lift_height
        lift = solver.line(answer.joints, pose, lifted, p.cartesian_step, partial=True)
        plan["lift"] = lift if len(lift) else answer.joints[None]  # physics decides how high it gets
        return "ok", plan

    # -- physics -------------------------------------------------------------------------------
    def _trial_world(self) -> tuple[Scene, Robot]:
        """The trial world, reset to a new world's state, with the scene's table (the contacts'
        table friction) and the robot's physics copy (:meth:`Robot.spawn`; module docstring,
        step 2)."""
        scene = self.arm.scene
        if self._world is None or self._world.is_closed:
            self._world = Scene(
                table=scene.table_id is not None, table_size=scene.table_size, table_thickness=scene.table_thickness
            )
        self.contact.reset_world(self._world)
        return self._world, self.arm.spawn(self._world)

    def _drive(self, arm: Robot, joints: FloatArray, fingers: float | None = None) -> None:
        p = self.params
        arm.drive(
            joints, fingers, finger_force=p.finger_force, finger_speed=p.finger_speed, position_gain=p.position_gain
        )

    def _steps(self, arm: Robot, count: int) -> None:
        client = arm.client
        for _ in range(count):
            client.stepSimulation()
        self._count += count

    def _follow(self, arm: Robot, path: FloatArray, seconds: float, true_joints) -> None:
        """Track a joint path in ``seconds`` of simulated time, then settle briefly on its end."""
        p = self.params
        total = max(1, int(round(seconds / p.time_step)))
        for k in range(1, total + 1):
            index = min(len(path) - 1, int(math.ceil(k / total * len(path))) - 1)
            self._drive(arm, true_joints(path[index]))
            self._steps(arm, 1)
        self._drive(arm, true_joints(path[-1]))
        self._steps(arm, int(round(0.1 / p.time_step)))

    def execute(
        self, grasp_pose: ArrayLike, target: PlacedObject | None = None, errors=None, ignore: tuple[int, ...] = ()
    ) -> GraspOutcome:
        """Plan one grasp in the scene and execute it in the trial world; the scene is not moved (module docstring).

        Args:
            grasp_pose: ``(4, 4)`` grasp pose (vpenv grasp frame) in the world.
            target: the object meant to be grasped (success requires that one); any when ``None``.
            errors: a :class:`~vpenv.robot.errors.RoundErrors` (true kinematics) or ``None``.
            ignore: bodies the plan is not collision-checked against (:meth:`plan`); physics still
                meets them.

        A pose the arm cannot reach (behind the base, out of reach, in the table, ...) is no error:
        the outcome's ``cause`` is ``"unreachable_grasp"``. ``ValueError`` when ``grasp_pose`` is not
        a finite 4x4 rigid transform.
        """
        t0 = time.perf_counter()
        arm, p = self.arm, self.params
        cause, plan = self.plan(grasp_pose, target, ignore)
        outcome = GraspOutcome(success=False, cause=cause, planned=plan["planned"])
        if cause != "ok":
            outcome.seconds = time.perf_counter() - t0
            return outcome

        def true_joints(q):
            return arm.true_joints(q, errors)  # configuration-dependent (compliance); the robot's rule

        outcome.commanded_joints = plan["grasp"].copy()
        outcome.executed = arm.grasp_pose(true_joints(plan["grasp"]))
        objects = list(arm.scene.objects)
        self._count = 0
        physics_t0 = time.perf_counter()
        try:
            world, trial = self._trial_world()
            client = world.client
            twins = {placed.body_id: self.contact.add(world, placed.model, placed.pose) for placed in objects}
            client.setGravity(0.0, 0.0, -9.81)
            client.setTimeStep(p.time_step)
            finger_friction = p.grip_friction / self.contact.friction  # PyBullet multiplies the two
            for j in trial.friction_links:
                client.changeDynamics(trial.body_id, j, lateralFriction=finger_friction)
            trial.set_joints(true_joints(plan["pregrasp"]), fingers=trial.finger_open)
            self._drive(trial, true_joints(plan["pregrasp"]), fingers=trial.finger_open)
            self._steps(trial, int(round(p.settle_time / p.time_step)))
            start_z = {b: client.getBasePositionAndOrientation(t.body_id)[0][2] for b, t in twins.items()}
            self._follow(trial, plan["approach"], p.pregrasp_distance / p.approach_speed, true_joints)
            outcome.measured = trial.grasp_pose(trial.joint_positions())
            grasp_q = true_joints(plan["grasp"])
            self._drive(trial, grasp_q, fingers=0.0)
            self._steps(trial, int(round(p.close_time / p.time_step)))
            self._follow(trial, plan["lift"], p.lift_height / p.lift_speed, true_joints)
            self._steps(trial, int(round(p.hold_time / p.time_step)))
            # judge
            outcome.opening = float(trial.finger_positions().sum())

            def judge(static: int) -> tuple[int, int, float]:
                twin = twins[static].body_id
                touching = sum(
                    bool(client.getClosestPoints(trial.body_id, twin, p.contact_distance, linkIndexA=j))
                    for j in trial.finger_links
                )
                return static, touching, client.getBasePositionAndOrientation(twin)[0][2] - start_z[static]

            best = None
            for static in twins:
                candidate = judge(static)
                if best is None or candidate[1:] > best[1:]:
                    best = candidate
            judged = judge(target.body_id) if target is not None and target.body_id in twins else best
            held_any = best is not None and best[1] == 2 and best[2] >= p.success_height
            outcome.held = best[0] if held_any and best is not None else None
            if judged is not None:
                outcome.finger_contacts, outcome.lift = int(judged[1]), float(judged[2])
            success = judged is not None and judged[1] == 2 and judged[2] >= p.success_height
            outcome.success = bool(success)
            outcome.cause = "ok" if success else ("wrong_object" if held_any else "not_lifted")
            for static, twin in twins.items():
                outcome.object_poses[static] = world.dynamic_pose(twin)
        finally:
            outcome.physics_seconds = time.perf_counter() - physics_t0
            if self._world is not None and not self._world.is_closed:
                self._world.clear()
        outcome.steps = self._count
        outcome.seconds = time.perf_counter() - t0
        return outcome


def top_down_box_grasp(placed: PlacedObject, hand: HandGeometry = PANDA_HAND, depth: float = 0.03) -> FloatArray:
    """A top-down grasp of a box-like object: approach straight down, closing along the narrower
    horizontal side of the oriented bounding box, hand centred on the box's vertical axis, finger
    tips ``depth`` below the top face (at most the box's height less 1 cm, to clear the table)."""
    mesh: trimesh.Trimesh = placed.mesh_world
    obb = mesh.bounding_box_oriented
    transform = np.asarray(obb.primitive.transform, dtype=np.float64)
    extents = np.asarray(obb.primitive.extents, dtype=np.float64)
    axes = transform[:3, :3]
    vertical = int(np.argmax(np.abs(axes[2])))
    horizontal = [i for i in range(3) if i != vertical]
    closing_index = min(horizontal, key=lambda i: extents[i])
    closing = axes[:, closing_index].copy()
    closing[2] = 0.0
    closing /= np.linalg.norm(closing)
    approach = np.array([0.0, 0.0, -1.0])
    axis = np.cross(approach, closing)
    top = float(mesh.bounds[1, 2])
    depth = min(depth, top - float(mesh.bounds[0, 2]) - 0.01)
    centre = transform[:3, 3]
    position = np.array([centre[0], centre[1], top - depth + hand.hand_depth])
    return make_pose(np.stack([approach, closing, axis], axis=1), position)


def place_box_with_true_grasp(scene, boxes, rng: np.random.Generator, tries: int = 50):
    """``(placed, grasp)``: a box of ``boxes`` resting in its most probable pose, and a top-down
    grasp of it that the mesh ground truth labels true for the Panda hand (random boxes are
    tried, up to ``tries``; a box without one is removed again). ``RuntimeError`` when none has."""
    from vpenv.grasp.grasps import GraspSet
    from vpenv.grasp.ground_truth import MeshGroundTruth

    for _ in range(tries):
        model = boxes[int(rng.integers(len(boxes)))]
        placed = scene.add_object(model, rng, stable_pose="most_probable")
        grasp = top_down_box_grasp(placed)
        truth = MeshGroundTruth(model.mesh, PANDA_HAND, pose=placed.pose)
        if truth.label(GraspSet(grasp[None], np.zeros(1)))[0]:
            return placed, grasp
        scene.remove_object(placed)
    raise RuntimeError("no box with a mesh-true top-down grasp found")
