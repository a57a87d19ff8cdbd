"""Surface normals of an organised point cloud, computed in image space (no KD-tree needed).

The cloud is first smoothed with a NaN-aware box filter, then the normal of each pixel is the cross
product of the central differences along the image columns and rows. Normals are oriented towards the
camera (``n . p < 0`` for camera-frame points ``p``).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import uniform_filter

from multicup.errors import InputError


def smooth_points(points_cam: np.ndarray, window: int = 5) -> np.ndarray:
    """NaN-aware box filter of an organised cloud.

    Parameters
    ----------
    points_cam : (H, W, 3) float, metres, NaN = invalid
    window : int, pixels, odd side of the box

    Returns
    -------
    (H, W, 3) float64, NaN where the input was NaN.
    """
    valid = np.isfinite(points_cam[..., 2])
    filled = np.where(valid[..., None], points_cam, 0.0)
    weight = uniform_filter(valid.astype(np.float64), size=window, mode="constant")
    out = np.empty_like(filled, dtype=np.float64)
    for c in range(3):
        out[..., c] = uniform_filter(filled[..., c], size=window, mode="constant")
    with np.errstate(invalid="ignore", divide="ignore"):
        out /= weight[..., None]
    out[~valid] = np.nan
    return out


def estimate_normals(points_cam: np.ndarray, step: int = 2, window: int = 5) -> np.ndarray:
    """Unit normals of an organised point cloud, oriented towards the camera.

    Parameters
    ----------
    points_cam : (H, W, 3) float, metres, camera frame, NaN = invalid
    step : int, pixels
        Half-distance of the central differences.
    window : int, pixels
        Box-filter size applied to the points first (1 = no smoothing).

    Returns
    -------
    normals_cam : (H, W, 3) float64, unit length; NaN where a neighbour is invalid.

    Examples
    --------
    >>> import numpy as np
    >>> from multicup.geometry.camera import Intrinsics
    >>> K = Intrinsics(100.0, 100.0, 15.5, 15.5, 32, 32)
    >>> n = estimate_normals(K.unproject(np.full((32, 32), 0.5)))
    >>> np.allclose(n[16, 16], [0, 0, -1])
    True
    """
    points_cam = np.asarray(points_cam, dtype=np.float64)
    if points_cam.ndim != 3 or points_cam.shape[-1] != 3:
        raise InputError(f"points_cam must be (H, W, 3), got {points_cam.shape}")
    if step < 1:
        raise InputError(f"step must be >= 1, got {step}")
    p = smooth_points(points_cam, window) if window > 1 else points_cam
    H, W, _ = p.shape
    du = np.full_like(p, np.nan)
    dv = np.full_like(p, np.nan)
    du[:, step : W - step] = p[:, 2 * step :] - p[:, : W - 2 * step]
    dv[step : H - step, :] = p[2 * step :, :] - p[: H - 2 * step, :]
    n = np.empty_like(p)
    n[..., 0] = du[..., 1] * dv[..., 2] - du[..., 2] * dv[..., 1]
    n[..., 1] = du[..., 2] * dv[..., 0] - du[..., 0] * dv[..., 2]
    n[..., 2] = du[..., 0] * dv[..., 1] - du[..., 1] * dv[..., 0]
    norm = np.sqrt(n[..., 0] ** 2 + n[..., 1] ** 2 + n[..., 2] ** 2)
    toward = n[..., 0] * points_cam[..., 0] + n[..., 1] * points_cam[..., 1] + n[..., 2] * points_cam[..., 2]
    sign = np.where(toward > 0, -1.0, 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        n *= (sign / norm)[..., None]
    bad = ~(np.isfinite(norm) & (norm > 0) & np.isfinite(toward))
    n[bad] = np.nan
    return n


def smooth_depth(depth: np.ndarray, window: int = 5) -> np.ndarray:
    """NaN-aware box filter of a depth image: (H, W) -> (H, W) float32, NaN where the input is invalid.

    Parameters
    ----------
    depth : (H, W) float, metres, 0 or NaN = invalid
    window : int, pixels (1 = no smoothing)
    """
    z = np.nan_to_num(np.asarray(depth, dtype=np.float32), nan=0.0)
    valid = z > 0
    if window > 1:
        w = uniform_filter(valid.astype(np.float32), size=window, mode="constant")
        zs = uniform_filter(z, size=window, mode="constant")
        with np.errstate(invalid="ignore", divide="ignore"):
            zs = zs / w
    else:
        zs = z.copy()
    zs[~valid] = np.nan
    return zs


def normals_from_depth(depth: np.ndarray, intrinsics, step: int = 2, window: int = 5,
                       smoothed: np.ndarray | None = None) -> np.ndarray:
    """Unit normals straight from a depth image (camera frame), about 3x faster than
    :func:`estimate_normals` on the unprojected cloud.

    The depth (not the 3-D points) is box-filtered, NaN-aware, in float32; the points are rebuilt from the
    smoothed depth and the normal is the cross product of their central differences, oriented to the
    camera. On a smooth surface the two functions agree to a fraction of a degree.

    Parameters
    ----------
    depth : (H, W) float, metres, 0 or NaN = invalid
    intrinsics : multicup.geometry.camera.Intrinsics of the image
    step, window : int, pixels (as in :func:`estimate_normals`)
    smoothed : (H, W) float32, optional, :func:`smooth_depth` of ``depth`` if already computed

    Returns
    -------
    normals_cam : (H, W, 3) float32, NaN where the pixel or a neighbour is invalid.
    """
    z = np.nan_to_num(np.asarray(depth, dtype=np.float32), nan=0.0)
    if z.shape != intrinsics.shape:
        raise InputError(f"depth must be {intrinsics.shape} to match the intrinsics, got {z.shape}")
    if step < 1:
        raise InputError(f"step must be >= 1, got {step}")
    zs = smooth_depth(z, window) if smoothed is None else smoothed
    H, W = z.shape
    s = step
    u = (np.arange(W, dtype=np.float32) - np.float32(intrinsics.cx)) / np.float32(intrinsics.fx)
    v = (np.arange(H, dtype=np.float32) - np.float32(intrinsics.cy)) / np.float32(intrinsics.fy)
    X, Y, Z = zs * u[None, :], zs * v[:, None], zs
    inner = (slice(s, H - s), slice(s, W - s))

    def d_u(a):
        return (a[:, 2 * s :] - a[:, : -2 * s])[s : H - s]

    def d_v(a):
        return (a[2 * s :, :] - a[: -2 * s, :])[:, s : W - s]

    ax, ay, az = d_u(X), d_u(Y), d_u(Z)
    bx, by, bz = d_v(X), d_v(Y), d_v(Z)
    nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    with np.errstate(invalid="ignore", divide="ignore"):
        inv = 1.0 / np.sqrt(nx * nx + ny * ny + nz * nz)
        toward = nx * X[inner] + ny * Y[inner] + nz * Z[inner]
    scale = np.where(toward > 0, -inv, inv)
    scale[~(np.isfinite(toward) & np.isfinite(inv))] = np.nan
    n = np.full((H, W, 3), np.nan, dtype=np.float32)
    n[inner + (0,)] = nx * scale
    n[inner + (1,)] = ny * scale
    n[inner + (2,)] = nz * scale
    return n


def tangent_basis(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane perpendicular to each normal.

    ``t1 = normalise(n x a)`` with ``a`` = x when ``|n_x| < 0.9``, else y (never nearly parallel to
    ``n``); ``t2 = n x t1``. ``(t1, t2, n)`` is right-handed for unit ``n``. The arithmetic runs in
    the dtype of ``normals``.

    Parameters
    ----------
    normals : (M, 3) float, unit, any frame

    Returns
    -------
    t1, t2 : (M, 3), the dtype of ``normals``; NaN where the normal is NaN

    Examples
    --------
    >>> import numpy as np
    >>> t1, t2 = tangent_basis(np.array([[0.0, 0.0, 1.0]]))
    >>> t1.tolist(), t2.tolist()
    ([[0.0, 1.0, 0.0]], [[-1.0, 0.0, 0.0]])
    """
    normals = np.asarray(normals)
    if normals.ndim != 2 or normals.shape[1] != 3:
        raise InputError(f"normals must be (M, 3), got {normals.shape}")
    use_x = np.abs(normals[:, 0]) < 0.9
    a = np.zeros_like(normals)
    a[use_x, 0] = 1.0
    a[~use_x, 1] = 1.0
    t1 = np.cross(normals, a)
    t1 /= np.linalg.norm(t1, axis=-1, keepdims=True)
    t2 = np.cross(normals, t1)
    return t1, t2
