"""The label model of the analytic affordance: seal, stability and clearance of one suction cup.

The model scores a *single-cup reference tool* (a cup of ``cup_radius`` and ``cup_length`` on a body
cylinder of ``body_radius`` and ``body_length``, :class:`~multicup.affordance.params.AnalyticParams`),
not the picking cell's gripper. The tests, vectorised over the centre pixels (the formulas are in
:mod:`multicup.affordance.analytic` and ``docs/affordance.md``):

* :func:`seal_chunk`: the rim on one object and one plane;
* :func:`stability`: closeness to the object's visible centroid, as the quality of a sealing pixel;
* :func:`clear_chunk`: no sample point of the cup or body hidden behind the observed surface.

The sample loops run over the few dozen rim and gripper points; :func:`run_chunks` feeds them
cache-sized chunks of the centres, and :class:`SampleArrays` holds the contiguous per-component arrays.
Points are camera-frame metres, float32.
"""

from __future__ import annotations

import math

import numpy as np

from multicup.affordance.params import AnalyticParams
from multicup.geometry.camera import Intrinsics

__all__ = ["SampleArrays", "clear_chunk", "gripper_samples", "run_chunks", "seal_chunk", "stability"]


def gripper_samples(params: AnalyticParams) -> np.ndarray:
    """Sample points of the cup and body: (S, 3) as (height along N, radius, angle in rad)."""
    rows = []
    cup_angles = np.linspace(0.0, 2.0 * np.pi, 8, endpoint=False)
    for h in (0.5 * params.cup_length, params.cup_length):
        rows += [(h, params.cup_radius, a) for a in cup_angles]
    if params.body_length > 0:
        heights = np.linspace(params.cup_length, params.cup_length + params.body_length, params.body_height_samples)
    else:
        heights = np.array([params.cup_length])
    outer = np.linspace(0.0, 2.0 * np.pi, params.body_ring_samples, endpoint=False)
    n_inner = max(4, params.body_ring_samples // 2)
    inner = np.linspace(0.0, 2.0 * np.pi, n_inner, endpoint=False) + np.pi / n_inner
    body = []
    for h in heights:
        body.append((h, 0.0, 0.0))
        body += [(h, params.body_radius, a) for a in outer]
        body += [(h, 0.5 * params.body_radius, a) for a in inner]
    # the body's outer rings first (they collide most often), so later samples see fewer centres
    body.sort(key=lambda row: (-row[1], row[0]))
    return np.asarray(body + rows, dtype=np.float64)


class SampleArrays:
    """Contiguous per-component arrays of the centres and the lookup images, for the sample loops."""

    def __init__(
        self,
        P: np.ndarray,
        N: np.ndarray,
        T1: np.ndarray,
        T2: np.ndarray,
        depth_flat: np.ndarray,
        labels_flat: np.ndarray,
        K: Intrinsics,
    ) -> None:
        self.comps = {
            name: [np.ascontiguousarray(arr[:, c]) for c in range(3)]
            for name, arr in (("P", P), ("N", N), ("T1", T1), ("T2", T2))
        }
        self.depth_flat = depth_flat
        self.labels_flat = labels_flat
        self.fx, self.fy, self.cx, self.cy = (np.float32(v) for v in (K.fx, K.fy, K.cx, K.cy))
        self.H, self.W = K.shape
        self.M = P.shape[0]

    def subset(self, idx: np.ndarray) -> dict[str, list[np.ndarray]]:
        """Components of the centres ``idx``: P, N, T1, T2 as lists of three (m,) float32 arrays."""
        return {k: [a[idx] for a in comps] for k, comps in self.comps.items()}

    def project(self, qx: np.ndarray, qy: np.ndarray, qz: np.ndarray):
        """Nearest pixel of camera-frame points: flat index, inside-image flag, column and row (float32).

        Outside the image the column and row are clamped (``fmin``/``fmax`` also map NaN inside).
        """
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.float32(1.0) / qz
            u = qx * inv
            u *= self.fx
            u += self.cx
            np.rint(u, out=u)
            v = qy * inv
            v *= self.fy
            v += self.cy
            np.rint(v, out=v)
        inside = (qz > 0) & (u >= 0) & (u <= self.W - 1) & (v >= 0) & (v <= self.H - 1)
        np.fmin(np.fmax(u, np.float32(0.0), out=u), np.float32(self.W - 1), out=u)
        np.fmin(np.fmax(v, np.float32(0.0), out=v), np.float32(self.H - 1), out=v)
        flat = (v * np.float32(self.W) + u).astype(np.intp)  # exact: H * W < 2 ** 24
        return flat, inside, u, v


def _spread_order(n: int) -> np.ndarray:
    """0..n-1 in an order that spreads early samples around the circle (so failures show up early)."""
    step = max(1, int(round(n * 0.618)))
    while math.gcd(step, n) != 1:
        step += 1
    return (np.arange(n) * step) % n


_COMPACT_EVERY = 6  # samples between two compactions of the still-passing centres
_CHUNK = 65536  # centres per work item: the fastest of 4k-10M measured at 640x480


def _combine(base: list[np.ndarray], a: float, A: list[np.ndarray], b: float, B: list[np.ndarray]) -> list[np.ndarray]:
    """``base + a * A + b * B`` per component, float32."""
    out = []
    for i in range(3):
        x = A[i] * np.float32(a)
        x += base[i]
        if b:
            x += B[i] * np.float32(b)
        out.append(x)
    return out


def seal_chunk(f: SampleArrays, idx: np.ndarray, Lc: np.ndarray, segmented: bool, params: AnalyticParams) -> np.ndarray:
    """Seal test of the centres ``idx`` (see :mod:`multicup.affordance.analytic`); returns the passing subset of ``idx``.

    ``Lc`` (M,) int32 holds the region label of each centre; ``segmented`` says whether the labels come
    from a segmentation (then rim pixels on depth holes fail) or from :func:`segment_from_depth`.
    """
    c = f.subset(idx)
    lab = Lc[idx]
    P, N = c["P"], c["N"]
    PN = P[0] * N[0] + P[1] * N[1] + P[2] * N[2]
    n_invalid = np.zeros(idx.size, dtype=np.int32)
    good = np.ones(idx.size, dtype=bool)
    r = params.cup_radius
    tol = np.float32(params.flatness_tolerance)
    slack2 = np.float32((0.5 * params.cup_radius) ** 2)
    max_invalid = params.max_invalid_rim_fraction * params.rim_samples
    angles = 2.0 * np.pi * _spread_order(params.rim_samples) / params.rim_samples
    for k, phi in enumerate(angles):
        if k and k % _COMPACT_EVERY == 0:
            keep = good & (n_invalid <= max_invalid)
            idx, lab, PN, n_invalid = idx[keep], lab[keep], PN[keep], n_invalid[keep]
            c = {key: [a[keep] for a in comps] for key, comps in c.items()}
            good = np.ones(idx.size, dtype=bool)
            if idx.size == 0:
                break
        P, N = c["P"], c["N"]
        q = _combine(P, r * math.cos(phi), c["T1"], r * math.sin(phi), c["T2"])
        flat, inside, u, v = f.project(*q)
        z = f.depth_flat[flat]
        has_z = np.isfinite(z)
        rx = (u - f.cx) / f.fx
        ry = (v - f.cy) / f.fy
        with np.errstate(invalid="ignore"):
            # plane offset of the observed point z * (rx, ry, 1): z * (ray . N) - P . N
            off_plane = np.abs(z * (rx * N[0] + ry * N[1] + N[2]) - PN) > tol
            # the observed point must also sit where the rim point is: a wrong normal (at an edge)
            # shrinks the rim's image to a few pixels around p, which the plane test alone misses
            misplaced = (z * rx - q[0]) ** 2 + (z * ry - q[1]) ** 2 + (z - q[2]) ** 2 > slack2
        other = f.labels_flat[flat] != lab
        if not segmented:
            other &= has_z  # depth holes carry no region label; they are counted instead
        good &= inside & ~other & ~(has_z & (off_plane | misplaced))
        n_invalid += inside & ~has_z
    if idx.size == 0:
        return idx
    return idx[good & (n_invalid <= max_invalid)]


def clear_chunk(f: SampleArrays, idx: np.ndarray, params: AnalyticParams) -> np.ndarray:
    """Collision test of the gripper at the centres ``idx``; returns the collision-free subset of ``idx``.

    A gripper sample point collides when the depth image shows a surface more than ``collision_margin``
    in front of it along its pixel's ray (the point is inside an object or in its shadow).
    """
    c = f.subset(idx)
    clear = np.ones(idx.size, dtype=bool)
    margin = np.float32(params.collision_margin)
    base: list[np.ndarray] = []
    base_h = None
    for k, (h, rho, phi) in enumerate(gripper_samples(params)):
        if k and k % _COMPACT_EVERY == 0:
            idx = idx[clear]
            c = {key: [a[clear] for a in comps] for key, comps in c.items()}
            base = [a[clear] for a in base]
            clear = np.ones(idx.size, dtype=bool)
            if idx.size == 0:
                break
        if h != base_h:
            base = _combine(c["P"], h, c["N"], 0.0, c["N"])
            base_h = h
        if rho > 0:
            sp = _combine(base, rho * math.cos(phi), c["T1"], rho * math.sin(phi), c["T2"])
        else:
            sp = base
        flat, inside, _, _ = f.project(*sp)
        with np.errstate(invalid="ignore"):
            clear &= ~(inside & (f.depth_flat[flat] < sp[2] - margin))
    return idx[clear] if idx.size else idx


def run_chunks(fn, alive: np.ndarray, M: int) -> np.ndarray:
    """Apply ``fn(idx) -> passing idx`` to cache-sized chunks of the alive centres; (M,) bool.

    (Threads over the chunks were measured slower than one thread on the 2-core target machine.)
    """
    idx = np.flatnonzero(alive)
    out = np.zeros(M, dtype=bool)
    for i in range(0, idx.size, _CHUNK):
        out[fn(idx[i : i + _CHUNK])] = True
    return out


def stability(
    points: np.ndarray,
    obj: np.ndarray,
    labels: np.ndarray,
    P: np.ndarray,
    Lc: np.ndarray,
    seal: np.ndarray,
    stability_floor: float,
) -> np.ndarray:
    """Quality of the centres: ``seal * (floor + (1 - floor) * s)`` with ``s = 1 - |P - c| / d_max``.

    ``c`` is the centroid of the object's visible points and ``d_max`` the largest distance of one of
    them from ``c`` (a one-point object has ``s = 1``).

    Parameters
    ----------
    points : (H, W, 3) float32, metres, camera frame (the smoothed cloud)
    obj : (H, W) bool, pixels with a point on an object (label >= 1)
    labels : (H, W) int32, object / region label, 0 = none
    P : (M, 3) float32, metres, the centres' points
    Lc : (M,) int32, the centres' labels
    seal : (M,) bool, the centres whose seal holds
    stability_floor : float in [0, 1), the quality of a sealing pixel at the object's rim

    Returns
    -------
    quality : (M,) float32 in [0, 1], 0 where the seal fails
    """
    n_labels = int(labels.max()) + 1
    lab_obj = labels[obj]
    pts_obj = points[obj].astype(np.float64)
    counts = np.bincount(lab_obj, minlength=n_labels).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        centroid = np.stack([np.bincount(lab_obj, pts_obj[:, c], n_labels) for c in range(3)], axis=1) / counts[:, None]
    dist_obj = np.linalg.norm(pts_obj - centroid[lab_obj], axis=1)
    d_max = np.zeros(n_labels)
    np.maximum.at(d_max, lab_obj, dist_obj)
    Lc_safe = np.where(seal, Lc, 0)
    d_c = np.linalg.norm(P.astype(np.float64) - centroid[Lc_safe], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        stab = np.clip(1.0 - d_c / d_max[Lc_safe], 0.0, 1.0)
    stab = np.where(np.isfinite(stab), stab, 1.0)  # a one-point object: d_max = 0
    floor = stability_floor
    return np.where(seal, floor + (1.0 - floor) * stab, 0.0).astype(np.float32)
