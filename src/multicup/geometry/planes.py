"""Plane fits: batches of least-squares planes (under suction cups' footprints), one robust plane, RANSAC."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def fit_planes(points: np.ndarray, groups: list[np.ndarray], up: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares planes through groups of points.

    Parameters
    ----------
    points : (P, 3) float, metres
    groups : list of (n_i,) int index arrays into ``points``
    up : (G, 3) or (3,) float, optional; normals are flipped to have a positive dot product with it

    Returns
    -------
    centroids : (G, 3) float64, metres (NaN for groups with fewer than 3 points)
    normals : (G, 3) float64, unit (NaN likewise)
    rms : (G,) float64, metres, RMS distance of the group's points from its plane
    """
    G = len(groups)
    centroids = np.full((G, 3), np.nan)
    normals = np.full((G, 3), np.nan)
    rms = np.full(G, np.nan)
    if G == 0:
        return centroids, normals, rms
    sizes = np.array([len(g) for g in groups], dtype=np.int64)
    owner = np.repeat(np.arange(G), sizes)
    idx = np.concatenate([np.asarray(g, dtype=np.int64) for g in groups]) if sizes.sum() else np.zeros(0, np.int64)
    p = points[idx]
    cnt = np.maximum(sizes, 1)
    mean = np.stack([np.bincount(owner, weights=p[:, c], minlength=G) for c in range(3)], axis=1) / cnt[:, None]
    rel = p - mean[owner]
    cov = np.empty((G, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            cov[:, i, j] = cov[:, j, i] = np.bincount(owner, weights=rel[:, i] * rel[:, j], minlength=G) / cnt
    w, v = np.linalg.eigh(cov)
    n = v[:, :, 0]  # eigenvector of the smallest eigenvalue
    if up is not None:
        ups = np.broadcast_to(np.asarray(up, float), (G, 3))
        n = np.where((np.einsum("gc,gc->g", n, ups) < 0)[:, None], -n, n)
    ok = sizes >= 3
    centroids[ok], normals[ok] = mean[ok], n[ok]
    rms[ok] = np.sqrt(np.maximum(w[ok, 0], 0.0))
    return centroids, normals, rms


def least_squares_plane(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The least-squares plane through ``points`` (P, 3), P >= 3 (:func:`fit_planes` of one group):
    ``(centroid (3,), unit normal (3,))``, the normal's sign as the eigen-solver gives it."""
    c, n, _ = fit_planes(points, [np.arange(len(points))])
    return c[0], n[0]


def robust_plane(points: np.ndarray, *, iterations: int = 6, floor_m: float = 0.001) -> tuple[np.ndarray, np.ndarray]:
    """Robust least-squares plane: total least squares, refitted to the inliers within 3 scaled MADs.

    Parameters
    ----------
    points : (P, 3) float, metres, camera frame, P >= 3, all finite
    iterations : int, refits
    floor_m : float, metres, the smallest inlier band (noise-free points would otherwise shrink it to 0)

    Returns
    -------
    normal : (3,) float64, unit, pointing towards the camera (its origin)
    origin : (3,) float64, metres, a point of the plane

    Examples
    --------
    >>> uu, vv = np.meshgrid(np.arange(5.0), np.arange(4.0))
    >>> pts = np.stack([uu.ravel(), vv.ravel(), np.full(20, 2.0)], axis=1)
    >>> normal, origin = robust_plane(pts)
    >>> (np.round(normal, 6) + 0.0).tolist(), round(float(origin[2]), 6)
    ([0.0, 0.0, -1.0], 2.0)
    """
    pts = np.asarray(points, dtype=np.float64)
    keep = np.ones(len(pts), bool)
    for _ in range(iterations):
        origin, normal = least_squares_plane(pts[keep])
        dist = np.abs((pts - origin) @ normal)
        band = max(3.0 * 1.4826 * float(np.median(dist[keep])), floor_m)
        new = dist <= band
        if new.sum() < 3 or np.array_equal(new, keep):
            break
        keep = new
    if normal @ origin > 0:  # the camera (origin) must lie on the positive side
        normal = -normal
    return normal, origin


def footprint_planes(
    tree: cKDTree, points: np.ndarray, centres: np.ndarray, radius: float, up: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Contact point and footprint plane of suction cups.

    The contact point is the cloud point nearest to each cup centre; the plane is fitted to the cloud
    points within ``radius`` (the cup radius) of the contact point.

    Parameters
    ----------
    tree : cKDTree over ``points`` (P, 3)
    centres : (M, 3) float, metres, cup centres
    radius : float, metres
    up : (M, 3) or (3,) float, optional orientation for the normals (e.g. the gripper axis)

    Returns
    -------
    contact : (M, 3) float64 ; normals : (M, 3) float64 ; rms : (M,) float64 ; n_points : (M,) int64
    """
    centres = np.asarray(centres, float).reshape(-1, 3)
    _, nn = tree.query(centres)
    contact = points[nn]
    groups = tree.query_ball_point(contact, r=radius)
    groups = [np.asarray(g, dtype=np.int64) for g in groups]
    _, normals, rms = fit_planes(points, groups, up)
    return contact, normals, rms, np.array([len(g) for g in groups], dtype=np.int64)


def dominant_plane(points: np.ndarray, threshold: float = 0.005, *, iterations: int = 300, seed: int = 0,
                   sample: int = 20000) -> tuple[np.ndarray, float]:
    """RANSAC fit of the largest plane (e.g. a table) in a cloud.

    Parameters
    ----------
    points : (P, 3) float, metres
    threshold : float, metres, inlier distance
    iterations : int ; seed : int ; sample : int, points used for the search

    Returns
    -------
    normal : (3,) float64, unit ; offset : float, metres, with ``normal . p = offset`` on the plane
    (refined by least squares on all inliers).
    """
    rng = np.random.default_rng(seed)
    pts = np.asarray(points, float)
    sub = pts[rng.choice(len(pts), size=min(sample, len(pts)), replace=False)]
    best_n, best_d, best_count = np.array([0.0, 0.0, 1.0]), 0.0, -1
    tri = rng.integers(0, len(sub), size=(iterations, 3))
    for a, b, c in tri:
        n = np.cross(sub[b] - sub[a], sub[c] - sub[a])
        norm = np.linalg.norm(n)
        if norm < 1e-12:
            continue
        n /= norm
        d = n @ sub[a]
        count = int(np.sum(np.abs(sub @ n - d) < threshold))
        if count > best_count:
            best_n, best_d, best_count = n, d, count
    inl = np.abs(pts @ best_n - best_d) < threshold
    c, n, _ = fit_planes(pts, [np.flatnonzero(inl)], up=best_n)
    return n[0], float(n[0] @ c[0])
