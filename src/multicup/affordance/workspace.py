"""Depth preprocessing of the analytic affordance: the workspace rule and hole filling.

* :func:`workspace_keep`: the pixels that may be affordable given a workspace mask and an empty-bin depth
  image (Suction FCN's post-processing).
* :func:`fill_holes`: small depth holes filled with the mean of their valid neighbours, so that the
  normals and rim tests next to a hole see a surface.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from multicup.errors import InputError
from multicup.images import validate_depth

__all__ = ["fill_holes", "workspace_keep"]


def workspace_keep(
    depth: np.ndarray,
    *,
    mask: np.ndarray | None = None,
    background: np.ndarray | None = None,
    tolerance: float = 0.02,
) -> np.ndarray:
    """Pixels that may be affordable given a workspace mask and an empty-bin depth image.

    Parameters
    ----------
    depth : (H, W) float, metres, 0 or NaN = invalid
    mask : (H, W) bool, optional
        Workspace (bin region); pixels outside it are dropped. Non-bool arrays count as ``!= 0``.
    background : (H, W) float, metres, optional
        Depth of the empty bin. A pixel within ``tolerance`` of it, where both readings are valid, shows
        the bin itself and is dropped (Suction FCN's post-processing).
    tolerance : float, metres

    Returns
    -------
    keep : (H, W) bool
    """
    depth = validate_depth(depth, strict=False)
    keep = np.ones(depth.shape, dtype=bool)
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != depth.shape:
            raise InputError(f"mask must be {depth.shape} like the depth, got {mask.shape}")
        keep &= mask.astype(bool) if mask.dtype == bool else (mask != 0)
    if background is not None:
        background = validate_depth(background, "background", strict=False)
        if background.shape != depth.shape:
            raise InputError(f"background must be {depth.shape} like the depth, got {background.shape}")
        both = (depth > 0) & (background > 0) & np.isfinite(depth) & np.isfinite(background)
        with np.errstate(invalid="ignore"):
            near = np.abs(depth - background) < tolerance
        keep &= ~(both & near)
    return keep


def fill_holes(depth: np.ndarray, window: int) -> np.ndarray:
    """Fill invalid pixels that have at least half of a ``window`` box valid with the valid mean.

    (H, W) float32 metres, 0 or NaN = invalid -> (H, W) float32, 0 = still invalid.
    """
    valid = np.isfinite(depth) & (depth > 0)
    out = np.where(valid, depth, np.float32(0.0)).astype(np.float32)
    if window <= 1 or valid.all():
        return out
    weight = ndimage.uniform_filter(valid.astype(np.float32), size=window, mode="constant")
    total = ndimage.uniform_filter(out, size=window, mode="constant")
    fill = ~valid & (weight >= 0.5)
    out[fill] = total[fill] / weight[fill]
    return out
