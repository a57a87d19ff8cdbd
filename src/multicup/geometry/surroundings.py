"""The scene's surroundings from depth alone: the support surface, a container's walls and rim, and what
may be picked.

A frame of a real cell shows more than the objects: the table or tote floor they lie on, the tote's walls
and rim, neighbouring totes, the floor metres below, robot parts. None of it is an object. This module
finds, from the depth image alone (no mask, no limits), the region where objects may be picked
(:attr:`Surroundings.keep`):

1. **Up.** The dominant direction of the camera-facing surface normals (:func:`multicup.geometry.height_grid.up_direction`): the table
   or floor normal, whatever the camera's tilt. Heights are measured along it (``h = up . p``, camera frame,
   larger = nearer the camera along up).
2. **A container** is a *basin* of the height map: a region enclosed by higher ground (the rim), found by
   filling the height map from the image border (grayscale reconstruction by erosion,
   :func:`multicup.geometry.height_grid.fill_basins`). The basin deeper than ``MIN_BASIN_DEPTH_M`` and larger than
   ``MIN_CONTAINER_AREA_M2`` that holds the principal point (the camera looks at its workspace), else the
   one nearest to it, is the container. Its walls are the steep pixels connected to its outline through
   steep pixels; its rim lies outside the basin. A container cut by the image border drains to the border
   and is not one (a neighbouring tote at the edge of the view).
3. **The floor** of a container is its lowest flat level with a minimum of pixels. A flat piece of that
   level is a *floor piece* unless the ground around it is mostly lower (seams between flush boxes seen
   as dips): then it is the top of an object layer, and a tote packed so full that its floor is hidden
   keeps its box tops. A level whose seams the sensor does not resolve at all reads as a bare floor.
4. **Without a container, the support** is a flat level of at least ``MIN_SUPPORT_AREA_M2`` whose extent
   (the convex hull of its cells; bands of missing depth up to ``BRIDGE_CELLS`` wide do not split it)
   holds the principal point: the nearest such level that has things standing on it (a seat on the
   floor, objects on the seat), else the farthest. What rises from beyond the support's extent (a robot's
   base, a fixture, a chair back) is not an object; a part mostly beyond it is first split at height
   jumps of ``JUMP_M``, and its pieces that lie mostly within the extent (an object touching a robot's
   base in the image) are kept.

Where neither is found, the kind is ``"none"`` and every pixel is kept. The region is found on a coarse
grid (about ``GRID_WIDTH`` columns, :mod:`multicup.geometry.height_grid`); the height rule
(``h > floor + clearance``) is applied at the full resolution. Pure functions; deterministic.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy import ndimage

from multicup.geometry.camera import Intrinsics
from multicup.geometry.height_grid import (
    LEVEL_TOL_M,
    bbox_px,
    component_at,
    expand,
    fill_basins,
    fit_level_plane,
    flat_levels,
    grid_cloud,
    heights_full,
    noise_clearance,
    outside_fraction,
    up_direction,
)

__all__ = ["Surroundings", "detect_surroundings"]

#: columns of the coarse grid the regions are found on
GRID_WIDTH = 160
#: notches in a rim narrower than this (handles, slots, shadows) are closed before the basins are filled
#: (metres)
RIM_GAP_M = 0.03
#: a basin shallower than this is a gap between objects, not a container (metres)
MIN_BASIN_DEPTH_M = 0.03
#: a container's interior is at least this large (square metres; a 0.2 x 0.2 m tray)
MIN_CONTAINER_AREA_M2 = 0.04
#: a support's extent (its convex hull) is at least this large (square metres): larger than the box tops it
#: carries; a fifth of it must be seen
MIN_SUPPORT_AREA_M2 = 0.05
#: a container's walls are seen within this distance of its outline (metres)
WALL_BAND_M = 0.08
#: a surface is flat (faces up) within this angle of up (degrees); steep beyond ``STEEP_DEG``
FLAT_DEG = 20.0
STEEP_DEG = 50.0
#: kept patches smaller than this are sensor noise or wall slivers, not objects (square metres: 2 x 2 cm)
MIN_OBJECT_AREA_M2 = 0.0004
#: A height step (metres) between neighbouring raised cells that separates two parts (an object and a
#: robot's base it touches in the image).
JUMP_M = 0.03


@dataclass(frozen=True)
class Surroundings:
    """What the depth shows around the objects, and the pixels where objects may be picked.

    Attributes
    ----------
    kind : "container" | "support" | "none"
    keep : (H, W) bool, at the depth's resolution: pixels that may be picked (valid depth, inside the
        container and off its walls and floor, or above the support and within its extent; all True for
        ``"none"``)
    up_cam : (3,) float64, unit, camera frame: the support's normal, pointing toward the camera side
    floor_height_m : float or None, metres: the support's (or container floor's) height ``up . p``; points
        with ``up . p > floor_height_m + clearance`` lie above it. None where no floor was seen.
    floor_is_objects : bool, a container's lowest level was read as the tops of an object layer
    region_px : (u0, v0, u1, v1) int or None: the container's interior or the support's extent, input pixels
    area_m2 : float, the area of that region (square metres, approximate)
    rim_height_m : float or None, metres above the floor (containers with a floor)
    clearance_m : float or None, metres: how far above the floor a pixel must lie to be kept (the given
        clearance, or three robust standard deviations of the floor's own noise where that is larger)
    """

    kind: Literal["container", "support", "none"]
    keep: np.ndarray
    up_cam: np.ndarray
    floor_height_m: float | None = None
    floor_is_objects: bool = False
    region_px: tuple[int, int, int, int] | None = None
    area_m2: float = 0.0
    rim_height_m: float | None = None
    clearance_m: float | None = None

    def summary(self, T_world_camera: np.ndarray) -> dict:
        """``plan.json``'s ``surroundings`` entry: the kind, the plane in the world frame
        (``normal . x = offset``), the region and what fraction of the image is kept."""
        R, t = np.asarray(T_world_camera, float)[:3, :3], np.asarray(T_world_camera, float)[:3, 3]
        n_w = R @ self.up_cam
        plane = None
        if self.floor_height_m is not None:
            plane = {"normal": [float(x) for x in n_w], "offset_m": float(self.floor_height_m + n_w @ t)}
        return {"kind": self.kind, "support_plane_world": plane, "floor_is_objects": bool(self.floor_is_objects),
                "region_px": None if self.region_px is None else [int(x) for x in self.region_px],
                "area_m2": round(float(self.area_m2), 4),
                "rim_height_m": None if self.rim_height_m is None else round(float(self.rim_height_m), 4),
                "clearance_m": None if self.clearance_m is None else round(float(self.clearance_m), 4),
                "kept_fraction": round(float(self.keep.mean()), 4) if self.keep.size else 0.0}


def detect_surroundings(depth: np.ndarray, intrinsics: Intrinsics, *, clearance_m: float = 0.005,
                        max_range_m: float = 5.0) -> Surroundings:
    """Find the support, a container and the pixels where objects may be picked (module docstring).

    Parameters
    ----------
    depth : (H, W) float, metres, 0 or NaN = invalid (already validated)
    intrinsics : Intrinsics of the depth image
    clearance_m : float, metres; a pixel must lie this far above the floor or support to be picked
    max_range_m : float, metres; readings beyond are ignored (a RealSense's 65.535 m "no data")

    Returns
    -------
    Surroundings (``keep`` at the depth's resolution)
    """
    H, W = depth.shape
    g = max(1, int(round(W / GRID_WIDTH)))
    P, n, valid = grid_cloud(depth, intrinsics, g, max_range_m)
    hn = np.isfinite(n[..., 0])
    everything = np.isfinite(depth) & (depth > 0) & (depth < max_range_m)
    if hn.sum() < 50:
        return Surroundings("none", everything, np.array([0.0, 0.0, -1.0]))
    up = up_direction(n[hn])
    h = np.where(valid, np.nan_to_num(P) @ up, np.nan)
    cos_up = np.where(hn, n @ up, -1.0)
    flat = hn & (cos_up > np.cos(np.radians(FLAT_DEG)))
    steep = valid & hn & (cos_up < np.cos(np.radians(STEEP_DEG)))
    # the area of each cell's surface patch (square metres), as if it faced up: the pixel's footprint at its
    # depth over the cosine between the viewing ray and up
    z = np.where(valid, P[..., 2], 0.0)
    ray_cos = np.abs(np.nan_to_num(P) @ up) / np.maximum(np.linalg.norm(np.nan_to_num(P), axis=-1), 1e-9)
    area = (z * g) ** 2 / (intrinsics.fx * intrinsics.fy) / np.clip(ray_cos, 0.3, 1.0)
    area = np.where(valid, area, 0.0)
    rc = (int(np.clip(round(intrinsics.cy / g), 0, h.shape[0] - 1)),
          int(np.clip(round(intrinsics.cx / g), 0, h.shape[1] - 1)))
    # invalid pixels take their nearest valid height, so that shadows neither drain nor fill a basin
    idx = ndimage.distance_transform_edt(~valid, return_distances=False, return_indices=True)
    hf = h[tuple(idx)]
    cell_m = float(np.median(z[valid])) * g / intrinsics.fx
    close = int(round(RIM_GAP_M / cell_m)) | 1
    rims = ndimage.grey_closing(hf, size=(close, close)) if close > 1 else hf.copy()
    # (the border keeps its own heights: a tote cut by the border still drains there)
    rims[0], rims[-1], rims[:, 0], rims[:, -1] = hf[0], hf[-1], hf[:, 0], hf[:, -1]
    basin = fill_basins(rims) - hf > MIN_BASIN_DEPTH_M
    found = component_at(basin, rc, area, MIN_CONTAINER_AREA_M2)
    if found is not None:
        return _without_specks(_container(found[1], P, n, h, flat, steep, valid, area, depth, intrinsics, everything, up, g, (H, W),
                          clearance_m, max_range_m), g, area)
    return _without_specks(_support(P, n, h, flat, valid, area, rc, depth, intrinsics, everything, up, g, (H, W),
                                    clearance_m, max_range_m), g, area)


def _without_specks(s: Surroundings, g: int, area: np.ndarray) -> Surroundings:
    """``s`` without the kept patches smaller than ``MIN_OBJECT_AREA_M2`` (found on the g x g cells)."""
    if s.kind == "none":
        return s
    H, W = s.keep.shape
    h, w = area.shape
    keep = s.keep if (H, W) == (h * g, w * g) else np.pad(s.keep, ((0, h * g - H), (0, w * g - W)))
    # a cell is kept when more than a quarter of its g x g pixels are (counted exactly, in integers)
    cells = 4 * keep.reshape(h, g, w, g).sum(axis=3, dtype=np.int32).sum(axis=1) > g * g
    lab, n = ndimage.label(cells, structure=np.ones((3, 3)))
    if n == 0:
        return s
    sizes = ndimage.sum(area, lab, index=np.arange(1, n + 1))
    small = np.concatenate([[False], sizes < MIN_OBJECT_AREA_M2])
    drop = expand(small[lab], g, (H, W))
    return dataclasses.replace(s, keep=s.keep & ~drop)


def _container(R, P, n, h, flat, steep, valid, area, depth, intr, everything, up, g, shape, clearance_m,
               max_range_m) -> Surroundings:
    """The container case: interior ``R`` (grid), its walls, its floor or the top of an object layer."""
    edge = R & ndimage.binary_dilation(~R, structure=np.ones((3, 3)))
    # walls: steep cells joined to the outline through steep cells, within a band along it (seams between
    # flush boxes are steep too, and would otherwise join the walls)
    cell_m = float(np.sqrt(np.median(area[R & valid]))) if (R & valid).any() else 1.0
    band = ndimage.distance_transform_edt(R) * cell_m <= WALL_BAND_M
    walls = ndimage.binary_propagation(edge & steep, mask=steep & R & band, structure=np.ones((3, 3)))
    walls = ndimage.binary_dilation(walls, structure=np.ones((3, 3))) & R
    inside = R & ~walls
    # levels from smooth cells only (their 3 x 3 neighbourhood within a tolerance): not from the dips of
    # seams between flush boxes
    hz = np.where(valid, h, np.nanmedian(h[valid]) if valid.any() else 0.0)
    smooth = ndimage.maximum_filter(hz, size=3) - ndimage.minimum_filter(hz, size=3) < 2 * LEVEL_TOL_M
    sel = inside & flat & valid & smooth
    min_level = max(0.005 * area[R].sum(), 20 * float(np.median(area[sel])) if sel.any() else 0.0)
    levels = flat_levels(h[sel], area[sel], min_level)
    ring_out = ndimage.binary_dilation(R, iterations=2) & ~R & valid
    region_full = expand(inside, g, shape)
    common = dict(region_px=bbox_px(R, g, shape), area_m2=float(area[R].sum()))
    if not levels:
        return Surroundings("container", region_full & everything, up, **common)
    nrm, off = fit_level_plane(P, sel & (np.abs(h - levels[0]) < 2 * LEVEL_TOL_M), up)
    hp = np.where(valid, np.nan_to_num(P) @ nrm - off, np.nan)
    hn = np.isfinite(n[..., 0])
    tol = 2 * LEVEL_TOL_M
    level = inside & valid & hn & (np.abs(hp) < tol) & (np.where(hn, n @ nrm, -1) > np.cos(np.radians(FLAT_DEG)))
    lab, _ = ndimage.label(level, structure=np.ones((3, 3)))
    tops = np.zeros_like(level)
    for k, sl in enumerate(ndimage.find_objects(lab), start=1):
        if sl is None:
            continue
        sl = tuple(slice(max(s.start - 3, 0), s.stop + 3) for s in sl)
        piece = lab[sl] == k
        if piece.sum() < 4:
            continue
        # a piece bounded mostly by lower ground (seams between flush boxes) is the top of an object layer
        ring = ndimage.binary_dilation(piece, iterations=2) & ~piece & inside[sl] & valid[sl]
        lower = int((ring & (hp[sl] < -tol)).sum())
        higher = int((ring & ~steep[sl] & (hp[sl] > tol)).sum())  # (walls and sides rise steeply: not counted)
        if lower > higher and lower >= 3:
            tops[sl] |= piece
    is_objects = bool(tops.sum() > 0.5 * level.sum())
    clearance = noise_clearance(hp, inside & flat, clearance_m)
    low = heights_full(depth, intr, nrm, max_range_m) <= off + clearance
    keep_tops = expand(ndimage.binary_dilation(tops, iterations=1), g, shape)
    keep = region_full & everything & ~(low & ~keep_tops)
    rim_h = float(np.median(hp[ring_out])) if ring_out.any() else None
    return Surroundings("container", keep, nrm, floor_height_m=off, floor_is_objects=is_objects,
                        rim_height_m=rim_h, clearance_m=clearance, **common)


def _raised_parts(raised: np.ndarray, hp: np.ndarray) -> tuple[np.ndarray, int]:
    """Label the raised cells (above the support) as parts that meet without a height jump of more than
    :data:`JUMP_M`: an object that touches a robot's base or a fixture in the image, but lies far below
    it, is a part of its own (a jump seen from above; a side face that climbs in small steps joins
    them). Cells on a jump take the label of the nearest cell off it."""
    hz = np.where(raised, np.nan_to_num(hp), 0.0)
    jump = raised & (ndimage.maximum_filter(hz, size=3) - ndimage.minimum_filter(hz, size=3) > JUMP_M)
    core = raised & ~jump
    lab, nlab = ndimage.label(core, structure=np.ones((3, 3)))
    if nlab and jump.any():
        idx = ndimage.distance_transform_edt(~core, return_distances=False, return_indices=True)
        lab = np.where(raised, lab[tuple(idx)], 0)
    return lab, nlab


def _support(P, n, h, flat, valid, area, rc, depth, intr, everything, up, g, shape, clearance_m,
             max_range_m) -> Surroundings:
    """The support case: the nearest large plane with things on it whose extent holds the principal point."""
    sel = flat & valid
    levels = flat_levels(h[sel], area[sel], MIN_SUPPORT_AREA_M2 / 2)
    chosen = None
    hn = np.isfinite(n[..., 0])
    for L in levels:  # lowest (farthest) first; a nearer level with things on it replaces it
        seed = component_at(flat & valid & (np.abs(h - L) < 2 * LEVEL_TOL_M), rc, area, MIN_SUPPORT_AREA_M2 / 2)
        if seed is None:
            continue
        nrm, off = fit_level_plane(P, seed[0], up)
        hp = np.where(valid, np.nan_to_num(P) @ nrm - off, np.nan)
        on_plane = valid & hn & (np.abs(hp) < 2 * LEVEL_TOL_M) & (np.where(hn, n @ nrm, -1) > np.cos(np.radians(FLAT_DEG)))
        found = component_at(on_plane, rc, area, MIN_SUPPORT_AREA_M2 / 5, hull=True, bridge=~valid | ~hn)
        if found is None or area[found[1]].sum() < MIN_SUPPORT_AREA_M2:
            continue
        comp, ext = found
        on_it = ext & ~comp & valid & (hp > clearance_m)
        if chosen is None or area[on_it].sum() >= 0.002:
            chosen = (nrm, off, hp, comp, ext)
    if chosen is None:
        return Surroundings("none", everything, up)
    nrm, off, hp, comp, ext = chosen
    clearance_m = noise_clearance(hp, comp | ext, clearance_m)
    # what rises from beyond the support's extent (most of its area outside) is not an object; an object
    # that overhangs the extent a little is kept whole
    ext_d = ndimage.binary_dilation(ext, iterations=2)
    raised = valid & (hp > clearance_m)
    lab, nlab = ndimage.label(raised, structure=np.ones((3, 3)))
    region = ext_d.copy()
    if nlab:
        beyond = outside_fraction(lab, nlab, area, ext_d) > 0.5
        # a part that is mostly beyond may be an object touching a robot's base in the image: split it at
        # height jumps, and keep the pieces that lie mostly within the support's extent
        split, nsplit = _raised_parts(raised & beyond[lab], hp)
        inside = outside_fraction(split, nsplit, area, ext) < 0.5
        inside[0] = False
        region = (ext_d & ~beyond[lab]) | (raised & ~beyond[lab]) | inside[split]
    full_h = heights_full(depth, intr, nrm, max_range_m)
    keep = expand(region, g, shape) & everything & (full_h > off + clearance_m)
    return Surroundings("support", keep, nrm, floor_height_m=off, region_px=bbox_px(ext, g, shape),
                        area_m2=float(area[ext].sum()), clearance_m=clearance_m)
