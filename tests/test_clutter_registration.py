"""The alignment view's registration (vpenv.clutter.registration) and view 3's two modes
(vpenv.clutter.steps.AlignStep): ``register`` moves the target by the correction and keeps its
score, ``nearest`` takes the closest plannable candidate."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh
from _clouds import box_mesh, view_cloud

from vpenv.clutter.belief import BeliefParams
from vpenv.clutter.registration import Registration, estimate_normals, register, rejection, subsample
from vpenv.clutter.steps import AlignParams, AlignStep, AttemptState
from vpenv.clutter.strategy import ViewRecord
from vpenv.geometry import grasp_centre, make_pose, rotation_about_axis, rotation_angle
from vpenv.grasp.detector import Detection
from vpenv.grasp.grasps import GraspSet
from vpenv.pointcloud import PointCloud
from vpenv.robot import PANDA_HAND

#: Where the scene's target sits (the registration's pivot).
CENTRE = np.array([0.45, 0.05, 0.03])


def _scene() -> trimesh.Trimesh:
    """Two boxes on the table side by side (a small pile)."""
    a = box_mesh((0.06, 0.04, 0.05))
    a.apply_translation(CENTRE - [0.0, 0.0, 0.03])
    b = box_mesh((0.05, 0.07, 0.08))
    b.apply_translation(CENTRE + [0.065, 0.02, -0.03])
    return trimesh.util.concatenate([a, b])


def _correction(degrees: float, shift, axis=(0.3, 0.5, 0.8)) -> np.ndarray:
    """A rigid transform turning ``degrees`` about ``axis`` through :data:`CENTRE`, then shifting."""
    rotation = rotation_about_axis(np.asarray(axis) / np.linalg.norm(axis), math.radians(degrees))
    return make_pose(rotation, CENTRE - rotation @ CENTRE + np.asarray(shift, dtype=np.float64))


def _views(correction: np.ndarray, late=(-0.08, -0.22, 0.22)) -> tuple[PointCloud, PointCloud]:
    """The scene seen from an oblique camera 0.53 m away (the earlier view), and the scene moved
    by ``correction`` seen from ``late`` (offset from the moved target; the alignment view, 0.32 m
    away by default): different, overlapping parts of the two boxes."""
    mesh = _scene()
    early = view_cloud(mesh, CENTRE + [-0.30, -0.25, 0.35], CENTRE, width=120, height=90)
    moved = mesh.copy()
    moved.apply_transform(correction)
    camera = correction[:3, :3] @ CENTRE + correction[:3, 3] + np.asarray(late)
    return early, view_cloud(moved, camera, CENTRE, width=120, height=90)


# ------------------------------------------------------------------------------ registration
def test_registration_recovers_a_known_rigid_offset():
    truth = _correction(5.0, [0.01, 0.0, 0.0])
    early, late = _views(truth)
    result = register(early.points, late.points, late.normals, source_normals=early.normals, pivot=CENTRE)
    assert result.converged and result.fitness > 0.5
    np.testing.assert_allclose(result.transform[:3, 3], truth[:3, 3], atol=1e-3)
    assert math.degrees(float(rotation_angle(result.transform[:3, :3], truth[:3, :3]))) < 0.2
    moved_centre = truth[:3, :3] @ CENTRE + truth[:3, 3]
    assert result.translation == pytest.approx(float(np.linalg.norm(moved_centre - CENTRE)), abs=1.5e-3)
    assert result.rotation_deg == pytest.approx(5.0, abs=0.5)
    p = AlignParams()
    assert rejection(result, p.max_translation, p.max_rotation_deg, p.min_fitness, p.max_free) is None
    assert result.free == 0
    # the same without normals (estimated from each cloud's neighbours)
    plain = register(early.points, late.points, pivot=CENTRE)
    np.testing.assert_allclose(plain.transform[:3, 3], truth[:3, 3], atol=2e-3)
    assert math.degrees(float(rotation_angle(plain.transform[:3, :3], truth[:3, :3]))) < 0.5


def test_no_offset_gives_the_identity():
    early, late = _views(np.eye(4))
    result = register(early.points, late.points, late.normals, source_normals=early.normals, pivot=CENTRE)
    assert result.converged and result.translation < 5e-4 and result.rotation_deg < 0.1
    assert result.fitness_before == result.fitness and rejection(result, 0.05, 8.0, 0.4) == "no_gain"


def test_what_the_clouds_leave_free_is_left_out_of_the_correction():
    """A flat patch pins down only the motion along its normal and the tilts: the slide along it
    and the turn about its normal are left free (no correction invented along them); a shift
    off the patch is recovered."""
    g = np.arange(-0.05, 0.05001, 0.0025)
    x, y = np.meshgrid(g, g)
    patch = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)]) + CENTRE
    normals = np.tile([0.0, 0.0, 1.0], (len(patch), 1))
    result = register(patch, patch + [0.004, 0.003, 0.006], normals, source_normals=normals, pivot=CENTRE)
    assert result.converged and result.free == 3
    np.testing.assert_allclose(result.transform[:3, 3], [0.0, 0.0, 0.006], atol=1e-6)
    assert result.rotation_deg < 1e-3 and result.constraint_translation < 1e-9
    p = AlignParams()
    assert rejection(result, p.max_translation, p.max_rotation_deg, p.min_fitness, p.max_free) is None
    assert rejection(result, p.max_translation, p.max_rotation_deg, p.min_fitness, max_free=2) == "degenerate"


def test_a_too_large_offset_is_rejected():
    p = AlignParams()
    early, late = _views(_correction(25.0, [0.05, -0.03, 0.0]))
    result = register(early.points, late.points, late.normals, source_normals=early.normals, pivot=CENTRE)
    assert rejection(result, p.max_translation, p.max_rotation_deg, p.min_fitness, p.max_free) is not None
    # the reasons, in order of the tests
    ok = Registration(np.eye(4), 0.01, 2.0, 0.9, 0.001, 5, True, 100, 100)
    assert rejection(ok, 0.03, 15.0, 0.3) is None
    assert rejection(Registration(np.eye(4), 0.01, 2.0, 0.9, 0.001, 40, False, 100, 100), 0.03, 15.0, 0.3) == (
        "not_converged"
    )
    assert rejection(Registration(np.eye(4), 0.01, 2.0, 0.2, 0.001, 5, True, 100, 100), 0.03, 15.0, 0.3) == (
        "low_fitness"
    )
    assert rejection(Registration(np.eye(4), 0.04, 2.0, 0.9, 0.001, 5, True, 100, 100), 0.03, 15.0, 0.3) == (
        "large_translation"
    )
    assert rejection(Registration(np.eye(4), 0.01, 16.0, 0.9, 0.001, 5, True, 100, 100), 0.03, 15.0, 0.3) == (
        "large_rotation"
    )
    same = Registration(np.eye(4), 0.01, 2.0, 0.9, 0.001, 5, True, 100, 100, fitness_before=0.9)
    assert rejection(same, 0.03, 15.0, 0.3) == "no_gain"
    loose = Registration(np.eye(4), 0.01, 2.0, 0.9, 0.001, 5, True, 100, 100, 0.001, 0.05, free=4)
    assert rejection(loose, 0.03, 15.0, 0.3) is None and rejection(loose, 0.03, 15.0, 0.3, max_free=3) == "degenerate"


def test_too_few_points_do_not_register():
    result = register(np.zeros((5, 3)), np.random.default_rng(0).uniform(size=(100, 3)), None)
    assert not result.converged and result.fitness == 0.0 and np.array_equal(result.transform, np.eye(4))
    assert rejection(result, 0.03, 15.0, 0.3) == "not_converged"


def test_normals_subsample_and_bad_input():
    rng = np.random.default_rng(1)
    plane = np.column_stack([rng.uniform(size=(200, 2)), np.zeros(200)])
    normals = estimate_normals(plane)
    np.testing.assert_allclose(np.abs(normals[:, 2]), 1.0, atol=1e-9)
    assert len(subsample(plane, 60)) <= 60 and np.array_equal(subsample(plane, 60)[1], plane[4])
    with pytest.raises(ValueError, match="source"):
        register(np.zeros((10, 2)), plane)
    with pytest.raises(ValueError, match="normals"):
        register(plane, plane, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="max_distance"):
        register(plane, plane, max_distance=0.0)


# ------------------------------------------------------------------------------ view 3's modes
def _grasp() -> np.ndarray:
    """A top-down grasp on the small box, its grasp centre at :data:`CENTRE`."""
    rotation = np.stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]], axis=1)
    return make_pose(rotation, CENTRE + [0.0, 0.0, 0.5 * PANDA_HAND.hand_depth])


class _World:
    """The world's decisions a step reads: :meth:`plannable` by a rule, and :meth:`look`."""

    def __init__(self, plannable=lambda pose: True, view=None) -> None:
        self.rule, self.view, self.asked = plannable, view, []

    def plannable(self, pose, points, params=None) -> bool:
        self.asked.append(np.asarray(pose).copy())
        return bool(self.rule(np.asarray(pose)))

    def look(self, joints, rng, centre=None, radius=None):
        return self.view


