"""Normal estimation's neighbourhood sums keep their bits: :func:`_pair_sums` against the plain
COO form ``v + H @ v + H.T @ v`` with int64 pair columns (what it replaced)."""

import numpy as np
import pytest
from _clouds import box_mesh, cylinder_mesh, view_cloud
from scipy import sparse
from scipy.spatial import cKDTree

from vpenv.grasp.local_frames import _pair_sums, estimate_normals, voxelize


def _clouds():
    camera = np.array([0.3, 0.1, 0.3])
    box = view_cloud(box_mesh(), camera, [0.0, 0.0, 0.09], width=120, height=90).points
    cyl = view_cloud(cylinder_mesh(), camera, [0.0, 0.0, 0.07], width=120, height=90).points
    rng = np.random.default_rng(5)
    yield "box", box
    yield "box_voxel", voxelize(box, None, 0.005)[0]
    yield "cylinder", cyl
    yield "duplicates", np.concatenate([cyl[:300], cyl[:300], cyl[100:150]])
    yield "sparse", rng.uniform(-1.0, 1.0, size=(80, 3))  # mostly fewer than 3 neighbours
    yield "grid", np.stack(np.meshgrid(*[np.arange(5) * 0.01] * 3), -1).reshape(-1, 3)  # pairs at r
    yield "single", box[:1]


@pytest.mark.parametrize("radius", [0.01, 0.03])
def test_pair_sums_bit_identical_to_plain_coo_sums(radius):
    rng = np.random.default_rng(0)
    for name, points in _clouds():
        for tree in (cKDTree(points), cKDTree(points, leafsize=4)):
            pairs = tree.query_pairs(radius, output_type="ndarray")
            values = rng.normal(size=(len(points), 10))
            half = sparse.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(points),) * 2)
            want = values + half @ values + half.T @ values
            got = _pair_sums(values, pairs)
            assert got.dtype == want.dtype and got.tobytes() == want.tobytes(), name


def test_pair_sums_order_matters():
    """The check is sharp: the same sums in another order differ in the last bits."""
    points = next(c for n, c in _clouds() if n == "box")
    pairs = cKDTree(points).query_pairs(0.03, output_type="ndarray")
    values = np.random.default_rng(1).normal(size=(len(points), 10))
    swapped = _pair_sums(values, pairs[:, ::-1])  # each pair's ends swapped: H and H^T trade places
    assert swapped.tobytes() != _pair_sums(values, pairs).tobytes()
    assert np.allclose(swapped, _pair_sums(values, pairs))


def test_empty_cloud():
    assert estimate_normals(np.zeros((0, 3)), 0.03, [0.0, 0.0, 1.0]).shape == (0, 3)
