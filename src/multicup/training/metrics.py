"""Losses and metrics of the affordance network.

Losses on logits ``(B, 2, H, W)`` (quality, approachability) against the analytic labels over the valid
pixels; metrics on the affordance ``quality x approachability`` as (H, W) arrays.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

from multicup.errors import InputError

__all__ = ["affordance_scores", "mask_iou", "masked_bce", "soft_dice_loss", "top_percent_precision"]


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


def affordance_scores(
    pred: np.ndarray,
    label: np.ndarray,
    valid: np.ndarray,
    *,
    top_percent: float,
    pred_thresholds: list[float] | tuple[float, ...],
) -> tuple[float, list[float]]:
    """The per-image figures of the network: top-``top_percent`` % precision and the mask IoU at each threshold.

    Used by the validation after each epoch and by the held-out evaluation, so both report the same
    metric.

    Parameters
    ----------
    pred, label : (H, W) float, predicted and label affordance (quality x approachability)
    valid : (H, W) bool, the pixels ranked and compared (valid input depth)
    top_percent : float, %
    pred_thresholds : predicted affordance > T = affordable, one IoU per T (label > 0 = affordable)

    Returns
    -------
    precision : float in [0, 1], NaN when no pixel is valid
    ious : list of float in [0, 1], one per threshold
    """
    precision = top_percent_precision(pred, label, percent=top_percent, valid=valid)
    return precision, [mask_iou(pred, label, pred_threshold=t, valid=valid) for t in pred_thresholds]
