"""Training SG-U-Net++ on synthetic scenes labelled by the analytic method.

* Labels: :func:`multicup.affordance.analytic.analytic_affordance` on each scene's ``depth_clean`` and
  ``segmentation``, computed once and cached beside the scene as ``scene_XXXXX.labels.npz`` (written
  atomically; recomputed when the scene's arrays or the analytic parameters change).
* Input: the noisy ``depth``, normalised by :func:`multicup.affordance.network.normalise_depth`.
* Loss: binary cross-entropy per map (quality, approachability), averaged over the pixels with a valid
  input depth, summed over the two maps.
* Each epoch: validation loss and metrics (precision of the top 1 % pixels, IoU of the affordable mask),
  a checkpoint (``OUT.ckpt.pt``, atomic), the best weights so far (``OUT``) and a record
  (``OUT.json``: configuration, seed, split, history of measured values).
* Seeded: the same seed gives the same split, initial weights, batch order and crops.

The library reports progress through a callback; the CLI draws it with rich.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import platform
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal

import numpy as np
import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from multicup.affordance.analytic import AnalyticParams, analytic_affordance
from multicup.affordance.network import CHECKPOINT_FORMAT, UNetPlusPlus, UNetPPConfig, load_model, normalise_depth, save_model
from multicup.datasets.synthetic import list_scenes, load_scene
from multicup.errors import ConfigError, InputError, ModelError
from multicup.outputs import atomic_write_json, atomic_write_with

__all__ = [
    "TrainConfig",
    "TrainEvent",
    "TrainResult",
    "LABEL_VERSION",
    "labels_path",
    "scene_labels",
    "split_scenes",
    "SceneDataset",
    "masked_bce",
    "soft_dice_loss",
    "top_percent_precision",
    "mask_iou",
    "init_model",
    "widened_state",
    "train",
    "artifact_paths",
]

log = logging.getLogger(__name__)

LABEL_VERSION = 1  # bump when the analytic method changes its output for the same parameters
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
        0.0, ge=0.0, le=1.0, description="augmentation: share of training images mirrored left-right (the mirrored scene seen by a camera turned the other way about its axis; see _flip)"
    )
    dice_weight: float = Field(
        0.0, ge=0.0, le=10.0, description="weight of a soft Dice loss on the affordance (quality x approachability) against the affordable mask, added to the BCE of the two maps (sharper mask borders; 0 = BCE only)"
    )
    train_only: Literal["all", "residual"] = Field(
        "all", description="all: train every weight; residual: only the residual head (model.residual_width > 0), the rest frozen, batch-norm statistics included"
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


# --- labels ---------------------------------------------------------------------------------------


def labels_path(scene_path: str | os.PathLike) -> Path:
    """``DIR/scene_XXXXX.labels.npz`` beside ``DIR/scene_XXXXX.npz``."""
    p = Path(scene_path)
    stem = p.name[: -len(".npz")] if p.name.endswith(".npz") else p.name
    return p.with_name(f"{stem}.labels.npz")


def _labels_key(scene, params: AnalyticParams) -> str:
    """What the labels depend on: the label version, the parameters and a hash of the scene's arrays."""
    h = hashlib.sha256()
    for arr in (scene.depth_clean, scene.segmentation, scene.intrinsics, scene.T_world_camera):
        h.update(np.ascontiguousarray(arr).tobytes())
    return json.dumps({"label_version": LABEL_VERSION, "params": params.model_dump(), "scene_sha256": h.hexdigest()}, sort_keys=True)


def scene_labels(scene_path: str | os.PathLike, params: AnalyticParams = AnalyticParams(), *, scene=None) -> tuple[np.ndarray, np.ndarray]:
    """Analytic quality and approachability of a synthetic scene, from its cache when up to date.

    Parameters
    ----------
    scene_path : path of ``scene_XXXXX.npz``
    params : AnalyticParams
    scene : SyntheticScene, optional
        The loaded scene (saves reading it again).

    Returns
    -------
    quality, approachability : (H, W) float32 in [0, 1]
        From ``depth_clean`` and ``segmentation``; cached in :func:`labels_path` (atomic write).
    """
    scene = load_scene(scene_path) if scene is None else scene
    key = _labels_key(scene, params)
    cache = labels_path(scene_path)
    shape = scene.depth_clean.shape
    if cache.is_file():
        try:
            with np.load(cache, allow_pickle=False) as z:
                if str(z["key"]) == key and z["quality"].shape == shape and z["approachability"].shape == shape:
                    return z["quality"].astype(np.float32), z["approachability"].astype(np.float32)
            log.info("labels of %s are out of date; recomputing", scene_path)
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            log.warning("unreadable label cache %s (%s); recomputing", cache, exc)
    maps = analytic_affordance(
        scene.depth_clean,
        scene.camera,
        segmentation=scene.segmentation,
        T_world_camera=scene.T_world_camera,
        params=params,
    )
    q, a = maps.quality, maps.approachability
    atomic_write_with(cache, lambda f: np.savez_compressed(f, quality=q, approachability=a, key=np.array(key)))
    return q, a


