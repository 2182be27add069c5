"""Physics sanity check: a simulated gripper agrees with known geometric answers."""

import json

import numpy as np
import pytest
import trimesh
from _clouds import top_down_grasp

from vpenv.experiments.physics_check import GripperTrials, PhysicsCheckParams, agreement_matrix
from vpenv.geometry import make_pose
from vpenv.grasp.grasps import GraspSet
from vpenv.grasp.ground_truth import MeshGroundTruth
from vpenv.grasp.hand import HandGeometry
from vpenv.objects.model import ObjectModel


def _box_model(extents):
    return ObjectModel(
        name="test_box", category="box", mesh=trimesh.creation.box(extents=extents), split="test", source="test"
    )


@pytest.fixture(scope="module")
def box_trials():
    extents = (0.06, 0.12, 0.16)
    model = _box_model(extents)
    pose = make_pose(np.eye(3), [0.0, 0.0, extents[2] / 2])
    with GripperTrials(model, pose, HandGeometry()) as trials:
        yield model, pose, trials


def test_known_grasps_hold_or_drop_as_the_ground_truth_says(box_trials):
    model, pose, trials = box_trials
    top = 0.16 + 0.03
    poses = np.stack(
        [
            top_down_grasp([1, 0, 0], palm_z=top),  # across the 6 cm faces: holds
            top_down_grasp([1, 1, 0], palm_z=top),  # across the diagonal (13 cm): the fingers hit the top
            top_down_grasp([1, 0, 0], palm_z=top, centre_xy=(0.0, 0.2)),  # nothing between the fingers
        ]
    )
    grasps = GraspSet(poses, np.zeros(3))
    result = trials.run(grasps)
    np.testing.assert_array_equal(result.held, [True, False, False])
    assert result.lift[0] > 0.05 and result.finger_contacts[0] == 2
    assert result.opening[0] == pytest.approx(0.06, abs=0.003)
    labels = MeshGroundTruth(model.mesh, HandGeometry(), pose=pose).label(grasps)
    np.testing.assert_array_equal(labels, result.held)


def test_trials_start_from_the_same_state(box_trials):
    _, _, trials = box_trials
    pose = top_down_grasp([1, 0, 0], palm_z=0.19)
    first, second = trials.trial(pose), trials.trial(pose)
    assert first[0] == second[0] and first[2] == second[2]
    assert first[1] == pytest.approx(second[1], abs=1e-3)  # the contact solver's warm start differs


def test_agreement_matrix_counts():
    report = agreement_matrix([True, True, False, False, False], [True, False, True, False, False])
    assert (report["true_held"], report["true_dropped"], report["false_held"], report["false_dropped"]) == (1, 1, 1, 2)
    assert report["agreement"] == pytest.approx(0.6)
    assert report["precision"] == pytest.approx(0.5)
    assert np.isnan(agreement_matrix([], [])["agreement"])
    with pytest.raises(ValueError):
        agreement_matrix([True], [True, False])


def test_bad_params_raise():
    with pytest.raises(ValueError, match="finger_force"):
        PhysicsCheckParams(finger_force=0)
    with pytest.raises(ValueError, match="friction"):
        PhysicsCheckParams(friction_deg=90)


def test_command_prints_and_writes_the_agreement(tmp_path, capsys):
    from vpenv.cli import main

    out = tmp_path / "report.json"
    code = main(
        [
            "physics-check",
            "--object-set",
            "boxes?n=4",
            "--split",
            "all",
            "--objects",
            "1",
            "--samples",
            "4",
            "--seed",
            "1",
            "--json",
            str(out),
        ]
    )
    assert code == 0
    report = json.loads(out.read_text())
    assert report["n"] == 4
    assert report["true_held"] + report["true_dropped"] + report["false_held"] + report["false_dropped"] == 4
    assert "agreement" in capsys.readouterr().out
