"""Beyond the paper: one object across a gap of missing depth (``PlannerConfig.merge_across_gaps``).

A face crossed by a band of missing depth (a dropout blob, a dark or shiny stripe, a shadow) falls
into two regions of the clustering, and the ranking then counts one object twice. The rule that merges
them, on the clustering's crop (pixels ``(row, col)``; the points and normals of the clustering, any
one frame):

1. **Gaps** are the 8-connected components of *missing* pixels (no depth or no normal), without the
   pixels the boundary map cuts.
2. A region **touches** a gap when one of its pixels is 4-adjacent to the gap grown by
   ``GAP_REACH_PX`` steps (4-connected) through pixels that are neither in a region nor cut: the
   affordance often stops a few pixels short of a hole, but the reach never crosses a region or a
   boundary cut.
3. For every region that touches a gap, its **plane at the gap** is fitted to its pixels within
   ``GAP_BAND_PX`` more steps of the grown gap (never through cut pixels): the centroid ``c`` of their
   points and the mean ``n`` of their unit normals. Fewer than ``MIN_PLANE_PX`` such pixels: no plane,
   no merge.
4. Two regions ``A``, ``B`` touching one gap **agree** when ``angle(n_A, n_B) <= crease_deg`` and each
   centroid lies within ``jump_m`` of the other's plane: ``|n_A . (c_B - c_A)| <= jump_m`` and
   ``|n_B . (c_A - c_B)| <= jump_m`` (the clustering's own crease and jump tolerances).
5. Agreeing pairs merge (union-find, best agreement first), **never** two regions that touch each other
   directly: those were cut apart by a depth jump, a crease or the boundary map, and no chain of
   merges may join them either. A merged object takes the smallest label of its regions.

Geometry alone cannot tell a hole in one face from a gap between two coplanar objects whose seam reads
as missing depth (flush boxes of one height, the seam in shadow): both merge unless the boundary map
cuts the seam. Give the planner the boundary map (or instances) where objects are packed flush.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

#: Pixels: how far (4-connected steps through non-region, uncut pixels) a region may stop short of a gap.
GAP_REACH_PX = 3
#: Pixels: depth of the strip of a region, beyond the reach, that its plane at the gap is fitted to.
GAP_BAND_PX = 6
#: Least pixels of a region's strip for a plane.
MIN_PLANE_PX = 10

_CROSS = ndimage.generate_binary_structure(2, 1)
_SQUARE = np.ones((3, 3), bool)


def merge_across_gaps(
    labels: np.ndarray,
    missing: np.ndarray,
    cut: np.ndarray | None,
    points: np.ndarray,
    normals: np.ndarray,
    *,
    jump_m: float,
    crease_deg: float,
) -> np.ndarray:
    """Merge the regions of ``labels`` that lie on one plane across a gap of missing pixels (rule above).

    Parameters
    ----------
    labels : (h, w) int, region label per pixel, 0 = none
    missing : (h, w) bool, pixels without depth or normal
    cut : (h, w) bool or None, boundary-map cut pixels
    points : (h, w, 3) float, metres, the clustering's (smoothed) points, any frame
    normals : (h, w, 3) float, unit, same frame
    jump_m : float, metres ; crease_deg : float, degrees

    Returns
    -------
    (h, w) labels of the same dtype, merged regions relabelled to their smallest label (a new array
    when anything merged, else ``labels`` itself).
    """
    regions = labels > 0
    n = int(labels.max())
    if n < 2:
        return labels
    free = ~cut if cut is not None else np.ones(labels.shape, bool)
    gaps, n_gaps = ndimage.label(missing & ~regions & free, structure=_SQUARE)
    if n_gaps == 0:
        return labels
    # candidate gaps (a cheap superset): two different region labels within the reach's window of the
    # gap's pixels
    size = 2 * (GAP_REACH_PX + 1) + 1
    hi = ndimage.maximum_filter(labels, size=size)
    lo = ndimage.minimum_filter(np.where(regions, labels, n + 1), size=size)
    ids = np.arange(1, n_gaps + 1)
    g_hi = np.asarray(ndimage.maximum(hi, gaps, ids))
    g_lo = np.asarray(ndimage.minimum(lo, gaps, ids))
    cand = ids[(g_lo < g_hi) & (g_lo <= n)]
    if len(cand) == 0:
        return labels
    pad = GAP_REACH_PX + GAP_BAND_PX + 2
    boxes = ndimage.find_objects(gaps)
    passable = ~regions & free
    cos_t = np.cos(np.deg2rad(crease_deg))
    merges: list[tuple[float, int, int]] = []
    for g in cand:
        sl = boxes[g - 1]
        r0, r1 = max(sl[0].start - pad, 0), min(sl[0].stop + pad, labels.shape[0])
        c0, c1 = max(sl[1].start - pad, 0), min(sl[1].stop + pad, labels.shape[1])
        win = (slice(r0, r1), slice(c0, c1))
        lab_w = labels[win]
        grown = ndimage.binary_dilation(gaps[win] == g, _CROSS, iterations=GAP_REACH_PX, mask=passable[win] | (gaps[win] == g))
        touch = ndimage.binary_dilation(grown, _CROSS) & regions[win]
        touching = np.unique(lab_w[touch])
        if len(touching) < 2:
            continue
        near = ndimage.binary_dilation(grown, _CROSS, iterations=GAP_BAND_PX, mask=free[win]) & regions[win]
        planes = {}
        for a in touching:
            sel = near & (lab_w == a)
            if int(sel.sum()) < MIN_PLANE_PX:
                continue
            p = points[win][sel].astype(np.float64)
            nr = normals[win][sel].astype(np.float64).sum(axis=0)
            norm = np.linalg.norm(nr)
            if not (np.isfinite(norm) and norm > 0) or not np.isfinite(p).all():
                continue
            planes[int(a)] = (p.mean(axis=0), nr / norm)
        keys = sorted(planes)
        for i, a in enumerate(keys):
            ca, na = planes[a]
            for b in keys[i + 1 :]:
                cb, nb = planes[b]
                off = max(abs(float(na @ (cb - ca))), abs(float(nb @ (ca - cb))))
                if float(na @ nb) >= cos_t and off <= jump_m:
                    merges.append((off, a, b))
    if not merges:
        return labels
    return _union(labels, n, sorted(merges), _touching_pairs(labels))


def _touching_pairs(labels: np.ndarray) -> set[tuple[int, int]]:
    """Pairs ``(a, b)``, ``a < b``, of regions with 4-adjacent pixels."""
    out: set[tuple[int, int]] = set()
    for a, b in ((labels[:, :-1], labels[:, 1:]), (labels[:-1], labels[1:])):
        m = (a > 0) & (b > 0) & (a != b)
        if m.any():
            pa, pb = a[m], b[m]
            pairs = np.unique(np.stack([np.minimum(pa, pb), np.maximum(pa, pb)], axis=1), axis=0)
            out.update((int(x), int(y)) for x, y in pairs)
    return out


def _union(labels: np.ndarray, n: int, merges: list[tuple[float, int, int]], forbidden: set[tuple[int, int]]) -> np.ndarray:
    """Apply the merges in order, skipping any that would join two regions of ``forbidden``."""
    members: dict[int, set[int]] = {}
    root = np.arange(n + 1)
    for _, a, b in merges:
        ra, rb = int(root[a]), int(root[b])
        if ra == rb:
            continue
        ma, mb = members.get(ra, {ra}), members.get(rb, {rb})
        if any((min(x, y), max(x, y)) in forbidden for x in ma for y in mb):
            continue
        new, old = min(ra, rb), max(ra, rb)
        merged = ma | mb
        members[new] = merged
        members.pop(old, None)
        root[list(merged)] = new
    if not members:
        return labels
    return root[labels].astype(labels.dtype)
