"""The clutter world: a pile on the table, the robot with its wrist camera, the error model.

One :class:`ClutterWorld` is one round's world (docs/DESIGN.md section 11): a fresh
:class:`~vpenv.sim.Scene` with the table, a robot (:class:`~vpenv.robot.Robot`: by default the
:class:`~vpenv.robot.PandaArm` at the table's -x edge; ``robot="floating"`` the floating Panda
hand, :class:`~vpenv.robot.FloatingHand`), its :class:`~vpenv.robot.Reachability` and
:class:`~vpenv.robot.GraspExecutor`, a
:class:`~vpenv.sim.pile.Pile` poured from the round's seed, and the round's
:class:`~vpenv.robot.RoundErrors`. It does what a robot does, with what a real robot cannot:

* :meth:`look`: the wrist camera at commanded joints ``q`` renders from its *true* pose
  (``FK(q - bias) @ mount @ E``) and perception places the points with the *believed* pose
  (``FK(q) @ mount``), so the error model misregisters the cloud as on a real robot.
* :meth:`plannable`, :meth:`view_reach`: the robot's decisions, from what it knows alone (the
  believed cloud, the nominal kinematics, the table; :mod:`vpenv.clutter.belief`): the object
  meshes are left out of the arm's collision checks (:meth:`obstacle_ids`).
* :meth:`execute`: the grasp is planned on the nominal kinematics (the objects no obstacles of
  the planner) and executed in physics with the true ones (:meth:`GraspExecutor.execute`);
  the failure is then attributed exactly
  (:func:`attribute_failure`), and the pile is updated (a lifted object is removed, a failed
  trial leaves the objects where physics put them, then the pile settles again).
* :meth:`ground_truth`: the clutter mesh labels of the pile as it is now (the robot's hand).

Nothing here names a robot: the world asks its robot for the kinematics, the hand geometry and
the camera mount, and hands it to the reachability queries and the executor.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from vpenv import numerics
from vpenv.clutter.belief import BeliefParams, camera_clear, sweep_clear
from vpenv.geometry import invert_pose, rotation_angle
from vpenv.grasp.clutter_truth import NO_OBJECT, SEVERAL_OBJECTS, ClutterGroundTruth
from vpenv.grasp.grasps import GraspSet
from vpenv.perception.cloud import scene_cloud
from vpenv.pointcloud import PointCloud
from vpenv.robot import ErrorModel, GraspExecutor, GraspOutcome, Reachability, Robot, RoundErrors, make_robot
from vpenv.robot.protocol import RobotFactory
from vpenv.sim import Scene
from vpenv.sim.pile import Pile, PileParams

FloatArray = NDArray[np.float64]

#: Failure types of Table III (``None`` for a success).
FAILURE_TYPES = ("fk", "grasp", "other")
#: What an ``other`` failure was.
OTHER_CAUSES = ("approach", "knocked", "slip")
#: Planning refusals of :class:`GraspExecutor` (nothing moved).
PLANNING_CAUSES = ("unreachable_grasp", "unreachable_pregrasp", "path_collision", "approach_collision")
#: An object that moved this far (m) in a failed trial without being lifted was knocked.
KNOCKED_DISTANCE = 0.02


@dataclass(frozen=True)
class View:
    """One wrist-camera view: where the arm stood and what perception made of it.

    Attributes:
        joints: the robot's commanded joint vector (the Panda's 7 joints, the floating hand's pose).
        believed: ``(4, 4)`` camera pose perception assumes (nominal kinematics).
        true: ``(4, 4)`` camera pose the image was rendered from.
        cloud: the object points in the believed world frame (table removed).
        transform: ``believed @ inv(true)``: maps true world points to where perception puts them.
    """

    joints: FloatArray
    believed: FloatArray
    true: FloatArray
    cloud: PointCloud
    transform: FloatArray

    @property
    def position(self) -> FloatArray:
        """Believed camera position."""
        return self.believed[:3, 3].copy()


@dataclass
class Attempt:
    """One executed grasp and its exact attribution.

    Attributes:
        success: an object came up between the fingers.
        failure: ``None``, or one of :data:`FAILURE_TYPES`.
        other: for ``other`` failures, one of :data:`OTHER_CAUSES`.
        cause: the executor's cause (:data:`vpenv.robot.CAUSES`).
        intended_true: the planned grasp is true on the meshes once the view's misregistration
            is undone (what the detector meant is a good grasp).
        executed_true: the pose the hand truly reached is a true grasp.
        object: name of the object between the fingers of the intended grasp (``""``: none or
            several).
        held: name of the object lifted (``""``: none).
        position_error, angle_error: executed against intended grasp (m, rad).
        knocked: names of the other objects that moved more than :data:`KNOCKED_DISTANCE`.
        lost: objects that left the workspace when the pile settled after the attempt.
        seconds: wall time of planning and execution.
    """

    success: bool
    failure: str | None
    other: str | None
    cause: str
    intended_true: bool
    executed_true: bool
    object: str
    held: str
    position_error: float
    angle_error: float
    knocked: list[str] = field(default_factory=list)
    lost: list[str] = field(default_factory=list)
    seconds: float = 0.0


def attribute_failure(
    outcome: GraspOutcome, success: bool, intended_true: bool, executed_true: bool, knocked: bool
) -> tuple[str | None, str | None]:
    """``(failure, other)`` of one trial, in this order of tests:

    1. success (an object came up between the fingers): ``(None, None)``;
    2. the planner refused (approach or path in collision; nothing moved): ``("other", "approach")``;
    3. the intended grasp is false on the meshes (a detection error): ``("grasp", None)``;
    4. it is true, but the pose the hand truly reached is not (kinematics and calibration
       moved it): ``("fk", None)``;
    5. both are true: ``("other", "knocked")`` when another object was pushed more than
       :data:`KNOCKED_DISTANCE`, else ``("other", "slip")`` (the object slipped or was pushed
       out of the closing hand: what the mesh label's friction cone did not predict).
    """
    if success:
        return None, None
    if outcome.cause in PLANNING_CAUSES:
        return "other", "approach"
    if not intended_true:
        return "grasp", None
    if not executed_true:
        return "fk", None
    return "other", ("knocked" if knocked else "slip")


class ClutterWorld:
    """One round's world (module docstring).

    Args:
        pool: the pile's object pool (:func:`vpenv.sim.pile.pile_pool`).
        pile_params: :class:`PileParams` (objects per round, layout, ...).
        errors: the round's :class:`RoundErrors` (default none).
        camera: the wrist camera (:class:`~vpenv.sim.DepthCamera`); the robot uses its intrinsics.
        robot: the robot: ``"panda"`` (default), ``"floating"``, ``"module:factory"`` or a
            factory (:func:`vpenv.robot.make_robot`), loaded into the world's scene.

    Attributes:
        arm: the :class:`~vpenv.robot.Robot` (also :attr:`robot`).
    """

    def __init__(
        self,
        pool,
        pile_params: PileParams,
        errors: RoundErrors | None = None,
        camera=None,
        robot: str | RobotFactory = "panda",
    ) -> None:
        from vpenv.sim import DepthCamera

        self.camera = DepthCamera() if camera is None else camera
        self.errors = RoundErrors.none() if errors is None else errors
        self.scene = Scene()
        try:
            self.arm: Robot = make_robot(robot, self.scene, intrinsics=self.camera.intrinsics)
            self.arm.show(False)
            self.reach = Reachability(self.arm)
            self.pile = Pile(self.scene, pool, pile_params)
            # the trials move the objects with the pile's contacts (one definition of them)
            self.executor = GraspExecutor(self.arm, self.reach, contact=self.pile.params.contact)
            self._truth: tuple[int, ClutterGroundTruth] | None = None
        except BaseException:
            self.scene.close()
            raise

    # -- lifecycle -----------------------------------------------------------------------------
    def pour(self, seed: int) -> None:
        """Pour the round's pile and put the arm at its ready pose. The same ``seed`` gives the same
        pile and, with the same actions, the same trials, whatever ran before in the process: the
        pile and every grasp trial run in physics worlds reset to a new world's state
        (:meth:`~vpenv.sim.Scene.reset_simulation`); this scene's own bodies never move in physics."""
        self.pile.pour(seed)
        self.arm.set_joints(self.arm.ready)
        self.reach.clear_cache()

    def close(self) -> None:
        """Close the world's PyBullet connections (scene, pile and trial worlds); safe to call twice."""
        self.executor.close()
        self.pile.close()
        self.scene.close()

    def __enter__(self) -> ClutterWorld:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- queries -------------------------------------------------------------------------------
    @property
    def robot(self) -> Robot:
        """The robot (the same as :attr:`arm`)."""
        return self.arm

    @property
    def objects(self):
        """The pile's objects still on the table."""
        return self.pile.objects

    def pile_centre(self) -> FloatArray:
        """The pour centre on the table: where the robot was told the pile was poured (the
        robot's own estimate of the pile is the centroid of what it sees, :mod:`vpenv.clutter.belief`)."""
        return np.array([*self.pile.params.centre, 0.0])

    def obstacle_ids(self) -> tuple[int, ...]:
        """The object bodies the arm's own collision checks leave out: the robot knows the pile
        only from its clouds (:meth:`plannable`, :meth:`view_reach`), so the simulator's object
        meshes take part in physics alone."""
        return tuple(o.body_id for o in self.scene.objects)

    def ground_truth(self) -> ClutterGroundTruth:
        """Clutter labels of the pile as it is now, for the robot's hand (cached per scene revision)."""
        revision = self.scene.revision
        if self._truth is None or self._truth[0] != revision:
            objects = self.objects
            truth = ClutterGroundTruth.from_meshes(
                [o.model.mesh for o in objects], [o.pose for o in objects], self.arm.hand
            )
            self._truth = (revision, truth)
        return self._truth[1]

    def _between(self, truth: ClutterGroundTruth, pose: FloatArray) -> tuple[bool, int]:
        """``(clutter label, index of the object between the fingers or a negative code)``."""
        details = truth.label_details(GraspSet(np.asarray(pose, dtype=np.float64).reshape(1, 4, 4), np.zeros(1)))
        return bool(details.label[0]), int(details.between[0])

    def object_between(self, truth: ClutterGroundTruth, pose: FloatArray) -> tuple[bool, str]:
        """``(label, name of the object between the fingers or "")`` of one grasp pose."""
        label, index = self._between(truth, pose)
        return label, ("" if index in (NO_OBJECT, SEVERAL_OBJECTS) else self.objects[index].model.name)

    def grasped_object(self, pose: FloatArray, view: View | None = None):
        """The pile object between the fingers of ``pose`` (a pose in ``view``'s believed frame;
        world when ``view`` is ``None``), or ``None`` (none or several), on the meshes. For the
        attribution after a trial only: no decision reads it."""
        pose = np.asarray(pose, dtype=np.float64).reshape(4, 4)
        if view is not None:
            pose = self.errors.true_pose(self.arm, view.joints, pose)
        index = self._between(self.ground_truth(), pose)[1]
        return self.objects[index] if index >= 0 else None

    def plannable(self, pose: FloatArray, points: FloatArray, params: BeliefParams | None = None) -> bool:
        """The robot can plan ``pose`` (believed world frame) from the arm's current joints, as far
        as it knows: the executor's plan on the nominal kinematics (grasp IK, the pre-grasp, the
        path and the approach clear of the arm itself and the table: :meth:`GraspExecutor.plan`
        with the objects left out) and the hand's sweep clear of the believed cloud ``points``
        (:func:`~vpenv.clutter.belief.sweep_clear`; the points between the fingers are the object
        to grasp)."""
        pose = np.asarray(pose, dtype=np.float64).reshape(4, 4)
        params = BeliefParams() if params is None else params
        if not sweep_clear(pose, points, self.arm.hand, params):  # cheap: the cloud first
            return False
        ignore = self.obstacle_ids()
        if not self.reach.grasp(pose, ignore=ignore).reachable:  # cached and cheap: IK next
            return False
        return self.executor.plan(pose, None, ignore=ignore)[0] == "ok"

    def view_reach(self, position: FloatArray, look_at: FloatArray, points: FloatArray, rolls: int, params=None):
        """The arm's answer for the camera at ``position`` looking at ``look_at`` (nominal kinematics,
        the arm against itself and the table), ``None`` when unreachable or when the camera
        housing would touch a believed point (:func:`~vpenv.clutter.belief.camera_clear`)."""
        params = BeliefParams() if params is None else params
        if not camera_clear(position, points, params):
            return None
        answer = self.reach.view(position, look_at, rolls=rolls, ignore=self.obstacle_ids())
        return answer if answer.reachable else None

    # -- perception ----------------------------------------------------------------------------
    def look(self, joints: FloatArray, rng: np.random.Generator, centre=None, radius=None) -> View:
        """The wrist camera's view with the robot at commanded ``joints`` (module docstring)."""
        joints = np.asarray(joints, dtype=np.float64).reshape(self.arm.num_joints)
        believed = self.errors.believed_camera_pose(self.arm, joints)
        true = self.errors.true_camera_pose(self.arm, joints)
        # rendered at the true pose, placed at the believed one, with the camera's depth scale
        image = self.errors.perceived_image(self.camera.render_pose(self.scene, true, rng, placed=believed))
        cloud = scene_cloud(image, self.scene, centre, radius)
        self.arm.set_joints(joints)
        return View(joints, believed, true, cloud, numerics.batched_matmul(believed, invert_pose(true)))

    # -- action --------------------------------------------------------------------------------
    def execute(self, grasp: FloatArray, view: View) -> Attempt:
        """Execute ``grasp`` (a pose in ``view``'s believed frame) from the arm's current pose;
        attribute the outcome and update the pile (module docstring)."""
        grasp = np.asarray(grasp, dtype=np.float64).reshape(4, 4)
        truth = self.ground_truth()
        names = {o.body_id: o.model.name for o in self.objects}
        start = {o.body_id: o.pose[:3, 3].copy() for o in self.objects}
        # the robot executes its plan (the objects are no obstacles of the planner: it checked its
        # cloud); the object it aimed at is named from the meshes for the attribution alone
        outcome = self.executor.execute(grasp, target=None, errors=self.errors, ignore=self.obstacle_ids())
        target = self.grasped_object(grasp, view)
        success = outcome.held is not None  # any object lifted between the fingers counts
        planned = outcome.planned
        intended = self.errors.true_pose(self.arm, view.joints, planned)  # the view's misregistration undone
        intended_true, name = self.object_between(truth, intended)
        executed_true = False
        position_error = angle_error = float("nan")
        if outcome.executed is not None:
            executed_true = self.object_between(truth, outcome.executed)[0]
            position_error = float(numerics.norm(outcome.executed[:3, 3] - intended[:3, 3]))
            angle_error = float(rotation_angle(outcome.executed[:3, :3], intended[:3, :3]))
        aimed = None if target is None else target.body_id  # the target itself moving is no knock
        knocked = [
            names[body]
            for body, pose in outcome.object_poses.items()
            if body not in (outcome.held, aimed) and numerics.norm(pose[:3, 3] - start[body]) > KNOCKED_DISTANCE
        ]
        failure, other = attribute_failure(outcome, success, intended_true, executed_true, bool(knocked))
        held = names.get(outcome.held, "") if outcome.held is not None else ""
        pile_round = self.pile.round
        assert pile_round is not None  # the world's pile is poured
        lost_before = len(pile_round.lost)
        for placed in list(self.objects):  # leave every object where the trial's physics put it
            pose = outcome.object_poses.get(placed.body_id)
            if pose is not None:
                self.scene.move_object(placed, pose)
        if success and outcome.held is not None:  # success is that
            self.pile.remove(outcome.held, settle=False)
        if self.objects and outcome.object_poses:
            self.pile.resettle()
        self.reach.clear_cache()
        return Attempt(
            success=success,
            failure=failure,
            other=other,
            cause=outcome.cause,
            intended_true=intended_true,
            executed_true=executed_true,
            object=name,
            held=held,
            position_error=position_error,
            angle_error=angle_error,
            knocked=knocked,
            lost=list(pile_round.lost[lost_before:]),
            seconds=float(outcome.seconds),
        )


def round_errors(preset: str, seed: int, round_index: int) -> RoundErrors:
    """Round ``round_index``'s error (the same for every strategy: a paired design)."""
    return ErrorModel(preset, seed).round(round_index)


__all__ = [
    "FAILURE_TYPES",
    "KNOCKED_DISTANCE",
    "OTHER_CAUSES",
    "PLANNING_CAUSES",
    "Attempt",
    "ClutterWorld",
    "View",
    "attribute_failure",
    "round_errors",
]
