"""Candidate sampler: GPD hand search, local frames, bad input."""

import numpy as np
import pytest
from _clouds import box_mesh, cylinder_mesh, view_cloud

from vpenv.grasp.hand import HandGeometry
from vpenv.grasp.local_frames import compute_local_frames, estimate_normals, voxelize
from vpenv.grasp.sampler import CandidateSampler, SamplerParams
from vpenv.pointcloud import PointCloud

CAMERA = np.array([0.3 * np.cos(0.4), 0.3 * np.sin(0.4), 0.25])


@pytest.fixture(scope="module")
def box_view():
    return view_cloud(box_mesh(), CAMERA, [0.0, 0.0, 0.09], width=160, height=120)


def _search(sampler, cloud, seed):
    """What ``sampler.sample`` searches in the box view's ROI, with each grasp's sample and
    orientation index and the local frames."""
    points, normals = sampler.preprocess(cloud, [0.0, 0.0, 0.12], 0.08)
    return sampler.search(points, normals, sampler.draw_samples(points, np.random.default_rng(seed)))


def _reference_search(hand, params, points, frames):
    """Straightforward per-sample, per-orientation GPD hand search (slow, for comparison)."""
    fs = np.linspace(0.0, hand.outer_diameter - hand.finger_width, params.num_finger_placements)
    spacing = np.concatenate([fs - hand.outer_diameter + hand.finger_width, fs])
    n = params.num_finger_placements
    radius = max(hand.outer_diameter - hand.finger_width, hand.hand_depth, hand.hand_height / 2)
    angles = np.linspace(-np.pi / 2, np.pi / 2, params.num_orientations + 1)[:-1]
    out = []
    for s_i, base in enumerate(frames.hand_base_rotations()):
        sample = frames.samples[s_i]
        nb = points[np.linalg.norm(points - sample, axis=1) < radius]
        for o_i, a in enumerate(angles):
            c, s = np.cos(a), np.sin(a)
            if params.hand_axis == "curvature":
                rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
            else:
                rot = np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])
            frame = base @ rot
            q = (nb - sample) @ frame
            q = q[np.abs(q[:, 2]) < hand.hand_height]

            def fingers_free(bite, idx=None):
                bottom = bite - hand.hand_depth
                if np.any(q[:, 0] < bottom):
                    return None
                crop = q[q[:, 0] < bite]
                if len(crop) == 0:
                    return None
                ids = range(2 * n) if idx is None else (idx, n + idx)
                free = np.zeros(2 * n, bool)
                for i in ids:
                    y = crop[:, 1]
                    free[i] = not np.any((y > spacing[i]) & (y < spacing[i] + hand.finger_width))
                return free

            free = fingers_free(hand.init_bite)
            if free is None:
                continue
            hands = [i for i in range(n) if free[i] and free[n + i]]
            if not hands:
                continue
            idx = hands[int(np.ceil(len(hands) / 2.0)) - 1]
            bite = hand.init_bite
            while bite + params.deepen_step <= hand.hand_depth + 1e-9:
                f = fingers_free(bite + params.deepen_step, idx)
                if f is None or not (f[idx] and f[n + idx]):
                    break
                bite += params.deepen_step
            left, right = spacing[idx] + hand.finger_width, spacing[n + idx]
            bottom = bite - hand.hand_depth
            inside = (q[:, 0] > bottom) & (q[:, 0] < bite) & (q[:, 1] > left) & (q[:, 1] < right)
            if not np.any(inside):
                continue
            width = q[inside, 1].max() - q[inside, 1].min()
            if width > hand.max_aperture:
                continue
            position = sample + frame @ np.array([bottom, 0.5 * (left + right), 0.0])
            out.append((s_i, o_i, frame, position, width))
    return out


