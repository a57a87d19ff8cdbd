"""Analytic single-cup suction affordance: grasp quality x approachability per pixel.

This is the labelling method of the synthetic training set (SG-U-Net++ is trained to reproduce it
from noisy depth) and a network-free backend that runs on any depth image. Every formula and
threshold is written out, with its reason, in ``docs/affordance.md``.

Preprocessing: small depth holes are filled (``fill_window``), normals come from
:func:`multicup.geometry.normals.estimate_normals`, and the seal and collision tests look at the point
cloud smoothed by a ``smooth_window`` box filter. Then, for each pixel ``p`` (its camera-frame point
``P`` and unit normal ``N``, oriented to the camera):

* **Seal.** ``rim_samples`` points ``Q`` on the circle of radius ``cup_radius`` around ``P`` in the plane
  perpendicular to ``N`` are projected to their nearest pixels. The seal holds when every rim pixel is
  inside the image and lies on the same object as ``p`` (a segmentation id >= 1, or, without
  segmentation, the same region of :func:`segment_from_depth`), and the observed point ``X`` there lies
  within ``flatness_tolerance`` of the tangent plane at ``P`` and within ``cup_radius / 2`` of ``Q``.
  At most ``max_invalid_rim_fraction`` of the rim may fall on pixels without a depth reading.
* **Stability.** ``s = 1 - |P - c| / d_max``, where ``c`` is the centroid of the object's visible points
  and ``d_max`` the largest distance of one of them from ``c``.
  ``quality = seal * (stability_floor + (1 - stability_floor) * s)``, so every sealing pixel has a
  quality of at least ``stability_floor`` and all others have 0.
* **Approachability.** The world-frame normal lies inside the reachable cone around world +z, and no
  sample point of the gripper (the cup, a cylinder of ``cup_radius`` and ``cup_length``, then a body
  cylinder of ``body_radius`` and ``body_length``, both along ``N``) is hidden behind the observed
  surface by more than ``collision_margin``: a point behind the depth image is inside an object or in
  its shadow, so it is not known to be free.
* **Affordance** = quality x approachability. Both maps are 0 where the input depth has no reading.
  With a workspace ``mask`` or an empty-bin ``background`` the quality is 0 outside the mask and on the
  bin itself.

All of it is vectorised over pixels; the only Python loops run over the few dozen rim and gripper
sample points (and chunks of 65536 pixels). ``stride > 1`` evaluates every ``stride``-th pixel and
interpolates bilinearly.

This module is the entry point; the parts live beside it: :mod:`~multicup.affordance.params` (the
tunables), :mod:`~multicup.affordance.maps` (the result), :mod:`~multicup.affordance.workspace` (mask,
background, hole filling), :mod:`~multicup.affordance.segmentation` (the segmentation-free regions) and
:mod:`~multicup.affordance.cup_model` (the seal, stability and clearance tests). Their public names are
importable from here as before.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from multicup.affordance.cup_model import SampleArrays, clear_chunk, run_chunks, seal_chunk, stability
from multicup.affordance.maps import AffordanceMaps
from multicup.affordance.params import AnalyticParams
from multicup.affordance.segmentation import segment_from_depth
from multicup.affordance.workspace import fill_holes, workspace_keep
from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.geometry.normals import estimate_normals, smooth_points, tangent_basis
from multicup.geometry.transforms import default_T_world_camera, validate_transform
from multicup.images import validate_depth

__all__ = [
    "AnalyticParams",
    "AffordanceMaps",
    "analytic_affordance",
    "segment_from_depth",
    "workspace_keep",
]


def analytic_affordance(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    *,
    segmentation: np.ndarray | None = None,
    T_world_camera: np.ndarray | None = None,
    mask: np.ndarray | None = None,
    background: np.ndarray | None = None,
    params: AnalyticParams = AnalyticParams(),
) -> AffordanceMaps:
    """Analytic grasp quality and approachability of a single suction cup at every pixel.

    Parameters
    ----------
    depth : (H, W) float, metres, 0 or NaN = invalid
        Use the clean depth for training labels; any depth image works.
    intrinsics : Intrinsics
        Pinhole model of the depth camera, for an image of size (H, W).
    segmentation : (H, W) int, optional
        -1 = nothing, 0 = the bin (floor and walls, never affordable), k >= 1 = object k. Without it the
        method is segmentation-free: objects are the regions of :func:`segment_from_depth`.
    T_world_camera : (4, 4) float, optional
        Camera pose in a world frame with z up; default :func:`default_T_world_camera` (camera looking
        down). The reachable cone is around world +z.
    mask : (H, W) bool, optional
        Workspace; quality is 0 outside it.
    background : (H, W) float, metres, optional
        Empty-bin depth; quality is 0 within ``params.background_tolerance`` of it.
    params : AnalyticParams

    Returns
    -------
    AffordanceMaps
        ``quality`` and ``approachability`` (H, W) float32 in [0, 1]; ``affordance`` is their product.

    Examples
    --------
    >>> import numpy as np
    >>> from multicup.geometry.camera import Intrinsics
    >>> K = Intrinsics(300.0, 300.0, 31.5, 31.5, 64, 64)
    >>> maps = analytic_affordance(np.full((64, 64), 0.5, np.float32), K)
    >>> bool(maps.affordance[32, 32] > 0.9)
    True
    """
    depth, T = _checked_inputs(depth, intrinsics, segmentation, T_world_camera)
    H, W = depth.shape

    raw = intrinsics.unproject(fill_holes(depth, params.fill_window))  # (H, W, 3) float64, NaN invalid
    normals = estimate_normals(raw, step=params.normal_step, window=params.normal_window).astype(np.float32)
    # the seal and collision tests look at a lightly smoothed surface (sensor noise is not roughness)
    points = (smooth_points(raw, params.smooth_window) if params.smooth_window > 1 else raw).astype(np.float32)
    raw = raw.astype(np.float32)
    valid = np.isfinite(raw[..., 2])

    keep = None
    if mask is not None or background is not None:
        keep = workspace_keep(depth, mask=mask, background=background, tolerance=params.background_tolerance)
    if segmentation is not None:
        seg = np.asarray(segmentation)
        objects = seg >= 1 if keep is None else (seg >= 1) & keep
        labels = np.where(objects, seg, 0).astype(np.int32)
    else:
        labels = segment_from_depth(raw, normals, intrinsics, params, keep=keep)
    segmented = segmentation is not None

    s = params.stride
    rows, cols = np.arange(0, H, s), np.arange(0, W, s)
    frame, P, N, ok, Lc = _stride_centres(points, normals, labels, valid, intrinsics, s)
    M = frame.M

    # --- seal: rim on one object and one plane -------------------------------------------------
    seal = run_chunks(lambda ix: seal_chunk(frame, ix, Lc, segmented, params), ok & (Lc >= 1), M)

    # --- stability: closeness to the object's visible centroid ---------------------------------
    obj = valid & (labels >= 1)
    quality = stability(points, obj, labels, P, Lc, seal, params.stability_floor)

    # --- approachability: reachable cone and a collision-free gripper --------------------------
    R = np.asarray(T, dtype=np.float32)[:3, :3]
    n_world_z = N @ R[2]
    in_cone = ok & (n_world_z >= np.float32(math.cos(math.radians(params.cone_half_angle_deg))))
    approach = run_chunks(lambda ix: clear_chunk(frame, ix, params), in_cone, M).astype(np.float32)

    quality = quality.reshape(len(rows), len(cols))
    approach = approach.reshape(len(rows), len(cols))
    if s > 1:
        vv, uu = np.mgrid[0:H, 0:W].astype(np.float32) / np.float32(s)
        quality = ndimage.map_coordinates(quality, [vv, uu], order=1, mode="nearest").astype(np.float32)
        approach = ndimage.map_coordinates(approach, [vv, uu], order=1, mode="nearest").astype(np.float32)
        quality *= obj
        approach *= valid

    # pixels without a depth reading get nothing (holes were filled only to help their neighbours)
    measured = np.isfinite(depth) & (depth > 0)
    quality *= measured if keep is None else measured & keep
    approach *= measured
    return AffordanceMaps(quality=quality, approachability=approach)



def _stride_centres(points: np.ndarray, normals: np.ndarray, labels: np.ndarray, valid: np.ndarray,
                    intrinsics: Intrinsics, s: int):
    """The cup centres on the stride-``s`` grid, flattened to M = Hs * Ws: their sample arrays, points
    (M, 3) and normals (M, 3) float32 (centres without a finite point or normal hold placeholders that
    keep the arithmetic finite), which centres are usable (M,) bool, and their labels (M,)."""
    P = points[::s, ::s].reshape(-1, 3)
    N = normals[::s, ::s].reshape(-1, 3)
    Lc = labels[::s, ::s].reshape(-1)
    ok = np.isfinite(P).all(axis=1) & np.isfinite(N).all(axis=1)
    P = np.where(ok[:, None], P, np.float32(1.0))
    N = np.where(ok[:, None], N, np.float32([0.0, 0.0, -1.0]))
    T1, T2 = (t.astype(np.float32) for t in tangent_basis(N))
    depth_flat = np.where(valid, points[..., 2], np.nan).astype(np.float32).reshape(-1)
    return SampleArrays(P, N, T1, T2, depth_flat, labels.reshape(-1), intrinsics), P, N, ok, Lc

def _checked_inputs(depth, intrinsics, segmentation, T_world_camera) -> tuple[np.ndarray, np.ndarray]:
    """The validated depth and ``T_world_camera`` (the default pose for None) of
    :func:`analytic_affordance`, after the intrinsics' and the segmentation's checks."""
    depth = validate_depth(depth, strict=False)
    if not isinstance(intrinsics, Intrinsics):
        raise InputError(f"intrinsics must be an Intrinsics, got {type(intrinsics).__name__}")
    if depth.shape != intrinsics.shape:
        raise InputError(f"depth must be {intrinsics.shape} to match the intrinsics, got {depth.shape}")
    T = default_T_world_camera() if T_world_camera is None else validate_transform(T_world_camera, "T_world_camera")
    if segmentation is not None:
        seg = np.asarray(segmentation)
        if seg.shape != depth.shape:
            raise InputError(f"segmentation must be {depth.shape} like the depth, got {seg.shape}")
        if not np.issubdtype(seg.dtype, np.integer):
            raise InputError(f"segmentation must be an integer array, got dtype {seg.dtype}")
    return depth, T
