"""What the planner knows about one scene: the front end (paper Algorithm 1, lines 1-2: normals and
the affordable points) and :class:`PlanScene`, the bundle the multi-cup stage reads (the front end, the
voxel grid, and the object map and the exact checks' surface, which may still be computing on a second
thread)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

from multicup.config import PlannerConfig
from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.geometry.normals import normals_from_depth, smooth_depth
from multicup.geometry.transforms import apply_rotation, apply_transform
from multicup.geometry.voxels import MAX_GRID_CELLS, VoxelGrid, grid_cells
from multicup.planner.checks import SceneSurface
from multicup.planner.clustering import CLUSTER_MARGIN_PX, mask_region
from multicup.planner.stages import Deferred
from multicup.types import ObjectMap, Observation


@dataclass(frozen=True)
class AffordableCloud:
    """The planner's front end (Algorithm 1, lines 1-2): the scene's normals and the affordable points.

    Normals and the smoothed depth are computed only in ``region``, the bounding box of the affordable
    pixels grown by a margin that covers everything the planner reads (the clustering's margin plus the
    reach of the smoothing window and the normal's differences), so inside it they equal the
    whole-image computation. The organised cloud is built on first use (the planner itself reads the
    scene at some pixels only, see :class:`multicup.planner.checks.SceneSurface`).

    Attributes
    ----------
    depth : (H, W) float64, metres, 0 or NaN = invalid
    intrinsics : Intrinsics
    T_world_camera : (4, 4) float64
    region : (r0, r1, c0, c1) or None (no affordable pixel)
    normals_cam : (H, W, 3) float32, unit, camera frame, NaN = invalid or outside ``region``
    mask : (H, W) bool, affordable pixels with a valid point and normal
    depth_smoothed : (H, W) float32, metres, the box-filtered depth the normals come from (NaN invalid
        or outside ``region``)
    points, normals : (P, 3) float64, world frame, the affordable points and their normals
    """

    depth: np.ndarray
    intrinsics: Intrinsics
    T_world_camera: np.ndarray
    region: tuple[int, int, int, int] | None
    normals_cam: np.ndarray
    mask: np.ndarray
    depth_smoothed: np.ndarray
    points: np.ndarray
    normals: np.ndarray

    @cached_property
    def cloud_cam(self) -> np.ndarray:
        """(H, W, 3) float64, metres, camera frame, NaN = invalid (computed on first use)."""
        return self.intrinsics.unproject(self.depth)

    @cached_property
    def cloud_world(self) -> np.ndarray:
        """(H, W, 3) float64, metres, world frame, NaN = invalid (computed on first use)."""
        return apply_transform(self.T_world_camera, self.cloud_cam)

    @cached_property
    def normals_world(self) -> np.ndarray:
        """(H, W, 3) float64, unit, world frame, NaN = invalid or outside ``region`` (on first use)."""
        return apply_rotation(self.T_world_camera, self.normals_cam)


def affordable_cloud(observation: Observation, affordance: np.ndarray, cfg: PlannerConfig) -> AffordableCloud:
    """Estimate image-space normals around the affordable pixels and select those with valid normals."""
    T = np.asarray(observation.T_world_camera, np.float64)
    depth = np.asarray(observation.depth, np.float64)
    K = observation.intrinsics
    H, W = depth.shape
    # normals are needed wherever the clustering looks (its margin around the affordable pixels), and
    # they are exact there when the box also holds the smoothing window and the difference step
    reach = cfg.normal_window_px // 2 + cfg.normal_step_px + 1
    region = mask_region((affordance > cfg.affordance_threshold) & (depth > 0), CLUSTER_MARGIN_PX + reach)
    depth_s = np.full((H, W), np.nan, np.float32)
    normals_cam = np.full((H, W, 3), np.nan, np.float32)
    mask = np.zeros((H, W), bool)
    if region is not None:
        r0, r1, c0, c1 = region
        crop = (slice(r0, r1), slice(c0, c1))
        K_crop = Intrinsics(K.fx, K.fy, K.cx - c0, K.cy - r0, c1 - c0, r1 - r0)
        depth_s[crop] = smooth_depth(depth[crop], cfg.normal_window_px)
        normals_cam[crop] = normals_from_depth(depth[crop], K_crop, cfg.normal_step_px, cfg.normal_window_px, depth_s[crop])
        mask[crop] = (depth[crop] > 0) & np.isfinite(normals_cam[crop][..., 0]) & (affordance[crop] > cfg.affordance_threshold)
    vv, uu = np.divmod(np.flatnonzero(mask), W)  # np.nonzero's pixels in its order, faster on a 2-D mask
    surface_pts = K.unproject_pixels(depth, vv, uu)
    return AffordableCloud(depth, K, T, region, normals_cam, mask, depth_s,
                           apply_transform(T, surface_pts), apply_rotation(T, normals_cam[vv, uu]))


#: Depth (metres) beyond which a bin-picking frame is taken to be in millimetres, not metres.
MILLIMETRE_DEPTH_M = 20.0


def _units_hint(z: np.ndarray, K: Intrinsics) -> str | None:
    """The likely unit mistake behind depth ``z`` (valid readings, metres as read) and intrinsics ``K``, or None."""
    if z.size and float(np.median(z)) > MILLIMETRE_DEPTH_M:
        return (f"the median depth is {float(np.median(z)):.4g} m: is the depth in millimetres? "
                "give the depth scale, 0.001 metres per unit for millimetres (the CLI's --depth-scale, the "
                "service's depth.scale), or divide the array by 1000")
    if min(K.fx, K.fy) < 0.05 * max(K.width, K.height):
        return f"the focal length fx = {K.fx:.4g}, fy = {K.fy:.4g} is tiny: the intrinsics must be in pixels"
    return None


def check_units(depth: np.ndarray, intrinsics: Intrinsics) -> None:
    """Refuse a depth image whose readings look like millimetres read as metres, or intrinsics not in
    pixels, before the workspace is detected (whose range limit would otherwise drop the whole frame
    in silence).

    Raises
    ------
    InputError
        One line naming the likely cause.
    """
    sub = depth[::4, ::4]  # (every 4th row and column: the median of a frame's scale, not of its pixels)
    z = sub[sub > 0]
    if z.size < 100:
        z = depth[depth > 0]
    hint = _units_hint(z, intrinsics)
    if hint is not None:
        raise InputError(f"depth and intrinsics do not describe a bin-picking view: {hint}")


def check_extent(cloud: AffordableCloud, cfg: PlannerConfig, max_cells: int = MAX_GRID_CELLS) -> None:
    """Refuse affordable points whose voxel grid would be too large, before it is allocated, naming the
    likely cause: depth in millimetres, a focal length not in pixels, or far patches outside the bin.

    Parameters
    ----------
    cloud : AffordableCloud with at least one point
    cfg : PlannerConfig (``voxel_size_m``)
    max_cells : int, the grid's cell budget (:data:`multicup.geometry.voxels.MAX_GRID_CELLS`)

    Raises
    ------
    InputError
        One line with the span and the likely cause.
    """
    span, cells = grid_cells(cloud.points, cfg.voxel_size_m)
    if cells <= max_cells:
        return
    what = f"affordable points span {float(span.max()):.3g} m ({cells:.3g} voxels of {cfg.voxel_size_m} m)"
    z = cloud.depth[cloud.mask]
    hint = _units_hint(z, cloud.intrinsics)
    if hint is None:
        hint = (f"affordable depth from {float(z.min()):.3g} to {float(z.max()):.3g} m: limit the plan "
                "to the bin (the detected workspace, a workspace box or mask, an empty-bin background)")
    raise InputError(f"{what}: {hint}")


def point_tree(points: np.ndarray) -> cKDTree:
    """The k-d tree of the exact checks' nearest-point queries, over ``points`` (P, 3). Built unbalanced
    and without shrunk node boxes: half the build time of scipy's defaults on a 640x480 frame's
    affordable points, and a nearest-point query's answer does not depend on the tree's shape."""
    return cKDTree(points, balanced_tree=False, compact_nodes=False)


def scene_surface(cloud: AffordableCloud, tree: cKDTree | None = None) -> SceneSurface:
    """The exact checks' view of the scene: the affordable points and their normals (world frame), a
    k-d tree over the points (built when not given) and the whole depth image with its camera."""
    return SceneSurface(cloud.points, cloud.normals, point_tree(cloud.points) if tree is None else tree, cloud.depth,
                        cloud.intrinsics, cloud.T_world_camera)


def depth_surface(observation: Observation) -> SceneSurface:
    """A :class:`SceneSurface` of the depth image alone (no affordable points, no k-d tree): enough for
    the checks that read the image, such as the per-cup seal check (:mod:`multicup.planner.seal`)."""
    empty = np.zeros((0, 3))
    return SceneSurface(empty, empty, None, np.asarray(observation.depth, np.float64), observation.intrinsics,
                        np.asarray(observation.T_world_camera, np.float64))


@dataclass(frozen=True, eq=False)
class PlanScene:
    """The inputs of the multi-cup stage (:func:`multicup.planner.multi_cup.plan_multi`).

    Attributes
    ----------
    cloud : AffordableCloud, the front end (``points``, ``normals`` (P, 3) world frame; ``mask`` (H, W))
    grid : VoxelGrid of ``cloud.points`` (cell size ``l``, metres)
    objects : Deferred[ObjectMap], :func:`multicup.planner.object_map.object_map` of ``cloud`` (the ranking
        waits for it)
    surface : Deferred[SceneSurface], :func:`scene_surface` of ``cloud`` (the exact checks wait for it)
    """

    cloud: AffordableCloud
    grid: VoxelGrid
    objects: Deferred[ObjectMap]
    surface: Deferred[SceneSurface]
