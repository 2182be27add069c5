"""What the shared physical defaults (:mod:`vpenv.sim.physics_constants`, :class:`ContactParams`,
:class:`ExecutionParams`) must do in PyBullet: objects rest on the table, the table holds an object
up to its friction angle, rolling resistance stops a cylinder on its side, and the Panda's grip
(finger force and grip friction) lifts the pool's boxes it can grasp."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from vpenv.experiments.physics_check import PhysicsCheckParams
from vpenv.geometry import rotation_angle
from vpenv.grasp.grasps import GraspSet
from vpenv.grasp.ground_truth import MeshGroundTruth
from vpenv.objects import ObjectModel
from vpenv.robot import PANDA_HAND, GraspExecutor, PandaArm, top_down_box_grasp
from vpenv.robot.grasp_execution import ExecutionParams
from vpenv.sim import Scene, resting_pose
from vpenv.sim import physics_constants as pc
from vpenv.sim.dynamics import mass_properties
from vpenv.sim.pile import ContactParams, PileParams, pile_pool

GRAVITY = 9.81


@pytest.fixture(scope="module")
def pool():
    return pile_pool()


def _simulate(world: Scene, seconds: float, gravity=(0.0, 0.0, -GRAVITY)) -> None:
    world.client.setGravity(*gravity)
    world.client.setTimeStep(pc.TIME_STEP)
    for _ in range(int(round(seconds / pc.TIME_STEP))):
        world.client.stepSimulation()


def _lying_pose_index(model: ObjectModel) -> int:
    """The first resting pose with the model's z axis (a cylinder's axis) horizontal."""
    transforms, _ = model.stable_poses()
    return next(i for i, t in enumerate(transforms) if abs(t[2, 2]) < 0.1)


def test_every_params_default_comes_from_the_one_source():
    pairs = [
        (PileParams().time_step, pc.TIME_STEP),
        (ContactParams().density, pc.OBJECT_DENSITY),
        (ContactParams().table_friction, pc.TABLE_FRICTION),
        (ContactParams().spinning_friction, pc.SPINNING_FRICTION),
        (ExecutionParams().time_step, pc.TIME_STEP),
        (ExecutionParams().finger_force, pc.FINGER_FORCE),
        (ExecutionParams().finger_speed, pc.FINGER_SPEED),
        (PhysicsCheckParams().time_step, pc.TIME_STEP),
        (PhysicsCheckParams().finger_force, pc.FINGER_FORCE),
        (PhysicsCheckParams().finger_speed, pc.FINGER_SPEED),
    ]
    assert all(default == source for default, source in pairs)


def test_pool_objects_resting_on_the_table_stay_put(pool):
    contact = ContactParams()
    with Scene() as world:
        for model in [m for m in pool if m.category in ("box", "cylinder")]:
            contact.reset_world(world)
            pose = resting_pose(model, np.random.default_rng(0), yaw=0.3, xy_range=0.0, stable_pose="most_probable")
            placed = contact.add(world, model, pose)
            _simulate(world, 1.0)
            end = world.dynamic_pose(placed)
            assert np.linalg.norm(end[:2, 3] - pose[:2, 3]) < 5e-4, model.name  # no slide
            assert abs(end[2, 3] - pose[2, 3]) < 2e-3, model.name  # neither sinks nor jumps
            assert rotation_angle(end[:3, :3], pose[:3, :3]) < math.radians(0.5), model.name  # no roll or tip


@pytest.mark.parametrize("table_friction", [pc.TABLE_FRICTION, 0.5])
def test_the_table_holds_an_object_up_to_the_friction_angle(table_friction):
    """A flat box (it slides long before it could tip) on a table tilted by ``angle`` (gravity
    turned instead): it stays below ``atan(friction x table_friction)``, slides above it."""
    contact = ContactParams(table_friction=table_friction)
    friction_angle = math.atan(contact.friction * contact.table_friction)  # PyBullet multiplies the two
    flat = ObjectModel("flat_box", "box", mesh=trimesh.creation.box([0.10, 0.10, 0.02]))
    moved = {}
    for angle in (friction_angle - math.radians(3.0), friction_angle + math.radians(3.0)):
        with Scene() as world:
            contact.reset_world(world)
            pose = resting_pose(flat, np.random.default_rng(0), yaw=0.0, xy_range=0.0, stable_pose="most_probable")
            placed = contact.add(world, flat, pose)
            _simulate(world, 1.0, gravity=(GRAVITY * math.sin(angle), 0.0, -GRAVITY * math.cos(angle)))
            moved[angle] = float(world.dynamic_pose(placed)[0, 3] - pose[0, 3])
    below, above = moved.values()
    assert abs(below) < 1e-3 and above > 0.01, moved


def test_rolling_resistance_stops_a_cylinder_on_its_side(pool):
    """Rolling friction and damping stand in for the rolling resistance a convex-hull cylinder
    lacks: pushed to roll at 0.3 m/s, a pool cylinder lying on its side stops within 8 cm and
    2 s; with PyBullet's defaults (the scene's) it rolls out of the pile's workspace."""
    workspace = PileParams().workspace_half_size
    pybullet_defaults = ContactParams(rolling_friction=0.0001, linear_damping=0.04, angular_damping=0.04)
    cylinders = [m for m in pool if m.category == "cylinder"]
    thin, thick = min(cylinders, key=lambda m: m.mesh.extents[0]), max(cylinders, key=lambda m: m.mesh.extents[0])
    for model in (thin, thick):
        rolled = {}
        for name, contact in (("contact", ContactParams()), ("defaults", pybullet_defaults)):
            with Scene() as world:
                contact.reset_world(world)
                pose = resting_pose(
                    model, np.random.default_rng(0), yaw=0.0, xy_range=0.0, stable_pose=_lying_pose_index(model)
                )
                placed = contact.add(world, model, pose)
                _simulate(world, 0.1)
                axis = pose[:3, 2]
                direction = np.cross([0.0, 0.0, 1.0], axis)
                direction /= np.linalg.norm(direction)
                radius = 0.5 * float(model.mesh.extents[:2].mean())
                spin = np.cross([0.0, 0.0, 1.0], direction) * (0.3 / radius)  # rolling without slipping
                world.client.resetBaseVelocity(placed.body_id, (0.3 * direction).tolist(), spin.tolist())
                start = world.dynamic_pose(placed)[:2, 3]
                _simulate(world, 2.0)
                rolled[name] = float(np.linalg.norm(world.dynamic_pose(placed)[:2, 3] - start))
                if name == "contact":
                    speed = np.linalg.norm(world.client.getBaseVelocity(placed.body_id)[0])
                    assert speed < 0.01, (model.name, speed)
        assert rolled["contact"] < 0.08 and rolled["defaults"] > workspace, (model.name, rolled)


