"""The whole planner (paper Algorithm 1): affordance + depth -> best grasp and ranked alternatives.

0. the working resolution: a frame much finer than ``PlannerConfig.working_pixel_m`` keeps every
   f-th row and column (:mod:`multicup.geometry.decimate`), with its maps; then the workspace: the
   detected support and container (:mod:`multicup.geometry.surroundings`), the user's box and region
   (:mod:`.limits`), or the user's instances (label 0 is never picked);
1. front end: normals around the affordable pixels and the affordable points (:mod:`.scene`);
2. the voxel grid of the affordable points; on a second thread meanwhile, the object map (the
   clustering, or the user's instances, :mod:`.objects`) and the k-d tree of the exact checks
   (:mod:`.stages`);
3. the multi-cup stage: orientations, kernels, 3D convolution, decoding, normal check, ranking and the
   exact checks (:mod:`.multi_cup`, :mod:`.selection`);
4. where no multi-cup grasp survives, the single-cup fallback (:mod:`.single_cup`);
5. refinement, the per-cup seal check and the final re-ranking, the best grasp and the alternatives
   (:mod:`.finish`); a multi-cup pool that the seal check empties falls back to step 4.
"""

from __future__ import annotations

import dataclasses
import os
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack
from functools import partial

import numpy as np

from multicup.config import PlannerConfig
from multicup.errors import ConfigError, InputError
from multicup.geometry.decimate import Decimation
from multicup.geometry.surroundings import Surroundings, detect_surroundings
from multicup.geometry.voxels import voxelize
from multicup.gripper import GripperSpec, load_gripper
from multicup.images import validate_affordance
from multicup.planner.convolution import check_device
from multicup.planner.finish import final_grasps
from multicup.planner.front_end import PlanScene, affordable_cloud, check_extent, check_units, point_tree, scene_surface
from multicup.planner.limits import cups_on_mask, grasp_within_limits, inside_limits, roi_mask
from multicup.planner.multi_cup import plan_multi
from multicup.planner.object_map import object_map, validate_boundary, validate_instances
from multicup.planner.single_cup import SingleCupSettings, default_current_pose, plan_single_cup
from multicup.planner.stages import Job, Lazy, Once, PlanLog
from multicup.planner.wrist import into_yaw_range
from multicup.types import Grasp, ObjectMap, Observation, Plan


def _as_gripper(gripper: GripperSpec | str | os.PathLike) -> GripperSpec:
    """A :class:`GripperSpec` as given, or the bundled preset / YAML file it names."""
    if isinstance(gripper, GripperSpec):
        return gripper
    if isinstance(gripper, (str, os.PathLike)):
        return load_gripper(gripper)
    raise ConfigError(f"gripper must be a GripperSpec, a preset name or a YAML path, got {type(gripper).__name__}")


