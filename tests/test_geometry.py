import numpy as np
import pytest

from vpenv import geometry as g


def _random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


def test_invert_pose_round_trip():
    rng = np.random.default_rng(0)
    pose = g.make_pose(_random_rotation(rng), rng.normal(size=3))
    np.testing.assert_allclose(g.invert_pose(pose) @ pose, np.eye(4), atol=1e-12)


def test_look_at_points_camera_z_at_target_and_is_rotation():
    for pos in ([0.3, 0.1, 0.4], [0.0, 0.0, 0.5], [0.0, 0.0, -0.5], [0.2, -0.3, 0.0]):
        pose = g.look_at(pos, [0.0, 0.0, 0.0])
        rot = pose[:3, :3]
        np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-12)
        assert np.linalg.det(rot) == pytest.approx(1.0)
        forward = -np.asarray(pos) / np.linalg.norm(pos)
        np.testing.assert_allclose(rot[:, 2], forward, atol=1e-12)


def test_look_at_rejects_zero_direction():
    with pytest.raises(ValueError, match="zero look direction"):
        g.look_at([0.1, 0.2, 0.3], [0.1, 0.2, 0.3])


def test_head_on_view_is_theta_phi_zero():
    hand_depth = 0.06
    pose = np.eye(4)
    centre = g.grasp_centre(pose, hand_depth)
    camera = centre - 0.3 * pose[:3, 0]  # behind the hand, looking along the approach
    theta, phi = g.viewpoint_angles(pose, camera, hand_depth)
    assert theta == pytest.approx(0.0) and phi == pytest.approx(0.0)


def test_angles_direction_round_trip():
    rng = np.random.default_rng(1)
    theta = rng.uniform(-np.pi, np.pi, 100)
    phi = rng.uniform(-1.5, 1.5, 100)
    t2, p2 = g.direction_to_angles(g.angles_to_direction(theta, phi))
    np.testing.assert_allclose(g.wrap_angle(t2 - theta), 0.0, atol=1e-9)
    np.testing.assert_allclose(p2, phi, atol=1e-9)


def test_grasp_rotation_distance_is_symmetric_under_approach_flip():
    rng = np.random.default_rng(2)
    rot = _random_rotation(rng)
    flipped = rot @ g.FLIP_ABOUT_APPROACH
    assert g.rotation_angle(rot, flipped) == pytest.approx(np.pi)
    assert g.grasp_rotation_distance(rot, flipped) == pytest.approx(0.0, abs=1e-6)


def test_neighbourhood_mask_distance_and_angle():
    hand_depth = 0.06
    target = np.eye(4)
    near = g.make_pose(g.rotation_about_axis([0, 0, 1], np.deg2rad(10)), [0.01, 0, 0])
    far = g.make_pose(np.eye(3), [0.0, 0.05, 0])
    twisted = g.make_pose(g.rotation_about_axis([0, 0, 1], np.deg2rad(40)), [0.0, 0, 0])
    flipped = g.make_pose(g.FLIP_ABOUT_APPROACH, [0.0, 0.0, 0.0])
    mask = g.neighbourhood_mask(target, np.stack([near, far, twisted, flipped]), hand_depth)
    assert mask.tolist() == [True, False, False, True]


def test_fibonacci_hemisphere_unit_and_above_elevation():
    dirs = g.fibonacci_hemisphere(50, min_elevation=0.1)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0)
    assert np.all(dirs[:, 2] >= np.sin(0.1) - 1e-12)
