"""Training data: the seeded split, the dataset of scenes, the augmentation and batching.

An item is ``(x, target, valid)``: ``x`` (C, H, W) float32 the network input (normalised noisy depth,
validity, optionally the pixel scale), ``target`` (2, H, W) float32 the analytic quality and
approachability, ``valid`` (H, W) bool the pixels with a valid input depth. With boundary labels
(``SceneDataset(..., boundary=True)``) it is ``(x, target, valid, segmentation)``: ``target`` is
(3, H, W), its third channel the boundary labels, and ``segmentation`` (H, W) int32 the scene's, so that
the zoom can recompute the boundary labels of the zoomed view (their band is 2 px in the image, not on
the surface). The augmentations draw from a passed ``np.random.Generator`` and draw nothing when
switched off.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F

from multicup.affordance.boundaries import boundary_labels
from multicup.affordance.network import normalise_depth
from multicup.affordance.params import AnalyticParams
from multicup.datasets.synthetic import load_scene
from multicup.errors import InputError
from multicup.training.labels import scene_boundary, scene_labels

__all__ = ["SceneDataset", "collate", "random_crop", "random_flip", "random_zoom", "split_scenes"]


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
    (quality, approachability labels) and ``valid`` (H, W) bool (valid input depth); with ``boundary``,
    ``target`` is (3, H, W) (the boundary labels third, :func:`~multicup.training.labels.scene_boundary`)
    and the scene's ``segmentation`` (H, W) int32 comes fourth.
    """

    def __init__(self, paths: list[Path], params: AnalyticParams, depth_scale: float, scale_channel: bool = False,
                 boundary: bool = False) -> None:
        self.paths = [Path(p) for p in paths]
        self.params = params
        self.depth_scale = depth_scale
        self.scale_channel = scale_channel
        self.boundary = boundary

    def __len__(self) -> int:
        return len(self.paths)

    def prepare(self, progress: Callable[[int, int], None] | None = None) -> None:
        """Compute (or check) the cached labels of every scene."""
        for i, p in enumerate(self.paths):
            scene = load_scene(p)
            scene_labels(p, self.params, scene=scene)
            if self.boundary:
                scene_boundary(p, self.params, scene=scene)
            if progress:
                progress(i + 1, len(self.paths))

    def item(self, i: int) -> tuple[np.ndarray, ...]:
        scene = load_scene(self.paths[i])
        q, a = scene_labels(self.paths[i], self.params, scene=scene)
        x = normalise_depth(scene.depth, self.depth_scale, float(scene.intrinsics[0, 0]) if self.scale_channel else None)
        if not self.boundary:
            return x, np.stack([q, a]), x[1] > 0
        b = scene_boundary(self.paths[i], self.params, scene=scene)
        return x, np.stack([q, a, b]), x[1] > 0, np.asarray(scene.segmentation, np.int32)


def random_crop(arrays: tuple[np.ndarray, ...], size: int | None, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """The same random ``size`` x ``size`` crop of (..., H, W) arrays (none if the image is smaller)."""
    if size is None:
        return arrays
    H, W = arrays[0].shape[-2:]
    h, w = min(size, H), min(size, W)
    r0 = int(rng.integers(0, H - h + 1))
    c0 = int(rng.integers(0, W - w + 1))
    return tuple(a[..., r0 : r0 + h, c0 : c0 + w] for a in arrays)


def random_zoom(item: tuple[np.ndarray, np.ndarray, np.ndarray], probability: float, max_zoom: float, rng: np.random.Generator):
    """With ``probability``: a random ``H/s x W/s`` window (s ~ U[1, max_zoom]) resampled to ``H x W``.

    This is the view of a camera with ``s`` x the focal length (the same scene at a smaller pixel
    footprint): the depth channel is interpolated bilinearly and kept only where all its neighbours were
    valid (no blending across holes), then re-centred on the window's median (as ``normalise_depth``
    would); a pixel-scale channel (the third, if any) is multiplied by ``s``; the labels are resampled
    nearest-neighbour (they are per-point properties of the surface). An item with a segmentation (a
    fourth array) has it resampled nearest-neighbour too and its boundary labels (``target[2]``)
    recomputed from it, so the band stays 2 px wide in the zoomed image. No random number is drawn when
    ``probability`` is 0.
    """
    if probability <= 0.0 or rng.random() >= probability:
        return item
    x, y = item[0], item[1]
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
    if len(item) < 4:
        return out, yz.astype(np.float32), valid
    seg = torch.from_numpy(np.ascontiguousarray(item[3][r0 : r0 + h, c0 : c0 + w], dtype=np.float32))[None, None]
    segz = F.interpolate(seg, size=(H, W), mode="nearest")[0, 0].numpy().astype(np.int32)  # exact below 2**24
    yz = yz.astype(np.float32)
    yz[2] = boundary_labels(segz)
    return out, yz, valid, segz


def random_flip(item: tuple[np.ndarray, np.ndarray, np.ndarray], probability: float, rng: np.random.Generator):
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


def collate(items: list[tuple[np.ndarray, ...]], device: torch.device):
    """Stack items, zero-padding to the largest size (padding is invalid input, so it has no loss).

    Returns ``x`` (B, C, H, W) float32, ``target`` (B, T, H, W) float32 (T = 2, or 3 with boundary
    labels) and ``valid`` (B, H, W) bool, on ``device``. The boundary labels (``target[:, 2]``) are -1 in
    the padding (no label): their loss counts every pixel of the image, valid depth or not (see
    :func:`multicup.training.validation.training_loss`). An item's segmentation (if any) is not needed
    past the augmentation and is dropped.
    """
    H = max(it[0].shape[-2] for it in items)
    W = max(it[0].shape[-1] for it in items)
    x = np.zeros((len(items), items[0][0].shape[0], H, W), np.float32)
    y = np.zeros((len(items), items[0][1].shape[0], H, W), np.float32)
    v = np.zeros((len(items), H, W), bool)
    for b, (xi, yi, vi, *_) in enumerate(items):
        h, w = xi.shape[-2:]
        x[b, :, :h, :w], y[b, :, :h, :w], v[b, :h, :w] = xi, yi, vi
        if y.shape[1] > 2:
            y[b, 2, h:], y[b, 2, :, w:] = -1.0, -1.0
    return torch.from_numpy(x).to(device), torch.from_numpy(y).to(device), torch.from_numpy(v).to(device)
