"""The sparse backend equals the literal dense conv3d reference, hit for hit."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from multicup.geometry.rotations import rotation_zyz
from multicup.geometry.voxels import VoxelGrid
from multicup.planner.convolution import dense_convolution, sparse_convolution
from multicup.planner.decode import kernel_level
from multicup.planner.kernels import build_kernels

CUPS = {
    2: np.array([[0.025, 0, 0], [-0.025, 0, 0]]),
    3: np.array([[0.02, 0, 0], [-0.01, 0.017, 0], [-0.01, -0.017, 0]]),
    4: np.array([[0.025, 0.025, 0], [-0.025, 0.025, 0], [-0.025, -0.025, 0], [0.025, -0.025, 0]]),
}


def _grid(occ):
    return VoxelGrid(occ, occ.astype(np.int32) * 11, np.zeros(3), 0.005)


def _rotations(rng, n):
    return rotation_zyz(rng.uniform(-np.pi, np.pi, n), rng.uniform(0, 0.5, n), rng.uniform(-np.pi, np.pi, n))


def _same(a, b):
    return np.array_equal(a.source, b.source) and np.array_equal(a.cell, b.cell) and np.array_equal(a.active, b.active)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), K=st.sampled_from([2, 3, 4]), density=st.floats(0.02, 0.5),
       shape=st.tuples(st.integers(1, 14), st.integers(1, 14), st.integers(1, 6)))
def test_sparse_equals_dense_on_random_grids(seed, K, density, shape):
    rng = np.random.default_rng(seed)
    grid = _grid(rng.random(shape) < density)
    ks = build_kernels(_rotations(rng, 24), CUPS[K], 0.005, "bitmask")
    dense = kernel_level(dense_convolution(grid, ks), ks, grid)
    sparse = sparse_convolution(grid, ks).sorted()
    assert _same(dense, sparse)
    # per orientation too (the paper's layout)
    d_o = dense_convolution(grid, ks).sorted()
    s_o = sparse_convolution(grid, ks).per_orientation(ks)
    assert _same(d_o, s_o)
    assert np.all(sparse.active.sum(axis=1) >= 2)


@pytest.mark.parametrize("K", [2, 4])
def test_decimal_and_bitmask_give_identical_activations(K):
    rng = np.random.default_rng(K)
    grid = _grid(rng.random((20, 20, 6)) < 0.3)
    R = _rotations(rng, 60)
    hb = sparse_convolution(grid, build_kernels(R, CUPS[K], 0.005, "bitmask")).sorted()
    hd = sparse_convolution(grid, build_kernels(R, CUPS[K], 0.005, "decimal")).sorted()
    kd = build_kernels(R, CUPS[K], 0.005, "decimal")
    dd = kernel_level(dense_convolution(grid, kd), kd, grid)
    assert _same(hb, hd) and _same(hd, dd)
    assert len(hb) > 0


def test_known_answer_two_voxels():
    occ = np.zeros((15, 3, 3), bool)
    occ[2, 1, 1] = occ[12, 1, 1] = True  # 10 cells = 50 mm apart along x
    ks = build_kernels(rotation_zyz(np.zeros(1), np.zeros(1), np.zeros(1)), CUPS[2], 0.005)
    h = sparse_convolution(_grid(occ), ks)
    assert len(h) == 1
    assert h.cell.tolist() == [[7, 1, 1]] and h.active.tolist() == [[True, True]]
    assert _same(kernel_level(dense_convolution(_grid(occ), ks), ks, _grid(occ)), h.sorted())


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), K=st.sampled_from([2, 3, 4]), density=st.floats(0.05, 0.5))
def test_sparse_contacts_single_key_sort_and_normal_prefilter_are_exact(seed, K, density):
    from multicup.planner.checks import normal_table, voxel_normal_check
    from multicup.planner.decode import contact_voxels, expand_candidates, group_orientations, normal_prefilter
    from multicup.planner.orientations import OrientationSamples

    rng = np.random.default_rng(seed)
    grid = _grid(rng.random((12, 12, 5)) < density)
    R = _rotations(rng, 30)
    ks = build_kernels(R, CUPS[K], 0.005, "bitmask")
    hits = sparse_convolution(grid, ks)
    # the contacts gathered by the backend are those of the grid lookup
    from dataclasses import replace

    assert np.array_equal(hits.contacts, contact_voxels(replace(hits, contacts=None), ks, grid))
    # the one-key sort is the 4-key lexicographic order
    order = np.lexsort((hits.cell[:, 2], hits.cell[:, 1], hits.cell[:, 0], hits.source))
    assert np.array_equal(np.argsort(hits.sort_key(), kind="stable"), order)
    hits = hits.sorted()
    # random axes and voxel normals: the bitset prefilter drops only rows no group accepts
    n_axes = 7
    axis_index = rng.integers(0, n_axes, len(R))
    z = np.zeros(len(R))
    samples = OrientationSamples(R, axis_index, z, z, rng.uniform(-np.pi, np.pi, len(R)), np.zeros(0, np.int64), 0)
    groups = group_orientations(samples, ks)
    axes = rng.normal(size=(n_axes, 3)) + [0, 0, 3]
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    n_vox = int(grid.occupancy.sum())
    vn = rng.normal(size=(n_vox, 3)) + [0, 0, 3]
    vn /= np.linalg.norm(vn, axis=1, keepdims=True)
    eps1 = np.deg2rad(25.0)
    slot = groups.axis_index  # here the axis index is the slot
    table = normal_table(vn, axes, eps1)
    full, _ = expand_candidates(hits, ks, groups)
    ok_full = voxel_normal_check(hits.contacts[full.row], slot[full.group], vn, axes, eps1)
    keep = normal_prefilter(hits, hits.contacts, groups, slot, table)
    sub = hits.take(keep)
    part, _ = expand_candidates(sub, ks, groups)
    ok_part = voxel_normal_check(sub.contacts[part.row], slot[part.group], vn, axes, eps1, table)
    def rows(h, idx, ok):
        return sorted((int(g), int(h.source[r]), *map(int, h.cell[r])) for g, r in zip(idx.group[ok], idx.row[ok], strict=True))

    assert rows(hits, full, ok_full) == rows(sub, part, ok_part)
    assert set(np.flatnonzero(keep)) == set(full.row[ok_full].tolist())


def test_empty_results_carry_empty_contacts():
    grid = _grid(np.zeros((6, 6, 3), bool))
    ks = build_kernels(_rotations(np.random.default_rng(0), 4), CUPS[2], 0.005)
    h = sparse_convolution(grid, ks)
    assert len(h) == 0 and h.contacts.shape == (0, 2)
    occ = np.zeros((15, 3, 3), bool)
    occ[2, 1, 1] = occ[12, 1, 1] = True
    ks = build_kernels(rotation_zyz(np.zeros(1), np.zeros(1), np.zeros(1)), CUPS[2], 0.005)
    none_ok = np.zeros((ks.n_kernels, 2), bool)  # no voxel faces the kernel's axes: nothing survives
    h = sparse_convolution(_grid(occ), ks, none_ok)
    assert len(h) == 0 and h.contacts.shape == (0, 2)
    assert len(sparse_convolution(_grid(occ), ks, ~none_ok)) == 1
