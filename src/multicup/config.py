"""Planner settings as validated, frozen data (paper defaults)."""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from multicup.errors import settings_error


class PlannerConfig(BaseModel):
    """Settings of the multi-cup planner. Defaults are the paper's (Sec. 6) unless noted.

    Attributes
    ----------
    voxel_size_m : float, metres
        Voxel grid cell size ``l`` (paper 0.005).
    voxel_point_threshold : int
        A cell is occupied when it holds more than this many affordable points (paper 10).
    angle_step_deg : float, degrees
        Sampling interval ``Delta alpha`` of normals, gripper axes and gamma (paper 5).
    eps1_deg : float, degrees
        Normal direction tolerance ``epsilon_1`` of Eq. 3 (paper 11.5).
    eps2_m : float, metres
        Distance tolerance ``epsilon_2`` of Eq. 4 (paper 0.01).
    top_normal_fraction : float
        Fraction of the unique normal bins (by count) used as entries of the map M (paper 0.1).
    affordance_threshold : float
        A pixel is affordable when its affordance is above this (paper: > 0; ours 0.5 by default,
        since network outputs are never exactly 0).
    backend : "sparse" | "dense"
        Convolution backend; both give identical candidates.
    encoding : "bitmask" | "decimal"
        Cup-ID kernel encoding: exact integer ``2^i`` (default) or the paper's ``10^-i``.
    device : str
        Torch device of the dense backend ("cpu" or "cuda").
    dense_chunk_cells : int
        Bound on orientations x grid cells per dense convolution chunk (memory).
    workers : int
        Threads for the planner's independent stages: with 2 (default) the clustering and the k-d tree
        run beside the convolution and decoding (numpy releases the GIL); 1 runs everything in order.
        The result does not depend on it.
    disabled_cup_check : bool
        Beyond the paper: reject grasps where the surface under a disabled cup rises into it.
    collision_tolerance_m : float, metres
        Height above the cup plane that a point under a disabled cup may reach.
    max_alternatives : int
        Ranked alternatives returned beside the best grasp.
    max_exact_checks : int
        Ranked candidates materialised and checked exactly (Eq. 3, Eq. 4, collisions) at most.
    single_cup_only : bool
        Skip the multi-cup search: the paper's single-object baseline (highest affordance, the cup that
        reaches it with the least motion).
    refine : bool
        Beyond the paper: sub-voxel refinement of the returned grasps (axis from the footprint planes of
        the active cups, TCP onto the surface), kept only when it passes the checks again.
    refine_max_angle_deg : float, degrees
        With refinement on, returned grasps must have their active cups' footprint normals within this
        mean angle of the final axis (a quality gate on top of Eq. 3's ``eps1``), unless no grasp with
        as many objects (``maxObj``) does: the gate never lets a tighter fit outrank a grasp that
        holds more objects.
    refine_search_m : float, metres
        With refinement on, also refine from TCPs shifted by up to ``refine_search_steps`` steps of this
        along the gripper's x and y axes, keeping the best footprint fit (0, the default: off). It fits
        the sensed surface better but, on synthetic scenes, not the true one (``docs/evaluation/report.md``).
        Planning refuses settings that would move a cup by more than one cup radius.
    refine_search_steps : int
        Steps of the lateral search each way (1: a 3 x 3 grid of TCPs).
    refine_search_yaw_deg : float, degrees
        With the lateral search, also turn each start pose by +- this about the gripper axis (0: no turn).
    exploit_symmetry : bool
        Beyond the paper: sample gamma over one symmetry period of the gripper (half a turn for the
        two-cup gripper, a quarter for the four-cup one); the rest repeats the same cup positions.
    prefer_more_cups : bool
        Beyond the paper: at equal ``maxObj``, rank grasps with more active cups first.
    rank_normal_alignment : bool
        Beyond the paper: add ``J_align`` to ``J``, preferring contacts that face the gripper squarely.
    normal_step_px, normal_window_px : int, pixels
        Image-space normal estimation (central-difference half step, smoothing window).
    boundary_threshold : float in [0, 1]
        Beyond the paper: with an object-boundary map given to the planner (``plan(..., boundary=)``,
        the network's boundary head), the clustering also cuts its regions where the boundary
        probability exceeds this. 1.0 never cuts (paper mode). 0.7 was chosen on validation scenes
        (``docs/objects.md``).
    merge_across_gaps : bool
        Beyond the paper: regions on one plane across a gap of missing depth merge into one object
        (the rule: :func:`multicup.planner.gaps.merge_across_gaps`); off in paper mode.
    leak_cup_radii : float, cup radii
        Beyond the paper, with a boundary map: regions that the boundary cut separates except through
        leaks narrower than twice this many cup radii (in pixels at the regions' depth) are split, so that
        a seam found along most of its length still separates two objects (:mod:`multicup.planner.leaks`);
        0 = never; off in paper mode.
    min_object_footprints : float, cup footprints
        Beyond the paper: a region with fewer affordable pixels than this many cup footprints (the
        image area of one cup, ``pi (f r / z)^2``, averaged over the region) is a fragment of a face
        (sensor noise cut it off), not an object: it joins the nearest larger region within one cup
        radius, else belongs to no object (:func:`multicup.planner.clustering.absorb_fragments`). Without
        it a cup on such a speck counts as a second object. 0 = off (paper mode); 1 was chosen on
        validation scenes (``docs/objects.md``).
    seal_check : bool
        Beyond the paper: check every active cup's rim on the sensed depth (:mod:`multicup.planner.seal`)
        and switch off the cups that fail; a multi-cup grasp left with fewer than two cups is dropped
        (:mod:`multicup.planner.expected`). Off in paper mode.
    rank_expected_objects : bool
        Beyond the paper: rank multi-cup grasps by the expected number of objects delivered (from the
        calibrated seal probabilities), near-ties toward the safer grasp, then as before. Off in paper
        mode (``maxObj`` first).
    seal_rim_fraction : float
        Radius of the checked ring as a fraction of the cup radius (the lip's contact line; chosen on
        validation seeds of the cell among 0.9-1.25, by the likelihood of the cell's outcomes).
    seal_ring_points : int
        Points on the ring.
    seal_max_deformation_m : float, metres
        SuctionNet's ``D_max``: the ring's RMS deformation at which the seal score reaches 0.
    seal_logit_intercept, seal_logit_score, seal_logit_tilt, seal_logit_offset, seal_logit_standoff,
    seal_logit_incomplete, seal_logit_other_object : float
        The calibrated probability that a cup seals in the cell, ``1 / (1 + exp(-z))`` with ``z`` = the
        intercept + the coefficients times the ring's seal score, rim tilt (degrees), largest ring offset
        (mm), standoff spread (mm), incomplete ring (0/1) and another object under the ring (0/1); fitted
        on validation seeds of the cell (``docs/sealing.md``). Signs: the score's >= 0, the others <= 0.
    seal_min_probability : float in [0, 1]
        A cup whose probability is lower fails the check (0.5: more likely to leak than to seal).
    expected_tie : float, objects
        Grasps whose expected objects lie within this of the best of their run are near-ties, ordered
        by the probability of holding anything (safer first), then by ``J``.
    working_pixel_m : float or None, metres
        Beyond the paper: the pixel footprint the planner works at (:mod:`multicup.geometry.decimate`).
        An image whose pixels are much finer (a 1280x720 or larger frame of a bin) keeps every f-th row
        and column first, ``f`` the integer nearest ``working_pixel_m / (median depth / fx)``, so that the
        plan's cost follows the scene, not the camera; a 640x480 frame of a bin at 0.5-0.8 m
        (0.8-1.3 mm pixels) keeps every pixel. None (paper mode) plans at the input resolution.
        Default 0.001: the pitch the paper's 10-points-per-voxel threshold was set at.
    workspace_m : (x0, y0, z0, x1, y1, z1) float or None, metres, world frame
        Beyond the paper: an axis-aligned box (inclusive). Points outside are not affordable, and no
        returned grasp has an active cup centre outside (:mod:`multicup.planner.limits`).
    roi_px : (u0, v0, u1, v1) int or None, pixels of the input image
        Beyond the paper: a pixel region, columns then rows, inclusive; the same rules as ``workspace_m``
        (a cup centre must project into it).
    auto_workspace : bool
        Beyond the paper: find the support surface and a container's walls and rim from the depth
        (:mod:`multicup.geometry.surroundings`) and plan only on what lies inside the container and off its
        floor, or above the support and within its extent; no returned grasp has an active cup elsewhere.
        Not used where ``workspace_m`` or the user's instances are given (they rule; ``roi_px`` still
        applies on top). On by default; off in paper mode.
    support_clearance_m : float, metres
        A pixel must lie at least this far above the detected floor or support to be picked (more where
        the floor's own noise is larger: three robust standard deviations of it).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    voxel_size_m: float = Field(0.005, gt=0)
    voxel_point_threshold: int = Field(10, ge=0)
    angle_step_deg: float = Field(5.0, gt=0, le=45)
    eps1_deg: float = Field(11.5, gt=0, lt=90)
    eps2_m: float = Field(0.01, gt=0)
    top_normal_fraction: float = Field(0.1, gt=0, le=1)
    affordance_threshold: float = Field(0.5, ge=0, lt=1)
    backend: Literal["sparse", "dense"] = "sparse"
    encoding: Literal["bitmask", "decimal"] = "bitmask"
    device: str = "cpu"
    dense_chunk_cells: int = Field(50_000_000, gt=0)
    workers: int = Field(2, ge=1, le=2)
    disabled_cup_check: bool = True
    collision_tolerance_m: float = Field(0.002, ge=0)
    max_alternatives: int = Field(20, ge=0)
    max_exact_checks: int = Field(8192, ge=1)
    single_cup_only: bool = False
    refine: bool = True
    refine_max_angle_deg: float = Field(5.0, gt=0, le=90)
    refine_search_m: float = Field(0.0, ge=0, le=0.02)
    refine_search_steps: int = Field(1, ge=1, le=4)
    refine_search_yaw_deg: float = Field(0.0, ge=0, le=15)
    exploit_symmetry: bool = True
    prefer_more_cups: bool = True
    rank_normal_alignment: bool = True
    normal_step_px: int = Field(2, ge=1)
    normal_window_px: int = Field(5, ge=1)
    boundary_threshold: float = Field(0.7, ge=0, le=1)
    merge_across_gaps: bool = True
    min_object_footprints: float = Field(1.0, ge=0, le=10)
    leak_cup_radii: float = Field(1.0, ge=0, le=10)
    seal_check: bool = True
    rank_expected_objects: bool = True
    seal_rim_fraction: float = Field(0.9, gt=0, le=1.5)
    seal_ring_points: int = Field(24, ge=3, le=360)
    seal_max_deformation_m: float = Field(0.002, gt=0)
    seal_logit_intercept: float = 5.0345
    seal_logit_score: float = Field(0.0, ge=0)
    seal_logit_tilt: float = Field(-0.29, le=0)
    seal_logit_offset: float = Field(-0.0652, le=0)
    seal_logit_standoff: float = Field(-0.3686, le=0)
    seal_logit_incomplete: float = Field(-0.5698, le=0)
    seal_logit_other_object: float = Field(-8.8901, le=0)
    seal_min_probability: float = Field(0.5, ge=0, le=1)
    expected_tie: float = Field(0.05, gt=0, le=1)
    working_pixel_m: float | None = Field(0.001, gt=0, le=0.05)
    workspace_m: tuple[float, float, float, float, float, float] | None = None
    roi_px: tuple[int, int, int, int] | None = None
    auto_workspace: bool = True
    support_clearance_m: float = Field(0.005, ge=0, le=0.1)

    @field_validator("device")
    @classmethod
    def _device_name(cls, v: str) -> str:
        """A torch device name: ``cpu``, ``cuda``, ``cuda:N`` or ``mps`` (whether it exists is checked
        where the dense backend starts, :func:`multicup.planner.convolution.check_device`)."""
        import re

        if not re.fullmatch(r"cpu|cuda(:[0-9]+)?|mps", v):
            raise ValueError(f"device must be 'cpu', 'cuda', 'cuda:N' or 'mps', got {v!r}")
        return v

    @field_validator("workspace_m")
    @classmethod
    def _box(cls, v):
        """Finite corners with ``x0 < x1``, ``y0 < y1``, ``z0 < z1``."""
        if v is None:
            return v
        if not all(np.isfinite(x) for x in v):
            raise ValueError(f"workspace_m must be finite, got {list(v)}")
        if not (v[0] < v[3] and v[1] < v[4] and v[2] < v[5]):
            raise ValueError(f"workspace_m must be x0,y0,z0,x1,y1,z1 with each min below its max, got {list(v)}")
        return v

    @field_validator("roi_px")
    @classmethod
    def _roi(cls, v):
        """Pixels ``u0 <= u1``, ``v0 <= v1``, none negative."""
        if v is None:
            return v
        if min(v) < 0 or v[0] > v[2] or v[1] > v[3]:
            raise ValueError(f"roi_px must be u0,v0,u1,v1 (columns then rows, inclusive) with u0 <= u1, v0 <= v1, "
                             f"none negative, got {list(v)}")
        return v

    def without_seal_check(self) -> "PlannerConfig":
        """These settings with the paper's checks and ranking: no per-cup seal check, no expected-object
        ranking (``maxObj`` first, then ``J``); everything else as it is."""
        return self.model_copy(update={"seal_check": False, "rank_expected_objects": False})

    @classmethod
    def paper(cls, **overrides) -> "PlannerConfig":
        """The paper-faithful configuration: decimal encoding, full gamma circle, the paper's ranking order,
        no disabled-cup check, no refinement, the paper's clustering (no boundary cut, no merge across
        gaps of missing depth, no fragment rule), the paper's checks and ranking only (no seal check,
        ``maxObj`` before ``J``), the input's resolution (no working resolution) and no detected
        workspace (no support or container detection)."""
        base = dict(encoding="decimal", disabled_cup_check=False, exploit_symmetry=False, prefer_more_cups=False,
                    refine=False, rank_normal_alignment=False, boundary_threshold=1.0, merge_across_gaps=False,
                    min_object_footprints=0.0, leak_cup_radii=0.0, seal_check=False,
                    rank_expected_objects=False, working_pixel_m=None, auto_workspace=False)
        base.update(overrides)
        return make_config(**base)


def make_config(**kwargs) -> PlannerConfig:
    """Build a :class:`PlannerConfig`; invalid values raise a one-line :class:`ConfigError`."""
    try:
        return PlannerConfig(**kwargs)
    except ValidationError as exc:
        raise settings_error(exc, "invalid planner setting") from None
