import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from multicup.geometry.rotations import (
    quaternion_xyzw_to_rotation,
    rotation_to_quaternion_xyzw,
    rotation_zyz,
    spherical_angles,
)
from multicup.geometry.voxels import voxelize


def _Rz(a):
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def _Ry(a):
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


angles = st.floats(-np.pi, np.pi, allow_nan=False)


@given(angles, st.floats(0, np.pi / 2), angles)
def test_eq1_term_by_term(theta, phi, gamma):
    R = rotation_zyz(theta, phi, gamma)
    c, s = np.cos, np.sin
    # Eq. 1 of the paper, with the (1,1) typo corrected (s_theta s_gamma, not s_theta c_gamma)
    eq1 = np.array([
        [c(phi) * c(theta) * c(gamma) - s(theta) * s(gamma), -c(phi) * c(theta) * s(gamma) - s(theta) * c(gamma), s(phi) * c(theta)],
        [c(phi) * s(theta) * c(gamma) + c(theta) * s(gamma), -c(phi) * s(theta) * s(gamma) + c(theta) * c(gamma), s(phi) * s(theta)],
        [-s(phi) * c(gamma), s(phi) * s(gamma), c(phi)],
    ])
    np.testing.assert_allclose(R, eq1, atol=1e-12)
    np.testing.assert_allclose(R, _Rz(theta) @ _Ry(phi) @ _Rz(gamma), atol=1e-12)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    # the last column is the gripper axis with azimuth theta and polar angle phi (Eq. 5)
    t, p = spherical_angles(R[:, 2])
    assert abs(p - phi) < 1e-7
    if phi > 1e-6:
        assert abs(np.angle(np.exp(1j * (t - theta)))) < 1e-6


def test_printed_eq1_entry_is_a_typo():
    theta, phi, gamma = 0.3, 0.4, 1.1
    R = rotation_zyz(theta, phi, gamma)
    printed = np.cos(phi) * np.cos(theta) * np.cos(gamma) - np.sin(theta) * np.cos(gamma)
    assert abs(R[0, 0] - printed) > 1e-3


@given(angles, st.floats(0, np.pi), angles)
def test_quaternion_round_trip(a, b, c):
    R = rotation_zyz(a, b, c)
    q = rotation_to_quaternion_xyzw(R)
    assert abs(np.linalg.norm(q) - 1) < 1e-12 and q[3] >= 0
    np.testing.assert_allclose(quaternion_xyzw_to_rotation(q), R, atol=1e-9)


def test_voxelize_counts_and_threshold():
    pts = np.array([[0.0, 0, 0]] * 11 + [[0.012, 0, 0]] * 10 + [[0.0051, 0.0, 0.0]] * 3)
    g = voxelize(pts, 0.005, point_threshold=10)
    assert g.shape == (3, 1, 1)
    assert g.counts.tolist() == [[[11]], [[3]], [[10]]]
    assert g.occupancy.ravel().tolist() == [True, False, False]  # "more than 10 points"


def test_depth_normals_match_cloud_normals_and_respect_invalid_pixels():
    import multicup.datasets.procedural as P
    from multicup.geometry.normals import estimate_normals, normals_from_depth

    s = P.tilted_plane_scene(20.0)
    obs = s.observation
    depth = obs.depth.copy()
    depth[200:210, 300:310] = 0.0  # a hole
    a = estimate_normals(obs.intrinsics.unproject(depth))
    b = normals_from_depth(depth, obs.intrinsics)
    assert np.all(np.isnan(b[depth == 0]))
    both = np.isfinite(a[..., 0]) & np.isfinite(b[..., 0])
    ang = np.degrees(np.arccos(np.clip(np.sum(a[both] * b[both], axis=-1), -1, 1)))
    assert np.percentile(ang, 99) < 1.0
    # the plate's normal, in the camera frame (camera looks down, world = diag(1,-1,-1))
    v, u = 240, 320
    n_world = obs.T_world_camera[:3, :3] @ b[v, u]
    assert np.degrees(np.arccos(min(1.0, n_world @ [np.sin(np.deg2rad(20)), 0, np.cos(np.deg2rad(20))]))) < 0.5


def test_fit_planes_known_answer():
    from multicup.geometry.planes import fit_planes

    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.01, 0.01, (200, 2))
    n = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])
    # points on the plane n . p = 0.3, plus 0.1 mm noise along n
    base = np.c_[xy, np.zeros(200)]
    base[:, 2] = (0.3 - base[:, :2] @ n[:2]) / n[2]
    pts = base + rng.normal(0, 1e-4, (200, 1)) * n
    c, normals, rms = fit_planes(pts, [np.arange(200), np.arange(2)], up=[0, 0, 1])
    assert np.degrees(np.arccos(normals[0] @ n)) < 0.5  # ~0.1 deg expected from the noise
    assert abs(rms[0] - 1e-4) < 3e-5
    assert np.isnan(normals[1]).all()  # fewer than 3 points
