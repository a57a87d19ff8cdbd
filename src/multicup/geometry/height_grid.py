"""Tools on a coarse grid of a depth image, for finding surfaces (:mod:`multicup.geometry.surroundings`).

The grid's cells are g x g pixel blocks (:func:`grid_cloud`: each cell the mean of its readings, its point
and normal in the camera frame). On it: the dominant up direction (:func:`up_direction`), heights along
it and their flat levels (:func:`flat_levels`), basins of the height map (:func:`fill_basins`), components and
their extents (:func:`component_at`, :func:`hull_mask`), plane fits (:func:`fit_level_plane`) and the
noise clearance above a plane (:func:`noise_clearance`); and the way back to the image's pixels
(:func:`expand`, :func:`heights_full`, :func:`bbox_px`). Pure functions.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, minimum_spanning_tree

from multicup.geometry.camera import Intrinsics
from multicup.geometry.planes import least_squares_plane

#: height bins of the level search (metres) and the tolerance of a level (metres, plus sensor noise)
LEVEL_BIN_M = 0.004
LEVEL_TOL_M = 0.004
#: a fitted support plane tilts at most this far from up (degrees); beyond, the level is taken along up
MAX_PLANE_TILT_DEG = 3.0
#: Grid cells of missing depth a support's pieces may be apart and still be one support (either side).
BRIDGE_CELLS = 3


def up_direction(normals: np.ndarray) -> np.ndarray:
    """The dominant camera-facing direction of unit normals (P, 3), camera frame -> (3,) unit.

    Starts from the viewing axis (``-z``) and takes the mean of the normals within 40, then 25, then 15
    degrees of the estimate: the largest flat surface wins, whatever the tilt (up to about 35 degrees)."""
    v = np.array([0.0, 0.0, -1.0])
    for deg in (40.0, 25.0, 15.0):
        sel = normals @ v > np.cos(np.radians(deg))
        if sel.sum() < 10:
            break
        m = normals[sel].mean(axis=0)
        v = m / np.linalg.norm(m)
    return v


def fill_basins(height: np.ndarray) -> np.ndarray:
    """Fill every basin of a height map (H, W) up to its spill level (grayscale reconstruction by erosion
    from the border, 8-connected): ``filled >= height``, equal on the border and wherever water would
    drain.

    The spill level of a cell is the lowest, over the 8-connected paths from it to the border, of the
    highest cell on the path (a minimax path), and minimax paths run along a minimum spanning tree: of
    the grid graph whose edges weigh the higher of their two cells, plus a root joined to every border
    cell by that cell's height. The tree is scipy's (Kruskal), the maxima toward the root are taken by
    pointer jumping; only comparisons of the heights are made, so the result equals the iterated erosions
    of :func:`fill_basins_reference` exactly (the tests hold it to them), in ``O(N log N)``.
    """
    h = np.ascontiguousarray(height, np.float64)
    if h.size and not np.isfinite(h).all():
        raise ValueError("fill_basins needs a finite height map")
    H, W = h.shape
    if H <= 2 or W <= 2:
        return h.copy()
    n = H * W
    idx = np.arange(n).reshape(H, W)
    a, b = [], []
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):  # each 8-neighbour pair once
        c0, c1 = max(0, -dc), W - max(0, dc)
        a.append(idx[:H - dr, c0:c1].ravel())
        b.append(idx[dr:, c0 + dc:c1 + dc].ravel())
    border = np.concatenate([idx[0], idx[-1], idx[1:-1, 0], idx[1:-1, -1]])
    flat = h.ravel()
    a, b = np.concatenate(a), np.concatenate(b)
    w = np.concatenate([np.maximum(flat[a], flat[b]), flat[border]])
    a, b = np.concatenate([a, np.full(len(border), n)]), np.concatenate([b, border])
    # the tree by the weights' ranks (1, 2, ...: a sparse graph has no zero-weight edges, and ranks keep
    # every comparison of the heights exact)
    levels, rank = np.unique(w, return_inverse=True)
    tree = minimum_spanning_tree(coo_matrix((rank + 1.0, (a, b)), shape=(n + 1, n + 1))).tocoo()
    sym = coo_matrix((tree.data, (tree.row, tree.col)), shape=tree.shape)
    order, parent = breadth_first_order((sym + sym.T).tocsr(), n, directed=False, return_predecessors=True)
    # each node's edge to its parent: the highest level met so far on its way to the root
    up = np.zeros(n + 1)
    child_is_col = parent[tree.col] == tree.row
    up[tree.col[child_is_col]] = tree.data[child_is_col]
    up[tree.row[~child_is_col]] = tree.data[~child_is_col]
    jump = np.full(n + 1, n)
    jump[order[1:]] = parent[order[1:]]
    while True:  # pointer jumping: up[v] becomes the maximum over the whole path to the root
        np.maximum(up, up[jump], out=up)
        nxt = jump[jump]
        if np.array_equal(nxt, jump):
            break
        jump = nxt
    spill = levels[up[:n].astype(np.int64) - 1]
    return np.maximum(flat, spill).reshape(H, W)


def fill_basins_reference(height: np.ndarray) -> np.ndarray:
    """The first form of :func:`fill_basins` (iterated 3x3 erosions until nothing changes), the reference
    that the tests hold the spanning-tree form to."""
    h = np.asarray(height, np.float64)
    marker = np.full_like(h, h.max())
    marker[0], marker[-1], marker[:, 0], marker[:, -1] = h[0], h[-1], h[:, 0], h[:, -1]
    foot = np.ones((3, 3), bool)
    for _ in range(4 * max(h.shape)):
        prev = marker
        for _ in range(8):
            marker = np.maximum(h, ndimage.grey_erosion(marker, footprint=foot, mode="nearest"))
        if np.array_equal(marker, prev):
            break
    return marker


def grid_cloud(depth: np.ndarray, intr: Intrinsics, g: int, max_range_m: float):
    """Points (h, w, 3) of the g x g cells (the mean depth of each cell at its centre; NaN where invalid),
    their normals (NaN where not defined) and the validity mask."""
    # each cell the mean of its valid readings (valid when at least half are): the sensor's noise averaged
    s_, n_ = cell_sums(depth, g, max_range_m)
    return _grid_points(s_, n_, intr, g)


def cell_sums(depth: np.ndarray, g: int, max_range_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Per g x g cell of a depth image (H, W) float metres: the sum of its valid readings (finite, > 0, below
    ``max_range_m``) and their count, both (ceil(H / g), ceil(W / g)) float64. The readings are summed in
    their own precision's array and accumulated in float64 (equal to :func:`cell_sums_reference` to
    rounding; the counts exactly)."""
    H, W = depth.shape
    h, w = -(-H // g), -(-W // g)
    ok = (depth > 0) & (depth < max_range_m)  # (False for NaN)
    z = np.where(ok, depth, depth.dtype.type(0))
    if (H, W) != (h * g, w * g):
        z = np.pad(z, ((0, h * g - H), (0, w * g - W)))
        ok = np.pad(ok, ((0, h * g - H), (0, w * g - W)))
    return (z.reshape(h, g, w, g).sum(axis=(1, 3), dtype=np.float64),
            ok.reshape(h, g, w, g).sum(axis=(1, 3), dtype=np.float64))


def cell_sums_reference(depth: np.ndarray, g: int, max_range_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The first form of :func:`cell_sums` (a padded float64 copy of the image), the tests' reference."""
    H, W = depth.shape
    h, w = -(-H // g), -(-W // g)
    ok = np.isfinite(depth) & (depth > 0) & (depth < max_range_m)
    pad = np.zeros((h * g, w * g), np.float64)
    cnt = np.zeros((h * g, w * g), np.float64)
    pad[:H, :W] = np.where(ok, depth, 0.0)
    cnt[:H, :W] = ok
    return pad.reshape(h, g, w, g).sum(axis=(1, 3)), cnt.reshape(h, g, w, g).sum(axis=(1, 3))


def _grid_points(s_: np.ndarray, n_: np.ndarray, intr: Intrinsics, g: int):
    h, w = s_.shape
    valid = n_ >= 0.5 * g * g
    z = np.where(valid, s_ / np.maximum(n_, 1), np.nan)
    v, u = np.mgrid[0:h, 0:w] * g + (g - 1) / 2.0
    P = np.stack([(u - intr.cx) * z / intr.fx, (v - intr.cy) * z / intr.fy, z], axis=-1)
    du = np.full_like(P, np.nan)
    dv = np.full_like(P, np.nan)
    du[:, 1:-1] = P[:, 2:] - P[:, :-2]
    dv[1:-1] = P[2:] - P[:-2]
    n = np.cross(du, dv)
    with np.errstate(invalid="ignore", divide="ignore"):
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        # across a depth jump the cross product is a wall between foreground and background: not a surface
        pitch = 2.0 * g * z / intr.fx
        jump = np.fmax(np.abs(du[..., 2]), np.abs(dv[..., 2])) > 6.0 * pitch
    n[jump] = np.nan
    flip = np.sum(n * P, axis=-1) > 0
    n[flip] *= -1.0
    return P, n, valid


def flat_levels(h: np.ndarray, weight: np.ndarray, min_weight: float) -> list[float]:
    """Heights (metres) of the flat levels: the peaks of the area-weighted height histogram that hold at
    least ``min_weight`` within one tolerance, lowest first."""
    if h.size == 0:
        return []
    lo, hi = float(h.min()), float(h.max())
    nb = int((hi - lo) / LEVEL_BIN_M) + 3
    hist = np.bincount(((h - lo) / LEVEL_BIN_M).astype(int) + 1, weights=weight, minlength=nb)
    win = np.convolve(hist, np.ones(3), mode="same")
    cand = [i for i in range(1, nb - 1) if win[i] >= min_weight and win[i] >= win[i - 1] and win[i] >= win[i + 1]]
    peaks: list[int] = []
    for i in sorted(cand, key=lambda i: -win[i]):  # the strongest of peaks within two bins (plateaus too)
        if all(abs(i - j) > 2 for j in peaks):
            peaks.append(i)
    peaks.sort()
    out = []
    for i in peaks:
        c = lo + (i - 0.5) * LEVEL_BIN_M
        near = np.abs(h - c) < 1.5 * LEVEL_BIN_M
        out.append(float(np.median(h[near])) if near.any() else c)
    return out


def hull_mask(mask: np.ndarray) -> np.ndarray:
    """The convex hull of a mask's pixels (H, W) bool -> (H, W) bool (empty in, empty out)."""
    rr, cc = np.nonzero(mask)
    out = np.zeros(mask.shape, bool)
    if rr.size < 3 or np.ptp(rr) == 0 or np.ptp(cc) == 0:
        out[rr, cc] = True
        return out
    from scipy.spatial import ConvexHull

    pts = np.column_stack([rr, cc]).astype(np.float64)
    eq = ConvexHull(pts).equations  # (F, 3): a . x + b <= 0 inside
    r0, r1, c0, c1 = rr.min(), rr.max() + 1, cc.min(), cc.max() + 1
    gr, gc = np.mgrid[r0:r1, c0:c1]
    inside = np.all(gr[..., None] * eq[:, 0] + gc[..., None] * eq[:, 1] + eq[:, 2] <= 0.5, axis=-1)
    out[r0:r1, c0:c1] = inside
    return out


def component_at(mask: np.ndarray, rc: tuple[int, int], area: np.ndarray, min_area: float, *, hull: bool = False,
                  bridge: np.ndarray | None = None):
    """The component of ``mask`` whose extent holds pixel ``rc`` (else the nearest one within a quarter of
    the image), with its extent, if its area is at least ``min_area``; else None. The extent is the
    component with its holes filled, or with ``hull`` its convex hull (a support whose outline objects
    break still holds them). Cells of ``bridge`` within :data:`BRIDGE_CELLS` of the mask connect its
    pieces without joining them (a band of missing depth across a table does not split it)."""
    link = mask
    if bridge is not None:
        link = mask | (bridge & ndimage.binary_dilation(mask, iterations=BRIDGE_CELLS))
    lab, n = ndimage.label(link, structure=np.ones((3, 3)))
    lab = np.where(mask, lab, 0)
    if n == 0:
        return None
    sizes = ndimage.sum(area, lab, index=np.arange(1, n + 1))
    ok = np.flatnonzero(sizes >= min_area) + 1
    if ok.size == 0:
        return None
    r, c = rc
    best, best_d = None, 0.25 * np.hypot(*mask.shape)
    for k in ok:
        comp = lab == k
        ext = hull_mask(comp) if hull else ndimage.binary_fill_holes(comp)
        if ext[r, c]:
            return comp, ext
        rr, cc = np.nonzero(ext)
        dist = float(np.min(np.hypot(rr - r, cc - c)))
        if dist < best_d:
            best, best_d = (comp, ext), dist
    return best


def heights_full(depth, intr: Intrinsics, up: np.ndarray, max_range_m: float) -> np.ndarray:
    """Heights ``up . p`` of every pixel (H, W) float32 (NaN where invalid)."""
    H, W = depth.shape
    z = np.where(np.isfinite(depth) & (depth > 0) & (depth < max_range_m), depth, np.nan).astype(np.float32)
    u = ((np.arange(W, dtype=np.float32) - intr.cx) / intr.fx * up[0]).astype(np.float32)
    v = ((np.arange(H, dtype=np.float32) - intr.cy) / intr.fy * up[1]).astype(np.float32)
    return z * (u[None, :] + v[:, None] + np.float32(up[2]))


def expand(mask: np.ndarray, g: int, shape: tuple[int, int]) -> np.ndarray:
    """A grid mask repeated over its g x g blocks, cut to ``shape``."""
    return np.repeat(np.repeat(mask, g, axis=0), g, axis=1)[:shape[0], :shape[1]]


def bbox_px(mask: np.ndarray, g: int, shape) -> tuple[int, int, int, int] | None:
    rr, cc = np.nonzero(mask)
    if rr.size == 0:
        return None
    return (int(cc.min() * g), int(rr.min() * g), int(min(cc.max() * g + g - 1, shape[1] - 1)),
            int(min(rr.max() * g + g - 1, shape[0] - 1)))


def noise_clearance(hp: np.ndarray, mask: np.ndarray, clearance_m: float) -> float:
    """The height above a fitted plane that clears its sensor noise (metres): at least ``clearance_m``,
    else three robust standard deviations (1.4826 MAD) of the plane's points within 15 mm of it."""
    r = hp[mask & (np.abs(hp) < 0.015)]
    if r.size < 20:
        return clearance_m
    return max(clearance_m, 3.0 * 1.4826 * float(np.median(np.abs(r - np.median(r)))))


def fit_level_plane(P: np.ndarray, mask: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane through the grid points of ``mask``, twice, the second time without the points
    farther than ``LEVEL_TOL_M`` from the first: (normal (3,) unit toward ``up``, offset) with
    ``normal . p = offset`` on the plane."""
    pts = P[mask]
    keep = np.ones(len(pts), bool)
    nrm, off = up, float(np.median(pts @ up))
    for _ in range(2):
        c, nrm = least_squares_plane(pts[keep])
        nrm = nrm if nrm @ up > 0 else -nrm
        off = float(nrm @ c)
        if nrm @ up < np.cos(np.radians(MAX_PLANE_TILT_DEG)):  # pieces of several levels: keep up
            nrm, off = up, float(np.median(pts @ up))
            break
        keep = np.abs(pts @ nrm - off) < LEVEL_TOL_M
        if keep.sum() < 10:
            break
    return nrm, off


def outside_fraction(lab: np.ndarray, n: int, area: np.ndarray, extent: np.ndarray) -> np.ndarray:
    """(n + 1,) the share of each label's area outside ``extent`` (index 0: the background, 0)."""
    total = np.bincount(lab.ravel(), weights=area.ravel(), minlength=n + 1)
    out = np.bincount(lab[~extent].ravel(), weights=area[~extent].ravel(), minlength=n + 1)
    frac = out / np.maximum(total, 1e-12)
    frac[0] = 0.0
    return frac
