"""Render a whole labels folder: the label PNGs of every manifest frame and an overlay to check by eye.

The spec format and the rendering of one frame live in :mod:`multicup.evaluation.labelling`; this
module runs them over a manifest (``frames.yaml``) and draws the overlay pictures (objects tinted and
numbered, the support hatched, the container tinted blue).
"""

from __future__ import annotations

import colorsys
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from multicup.datasets.frames import read_frames
from multicup.errors import InputError
from multicup.evaluation.frames_report import frame_picture
from multicup.evaluation.labelling import CONTAINER, SUPPORT, Labels, label_paths, load_spec, render_frame, write_png

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FrameResult:
    """What :func:`label_set` did for one frame: the labels, the objects' pixel counts (K,) and the overlay path."""

    name: str
    labels: Labels
    object_pixels: np.ndarray
    overlay: Path | None


def label_set(labels_dir: str | Path, frames_dir: str | Path, overlays_dir: str | Path | None = None, *,
              write: bool = True) -> list[FrameResult]:
    """Render every frame of a labels folder's manifest.

    Parameters
    ----------
    labels_dir : folder with ``frames.yaml`` and a ``<name>.yaml`` spec per frame; the PNGs go there
    frames_dir : folder the manifest's paths are relative to
    overlays_dir : folder for ``<name>.overlay.png`` (colour image, objects tinted and numbered), or None
    write : write the label PNGs (False: render only, e.g. to compare with committed files)
    """
    results = []
    for frame in read_frames(frames_dir, labels_dir, labels=False):
        labels = render_frame(frame, labels_dir)
        _, inst_path, sup_path = label_paths(labels_dir, frame.name)
        if write:
            write_png(inst_path, labels.instances)
            write_png(sup_path, labels.support)
        overlay = None
        if overlays_dir is not None:
            spec = load_spec(label_paths(labels_dir, frame.name)[0])
            overlay = write_png(Path(overlays_dir) / f"{frame.name}.overlay.png",
                                render_overlay(frame_picture(frame), labels, [o.name for o in spec.objects]))
        n = int(labels.instances.max(initial=0))
        pixels = np.bincount(labels.instances.ravel(), minlength=n + 1)[1:]
        results.append(FrameResult(frame.name, labels, pixels, overlay))
        log.info("%s: %d objects, %d pixels refined", frame.name, n, labels.refined)
    return results


# --- overlay --------------------------------------------------------------------------------------


def object_colours(n: int) -> np.ndarray:
    """(n, 3) uint8 distinct RGB colours (hues spaced by the golden ratio), deterministic."""
    hues = (np.arange(n) * 0.618034 + 0.07) % 1.0
    return np.array([[int(255 * c) for c in colorsys.hsv_to_rgb(h, 0.85, 1.0)] for h in hues], np.uint8).reshape(n, 3)


def _label_anchor(mask: np.ndarray) -> tuple[int, int]:
    """(u, v) of the mask pixel farthest from its border."""
    from scipy import ndimage

    dist = ndimage.distance_transform_edt(np.pad(mask, 1))[1:-1, 1:-1]
    v, u = np.unravel_index(int(np.argmax(dist)), dist.shape)
    return int(u), int(v)


def render_overlay(rgb: np.ndarray, labels: Labels, names: list[str] | None = None) -> np.ndarray:
    """A picture for checking labels by eye.

    Objects are tinted a distinct colour each, with a bright outline and their id; the support surface
    (class 1) is darkened and hatched white, the container (class 2) tinted blue.

    Parameters
    ----------
    rgb : (H, W, 3) uint8, the colour image (or any background)
    labels : the frame's labels, of the same H, W
    names : object names (unused in the picture; their count must match the ids when given)

    Returns
    -------
    (H, W, 3) uint8
    """
    from scipy import ndimage

    inst, sup = labels.instances, labels.support
    if rgb.shape[:2] != inst.shape:
        raise InputError(f"overlay background must be {inst.shape}, got {rgb.shape[:2]}")
    n = int(inst.max(initial=0))
    if names is not None and len(names) < n:
        raise InputError(f"overlay: {n} object ids but {len(names)} names")
    out = rgb.astype(np.float32)
    vv, uu = np.indices(inst.shape)
    hatch = (sup == SUPPORT) & (((uu + vv) // 3) % 4 == 0)
    out[sup == SUPPORT] = 0.75 * out[sup == SUPPORT]
    out[hatch] = 0.3 * out[hatch] + 0.7 * np.array([255, 255, 255])
    out[sup == CONTAINER] = 0.55 * out[sup == CONTAINER] + 0.45 * np.array([40, 80, 255])
    colours = object_colours(n).astype(np.float32)
    if n:
        obj = inst > 0
        out[obj] = 0.5 * out[obj] + 0.5 * colours[inst[obj].astype(np.int64) - 1]
        edge = obj & (ndimage.grey_dilation(inst, size=3) != ndimage.grey_erosion(inst, size=3))
        out[edge] = colours[inst[edge].astype(np.int64) - 1]
    img = Image.fromarray(np.clip(out, 0, 255).astype(np.uint8))
    draw = ImageDraw.Draw(img)
    font = ImageFont.load_default(size=max(12, inst.shape[0] // 40))
    for k in range(1, n + 1):
        mask = inst == k
        if not mask.any():
            continue
        u, v = _label_anchor(mask)
        box = draw.textbbox((u, v), str(k), font=font, anchor="mm")
        draw.rectangle((box[0] - 2, box[1] - 2, box[2] + 2, box[3] + 2), fill=(0, 0, 0))
        draw.text((u, v), str(k), font=font, anchor="mm", fill=tuple(int(c) for c in colours[k - 1]))
    return np.asarray(img)
