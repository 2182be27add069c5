"""The fast paths of the sampler's preprocessing equal the straightforward constructions."""

import numpy as np
from scipy import sparse
from scipy.spatial import cKDTree

from vpenv.grasp.local_frames import _cross, _radius_adjacency, _voxel_index


def test_voxel_index_equals_unique():
    rng = np.random.default_rng(0)
    for n, n_cells in ((1, 1), (50, 10), (500, 100_000), (3000, 5000), (2000, 10**12)):
        flat = rng.integers(0, n_cells, n)
        inverse, counts = _voxel_index(flat, n_cells)
        _, ref_inverse, ref_counts = np.unique(flat, return_inverse=True, return_counts=True)
        assert np.array_equal(inverse, ref_inverse) and inverse.dtype == ref_inverse.dtype
        assert np.array_equal(counts, ref_counts) and counts.dtype == ref_counts.dtype


def test_radius_adjacency_is_sorted_coo_csr():
    rng = np.random.default_rng(1)
    points, query = rng.random((400, 3)) * 0.1, rng.random((60, 3)) * 0.1
    adj = _radius_adjacency(query, points, 0.02)
    pairs = cKDTree(query).sparse_distance_matrix(cKDTree(points), 0.02, output_type="ndarray")
    ref = sparse.csr_matrix((np.ones(len(pairs)), (pairs["i"], pairs["j"])), shape=adj.shape)
    ref.sort_indices()
    assert np.array_equal(adj.indptr, ref.indptr) and np.array_equal(adj.indices, ref.indices)
    values = rng.normal(size=(len(points), 12))
    assert np.array_equal(adj @ values, ref @ values)


def test_cross_equals_numpy():
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(100, 3)), rng.normal(size=(100, 3))
    assert np.array_equal(_cross(a, b), np.cross(a, b))
