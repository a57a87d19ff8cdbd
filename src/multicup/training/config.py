"""Settings, progress events and results of a training run."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import torch
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from multicup.affordance.network import UNetPPConfig
from multicup.affordance.params import AnalyticParams

__all__ = ["RECORD_FORMAT", "RESUME_MAY_CHANGE", "TrainConfig", "TrainEvent", "TrainResult"]

RECORD_FORMAT = "multicup.sgunetpp.training/1"
# settings a --resume may change (the augmentation changes what later epochs see, not the model or the labels)
RESUME_MAY_CHANGE = {"epochs", "max_steps", "device", "zoom_probability", "zoom_max", "flip_probability",
                     "top_percent", "pred_threshold"}  # the last two are metric settings, not training ones


class TrainConfig(BaseModel):
    """Settings of a training run. Frozen; an unknown key fails."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    epochs: int = Field(30, ge=1, le=100000)
    batch_size: int = Field(4, ge=1, le=4096)
    learning_rate: float = Field(1e-3, gt=0.0, le=1.0)
    weight_decay: float = Field(0.0, ge=0.0, le=1.0)
    lr_schedule: Literal["constant", "cosine"] = Field(
        "constant", description="constant, or cosine decay from learning_rate to lr_final_fraction x learning_rate over the run's steps"
    )
    lr_final_fraction: float = Field(0.02, ge=0.0, le=1.0, description="cosine: the last step's learning rate / learning_rate")
    zoom_probability: float = Field(
        0.0, ge=0.0, le=1.0, description="augmentation: share of training images replaced by a random zoom (see zoom_max)"
    )
    zoom_max: float = Field(
        2.0, ge=1.0, le=8.0, description="augmentation: largest zoom factor; a zoom by s in U[1, zoom_max] crops H/s x W/s and resamples it to H x W (a camera with s x the focal length)"
    )
    flip_probability: float = Field(
        0.0, ge=0.0, le=1.0, description="augmentation: share of training images mirrored left-right (the mirrored scene seen by a camera turned the other way about its axis; see multicup.training.data.random_flip)"
    )
    dice_weight: float = Field(
        0.0, ge=0.0, le=10.0, description="weight of a soft Dice loss on the affordance (quality x approachability) against the affordable mask, added to the BCE of the two maps (sharper mask borders; 0 = BCE only)"
    )
    train_only: Literal["all", "residual", "boundary"] = Field(
        "all", description="all: train every weight; residual: only the residual head (model.residual_width > 0); boundary: only the boundary head (model.boundary_head); the rest frozen, batch-norm statistics included"
    )
    boundary_weight: float = Field(
        0.0, ge=0.0, le=100.0, description="weight of the boundary head's BCE (over the valid pixels, against multicup.affordance.boundaries.boundary_labels of the segmentation) in the loss; 0 = the head is not trained (needs model.boundary_head when > 0)"
    )
    boundary_dice_weight: float = Field(
        0.0, ge=0.0, le=10.0, description="weight of a soft Dice loss on the boundary map, added to its BCE before boundary_weight scales both (0 = BCE only)"
    )
    seed: int = Field(0, ge=0)
    val_fraction: float = Field(0.2, ge=0.0, lt=1.0)
    crop_size: int | None = Field(None, ge=16, description="px, random square crops for training (None = whole images)")
    max_steps: int | None = Field(None, ge=1, description="stop after this many optimiser steps in all")
    bf16: bool = Field(False, description="bfloat16 autocast for the forward pass")
    device: str = Field("cpu", description="torch device: cpu, cuda, cuda:0, ...")
    top_percent: float = Field(1.0, gt=0.0, le=100.0, description="%, pixels ranked for the precision metric")
    pred_threshold: float = Field(0.5, ge=0.0, lt=1.0, description="predicted affordance > this = affordable (the planner's affordance_threshold and the analytic quality floor; 0.25 up to and including the stage-10 record, docs/model.md)")
    model: UNetPPConfig = UNetPPConfig()
    analytic: AnalyticParams = AnalyticParams()

    @model_validator(mode="after")
    def _head_to_train(self) -> "TrainConfig":
        if self.train_only == "residual" and not self.model.residual_width:
            raise ValueError("train_only='residual' needs a residual head (model.residual_width > 0)")
        if (self.boundary_weight > 0 or self.boundary_dice_weight > 0) and not self.model.boundary_head:
            raise ValueError("boundary_weight / boundary_dice_weight need the boundary head (model.boundary_head)")
        if self.train_only == "boundary" and not (self.model.boundary_head and self.boundary_weight > 0):
            raise ValueError("train_only='boundary' needs the boundary head (model.boundary_head) and boundary_weight > 0")
        return self

    @field_validator("device")
    @classmethod
    def _device(cls, v: str) -> str:
        try:
            torch.device(v)
        except (RuntimeError, ValueError) as exc:
            raise ValueError(f"not a torch device: {v!r} ({exc})") from None
        return v



@dataclass(frozen=True)
class TrainEvent:
    """A progress report. ``stage`` is ``"labels"``, ``"train"``, ``"val"`` or ``"epoch"``."""

    stage: str
    epoch: int
    done: int
    total: int
    loss: float | None = None
    metrics: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class TrainResult:
    """What a run produced: the paths written and the per-epoch history (measured values)."""

    weights: Path
    checkpoint: Path
    record: Path
    history: list[dict[str, Any]]
    best_epoch: int | None
