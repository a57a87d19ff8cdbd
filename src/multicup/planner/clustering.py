"""Clustering of affordable points into per-object regions (paper Sec. 5.8, Fig. 6).

Affordable pixels are grouped into 4-connected image regions that do not cross a depth jump or a
normal crease and, beyond the paper when a boundary map is given, a pixel whose object-boundary
probability exceeds the threshold; beyond the paper too, regions on one plane across a gap of missing
depth merge (:mod:`multicup.planner.gaps`). Each region gets a centre (mean 3-D point) and an
orientation (the long axis of its points in the plane perpendicular to its mean normal). The paper's
label / distance / orientation maps are :attr:`multicup.types.ObjectMap.labels`,
:meth:`~multicup.types.ObjectMap.distance_map` and :attr:`~multicup.types.ObjectMap.axes`.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from multicup.geometry.edges import mark_pairs, neighbour_pairs
from multicup.geometry.transforms import apply_rotation, apply_transform
from multicup.planner.gaps import merge_across_gaps
from multicup.types import ObjectMap

#: The former name of the clustering's result (one object-map type serves clustering and instances).
Clusters = ObjectMap

#: Pixels: how far a boundary-cut pixel left unlabelled by the two growth steps may lie from the region
#: it joins (the nearest); further ones stay without an object.
CUT_FILL_PX = 8.0


#: Pixels around the affordable pixels' bounding box that the regions may grow through.
CLUSTER_MARGIN_PX = 16


def mask_region(mask: np.ndarray, margin_px: int = CLUSTER_MARGIN_PX) -> tuple[int, int, int, int] | None:
    """``(r0, r1, c0, c1)``: the bounding box of ``mask`` grown by ``margin_px`` (clipped to the image),
    or None for an empty mask. Only this region is looked at by :func:`cluster_affordable`."""
    H, W = mask.shape
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if len(rows) == 0:
        return None
    return (max(rows[0] - margin_px, 0), min(rows[-1] + margin_px + 1, H),
            max(cols[0] - margin_px, 0), min(cols[-1] + margin_px + 1, W))


def cluster_affordable(
    mask: np.ndarray,
    cloud_world: np.ndarray,
    normals_world: np.ndarray,
    surface: np.ndarray | None = None,
    *,
    jump_m: float = 0.004,
    crease_deg: float = 25.0,
    margin_px: int = CLUSTER_MARGIN_PX,
    T_world_frame: np.ndarray | None = None,
    cut: np.ndarray | None = None,
    merge_gaps: np.ndarray | None = None,
    fragment_px: np.ndarray | None = None,
    fragment_reach_px: float = 0.0,
    leak_px: float = 0.0,
) -> ObjectMap:
    """Label the affordable pixels by the surface region they lie on.

    Regions are grown over ``surface`` (all valid pixels; default: the affordable ones), so an object's
    face stays one region even where its affordance has holes (a cup rim crossing a missing depth reading
    makes a ring of zero affordance); then every affordable pixel takes its region's label.

    Parameters
    ----------
    mask : (H, W) bool, affordable pixels with valid points and normals
    cloud_world : (H, W, 3) float, metres, world frame
    normals_world : (H, W, 3) float, unit, world frame
    surface : (H, W) bool, optional, the valid pixels regions may grow over
    jump_m : float, metres
        Neighbouring pixels further apart than this (in 3-D) are not connected.
    crease_deg : float, degrees
        Neighbouring pixels whose normals differ by more than this are not connected.
    margin_px : int, pixels around the mask's bounding box that regions may grow through
    T_world_frame : (4, 4) float, optional
        When the cloud and normals are given in another frame (e.g. the camera's), the transform from
        that frame to the world: the regions do not depend on the frame (distances and angles), and the
        centres and axes are mapped to the world frame at the end.
    cut : (H, W) bool, optional, beyond the paper: pixels on an object boundary (the boundary map above
        its threshold). They seed no region, so regions do not connect through them; afterwards they
        join an adjacent region like the depth-jump pixels (two 3x3 growth steps), then the nearest
        region within ``CUT_FILL_PX`` pixels.
    merge_gaps : (H, W) bool, optional, beyond the paper: the pixels without a surface estimate
        (missing depth or normal); regions on one plane across a gap of them merge (:func:`multicup.planner.gaps.merge_across_gaps`, with ``jump_m`` and
        ``crease_deg`` as its tolerances; never across ``cut`` pixels or between regions that touch).

    fragment_px : (H, W) float, optional, beyond the paper: per pixel, the fewest affordable pixels an
        object needs (a fraction of the cup footprint's image area there); smaller regions are fragments
        and join the nearest larger region within ``fragment_reach_px`` (:func:`absorb_fragments`).
    leak_px : float, pixels, beyond the paper, with ``cut``: regions that the cut separates except through
        leaks narrower than twice this are split (:func:`multicup.planner.leaks.split_at_leaks`); 0 = never.

    With neither ``cut`` nor ``merge_gaps`` nor ``fragment_px`` the result is the paper's clustering.

    ``cloud_world`` may instead be just the :func:`mask_region` crop of the cloud, (r1 - r0, c1 - c0, 3)
    (pixels outside it are never read), so that a caller builds the cloud only there.
    """
    H, W = mask.shape
    region = mask_region(mask, margin_px)
    if region is None:
        return ObjectMap(np.full((H, W), -1, np.int32), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64))
    r0, r1, c0, c1 = region
    if cloud_world.shape[:2] == (r1 - r0, c1 - c0) and (r1 - r0, c1 - c0) != (H, W):
        cloud_crop = cloud_world
    else:
        cloud_crop = cloud_world[r0:r1, c0:c1]
    m = mask[r0:r1, c0:c1]
    surf = m if surface is None else (surface[r0:r1, c0:c1] | m)
    cloud_f = cloud_crop.astype(np.float32)
    normals_f = normals_world[r0:r1, c0:c1].astype(np.float32)
    boundary = _region_boundaries(cloud_f, normals_f, surf, jump_m, crease_deg)
    cut_c = None if cut is None else cut[r0:r1, c0:c1] & surf
    core = surf & ~boundary if cut_c is None else surf & ~boundary & ~cut_c
    labels, n = ndimage.label(core)
    if cut_c is not None and leak_px > 0 and n > 0:
        from multicup.planner.leaks import split_at_leaks

        labels, n = split_at_leaks(labels, core, cut_c, leak_px)
    # boundary pixels join an adjacent region (two 3x3 growth steps); the rest stay unlabelled
    for _ in range(2):
        fill = surf & (labels == 0)
        if not fill.any():
            break
        labels = grow_into(labels, fill)
    if cut_c is not None:
        _fill_cut(labels, cut_c)
    if merge_gaps is not None and n > 1:
        labels = merge_across_gaps(labels, merge_gaps[r0:r1, c0:c1], None if cut is None else cut[r0:r1, c0:c1], cloud_f, normals_f,
                                   jump_m=jump_m, crease_deg=crease_deg)
    if fragment_px is not None:
        labels = absorb_fragments(labels, m, fragment_px[r0:r1, c0:c1], fragment_reach_px)
    lab_m = np.where(m, labels, 0)
    used = np.unique(lab_m[lab_m > 0])
    remap = np.zeros(n + 1, np.int32) - 1
    remap[used] = np.arange(len(used), dtype=np.int32)
    label_map = np.full((H, W), -1, np.int32)
    label_map[r0:r1, c0:c1] = np.where(lab_m > 0, remap[lab_m], -1)
    return object_statistics(label_map, region, cloud_crop, normals_world[r0:r1, c0:c1], T_world_frame)



def _region_boundaries(cloud_f: np.ndarray, normals_f: np.ndarray, surf: np.ndarray, jump_m: float,
                       crease_deg: float) -> np.ndarray:
    """(h, w) bool: the pixels on a depth jump (3-D distance above ``jump_m``) or a crease (normals more
    than ``crease_deg`` apart) to a 4-neighbour, both on the surface ``surf``."""
    h, w = surf.shape
    cos_t = np.cos(np.deg2rad(crease_deg))
    boundary = np.zeros((h, w), bool)
    for _, a, b in neighbour_pairs((h, w)):
        pa, pb = cloud_f[a], cloud_f[b]
        na, nb = normals_f[a], normals_f[b]
        both = surf[a] & surf[b]
        with np.errstate(invalid="ignore"):
            diff = pa - pb
            gap = (diff[..., 0] ** 2 + diff[..., 1] ** 2 + diff[..., 2] ** 2) > jump_m**2
            crease = (na[..., 0] * nb[..., 0] + na[..., 1] * nb[..., 1] + na[..., 2] * nb[..., 2]) < cos_t
        mark_pairs(boundary, both & (gap | crease), a, b)
    return boundary

def absorb_fragments(labels: np.ndarray, mask: np.ndarray, need_px: np.ndarray, reach_px: float) -> np.ndarray:
    """Regions with too few affordable pixels are fragments: they join the nearest object region.

    A region whose affordable pixels number fewer than the mean of ``need_px`` over them is a
    fragment (a speck of a face that sensor noise cut off: too small to seat a cup on its own). Each of
    its affordable pixels takes the label of the nearest affordable pixel of a larger region if that lies
    within ``reach_px``, else 0 (no object). Larger regions are unchanged; so is everything when no
    region is larger.

    Parameters
    ----------
    labels : (h, w) int, region labels over the surface, 0 = none
    mask : (h, w) bool, the affordable pixels
    need_px : (h, w) float, pixels an object needs at each pixel
    reach_px : float, pixels

    Returns
    -------
    (h, w) int labels (a new array when anything changed).

    Examples
    --------
    >>> lab = np.zeros((5, 12), int); lab[:, :8] = 1; lab[2, 9] = 2; lab[2, 11] = 3
    >>> out = absorb_fragments(lab, lab > 0, np.full(lab.shape, 3.0), reach_px=2.0)
    >>> int(out[2, 9]), int(out[2, 11])   # the speck 2 px from region 1 joins it; the one 4 px away: none
    (1, 0)
    """
    lab_m = np.where(mask, labels, 0)
    n = int(lab_m.max())
    if n < 2:
        return labels
    flat = lab_m.ravel()
    counts = np.bincount(flat, minlength=n + 1)
    need = np.bincount(flat, weights=np.asarray(need_px, np.float64).ravel(), minlength=n + 1) / np.maximum(counts, 1)
    small = (counts < need) & (counts > 0)
    small[0] = False
    if not small.any():
        return labels
    frag = small[lab_m]
    keep = (lab_m > 0) & ~frag
    if not keep.any():
        return labels
    # the nearest object pixel within reach lies in the fragments' bounding box grown by the reach
    rows, cols = np.nonzero(frag)
    g = int(np.ceil(reach_px)) + 1
    r0, r1 = max(rows.min() - g, 0), min(rows.max() + g + 1, lab_m.shape[0])
    c0, c1 = max(cols.min() - g, 0), min(cols.max() + g + 1, lab_m.shape[1])
    dist, (ri, ci) = ndimage.distance_transform_edt(~keep[r0:r1, c0:c1], return_indices=True)
    out = labels.copy()
    f = frag[r0:r1, c0:c1]
    take = f & (dist <= reach_px)
    win = out[r0:r1, c0:c1]
    win[take] = labels[r0:r1, c0:c1][ri[take], ci[take]]
    win[f & ~take] = 0
    return out


def grow_into(labels: np.ndarray, fill: np.ndarray) -> np.ndarray:
    """One 3x3 growth step: every ``fill`` pixel of ``labels`` (h, w) int takes the largest label of its 3x3
    neighbourhood (clipped at the border), read before the step; the other pixels keep theirs. A new
    array, computed at the ``fill`` pixels only; equal to :func:`grow_reference` (a whole-image maximum
    filter)."""
    out = labels.copy()
    r, c = np.nonzero(fill)
    if len(r) == 0:
        return out
    h, w = labels.shape
    m = labels[r, c]
    for dr in (-1, 0, 1):
        rr = np.clip(r + dr, 0, h - 1)
        for dc in (-1, 0, 1):
            if dr or dc:  # (a clipped neighbour is a pixel of the clipped window: the same maximum)
                np.maximum(m, labels[rr, np.clip(c + dc, 0, w - 1)], out=m)
    out[r, c] = m
    return out


def grow_reference(labels: np.ndarray, fill: np.ndarray) -> np.ndarray:
    """The first form of :func:`grow_into` (``maximum_filter`` over the whole image), the tests' reference."""
    out = labels.copy()
    out[fill] = ndimage.maximum_filter(labels, size=3)[fill]
    return out


def _fill_cut(labels: np.ndarray, cut: np.ndarray) -> None:
    """Give the boundary-cut pixels that the growth steps left unlabelled the label of the nearest
    labelled pixel within ``CUT_FILL_PX`` (in place; (h, w) int labels, 0 = none)."""
    left = cut & (labels == 0)
    if not left.any() or not (labels > 0).any():
        return
    # the nearest labelled pixel within reach lies in the left pixels' bounding box grown by the reach
    rows, cols = np.nonzero(left)
    g = int(np.ceil(CUT_FILL_PX)) + 1
    r0, r1 = max(rows.min() - g, 0), min(rows.max() + g + 1, labels.shape[0])
    c0, c1 = max(cols.min() - g, 0), min(cols.max() + g + 1, labels.shape[1])
    win = labels[r0:r1, c0:c1]
    if not (win > 0).any():
        return
    dist, (iv, iu) = ndimage.distance_transform_edt(win == 0, return_indices=True)
    take = left[r0:r1, c0:c1] & (dist <= CUT_FILL_PX)
    win[take] = win[iv[take], iu[take]]


def object_statistics(label_map: np.ndarray, region: tuple[int, int, int, int], cloud_crop: np.ndarray,
                      normals_crop: np.ndarray, T_world_frame: np.ndarray | None = None,
                      *, source: str = "clustering", instance_ids: np.ndarray | None = None) -> ObjectMap:
    """The :class:`ObjectMap` of a label map: each object's centre, long axis and size.

    Parameters
    ----------
    label_map : (H, W) int32, object index ``0 .. L-1`` per pixel, -1 = none; labels only in ``region``
    region : (r0, r1, c0, c1), the crop that holds every label
    cloud_crop, normals_crop : (r1 - r0, c1 - c0, 3) float, metres / unit, the points and normals of the
        crop, in the frame of ``T_world_frame`` (world when None)
    T_world_frame : (4, 4) float, optional, maps centres and axes to the world frame
    source, instance_ids : as :class:`ObjectMap`
    """
    r0, r1, c0, c1 = region
    L = int(label_map.max()) + 1 if label_map.size else 0
    crop = label_map[r0:r1, c0:c1]
    sel = crop >= 0
    lab = crop[sel]
    # one contiguous array per coordinate (boolean indexing of the (h, w, 3) crops is several times slower)
    pts = [np.asarray(cloud_crop[..., c][sel], np.float64) for c in range(3)]
    nrm = [normals_crop[..., c][sel] for c in range(3)]
    sizes = np.bincount(lab, minlength=L)
    # (float64 throughout: numpy's bincount of no pixels is an int64 array)
    centres = np.stack([np.bincount(lab, weights=pts[c], minlength=L) for c in range(3)], axis=1).astype(np.float64)
    centres /= np.maximum(sizes, 1)[:, None]
    mean_n = np.stack([np.bincount(lab, weights=nrm[c], minlength=L) for c in range(3)], axis=1).astype(np.float64)
    mean_n /= np.maximum(np.linalg.norm(mean_n, axis=1, keepdims=True), 1e-12)
    rel = [pts[c] - centres[lab, c] for c in range(3)]
    cov = np.zeros((L, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            cov[:, i, j] = cov[:, j, i] = np.bincount(lab, weights=rel[i] * rel[j], minlength=L)
    # project onto the plane perpendicular to the mean normal, then take the principal direction
    Pn = np.eye(3)[None] - mean_n[:, :, None] * mean_n[:, None, :]
    cov_t = Pn @ cov @ Pn
    _, vecs = np.linalg.eigh(cov_t) if L else (None, np.zeros((0, 3, 3)))
    axes = vecs[:, :, -1] if L else np.zeros((0, 3))
    if T_world_frame is not None:
        centres = apply_transform(T_world_frame, centres)
        axes = apply_rotation(T_world_frame, axes)
    return ObjectMap(label_map, centres, axes, sizes.astype(np.int64), source, instance_ids)


def voxel_labels(point_labels: np.ndarray, voxel_ids: np.ndarray, n_voxels: int) -> np.ndarray:
    """Majority cluster label of the points in each occupied voxel: (P_occ,) int64 (-1 if none).

    Parameters
    ----------
    point_labels : (P,) int, label of each affordable point
    voxel_ids : (P,) int, occupied-voxel id of each point (-1 if its voxel is not occupied)
    n_voxels : int
    """
    ok = (voxel_ids >= 0) & (point_labels >= 0)
    if not ok.any():
        return np.full(n_voxels, -1, np.int64)
    L = int(point_labels[ok].max()) + 1
    key = voxel_ids[ok] * L + point_labels[ok]
    counts = np.bincount(key, minlength=n_voxels * L).reshape(n_voxels, L)
    lab = counts.argmax(axis=1)
    lab[counts.max(axis=1) == 0] = -1
    return lab.astype(np.int64)