def _graspable_pose(model: ObjectModel) -> int:
    """The first resting pose in which :func:`top_down_box_grasp` is true for the Panda's hand."""
    for index in range(len(model.stable_poses()[1])):
        with Scene() as scene:
            placed = scene.add_object(model, np.random.default_rng(0), yaw=0.0, xy_range=0.0, stable_pose=index)
            grasp = top_down_box_grasp(placed)
            if MeshGroundTruth(model.mesh, PANDA_HAND, pose=placed.pose).label(GraspSet(grasp[None], np.zeros(1)))[0]:
                return index
    raise AssertionError(f"{model.name} has no resting pose with a true top-down grasp")


@pytest.mark.parametrize("name", ["box_002", "box_010"])
def test_the_panda_grip_lifts_a_pool_box_and_coulomb_bounds_it(pool, name):
    """The two heaviest pool boxes the Panda's 8 cm opening takes (0.31 kg at the pool's density)
    are lifted with the default finger force and grip friction, also at 1.2 times their mass. A
    box heavier than Coulomb's bound for two fingers (2 x force x friction / g) must slip."""
    model = next(m for m in pool if m.name == name)
    params = ExecutionParams()
    coulomb_kg = 2.0 * params.finger_force * params.grip_friction / GRAVITY
    volume = mass_properties(model, 1.0)[0]  # kg at 1 kg/m^3
    with Scene() as scene:
        arm = PandaArm(scene)
        placed = scene.add_object(
            model, np.random.default_rng(0), yaw=0.0, xy_range=0.0, stable_pose=_graspable_pose(model)
        )
        grasp = top_down_box_grasp(placed)
        for density in (ContactParams().density, 1.2 * ContactParams().density, 1.1 * coulomb_kg / volume):
            outcome = GraspExecutor(arm, params=params, contact=ContactParams(density=density)).execute(
                grasp, target=placed
            )
            mass = density * volume
            if mass < coulomb_kg:
                assert outcome.success and outcome.finger_contacts == 2, (name, mass, outcome.cause)
                assert outcome.lift >= params.success_height
            else:
                assert not outcome.success and outcome.lift < params.success_height, (name, mass)
