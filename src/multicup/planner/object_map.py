"""The planner's object map (:class:`multicup.types.ObjectMap`): which object each affordable pixel lies on.

Two sources:

* **clustering** (default): regions of affordable pixels cut at depth jumps and creases of the smoothed
  surface (the paper's clustering, :func:`multicup.planner.clustering.cluster_affordable`); beyond the
  paper, also cut where a given object-boundary map exceeds ``PlannerConfig.boundary_threshold``, and
  merged across gaps of missing depth (``PlannerConfig.merge_across_gaps``, :mod:`multicup.planner.gaps`);
* **instances**: the user's own instance segmentation (``plan(..., instances=)``): each affordable
  pixel takes its instance label, label 0 = no object.

The inputs are checked here (:func:`validate_boundary`, :func:`validate_instances`), at the planner's
public boundary.
"""

from __future__ import annotations

import numpy as np

from multicup.config import PlannerConfig
from multicup.errors import InputError
from multicup.planner.clustering import cluster_affordable, mask_region, object_statistics
from multicup.planner.front_end import AffordableCloud
from multicup.types import ObjectMap


def validate_boundary(boundary: object, shape: tuple[int, int]) -> np.ndarray:
    """Check an object-boundary probability map: (H, W) of ``shape``, float, finite, in [0, 1].

    Returns
    -------
    (H, W) float32
    """
    b = np.asarray(boundary) if not isinstance(boundary, np.ndarray) else boundary
    if b.ndim != 2 or b.shape != tuple(shape):
        raise InputError(f"boundary must be (H, W) = {tuple(shape)} like the depth, got shape {b.shape}")
    if not np.issubdtype(b.dtype, np.floating):
        raise InputError(f"boundary must be a float array of probabilities in [0, 1], got dtype {b.dtype}")
    if not np.isfinite(b).all():
        raise InputError("boundary has NaN or infinite values")
    if b.size and (float(b.min()) < 0 or float(b.max()) > 1):
        raise InputError(f"boundary must lie in [0, 1], got [{float(b.min()):.4g}, {float(b.max()):.4g}]")
    return b.astype(np.float32, copy=False)


def validate_instances(instances: object, shape: tuple[int, int], name: str = "instances") -> np.ndarray:
    """Check an instance label image: (H, W) of ``shape``, integer, >= 0 (0 = no object).

    Returns
    -------
    (H, W) int64
    """
    lab = np.asarray(instances) if not isinstance(instances, np.ndarray) else instances
    if lab.ndim != 2 or lab.shape != tuple(shape):
        raise InputError(f"{name} must be an (H, W) = {tuple(shape)} label image like the depth, got shape {lab.shape}")
    if lab.dtype == bool or not np.issubdtype(lab.dtype, np.integer):
        raise InputError(f"{name} must be an integer label image (0 = no object), got dtype {lab.dtype}")
    if lab.size and int(lab.min()) < 0:
        raise InputError(f"{name} has negative labels (min {int(lab.min())}); 0 = no object, k >= 1 = object k")
    return lab.astype(np.int64, copy=False)


def missing_pixels(cloud: AffordableCloud, border_px: int, region: tuple[int, int, int, int]) -> np.ndarray:
    """Pixels without a surface estimate in ``region`` (r0, r1, c0, c1): no valid depth, or no normal
    (except the ``border_px`` strip along the image border, which has no normal by construction):
    (H, W) bool, False outside ``region``."""
    r0, r1, c0, c1 = region
    H, W = cloud.mask.shape
    missing = np.zeros((H, W), bool)
    crop = ~np.isfinite(cloud.normals_cam[r0:r1, c0:c1, 0])
    if border_px > 0:
        inner = np.zeros((H, W), bool)
        inner[border_px:-border_px, border_px:-border_px] = True
        crop &= inner[r0:r1, c0:c1] | ~(cloud.depth[r0:r1, c0:c1] > 0)
    missing[r0:r1, c0:c1] = crop
    return missing


