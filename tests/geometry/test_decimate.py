"""The working resolution (multicup.geometry.decimate): kept pixels are input pixels with their exact
rays, the factor follows the pixel footprint, and upsampling is an exact inverse of taking."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.geometry.decimate import MAX_FACTOR, Decimation, decimation_factor


def _camera(H: int, W: int, f: float = 600.0) -> Intrinsics:
    return Intrinsics(f, f * 1.01, (W - 1) / 2 + 3.3, (H - 1) / 2 - 2.1, W, H)


@settings(max_examples=60, deadline=None)
@given(H=st.integers(1, 40), W=st.integers(1, 40), f=st.integers(1, 9), seed=st.integers(0, 2**16))
def test_kept_pixels_are_input_pixels_with_their_rays(H, W, f, seed):
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.4, 0.9, (H, W)).astype(np.float32)
    depth[rng.random((H, W)) < 0.2] = 0.0
    K = _camera(H, W)
    d = Decimation(f, (H, W))
    Hw, Ww = d.working_shape
    cr, cc = d.offsets
    assert Hw == len(range(cr, H, f)) and Ww == len(range(cc, W, f))
    work = d.take(depth)
    Kw = d.intrinsics(K)
    assert Kw.shape == (Hw, Ww)
    vv, uu = np.indices((Hw, Ww))
    # every working pixel is input pixel (f v' + c, f u' + c): the same depth and the same 3D point
    np.testing.assert_array_equal(work, depth[f * vv + cr, f * uu + cc])
    np.testing.assert_allclose(Kw.unproject_pixels(work, vv, uu),
                               K.unproject_pixels(depth, f * vv + cr, f * uu + cc), rtol=1e-12, atol=1e-12,
                               equal_nan=True)


@settings(max_examples=60, deadline=None)
@given(H=st.integers(1, 40), W=st.integers(1, 40), f=st.integers(1, 9), seed=st.integers(0, 2**16))
def test_take_of_upsample_is_identity_and_blocks_are_constant(H, W, f, seed):
    d = Decimation(f, (H, W))
    x = np.random.default_rng(seed).random(d.working_shape + (2,))
    up = d.upsample(x)
    assert up.shape == (H, W, 2)
    np.testing.assert_array_equal(d.take(up), x)
    # input pixel (v, u) holds its block's working pixel (the last, shorter block repeats the edge)
    v, u = np.indices((H, W))
    np.testing.assert_array_equal(up, x[np.minimum(v // f, d.working_shape[0] - 1), np.minimum(u // f, d.working_shape[1] - 1)])


def test_factor_follows_the_footprint():
    depth = np.full((480, 640), 0.6, np.float32)
    # 0.6 m / 615 px = 0.98 mm pixels: a 1 mm target keeps them, 2 mm halves them
    assert decimation_factor(depth, _camera(480, 640, 615.0), 0.001) == 1
    assert decimation_factor(depth, _camera(480, 640, 615.0), 0.002) == 2
    # the same field of view at 2064x1544 (fx 1983): 0.30 mm pixels
    assert decimation_factor(np.full((1544, 2064), 0.6, np.float32), _camera(1544, 2064, 1983.4), 0.001) == 3
    assert decimation_factor(depth, _camera(480, 640, 615.0), None) == 1
    assert decimation_factor(np.zeros((4, 4), np.float32), _camera(4, 4), 0.001) == 1  # no valid depth
    assert decimation_factor(depth, _camera(480, 640, 1e7), 0.002) == MAX_FACTOR
    # invalid pixels do not count: a frame mostly missing keeps the factor of what it sees
    holes = depth.copy()
    holes[:, :500] = 0
    assert decimation_factor(holes, _camera(480, 640, 615.0), 0.002) == 2


@pytest.mark.parametrize("target", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_targets_are_refused(target):
    with pytest.raises(InputError, match="working_pixel_m"):
        decimation_factor(np.ones((4, 4), np.float32), _camera(4, 4), target)


def test_bad_arguments_are_refused():
    with pytest.raises(InputError, match="factor"):
        Decimation(0, (4, 4))
    with pytest.raises(InputError, match="factor"):
        Decimation(True, (4, 4))
    d = Decimation(2, (4, 6))
    with pytest.raises(InputError, match="affordance is"):
        d.take(np.zeros((4, 5)), "affordance")
    with pytest.raises(InputError, match="working image"):
        d.upsample(np.zeros((4, 6)))
    with pytest.raises(InputError, match="intrinsics"):
        d.intrinsics(_camera(5, 6))


def test_upsampled_maps_are_writable_even_from_one_pixel():
    d = Decimation(4, (3, 3))  # one working pixel: a broadcast would be a read-only view
    up = d.upsample(np.ones((1, 1), np.float32))
    up *= 2
    np.testing.assert_array_equal(up, np.full((3, 3), 2.0))


def test_upsample_map_zeroes_the_invalid_input_pixels():
    depth = np.full((6, 6), 0.5, np.float32)
    depth[0, 1] = 0.0
    depth[5, 5] = np.nan
    d = Decimation(3, (6, 6))
    x = np.arange(4, dtype=np.float32).reshape(2, 2) + 1
    out = d.upsample_map(x, depth)
    expect = d.upsample(x).copy()
    expect[0, 1] = expect[5, 5] = 0
    np.testing.assert_array_equal(out, expect)
    np.testing.assert_array_equal(d.take(out), [[1, 2], [3, 4]])  # the kept pixels are valid here
