"""Near-target hand search: the TargetNeighbourhood prefilter is exact (same candidates as the
full search followed by geometry.neighbourhood_mask) and actually prunes."""

import numpy as np
import pytest
import torch
from _clouds import box_mesh, cylinder_mesh, view_cloud

from vpenv.geometry import grasp_centre, grasp_rotation_distance, neighbourhood_mask
from vpenv.grasp.classifier import GraspClassifier, LeNet
from vpenv.grasp.detector import GraspDetector
from vpenv.grasp.ground_truth import MeshGroundTruth
from vpenv.grasp.images import ImageParams
from vpenv.grasp.sampler import CandidateSampler, SamplerParams, TargetNeighbourhood

CAMERA = np.array([0.3 * np.cos(0.4), 0.3 * np.sin(0.4), 0.25])
ROI = 0.08


@pytest.fixture(scope="module")
def scenes():
    """(name, mesh, cloud, ROI centre) for a box and a cylinder view."""
    out = []
    for name, mesh, look in (("box", box_mesh(), [0.0, 0.0, 0.09]), ("cylinder", cylinder_mesh(), [0.0, 0.0, 0.07])):
        out.append((name, mesh, view_cloud(mesh, CAMERA, look, width=160, height=120), np.array(look)))
    return out


def _search(sampler, cloud, look, seed, neighbourhood=None):
    """What ``sampler.sample(cloud, default_rng(seed), look, ROI, neighbourhood)`` searches, with
    each grasp's sample and orientation index and the local frames."""
    points, normals = sampler.preprocess(cloud, look, ROI)
    return sampler.search(points, normals, sampler.draw_samples(points, np.random.default_rng(seed)), neighbourhood)


def _assert_same(fast, full, inside):
    np.testing.assert_array_equal(fast.grasps.poses, full.grasps.poses[inside])
    np.testing.assert_array_equal(fast.grasps.widths, full.grasps.widths[inside])
    np.testing.assert_array_equal(fast.sample_index, full.sample_index[inside])
    np.testing.assert_array_equal(fast.orientation_index, full.orientation_index[inside])


@pytest.mark.parametrize("axis", ["curvature", "normal"])
def test_neighbourhood_search_equals_full_search_then_filter(scenes, axis):
    sampler = CandidateSampler(params=SamplerParams(hand_axis=axis))
    depth = sampler.hand.hand_depth
    checked = nonempty = 0
    for _name, _mesh, cloud, look in scenes:
        for seed in (0, 1):
            full = _search(sampler, cloud, look, seed)
            assert len(full.grasps) > 20
            pick = np.random.default_rng(seed + 7).choice(len(full.grasps), 3, replace=False)
            targets = [(full.grasps.poses[i], 0.02, np.deg2rad(20.0)) for i in pick]
            # a wider neighbourhood, and a target that is no candidate (shifted and turned)
            targets.append((full.grasps.poses[pick[0]], 0.035, np.deg2rad(45.0)))
            turned = full.grasps.poses[pick[1]].copy()
            c, s = np.cos(0.3), np.sin(0.3)
            turned[:3, :3] = turned[:3, :3] @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            turned[:3, 3] += [0.005, -0.004, 0.003]
            targets.append((turned, 0.02, np.deg2rad(20.0)))
            for target, dist, angle in targets:
                nb = TargetNeighbourhood(target, depth, dist, angle)
                inside = neighbourhood_mask(target, full.grasps.poses, depth, dist, angle)
                fast = _search(sampler, cloud, look, seed, nb)
                _assert_same(fast, full, inside)
                checked += 1
                nonempty += int(inside.any())
    assert checked == 20 and nonempty >= 12


