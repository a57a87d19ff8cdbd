"""The planner's fast forms equal their first (reference) forms: hypothesis, known answers, a real frame."""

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


@settings(max_examples=100, deadline=None)
@given(st.integers(1, 30), st.integers(1, 30), st.integers(0, 2**31 - 1), st.floats(0.0, 1.0))
def test_grow_into_equals_reference(h, w, seed, p_fill):
    from multicup.planner.clustering import grow_into, grow_reference

    rng = np.random.default_rng(seed)
    labels = np.where(rng.random((h, w)) < 0.4, rng.integers(1, 6, (h, w)), 0).astype(np.int32)
    fill = rng.random((h, w)) < p_fill
    assert np.array_equal(grow_into(labels, fill), grow_reference(labels, fill))


def test_kernels_equal_reference_on_the_real_suction_fcn_frame(fcn_dir):
    """The growth step and the normal check on the real frame's own planning data."""
    from multicup.config import PlannerConfig
    from multicup.datasets.files import read_affordance, read_depth, read_intrinsics
    from multicup.planner.clustering import grow_into, grow_reference
    from multicup.planner.front_end import affordable_cloud
    from multicup.types import Observation

    depth = read_depth(fcn_dir / "test-image.depth.png", 1e-4)
    K = read_intrinsics(fcn_dir / "test-camera-intrinsics.txt", 640, 480)
    aff = read_affordance(fcn_dir / "test-results.h5", depth.shape)
    cloud = affordable_cloud(Observation(depth, K), aff, PlannerConfig())
    from scipy import ndimage

    labels, _ = ndimage.label(cloud.mask)
    fill = (depth > 0) & (labels == 0)
    assert fill.any() and np.array_equal(grow_into(labels, fill), grow_reference(labels, fill))
    normals = cloud.normals[:: max(1, len(cloud.normals) // 500)]
    mean = normals.mean(axis=0)
    axes = np.stack([mean, mean + [0.0, 0.3, 0.0]])
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    rng = np.random.default_rng(0)
    contacts = rng.integers(-1, len(normals), (2000, 2))
    slot = rng.integers(0, 2, 2000)
    out = voxel_normal_check(contacts, slot, normals, axes, np.radians(15))
    assert out.any() and not out.all()
    assert np.array_equal(out, voxel_normal_check_reference(contacts, slot, normals, axes, np.radians(15)))
