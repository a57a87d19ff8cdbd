"""Metrics of affordance and boundary maps, as (H, W) numpy arrays: the precision of the top pixels, the
IoU of the affordable mask, and the boundary precision / recall / F1 at a 2 px tolerance
(:func:`boundary_matches`, :func:`boundary_prf`). The network's training (:mod:`multicup.training`) and
the evaluations (:mod:`multicup.evaluation`) score with these; the losses are in
:mod:`multicup.training.losses`.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from multicup.errors import InputError

__all__ = [
    "BOUNDARY_THRESHOLD",
    "BOUNDARY_TOLERANCE_PX",
    "affordance_scores",
    "boundary_matches",
    "boundary_prf",
    "mask_iou",
    "top_percent_precision",
]

#: A predicted boundary pixel is one with probability above this.
BOUNDARY_THRESHOLD = 0.5
#: Pixels: a predicted boundary pixel is correct, and a true one recalled, within this distance of the other set.
BOUNDARY_TOLERANCE_PX = 2.0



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


def boundary_matches(
    pred: np.ndarray,
    label: np.ndarray,
    *,
    valid: np.ndarray | None = None,
    threshold: float = BOUNDARY_THRESHOLD,
    tolerance_px: float = BOUNDARY_TOLERANCE_PX,
) -> dict[str, int]:
    """Matched boundary pixels of one image at a distance tolerance (counts, so that images can be pooled).

    A predicted boundary pixel (``pred > threshold``) is **correct** if a true boundary pixel
    (``label > 0.5``) lies within ``tolerance_px`` of it (Euclidean distance between pixel centres,
    inclusive); a true boundary pixel is **recalled** if a predicted one lies within ``tolerance_px``.
    With ``valid``, only the valid pixels take part, in both sets.

    Parameters
    ----------
    pred : (H, W) float, predicted boundary probability
    label : (H, W) float or bool, boundary labels (e.g. :func:`multicup.affordance.boundaries.boundary_labels`)
    valid : (H, W) bool, optional (default all pixels)
    threshold : float, probability
    tolerance_px : float, pixels, >= 0

    Returns
    -------
    dict with ``pred`` (predicted pixels), ``pred_matched`` (of them correct), ``true`` (true pixels)
    and ``true_matched`` (of them recalled); ints. See :func:`boundary_prf`.

    Examples
    --------
    >>> import numpy as np
    >>> label = np.zeros((1, 10)); label[0, 2] = 1
    >>> pred = np.zeros((1, 10)); pred[0, 4] = pred[0, 8] = 1
    >>> boundary_matches(pred, label)
    {'pred': 2, 'pred_matched': 1, 'true': 1, 'true_matched': 1}
    """
    pred = np.asarray(pred, dtype=np.float64)
    label = np.asarray(label, dtype=np.float64)
    if pred.ndim != 2 or pred.shape != label.shape:
        raise InputError(f"pred and label must be equal (H, W) maps, got {pred.shape} and {label.shape}")
    if not tolerance_px >= 0:
        raise InputError(f"tolerance_px must be >= 0, got {tolerance_px!r}")
    P = pred > threshold
    T = label > 0.5
    if valid is not None:
        v = np.asarray(valid, bool)
        if v.shape != pred.shape:
            raise InputError(f"valid must be an (H, W) mask like pred {pred.shape}, got {v.shape}")
        P, T = P & v, T & v

    def near(target: np.ndarray) -> np.ndarray:
        """Pixels within tolerance_px of a pixel of ``target`` (none when it is empty)."""
        if not target.any():
            return np.zeros(target.shape, bool)
        return ndimage.distance_transform_edt(~target) <= tolerance_px

    return {
        "pred": int(P.sum()),
        "pred_matched": int((P & near(T)).sum()),
        "true": int(T.sum()),
        "true_matched": int((T & near(P)).sum()),
    }


def boundary_prf(counts: dict[str, int]) -> tuple[float, float, float]:
    """Precision, recall and F1 from (pooled) :func:`boundary_matches` counts.

    Precision = ``pred_matched / pred`` (1.0 when nothing is predicted: nothing claimed wrongly),
    recall = ``true_matched / true`` (1.0 when there is no true boundary), F1 = their harmonic mean (0.0
    when both are 0). An untrained head that predicts no boundary scores (1.0, 0.0, 0.0).

    Examples
    --------
    >>> boundary_prf({"pred": 4, "pred_matched": 3, "true": 6, "true_matched": 3})
    (0.75, 0.5, 0.6)
    """
    precision = counts["pred_matched"] / counts["pred"] if counts["pred"] else 1.0
    recall = counts["true_matched"] / counts["true"] if counts["true"] else 1.0
    f1 = 2.0 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return float(precision), float(recall), float(f1)
