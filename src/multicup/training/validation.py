"""The loss of a batch (:func:`training_loss`) and the validation after each epoch: its loss and figures."""

from __future__ import annotations

import numpy as np
import torch

from multicup.affordance.metrics import affordance_scores, boundary_matches, boundary_prf
from multicup.affordance.network import BOUNDARY_CHANNEL, UNetPlusPlus
from multicup.training.config import TrainConfig, TrainEvent
from multicup.training.data import SceneDataset, collate
from multicup.training.losses import boundary_loss, masked_bce, soft_dice_loss

__all__ = ["validate", "training_loss"]

_COUNTS = ("pred", "pred_matched", "true", "true_matched")


def training_loss(logits: torch.Tensor, y: torch.Tensor, v: torch.Tensor, config: TrainConfig, *, dice: bool = True) -> torch.Tensor:
    """The loss of a batch: the affordance BCE (+ ``dice_weight`` x its soft Dice when ``dice``) over the
    valid pixels and, with ``boundary_weight > 0``, ``boundary_weight`` x the boundary loss (BCE +
    ``boundary_dice_weight`` x soft Dice when ``dice``) over every pixel of the image (valid depth or
    not: most of a boundary band is missing depth in sensor-model scenes, and whether a hole is an
    object's edge is what the head should tell; the padding, labelled -1 by ``collate``, is left out).

    Parameters
    ----------
    logits : (B, O, H, W) float; y : (B, T, H, W) float (T = 3 with boundary labels); v : (B, H, W) bool
    """
    loss = masked_bce(logits[:, :2], y[:, :2], v)
    if dice and config.dice_weight > 0:
        loss = loss + config.dice_weight * soft_dice_loss(logits[:, :2], y[:, :2], v)
    if config.boundary_weight > 0:
        dw = config.boundary_dice_weight if dice else 0.0
        b = y[:, BOUNDARY_CHANNEL]
        loss = loss + config.boundary_weight * boundary_loss(logits[:, BOUNDARY_CHANNEL], b, b >= 0, dice_weight=dw)
    return loss


def validate(model: UNetPlusPlus, data: SceneDataset, config: TrainConfig, device: torch.device, progress, epoch: int) -> dict[str, float]:
    """Validation loss and metrics, averaged over the scenes (each scene whole, batch of 1).

    ``val_loss`` is the BCE part of :func:`training_loss` (no Dice terms): the affordance BCE, plus
    ``boundary_weight`` x the boundary BCE when the run trains the head. With a boundary head (and
    boundary labels in ``data``) also ``val_boundary_bce`` (every pixel of the image) and the boundary
    precision / recall / F1 at 2 px tolerance (:func:`~multicup.affordance.metrics.boundary_matches`,
    pooled over the split): ``val_boundary_*`` over every pixel of the image, ``val_boundary_*_valid``
    over the pixels with valid depth only.
    """
    model.eval()
    losses, precisions, ious, bces = [], [], [], []
    counts = dict.fromkeys(_COUNTS, 0)
    counts_valid = dict.fromkeys(_COUNTS, 0)
    with_boundary = model.config.boundary_head and data.boundary
    with torch.inference_mode():
        for i in range(len(data)):
            x, y, v = collate([data.item(i)], device)
            with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=config.bf16):
                logits = model(x)
            losses.append(float(training_loss(logits, y, v, config, dice=False)))
            prob = torch.sigmoid(logits.float())[0].cpu().numpy()
            lab = y[0].cpu().numpy()
            valid = v[0].cpu().numpy()
            pred_aff = prob[0] * prob[1]
            label_aff = lab[0] * lab[1]
            precision, (iou,) = affordance_scores(
                pred_aff, label_aff, valid, top_percent=config.top_percent, pred_thresholds=(config.pred_threshold,)
            )
            precisions.append(precision)
            ious.append(iou)
            if with_boundary:
                c = BOUNDARY_CHANNEL
                bces.append(float(masked_bce(logits[:, c : c + 1], y[:, c : c + 1], y[:, c] >= 0)))
                for k, n in boundary_matches(prob[c], lab[c]).items():
                    counts[k] += n
                for k, n in boundary_matches(prob[c], lab[c], valid=valid).items():
                    counts_valid[k] += n
            if progress:
                progress(TrainEvent("val", epoch, i + 1, len(data), losses[-1]))
    finite = [p for p in precisions if np.isfinite(p)]
    out = {
        "val_loss": float(np.mean(losses)),
        # None (JSON null) when no validation image had a valid pixel
        f"val_precision_top{config.top_percent:g}pct": float(np.mean(finite)) if finite else None,
        "val_iou": float(np.mean(ious)),
    }
    if with_boundary:
        p, r, f1 = boundary_prf(counts)
        out.update(val_boundary_bce=float(np.mean(bces)), val_boundary_precision=p, val_boundary_recall=r, val_boundary_f1=f1)
        p, r, f1 = boundary_prf(counts_valid)
        out.update(val_boundary_precision_valid=p, val_boundary_recall_valid=r, val_boundary_f1_valid=f1)
    return out
