"""Edges between neighbouring pixels: the machinery of the depth-jump / crease segmentations.

Three segmentations cut an image into surface regions along edges between neighbouring pixels: the
analytic affordance's segmentation-free regions (:func:`multicup.affordance.segmentation.segment_from_depth`,
a depth jump scaled by the pixel footprint), the planner's clusters of affordable pixels
(:func:`multicup.planner.clustering.cluster_affordable`, a 3-D distance) and the picking cell's oracle
(normal creases). Their thresholds differ on purpose; what they share lives here:

* :func:`neighbour_pairs` pairs every pixel with the one ``step`` pixels further down / to the right;
* :func:`mark_pairs` marks both pixels of every cut pair in an edge image;
* :func:`normal_creases` is the crease test on unit normals.

Pixels are ``(row, col)``; axis 0 runs down the image, axis 1 to the right.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from multicup.errors import InputError

__all__ = ["mark_pairs", "neighbour_pairs", "normal_creases"]

Index = tuple[slice, slice]


def neighbour_pairs(
    shape: tuple[int, ...], *, step: int = 1, axes: tuple[int, ...] = (0, 1)
) -> Iterator[tuple[int, Index, Index]]:
    """The pixel pairs ``step`` apart along each image axis, as index tuples.

    Parameters
    ----------
    shape : tuple
        Image shape ``(H, W, ...)``; only ``H`` and ``W`` are used.
    step : int >= 1, pixels between the two pixels of a pair
    axes : tuple of 0 and / or 1, the axes to pair along, in this order

    Yields
    ------
    axis, a, b : int, (slice, slice), (slice, slice)
        ``image[a]`` and ``image[b]`` are equal-shaped views whose elements at the same position are a
        pair: ``b`` is ``step`` pixels after ``a`` along ``axis``. An axis not longer than ``step`` has no
        pairs and is skipped.

    Examples
    --------
    >>> [(axis, a, b) for axis, a, b in neighbour_pairs((3, 2), axes=(1,))]
    [(1, (slice(None, None, None), slice(None, -1, None)), (slice(None, None, None), slice(1, None, None)))]
    """
    if step < 1:
        raise InputError(f"step must be >= 1, got {step}")
    for axis in axes:
        if shape[axis] <= step:
            continue
        a = [slice(None), slice(None)]
        b = [slice(None), slice(None)]
        a[axis], b[axis] = slice(None, -step), slice(step, None)
        yield axis, (a[0], a[1]), (b[0], b[1])


def mark_pairs(edges: np.ndarray, cut: np.ndarray, a: Index, b: Index) -> None:
    """Mark both pixels of every cut pair in ``edges`` (in place).

    Parameters
    ----------
    edges : (H, W) bool, updated in place
    cut : bool, shape of ``edges[a]``; True where the pair ``(a, b)`` is cut
    a, b : index tuples from :func:`neighbour_pairs`
    """
    edges[a] |= cut
    edges[b] |= cut


def normal_creases(normals: np.ndarray, max_angle_deg: float, *, step: int = 1) -> np.ndarray:
    """Pixels on a crease: their normal turns by more than ``max_angle_deg`` within ``step`` pixels.

    A pixel is a crease when its unit normal and the one ``step`` pixels to its right, left, below or
    above differ by more than ``max_angle_deg`` (the cosine of the angle is below
    ``cos(max_angle_deg)``), and wherever its normal is NaN. A NaN normal counts as a zero vector in
    its neighbours' test (so its neighbours are creases too while ``max_angle_deg < 90``).

    Parameters
    ----------
    normals : (H, W, 3) float, unit, any frame, NaN = invalid
        The arithmetic runs in this dtype.
    max_angle_deg : float, degrees
    step : int >= 1, pixels between the compared normals

    Returns
    -------
    creases : (H, W) bool

    Examples
    --------
    >>> import numpy as np
    >>> n = np.zeros((1, 4, 3)); n[..., 2] = 1.0; n[0, 2:] = [1.0, 0.0, 0.0]
    >>> normal_creases(n, 30.0)[0].tolist()
    [False, True, True, False]
    """
    normals = np.asarray(normals)
    if normals.ndim != 3 or normals.shape[-1] != 3:
        raise InputError(f"normals must be (H, W, 3), got {normals.shape}")
    cos_t = math.cos(math.radians(max_angle_deg))
    n = np.nan_to_num(normals, nan=0.0)
    out = ~np.isfinite(normals[..., 0])
    for _, a, b in neighbour_pairs(out.shape, step=step, axes=(1, 0)):
        mark_pairs(out, np.sum(n[a] * n[b], axis=-1) < cos_t, a, b)
    return out
