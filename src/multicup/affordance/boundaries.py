"""Object-boundary labels of a segmentation: the targets of SG-U-Net++'s boundary head.

Definition (pixel centres at integer ``(row, col)``; distances in pixels):

* A **discontinuity** lies between two 4-neighbour pixels ``p``, ``q`` whose labels differ and at least
  one of which is an object (label >= 1): object | other object, object | bin (0), object | background
  (-1). Bin | background is not one (it is the tote's rim, not an object's edge). The discontinuity is
  the midpoint of the two centres, e.g. ``(r, c + 0.5)`` between ``(r, c)`` and ``(r, c + 1)``, 0.5 px
  from each.
* The **band** of width ``band_px`` is every pixel whose centre lies within ``band_px`` (Euclidean,
  inclusive) of a discontinuity. With the default 2 px a straight edge marks 2 pixels on each side
  (at 0.5 and 1.5 px), a 4 px wide stripe; the pixel diagonally off a convex corner is marked
  (1.1 px), the one two steps diagonally off is not (2.5 px).

The image border is no discontinuity. The function is pure; :func:`boundary_labels` is exact (a
Euclidean distance transform on the half-pixel grid, where pixel centres and discontinuities both lie
on grid points).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from multicup.errors import InputError

__all__ = ["BOUNDARY_BAND_PX", "boundary_discontinuities", "boundary_labels"]

#: Pixels: half-width of the boundary band the network learns ("within a 2 px band").
BOUNDARY_BAND_PX = 2.0


def _check_segmentation(segmentation: np.ndarray) -> np.ndarray:
    seg = np.asarray(segmentation)
    if seg.ndim != 2 or not np.issubdtype(seg.dtype, np.integer):
        raise InputError(f"segmentation must be an (H, W) integer label image, got {seg.dtype} {seg.shape}")
    return seg


def _is_cut(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether the labels ``a`` and ``b`` (equal-shape arrays) meet at a discontinuity."""
    return (a != b) & ((a >= 1) | (b >= 1))


def boundary_discontinuities(segmentation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The discontinuities between 4-neighbours (see the module docs).

    Parameters
    ----------
    segmentation : (H, W) int, -1 = background, 0 = bin, k >= 1 = object k

    Returns
    -------
    horizontal : (H, W - 1) bool
        ``[r, c]``: a discontinuity between ``(r, c)`` and ``(r, c + 1)``, at ``(r, c + 0.5)``.
    vertical : (H - 1, W) bool
        ``[r, c]``: a discontinuity between ``(r, c)`` and ``(r + 1, c)``, at ``(r + 0.5, c)``.
    """
    seg = _check_segmentation(segmentation)
    return _is_cut(seg[:, :-1], seg[:, 1:]), _is_cut(seg[:-1], seg[1:])


def boundary_labels(segmentation: np.ndarray, *, band_px: float = BOUNDARY_BAND_PX) -> np.ndarray:
    """Per pixel, 1 where it lies within ``band_px`` of an object boundary, else 0.

    Parameters
    ----------
    segmentation : (H, W) int, -1 = background, 0 = bin, k >= 1 = object k
    band_px : float, pixels, > 0
        A pixel is labelled when its centre lies within this distance (inclusive) of a discontinuity
        (module docs); 2 px marks 2 pixels on each side of a straight edge.

    Returns
    -------
    (H, W) float32 in {0, 1}

    Raises
    ------
    InputError
        If ``segmentation`` is not a 2-D integer array or ``band_px`` is not positive.

    Examples
    --------
    >>> import numpy as np
    >>> seg = np.array([[1, 1, 1, 1, 2, 2, 2, 2]])
    >>> boundary_labels(seg).astype(int).tolist()
    [[0, 0, 1, 1, 1, 1, 0, 0]]
    >>> boundary_labels(np.array([[0, 0, -1, -1]])).astype(int).tolist()  # bin | background: none
    [[0, 0, 0, 0]]
    """
    seg = _check_segmentation(segmentation)
    if not (np.isfinite(band_px) and band_px > 0):
        raise InputError(f"band_px must be a positive number of pixels, got {band_px!r}")
    H, W = seg.shape
    horizontal, vertical = boundary_discontinuities(seg)
    if not (horizontal.any() or vertical.any()):
        return np.zeros((H, W), np.float32)
    # the half-pixel grid: pixel (r, c) at (2r, 2c), the discontinuity (r, c + 0.5) at (2r, 2c + 1)
    free = np.ones((2 * H - 1, 2 * W - 1), bool)
    free[::2, 1::2] = ~horizontal
    free[1::2, ::2] = ~vertical
    # the band is at most band_px away: only the discontinuities' neighbourhoods matter, so measure on
    # the whole grid (an EDT is linear in the pixels) and read it at the pixel centres
    dist = ndimage.distance_transform_edt(free)[::2, ::2] / 2.0
    return (dist <= band_px).astype(np.float32)
