"""The closed form of ``normals_from_depth`` equals the literal construction: the cross product of the
central differences of the back-projected, smoothed depth, oriented to the camera (float64)."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from multicup.geometry.camera import Intrinsics
from multicup.geometry.normals import normals_from_depth, smooth_depth


def _literal(depth, K, step, window):
    zs = smooth_depth(depth, window).astype(np.float64)
    H, W = zs.shape
    u = (np.arange(W) - K.cx) / K.fx
    v = (np.arange(H) - K.cy) / K.fy
    P = np.stack([zs * u[None], zs * v[:, None], zs], axis=-1)
    n = np.full((H, W, 3), np.nan)
    s = step
    a = P[s:H - s, 2 * s:] - P[s:H - s, :-2 * s]
    b = P[2 * s:, s:W - s] - P[:-2 * s, s:W - s]
    c = np.cross(a, b)
    c /= np.linalg.norm(c, axis=-1, keepdims=True)
    centre = P[s:H - s, s:W - s]
    c = np.where((np.sum(c * centre, axis=-1) > 0)[..., None], -c, c)
    c[~np.isfinite(centre[..., 2])] = np.nan  # no normal at an invalid pixel
    n[s:H - s, s:W - s] = c
    return n


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), step=st.integers(1, 3), window=st.sampled_from([1, 3, 5]),
       tilt=st.floats(-0.6, 0.6), holes=st.booleans())
def test_closed_form_equals_the_cross_product_of_differences(seed, step, window, tilt, holes):
    rng = np.random.default_rng(seed)
    H, W = 40, 56
    K = Intrinsics(300.0, 310.0, 27.3, 19.1, W, H)
    yy, xx = np.mgrid[0:H, 0:W]
    depth = 0.6 + tilt * 0.002 * xx + 0.01 * np.sin(xx / 7.0 + rng.uniform(0, 6)) * np.cos(yy / 5.0)
    if holes:
        depth[rng.random((H, W)) < 0.05] = 0.0
    depth = depth.astype(np.float32)
    got = normals_from_depth(depth, K, step, window)
    ref = _literal(depth, K, step, window)
    assert np.array_equal(np.isfinite(got[..., 0]), np.isfinite(ref[..., 0]))
    ok = np.isfinite(ref[..., 0])
    cos = np.clip(np.sum(got[ok].astype(np.float64) * ref[ok], axis=-1), -1, 1)
    # float32 arithmetic on depths that differ by ~1e-3 m between neighbours: a few hundredths of a degree
    # (the literal construction in float32 is as far off); a wrong term would be off by degrees
    assert np.degrees(np.arccos(cos)).max() < 0.1
    assert np.all(np.sum(got[ok] * K.unproject(depth)[ok], axis=-1) < 0)  # facing the camera


def test_a_level_plane_faces_the_camera_exactly():
    K = Intrinsics(500.0, 500.0, 31.5, 23.5, 64, 48)
    n = normals_from_depth(np.full((48, 64), 0.8, np.float32), K)
    inner = n[3:-3, 3:-3].reshape(-1, 3)
    assert np.allclose(inner, [0, 0, -1], atol=1e-4)  # (float32 box filter: 1e-5 off at the image edge)
    assert np.isnan(n[0]).all() and np.isnan(n[:, :2]).all()  # no differences at the border
