"""A suction cup's ring on a sensed surface: SuctionNet's seal model, the project's one implementation.

SuctionNet-1Billion (Cao et al., 2021) models a cup as a ring of points of the cup radius around the
contact, perpendicular to the cup axis, projected onto the surface; how much the ring must deform to
touch the surface scores the seal. :func:`fit_ring` projects the ring onto a depth image along the
camera rays and fits a plane to it. Two users: the evaluation's seal score maps
(:func:`multicup.affordance.seal.seal_score_map`, the axis is the surface normal) and the planner's
per-cup seal check (:mod:`multicup.planner.seal`, the axis is the gripper's). Camera frame, metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from multicup.geometry.camera import Intrinsics
from multicup.geometry.normals import tangent_basis


@dataclass(frozen=True, eq=False)
class RingFit:
    """The ring of a cup projected onto the sensed surface, and the plane fitted to it (camera frame).

    Attributes
    ----------
    offsets : (M, R) float64, metres, displacement ``h_k`` of each ring point along the cup axis from
        the cup centre (positive towards the camera side of the axis); NaN where the ring point has no
        surface
    has_surface : (M, R) bool, the ring point projects inside the image onto valid depth
    deformation : (M,) float64, metres, RMS distance of the displaced ring points from their fitted plane
        (SuctionNet's ``D``; over the points with a surface)
    flatness : (M,) float64, metres, largest distance of a displaced ring point from that plane
    plane_normals : (M, 3) float64, unit normal of the fitted plane, on the side of the cup axis
    pixels : (M, R, 2) int64, ``(row, col)`` of each ring point (clipped to the image where outside)
    """

    offsets: np.ndarray
    has_surface: np.ndarray
    deformation: np.ndarray
    flatness: np.ndarray
    plane_normals: np.ndarray
    pixels: np.ndarray

    @property
    def complete(self) -> np.ndarray:
        """(M,) bool, every ring point has a surface."""
        return self.has_surface.all(axis=1)

    @property
    def max_offset(self) -> np.ndarray:
        """(M,) float64, metres, the largest ``|h_k|`` over the ring points with a surface."""
        return np.max(np.abs(np.where(self.has_surface, np.nan_to_num(self.offsets), 0.0)), axis=1)

    def score(self, max_deformation: float, cup_radius: float) -> np.ndarray:
        """SuctionNet's seal score: ``clip(1 - D / max_deformation, 0, 1)``, 0 where a ring point has no
        surface or lies more than ``cup_radius`` off the centre along the axis: (M,) float64."""
        s = np.clip(1.0 - self.deformation / max_deformation, 0.0, 1.0)
        s[~self.complete | (self.max_offset > cup_radius)] = 0.0
        return s


def fit_ring(surface_at: Callable[[np.ndarray, np.ndarray], np.ndarray], intrinsics: Intrinsics, centres: np.ndarray, axes: np.ndarray, radius: float,
             n_ring: int) -> RingFit:
    """Project the ring of ``n_ring`` points of ``radius`` around each cup centre, perpendicular to its
    axis, onto the surface along the camera rays (each ring point takes the surface point of its pixel),
    and fit a plane to the displaced ring.

    Parameters
    ----------
    surface_at : callable ``(vv, uu) -> (*S, 3) float``, the organised cloud (camera frame, metres, NaN
        where invalid) at integer pixels
    intrinsics : Intrinsics
    centres : (M, 3) float, metres, camera frame: cup centres on the surface
    axes : (M, 3) float64, unit, camera frame: cup axes (the surface normal for a score map, the gripper
        axis for a planned cup)
    radius : float, metres ; n_ring : int

    Returns
    -------
    RingFit
    """
    H, W = intrinsics.shape
    p = np.asarray(centres)
    n = np.asarray(axes)
    ang = np.linspace(0, 2 * np.pi, n_ring, endpoint=False)
    t1, t2 = tangent_basis(n)  # float64, as n
    ring = p[:, None, :] + cupring(t1, t2, np.cos(ang), np.sin(ang), radius)  # (M, R, 3)
    vu = intrinsics.project(ring)
    rv, ru = np.rint(vu[..., 0]), np.rint(vu[..., 1])
    inside = (rv >= 0) & (rv < H) & (ru >= 0) & (ru < W)
    rv = np.where(inside, rv, 0).astype(np.int64)
    ru = np.where(inside, ru, 0).astype(np.int64)
    surf = surface_at(rv, ru)
    ok = inside & np.isfinite(surf[..., 2])
    h = np.einsum("mrc,mc->mr", surf - p[:, None, :], n)  # displacement along the normal
    displaced = ring + (h - np.einsum("mrc,mc->mr", ring - p[:, None, :], n))[..., None] * n[:, None, :]
    with np.errstate(invalid="ignore", divide="ignore"):  # a ring with no surface at all: NaN, scored 0
        n_ok = ok.sum(axis=1)[:, None]
        mean = np.where(n_ok > 0, np.where(ok[..., None], displaced, 0.0).sum(axis=1) / np.maximum(n_ok, 1), np.nan)
    rel = np.where(ok[..., None], displaced - mean[:, None, :], 0.0)
    cov = np.einsum("mri,mrj->mij", rel, rel) / np.maximum(ok.sum(axis=1), 1)[:, None, None]
    w, vecs = np.linalg.eigh(cov)
    normal = vecs[:, :, 0]
    normal = np.where((np.einsum("mc,mc->m", normal, n) < 0)[:, None], -normal, normal)
    flat = np.max(np.abs(np.einsum("mrc,mc->mr", rel, normal)), axis=1)
    return RingFit(np.where(ok, h, np.nan), ok, np.sqrt(np.maximum(w[:, 0], 0.0)), flat, normal,
                   np.stack([rv, ru], axis=-1))


def cupring(t1: np.ndarray, t2: np.ndarray, ca: np.ndarray, sa: np.ndarray, radius: float) -> np.ndarray:
    """Ring offsets ``radius (cos a t1 + sin a t2)``: (M, 3), (M, 3), (R,), (R,) -> (M, R, 3)."""
    return radius * (ca[None, :, None] * t1[:, None, :] + sa[None, :, None] * t2[:, None, :])
