"""The height grid's fast forms equal their first (reference) forms: known answers, hypothesis-drawn inputs
and the real RealSense frames (skipped when absent)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from multicup.geometry.height_grid import cell_sums, cell_sums_reference, fill_basins, fill_basins_reference, grid_cloud


def test_fill_basins_known_answer():
    # a 5x5 map: a pit of 0 inside a ring of 3 with a notch of 2 fills to 2; the border keeps its heights
    h = np.full((5, 5), 1.0)
    h[1:4, 1:4] = 3.0
    h[2, 2] = 0.0
    h[1, 2] = 2.0
    f = fill_basins(h)
    assert f[2, 2] == 2.0 and f[1, 2] == 2.0 and f[1, 1] == 3.0
    assert np.array_equal(f[0], h[0]) and np.array_equal(f[:, -1], h[:, -1])
    assert np.array_equal(f, fill_basins_reference(h))


heights = st.tuples(st.integers(1, 24), st.integers(1, 24)).flatmap(
    lambda s: arrays(np.float64, s, elements=st.floats(-1.0, 1.0, allow_nan=False, width=32)))


@settings(max_examples=150, deadline=None)
@given(heights)
def test_fill_basins_equals_reference(h):
    assert np.array_equal(fill_basins(h), fill_basins_reference(h))


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 40), st.integers(1, 40), st.integers(1, 9), st.integers(0, 2**31 - 1),
       st.sampled_from([np.float32, np.float64]))
def test_cell_sums_equal_reference(H, W, g, seed, dtype):
    rng = np.random.default_rng(seed)
    d = rng.uniform(-0.5, 6.0, (H, W)).astype(dtype)
    d[rng.random((H, W)) < 0.2] = np.nan
    d[rng.random((H, W)) < 0.1] = 0.0
    s, n = cell_sums(d, g, 5.0)
    s_ref, n_ref = cell_sums_reference(d, g, 5.0)
    assert np.array_equal(n, n_ref)
    np.testing.assert_allclose(s, s_ref, rtol=1e-12, atol=0)


def test_kernels_equal_reference_on_real_frames(shared_data):
    from multicup.datasets.frames import read_frames

    folder = shared_data / "realsense_totes"
    if not folder.is_dir():
        pytest.skip(f"real RealSense frames not found at {folder} (set MULTICUP_SHARED_DATA)")
    for fr in read_frames(folder, labels=False):
        s, n = cell_sums(fr.depth, 8, 5.0)
        s_ref, n_ref = cell_sums_reference(fr.depth, 8, 5.0)
        assert np.array_equal(n, n_ref)
        np.testing.assert_allclose(s, s_ref, rtol=1e-12, atol=0)
        P, _, valid = grid_cloud(fr.depth, fr.intrinsics, 8, 5.0)
        h = np.where(valid, P[..., 2], np.nanmax(P[..., 2]))
        assert np.array_equal(fill_basins(h), fill_basins_reference(h)), fr.name
