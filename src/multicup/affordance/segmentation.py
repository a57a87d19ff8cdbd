"""Segmentation-free regions of a depth image: :func:`segment_from_depth`.

Without object labels, the analytic affordance takes an object to be a region between depth jumps and
normal creases (``docs/affordance.md``, section 4). The pairwise-neighbour machinery is shared with
the planner's clustering (:mod:`multicup.geometry.edges`); the thresholds are this method's own.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from multicup.affordance.params import AnalyticParams
from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.geometry.edges import mark_pairs, neighbour_pairs

__all__ = ["segment_from_depth"]


def segment_from_depth(
    points_cam: np.ndarray,
    normals_cam: np.ndarray,
    intrinsics: Intrinsics,
    params: AnalyticParams = AnalyticParams(),
    *,
    keep: np.ndarray | None = None,
) -> np.ndarray:
    """Regions between depth jumps and normal creases (a segmentation without object labels).

    A pixel is an edge when

    * it has no point or no normal, or it is not in ``keep``;
    * its depth differs from a 4-neighbour's by more than
      ``depth_jump + tan(jump_slope_deg) * z / f`` (``z / f`` is the pixel's footprint, so a plane seen
      at less than ``jump_slope_deg`` from face-on never makes a jump; grazing faces do);
    * its normal and the normal ``normal_step`` pixels away differ by more than ``crease_angle_deg``,
      unless a jump edge is within ``normal_window // 2 + normal_step + 1`` pixels (there the normals
      are smeared by the box filter, and the jump separates the regions already).

    The regions are the 4-connected components of the remaining pixels.

    Parameters
    ----------
    points_cam : (H, W, 3) float, metres, camera frame, NaN = invalid
    normals_cam : (H, W, 3) float, unit, NaN = invalid
    intrinsics : Intrinsics
    params : AnalyticParams
    keep : (H, W) bool, optional
        Pixels allowed in a region (workspace, not background).

    Returns
    -------
    labels : (H, W) int32; 0 = edge or invalid, k >= 1 = region k.
    """
    p = np.asarray(points_cam, dtype=np.float32)
    n = np.asarray(normals_cam, dtype=np.float32)
    if p.ndim != 3 or p.shape[-1] != 3 or n.shape != p.shape:
        raise InputError(f"points_cam and normals_cam must be equal (H, W, 3) arrays, got {p.shape} and {n.shape}")
    if p.shape[:2] != intrinsics.shape:
        raise InputError(f"points_cam must be {intrinsics.shape} like the intrinsics, got {p.shape[:2]}")
    z = p[..., 2]
    edge = ~(np.isfinite(p).all(axis=-1) & np.isfinite(n).all(axis=-1))
    slope = math.tan(math.radians(params.jump_slope_deg))
    cos_crease = np.float32(math.cos(math.radians(params.crease_angle_deg)))
    focal = {0: intrinsics.fy, 1: intrinsics.fx}
    creases = np.zeros_like(edge)
    with np.errstate(invalid="ignore"):
        # this caller's jump rule: a depth step beyond the pixel footprint's allowance (NaN = an edge)
        for axis, a, b in neighbour_pairs(z.shape):
            za, zb = z[a], z[b]
            allowed = np.float32(params.depth_jump) + np.float32(slope / focal[axis]) * np.fmin(za, zb)
            mark_pairs(edge, ~(np.abs(zb - za) <= allowed), a, b)
        # and its crease rule: float32 cosines, a NaN normal creases its pair
        for _, a, b in neighbour_pairs(z.shape, step=params.normal_step):
            cos = np.einsum("hwc,hwc->hw", n[a], n[b])
            mark_pairs(creases, ~(cos >= cos_crease), a, b)
    band = params.normal_window // 2 + params.normal_step + 1
    near_jump = ndimage.binary_dilation(edge, iterations=band)
    edge |= creases & ~near_jump
    if keep is not None:
        edge |= ~keep
    labels, _ = ndimage.label(~edge)
    return labels.astype(np.int32, copy=False)
