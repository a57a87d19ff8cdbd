"""The frames benchmark: the planner on real, labelled frames (``multicup evaluate --dataset frames``).

Per frame, gripper and affordance backend: where the active cups of the best grasp and of every returned
grasp land (on a labelled object, the support surface, the container, elsewhere), whether the best grasp
claims the true number of objects, how many labelled objects offer at least one cup footprint of
affordable pixels (coverage), what share of the affordable pixels lie on no labelled object, and the
time of the maps and of the plan. The planner runs with its default :class:`~multicup.config.PlannerConfig`
(the workspace detected from the depth, no masks, no limits) unless given another; coverage and the
unlabelled share are measured on the affordance the planner uses (inside the detected workspace), the
unlabelled share also on the backend's raw maps. The frames come from :func:`multicup.datasets.frames.read_frames`. The report is
:mod:`multicup.evaluation.frames_report`.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Callable, Iterable, Mapping, Sequence

import numpy as np
from scipy import ndimage

from multicup.config import PlannerConfig
from multicup.datasets.frames import SUPPORT_CONTAINER, SUPPORT_SURFACE, RealFrame
from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.gripper import GripperSpec
from multicup.planner.limits import cup_pixels
from multicup.planner.pipeline import plan as plan_grasp
from multicup.types import Grasp, Observation, Plan

#: Where a cup centre lands, in the order of the report's columns.
CATEGORIES = ("object", "support", "container", "elsewhere")
#: The backends the benchmark compares: the shipped network and the network-free one.
BACKENDS = ("model", "analytic")


def categorise_cups(points_world: np.ndarray, intrinsics: Intrinsics, T_world_camera: np.ndarray,
                    instances: np.ndarray, support: np.ndarray | None = None) -> tuple[str, ...]:
    """The :data:`CATEGORIES` entry of each cup centre.

    Parameters
    ----------
    points_world : (K, 3) float, metres, world frame
    intrinsics, T_world_camera : the frame's camera
    instances : (H, W) int, 0 = no object
    support : (H, W) uint8 (1 = support, 2 = container) or None (no support labels: every pixel that is
        not on an object is "elsewhere")

    Returns
    -------
    tuple of K str: "object" (instances > 0), "support" (support == 1), "container" (support == 2),
    "elsewhere" (anything else, outside the image included)
    """
    out = []
    for v, u in cup_pixels(points_world, intrinsics, T_world_camera):
        if v < 0:
            out.append("elsewhere")
        elif instances[v, u] > 0:
            out.append("object")
        elif support is not None and support[v, u] == SUPPORT_SURFACE:
            out.append("support")
        elif support is not None and support[v, u] == SUPPORT_CONTAINER:
            out.append("container")
        else:
            out.append("elsewhere")
    return tuple(out)


def true_object_count(grasp: Grasp, intrinsics: Intrinsics, T_world_camera: np.ndarray, instances: np.ndarray) -> int:
    """The number of distinct instance labels > 0 under the grasp's active cup centres."""
    px = cup_pixels(np.asarray(grasp.cup_centers)[np.asarray(grasp.active_cups, bool)], intrinsics, T_world_camera)
    ids = {int(instances[v, u]) for v, u in px if v >= 0}
    return len(ids - {0})


def _disk(radius_px: float) -> np.ndarray:
    r = int(np.floor(radius_px))
    dv, du = np.mgrid[-r:r + 1, -r:r + 1]
    return dv * dv + du * du <= radius_px * radius_px + 1e-9


