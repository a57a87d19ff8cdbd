"""The input checks and conversions on the service's path, done with Python floats for speed, equal their
literal numpy forms: ``validate_transform`` (``np.allclose`` tolerance), ``validate_depth`` (NaN, inf,
negative, empty), the quaternion and Euler angles of nested lists, and ``Grasp.to_dict``."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from multicup.errors import InputError
from multicup.geometry.rotations import (
    euler_zyx_deg,
    quaternion_xyzw_of_rows,
    rotation_to_quaternion_xyzw,
    rpy_matrix,
)
from multicup.geometry.transforms import validate_transform
from multicup.images import validate_depth
from multicup.types import Grasp

angles = st.floats(-180.0, 180.0, allow_nan=False)


def _literal_transform_ok(T, atol=1e-4):
    """The former check, with numpy's allclose and det."""
    R = T[:3, :3]
    return (np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=atol) and np.allclose(R @ R.T, np.eye(3), atol=atol)
            and np.linalg.det(R) >= 0)


@settings(max_examples=200, deadline=None)
@given(a=angles, b=angles, c=angles, noise=st.floats(0.0, 3e-4), flip=st.booleans(), row=st.floats(-2e-4, 2e-4),
       seed=st.integers(0, 2**31 - 1))
def test_validate_transform_decides_as_allclose(a, b, c, noise, flip, row, seed):
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(a, b, c) + np.random.default_rng(seed).normal(0.0, noise, (3, 3))
    if flip:
        T[:3, 0] *= -1  # a reflection: det -1
    T[:3, 3] = [0.1, -0.2, 0.9]
    T[3, 3] += row
    # cases within 1e-12 of the tolerance may fall either way (the products round differently): skipped
    R = T[:3, :3]
    margins = [np.max(np.abs(R @ R.T - np.eye(3)) - (1e-4 + 1e-5 * np.eye(3))),
               np.max(np.abs(T[3] - [0, 0, 0, 1]) - (1e-4 + 1e-5 * np.array([0, 0, 0, 1])))]
    assume(min(abs(m) for m in margins) > 1e-12)
    if _literal_transform_ok(T):
        np.testing.assert_array_equal(validate_transform(T), T)
    else:
        with pytest.raises(InputError):
            validate_transform(T)


@pytest.mark.parametrize("delta, ok", [(-1e-9, True), (1e-9, False)])
def test_validate_transform_tolerance_is_allclose_at_its_edges(delta, ok):
    tol_diag, tol_off = 1e-4 + 1e-5, 1e-4  # allclose: atol + rtol |b|, b = 1 on the diagonal, 0 off it
    cases = []
    T = np.eye(4)
    T[0, :3] *= np.sqrt(1 + tol_diag + delta)  # (R R^T)[0, 0] = 1 + tol + delta
    cases.append(T)
    T = np.eye(4)
    T[0, 1] = tol_off + delta  # (R R^T)[0, 1] = the shear (its diagonal moves by its square, 1e-8)
    cases.append(T)
    T = np.eye(4)
    T[3, 3] = 1 + tol_diag + delta
    cases.append(T)
    T = np.eye(4)
    T[3, 0] = tol_off + delta
    cases.append(T)
    for T in cases:
        assert _literal_transform_ok(T) == ok
        if ok:
            validate_transform(T)
        else:
            with pytest.raises(InputError):
                validate_transform(T)


def test_validate_transform_names_what_is_wrong():
    T = np.eye(4)
    T[3, 0] = 0.5
    with pytest.raises(InputError, match=r"last row must be \[0, 0, 0, 1\], got \[0.5, 0.0, 0.0, 1.0\]"):
        validate_transform(T, "T_world_camera")
    T = np.diag([1.0, 1.0, -1.0, 1.0])  # a mirror
    with pytest.raises(InputError, match=r"not a proper rotation .*: max \|R R\^T - I\| = 0, det = -1"):
        validate_transform(T)
    T = np.eye(4)
    T[0, 0] = 1.01  # not orthonormal
    with pytest.raises(InputError, match=r"max \|R R\^T - I\| = 0.0201, det = 1.01"):
        validate_transform(T)
    with pytest.raises(InputError, match="non-finite"):
        validate_transform(np.full((4, 4), np.nan))