def object_map(cloud: AffordableCloud, config: PlannerConfig | None = None, *, boundary: np.ndarray | None = None,
               instances: np.ndarray | None = None, cup_radius_m: float | None = None) -> ObjectMap:
    """The object map of the scene's affordable pixels (``cloud.mask``).

    Parameters
    ----------
    cloud : AffordableCloud, the front end (its smoothed depth and normals, camera frame)
    config : PlannerConfig (``boundary_threshold``, ``merge_across_gaps``, ``normal_step_px``); None = the
        paper's clustering exactly
    boundary : (H, W) float in [0, 1] or None, object-boundary probability (already validated)
    instances : (H, W) int >= 0 or None, instance labels, 0 = no object (already validated); when given
        it defines the objects and ``boundary`` is not used
    cup_radius_m : float, metres, optional; with ``config.min_object_footprints`` > 0, regions smaller
        than that many cup footprints are fragments (:func:`multicup.planner.clustering.absorb_fragments`)

    Returns
    -------
    ObjectMap, centres and axes in the world frame. The cloud is built only where the map looks.
    """
    if instances is not None:
        return objects_from_instances(cloud, instances)
    region = mask_region(cloud.mask)
    cloud_s = cloud.intrinsics.unproject(np.nan_to_num(cloud.depth_smoothed), region)
    cut = None
    missing = None
    fragment_px, reach_px, leak_px = None, 0.0, 0.0
    if config is not None and cup_radius_m and region is not None and (
            config.min_object_footprints > 0 or config.leak_cup_radii > 0):
        # the cup radius in pixels, computed only where the clustering looks (the mask's region)
        r0, r1, c0, c1 = region
        z = cloud.depth_smoothed[r0:r1, c0:c1]
        with np.errstate(divide="ignore", invalid="ignore"):
            r_px = np.where(z > 0, cloud.intrinsics.fx * cup_radius_m / z, 0.0)
        median_r_px = float(np.median(r_px[cloud.mask[r0:r1, c0:c1]]))
        if config.min_object_footprints > 0:
            fragment_px = np.zeros(cloud.mask.shape)
            fragment_px[r0:r1, c0:c1] = config.min_object_footprints * np.pi * r_px**2
            reach_px = median_r_px
        leak_px = config.leak_cup_radii * median_r_px
    if config is not None:
        if boundary is not None and config.boundary_threshold < 1.0:
            cut = boundary > config.boundary_threshold
        if config.merge_across_gaps and region is not None:
            missing = missing_pixels(cloud, config.normal_step_px, region)
    return cluster_affordable(cloud.mask, cloud_s, cloud.normals_cam, T_world_frame=cloud.T_world_camera,
                              cut=cut, merge_gaps=missing, fragment_px=fragment_px, fragment_reach_px=reach_px,
                              leak_px=leak_px if cut is not None else 0.0)


def objects_from_instances(cloud: AffordableCloud, instances: np.ndarray) -> ObjectMap:
    """The object map of a user's instance labels: each affordable pixel takes its label (0 = none);
    object ``i`` is the ``i``-th smallest label present on an affordable pixel (``instance_ids``)."""
    H, W = cloud.mask.shape
    inst = np.where(cloud.mask, instances, 0)
    ids = np.unique(inst[inst > 0])
    region = mask_region(cloud.mask)
    if region is None or len(ids) == 0:
        return ObjectMap(np.full((H, W), -1, np.int32), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64),
                         "instances", ids.astype(np.int64))
    label_map = np.full((H, W), -1, np.int32)
    on = inst > 0
    label_map[on] = np.searchsorted(ids, inst[on]).astype(np.int32)
    r0, r1, c0, c1 = region
    cloud_s = cloud.intrinsics.unproject(np.nan_to_num(cloud.depth_smoothed), region)
    return object_statistics(label_map, region, cloud_s, cloud.normals_cam[r0:r1, c0:c1], cloud.T_world_camera,
                             source="instances", instance_ids=ids.astype(np.int64))