def object_coverage(affordance: np.ndarray, instances: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics,
                    cup_radius_m: float, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """Which labelled objects offer one cup footprint of affordable pixels.

    Object ``k`` is covered when some pixel ``p`` of it has every pixel of the cup's disk around ``p``
    affordable (``affordance > threshold``) and on ``k``: the binary erosion of that region by the disk is
    not empty. The disk's radius is ``cup_radius_m * fx / d`` pixels, ``d`` the median valid depth of ``k``
    (an object without valid depth is not covered).

    Parameters
    ----------
    affordance : (H, W) float in [0, 1]
    instances : (H, W) int, 0 = no object
    depth : (H, W) float, metres, 0 = invalid
    intrinsics : Intrinsics
    cup_radius_m : float, metres
    threshold : float, the planner's affordance threshold

    Returns
    -------
    object_ids : (L,) int64, the labels > 0, ascending
    covered : (L,) bool
    """
    ok = np.asarray(affordance) > threshold
    ids, covered = [], []
    for k0, sl in enumerate(ndimage.find_objects(np.asarray(instances, np.int64))):
        if sl is None:
            continue
        on_k = instances[sl] == k0 + 1
        d = depth[sl][on_k]
        d = d[d > 0]
        ids.append(k0 + 1)
        if d.size == 0:
            covered.append(False)
            continue
        disk = _disk(cup_radius_m * intrinsics.fx / float(np.median(d)))
        region = ok[sl] & on_k
        if region.sum() < disk.sum():
            covered.append(False)
            continue
        covered.append(bool(ndimage.binary_erosion(region, structure=disk, border_value=0).any()))
    return np.array(ids, np.int64), np.array(covered, bool)


def unlabelled_affordance(affordance: np.ndarray, depth: np.ndarray, instances: np.ndarray,
                          threshold: float) -> tuple[int, int]:
    """``(affordable, unlabelled)``: the pixels with ``affordance > threshold`` and valid depth, and those of
    them with ``instances == 0``."""
    aff = (np.asarray(affordance) > threshold) & (np.asarray(depth) > 0)
    return int(aff.sum()), int((aff & (np.asarray(instances) == 0)).sum())


@dataclass(frozen=True)
class PlanRow:
    """One plan: a frame, a gripper, a backend.

    Attributes
    ----------
    frame, gripper, backend : str
    mode : "multi" | "single" | "none"
    n_grasps : int, best + alternatives
    plan_ms : float, milliseconds, wall time of the :func:`multicup.plan` call
    plan_total_ms : float, milliseconds, ``Plan.timing_ms["total"]``
    best_cups : tuple of str (:data:`CATEGORIES`) of the best grasp's active cups, or None (unlabelled)
    all_cups : the same over every returned grasp's active cups, or None
    claimed : int or None, the best grasp's ``n_objects`` (None: no grasp)
    true : int or None, distinct instance labels under its active cups (None: no grasp or unlabelled)
    """

    frame: str
    gripper: str
    backend: str
    mode: str
    n_grasps: int
    plan_ms: float
    plan_total_ms: float
    best_cups: tuple[str, ...] | None
    all_cups: tuple[str, ...] | None
    claimed: int | None
    true: int | None

    @property
    def agree(self) -> bool | None:
        """claimed == true, or None where either is unknown."""
        return None if self.claimed is None or self.true is None else self.claimed == self.true


@dataclass(frozen=True)
class MapsRow:
    """One backend's maps of one frame: time, affordable pixels and those on no object (None: unlabelled frame),
    in the raw maps and in the planned affordance (the raw maps inside the detected workspace; the raw
    counts again when the planner detected none)."""

    frame: str
    backend: str
    maps_ms: float
    n_affordable_raw: int
    n_unlabelled_raw: int | None
    n_affordable: int
    n_unlabelled: int | None


@dataclass(frozen=True)
class CoverageRow:
    """Coverage of one frame's labelled objects by one backend, for one gripper's cup radius."""

    frame: str
    gripper: str
    backend: str
    cup_radius_m: float
    n_objects: int
    n_covered: int


@dataclass(frozen=True)
class FrameInfo:
    """What the report says about a frame: ``shape`` (H, W), labels present, labelled objects."""

    name: str
    shape: tuple[int, int]
    labelled: bool
    support_labelled: bool
    n_objects: int | None


@dataclass(frozen=True)
class FramesResult:
    """Every row of the frames benchmark (:func:`evaluate_frames`); totals in
    :func:`multicup.evaluation.frames_report.totals`."""

    frames: tuple[FrameInfo, ...]
    grippers: tuple[str, ...]
    backends: tuple[str, ...]
    threshold: float
    plans: tuple[PlanRow, ...]
    maps: tuple[MapsRow, ...]
    coverage: tuple[CoverageRow, ...]

    def rows_dict(self) -> dict:
        """The rows as JSON-ready lists (``agree`` added to each plan row)."""
        return {"frames": [asdict(f) for f in self.frames],
                "plans": [asdict(r) | {"agree": r.agree} for r in self.plans],
                "maps": [asdict(r) for r in self.maps], "coverage": [asdict(r) for r in self.coverage]}


#: ``on_plan(frame, gripper, backend, plan, affordance)``, called after each plan (e.g. for an overlay).
OnPlan = Callable[[RealFrame, GripperSpec, str, Plan, np.ndarray], None]


def _default_maps_fns(backends: Sequence[str], weights) -> dict[str, Callable]:
    # multicup.io.frame_source.frame_maps builds these for each call; built once here, so
    # that the network is loaded once and its time is inference only
    from multicup.affordance.source import maps_fn

    return {b: maps_fn(b, weights=weights if b == "model" else None) for b in backends}


def evaluate_frames(frames: Iterable[RealFrame], grippers: Sequence[GripperSpec], backends: Sequence[str] = BACKENDS,
                    *, config: PlannerConfig | None = None, weights=None,
                    maps_fns: Mapping[str, Callable] | None = None,
                    on_plan: OnPlan | None = None, progress: Callable[[str], None] | None = None) -> FramesResult:
    """Plan every frame with every gripper on every backend's maps and measure the figures.

    Parameters
    ----------
    frames : RealFrame, e.g. from :func:`multicup.datasets.frames.read_frames`
    grippers : GripperSpec
    backends : "model" and / or "analytic"
    config : PlannerConfig, optional, keyword-only (default: ``PlannerConfig()``, the planner's defaults)
    weights : path, optional, keyword-only, network weights for "model" (default: the shipped ones)
    maps_fns : optional, keyword-only, backend -> ``fn(depth, intrinsics, T_world_camera) -> SourceMaps``
        (default: :func:`multicup.affordance.source.maps_fn` of each backend)
    on_plan : optional, keyword-only, called after each plan
    progress : optional, keyword-only, called with the frame's name after each frame

    Returns
    -------
    FramesResult

    Raises
    ------
    InputError
        A backend without a maps function.
    """
    if maps_fns is None and not set(backends) <= set(BACKENDS):
        raise InputError(f"backends must be among {', '.join(BACKENDS)}, got {', '.join(backends)}")
    if maps_fns is not None and not set(backends) <= set(maps_fns):
        raise InputError(f"maps_fns has no function for backend {sorted(set(backends) - set(maps_fns))[0]!r}")
    cfg = config if config is not None else PlannerConfig()
    thr = float(cfg.affordance_threshold)
    fns = dict(maps_fns) if maps_fns is not None else _default_maps_fns(backends, weights)
    infos, plans, maps_rows, cov_rows = [], [], [], []
    for fr in frames:
        inst = fr.instances
        n_obj = None if inst is None else int(len(np.unique(inst[inst > 0])))
        infos.append(FrameInfo(fr.name, fr.intrinsics.shape, inst is not None, fr.support is not None, n_obj))
        obs = Observation(fr.depth, fr.intrinsics, fr.T_world_camera)
        for backend in backends:
            t0 = time.perf_counter()
            maps = fns[backend](obs.depth, obs.intrinsics, obs.T_world_camera)
            maps_ms = (time.perf_counter() - t0) * 1e3
            aff = np.asarray(maps.affordance, np.float32)
            planned = None
            radii: dict[float, tuple[int, int]] = {}
            for g in grippers:
                t0 = time.perf_counter()
                p = plan_grasp(obs, aff, g, cfg, boundary=maps.boundary)
                plan_ms = (time.perf_counter() - t0) * 1e3
                plans.append(_plan_row(fr, g.name, backend, p, plan_ms))
                if planned is None:  # the workspace depends on the depth only: the same for every gripper
                    planned = aff if p.surroundings is None else np.where(p.surroundings.keep, aff, np.float32(0))
                if inst is not None:
                    r = float(g.cup_radius_m)
                    if r not in radii:
                        ids, cov = object_coverage(planned, inst, obs.depth, obs.intrinsics, r, thr)
                        radii[r] = (len(ids), int(cov.sum()))
                    cov_rows.append(CoverageRow(fr.name, g.name, backend, r, *radii[r]))
                if on_plan is not None:
                    on_plan(fr, g, backend, p, aff)
            planned = aff if planned is None else planned
            if inst is not None:
                counts = (*unlabelled_affordance(aff, obs.depth, inst, thr),
                          *unlabelled_affordance(planned, obs.depth, inst, thr))
            else:
                counts = (int(((aff > thr) & (obs.depth > 0)).sum()), None,
                          int(((planned > thr) & (obs.depth > 0)).sum()), None)
            maps_rows.append(MapsRow(fr.name, backend, maps_ms, *counts))
        if progress is not None:
            progress(fr.name)
    return FramesResult(tuple(infos), tuple(g.name for g in grippers), tuple(backends), thr, tuple(plans),
                        tuple(maps_rows), tuple(cov_rows))


def _plan_row(fr: RealFrame, gripper: str, backend: str, p: Plan, plan_ms: float) -> PlanRow:
    grasps = ([p.best] if p.best is not None else []) + list(p.alternatives)
    best_cups = all_cups = true = None
    if fr.instances is not None:
        def cats(g: Grasp) -> tuple[str, ...]:
            act = np.asarray(g.active_cups, bool)
            return categorise_cups(np.asarray(g.cup_centers)[act], fr.intrinsics, fr.T_world_camera, fr.instances,
                                   fr.support)

        best_cups = cats(p.best) if p.best is not None else ()
        all_cups = tuple(c for g in grasps for c in cats(g))
        if p.best is not None:
            true = true_object_count(p.best, fr.intrinsics, fr.T_world_camera, fr.instances)
    return PlanRow(fr.name, gripper, backend, p.mode, len(grasps), plan_ms, float(p.timing_ms.get("total", np.nan)),
                   best_cups, all_cups, None if p.best is None else int(p.best.n_objects), true)
