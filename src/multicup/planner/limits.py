"""Workspace limits of a plan: a box in the world frame and a pixel region of the image.

A robot cell plans inside its tote. ``PlannerConfig.workspace_m`` is an axis-aligned box
``(x0, y0, z0, x1, y1, z1)`` in the world frame (metres, inclusive). ``PlannerConfig.roi_px`` is a pixel
region ``(u0, v0, u1, v1)`` of the input image (columns then rows, inclusive). Both are optional.

* **Points outside are not affordable**: :func:`inside_limits` is the per-pixel test. The planner sets the
  affordance to 0 outside before anything else reads it, so no grasp is searched there.
* **No active cup may lie outside**: :func:`grasp_within_limits` tests every active cup centre (world
  frame). The centre must lie in the box and project into the region. The planner drops returned grasps
  that fail: a cup whose contact point lies inside can still overhang the edge of the box.

The ROI is given in the input image's pixels, whatever working resolution the planner then uses
(:mod:`multicup.geometry.decimate`).
"""

from __future__ import annotations

import numpy as np

from multicup.geometry.camera import Intrinsics
from multicup.geometry.transforms import apply_transform
from multicup.types import Grasp


def roi_mask(shape: tuple[int, int], roi_px) -> np.ndarray:
    """(H, W) bool, True inside ``roi_px = (u0, v0, u1, v1)`` (inclusive; clipped to the image)."""
    H, W = shape
    m = np.zeros((H, W), bool)
    u0, v0, u1, v1 = (int(x) for x in roi_px)
    m[max(v0, 0):min(v1, H - 1) + 1, max(u0, 0):min(u1, W - 1) + 1] = True
    return m


def inside_box(points_world: np.ndarray, box_m) -> np.ndarray:
    """(..., 3) world points -> (...) bool, inside the box ``(x0, y0, z0, x1, y1, z1)`` (NaN: outside)."""
    b = np.asarray(box_m, np.float64)
    p = np.asarray(points_world, np.float64)
    with np.errstate(invalid="ignore"):
        return np.all((p >= b[:3]) & (p <= b[3:]), axis=-1)


def inside_limits(depth: np.ndarray, intrinsics: Intrinsics, T_world_camera: np.ndarray, box_m=None) -> np.ndarray:
    """(H, W) bool: pixels whose point lies in the box (all True without a box; invalid depth: False with
    one). The ROI is applied by the caller at the input resolution (:func:`roi_mask`)."""
    if box_m is None:
        return np.ones(np.shape(depth), bool)
    return inside_box(apply_transform(T_world_camera, intrinsics.unproject(depth)), box_m)


def grasp_within_limits(grasp: Grasp, box_m=None, *, roi_px=None, intrinsics: Intrinsics | None = None,
                        T_world_camera: np.ndarray | None = None) -> bool:
    """True when every active cup centre lies in the box and projects into the region (``intrinsics``
    and ``T_world_camera`` of the input image are needed with ``roi_px``)."""
    c = np.asarray(grasp.cup_centers, np.float64)[np.asarray(grasp.active_cups, bool)]
    if box_m is not None and not inside_box(c, box_m).all():
        return False
    if roi_px is not None:
        T_cw = np.linalg.inv(np.asarray(T_world_camera, np.float64))
        vu = intrinsics.project(apply_transform(T_cw, c))
        u0, v0, u1, v1 = roi_px
        v, u = vu[:, 0], vu[:, 1]
        with np.errstate(invalid="ignore"):
            if not np.all((u >= u0 - 0.5) & (u <= u1 + 0.5) & (v >= v0 - 0.5) & (v <= v1 + 0.5)):
                return False
    return True


def cup_pixels(points_world: np.ndarray, intrinsics: Intrinsics, T_world_camera: np.ndarray) -> np.ndarray:
    """The pixel under each point: (K, 2) int64 ``(v, u)``, rounded; ``(-1, -1)`` outside the image or behind
    the camera.

    Parameters
    ----------
    points_world : (K, 3) float, metres, world frame (e.g. a grasp's ``cup_centers``)
    intrinsics : Intrinsics of the (H, W) image
    T_world_camera : (4, 4) float
    """
    p = np.asarray(points_world, np.float64).reshape(-1, 3)
    vu = intrinsics.project(apply_transform(np.linalg.inv(np.asarray(T_world_camera, np.float64)), p))
    ok = np.isfinite(vu).all(axis=1)
    px = np.rint(np.nan_to_num(vu, nan=-1.0, posinf=-1.0, neginf=-1.0))
    H, W = intrinsics.shape
    ok &= (px[:, 0] >= 0) & (px[:, 0] < H) & (px[:, 1] >= 0) & (px[:, 1] < W)
    return np.where(ok[:, None], px, -1).astype(np.int64)


def cups_on_mask(grasp: Grasp, mask: np.ndarray, intrinsics: Intrinsics, T_world_camera: np.ndarray,
                 slack_px: int = 0) -> bool:
    """True when every active cup centre projects onto a True pixel of ``mask`` (H, W) bool of the image
    ``intrinsics`` describe, or within ``slack_px`` pixels of one (a square window: the mask grown by a
    ``2 slack_px + 1`` maximum filter, looked at only under the cups); a centre outside the image or
    behind the camera: False."""
    px = cup_pixels(np.asarray(grasp.cup_centers)[np.asarray(grasp.active_cups, bool)], intrinsics, T_world_camera)
    if not np.all(px[:, 0] >= 0):
        return False
    if slack_px <= 0:
        return bool(mask[px[:, 0], px[:, 1]].all())
    return all(mask[max(v - slack_px, 0):v + slack_px + 1, max(u - slack_px, 0):u + slack_px + 1].any()
               for v, u in px.tolist())