def _state(world, points, detections=None) -> AttemptState:
    near = SimpleNamespace(detector=SimpleNamespace(), detect=lambda *a, **k: (detections, {}))
    runner = SimpleNamespace(hand=PANDA_HAND, belief=BeliefParams(), near=near)
    state = AttemptState(world, runner, np.random.default_rng(0))
    state.grasp, state.score, state.points = _grasp(), 5.0, points
    return state


def _view(cloud: PointCloud):
    return SimpleNamespace(cloud=cloud, position=cloud.camera_position, joints=np.zeros(7))


def test_register_moves_the_grasp_by_the_correction_and_keeps_its_score():
    truth = _correction(5.0, [0.01, 0.0, 0.0])
    early, late = _views(truth)
    step = AlignStep("alignment", AlignParams())
    world = _World()
    state = _state(world, early.points)
    record = ViewRecord(3, True)
    chosen = step.choose(state, _view(late), late, record)
    assert chosen is not None
    pose, score = chosen
    assert score == 5.0
    np.testing.assert_allclose(pose[:3, 3], (truth @ _grasp())[:3, 3], atol=2e-3)
    assert math.degrees(float(rotation_angle(pose[:3, :3], (truth @ _grasp())[:3, :3]))) < 0.5
    info = record.registration
    assert info["outcome"] == "applied" and info["reason"] is None and info["plannable"] is None
    assert info["translation"] == pytest.approx(float(np.linalg.norm(grasp_centre(pose, 0.046) - CENTRE)), abs=1e-9)
    assert info["converged"] and 0 < info["fitness"] <= 1 and "registration" in record.ms


