"""Rotations: the paper's ZYZ gripper orientation (Eq. 1), spherical angles (Eq. 5), quaternions, and the
robot conventions' roll-pitch-yaw and ZYX Euler angles (:mod:`multicup.robot`).

Rotations are (3, 3) matrices inside the library; quaternions appear only in files, as
``quaternion_xyzw``.
"""

from __future__ import annotations

import math

import numpy as np


def rotation_zyz(theta: np.ndarray, phi: np.ndarray, gamma: np.ndarray) -> np.ndarray:
    """Gripper orientation ``O = R_z(theta) R'_y(phi) R''_z(gamma)`` of the paper's Eq. 1.

    ``theta`` and ``phi`` are the azimuthal and polar angles of the gripper axis ``n_g`` (the last
    column), ``gamma`` the rotation about that axis. The matrix is written out term by term as in Eq. 1,
    with one correction: the paper prints the (1, 1) entry as ``c_phi c_theta c_gamma - s_theta c_gamma``;
    the product ``R_z R_y R_z`` gives ``c_phi c_theta c_gamma - s_theta s_gamma``, and the printed entry
    would make the matrix non-orthogonal (a typo; see docs/algorithm.md).

    Parameters
    ----------
    theta, phi, gamma : (...) float, radians, broadcastable

    Returns
    -------
    (..., 3, 3) float64
    """
    theta, phi, gamma = np.broadcast_arrays(
        np.asarray(theta, np.float64), np.asarray(phi, np.float64), np.asarray(gamma, np.float64)
    )
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(phi), np.sin(phi)
    cg, sg = np.cos(gamma), np.sin(gamma)
    R = np.empty(theta.shape + (3, 3))
    R[..., 0, 0] = cp * ct * cg - st * sg
    R[..., 0, 1] = -cp * ct * sg - st * cg
    R[..., 0, 2] = sp * ct
    R[..., 1, 0] = cp * st * cg + ct * sg
    R[..., 1, 1] = -cp * st * sg + ct * cg
    R[..., 1, 2] = sp * st
    R[..., 2, 0] = -sp * cg
    R[..., 2, 1] = sp * sg
    R[..., 2, 2] = cp
    return R


def spherical_angles(vec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth and polar angle of unit vectors (Eq. 5).

    Parameters
    ----------
    vec : (..., 3) float, unit vectors

    Returns
    -------
    theta : (...) float64, radians in (-pi, pi], ``arctan2(y, x)``
    phi : (...) float64, radians in [0, pi], ``arccos(z)``
    """
    vec = np.asarray(vec, dtype=np.float64)
    theta = np.arctan2(vec[..., 1], vec[..., 0])
    phi = np.arccos(np.clip(vec[..., 2], -1.0, 1.0))
    return theta, phi


def direction_from_angles(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Unit vector ``[c_theta s_phi, s_theta s_phi, c_phi]`` (Eq. 5): (...) -> (..., 3)."""
    theta = np.asarray(theta, np.float64)
    phi = np.asarray(phi, np.float64)
    return np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=-1)