@pytest.mark.parametrize("axis", ["curvature", "normal"])
def test_candidates_on_the_boundary_are_kept(scenes, axis):
    """A neighbourhood whose distance and angle are exactly some candidate's: that candidate is
    kept (the prefilter's slack guards against rounding), and the result still equals the filter."""
    sampler = CandidateSampler(params=SamplerParams(hand_axis=axis))
    depth = sampler.hand.hand_depth
    _name, _mesh, cloud, look = scenes[0]
    full = _search(sampler, cloud, look, 3)
    poses = full.grasps.poses
    target = poses[len(poses) // 2]
    dist = np.linalg.norm(grasp_centre(poses, depth) - grasp_centre(target, depth), axis=1)
    angle = grasp_rotation_distance(target[:3, :3], poses[:, :3, :3])
    ranked = np.argsort(dist + angle)  # a near, but not identical, candidate
    edge = int(ranked[min(3, len(ranked) - 1)])
    nb = TargetNeighbourhood(target, depth, max(float(dist[edge]), 1e-6), max(float(angle[edge]), 1e-6))
    inside = nb.mask(full.grasps)
    assert inside[edge]
    fast = _search(sampler, cloud, look, 3, nb)
    _assert_same(fast, full, inside)


@pytest.mark.parametrize("axis", ["curvature", "normal"])
def test_prefilter_is_conservative_and_prunes(scenes, axis):
    sampler = CandidateSampler(params=SamplerParams(hand_axis=axis))
    depth = sampler.hand.hand_depth
    for _name, _mesh, cloud, look in scenes:
        full = _search(sampler, cloud, look, 5)
        for i in (0, len(full.grasps) // 3, len(full.grasps) - 1):
            nb = TargetNeighbourhood(full.grasps.poses[i], depth)
            inside = nb.mask(full.grasps)
            hands = sampler.reachable_hands(full.frames, nb)
            near = sampler.reachable_samples(full.frames.samples, nb)
            # every candidate inside the neighbourhood comes from a hand and a sample the prefilter keeps
            assert np.all(hands[full.sample_index[inside], full.orientation_index[inside]])
            assert np.all(near[full.sample_index[inside]])
            assert np.all(near[np.any(hands, axis=1)])  # the sample bound is looser than the hand bound
            # ... and it prunes: a 2 cm / 20 deg neighbourhood leaves few of the 1600 hands
            assert hands.sum() < 0.1 * hands.size
            assert near.sum() < 0.8 * len(near)


def test_neighbourhood_result_frames_and_errors(scenes):
    sampler = CandidateSampler()
    _name, _mesh, cloud, look = scenes[0]
    full = _search(sampler, cloud, look, 0)
    nb = TargetNeighbourhood(full.grasps.poses[0], sampler.hand.hand_depth)
    fast = _search(sampler, cloud, look, 0, nb)
    near = sampler.reachable_samples(full.frames.samples, nb)
    np.testing.assert_array_equal(fast.frames.normals[near], full.frames.normals[near])
    assert np.all(np.isnan(fast.frames.normals[~near]))
    np.testing.assert_array_equal(nb(full.grasps), neighbourhood_mask(nb.target_pose, full.grasps.poses, nb.hand_depth))
    with pytest.raises(ValueError, match="target_pose"):
        TargetNeighbourhood(np.eye(3), 0.06)
    with pytest.raises(ValueError, match="max_distance"):
        TargetNeighbourhood(np.eye(4), 0.06, max_distance=0.0)
    with pytest.raises(TypeError, match="TargetNeighbourhood"):
        sampler.sample(cloud, np.random.default_rng(0), neighbourhood=np.eye(4))
    # a target far from the cloud: nothing to search, a defined empty result
    far = np.eye(4)
    far[:3, 3] = [1.0, 1.0, 1.0]
    empty = sampler.sample(cloud, np.random.default_rng(0), neighbourhood=TargetNeighbourhood(far, 0.06))
    assert len(empty) == 0


def test_detector_neighbourhood_equals_keep_filter(scenes):
    """GraspDetector.detect(neighbourhood=...) gives the same candidates, scores and labels as
    the full search with the neighbourhood as its keep filter."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        classifier = GraspClassifier(LeNet(channels=3))
    sampler = CandidateSampler()
    detector = GraspDetector(sampler, classifier, ImageParams(channels=3))
    name, mesh, cloud, look = scenes[1]
    truth = MeshGroundTruth(mesh, sampler.hand)
    probe = sampler.sample(cloud, np.random.default_rng(1), centre=look, radius=ROI)
    nb = TargetNeighbourhood(probe.poses[len(probe) // 2], sampler.hand.hand_depth)
    slow = detector.detect(cloud, np.random.default_rng(1), centre=look, radius=ROI, keep=nb, ground_truth=truth)
    fast = detector.detect(
        cloud, np.random.default_rng(1), centre=look, radius=ROI, neighbourhood=nb, ground_truth=truth
    )
    assert slow.num_kept > 0 and slow.num_found > slow.num_kept
    assert fast.num_found == fast.num_kept == slow.num_kept
    np.testing.assert_array_equal(fast.candidates.poses, slow.candidates.poses)
    np.testing.assert_array_equal(fast.candidates.scores, slow.candidates.scores)
    np.testing.assert_array_equal(fast.candidates.labels, slow.candidates.labels)


def test_local_frames_do_not_depend_on_the_other_samples(scenes):
    """Frames computed for a subset of samples equal those rows of the frames of all samples,
    bit for bit (the near-target search computes frames only where a hand may reach)."""
    from vpenv.grasp.local_frames import compute_local_frames

    sampler = CandidateSampler()
    _name, _mesh, cloud, look = scenes[1]
    pts, nrm = sampler.preprocess(cloud, look, ROI)
    samples = pts[np.random.default_rng(4).choice(len(pts), 150, replace=False)]
    every = compute_local_frames(pts, nrm, samples)
    pick = np.random.default_rng(5).permutation(150)[:37]
    some = compute_local_frames(pts, nrm, samples[pick])
    for name in ("normals", "binormals", "curvature_axes"):
        np.testing.assert_array_equal(getattr(some, name), getattr(every, name)[pick])
