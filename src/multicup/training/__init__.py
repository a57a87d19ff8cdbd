"""Training SG-U-Net++ on synthetic scenes labelled by the analytic method, and its held-out evaluation.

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

Modules
-------
config
    ``TrainConfig`` (the run's settings), ``TrainEvent`` (progress), ``TrainResult``.
labels
    The analytic labels of a scene and their cache beside it.
data
    The seeded split, ``SceneDataset`` (inputs and targets), the augmentation (crop, zoom, mirror)
    and batching.
metrics
    The losses (masked BCE, soft Dice) and the metrics (top-k % precision, mask IoU).
warm_start
    A fresh seeded model, and widening existing weights to a model with more inputs or a head.
checkpoint
    The output files (weights, checkpoint, record), the checkpoint and the resume check.
validation
    Validation loss and metrics after each epoch.
loop
    ``train``: the loop, its checkpoints, resume and record.
heldout
    The network's figures on held-out scenes, its latency and the Suction FCN frame check
    (``multicup evaluate-model``).
"""

from multicup.affordance.metrics import mask_iou, top_percent_precision
from multicup.training.checkpoint import artifact_paths
from multicup.training.config import TrainConfig, TrainEvent, TrainResult
from multicup.training.data import SceneDataset, split_scenes
from multicup.training.labels import LABEL_VERSION, labels_path, scene_labels
from multicup.training.loop import train
from multicup.training.losses import masked_bce, soft_dice_loss
from multicup.training.warm_start import init_model, widened_state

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
