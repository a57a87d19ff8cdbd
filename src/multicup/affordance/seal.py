"""A SuctionNet-style seal score for annotating depth frames that come without suction labels.

SuctionNet-1Billion (Cao et al., 2021) models the cup as a ring of 72 points of the cup radius around a
candidate point, perpendicular to its normal, projects the ring onto the surface along the suction
direction and scores the seal by how little the ring must deform to touch the surface everywhere. This is
our reimplementation from that description (not their code), on a depth image:

* the normal at each sampled pixel comes from :func:`multicup.geometry.normals.normals_from_depth`;
* each of the 72 ring points is projected onto the surface along the camera ray through it (the depth
  image is the surface as seen from the camera; for surfaces facing the camera this is the projection
  along the normal up to a small tilt), giving its displacement ``h_k`` along the normal;
* a plane is fitted to the displaced ring (the cup may tilt a little); the deformation ``D`` is the RMS
  distance of the displaced ring points from that plane;
* ``seal = clip(1 - D / D_max, 0, 1)`` with ``D_max`` = 2 mm; 0 if any ring point has no depth, or lies
  more than one cup radius off the plane along the normal (the ring falls off an edge).

As in SuctionNet's score maps, the scores of the sampled pixels are splatted into an image with a
Gaussian (sigma = the sampling stride) and normalised by the splatted weights.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter

from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.geometry.normals import normals_from_depth
from multicup.geometry.ring import fit_ring


def seal_score_map(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    mask: np.ndarray | None = None,
    *,
    cup_radius: float = 0.01,
    n_ring: int = 72,
    stride: int = 4,
    max_deformation: float = 0.002,
    chunk: int = 8192,
) -> np.ndarray:
    """Seal score of a suction cup at every pixel: (H, W) float32 in [0, 1].

    Parameters
    ----------
    depth : (H, W) float, metres, 0 = invalid
    intrinsics : Intrinsics
    mask : (H, W) bool, optional region to annotate (e.g. the workspace mask)
    cup_radius : float, metres
    n_ring : int, ring points (SuctionNet: 72)
    stride : int, pixels between sampled points
    max_deformation : float, metres, ``D_max``
    """
    depth = np.asarray(depth, np.float32)
    if depth.shape != intrinsics.shape:
        raise InputError(f"depth must be {intrinsics.shape}, got {depth.shape}")
    H, W = depth.shape
    cloud = intrinsics.unproject(depth)
    normals = normals_from_depth(depth, intrinsics)
    sel = np.zeros((H, W), bool)
    sel[::stride, ::stride] = True
    sel &= (depth > 0) & np.isfinite(normals[..., 0])
    if mask is not None:
        sel &= np.asarray(mask, bool)
    vs, us = np.nonzero(sel)
    scores = np.zeros(len(vs))

    def surface_at(vv: np.ndarray, uu: np.ndarray) -> np.ndarray:
        return cloud[vv, uu]

    for c0 in range(0, len(vs), chunk):
        v, u = vs[c0 : c0 + chunk], us[c0 : c0 + chunk]
        fit = fit_ring(surface_at, intrinsics, cloud[v, u], normals[v, u].astype(np.float64), cup_radius, n_ring)
        scores[c0 : c0 + chunk] = fit.score(max_deformation, cup_radius)
    img = np.zeros((H, W))
    wgt = np.zeros((H, W))
    img[vs, us] = scores
    wgt[vs, us] = 1.0
    img = gaussian_filter(img, stride)
    wgt = gaussian_filter(wgt, stride)
    out = np.where(wgt > 1e-6, img / np.maximum(wgt, 1e-12), 0.0)
    out[depth <= 0] = 0.0
    if mask is not None:
        out[~np.asarray(mask, bool)] = 0.0
    return np.clip(out, 0, 1).astype(np.float32)