def test_validate_depth_keeps_its_rules():
    d = np.array([[0.5, np.nan], [0.0, 0.7]], np.float32)
    out = validate_depth(d)
    assert out.dtype == np.float32 and out.tolist() == [[0.5, 0.0], [0.0, pytest.approx(0.7)]]
    assert not np.shares_memory(out, d) and np.isnan(d[0, 1])  # a copy of its own; the input is untouched
    for bad, msg in [(np.array([[0.5, np.inf]]), "infinite"), (np.array([[0.5, -np.inf]]), "infinite"),
                     (np.array([[0.5, np.nan, -np.inf]]), "infinite"), (np.array([[0.5, 1e39]]), "infinite"),
                     (np.array([[0.5, -0.1]]), r"negative values \(min -0.1 m\)"),
                     (np.array([[np.nan, -0.2]]), "negative"), (np.zeros((3, 3)), "no valid pixel"),
                     (np.full((2, 2), np.nan), "no valid pixel")]:
        with pytest.raises(InputError, match=msg):
            validate_depth(bad)


def _literal_euler(R):
    """The former array form: ``R = Rz(a) Ry(b) Rx(c)`` read off the matrix's elements."""
    sb = -R[2, 0]
    b = np.arcsin(np.clip(sb, -1.0, 1.0))
    if abs(sb) > 1.0 - 1e-12:
        a, c = np.arctan2(-R[0, 1], R[1, 1]), 0.0
    else:
        a, c = np.arctan2(R[1, 0], R[0, 0]), np.arctan2(R[2, 1], R[2, 2])
    return float(np.degrees(a)), float(np.degrees(b)), float(np.degrees(c))


@settings(max_examples=100, deadline=None)
@given(a=angles, b=st.sampled_from([None, 90.0, -90.0]) | st.floats(-90.0, 90.0), c=angles)
def test_quaternion_and_euler_of_rows_equal_the_array_forms(a, b, c):
    R = rpy_matrix(a, 0.0 if b is None else b, c)
    q = quaternion_xyzw_of_rows(R.tolist())
    batch = rotation_to_quaternion_xyzw(np.repeat(R[None], 20, axis=0))  # the vectorised path (> 16 matrices)
    np.testing.assert_allclose(batch[0], q, rtol=0, atol=1e-15)
    np.testing.assert_allclose(euler_zyx_deg(R.tolist()), _literal_euler(R), rtol=0, atol=1e-12)
    T = np.eye(4)
    T[:3, :3] = R
    assert euler_zyx_deg(T) == euler_zyx_deg(T.tolist()) == euler_zyx_deg(R)  # a pose: its rotation block


@settings(max_examples=50, deadline=None)
@given(a=angles, b=angles, c=angles, active=st.lists(st.integers(0, 2), min_size=2, max_size=6))
def test_grasp_to_dict_equals_its_literal_fields(a, b, c, active):
    R = rpy_matrix(a, b, c)
    K = len(active)
    g = Grasp("multi", np.array([0.1, 0.2, 0.3]), R, np.arange(3 * K, dtype=float).reshape(K, 3),
              np.array(active, bool), 1, (0,), 0.5)
    d = g.to_dict()
    assert d["rotation"] == [[float(x) for x in row] for row in R]
    assert d["axis"] == [float(x) for x in R[:, 2]]
    np.testing.assert_allclose(d["quaternion_xyzw"], rotation_to_quaternion_xyzw(np.repeat(R[None], 20, 0))[0],
                               rtol=0, atol=1e-15)
    assert d["active_cups"] == [bool(x) for x in active]
    assert d["n_active"] == int(np.count_nonzero(active)) and type(d["n_active"]) is int
    # a grasp made by hand with integer flags: n_active counts the cups that active_cups lists as on
    d = Grasp("multi", g.position, R, g.cup_centers, np.array(active), 1, (0,), 0.5).to_dict()
    assert d["n_active"] == sum(d["active_cups"])
