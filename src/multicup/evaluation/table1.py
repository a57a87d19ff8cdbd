"""The paper's Table 1 as a rerunnable evaluation: pose accuracy of planned multi-cup grasps.

For each frame of a dataset, each gripper and each planner mode ("paper": ``PlannerConfig.paper()``,
no refinement; "refined": the default planner), the top 20 ranked grasps (best + 19 alternatives) are
scored per active cup with :mod:`multicup.evaluation.metrics`. Frames with a true segmentation
(synthetic scenes) also get the true objects under each grasp's active cups
(:mod:`multicup.evaluation.object_counts`), and frames with a predicted boundary map the boundary head's
matches against the segmentation's boundary labels.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Iterable

import numpy as np
from scipy.spatial import cKDTree

from multicup.config import PlannerConfig
from multicup.evaluation.metrics import grasp_errors, mean_sd
from multicup.evaluation.object_counts import grasp_object_counts, labelled_surface
from multicup.geometry.transforms import apply_transform
from multicup.gripper import GripperSpec
from multicup.planner.pipeline import plan
from multicup.types import Observation, Plan

#: The paper's Table 1: (position mean m, position SD m, orientation mean deg, orientation SD deg).
PAPER_TABLE1 = {
    ("suction-fcn", "two-cup"): (6.28e-3, 0.80e-4, 4.50, 6.94),
    ("suction-fcn", "four-cup"): (5.94e-3, 0.23e-4, 5.04, 11.00),
    ("suctionnet", "two-cup"): (7.67e-3, 2.43e-4, 4.66, 6.30),
    ("suctionnet", "four-cup"): (7.64e-3, 1.41e-4, 4.59, 6.98),
    ("synthetic", "two-cup"): (2.88e-3, 0.18e-4, 2.85, 10.2),
    ("synthetic", "four-cup"): (2.30e-3, 0.07e-4, 2.68, 8.07),
}
#: The paper's synthetic rows are its noise-free condition: shown beside ``--noise-free`` too.
PAPER_TABLE1 |= {("synthetic-noise-free", g): PAPER_TABLE1["synthetic", g] for g in ("two-cup", "four-cup")}
#: The lateral search of ``multicup.planner.refine`` as evaluated (``--refine-search``): half a voxel each
#: way on a 3 x 3 grid, and +- 2.5 deg (half the angle step) about the axis.
SEARCH = {"refine_search_m": 0.0025, "refine_search_steps": 1, "refine_search_yaw_deg": 2.5}
MODES = {"paper": PlannerConfig.paper, "refined": PlannerConfig, "search": lambda: PlannerConfig(**SEARCH)}
N_EVALUATED = 20
#: Per-cup errors also measured against the noise-free surface where a frame has one.
TRUE_KEYS = ("position_error_m", "orientation_error_deg", "plane_offset_m")
#: The dataset name of synthetic scenes in the paper's SG-U-Net++ condition (``--noise-free``: planned on
#: ``depth_clean``, scored against it).
NOISE_FREE = "synthetic-noise-free"
#: The layout of a synthetic scene whose metadata has no ``"layout"`` (scenes made before ``--layout``).
SCENE_LAYOUT_WHEN_UNRECORDED = "drop"


@dataclass(frozen=True)
class EvalFrame:
    """One frame to evaluate.

    Attributes
    ----------
    name : str
    observation : Observation
    affordance : (H, W) float32 in [0, 1]
    background : (H, W, 3) uint8 or (H, W) depth, for the overlay
    region : (H, W) bool, the pixels whose points form the metric cloud (valid depth inside the workspace)
    note : str, how the affordance was obtained
    truth_depth : (H, W) float32, metres, or None: the noise-free depth (synthetic scenes); when given,
        every cup is also scored against the true surface (the ``*_true`` keys of the cup rows)
    segmentation : (H, W) int, or None: the true segmentation (-1 background, 0 bin, k >= 1 object k);
        when given with ``surface_depth``, every grasp gets its true object counts
    surface_depth : (H, W) float32, metres, or None: the full noise-free depth the footprint rule reads
        (``depth_clean``, not restricted to the workspace)
    layout : str or None: the scene layout (``drop``, ``packed``, ``mixed``) of a synthetic scene
    boundary : (H, W) float32 in [0, 1], or None: the affordance source's object-boundary probability
    """

    name: str
    observation: Observation
    affordance: np.ndarray
    background: np.ndarray
    region: np.ndarray
    note: str = ""
    truth_depth: np.ndarray | None = None
    segmentation: np.ndarray | None = None
    surface_depth: np.ndarray | None = None
    layout: str | None = None
    boundary: np.ndarray | None = None


@dataclass
class EvalResult:
    """Everything an evaluation measured (JSON-ready through :meth:`to_dict`)."""

    dataset: str
    frames: list[str] = field(default_factory=list)
    skipped: list[dict] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    grasps: list[dict] = field(default_factory=list)
    cups: list[dict] = field(default_factory=list)
    #: frame -> layout, for the frames that have one (synthetic scenes)
    layouts: dict[str, str] = field(default_factory=dict)
    #: per frame with a boundary map: ``{"frame", "pred", "pred_matched", "true", "true_matched"}`` over all
    #: pixels, and the same counts over the valid-depth pixels under ``"valid"``
    boundary: list[dict] = field(default_factory=list)

    def to_dict(self) -> dict:
        """The record; ``layouts`` and ``boundary`` only when present, so older records keep their keys."""
        out = {"dataset": self.dataset, "frames": self.frames, "skipped": self.skipped, "notes": self.notes,
               "grasps": self.grasps, "cups": self.cups}
        if self.layouts:
            out["layouts"] = self.layouts
        if self.boundary:
            out["boundary"] = self.boundary
        return out


def plan_frame(frame: EvalFrame, gripper: GripperSpec, config: PlannerConfig) -> Plan:
    """The one place the evaluation calls the planner.

    The frame's boundary map (None for sources without one) goes to the planner, which cuts its object
    regions there (``PlannerConfig.boundary_threshold``).
    """
    return plan(frame.observation, frame.affordance, gripper, config, boundary=frame.boundary)


def evaluate(
    dataset: str,
    frames: Iterable[EvalFrame],
    grippers: list[GripperSpec],
    modes: list[str],
    on_plan: Callable[[EvalFrame, GripperSpec, str, Plan], None] | None = None,
    progress: Callable[[], None] | None = None,
    boundary_matches: Callable[..., dict] | None = None,
) -> EvalResult:
    """Plan on every frame with every gripper and mode; score the top 20 grasps per active cup.

    ``boundary_matches(pred, label, valid=...) -> {"pred", "pred_matched", "true", "true_matched"}``
    (:func:`multicup.affordance.metrics.boundary_matches`, passed in by the CLI) scores the boundary map of each frame that has one and a segmentation, against
    :func:`multicup.affordance.boundaries.boundary_labels`, over all pixels and over the valid-depth
    pixels (``"valid"``), as the training's validation does.
    """
    res = EvalResult(dataset)
    for fr in frames:
        res.frames.append(fr.name)
        if fr.note and fr.note not in res.notes:
            res.notes.append(fr.note)
        if fr.layout is not None:
            res.layouts[fr.name] = fr.layout
        surface = None
        if fr.segmentation is not None and fr.surface_depth is not None:
            surface = labelled_surface(fr.surface_depth, fr.segmentation, fr.observation.intrinsics,
                                       fr.observation.T_world_camera)
        if fr.segmentation is not None and fr.boundary is not None and boundary_matches is not None:
            from multicup.affordance.boundaries import boundary_labels

            label = boundary_labels(fr.segmentation)
            every = boundary_matches(fr.boundary, label)
            valid = boundary_matches(fr.boundary, label, valid=fr.observation.depth > 0)
            res.boundary.append({"frame": fr.name, **{k: int(v) for k, v in every.items()},
                                 "valid": {k: int(v) for k, v in valid.items()}})
        cloud = fr.observation.intrinsics.unproject(fr.observation.depth)
        pts = apply_transform(fr.observation.T_world_camera, cloud[fr.region & (fr.observation.depth > 0)])
        tree = cKDTree(pts)
        truth = None
        if fr.truth_depth is not None:
            td = fr.truth_depth
            tpts = apply_transform(fr.observation.T_world_camera, fr.observation.intrinsics.unproject(td)[td > 0])
            truth = (tpts, cKDTree(tpts))
        for g in grippers:
            for mode in modes:
                t0 = time.perf_counter()
                p = plan_frame(fr, g, MODES[mode]())
                t_plan = time.perf_counter() - t0
                grasps = ([p.best] if p.best else []) + p.alternatives[: N_EVALUATED - 1]
                err = grasp_errors(grasps, pts, g.cups, g.cup_radius_m, tree)
                true_rows = grasp_errors(grasps, truth[0], g.cups, g.cup_radius_m, truth[1]).rows() if truth else None
                for i, gr in enumerate(grasps):
                    res.grasps.append({
                        "frame": fr.name, "gripper": g.name, "mode": mode, "rank": i, "plan_mode": p.mode,
                        "n_objects": gr.n_objects, "n_active": int(gr.active_cups.sum()),
                        "refined": gr.refined, "plan_time_s": t_plan,
                    })
                    if surface is not None:
                        res.grasps[-1]["objects"] = grasp_object_counts(
                            gr, fr.segmentation, fr.observation.intrinsics, fr.observation.T_world_camera,
                            surface, g.cup_radius_m)
                if not grasps:
                    res.grasps.append({"frame": fr.name, "gripper": g.name, "mode": mode, "rank": -1,
                                       "plan_mode": p.mode, "plan_time_s": t_plan})
                for j, row in enumerate(err.rows()):
                    row.update({"frame": fr.name, "gripper": g.name, "mode": mode})
                    if true_rows is not None:
                        row.update({f"{k}_true": true_rows[j][k] for k in TRUE_KEYS})
                    res.cups.append(row)
                if on_plan is not None:
                    on_plan(fr, g, mode, p)
                if progress is not None:
                    progress()
    return res


def summarise_table1(res: EvalResult, gripper: str, mode: str) -> dict:
    """Mean (SD) of the per-cup errors and the per-grasp rates for one gripper and mode."""
    cups = [c for c in res.cups if c["gripper"] == gripper and c["mode"] == mode]
    grasps = [g for g in res.grasps if g["gripper"] == gripper and g["mode"] == mode]
    real = [g for g in grasps if g["rank"] >= 0]
    frames = {g["frame"] for g in grasps}
    multi_frames = {g["frame"] for g in grasps if g["plan_mode"] == "multi"}
    times = {(g["frame"]): g["plan_time_s"] for g in grasps}
    out = {"frames": len(frames), "grasps": len(real), "cups": len(cups)}
    for key in TRUE_KEYS:
        out[key] = mean_sd([c[key] for c in cups])
        out[f"{key}_true"] = mean_sd([c[f"{key}_true"] for c in cups if f"{key}_true" in c])
    out["multi_rate"] = len(multi_frames) / max(len(frames), 1)
    out["objects_per_grasp"] = float(np.mean([g["n_objects"] for g in real])) if real else float("nan")
    out["active_cups_per_grasp"] = float(np.mean([g["n_active"] for g in real])) if real else float("nan")
    out["refined_fraction"] = float(np.mean([g["refined"] for g in real])) if real else float("nan")
    out["plan_time_s"] = float(np.mean(list(times.values()))) if times else float("nan")
    return out