def test_register_keeps_the_grasp_when_the_moved_one_is_not_plannable_or_the_correction_implausible():
    truth = _correction(5.0, [0.01, 0.0, 0.0])
    early, late = _views(truth)
    target = _grasp()
    world = _World(plannable=lambda pose: np.array_equal(pose, target))  # only the unmoved grasp
    record = ViewRecord(3, True)
    assert AlignStep("alignment", AlignParams()).choose(_state(world, early.points), _view(late), late, record) is None
    assert record.registration["outcome"] == "kept" and record.registration["reason"] == "not_plannable"
    assert record.registration["plannable"] is True
    # a correction above the limits is rejected: the grasp stays, and whether it is plannable is recorded
    world = _World(plannable=lambda pose: False)
    record = ViewRecord(3, True)
    tight = AlignParams(max_translation=0.002)
    assert AlignStep("alignment", tight).choose(_state(world, early.points), _view(late), late, record) is None
    assert record.registration["outcome"] == "rejected" and record.registration["reason"] == "large_translation"
    assert record.registration["plannable"] is False and len(world.asked) == 1  # only the unmoved grasp asked


def test_take_with_register_makes_the_new_view_the_grasps_view():
    truth = _correction(5.0, [0.01, 0.0, 0.0])
    early, late = _views(truth)
    view = _view(late)
    state = _state(_World(view=view), early.points)
    step = AlignStep("alignment", AlignParams())
    look = SimpleNamespace(position=late.camera_position, look_at=CENTRE, joints=np.zeros(7), distance=0.27)
    look.visibility = None
    assert step.take(state, look)
    assert state.grasp_view is view and state.score == 5.0 and state.fallback == []
    assert state.records[-1].chosen and state.records[-1].score == 5.0 and state.points is late.points
    # rejected: the grasp, its view and its cloud stay; view 3 is a fallback
    before = _state(_World(view=view), early.points)
    grasp = before.grasp.copy()
    assert not AlignStep("alignment", AlignParams(max_rotation_deg=1.0)).take(before, look)
    assert np.array_equal(before.grasp, grasp) and before.grasp_view is None and before.fallback == [3]
    assert before.records[-1].registration["outcome"] == "rejected" and not before.records[-1].chosen


def test_nearest_takes_the_closest_plannable_candidate_unscored():
    """The paper's view 3: among the candidates within 2 cm / 20 deg of the target, by
    ``distance / 2 cm + angle / 20 deg``, the first plannable; no registration."""
    target = _grasp()
    offsets = [0.015, 0.004, 0.03, 0.008]  # along the closing direction; the third is outside the 2 cm
    poses = np.stack([make_pose(target[:3, :3], target[:3, 3] + [0.0, d, 0.0]) for d in offsets])
    candidates = GraspSet(poses, np.full(4, 0.03), scores=np.array([9.0, 1.0, 9.0, 9.0]))
    detection = Detection(candidates)
    cloud = PointCloud(np.zeros((0, 3)), None, np.zeros(3))
    step = AlignStep("alignment-nearest", AlignParams(mode="nearest"))
    world = _World()
    record = ViewRecord(3, True)
    pose, score = step.choose(_state(world, np.zeros((0, 3)), detection), _view(cloud), cloud, record)
    assert np.array_equal(pose, poses[1]) and score is None and record.registration is None
    assert record.candidates == 4
    # the closest refused: the next closest within the neighbourhood
    world = _World(plannable=lambda p: not np.array_equal(p, poses[1]))
    pose, _ = step.choose(_state(world, np.zeros((0, 3)), detection), _view(cloud), cloud, ViewRecord(3, True))
    assert np.array_equal(pose, poses[3])
    assert [float(p[1, 3] - target[1, 3]) for p in world.asked] == pytest.approx([0.004, 0.008])
