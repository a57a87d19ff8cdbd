"""The oracle affordance: a simulator-side map from a clean render and its segmentation.

A benchmark reference, not a perception method: it reads what a real cell cannot see (the noise-free
depth and which object each pixel shows), so that the planner can be judged apart from the affordance.
:func:`multicup.cell.policy.make_affordance_fns` offers it as the ``oracle`` source.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.geometry.edges import normal_creases
from multicup.geometry.normals import normals_from_depth


def oracle_affordance(
    depth: np.ndarray,
    segmentation: np.ndarray,
    intrinsics: Intrinsics,
    T_world_camera: np.ndarray,
    cup_radius_m: float,
    *,
    max_tilt_deg: float = 30.0,
    crease_deg: float = 20.0,
    margin_m: float = 0.0,
) -> np.ndarray:
    """Simulator-side affordance from a clean render and its segmentation.

    A pixel is affordable when it shows an object (label >= 1, never the bin), its surface normal
    (estimated from ``depth``) is within ``max_tilt_deg`` of world +z, and it lies at least one cup
    radius (in pixels at its depth) inside the object's visible silhouette and away from its creases
    (pixels where the normal turns by more than ``crease_deg`` within 2 pixels), so that a rim does not
    straddle a box's edge onto a side face while a ball's cap keeps its full width. Affordable pixels get
    ``0.6 + 0.4 x c`` with ``c`` in (0, 1] the distance to the silhouette's edge over the largest such
    distance on that object (centres first, like the stability term of the learned affordance); all
    others 0.

    Parameters
    ----------
    depth : (H, W) float, metres, 0 = nothing
    segmentation : (H, W) int, -1 nothing, 0 bin, k >= 1 object k
    intrinsics : Intrinsics
    T_world_camera : (4, 4) float
    cup_radius_m : float, metres
    max_tilt_deg, crease_deg : float, keyword-only, degrees
    margin_m : float, keyword-only, metres
        Extra erosion beyond the cup radius (pixel rounding, normal smoothing and depth noise move the
        planner's contact by a few millimetres).

    Returns
    -------
    (H, W) float32 in [0, 1]
    """
    depth = np.asarray(depth, dtype=np.float64)
    seg = np.asarray(segmentation)
    if depth.shape != intrinsics.shape or seg.shape != depth.shape:
        raise InputError(f"depth {depth.shape} and segmentation {seg.shape} must both be {intrinsics.shape}")
    lab = np.where(depth > 0, seg, -1).astype(np.int64)
    normals_cam = normals_from_depth(depth.astype(np.float32), intrinsics)
    nz_world = normals_cam @ np.asarray(T_world_camera, dtype=np.float64)[:3, :3].T
    nz = np.nan_to_num(nz_world[..., 2], nan=-1.0)
    up = nz >= math.cos(math.radians(max_tilt_deg))
    with np.errstate(divide="ignore", invalid="ignore"):
        r_px = np.where(depth > 0, (cup_radius_m + margin_m) * intrinsics.fx / np.where(depth > 0, depth, 1.0), np.inf)
    # erode the silhouettes and the faces: a cup next to a box's edge would straddle it even though the
    # side face belongs to the same silhouette
    dist = _edge_distance(lab)
    # creases away from the silhouette's rim (where the smoothed normals bend anyway) split the faces
    fine = normals_from_depth(depth.astype(np.float32), intrinsics, 1, 3) @ np.asarray(T_world_camera, dtype=np.float64)[:3, :3].T
    creases = normal_creases(fine, crease_deg, step=1) & (dist > 2.0)
    dist = np.minimum(dist, _edge_distance(np.where(creases, -1, lab)))
    ok = (lab >= 1) & (dist >= r_px) & up
    out = np.zeros(depth.shape, np.float32)
    if not ok.any():
        return out
    ids = np.unique(lab[ok])
    maxd = np.zeros(int(ids.max()) + 1)
    maxd[ids] = ndimage.maximum(np.where(ok, dist, 0.0), labels=np.where(ok, lab, 0), index=ids)
    out[ok] = (0.6 + 0.4 * dist[ok] / np.maximum(maxd[lab[ok]], 1e-9)).astype(np.float32)
    return out


def _edge_distance(labels: np.ndarray) -> np.ndarray:
    """Distance (pixels) of each pixel to the nearest pixel whose 4-neighbour has another label."""
    pad = np.pad(labels, 1, constant_values=-2)
    c = pad[1:-1, 1:-1]
    edge = (c != pad[:-2, 1:-1]) | (c != pad[2:, 1:-1]) | (c != pad[1:-1, :-2]) | (c != pad[1:-1, 2:])
    return ndimage.distance_transform_edt(~edge)
