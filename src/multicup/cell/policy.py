"""The cell's grasp policy: which affordance, which plan, which of its grasps to try, and retries.

One capture (:func:`choose_grasp`): capture depth at home -> affordance (the sources of
:func:`make_affordance_fns`, tried in turn) -> suppress the regions where recent attempts failed ->
plan (``single``: the single-cup baseline; ``multi``: the multi-cup planner, then its single-cup
fallback; ``multi-j``: the same with the paper's checks and ranking only, no seal check and
``maxObj`` first) -> take the first ranked grasp that passes the cell's pre-checks (reach, collision
along the approach), trying the pose variants of :mod:`multicup.cell.variants` for a single-cup grasp
that collides. A network with the boundary head gives the planner its boundary map as well.

Whatever the planner, the chosen grasp's per-cup seal check (:mod:`multicup.planner.seal`, the
default settings) goes into the attempt record, so that the cell's outcomes calibrate the seal score
(:mod:`multicup.cell.calibration`). Frames: world (z up); metres, seconds.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Sequence

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from multicup.affordance.source import AffordanceFn, SourceMaps, maps_fn
from multicup.cell.oracle import oracle_affordance
from multicup.cell.variants import single_cup_variants
from multicup.config import PlannerConfig
from multicup.geometry.transforms import apply_transform
from multicup.gripper import GripperSpec
from multicup.planner.expected import active_labels, seal_grasps
from multicup.planner.front_end import depth_surface
from multicup.planner.pipeline import plan
from multicup.planner.seal import measure_cups
from multicup.sim.sensor import apply_sensor_model
from multicup.types import Grasp, ObjectMap, Observation

if TYPE_CHECKING:
    from multicup.cell.picking import PickingCell


def make_affordance_fns(cell: PickingCell, source: str, holder: dict) -> list[AffordanceFn]:
    """The affordance functions of a source, in the order :func:`choose_grasp` tries them.

    ``oracle``: one per tilt limit (``oracle_max_tilt_deg``, then ``oracle_relax_tilts_deg``), reading
    the clean render and segmentation that :func:`choose_grasp` leaves in ``holder``. ``model`` and
    ``analytic``: one each, from :func:`multicup.affordance.source.maps_fn` (their functions return
    :class:`~multicup.affordance.source.SourceMaps`, the network's with its boundary map; the analytic
    one with the empty bin's depth as background, so call this before the bin is filled).
    """
    if source == "oracle":
        radius = cell.gripper.cup_radius_m
        margin = cell.config.oracle_margin_m

        def make(tilt: float) -> AffordanceFn:
            def fn(depth, intrinsics, T_world_camera):
                return oracle_affordance(holder["clean"], holder["seg"], intrinsics, T_world_camera, radius,
                                         max_tilt_deg=tilt, margin_m=margin)

            fn.tilt_deg = tilt  # type: ignore[attr-defined]
            return fn

        return [make(t) for t in (cell.config.oracle_max_tilt_deg, *cell.config.oracle_relax_tilts_deg)]
    if source == "model":
        return [maps_fn("model")]
    background, _ = cell.capture()
    return [maps_fn("analytic", background=background)]


def choose_grasp(cell: PickingCell, planner: str, affordance_fns: AffordanceFn | Sequence[AffordanceFn], holder: dict,
                 sensor=None, rng: np.random.Generator | None = None,
                 avoid_world: np.ndarray | None = None) -> tuple[dict, Grasp | None]:
    """Capture at home, compute the affordance, plan, and take the first ranked grasp that passes the
    pre-checks (trying yaw variants of single-cup grasps, and for ``multi`` the single-cup fallback
    once the multi-cup grasps are used up).

    Parameters
    ----------
    cell : PickingCell, with the gripper at home
    planner : "single" | "multi" | "multi-j"
    affordance_fns : callable ``(depth, intrinsics, T_world_camera) -> (H, W)`` or ``-> SourceMaps``
        (with a boundary map), or a list of them tried in turn until one gives an executable grasp
        (:func:`make_affordance_fns`)
    holder : dict
        Receives the clean render (``clean``) and segmentation (``seg``) for the oracle.
    sensor : SensorParams or None
        Depth noise of the planner's image (None: the clean render).
    rng : np.random.Generator, optional
        Noise of this capture.
    avoid_world : (P, 3) float, optional, metres
        Points where recent attempts failed: every affordable region within ``config.retry_exclusion_m``
        of them is set to 0 (so that the same failing grasp is not tried again and again).

    Returns
    -------
    record : dict
        Timing and candidate counts of this capture (``affordance_time_s``, ``planning_time_s``,
        ``compute_time_s``, ``candidates``, ``candidates_tried``, ``skipped``, ``objects_in_bin``),
        ``_sim0``, the simulated time before the capture, and the chosen grasp's seal check
        (``planned_seal``: :meth:`multicup.types.SealReport.to_dict`, None without a grasp).
    grasp : Grasp or None
    """
    cfg = cell.config
    sim0 = cell.sim_time_s
    cell.dwell(cfg.timing.capture_s, cfg.time_step_s, "capture")
    clean, seg = cell.capture()
    depth = clean
    if sensor is not None:
        depth = apply_sensor_model(clean, cell.intrinsics, sensor, rng or np.random.default_rng(0), segmentation=seg)
    holder["clean"], holder["seg"] = clean, seg
    obs = Observation(depth, cell.intrinsics, cell.T_world_camera)
    fns = [affordance_fns] if callable(affordance_fns) else list(affordance_fns)
    t_aff = t_plan = 0.0
    chosen, tried, skipped, n_cand, level, objects = None, 0, {}, 0, 0, None
    for level, fn in enumerate(fns):  # noqa: B007  (the last level tried is recorded)
        c0 = time.perf_counter()
        maps = fn(depth, cell.intrinsics, cell.T_world_camera)
        boundary = maps.boundary if isinstance(maps, SourceMaps) else None
        affordance = np.asarray(maps.affordance if isinstance(maps, SourceMaps) else maps, dtype=np.float32)
        if avoid_world is not None and len(avoid_world):
            affordance = _suppress_near(affordance, obs, np.asarray(avoid_world, np.float64), cfg.retry_exclusion_m,
                                        threshold=cfg.planner.affordance_threshold)
        c1 = time.perf_counter()
        chosen, n, t, sk, objects = _first_executable(cell, planner, obs, affordance, boundary)
        t_aff += c1 - c0
        t_plan += time.perf_counter() - c1
        n_cand, tried = n_cand + n, tried + t
        for key, v in sk.items():
            skipped[key] = skipped.get(key, 0) + v
        if chosen is not None:
            break
    record = {
        "objects_in_bin": len(cell.objects), "affordance_time_s": t_aff, "planning_time_s": t_plan,
        "compute_time_s": t_aff + t_plan, "candidates": n_cand, "candidates_tried": tried, "skipped": skipped,
        "affordance_level": level, "_sim0": sim0,
        "planned_seal": planned_seal(obs, chosen, objects, cell).to_dict() if chosen is not None else None,
        "seal_probe": seal_probe(obs, chosen, objects, cell) if chosen is not None else None,
    }
    return record, chosen


def planned_seal(obs: Observation, grasp: Grasp, objects: ObjectMap | None, cell: PickingCell):
    """The seal report of ``grasp`` on ``obs`` (:class:`~multicup.types.SealReport`): the planner's own
    for a multi-cup grasp where it made one (``multi``: its scores cover the cups it switched off too),
    else the check under the cell's seal settings with no cup switched off (``multi-j``, and every
    single-cup grasp: the cell's pose variants move the gripper after planning)."""
    if grasp.mode == "multi" and grasp.seal is not None:
        return grasp.seal
    cfg = cell.config.planner.model_copy(update={"seal_check": False})  # annotate only, switch nothing off
    return seal_grasps([grasp], depth_surface(obs), objects, cfg, cell.gripper, multi=False)[0].seal


#: Ring radii (fractions of the cup radius) at which :func:`seal_probe` measures the executed cups.
PROBE_RIM_FRACTIONS = (0.9, 1.0, 1.1, 1.25)


def seal_probe(obs: Observation, grasp: Grasp, objects: ObjectMap | None, cell: PickingCell) -> dict:
    """The raw ring measurements (:class:`multicup.planner.seal.CupMeasures`) of ``grasp``'s active cups at
    the ring radii :data:`PROBE_RIM_FRACTIONS`, so that the seal check's tolerances can be chosen offline
    on validation runs (:mod:`multicup.cell.calibration`): ``{fraction: {"score", "complete",
    "other_object", "max_offset_m", "tilt_deg", "spread_m"}}``, each a list over the active cups in cup
    order."""
    act = np.flatnonzero(grasp.active_cups)
    labels = active_labels(grasp)
    cfg, surface = cell.config.planner, depth_surface(obs)
    axes = np.repeat(grasp.axis[None], len(act), axis=0)
    out = {}
    for f in PROBE_RIM_FRACTIONS:
        m = measure_cups(surface, grasp.cup_centers[act], axes, f * cell.gripper.cup_radius_m, cfg.seal_ring_points,
                         cfg.seal_max_deformation_m, contact_labels=labels,
                         label_image=objects.labels if objects is not None else None)
        out[f"{f:g}"] = {"score": [round(float(x), 4) for x in m.scores], "complete": [bool(x) for x in m.complete],
                         "other_object": [bool(x) for x in m.other_object],
                         "max_offset_m": [round(float(x), 5) for x in m.max_offset_m],
                         "tilt_deg": [round(float(x), 2) for x in m.tilt_deg],
                         "spread_m": [round(float(x), 5) for x in m.spread_m()]}
    return out


def _suppress_near(affordance: np.ndarray, obs: Observation, points_world: np.ndarray, radius_m: float, *,
                   threshold: float) -> np.ndarray:
    """Zero the affordance of every connected affordable region (affordance > ``threshold``, the
    planner's ``affordance_threshold``) that comes within ``radius_m`` of any of ``points_world`` (P, 3):
    the surface where a recent attempt failed, not only the spot.

    The regions are those the planner sees as affordable: a network's map is small but positive almost
    everywhere, and its ``> 0`` region is the whole image (with ``> 0`` one failure would blank the map)."""
    cloud = apply_transform(obs.T_world_camera, obs.intrinsics.unproject(obs.depth))
    live = (affordance > threshold) & np.isfinite(cloud[..., 2])
    if not live.any():
        return affordance
    d, _ = cKDTree(points_world).query(cloud[live], k=1)
    near = np.zeros(affordance.shape, bool)
    near[live] = d < radius_m
    regions, _ = ndimage.label(live)
    hit = np.unique(regions[near])
    out = affordance.copy()
    out[np.isin(regions, hit[hit > 0])] = 0.0
    return out


def _first_executable(cell: PickingCell, planner: str, obs: Observation, affordance: np.ndarray,
                      boundary: np.ndarray | None = None):
    """Plan and walk the ranking; returns (grasp or None, candidates, tried, skipped counts, the plan's
    object map)."""
    gripper, cfg = cell.gripper, cell.config
    candidates, plan_mode, objects = _plan(planner, obs, affordance, gripper, cfg.planner, cell.T_home, boundary)
    chosen, tried, skipped = None, 0, {}
    fallback_done = plan_mode != "multi"
    k = 0
    while chosen is None:
        if k >= len(candidates):
            if fallback_done:
                break
            candidates = candidates + plan_single(obs, affordance, gripper, cfg.planner, cell.T_home)
            fallback_done = True
            continue
        g = candidates[k]
        k += 1
        tried += 1
        why = cell.precheck(g)
        if why is None:
            chosen = g
            break
        skipped[why] = skipped.get(why, 0) + 1
        if g.mode == "single" and why == "collision":
            # a single cup may turn about its own axis, then also tilt about its contact point: swing
            # the rest of the gripper clear (of a wall, say)
            chosen = next((v for v in single_cup_variants(g, gripper.cups, cfg.approach_tilt_deg)
                           if cell.precheck(v) is None), None)
    return chosen, len(candidates), tried, skipped, objects


def plan_single(observation: Observation, affordance: np.ndarray, gripper: GripperSpec, config: PlannerConfig,
                T_world_tcp_current: np.ndarray) -> list[Grasp]:
    """The paper's single-object baseline (its ref. [39]): the planner's own single-cup fallback.

    Ranked grasps, best first: the highest-affordance points, each with the cup that reaches it by the
    least motion, after the planner's refinement. Until the planner has a single-cup option this calls
    :func:`multicup.plan` with a voxel threshold no voxel can reach, so the multi-cup search finds
    nothing and the pipeline takes its single-cup path (same normals, checks and refinement).
    """
    # the seal check would only annotate these grasps (a single cup is never switched off): skip it
    single_only = config.without_seal_check().model_copy(update={"single_cup_only": True})
    result = plan(observation, affordance, gripper, single_only, T_world_tcp_current)
    return ([result.best] if result.best is not None else []) + list(result.alternatives)


def cell_planner_config(planner: str, config: PlannerConfig) -> PlannerConfig:
    """The planner settings of a cell planner: ``multi-j`` is ``config`` with the paper's checks and
    ranking (no seal check, no expected-object ranking); the others use ``config`` as it is."""
    return config.without_seal_check() if planner == "multi-j" else config


def _plan(planner: str, obs: Observation, affordance: np.ndarray, gripper: GripperSpec, config: PlannerConfig,
          T_home: np.ndarray, boundary: np.ndarray | None = None) -> tuple[list[Grasp], str, ObjectMap | None]:
    if planner == "single":
        return plan_single(obs, affordance, gripper, config, T_home), "single", None
    result = plan(obs, affordance, gripper, cell_planner_config(planner, config), T_home, boundary=boundary)
    grasps = ([result.best] if result.best is not None else []) + list(result.alternatives)
    return grasps, result.mode, result.objects