def _shepperd(m00, m01, m02, m10, m11, m12, m20, m21, m22) -> tuple[float, float, float, float]:
    """Shepperd's method on one matrix's elements (Python floats): ``(x, y, z, w)``, not normalised."""
    t = m00 + m11 + m22
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        return (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s
    if m00 > m11 and m00 > m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2
        return 0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s
    if m11 > m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2
        return (m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s
    s = math.sqrt(1.0 + m22 - m00 - m11) * 2
    return (m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s


def quaternion_xyzw_of_rows(M: list) -> list[float]:
    """One rotation as nested lists (its three rows of three Python floats) -> its unit quaternion
    ``[x, y, z, w]`` with ``w >= 0``, as Python floats: the few-matrix path of
    :func:`rotation_to_quaternion_xyzw`, for callers that already hold lists (``plan.json``).

    Raises
    ------
    TypeError
        When ``M`` is not three rows of three numbers (the caller's bug: the planner's rotations are
        validated where they are made).
    """
    x, y, z, w = _shepperd(*M[0], *M[1], *M[2])
    n = math.sqrt(x * x + y * y + z * z + w * w)
    n = -n if w / n < 0 else n
    return [x / n, y / n, z / n, w / n]


def rotation_to_quaternion_xyzw(R: np.ndarray) -> np.ndarray:
    """Convert rotation matrices to unit quaternions ``[x, y, z, w]`` with ``w >= 0``.

    Parameters
    ----------
    R : (..., 3, 3) float

    Returns
    -------
    (..., 4) float64
    """
    R = np.asarray(R, dtype=np.float64)
    m = R.reshape(-1, 3, 3)
    if m.shape[0] <= 16:  # a few matrices: Python floats beat a dozen numpy calls
        out = [quaternion_xyzw_of_rows(M) for M in m.tolist()]
        return np.array(out, np.float64).reshape(R.shape[:-2] + (4,))
    else:
        m00, m01, m02 = m[:, 0, 0], m[:, 0, 1], m[:, 0, 2]
        m10, m11, m12 = m[:, 1, 0], m[:, 1, 1], m[:, 1, 2]
        m20, m21, m22 = m[:, 2, 0], m[:, 2, 1], m[:, 2, 2]
        t = m00 + m11 + m22
        # Shepperd's four cases, each computed for every matrix and selected as in _shepperd
        case = np.where(t > 0, 0, np.where((m00 > m11) & (m00 > m22), 1, np.where(m11 > m22, 2, 3)))
        with np.errstate(invalid="ignore", divide="ignore"):
            s0 = np.sqrt(t + 1.0) * 2
            s1 = np.sqrt(1.0 + m00 - m11 - m22) * 2
            s2 = np.sqrt(1.0 + m11 - m00 - m22) * 2
            s3 = np.sqrt(1.0 + m22 - m00 - m11) * 2
            cands = np.stack([
                np.stack([(m21 - m12) / s0, (m02 - m20) / s0, (m10 - m01) / s0, 0.25 * s0], axis=-1),
                np.stack([0.25 * s1, (m01 + m10) / s1, (m02 + m20) / s1, (m21 - m12) / s1], axis=-1),
                np.stack([(m01 + m10) / s2, 0.25 * s2, (m12 + m21) / s2, (m02 - m20) / s2], axis=-1),
                np.stack([(m02 + m20) / s3, (m12 + m21) / s3, 0.25 * s3, (m10 - m01) / s3], axis=-1),
            ])
        q = cands[case, np.arange(m.shape[0])]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1
    return q.reshape(R.shape[:-2] + (4,))


def quaternion_xyzw_to_rotation(q: np.ndarray) -> np.ndarray:
    """Convert quaternions ``[x, y, z, w]`` to rotation matrices: (..., 4) -> (..., 3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between unit vectors, radians: (..., 3), (..., 3) -> (...)."""
    d = np.sum(np.asarray(a, np.float64) * np.asarray(b, np.float64), axis=-1)
    return np.arccos(np.clip(d, -1.0, 1.0))


def rpy_matrix(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """``Rz(yaw) Ry(pitch) Rx(roll)``, degrees -> (3, 3)."""
    r, p, y = np.radians([roll_deg, pitch_deg, yaw_deg])
    Rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    Ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    Rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


#: The half turn about x that takes the planner's gripper frame (approach along -z) to a robot TCP's
#: (approach along +z): ``R_tcp = R_gripper @ FLIP_Z`` (:mod:`multicup.robot`).
FLIP_Z = np.diag([1.0, -1.0, -1.0])


def euler_zyx_deg(R: np.ndarray | list) -> tuple[float, float, float]:
    """``(a, b, c)`` degrees with ``R = Rz(a) Ry(b) Rx(c)``; ``b`` in [-90, 90], ``c = 0`` at gimbal lock.
    ``R``: a (3, 3) rotation or a (4, 4) pose (its rotation block is read), as an array or as nested lists.

    >>> [round(x, 6) for x in euler_zyx_deg(rpy_matrix(10.0, 20.0, 30.0))]
    [30.0, 20.0, 10.0]
    """
    r0, r1, r2 = (R if isinstance(R, list) else np.asarray(R, np.float64).tolist())[:3]  # (Python floats: faster)
    sb = -r2[0]
    b = math.asin(max(-1.0, min(1.0, sb)))
    if abs(sb) > 1.0 - 1e-12:  # gimbal lock: only a - c (b = +90) or a + c (b = -90) is defined
        a, c = math.atan2(-r0[1], r1[1]), 0.0
    else:
        a, c = math.atan2(r1[0], r0[0]), math.atan2(r2[1], r2[2])
    return math.degrees(a), math.degrees(b), math.degrees(c)
