"""Losses of the affordance network, on logits ``(B, 2, H, W)`` (quality, approachability) against the
analytic labels over the valid pixels, and of its boundary head (BCE, optionally + soft Dice, on the
boundary logit). The metrics are in :mod:`multicup.affordance.metrics`.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["boundary_loss", "masked_bce", "soft_dice_loss"]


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


def boundary_loss(logit: torch.Tensor, target: torch.Tensor, valid: torch.Tensor, *, dice_weight: float = 0.0) -> torch.Tensor:
    """Loss of the boundary head: BCE over the valid pixels, plus ``dice_weight`` x (1 - soft Dice).

    Parameters
    ----------
    logit, target : (B, H, W) float; the boundary logit and the labels in {0, 1}
    valid : (B, H, W) bool
    dice_weight : float, >= 0; the soft Dice is per image over its valid pixels, averaged over the batch

    Returns
    -------
    scalar tensor
    """
    loss = masked_bce(logit[:, None], target[:, None], valid)
    if dice_weight > 0:
        p = torch.sigmoid(logit.float())
        t = target.float()
        w = valid.float()
        inter = (p * t * w).sum(dim=(1, 2))
        denom = (p * w).sum(dim=(1, 2)) + (t * w).sum(dim=(1, 2))
        loss = loss + dice_weight * (1.0 - (2.0 * inter + 1.0) / (denom + 1.0)).mean()
    return loss
