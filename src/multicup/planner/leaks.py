"""Regions that run through a leak in a boundary cut are split (beyond the paper).

A boundary map cuts the affordable surface where objects meet, but a network's boundary is rarely
continuous: a seam between two flush boxes is found along most of its length and missed over a few
pixels, and 4-connected regions then run through the leak, so two boxes read as one object.

:func:`split_at_leaks` therefore seeds the regions a second time with the cut grown by ``radius_px``
(every pixel within that distance of a cut pixel is left out): a leak narrower than ``2 radius_px``
no longer connects the seeds on its two sides. A region of the ordinary cut that holds two or more of
these seeds is split, each of its pixels joining the nearest seed, so the new border runs along the
middle between the seeds, i.e. along the cut and across the leak. Only the cut makes seeds part: a face
with a narrow waist and no cut across it stays one region, and a region too small to hold a seed of its
own keeps its label unless it is part of a region that splits.

``radius_px`` is one cup radius in pixels at the regions' depth by default (``PlannerConfig.leak_cup_radii``):
a leak through which no cup fits is not a face a cup could hold both sides by.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage


def split_at_leaks(labels: np.ndarray, core: np.ndarray, cut: np.ndarray, radius_px: float) -> tuple[np.ndarray, int]:
    """Split the regions that a cut separates except through leaks narrower than ``2 radius_px``.

    Parameters
    ----------
    labels : (h, w) int, the connected regions of ``core`` (1..n), 0 elsewhere
    core : (h, w) bool, the pixels the regions were grown from (no cut pixel among them)
    cut : (h, w) bool, the boundary-cut pixels
    radius_px : float, pixels (0 = no split)

    Returns
    -------
    (labels, n): the regions (1..n, 0 elsewhere; ``labels`` itself when none splits) and their count.

    Examples
    --------
    Two 20 x 20 faces and a cut between them with a 6 px leak:

    >>> core = np.ones((20, 44), bool); core[:, 20:24] = False; core[7:13, 20:24] = True
    >>> cut = ~core
    >>> lab, n = ndimage.label(core)
    >>> new, m = split_at_leaks(lab, core, cut, radius_px=5.0)
    >>> n, m, len(np.unique(new[:, :20])), len(np.unique(new[:, 24:]))
    (1, 2, 1, 1)

    Without a cut there is nothing to split:

    >>> split_at_leaks(lab, core, np.zeros_like(core), radius_px=5.0)[1]
    1
    """
    n = int(labels.max())
    if n == 0 or radius_px <= 0 or not cut.any():
        return labels, n
    seeds, k = ndimage.label(core & (ndimage.distance_transform_edt(~cut) > radius_px))
    if k < 2:
        return labels, n
    # a seed is a connected part of ``core``, so it lies in one region: the region of any of its pixels
    on = seeds > 0
    region_of = np.zeros(k + 1, np.int64)
    region_of[seeds[on]] = labels[on]
    per_region = np.bincount(region_of[1:], minlength=n + 1)
    per_region[0] = 0
    split = np.flatnonzero(per_region >= 2)
    if len(split) == 0:
        return labels, n
    out = labels.copy()
    next_label = n + 1
    boxes = ndimage.find_objects(labels)
    for region_id in split:
        sl = boxes[region_id - 1]
        reg = labels[sl] == region_id
        mk = np.where(reg, seeds[sl], 0)
        ids = np.flatnonzero(region_of == region_id)  # the region's seeds, ascending
        # every pixel of the region joins its nearest seed of the region
        _, (iv, iu) = ndimage.distance_transform_edt(mk == 0, return_indices=True)
        nearest = np.searchsorted(ids, mk[iv, iu])  # 0..len(ids)-1
        new_ids = np.concatenate([[region_id], np.arange(next_label, next_label + len(ids) - 1)])
        view = out[sl]
        view[reg] = new_ids[nearest[reg]]
        next_label += len(ids) - 1
    return out, next_label - 1
