"""Validation after each epoch: the loss and the figures on the validation split."""

from __future__ import annotations

import numpy as np
import torch

from multicup.affordance.network import UNetPlusPlus
from multicup.training.config import TrainConfig, TrainEvent
from multicup.training.data import SceneDataset, collate
from multicup.training.metrics import affordance_scores, masked_bce

__all__ = ["validate"]


def validate(model: UNetPlusPlus, data: SceneDataset, config: TrainConfig, device: torch.device, progress, epoch: int) -> dict[str, float]:
    """Validation loss and metrics, averaged over the scenes (each scene whole, batch of 1)."""
    model.eval()
    losses, precisions, ious = [], [], []
    with torch.inference_mode():
        for i in range(len(data)):
            x, y, v = collate([data.item(i)], device)
            with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=config.bf16):
                logits = model(x)
            losses.append(float(masked_bce(logits, y, v)))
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
            if progress:
                progress(TrainEvent("val", epoch, i + 1, len(data), losses[-1]))
    finite = [p for p in precisions if np.isfinite(p)]
    return {
        "val_loss": float(np.mean(losses)),
        # None (JSON null) when no validation image had a valid pixel
        f"val_precision_top{config.top_percent:g}pct": float(np.mean(finite)) if finite else None,
        "val_iou": float(np.mean(ious)),
    }
