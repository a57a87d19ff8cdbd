"""Affordance from a backend name or a map file: what ``multicup plan --affordance model|analytic|FILE`` takes.

The backends are chosen in :mod:`multicup.affordance.source` (the one place that maps a source to an
affordance function); this module only adds the file case, which reads the map with
:func:`multicup.datasets.files.read_affordance` (PNG, ``.npy`` or the Suction FCN ``.h5`` output, resized
to the depth image) and hands the array to :func:`multicup.affordance.source.loaded_affordance_fn`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from multicup.affordance.source import BACKENDS, SourceMaps, loaded_affordance_fn
from multicup.affordance.source import compute_maps as compute_backend_maps
from multicup.datasets.files import read_affordance
from multicup.geometry.camera import Intrinsics

__all__ = ["BACKENDS", "SourceMaps", "compute_maps"]


def compute_maps(
    source: str | Path,
    depth: np.ndarray,
    intrinsics: Intrinsics,
    T_world_camera: np.ndarray | None = None,
    mask: np.ndarray | None = None,
    background: np.ndarray | None = None,
    weights: str | Path | None = None,
) -> tuple[SourceMaps, str]:
    """Single-cup affordance (and, from a network with the boundary head, the boundary map) of a depth image
    from ``source``; a map file has no boundary map.

    Parameters
    ----------
    source : "model" (the shipped SG-U-Net++, or ``weights``), "analytic", or a path to a map file
    depth : (H, W) float32, metres, 0 = invalid
    intrinsics : Intrinsics
    T_world_camera : (4, 4) float, optional
    mask : (H, W) bool, optional workspace (bin) region
    background : (H, W) float32, metres, optional depth of the empty bin (pixels within 2 cm of it
        are not affordable)
    weights : path, optional, network weights for ``model``

    Returns
    -------
    maps : SourceMaps (``affordance`` (H, W) float32 in [0, 1], ``boundary`` or None)
    description : str, what produced it
    """
    if isinstance(source, str) and source in BACKENDS:
        return compute_backend_maps(source, depth, intrinsics, T_world_camera, mask, background, weights)
    fn = loaded_affordance_fn(read_affordance(source, depth.shape), mask=mask, background=background)
    return SourceMaps(fn(depth, intrinsics, T_world_camera)), f"file {Path(source).name}"
