"""Rigid transforms as (4, 4) matrices. ``T_a_b`` maps points in frame b into frame a."""

from __future__ import annotations

import numpy as np

from multicup.errors import InputError


def default_T_world_camera() -> np.ndarray:
    """The world frame used when no camera pose is given: the camera frame turned 180 deg about x.

    Surfaces that face the camera then have normals with +z (world z up, away from the bin floor).

    Returns
    -------
    T_world_camera : (4, 4) float64
    """
    return np.diag([1.0, -1.0, -1.0, 1.0])


def pose_matrix(position: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """``T_a_b`` (4, 4) float64 from the position (3,) of ``b``'s origin in ``a`` and its rotation (3, 3)."""
    T = np.eye(4)
    T[:3, :3] = rotation
    T[:3, 3] = position
    return T


def validate_transform(T: np.ndarray, name: str = "transform", atol: float = 1e-4) -> np.ndarray:
    """Check that ``T`` is a (4, 4) rigid transform and return it as float64.

    Raises
    ------
    InputError
        If the shape is wrong, values are not finite, the rotation is not orthonormal with det +1, or the
        last row is not ``[0, 0, 0, 1]``.
    """
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise InputError(f"{name} must be (4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise InputError(f"{name} has non-finite values")
    # (Python floats: on 16 numbers they beat numpy's allclose. The tolerance is allclose's, atol + 1e-5 |b|;
    # within rounding of it the decision may differ from numpy's R @ R.T, whose BLAS rounds otherwise.)
    rows = T.tolist()
    if any(abs(x - e) > atol + 1e-5 * e for x, e in zip(rows[3], (0.0, 0.0, 0.0, 1.0), strict=True)):
        raise InputError(f"{name} last row must be [0, 0, 0, 1], got {rows[3]}")
    r0, r1, r2 = (r[:3] for r in rows[:3])
    gram = [[sum(a * b for a, b in zip(u, v, strict=True)) for v in (r0, r1, r2)] for u in (r0, r1, r2)]  # R R^T
    det = (r0[0] * (r1[1] * r2[2] - r1[2] * r2[1]) - r0[1] * (r1[0] * r2[2] - r1[2] * r2[0])
           + r0[2] * (r1[0] * r2[1] - r1[1] * r2[0]))
    if any(abs(gram[i][j] - (i == j)) > atol + 1e-5 * (i == j) for i in range(3) for j in range(3)) or det < 0:
        worst = max(abs(gram[i][j] - (i == j)) for i in range(3) for j in range(3))
        raise InputError(f"{name} rotation part is not a proper rotation (orthonormal, det +1): "
                         f"max |R R^T - I| = {worst:.3g}, det = {det:.6g}")
    return T


def apply_transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to points.

    Parameters
    ----------
    T : (4, 4) float
    points : (..., 3) float

    Returns
    -------
    (..., 3) float64
    """
    points = np.asarray(points, dtype=np.float64)
    if _is_identity(T):  # the camera frame is the world frame (no pose given): a copy is exact and cheaper
        return points.copy()
    return points @ T[:3, :3].T + T[:3, 3]


def _is_identity(T: np.ndarray) -> bool:
    return bool(np.array_equal(np.asarray(T)[:3, :4], np.eye(4)[:3, :4]))


def apply_rotation(T: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Rotate direction vectors by the rotation part of ``T``: (..., 3) -> (..., 3)."""
    vectors = np.asarray(vectors, dtype=np.float64)
    if _is_identity(T):
        return vectors.copy()
    return vectors @ T[:3, :3].T
