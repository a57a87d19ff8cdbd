"""Contracts of the image arrays every stage takes: metric depth and affordance maps.

One home for these checks: the file readers (:mod:`multicup.datasets.files`), the core types
(:class:`multicup.types.Observation`), the affordance backends and the planner all call them, so a
depth image or an affordance map is accepted or refused with the same message wherever it enters.

Depth comes in two strengths:

* ``strict=True`` (an observation, a depth file): besides shape and dtype, no infinite or negative
  values and at least one valid pixel; NaN is replaced by 0 (the invalid marker).
* ``strict=False`` (the affordance backends, which mark invalid pixels themselves): shape and dtype only;
  NaN and all-invalid images pass through unchanged.
"""

from __future__ import annotations

import math

import numpy as np

from multicup.errors import InputError

__all__ = ["validate_depth", "validate_affordance"]


def validate_depth(depth: object, name: str = "depth", *, strict: bool = True) -> np.ndarray:
    """Check a metric depth image and return it as float32.

    Parameters
    ----------
    depth : (H, W) float array, metres, 0 or NaN = invalid; (H, W, 1) is taken as (H, W)
    name : str
        How the error messages name the array.
    strict : bool
        Also refuse infinite and negative values and an image without a valid pixel, and replace NaN by 0.

    Raises
    ------
    InputError
        Not a numpy array, not 2-D (nor (H, W, 1)), empty, not of a floating dtype (a raw uint16 image must be scaled to
        metres first, e.g. with :func:`multicup.datasets.files.read_depth`); with ``strict``, also
        infinite or negative values or no valid pixel.

    Examples
    --------
    >>> validate_depth(np.array([[0.5, np.nan]])).tolist()
    [[0.5, 0.0]]
    >>> validate_depth(np.full((2, 3, 1), 0.5)).shape
    (2, 3)
    >>> validate_depth(np.zeros((2, 2), np.uint16))
    Traceback (most recent call last):
    ...
    multicup.errors.InputError: depth must be a float array in metres, got dtype uint16 (scale raw depth to metres first)
    """
    if strict:
        depth = np.asarray(depth)
    if not isinstance(depth, np.ndarray):
        raise InputError(f"{name} must be a numpy array, got {type(depth).__name__}")
    if depth.ndim == 3 and depth.shape[2] == 1:  # (H, W, 1): one channel, e.g. autolab's DepthImage layout
        depth = depth[..., 0]
    if depth.ndim != 2:
        raise InputError(f"{name} must be a 2-D (H, W) image, got shape {depth.shape}")
    if depth.shape[0] < 1 or depth.shape[1] < 1:
        raise InputError(f"{name} must not be empty, got shape {depth.shape}")
    if not np.issubdtype(depth.dtype, np.floating):
        raise InputError(f"{name} must be a float array in metres, got dtype {depth.dtype} "
                         "(scale raw depth to metres first)")
    if not strict:
        return depth.astype(np.float32, copy=False)
    with np.errstate(over="ignore"):  # a value beyond float32 becomes inf, refused below
        d = depth.astype(np.float32)  # a copy of its own
    lo, hi = float(d.min()), float(d.max())  # (two reductions, no temporaries: NaN and inf show in them)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        finite = np.isfinite(d)
        if np.any(np.isinf(d)):
            raise InputError(f"{name} has infinite values (use 0 or NaN for invalid pixels)")
        d[~finite] = 0.0
        lo, hi = float(d.min()), float(d.max())
    if lo < 0:
        raise InputError(f"{name} has negative values (min {lo:.4g} m)")
    if not hi > 0:
        raise InputError(f"{name} has no valid pixel (all 0 or NaN)")
    return d


def validate_affordance(aff: object, shape: tuple[int, int] | None = None, name: str = "affordance") -> np.ndarray:
    """Check an affordance map: 2-D, float or bool, finite, in [0, 1], of ``shape`` if given.

    Returns
    -------
    (H, W) float32 in [0, 1] (values within 1e-6 outside the range are clipped).

    Examples
    --------
    >>> validate_affordance(np.array([[0.0, 1.0]]), (1, 2)).dtype
    dtype('float32')
    """
    aff = np.asarray(aff)
    if aff.ndim != 2:
        raise InputError(f"{name} must be 2-D (H, W), got shape {aff.shape}")
    if shape is not None and aff.shape != tuple(shape):
        raise InputError(f"{name} must be {tuple(shape)} to match the depth, got {aff.shape}")
    if not np.issubdtype(aff.dtype, np.floating) and aff.dtype != np.bool_:
        raise InputError(f"{name} must be float in [0, 1], got dtype {aff.dtype}")
    out = np.array(aff, dtype=np.float32)  # a copy of its own, whatever came in
    if out.size == 0:
        return out
    lo, hi = float(out.min()), float(out.max())  # (NaN or an infinity anywhere shows in one of them)
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise InputError(f"{name} has non-finite values")
    if lo < -1e-6 or hi > 1 + 1e-6:
        raise InputError(f"{name} values must lie in [0, 1], got [{lo:.4g}, {hi:.4g}]")
    if lo < 0 or hi > 1:
        np.clip(out, 0.0, 1.0, out=out)
    return out
