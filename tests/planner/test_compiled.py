"""The planner's compiled kernels equal their numpy references (hypothesis and a planned scene)."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from multicup.planner.checks import normal_table, voxel_normal_check, voxel_normal_check_reference


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 60), st.integers(1, 6), st.integers(1, 30), st.integers(1, 5), st.integers(0, 2**31 - 1),
       st.floats(0.05, 1.5))
def test_voxel_normal_check_equals_reference(N, K, P, A, seed, eps1):
    rng = np.random.default_rng(seed)
    normals = rng.normal(size=(P, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    axes = rng.normal(size=(A, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    contacts = rng.integers(-1, P, (N, K))
    slot = rng.integers(0, A, N)
    table = normal_table(normals, axes, eps1)
    out = voxel_normal_check(contacts, slot, normals, axes, eps1, table)
    assert out.dtype == bool and out.shape == (N,)
    assert np.array_equal(out, voxel_normal_check_reference(contacts, slot, normals, axes, eps1, table))
    assert np.array_equal(out, voxel_normal_check(contacts, slot, normals, axes, eps1))  # table built inside


def test_voxel_normal_check_known_answer():
    normals = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    axes = np.array([[0.0, 0.0, 1.0]])
    contacts = np.array([[0, -1], [0, 1], [-1, -1]])
    out = voxel_normal_check(contacts, np.zeros(3, np.int64), normals, axes, np.radians(10))
    assert out.tolist() == [True, False, True]  # inactive cups pass; the sideways voxel fails