def plan(
    observation: Observation,
    affordance: np.ndarray,
    gripper: GripperSpec | str | os.PathLike,
    config: PlannerConfig | None = None,
    T_world_tcp_current: np.ndarray | None = None,
    *,
    boundary: np.ndarray | None = None,
    instances: np.ndarray | None = None,
) -> Plan:
    """Plan a multi-cup grasp (single-cup fallback) on one depth image.

    Parameters
    ----------
    observation : Observation (depth in metres, intrinsics, T_world_camera)
    affordance : (H, W) float in [0, 1], single-cup affordance at the depth's resolution
    gripper : GripperSpec, or the name of a bundled preset (``"two-cup"``) or a YAML path
    config : PlannerConfig, defaults to the paper's values
    T_world_tcp_current : (4, 4) float, optional; the gripper's pose before the grasp
        (default: at the camera, axis up), used to choose the cup of a single-cup grasp
    boundary : (H, W) float in [0, 1], optional, keyword-only; the object-boundary probability (e.g. the
        network's boundary head, ``AffordanceMaps.boundary``). Beyond the paper: the clustering also
        cuts its regions where it exceeds ``config.boundary_threshold`` (never with
        ``PlannerConfig.paper()``, whose threshold is 1).
    instances : (H, W) int >= 0, optional, keyword-only; the user's instance labels (0 = no object),
        e.g. a GraspNet / SuctionNet ``label/*.png``. When given they define the objects: each affordable
        pixel takes its instance label, affordable pixels labelled 0 belong to no object; ``boundary``
        and the clustering are not used.

    Returns
    -------
    Plan with mode "multi", "single" or "none"; ``Plan.objects`` is the object map the grasps were
    ranked with, at the input's resolution (from a working resolution, each working pixel's label
    repeated over its block; ``sizes`` then count working pixels); ``Plan.counts["working_factor"]``
    is the factor ``f`` of the working resolution (1: the input's).

    With ``boundary=None, instances=None`` and ``config.merge_across_gaps=False`` the plan is the
    clustering of the paper's planner (and the same as before the object map existed).

    Examples
    --------
    >>> import multicup
    >>> from multicup.datasets.procedural import two_boxes_scene
    >>> scene = two_boxes_scene()
    >>> p = multicup.plan(scene.observation, scene.affordance, multicup.load_gripper("two-cup"))
    >>> p.mode, p.best.n_objects
    ('multi', 2)
    """
    plog = PlanLog()  # (first: ``timing_ms["total"]`` is the whole call, the checks of the inputs included)
    gripper = _as_gripper(gripper)
    cfg = PlannerConfig() if config is None else config
    if not isinstance(cfg, PlannerConfig):
        raise ConfigError(f"config must be a PlannerConfig, got {type(cfg).__name__}")
    if not isinstance(observation, Observation):
        raise InputError(f"observation must be an Observation, got {type(observation).__name__}")
    if cfg.backend == "dense" or cfg.device != "cpu":  # (a device the machine lacks is refused, not ignored)
        check_device(cfg.device)
    counts = plog.counts
    current = default_current_pose(observation) if T_world_tcp_current is None else np.asarray(T_world_tcp_current, float)
    full_shape, full_intrinsics = observation.shape, observation.intrinsics
    observation, aff, bnd, inst, dec, surroundings = _working_inputs(observation, affordance, boundary, instances,
                                                                     cfg, plog)

    with plog.stage("point_cloud"):
        cloud = affordable_cloud(observation, aff, cfg)
    counts["affordable_points"] = int(cloud.mask.sum())
    within = partial(_within, cfg=cfg, full_intrinsics=full_intrinsics, observation=observation,
                     surroundings=surroundings)
    result = partial(_result, plog=plog, dec=dec, full_shape=full_shape, surroundings=surroundings,
                     gripper=gripper, T_world_camera=observation.T_world_camera)
    if counts["affordable_points"] == 0:
        return result("none", [], None)
    check_extent(cloud, cfg)  # before any grid is allocated: a one-line error naming the likely cause

    multi = not cfg.single_cup_only
    with ExitStack() as stack:
        # Jobs that only need the front end run on a second thread while the main thread convolves.
        pool = stack.enter_context(ThreadPoolExecutor(1)) if cfg.workers > 1 else None
        objects = Job(pool, plog, "clustering", partial(object_map, boundary=bnd, instances=inst,
                                                        cup_radius_m=gripper.cup_radius_m), cloud, cfg) if multi else None
        # (queued after the clustering; the main thread builds it itself if it would otherwise wait)
        tree = Once(pool, plog, "kd_tree", point_tree, cloud.points)
        with plog.stage("voxel_grid"):
            grid = voxelize(cloud.points, cfg.voxel_size_m, cfg.voxel_point_threshold)
        counts["occupied_voxels"] = int(grid.occupancy.sum())
        surface_job = Lazy(lambda: scene_surface(cloud, tree.result()))
        grasps: list[Grasp] = []
        if counts["occupied_voxels"] >= 2 and multi:
            grasps = plan_multi(PlanScene(cloud, grid, objects, surface_job), cfg, gripper, plog)
        surface = surface_job.result()
        omap = objects.result() if objects is not None else None
    # limits before and after the final step (the pool keeps the alternatives; refinement moves cups a little)
    grasps = within(grasps)
    if grasps:
        grasps = within(final_grasps(grasps, surface, cfg, gripper, plog, multi=True, objects=omap))
        if grasps:  # (none left when the seal check switched every grasp down to one cup, or all overhang)
            return result("multi", grasps, omap)
    with plog.stage("single_cup"):
        single = within(plan_single_cup(aff, cloud, surface, current, SingleCupSettings.from_config(cfg, gripper)))
    return result("single", within(final_grasps(single, surface, cfg, gripper, plog, multi=False, objects=omap)), omap)


def _within(grasps: list[Grasp], *, cfg: PlannerConfig, full_intrinsics, observation: Observation,
            surroundings: Surroundings | None) -> list[Grasp]:
    """The grasps whose active cups all lie inside the workspace limits and on the detected workspace
    (all of them without either)."""
    if cfg.workspace_m is not None or cfg.roi_px is not None:
        grasps = [g for g in grasps if grasp_within_limits(g, cfg.workspace_m, roi_px=cfg.roi_px,
                                                           intrinsics=full_intrinsics,
                                                           T_world_camera=observation.T_world_camera)]
    if surroundings is not None:
        # a cup centre may fall on a reading-less pixel of a kept object: two pixels of slack
        grasps = [g for g in grasps if cups_on_mask(g, surroundings.keep, observation.intrinsics,
                                                    observation.T_world_camera, slack_px=2)]
    return grasps


