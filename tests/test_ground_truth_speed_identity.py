"""Mesh ground truth: the pairs without the sphere query give the same details as with it."""

import numpy as np
import pytest
from _clouds import box_mesh, cylinder_mesh, view_cloud

from vpenv.grasp.grasps import GraspSet
from vpenv.grasp.ground_truth import GroundTruthParams, MeshGroundTruth
from vpenv.grasp.hand import HandGeometry
from vpenv.grasp.sampler import CandidateSampler

HAND = HandGeometry()
FIELDS = ("collision", "buried", "table", "closing_points", "width", "viable_left", "viable_right", "label")


def _candidates(mesh, seed: int) -> GraspSet:
    cloud = view_cloud(mesh, [0.25, 0.1, 0.25], [0.0, 0.0, 0.09], width=120, height=90)
    cands = CandidateSampler().sample(cloud, np.random.default_rng(seed), centre=[0.0, 0.0, 0.12], radius=0.08)
    # Jittered copies, a NaN pose and one below the table.
    rng = np.random.default_rng(seed)
    jitter = cands.poses.copy()
    jitter[:, :3, 3] += rng.normal(scale=0.004, size=(len(jitter), 3))
    poses = np.concatenate([cands.poses, jitter])
    poses[0, 0, 0] = np.nan
    poses[1, 2, 3] = -0.05
    return GraspSet(poses, np.zeros(len(poses)))


@pytest.mark.parametrize("params", [GroundTruthParams(), GroundTruthParams(max_pairs=200_000)])
@pytest.mark.parametrize("shape", ["box", "cylinder"])
def test_pairs_without_the_sphere_query_label_alike(shape, params):
    mesh = box_mesh((0.06, 0.10, 0.18)) if shape == "box" else cylinder_mesh()
    grasps = _candidates(mesh, seed=3)
    fast = MeshGroundTruth(mesh, HAND, params)
    queried = MeshGroundTruth(mesh, HAND, params)
    assert fast._box_in_sphere
    queried._box_in_sphere = False  # every group takes the cKDTree sphere query
    a, b = fast.label_details(grasps), queried.label_details(grasps)
    assert a.label.sum() > 0
    for field in FIELDS:
        x, y = getattr(a, field), getattr(b, field)
        assert x.dtype == y.dtype
        np.testing.assert_array_equal(x, y, err_msg=field)


def test_exact_contact_tolerance_keeps_the_sphere_query():
    assert not MeshGroundTruth(box_mesh(), HAND, GroundTruthParams(contact_tolerance=0.0))._box_in_sphere
