"""Tunables of the analytic affordance (:class:`AnalyticParams`).

One frozen pydantic model, the settings of :func:`multicup.affordance.analytic.analytic_affordance`:
the seal, stability and clearance tests of the label model's single-cup reference tool, the
preprocessing, the segmentation-free regions, the workspace and the evaluation stride. The values and
their reasons are in ``docs/affordance.md``.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator

__all__ = ["AnalyticParams"]


class AnalyticParams(BaseModel):
    """Tunables of the analytic method (SI units). Frozen; an unknown key fails.

    Defaults are the values documented, with reasons, in ``docs/affordance.md``.

    The cup and body dimensions (``cup_radius``, ``cup_length``, ``body_radius``, ``body_length``)
    describe the label model's *single-cup reference tool*: the tool whose seal and clearance the
    labels score, recorded with the shipped network weights (they were trained on labels of exactly
    this tool). They are not the picking cell's gripper: ``body_length`` (0.10 m) is not the cell
    gripper's body length, whose dimensions live in the gripper YAML files. Changing them changes the
    labels (and so the meaning of the shipped weights), not the gripper.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    # seal
    cup_radius: float = Field(0.010, gt=0.0, le=0.2, description="m, radius of the cup's rim")
    rim_samples: int = Field(48, ge=8, le=360, description="points on the rim circle")
    flatness_tolerance: float = Field(0.003, gt=0.0, le=0.05, description="m, max rim deviation from the tangent plane")
    max_invalid_rim_fraction: float = Field(0.1, ge=0.0, lt=0.5, description="rim share allowed on depth holes")
    stability_floor: float = Field(0.5, ge=0.0, lt=1.0, description="quality of a sealing pixel at the object's rim")
    # approach
    cup_length: float = Field(0.02, gt=0.0, le=0.5, description="m, cup height along the normal")
    body_radius: float = Field(0.035, gt=0.0, le=0.5, description="m, gripper body radius")
    body_length: float = Field(
        0.10, ge=0.0, le=2.0,
        description="m, body length of the single-cup reference tool checked above the cup (not the cell gripper's)",
    )
    body_ring_samples: int = Field(16, ge=4, le=128, description="samples on the body's outer ring")
    body_height_samples: int = Field(3, ge=1, le=32, description="rings along the body")
    collision_margin: float = Field(0.003, ge=0.0, le=0.05, description="m, depth slack before a sample collides")
    cone_half_angle_deg: float = Field(60.0, gt=0.0, le=90.0, description="deg, reachable cone around world +z")
    # preprocessing and normals
    fill_window: int = Field(5, ge=1, le=31, description="px, fill holes with >= half of this window valid (1 = off)")
    smooth_window: int = Field(5, ge=1, le=31, description="px, box filter of the surface seen by the rim (1 = off)")
    normal_step: int = Field(2, ge=1, le=16, description="px, half-distance of the central differences")
    normal_window: int = Field(5, ge=1, le=31, description="px, box filter before the differences")
    # segmentation-free regions
    depth_jump: float = Field(0.005, gt=0.0, le=0.5, description="m, depth step between neighbours = jump edge")
    jump_slope_deg: float = Field(75.0, ge=0.0, lt=90.0, description="deg, steepest face not taken for a jump")
    crease_angle_deg: float = Field(30.0, gt=0.0, lt=180.0, description="deg, normal change = crease edge")
    # workspace
    background_tolerance: float = Field(0.02, ge=0.0, le=0.5, description="m, closer to the empty bin = not affordable")
    # speed
    stride: int = Field(1, ge=1, le=16, description="px, evaluate every stride-th pixel and interpolate")

    @model_validator(mode="after")
    def _check(self) -> "AnalyticParams":
        if self.body_radius < self.cup_radius:
            raise ValueError(f"body_radius ({self.body_radius}) must be >= cup_radius ({self.cup_radius})")
        for name in ("normal_window", "fill_window", "smooth_window"):
            if getattr(self, name) % 2 == 0:
                raise ValueError(f"{name} must be odd, got {getattr(self, name)}")
        return self