def _result(mode: str, grasps: list[Grasp], objects: ObjectMap | None, *, plog: PlanLog, dec: Decimation,
            full_shape: tuple[int, int], surroundings: Surroundings | None, gripper: GripperSpec,
            T_world_camera: np.ndarray) -> Plan:
    """The plan of ``grasps`` (best first), each in the wrist's range where the gripper has one
    (:func:`multicup.planner.wrist.into_yaw_range`), its object map and surroundings back at the input's
    resolution."""
    if gripper.yaw_range_deg is not None:
        grasps = [into_yaw_range(g, gripper) for g in grasps]
    counts = plog.counts
    counts["returned"] = len(grasps)
    if objects is not None and objects.labels.shape != full_shape:
        objects = dataclasses.replace(objects, labels=np.ascontiguousarray(dec.upsample(objects.labels)))
    best = grasps[0] if grasps else None
    surr = surroundings
    if surr is not None and surr.keep.shape != full_shape:
        surr = dataclasses.replace(surr, keep=np.ascontiguousarray(dec.upsample(surr.keep)))
    return Plan(mode if best else "none", best, grasps[1:], counts, plog.timing_ms(), gripper.name,
                T_world_camera.copy(), objects=objects, surroundings=surr, warnings=tuple(plog.warnings))

def _working_inputs(observation: Observation, affordance: np.ndarray, boundary: np.ndarray | None,
                    instances: np.ndarray | None, cfg: PlannerConfig, plog: PlanLog):
    """The checked maps at the working resolution, limited to what may be picked.

    Returns
    -------
    observation (at the working resolution), affordance, boundary (or None), instances (or None), the
    :class:`Decimation`, and the detected :class:`Surroundings` (None where detection did not run). The
    affordance is zero outside the ROI, on instance label 0, off the detected workspace and outside the
    workspace limits.
    """
    full_shape = observation.shape
    aff = validate_affordance(affordance, full_shape)
    bnd = None if boundary is None else validate_boundary(boundary, full_shape)
    inst = None if instances is None else validate_instances(instances, full_shape)
    check_units(observation.depth, observation.intrinsics)  # before any map is cut: whatever the backend
    affordable = _Affordable(aff, cfg.affordance_threshold, plog.warnings)
    if cfg.roi_px is not None:
        inside = roi_mask(full_shape, cfg.roi_px)
        if not inside.any():
            H, W = full_shape
            raise InputError(f"the ROI {list(cfg.roi_px)} (u0, v0, u1, v1) lies wholly outside the {W}x{H} image")
        aff = affordable.cut(np.where(inside, aff, np.float32(0)), "no affordable pixel lies inside the ROI")
    with plog.stage("working_resolution"):
        dec = Decimation.choose(observation.depth, observation.intrinsics, cfg.working_pixel_m)
        if dec.factor > 1:
            observation = Observation(dec.take(observation.depth, "depth"), dec.intrinsics(observation.intrinsics),
                                      observation.T_world_camera)
            aff = dec.take(aff, "affordance")
            bnd = None if bnd is None else dec.take(bnd, "boundary")
            inst = None if inst is None else dec.take(inst, "instances")
    plog.counts["working_factor"] = dec.factor
    surroundings = None
    if inst is not None:  # label 0 is no object: never picked
        if not (inst > 0).any():
            plog.warnings.append("the instance labels name no object (every label is 0): nothing may be picked")
            affordable.any = False
        aff = affordable.cut(np.where(inst > 0, aff, np.float32(0)), "no affordable pixel lies on a labelled object")
    elif cfg.auto_workspace and cfg.workspace_m is None:
        with plog.stage("surroundings"):
            surroundings = detect_surroundings(observation.depth, observation.intrinsics,
                                               clearance_m=cfg.support_clearance_m)
            aff = np.where(surroundings.keep, aff, np.float32(0))
    if cfg.workspace_m is not None:
        aff = affordable.cut(np.where(inside_limits(observation.depth, observation.intrinsics, observation.T_world_camera,
                                                    cfg.workspace_m), aff, np.float32(0)),
                             "no affordable pixel lies inside the workspace box")
    return observation, aff, bnd, inst, dec, surroundings


class _Affordable:
    """Tells when a limit the user set leaves no affordable pixel where there were some: a warning in
    ``warnings`` (the plan is then ``none``, and the reason is in ``plan.json``)."""

    def __init__(self, aff: np.ndarray, threshold: float, warnings: list[str]) -> None:
        self.any = bool((aff > threshold).any())
        self.threshold, self.warnings = threshold, warnings

    def cut(self, aff: np.ndarray, warning: str) -> np.ndarray:
        """``aff``, after warning (once) when it is the cut that left no affordable pixel."""
        if self.any and not (aff > self.threshold).any():
            self.warnings.append(warning)
            self.any = False
        return aff
