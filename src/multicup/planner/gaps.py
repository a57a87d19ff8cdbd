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
    gaps, n_gaps = ndimage.label(missing & ~regions & free if cut is not None else missing & ~regions, structure=_SQUARE)
    if n_gaps == 0:
        return labels
    # candidate gaps (a cheap superset): two different regions big enough for a plane within the reach's
    # window of the gap's pixels
    size = 2 * (GAP_REACH_PX + 1) + 1
    big = np.bincount(labels.ravel(), minlength=n + 1) >= MIN_PLANE_PX
    big[0] = False
    lab_big = np.take(np.where(big, np.arange(n + 1), 0).astype(labels.dtype), labels)
    hi = ndimage.maximum_filter(lab_big, size=size)
    lo = ndimage.minimum_filter(np.where(lab_big > 0, lab_big, n + 1), size=size)
    near = (gaps > 0) & (hi > 0)  # gap pixels with a region in the window
    g, g_hi, g_lo = gaps[near], np.zeros(n_gaps + 1, labels.dtype), np.full(n_gaps + 1, n + 1, labels.dtype)
    np.maximum.at(g_hi, g, hi[near])
    np.minimum.at(g_lo, g, lo[near])
    cand = np.flatnonzero((g_lo < g_hi) & (g_lo <= n))
    if len(cand) == 0:
        return labels
    pad = GAP_REACH_PX + GAP_BAND_PX + 2
    boxes = ndimage.find_objects(gaps) if len(cand) > 8 else None
    passable = ~regions & free
    cos_t = np.cos(np.deg2rad(crease_deg))
    merges: list[tuple[float, int, int]] = []
    for g in cand:
        if boxes is not None:
            sl = boxes[g - 1]
            (a0, a1), (b0, b1) = (sl[0].start, sl[0].stop), (sl[1].start, sl[1].stop)
        else:  # few candidates: their boxes alone
            rows, cols = np.nonzero(gaps == g)
            (a0, a1), (b0, b1) = (rows.min(), rows.max() + 1), (cols.min(), cols.max() + 1)
        r0, r1 = max(a0 - pad, 0), min(a1 + pad, labels.shape[0])
        c0, c1 = max(b0 - pad, 0), min(b1 + pad, labels.shape[1])
        win = (slice(r0, r1), slice(c0, c1))
        lab_w = labels[win]
        seed = gaps[win] == g
        grown = _grow4(seed, passable[win] | seed, GAP_REACH_PX)
        touch = _grow4(grown, None, 1) & regions[win]
        touching = np.unique(lab_big[win][touch])
        touching = touching[touching > 0]
        if len(touching) < 2:
            continue
        near = _grow4(grown, free[win] | grown, GAP_BAND_PX) & regions[win]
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


def _grow4(seed: np.ndarray, allowed: np.ndarray | None, steps: int) -> np.ndarray:
    """``seed`` grown by ``steps`` 4-connected steps into the ``allowed`` pixels (everywhere when None):
    (h, w) bool (plain slicing: cheaper than a morphology call per step on the planner's side thread)."""
    g = seed
    for _ in range(steps):
        n = g.copy()
        n[1:] |= g[:-1]
        n[:-1] |= g[1:]
        n[:, 1:] |= g[:, :-1]
        n[:, :-1] |= g[:, 1:]
        g = n if allowed is None else n & allowed
    return g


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
