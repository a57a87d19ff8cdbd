"""Reader for the Suction FCN format (Zeng et al., ARC 2017; andyzeng/arc-robot-vision).

Layout of one frame named ``NAME`` in a folder::

    NAME.color.png        640x480 RGB
    NAME.depth.png        16-bit depth in deci-millimetres (1e-4 m), 0 = no reading
    *camera-intrinsics.txt 3x3 camera matrix (whitespace separated)
    results.h5 / NAME-results.h5 / test-results.h5
                          network output, dataset ``results`` (1, 3, h, w), channel 1 = suction affordance
    label/NAME.png        optional manual labels: 128 = suctionable, 255 = not, 0 = unlabelled
    background.depth.png  optional empty-bin depth (the demo names it ``test-background.depth.png``)

The demo's ``*.ourdata.*`` depth is 8-bit and not metric: it is refused.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from multicup.datasets.files import _existing, _read_image, read_affordance, read_color, read_depth, read_intrinsics
from multicup.errors import InputError
from multicup.types import Observation

#: Metres per unit of Suction FCN depth PNGs.
DEPTH_SCALE = 1e-4


@dataclass(frozen=True)
class SuctionFCNFrame:
    """One Suction FCN frame.

    Attributes
    ----------
    name : str
    observation : Observation (depth in metres, intrinsics; default world frame)
    affordance : (H, W) float32 in [0, 1]: the network output (resized) or the labels (1 = suctionable)
    affordance_source : "network" | "labels"
    color : (H, W, 3) uint8 or None
    background_depth : (H, W) float32 metres or None
    """

    name: str
    observation: Observation
    affordance: np.ndarray
    affordance_source: str
    color: np.ndarray | None
    background_depth: np.ndarray | None


def read_label_affordance(path: str | Path, shape: tuple[int, int]) -> np.ndarray:
    """Manual labels as affordance: 128 -> 1 (suctionable), 255 and 0 -> 0: (H, W) float32."""
    p = _existing(path, "label")
    lab = _read_image(p, "label")
    if lab.ndim == 3:
        lab = lab[..., 0]
    if lab.shape != tuple(shape):
        raise InputError(f"label {p} is {lab.shape}, the depth is {tuple(shape)}")
    values = set(np.unique(lab).tolist())
    if not values <= {0, 128, 255}:
        raise InputError(f"label {p} must hold only 0, 128, 255; found {sorted(values)[:8]}")
    return (lab == 128).astype(np.float32)


def load_frame(
    folder: str | Path, name: str = "test-image", affordance: str | Path | None = None, depth_file: str | Path | None = None
) -> SuctionFCNFrame:
    """Load a Suction FCN frame from ``folder``.

    Parameters
    ----------
    folder : the frame's folder
    name : the file prefix (``test-image`` in the demo)
    affordance : an explicit affordance file; default: ``label/NAME.png`` if present, else the first of
        ``NAME-results.h5``, ``results.h5``, ``test-results.h5``
    """
    d = Path(folder)
    if not d.is_dir():
        raise InputError(f"Suction FCN folder not found: {d}")
    depth_path = Path(depth_file) if depth_file is not None else d / f"{name}.depth.png"
    depth = read_depth(depth_path, DEPTH_SCALE)
    H, W = depth.shape
    intr_files = sorted(d.glob("*camera-intrinsics.txt"))
    if not intr_files:
        raise InputError(f"no *camera-intrinsics.txt in {d}")
    intr = read_intrinsics(intr_files[0], W, H)
    source = "network"
    if affordance is not None:
        p = Path(affordance)
        aff = read_label_affordance(p, (H, W)) if p.parent.name == "label" else read_affordance(p, (H, W))
        source = "labels" if p.parent.name == "label" else "network"
    elif (d / "label" / f"{name}.png").exists():
        aff, source = read_label_affordance(d / "label" / f"{name}.png", (H, W)), "labels"
    else:
        for cand in (f"{name}-results.h5", "results.h5", "test-results.h5"):
            if (d / cand).exists():
                aff = read_affordance(d / cand, (H, W))
                break
        else:
            raise InputError(f"no affordance for {name} in {d} (label/{name}.png or a results .h5)")
    color = None
    if (d / f"{name}.color.png").exists():
        color = read_color(d / f"{name}.color.png")
    bg = None
    for cand in ("background.depth.png", "test-background.depth.png"):
        if (d / cand).exists():
            bg = read_depth(d / cand, DEPTH_SCALE)
            break
    return SuctionFCNFrame(name, Observation(depth, intr), aff, source, color, bg)
