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
    n = np.full((H, W, 3), np.nan, dtype=np.float32)
    if H <= 2 * s or W <= 2 * s:
        return n
    # With X = z u, Y = z v, Z = z (u, v the pixel's ray), the central differences are
    #   d_u P = (u dz_u + (s / fx) S_u, v dz_u, dz_u),   d_v P = (u dz_v, v dz_v + (s / fy) S_v, dz_v)
    # (dz the difference and S the sum of the two neighbours' depths), and their cross product, scaled
    # by -fx fy / s < 0 to face the camera, is
    #   n = (fx S_v dz_u,  fy S_u dz_v,  -(u n_x + v n_y) - s S_u S_v);
    # its dot product with the point, -z s S_u S_v, is negative for every valid pixel.
    zu = zs[s:H - s]
    zv = zs[:, s:W - s]
    dzu = zu[:, 2 * s:] - zu[:, :-2 * s]
    su = zu[:, 2 * s:] + zu[:, :-2 * s]
    dzv = zv[2 * s:] - zv[:-2 * s]
    sv = zv[2 * s:] + zv[:-2 * s]
    u = ((np.arange(s, W - s, dtype=np.float32) - np.float32(intrinsics.cx)) / np.float32(intrinsics.fx))[None, :]
    v = ((np.arange(s, H - s, dtype=np.float32) - np.float32(intrinsics.cy)) / np.float32(intrinsics.fy))[:, None]
    nx = np.float32(intrinsics.fx) * sv * dzu
    ny = np.float32(intrinsics.fy) * su * dzv
    nz = -(u * nx + v * ny) - np.float32(s) * su * sv
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        inv = 1.0 / np.sqrt(nx * nx + ny * ny + nz * nz)
    inv[~np.isfinite(zs[s:H - s, s:W - s])] = np.nan  # the pixel itself invalid
    inner = (slice(s, H - s), slice(s, W - s))
    n[inner + (0,)] = nx * inv
    n[inner + (1,)] = ny * inv
    n[inner + (2,)] = nz * inv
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