# --- data -----------------------------------------------------------------------------------------


def split_scenes(paths: list[Path], val_fraction: float, seed: int) -> tuple[list[Path], list[Path]]:
    """Seeded split into (train, validation), each in the input order.

    ``round(val_fraction * n)`` scenes (at least 1 when ``val_fraction > 0``, and at most ``n - 1``) go to
    validation.
    """
    n = len(paths)
    if n == 0:
        raise InputError("no scenes to split")
    if val_fraction <= 0:
        return list(paths), []
    if n < 2:
        raise InputError(f"a validation split needs at least 2 scenes, got {n} (or use val_fraction 0)")
    n_val = min(n - 1, max(1, round(val_fraction * n)))
    val_idx = set(np.random.default_rng(seed).permutation(n)[:n_val].tolist())
    return [p for i, p in enumerate(paths) if i not in val_idx], [p for i, p in enumerate(paths) if i in val_idx]


class SceneDataset:
    """Synthetic scenes as network inputs and analytic targets.

    ``item(i)`` returns ``x`` (2, H, W) float32 (normalised noisy depth, validity; with ``scale_channel``
    (3, H, W), the pixel scale from the scene's focal length third), ``target`` (2, H, W) float32
    (quality, approachability labels) and ``valid`` (H, W) bool (valid input depth).
    """

    def __init__(self, paths: list[Path], params: AnalyticParams, depth_scale: float, scale_channel: bool = False) -> None:
        self.paths = [Path(p) for p in paths]
        self.params = params
        self.depth_scale = depth_scale
        self.scale_channel = scale_channel

    def __len__(self) -> int:
        return len(self.paths)

    def prepare(self, progress: Callable[[int, int], None] | None = None) -> None:
        """Compute (or check) the cached labels of every scene."""
        for i, p in enumerate(self.paths):
            scene_labels(p, self.params)
            if progress:
                progress(i + 1, len(self.paths))

    def item(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        scene = load_scene(self.paths[i])
        q, a = scene_labels(self.paths[i], self.params, scene=scene)
        x = normalise_depth(scene.depth, self.depth_scale, float(scene.intrinsics[0, 0]) if self.scale_channel else None)
        return x, np.stack([q, a]), x[1] > 0


def _crop(arrays: tuple[np.ndarray, ...], size: int | None, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """The same random ``size`` x ``size`` crop of (..., H, W) arrays (none if the image is smaller)."""
    if size is None:
        return arrays
    H, W = arrays[0].shape[-2:]
    h, w = min(size, H), min(size, W)
    r0 = int(rng.integers(0, H - h + 1))
    c0 = int(rng.integers(0, W - w + 1))
    return tuple(a[..., r0 : r0 + h, c0 : c0 + w] for a in arrays)


def _zoom(item: tuple[np.ndarray, np.ndarray, np.ndarray], probability: float, max_zoom: float, rng: np.random.Generator):
    """With ``probability``: a random ``H/s x W/s`` window (s ~ U[1, max_zoom]) resampled to ``H x W``.

    This is the view of a camera with ``s`` x the focal length (the same scene at a smaller pixel
    footprint): the depth channel is interpolated bilinearly and kept only where all its neighbours were
    valid (no blending across holes), then re-centred on the window's median (as ``normalise_depth``
    would); a pixel-scale channel (the third, if any) is multiplied by ``s``; the labels are resampled
    nearest-neighbour (they are per-point properties of the surface). No random number is drawn when
    ``probability`` is 0.
    """
    if probability <= 0.0 or rng.random() >= probability:
        return item
    x, y, _ = item
    H, W = x.shape[-2:]
    s = float(rng.uniform(1.0, max_zoom))
    h, w = max(2, round(H / s)), max(2, round(W / s))
    r0 = int(rng.integers(0, H - h + 1))
    c0 = int(rng.integers(0, W - w + 1))
    xt = torch.from_numpy(np.ascontiguousarray(x[:, r0 : r0 + h, c0 : c0 + w]))[None]
    yt = torch.from_numpy(np.ascontiguousarray(y[:, r0 : r0 + h, c0 : c0 + w]))[None]
    xz = F.interpolate(xt, size=(H, W), mode="bilinear", align_corners=False)[0].numpy()
    yz = F.interpolate(yt, size=(H, W), mode="nearest")[0].numpy()
    valid = xz[1] >= 1.0 - 1e-4
    out = np.zeros_like(xz)
    if valid.any():
        out[0][valid] = xz[0][valid] - np.median(xz[0][valid])
        if len(out) > 2:
            out[2][valid] = xz[2][valid] * np.float32(s)
    out[1] = valid
    return out, yz.astype(np.float32), valid


def _flip(item: tuple[np.ndarray, np.ndarray, np.ndarray], probability: float, rng: np.random.Generator):
    """With ``probability``: the item mirrored left-right (input, labels and validity alike).

    A left-right mirror is the image of the scene mirrored in a vertical plane, seen by the camera mirrored
    with it: a camera with its turn about the optical axis reversed, a pose the scene generator draws too
    (yaw is drawn symmetric about 0). Gravity is unchanged by that mirror, so the normal cone and the
    clearance of the analytic labels are mirrored with the image (tested). An up-down mirror is not
    used: it turns the camera's tilt towards the bin upside down, which no camera of the scenes (or a
    real cell) has. No random number is drawn when ``probability`` is 0.
    """
    if probability <= 0.0 or rng.random() >= probability:
        return item
    return tuple(np.ascontiguousarray(a[..., ::-1]) for a in item)


def _collate(items: list[tuple[np.ndarray, np.ndarray, np.ndarray]], device: torch.device):
    """Stack items, zero-padding to the largest size (padding is invalid input, so it has no loss)."""
    H = max(it[0].shape[-2] for it in items)
    W = max(it[0].shape[-1] for it in items)
    x = np.zeros((len(items), items[0][0].shape[0], H, W), np.float32)
    y = np.zeros((len(items), 2, H, W), np.float32)
    v = np.zeros((len(items), H, W), bool)
    for b, (xi, yi, vi) in enumerate(items):
        h, w = xi.shape[-2:]
        x[b, :, :h, :w], y[b, :, :h, :w], v[b, :h, :w] = xi, yi, vi
    return torch.from_numpy(x).to(device), torch.from_numpy(y).to(device), torch.from_numpy(v).to(device)


# --- loss and metrics -----------------------------------------------------------------------------


def masked_bce(logits: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy of each map over the valid pixels, summed over the maps.

    Parameters
    ----------
    logits, target : (B, C, H, W) float; target in [0, 1]
    valid : (B, H, W) bool

    Returns
    -------
    scalar tensor: ``sum_c mean_{valid pixels} BCE``; 0 if no pixel is valid.
    """
    loss = F.binary_cross_entropy_with_logits(logits.float(), target.float(), reduction="none")
    w = valid[:, None].to(loss.dtype)
    per_map = (loss * w).sum(dim=(0, 2, 3)) / w.sum(dim=(0, 2, 3)).clamp_min(1.0)
    return per_map.sum()


def soft_dice_loss(logits: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """``1 - soft Dice`` of the predicted affordance ``sigmoid(q) sigmoid(a)`` against the affordable mask
    ``target_q target_a > 0``, over the valid pixels of each image, averaged over the batch.

    Parameters
    ----------
    logits, target : (B, 2, H, W) float (quality, approachability); valid : (B, H, W) bool
    """
    p = torch.sigmoid(logits[:, 0].float()) * torch.sigmoid(logits[:, 1].float())
    t = ((target[:, 0] * target[:, 1]) > 0).float()
    w = valid.float()
    inter = (p * t * w).sum(dim=(1, 2))
    denom = (p * w).sum(dim=(1, 2)) + (t * w).sum(dim=(1, 2))
    return (1.0 - (2.0 * inter + 1.0) / (denom + 1.0)).mean()


def top_percent_precision(
    pred: np.ndarray,
    label: np.ndarray,
    *,
    percent: float = 1.0,
    valid: np.ndarray | None = None,
    label_threshold: float = 0.0,
) -> float:
    """Share of the top ``percent`` % pixels by ``pred`` whose ``label`` is above ``label_threshold``.

    Parameters
    ----------
    pred, label : (H, W) float
    percent : float, % of the valid pixels (at least one pixel is ranked)
    valid : (H, W) bool, optional, pixels to rank (default all)
    label_threshold : float

    Returns
    -------
    float in [0, 1]; NaN when no pixel is valid. Ties in ``pred`` are broken by pixel order.

    Examples
    --------
    >>> import numpy as np
    >>> pred = np.arange(100.0).reshape(10, 10); label = np.zeros((10, 10)); label.flat[95:] = 1
    >>> top_percent_precision(pred, label, percent=10.0)
    0.5
    """
    pred = np.asarray(pred, dtype=np.float64)
    label = np.asarray(label, dtype=np.float64)
    if pred.shape != label.shape:
        raise InputError(f"pred and label must have the same shape, got {pred.shape} and {label.shape}")
    keep = np.ones(pred.shape, bool) if valid is None else np.asarray(valid, bool)
    p, lab = pred[keep], label[keep]
    if p.size == 0:
        return float("nan")
    k = max(1, math.ceil(p.size * percent / 100.0))
    top = np.argsort(-p, kind="stable")[:k]
    return float(np.mean(lab[top] > label_threshold))


def mask_iou(
    pred: np.ndarray,
    label: np.ndarray,
    *,
    pred_threshold: float = 0.5,
    label_threshold: float = 0.0,
    valid: np.ndarray | None = None,
) -> float:
    """IoU of the affordable masks ``pred > pred_threshold`` and ``label > label_threshold``.

    Returns 1.0 when both masks are empty (nothing to find, nothing found).

    Examples
    --------
    >>> import numpy as np
    >>> a = np.zeros((4, 4)); a[:2] = 1; b = np.zeros((4, 4)); b[1:3] = 1
    >>> round(mask_iou(a, b), 4)
    0.3333
    """
    pred = np.asarray(pred, dtype=np.float64)
    label = np.asarray(label, dtype=np.float64)
    if pred.shape != label.shape:
        raise InputError(f"pred and label must have the same shape, got {pred.shape} and {label.shape}")
    A = pred > pred_threshold
    B = label > label_threshold
    if valid is not None:
        v = np.asarray(valid, bool)
        A, B = A & v, B & v
    union = np.count_nonzero(A | B)
    return 1.0 if union == 0 else float(np.count_nonzero(A & B) / union)


# --- model and run --------------------------------------------------------------------------------


def init_model(config: UNetPPConfig, seed: int) -> UNetPlusPlus:
    """A freshly initialised model; the same seed gives the same weights (global RNG left untouched)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return UNetPlusPlus(config)


def widened_state(old: dict[str, torch.Tensor], new: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """``old`` weights in the shapes of ``new`` where ``new`` has more input channels or a residual head:
    the extra input channels of a convolution get zero weights, and the tensors of a residual head
    (``residual.*``) that ``old`` lacks keep ``new``'s values (its last convolution is zero), so the
    widened model computes what the old one did until training moves them (used to start a
    ``scale_channel`` and / or ``residual_width`` model from one without).

    Raises
    ------
    ModelError
        If a tensor differs other than by extra input channels (dimension 1 of a 4-D weight), or
        ``old`` lacks a tensor outside the residual head.
    """
    out = {}
    for k, w_new in new.items():
        w = old.get(k)
        if w is None and k.startswith("residual."):
            out[k] = w_new.clone()
            continue
        if w is None:
            raise ModelError(f"init weights lack {k!r}")
        if w.shape != w_new.shape:
            if w.ndim != 4 or w.shape[0] != w_new.shape[0] or w.shape[2:] != w_new.shape[2:] or w.shape[1] > w_new.shape[1]:
                raise ModelError(f"cannot widen {k!r} from {tuple(w.shape)} to {tuple(w_new.shape)}")
            z = torch.zeros_like(w_new)
            z[:, : w.shape[1]] = w
            w = z
        out[k] = w
    return out


def _widens(old: UNetPPConfig, new: UNetPPConfig) -> bool:
    """Whether ``new`` is ``old`` with the scale channel and / or a residual head added (see widened_state);
    not the scale channel added to a model that has a head already."""
    if old.model_copy(update={"scale_channel": new.scale_channel, "residual_width": new.residual_width}) != new:
        return False
    # the scale channel may only be added, and not under an existing head: that head reads [input,
    # features, logits], so a new input channel would land in the middle of its first convolution's
    # inputs, where widened_state (zeros appended at the end) does not put it
    scale_ok = old.scale_channel == new.scale_channel or (new.scale_channel and not old.residual_width)
    return scale_ok and old.residual_width in (0, new.residual_width)


def artifact_paths(out: str | os.PathLike) -> tuple[Path, Path, Path]:
    """``(weights, checkpoint, record)`` for an output ``OUT``: ``OUT``, ``OUT.ckpt.pt`` (stem-based), ``OUT.json``."""
    out = Path(out)
    return out, out.with_name(out.stem + ".ckpt.pt"), out.with_suffix(".json")


def _evaluate(model: UNetPlusPlus, data: SceneDataset, config: TrainConfig, device: torch.device, progress, epoch: int) -> dict[str, float]:
    """Validation loss and metrics, averaged over the scenes (each scene whole, batch of 1)."""
    model.eval()
    losses, precisions, ious = [], [], []
    with torch.inference_mode():
        for i in range(len(data)):
            x, y, v = _collate([data.item(i)], device)
            with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=config.bf16):
                logits = model(x)
            losses.append(float(masked_bce(logits, y, v)))
            prob = torch.sigmoid(logits.float())[0].cpu().numpy()
            lab = y[0].cpu().numpy()
            valid = v[0].cpu().numpy()
            pred_aff = prob[0] * prob[1]
            label_aff = lab[0] * lab[1]
            precisions.append(top_percent_precision(pred_aff, label_aff, percent=config.top_percent, valid=valid))
            ious.append(mask_iou(pred_aff, label_aff, pred_threshold=config.pred_threshold, valid=valid))
            if progress:
                progress(TrainEvent("val", epoch, i + 1, len(data), losses[-1]))
    finite = [p for p in precisions if np.isfinite(p)]
    return {
        "val_loss": float(np.mean(losses)),
        # None (JSON null) when no validation image had a valid pixel
        f"val_precision_top{config.top_percent:g}pct": float(np.mean(finite)) if finite else None,
        "val_iou": float(np.mean(ious)),
    }


def _environment(device: torch.device) -> dict[str, Any]:
    return {
        "torch": torch.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "device": str(device),
        "torch_threads": torch.get_num_threads(),
    }


def train(
    data_dir: str | os.PathLike,
    out: str | os.PathLike,
    config: TrainConfig = TrainConfig(),
    *,
    resume: bool = False,
    init: str | os.PathLike | None = None,
    progress: Callable[[TrainEvent], None] | None = None,
) -> TrainResult:
    """Train SG-U-Net++ on the synthetic scenes in ``data_dir``; write weights, checkpoint and record.

    Parameters
    ----------
    data_dir : folder of ``scene_XXXXX.npz`` + ``.json`` (see :mod:`multicup.datasets.synthetic`)
    out : path of the weights file (the best epoch by validation loss, or the last without validation)
    config : TrainConfig
    resume : bool
        Continue from the checkpoint if it exists (its settings must match ``config``, except ``epochs``,
        ``max_steps``, ``device`` and the zoom augmentation).
    init : path, optional
        Fine-tune: start from these weights (a :func:`multicup.affordance.network.save_model` file of
        the same architecture) instead of a fresh initialisation. A checkpoint found by ``resume``
        takes precedence (it already holds the fine-tuned weights).
    progress : callable(TrainEvent), optional

    Returns
    -------
    TrainResult

    Raises
    ------
    InputError
        If the folder has no scenes, or too few for the split.
    ModelError
        If ``resume`` finds a checkpoint that is unreadable or from other settings.
    ConfigError
        If ``config.train_only`` is ``"residual"`` with neither ``init`` nor a checkpoint to resume.
    """
    weights_path, ckpt_path, record_path = artifact_paths(out)
    if config.train_only == "residual" and init is None and not (resume and ckpt_path.is_file()):
        raise ConfigError("train_only='residual' trains the residual head of existing weights: give init (--init WEIGHTS)")
    device = torch.device(config.device)
    paths = list_scenes(data_dir)
    if not paths:
        raise InputError(f"no complete scenes (scene_XXXXX.npz + .json) in {str(data_dir)!r}")
    train_paths, val_paths = split_scenes(paths, config.val_fraction, config.seed)
    params = config.analytic
    sc = config.model.scale_channel
    train_data = SceneDataset(train_paths, params, config.model.depth_scale, sc)
    val_data = SceneDataset(val_paths, params, config.model.depth_scale, sc)

    def label_progress(done: int, total: int) -> None:
        if progress:
            progress(TrainEvent("labels", 0, done, total))

    SceneDataset(paths, params, config.model.depth_scale).prepare(label_progress)

    model = init_model(config.model, config.seed).to(device)
    if init is not None:
        start = load_model(init)
        if _widens(start.config, config.model):  # the same architecture included (a plain copy then)
            model.load_state_dict(widened_state(start.state_dict(), model.state_dict()))
        else:
            raise ModelError(
                f"init weights {str(init)!r} have architecture {start.config.model_dump()}, "
                f"the run asks for {config.model.model_dump()}"
            )
    if config.train_only == "residual":
        for p in model.parameters():
            p.requires_grad_(False)
        for p in model.residual.parameters():
            p.requires_grad_(True)
    trainable = [p for p in model.parameters() if p.requires_grad]
    optimiser = torch.optim.Adam(trainable, lr=config.learning_rate, weight_decay=config.weight_decay)
    history: list[dict[str, Any]] = []
    start_epoch, step = 0, 0
    best_loss, best_epoch = math.inf, None
    comparable = config.model_dump(exclude=RESUME_MAY_CHANGE)
    if resume and ckpt_path.is_file():
        ck = _read_checkpoint(ckpt_path)
        if not _same_settings(ck.get("train_config"), comparable):
            raise ModelError(f"checkpoint {str(ckpt_path)!r} was made with other settings; remove it or match them")
        try:
            model.load_state_dict(ck["state_dict"])
            optimiser.load_state_dict(ck["optimizer"])
        except (KeyError, RuntimeError, ValueError) as exc:
            raise ModelError(f"checkpoint {str(ckpt_path)!r} does not fit the model: {exc}") from exc
        start_epoch, step = int(ck["epoch"]) + 1, int(ck["step"])
        history = json.loads(ck["history"])
        best_loss = float(ck["best_loss"])
        best_epoch = None if ck["best_epoch"] < 0 else int(ck["best_epoch"])
        log.info("resuming from %s after epoch %d", ckpt_path, start_epoch - 1)

    n_batches = math.ceil(len(train_data) / config.batch_size)
    total_steps = config.epochs * n_batches if config.max_steps is None else min(config.max_steps, config.epochs * n_batches)

    def set_lr(at_step: int) -> None:
        """The learning rate of optimiser step ``at_step`` (0-based) under ``config.lr_schedule``."""
        lr = config.learning_rate
        if config.lr_schedule == "cosine":
            t = min(at_step, total_steps - 1) / max(1, total_steps - 1)
            f = config.lr_final_fraction
            lr = config.learning_rate * (f + (1.0 - f) * 0.5 * (1.0 + math.cos(math.pi * t)))
        for g in optimiser.param_groups:
            g["lr"] = lr
    record: dict[str, Any] = {
        "format": RECORD_FORMAT,
        "seed": config.seed,
        "config": config.model_dump(),
        "data_dir": str(Path(data_dir).resolve()),
        "split": {"train": [p.name for p in train_paths], "val": [p.name for p in val_paths]},
        "label_version": LABEL_VERSION,
        "environment": _environment(device),
        "weights": weights_path.name,
        "checkpoint": ckpt_path.name,
        "init_weights": None if init is None else str(Path(init).resolve()),
        "history": history,
        "note": "every number in history was measured by this run",
    }
    for epoch in range(start_epoch, config.epochs):
        if config.max_steps is not None and step >= config.max_steps:
            break
        t0 = time.perf_counter()
        rng = np.random.default_rng([config.seed, epoch])
        order = rng.permutation(len(train_data))
        model.train()
        if config.train_only == "residual":  # the frozen part keeps its batch-norm statistics
            model.eval()
            model.residual.train()
        losses = []
        for b in range(n_batches):
            items = [
                _crop(
                    _flip(_zoom(train_data.item(int(i)), config.zoom_probability, config.zoom_max, rng), config.flip_probability, rng),
                    config.crop_size,
                    rng,
                )
                for i in order[b * config.batch_size : (b + 1) * config.batch_size]
            ]
            x, y, v = _collate(items, device)
            with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=config.bf16):
                logits = model(x)
            loss = masked_bce(logits, y, v)
            if config.dice_weight > 0:
                loss = loss + config.dice_weight * soft_dice_loss(logits, y, v)
            set_lr(step)
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            step += 1
            losses.append(float(loss.detach()))
            if progress:
                progress(TrainEvent("train", epoch, b + 1, n_batches, losses[-1]))
            if config.max_steps is not None and step >= config.max_steps:
                break
        entry: dict[str, Any] = {"epoch": epoch, "steps": step, "train_loss": float(np.mean(losses)), "lr": optimiser.param_groups[0]["lr"]}
        if len(val_data):
            entry.update(_evaluate(model, val_data, config, device, progress, epoch))
        entry["seconds"] = round(time.perf_counter() - t0, 3)
        history.append(entry)
        # the weights file holds the epoch with the lowest validation loss (the last one without validation)
        if not len(val_data) or entry["val_loss"] < best_loss or best_epoch is None:
            best_loss, best_epoch = entry.get("val_loss", math.inf), epoch
            save_model(model, weights_path, extra={"epoch": epoch, "seed": config.seed})
        _write_checkpoint(ckpt_path, model, optimiser, epoch, step, history, best_loss, best_epoch, comparable)
        record.update(history=history, best_epoch=best_epoch, steps=step)
        atomic_write_json(record_path, record)
        if progress:
            progress(TrainEvent("epoch", epoch, epoch + 1, config.epochs, entry["train_loss"], dict(entry)))
    if not record_path.is_file():  # nothing left to do after a resume
        record.update(history=history, best_epoch=best_epoch, steps=step)
        atomic_write_json(record_path, record)
    return TrainResult(weights_path, ckpt_path, record_path, history, best_epoch)


def _with_defaults(stored: dict[str, Any], defaults: dict[str, Any]) -> dict[str, Any]:
    """``stored`` with the keys it lacks taken from ``defaults`` (recursively): settings added after a
    checkpoint was written take their default, which is what that run used."""
    out = dict(defaults)
    for k, v in stored.items():
        out[k] = _with_defaults(v, defaults[k]) if isinstance(v, dict) and isinstance(defaults.get(k), dict) else v
    return out


def _same_settings(stored_json: Any, comparable: dict[str, Any]) -> bool:
    """Whether a checkpoint's recorded settings match ``comparable`` (metric settings and the ones a
    resume may change left out; settings newer than the checkpoint count as their defaults)."""
    try:
        stored = json.loads(stored_json)
    except (TypeError, ValueError):
        return False
    if not isinstance(stored, dict):
        return False
    stored = {k: v for k, v in stored.items() if k not in RESUME_MAY_CHANGE}
    return _with_defaults(stored, TrainConfig().model_dump(exclude=RESUME_MAY_CHANGE)) == comparable


def _write_checkpoint(path: Path, model, optimiser, epoch, step, history, best_loss, best_epoch, comparable) -> None:
    obj = {
        "format": CHECKPOINT_FORMAT,
        "version": 1,
        "config": model.config.model_dump(),
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        "optimizer": optimiser.state_dict(),
        "epoch": int(epoch),
        "step": int(step),
        "history": json.dumps(history),
        "best_loss": float(best_loss),
        "best_epoch": -1 if best_epoch is None else int(best_epoch),
        "train_config": json.dumps(comparable, sort_keys=True),
    }
    atomic_write_with(path, lambda f: torch.save(obj, f))


def _read_checkpoint(path: Path) -> dict[str, Any]:
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise ModelError(f"cannot read checkpoint {str(path)!r}: {type(exc).__name__}") from exc
    if not isinstance(obj, dict) or obj.get("format") != CHECKPOINT_FORMAT:
        raise ModelError(f"{str(path)!r} is not a multicup SG-U-Net++ training checkpoint")
    return obj
