"""Physics sanity check of the geometric ground truth (not on the hot path).

For each candidate, a two-finger gripper of the candidate's hand geometry (a palm box and two
finger boxes on prismatic joints, open to the hand's inner diameter like the geometric model)
starts ``pregrasp_distance`` behind the candidate pose, moves in along the approach, closes with
a limited force, lifts the object off the table and shakes it. The grasp *holds* when the object
ends up lifted with both fingers still touching it, the hand had reached the candidate pose
(within ``reach_tolerance``: a hand stopped by the table or the object is not at the candidate)
and the fingers' final opening is within the hand's ``max_aperture`` (the geometric hand is a
wider envelope than the real gripper opens).
The agreement of these outcomes with :class:`~vpenv.grasp.ground_truth.MeshGroundTruth` labels
is the check.

The friction between finger and object is ``tan(friction_deg)``, the same cone the geometric
test uses (PyBullet multiplies the two bodies' coefficients; the fingers have 1).
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from vpenv.grasp.grasps import GraspSet
from vpenv.grasp.ground_truth import FRICTION_CONE_DEG
from vpenv.grasp.hand import HandGeometry
from vpenv.objects.model import ObjectModel
from vpenv.sim import Scene
from vpenv.sim.physics_constants import FINGER_FORCE, FINGER_SPEED, SPINNING_FRICTION, TABLE_FRICTION, TIME_STEP
from vpenv.sim.quiet import pybullet
from vpenv.validation import require_positive


@dataclass(frozen=True)
class PhysicsCheckParams:
    """Gripper and trial settings (SI units)."""

    friction_deg: float = FRICTION_CONE_DEG
    object_mass: float = 0.2
    finger_force: float = FINGER_FORCE
    finger_speed: float = FINGER_SPEED
    hand_force: float = 500.0
    palm_thickness: float = 0.01
    pregrasp_distance: float = 0.05
    lift_height: float = 0.10
    shake_distance: float = 0.02
    shake_cycles: int = 2
    time_step: float = TIME_STEP
    settle_steps: int = 120
    approach_steps: int = 60
    close_steps: int = 120
    lift_steps: int = 120
    shake_steps: int = 240
    hold_steps: int = 60
    min_lift_fraction: float = 0.5
    reach_tolerance: float = 0.005

    def __post_init__(self) -> None:
        require_positive(self, allow_zero=("settle_steps",))
        if not 0 < self.friction_deg < 90:
            raise ValueError(f"friction_deg must be in (0, 90), got {self.friction_deg}")


@dataclass
class TrialResult:
    """Outcome of the physics trials, one entry per grasp."""

    held: NDArray[np.bool_]  # lifted, both fingers on the object, opening within the aperture
    lift: NDArray[np.float64]  # rise of the object's centre (m)
    finger_contacts: NDArray[np.int64]  # fingers touching the object at the end (0, 1, 2)
    opening: NDArray[np.float64]  # distance between the fingers' inner faces at the end (m)


def agreement_matrix(labels: ArrayLike, held: ArrayLike) -> dict:
    """Counts of (geometric label, physics outcome) and the agreement rate.

    Returns ``{"true_held", "true_dropped", "false_held", "false_dropped", "n", "agreement",
    "precision"}``; ``precision`` is the fraction of geometric positives that held (NaN if none).
    """
    labels = np.asarray(labels, dtype=bool).reshape(-1)
    held = np.asarray(held, dtype=bool).reshape(-1)
    if len(labels) != len(held):
        raise ValueError(f"{len(labels)} labels for {len(held)} outcomes")
    counts: dict[str, int | float] = {
        "true_held": int(np.sum(labels & held)),
        "true_dropped": int(np.sum(labels & ~held)),
        "false_held": int(np.sum(~labels & held)),
        "false_dropped": int(np.sum(~labels & ~held)),
    }
    n = len(labels)
    counts["n"] = n
    counts["agreement"] = float((counts["true_held"] + counts["false_dropped"]) / n) if n else float("nan")
    positives = counts["true_held"] + counts["true_dropped"]
    counts["precision"] = float(counts["true_held"] / positives) if positives else float("nan")
    return counts


def _quat(rotation: NDArray) -> list[float]:
    return Rotation.from_matrix(rotation).as_quat().tolist()  # x, y, z, w


class GripperTrials:
    """A PyBullet world with one dynamic object resting on the table and a two-finger gripper.

    Args:
        model: the object.
        pose: object-to-world pose resting on the table (e.g. :func:`vpenv.sim.resting_pose`).
        hand: gripper geometry (the candidates' hand).
        params: :class:`PhysicsCheckParams`.
    """

    def __init__(
        self,
        model: ObjectModel,
        pose: ArrayLike,
        hand: HandGeometry | None = None,
        params: PhysicsCheckParams | None = None,
    ) -> None:
        self.hand = HandGeometry() if hand is None else hand
        self.params = PhysicsCheckParams() if params is None else params
        self.pose = np.asarray(pose, dtype=np.float64).reshape(4, 4)
        self.scene = Scene(table=True)
        client = self.scene.client
        p = self.params
        client.setGravity(0.0, 0.0, -9.81)
        client.setTimeStep(p.time_step)
        client.changeDynamics(self.scene.table_id, -1, lateralFriction=TABLE_FRICTION)
        self.object_id = self._add_object(model)
        self.gripper_id, self.constraint_id = self._add_gripper()
        for _ in range(p.settle_steps):
            client.stepSimulation()
        self._state = client.saveState()

    def close(self) -> None:
        """Release the PyBullet world (idempotent)."""
        self.scene.close()

    def __enter__(self) -> GripperTrials:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ world
    def _add_object(self, model: ObjectModel) -> int:
        client = self.scene.client
        parts = model.collision_parts()
        if len(parts) == 1:
            col = client.createCollisionShape(pybullet.GEOM_MESH, vertices=np.asarray(parts[0].vertices).tolist())
        else:  # PyBullet builds a compound of convex hulls, one per OBJ object
            with tempfile.TemporaryDirectory() as folder:
                path = Path(folder) / "parts.obj"
                lines, offset = [], 1
                for i, part in enumerate(parts):
                    lines.append(f"o part{i}")
                    lines.extend(f"v {v[0]:.7f} {v[1]:.7f} {v[2]:.7f}" for v in part.vertices)
                    lines.extend(f"f {a + offset} {b + offset} {c + offset}" for a, b, c in part.faces)
                    offset += len(part.vertices)
                path.write_text("\n".join(lines) + "\n")
                col = client.createCollisionShape(pybullet.GEOM_MESH, fileName=str(path))
        if col < 0:
            raise RuntimeError(f"PyBullet could not create a collision shape for {model.name}")
        body = client.createMultiBody(
            baseMass=self.params.object_mass,
            baseCollisionShapeIndex=col,
            basePosition=self.pose[:3, 3].tolist(),
            baseOrientation=_quat(self.pose[:3, :3]),
            baseInertialFramePosition=np.asarray(model.center_mass, dtype=np.float64).tolist(),
        )
        mu = math.tan(math.radians(self.params.friction_deg))
        client.changeDynamics(body, -1, lateralFriction=mu, spinningFriction=SPINNING_FRICTION, rollingFriction=0.0)
        return body

    def _add_gripper(self) -> tuple[int, int]:
        client, h, p = self.scene.client, self.hand, self.params
        palm = client.createCollisionShape(
            pybullet.GEOM_BOX,
            halfExtents=[p.palm_thickness / 2.0, h.outer_diameter / 2.0, h.hand_height],
            collisionFramePosition=[-p.palm_thickness / 2.0, 0.0, 0.0],
        )
        finger = client.createCollisionShape(
            pybullet.GEOM_BOX, halfExtents=[h.hand_depth / 2.0, h.finger_width / 2.0, h.hand_height]
        )
        y_open = 0.5 * (h.inner_diameter + h.finger_width)
        park = [0.0, 0.0, 2.0]  # out of the way until a trial starts
        body = client.createMultiBody(
            baseMass=0.5,
            baseCollisionShapeIndex=palm,
            basePosition=park,
            linkMasses=[0.05, 0.05],
            linkCollisionShapeIndices=[finger, finger],
            linkVisualShapeIndices=[-1, -1],
            linkPositions=[[h.hand_depth / 2.0, -y_open, 0.0], [h.hand_depth / 2.0, y_open, 0.0]],
            linkOrientations=[[0.0, 0.0, 0.0, 1.0]] * 2,
            linkInertialFramePositions=[[0.0, 0.0, 0.0]] * 2,
            linkInertialFrameOrientations=[[0.0, 0.0, 0.0, 1.0]] * 2,
            linkParentIndices=[0, 0],
            linkJointTypes=[pybullet.JOINT_PRISMATIC] * 2,
            linkJointAxis=[[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]],  # positive = closing
        )
        for link in (0, 1):
            client.changeDynamics(
                body, link, lateralFriction=1.0, jointLowerLimit=0.0, jointUpperLimit=h.inner_diameter / 2.0
            )
        client.changeDynamics(body, -1, lateralFriction=1.0)
        constraint = client.createConstraint(body, -1, -1, -1, pybullet.JOINT_FIXED, [0, 0, 0], [0, 0, 0], park)
        client.changeConstraint(constraint, park, maxForce=p.hand_force)
        return body, constraint

    # ------------------------------------------------------------------ trials
    def _move(self, position: NDArray, rotation: NDArray, steps: int, start: NDArray | None = None) -> None:
        client = self.scene.client
        quat = _quat(rotation)
        for k in range(1, steps + 1):
            target = position if start is None else start + (position - start) * (k / steps)
            client.changeConstraint(self.constraint_id, target.tolist(), quat, maxForce=self.params.hand_force)
            client.stepSimulation()

    def trial(self, grasp_pose: ArrayLike) -> tuple[bool, float, int, float]:
        """One approach-close-lift-shake trial: ``(held, lift, finger_contacts, opening)``."""
        client, h, p = self.scene.client, self.hand, self.params
        pose = np.asarray(grasp_pose, dtype=np.float64).reshape(4, 4)
        client.restoreState(self._state)
        rot, final = pose[:3, :3], pose[:3, 3]
        pre = final - rot[:, 0] * p.pregrasp_distance
        client.resetBasePositionAndOrientation(self.gripper_id, pre.tolist(), _quat(rot))
        for joint in (0, 1):
            client.resetJointState(self.gripper_id, joint, 0.0)
            client.setJointMotorControl2(
                self.gripper_id, joint, pybullet.POSITION_CONTROL, targetPosition=0.0, force=p.finger_force
            )
        start_z = client.getBasePositionAndOrientation(self.object_id)[0][2]
        self._move(final, rot, p.approach_steps, start=pre)
        self._move(final, rot, max(1, p.approach_steps // 4))
        reached = (
            np.linalg.norm(np.asarray(client.getBasePositionAndOrientation(self.gripper_id)[0]) - final)
            < p.reach_tolerance
        )
        for joint in (0, 1):
            client.setJointMotorControl2(
                self.gripper_id,
                joint,
                pybullet.POSITION_CONTROL,
                targetPosition=h.inner_diameter / 2.0,
                force=p.finger_force,
                maxVelocity=p.finger_speed,
            )
        self._move(final, rot, p.close_steps)
        lifted = final + np.array([0.0, 0.0, p.lift_height])
        self._move(lifted, rot, p.lift_steps, start=final)
        # Shake: back and forth along the closing axis and the world x axis.
        offsets = [rot[:, 1] * p.shake_distance, np.array([p.shake_distance, 0.0, 0.0])]
        here = lifted
        per_move = max(1, p.shake_steps // (4 * p.shake_cycles))
        for _ in range(p.shake_cycles):
            for off in offsets:
                for target in (lifted + off, lifted - off):
                    self._move(target, rot, per_move, start=here)
                    here = target
        self._move(lifted, rot, p.hold_steps, start=here)
        lift = client.getBasePositionAndOrientation(self.object_id)[0][2] - start_z
        contacts = sum(
            len(client.getContactPoints(self.gripper_id, self.object_id, linkIndexA=link)) > 0 for link in (0, 1)
        )
        opening = h.inner_diameter - sum(client.getJointState(self.gripper_id, j)[0] for j in (0, 1))
        held = (
            reached
            and lift >= p.min_lift_fraction * p.lift_height
            and contacts == 2
            and opening <= h.max_aperture + 1e-3
        )
        return bool(held), float(lift), int(contacts), float(opening)

    def run(self, grasps: GraspSet) -> TrialResult:
        """Trials for every grasp (world frame)."""
        if not isinstance(grasps, GraspSet):
            raise TypeError(f"grasps must be a GraspSet, got {type(grasps).__name__}")
        outcomes = [self.trial(pose) for pose in grasps.poses]
        if not outcomes:
            return TrialResult(np.zeros(0, bool), np.zeros(0), np.zeros(0, np.int64), np.zeros(0))
        held, lift, contacts, opening = zip(*outcomes)
        return TrialResult(np.array(held, bool), np.array(lift), np.array(contacts, np.int64), np.array(opening))


def candidate_views(
    model: ObjectModel,
    pose: NDArray,
    rng: np.random.Generator,
    views: int,
    hand: HandGeometry,
    image_size: tuple[int, int] = (160, 120),
    standoff: float = 0.3,
    roi_radius: float = 0.08,
    num_samples: int = 100,
) -> GraspSet:
    """GPD candidates from ``views`` random depth views of ``model`` resting at ``pose``."""
    from vpenv.grasp.detector import GraspDetector
    from vpenv.grasp.sampler import CandidateSampler, SamplerParams
    from vpenv.perception import PerceptionConfig, ViewEvaluator

    sampler = CandidateSampler(hand, SamplerParams(num_samples=num_samples))
    evaluator = ViewEvaluator(PerceptionConfig(image_size=image_size), detector=GraspDetector(sampler, None))
    found = []
    with Scene(table=True) as scene:
        placed = scene.add_object_at_pose(model, pose, collision="none")
        target = np.asarray(placed.mesh_world.bounds, dtype=np.float64).mean(axis=0)
        for _ in range(views):
            azimuth = rng.uniform(0.0, 2.0 * np.pi)
            elevation = rng.uniform(np.radians(20.0), np.radians(70.0))
            direction = np.array(
                [np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)]
            )
            _, cloud, _ = evaluator.observe(scene, target + standoff * direction, target, rng)
            if len(cloud) == 0:
                continue
            centre = cloud.points[int(rng.integers(len(cloud)))]
            found.append(sampler.sample(cloud, rng, centre=centre, radius=roi_radius))
    return GraspSet.concatenate(found)


def run_physics_check(
    models: list[ObjectModel],
    samples: int,
    rng: np.random.Generator,
    hand: HandGeometry | None = None,
    params: PhysicsCheckParams | None = None,
    views_per_object: int = 2,
    progress: bool = False,
) -> dict:
    """Label view candidates geometrically and in physics; return the agreement report.

    ``samples`` candidates are drawn over the objects (round robin), balanced between geometric
    positives and negatives where the views offer both.
    """
    from vpenv.grasp.ground_truth import MeshGroundTruth
    from vpenv.sim import resting_pose

    if samples < 1:
        raise ValueError(f"samples must be positive, got {samples}")
    if not models:
        raise ValueError("no objects to check")
    hand = HandGeometry() if hand is None else hand
    params = PhysicsCheckParams() if params is None else params
    per_object = [samples // len(models) + (1 if i < samples % len(models) else 0) for i in range(len(models))]
    labels, held, lifts, names = [], [], [], []
    iterator = zip(models, per_object)
    if progress:
        from tqdm import tqdm

        iterator = tqdm(list(iterator), desc="physics check", unit="object")
    for model, count in iterator:
        if count == 0:
            continue
        pose = resting_pose(model, rng)
        cands = candidate_views(model, pose, rng, views_per_object, hand)
        if len(cands) == 0:
            continue
        truth = MeshGroundTruth(model.mesh, hand, pose=pose)
        geo = truth.label(cands)
        pos, neg = np.flatnonzero(geo), np.flatnonzero(~geo)
        n_pos = min(len(pos), max(count // 2, count - len(neg)))
        pick = np.concatenate(
            [rng.choice(pos, n_pos, replace=False), rng.choice(neg, min(len(neg), count - n_pos), replace=False)]
        )
        with GripperTrials(model, pose, hand, params) as trials:
            result = trials.run(cands.subset(pick))
        labels.append(geo[pick])
        held.append(result.held)
        lifts.append(result.lift)
        names.extend([model.name] * len(pick))
    labels_a = np.concatenate(labels) if labels else np.zeros(0, bool)
    held_a = np.concatenate(held) if held else np.zeros(0, bool)
    report = agreement_matrix(labels_a, held_a)
    report["objects"] = sorted(set(names))
    report["params"] = asdict(params)
    return report