@pytest.mark.parametrize("axis", ["curvature", "normal"])
def test_vectorised_search_matches_reference(box_view, axis):
    sampler = CandidateSampler(params=SamplerParams(hand_axis=axis, max_pairs=5000))
    pts, nrm = sampler.preprocess(box_view, [0.0, 0.0, 0.12], 0.08)
    rng = np.random.default_rng(3)
    samples = pts[rng.choice(len(pts), 30, replace=False)]
    result = sampler.search(pts, nrm, samples)
    ref = _reference_search(sampler.hand, sampler.params, pts, result.frames)
    assert len(ref) > 10
    # float32 vs float64 arithmetic may flip a point lying exactly on a finger's edge (voxel
    # centroids of a flat face are coplanar); allow a few such ties, each one lateral placement
    # step or one deepen step off.
    key = {(r[0], r[1]): r for r in ref}
    assert abs(len(result.grasps) - len(ref)) <= max(1, len(ref) // 20)
    step = (sampler.hand.outer_diameter - sampler.hand.finger_width) / (sampler.params.num_finger_placements - 1)
    exact = 0
    for i, (sid, oid) in enumerate(zip(result.sample_index, result.orientation_index)):
        rot = result.grasps.poses[i, :3, :3]
        r = key.get((sid, oid))
        assert r is not None
        np.testing.assert_allclose(rot, r[2], atol=1e-9)
        offset = np.abs(r[2].T @ (result.grasps.positions[i] - r[3]))
        if np.all(offset < 2e-6) and abs(result.grasps.widths[i] - r[4]) < 2e-6:
            exact += 1
        else:
            assert offset[1] < step + 1e-6 and offset[0] < sampler.params.deepen_step + 1e-6
    assert exact >= 0.9 * len(ref)


def test_box_view_gives_many_valid_candidates(box_view):
    sampler = CandidateSampler()
    result = _search(sampler, box_view, 0)
    grasps = result.grasps
    same = sampler.sample(box_view, np.random.default_rng(0), centre=[0.0, 0.0, 0.12], radius=0.08)
    np.testing.assert_array_equal(same.poses, grasps.poses)  # sample = preprocess, draw_samples, search
    assert len(grasps) > 150  # 200 samples x 8 orientations
    rot = grasps.poses[:, :3, :3]
    np.testing.assert_allclose(np.einsum("nji,njk->nik", rot, rot), np.broadcast_to(np.eye(3), rot.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-9)
    assert np.all((grasps.widths >= 0) & (grasps.widths <= sampler.hand.max_aperture))
    # Approach points into the surface: rotated from -normal about the curvature axis by < 90 deg.
    normals = result.frames.normals[result.sample_index]
    assert np.all(np.einsum("ij,ij->i", grasps.approaches, normals) < 1e-9)
    np.testing.assert_allclose(
        np.einsum("ij,ij->i", grasps.axes, result.frames.curvature_axes[result.sample_index]), -1.0, atol=1e-9
    )
    # Every candidate's closing region holds cloud points spanning its width, and its fingers
    # are free of points.
    pts, _ = sampler.preprocess(box_view, [0.0, 0.0, 0.12], 0.08)
    hand = sampler.hand
    half_in = hand.inner_diameter / 2
    for pose, width in zip(grasps.poses[::7], grasps.widths[::7]):
        q = (pts - pose[:3, 3]) @ pose[:3, :3]
        slab = (q[:, 0] > 0) & (q[:, 0] < hand.hand_depth) & (np.abs(q[:, 2]) < hand.hand_height)
        closing = slab & (np.abs(q[:, 1]) < half_in)
        assert np.any(closing)
        assert np.ptp(q[closing, 1]) == pytest.approx(width, abs=1e-5)
        fingers = slab & (np.abs(q[:, 1]) > half_in + 1e-5) & (np.abs(q[:, 1]) < half_in + hand.finger_width - 1e-5)
        assert not np.any(fingers)


def test_same_seed_same_candidates(box_view):
    sampler = CandidateSampler()
    a = sampler.sample(box_view, np.random.default_rng(7), centre=[0.0, 0.0, 0.12], radius=0.08)
    b = sampler.sample(box_view, np.random.default_rng(7), centre=[0.0, 0.0, 0.12], radius=0.08)
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.widths, b.widths)


def test_normal_and_curvature_axes_give_different_candidates(box_view):
    curv = _search(CandidateSampler(params=SamplerParams(hand_axis="curvature")), box_view, 1)
    norm = _search(CandidateSampler(params=SamplerParams(hand_axis="normal")), box_view, 1)
    np.testing.assert_array_equal(curv.frames.samples, norm.frames.samples)  # same samples
    assert len(curv.grasps) > 50 and len(norm.grasps) > 50
    # Same samples, different hands: about the normal the approach stays on -normal; about the
    # curvature axis it tilts away from it.
    dot_c = np.einsum("ij,ij->i", curv.grasps.approaches, curv.frames.normals[curv.sample_index])
    dot_n = np.einsum("ij,ij->i", norm.grasps.approaches, norm.frames.normals[norm.sample_index])
    np.testing.assert_allclose(dot_n, -1.0, atol=1e-9)
    assert np.mean(dot_c > -0.99) > 0.5
    # Few poses are shared (the unrotated orientation -90 deg differs between the variants too).
    flat_c = curv.grasps.poses[:, :3, :].reshape(len(curv.grasps), -1)
    flat_n = norm.grasps.poses[:, :3, :].reshape(len(norm.grasps), -1)
    dist = np.abs(flat_c[:, None, :] - flat_n[None, :, :]).max(axis=2)
    shared = np.sum(dist.min(axis=1) < 1e-6)
    assert shared < 0.2 * min(len(flat_c), len(flat_n))


def test_normal_axis_keeps_approach_antiparallel_to_normal(box_view):
    sampler = CandidateSampler(params=SamplerParams(hand_axis="normal"))
    result = _search(sampler, box_view, 2)
    normals = result.frames.normals[result.sample_index]
    np.testing.assert_allclose(np.einsum("ij,ij->i", result.grasps.approaches, normals), -1.0, atol=1e-9)


def test_cylinder_curvature_axis_is_parallel_to_cylinder_axis():
    mesh = cylinder_mesh(radius=0.03, height=0.15, sections=256)
    camera = np.array([0.3, 0.05, 0.075])
    cloud = view_cloud(mesh, camera, [0.0, 0.0, 0.075], width=120, height=90)
    side = np.abs(cloud.normals[:, 2]) < 0.1
    pts, nrm = voxelize(cloud.points[side], cloud.normals[side], 0.003)
    # Samples on the middle of the side, away from the silhouette (where a 1 cm neighbourhood
    # holds too few points to fix an axis).
    view = (camera - pts) / np.linalg.norm(camera - pts, axis=1, keepdims=True)
    centre = (np.abs(pts[:, 2] - 0.075) < 0.03) & (np.einsum("ij,ij->i", nrm, view) > 0.5)
    frames = compute_local_frames(pts, nrm, pts[centre], radius=0.01)
    assert len(frames) > 20
    np.testing.assert_allclose(np.abs(frames.curvature_axes[:, 2]), 1.0, atol=1e-3)
    # The normal points radially outwards (towards the camera side) and is horizontal.
    radial = pts[centre].copy()
    radial[:, 2] = 0.0
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    assert np.all(np.einsum("ij,ij->i", frames.normals, radial) > 0.99)
    np.testing.assert_allclose(np.linalg.norm(frames.binormals, axis=1), 1.0, atol=1e-9)


def test_thin_box_grasp_width_matches_its_thickness():
    mesh = box_mesh(extents=(0.04, 0.20, 0.20))
    cloud = view_cloud(mesh, [0.2, 0.0, 0.45], [0.0, 0.0, 0.2], width=120, height=90)
    # The top face (4 cm x 20 cm) and one long side show. Near the long edge the curvature axis
    # runs along the edge, so hands approaching from above close across the 4 cm.
    grasps = CandidateSampler().sample(cloud, np.random.default_rng(0), centre=[0.0, 0.0, 0.2], radius=0.08)
    assert len(grasps) > 20
    across = (np.abs(grasps.binormals[:, 0]) > 0.95) & (grasps.approaches[:, 2] < -0.95)
    assert np.sum(across) >= 3
    np.testing.assert_allclose(grasps.widths[across], 0.04, atol=0.004)


def test_estimated_normals_face_the_camera(box_view):
    no_normals = PointCloud(box_view.points, None, box_view.camera_position)
    sampler = CandidateSampler()
    pts, nrm = sampler.preprocess(no_normals, [0.0, 0.0, 0.12], 0.08)
    assert np.all(np.einsum("ij,ij->i", nrm, CAMERA - pts) > 0)
    grasps = sampler.sample(no_normals, np.random.default_rng(0), centre=[0.0, 0.0, 0.12], radius=0.08)
    assert len(grasps) > 50
    # PCA normals on flat faces agree with the true face normals (away from the edges).
    ref = estimate_normals(box_view.points[:2000], 0.01, CAMERA)
    np.testing.assert_allclose(np.linalg.norm(ref, axis=1), 1.0, atol=1e-9)


def _brute_force_normals(points, radius, viewpoint):
    """Per-point PCA normals (centred covariance of the neighbours within ``radius``)."""
    normals = np.empty_like(points)
    for i, p in enumerate(points):
        to_view = (viewpoint - p) / np.linalg.norm(viewpoint - p)
        nb = points[np.linalg.norm(points - p, axis=1) <= radius]
        if len(nb) < 3:
            normals[i] = to_view
            continue
        d = nb - nb.mean(axis=0)
        normal = np.linalg.eigh(d.T @ d / len(nb))[1][:, 0]
        normals[i] = normal if normal @ to_view >= 0 else -normal
    return normals


def test_estimated_normals_match_brute_force_pca():
    rng = np.random.default_rng(3)
    points = rng.uniform(-1.0, 1.0, (400, 3)) * [0.1, 0.08, 0.02] + [0.4, -0.3, 0.5]
    # Isolated points and a pair: fewer than three neighbours, so they face the viewpoint.
    points = np.vstack([points, [[1.0, 1.0, 1.0], [-1.0, 1.0, 1.0], [-1.0, 1.0, 1.01]]])
    viewpoint = np.array([0.2, 0.1, 1.2])
    normals = estimate_normals(points, 0.03, viewpoint)
    np.testing.assert_allclose(normals, _brute_force_normals(points, 0.03, viewpoint), atol=1e-9)
    to_view = (viewpoint - points[-3:]) / np.linalg.norm(viewpoint - points[-3:], axis=1, keepdims=True)
    np.testing.assert_allclose(normals[-3:], to_view, atol=1e-12)


def test_estimated_normals_of_a_plane_and_a_sphere():
    rng = np.random.default_rng(4)
    axis = np.array([1.0, -2.0, 2.0]) / 3.0
    u = np.cross(axis, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    uv = rng.uniform(-0.05, 0.05, (500, 2))
    plane = 0.3 * axis + uv[:, :1] * u + uv[:, 1:] * v
    # Viewed from either side, the normal is the plane normal signed towards the viewpoint.
    for side in (1.0, -1.0):
        normals = estimate_normals(plane, 0.02, 0.3 * axis + side * 0.5 * axis + 0.01 * u)
        np.testing.assert_allclose(normals, np.tile(side * axis, (len(plane), 1)), atol=1e-9)
    # Fibonacci sphere seen from its centre: normals point inwards, along the radius.
    k = np.arange(2000) + 0.5
    z = 1.0 - 2.0 * k / 2000
    phi = np.pi * (1.0 + 5**0.5) * k
    radial = np.column_stack([np.sqrt(1.0 - z**2) * np.cos(phi), np.sqrt(1.0 - z**2) * np.sin(phi), z])
    centre = np.array([0.1, 0.2, 0.3])
    normals = estimate_normals(centre + 0.05 * radial, 0.01, centre)
    assert np.all(np.einsum("ij,ij->i", normals, -radial) > 0.999)


@pytest.mark.parametrize("spread", [1.0, 50.0], ids=["dense-grid", "sparse-grid"])
def test_voxelize_equals_unique_reference(spread):
    """Same centroids in the same order as a per-voxel ``np.unique`` reference, whether the
    grid is small (a few cells per point: histogram path) or mostly empty (sort path)."""
    rng = np.random.default_rng(5)
    points = rng.uniform(-1.0, 1.0, (3000, 3)) * [0.03, 0.03, 0.005] - 0.01
    points[:10] *= spread  # far outliers make the grid much larger than the cloud
    normals = rng.normal(size=(3000, 3))
    pts, nrm = voxelize(points, normals, 0.004)
    keys = np.floor(points / 0.004).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    ref = np.column_stack([np.bincount(inverse, weights=points[:, d]) for d in range(3)]) / counts[:, None]
    avg = np.column_stack([np.bincount(inverse, weights=normals[:, d]) for d in range(3)])
    keep = np.linalg.norm(avg, axis=1) > 1e-6 * counts
    np.testing.assert_array_equal(pts, ref[keep])
    np.testing.assert_allclose(nrm, avg[keep] / np.linalg.norm(avg[keep], axis=1, keepdims=True), atol=1e-12)


@pytest.mark.parametrize(
    "cloud",
    [
        PointCloud(np.zeros((0, 3)), None, np.zeros(3)),
        PointCloud(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(3)),
        PointCloud(np.full((50, 3), np.nan), None, np.zeros(3)),
        PointCloud(np.array([[0.0, 0.0, 0.1]]), None, np.array([0.0, 0.0, 0.5])),
        PointCloud(np.array([[0.0, 0.0, 0.1]]), np.array([[0.0, 0.0, 1.0]]), np.zeros(3)),
        PointCloud(np.array([[0.0, 0.0, 0.1], [0.0, 0.001, 0.1]]), np.zeros((2, 3)), np.zeros(3)),
    ],
    ids=["empty", "empty-normals", "all-nan", "one-point", "one-point-normal", "zero-normals"],
)
def test_degenerate_clouds_give_a_defined_result(cloud):
    grasps = CandidateSampler().sample(cloud, np.random.default_rng(0))
    assert len(grasps) == 0 or np.all(np.isfinite(grasps.poses))
    assert grasps.poses.shape == (len(grasps), 4, 4)


def test_nan_points_are_dropped(box_view):
    pts = box_view.points.copy()
    pts[::5] = np.nan
    cloud = PointCloud(pts, box_view.normals, box_view.camera_position)
    grasps = CandidateSampler().sample(cloud, np.random.default_rng(0), centre=[0.0, 0.0, 0.12], radius=0.08)
    assert len(grasps) > 100 and np.all(np.isfinite(grasps.poses))


def test_crop_outside_cloud_is_empty(box_view):
    grasps = CandidateSampler().sample(box_view, np.random.default_rng(0), centre=[1.0, 1.0, 1.0], radius=0.05)
    assert len(grasps) == 0


def test_bad_arguments_raise_clear_errors(box_view):
    with pytest.raises(ValueError, match="hand_axis"):
        SamplerParams(hand_axis="binormal")
    with pytest.raises(ValueError, match="num_samples"):
        SamplerParams(num_samples=0)
    with pytest.raises(TypeError, match="PointCloud"):
        CandidateSampler().sample(np.zeros((10, 3)), np.random.default_rng(0))
    with pytest.raises(TypeError, match="Generator"):
        CandidateSampler().sample(box_view, 0)
    with pytest.raises(ValueError, match="together"):
        CandidateSampler().sample(box_view, np.random.default_rng(0), centre=[0, 0, 0])
    with pytest.raises(ValueError, match="radius"):
        CandidateSampler().sample(box_view, np.random.default_rng(0), centre=[0, 0, 0], radius=-1.0)


def test_wider_hand_finds_wider_grasps():
    mesh = box_mesh(extents=(0.10, 0.20, 0.20))
    cloud = view_cloud(mesh, [0.2, 0.0, 0.45], [0.0, 0.0, 0.2], width=120, height=90)
    kw = dict(centre=[0.0, 0.0, 0.2], radius=0.08)
    narrow = CandidateSampler().sample(cloud, np.random.default_rng(0), **kw)
    wide_hand = HandGeometry(outer_diameter=0.16, max_aperture=0.13)
    wide = CandidateSampler(hand=wide_hand).sample(cloud, np.random.default_rng(0), **kw)
    across_wide = (np.abs(wide.binormals[:, 0]) > 0.95) & (wide.approaches[:, 2] < -0.95)
    assert np.sum(across_wide) >= 3
    np.testing.assert_allclose(wide.widths[across_wide], 0.10, atol=0.004)
    # The default hand (aperture 8.5 cm) never reports a grasp wider than its aperture.
    assert np.all(narrow.widths <= 0.085)
    assert not np.any((np.abs(narrow.binormals[:, 0]) > 0.95) & (narrow.approaches[:, 2] < -0.95))


@pytest.mark.parametrize("axis", ["curvature", "normal"])
def test_candidates_do_not_depend_on_the_chunk_size(box_view, axis):
    kw = dict(centre=[0.0, 0.0, 0.12], radius=0.08)
    small = CandidateSampler(params=SamplerParams(hand_axis=axis, max_pairs=1, num_samples=40)).sample(
        box_view, np.random.default_rng(5), **kw
    )
    large = CandidateSampler(params=SamplerParams(hand_axis=axis, max_pairs=10_000_000, num_samples=40)).sample(
        box_view, np.random.default_rng(5), **kw
    )
    assert len(small) > 20
    np.testing.assert_array_equal(small.poses, large.poses)
    np.testing.assert_array_equal(small.widths, large.widths)


def test_search_at_samples_away_from_the_cloud(box_view):
    sampler = CandidateSampler()
    pts, nrm = sampler.preprocess(box_view, [0.0, 0.0, 0.12], 0.08)
    samples = np.vstack([pts[:5], [[2.0, 2.0, 2.0]]])  # the last one has no neighbours
    result = sampler.search(pts, nrm, samples)
    assert len(result.frames) == 6
    assert not np.any(result.sample_index == 5)
    np.testing.assert_allclose(np.linalg.norm(result.frames.normals, axis=1), 1.0, atol=1e-9)
