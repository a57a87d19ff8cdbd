"""One entry point for every affordance source the CLI offers: the shipped network, the analytic
backend, or a file (PNG / .npy / Suction FCN .h5)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from multicup.geometry.camera import Intrinsics

#: Names that select a computed backend rather than a file.
BACKENDS = ("model", "analytic")


def compute_affordance(
    source: str,
    depth: np.ndarray,
    intrinsics: Intrinsics,
    T_world_camera: np.ndarray | None = None,
    mask: np.ndarray | None = None,
    background: np.ndarray | None = None,
    weights: str | Path | None = None,
) -> tuple[np.ndarray, str]:
    """Single-cup affordance of a depth image from ``source``.

    Parameters
    ----------
    source : "model" (the shipped SG-U-Net++, or ``weights``), "analytic", or a path to a map file
    depth : (H, W) float32, metres, 0 = invalid
    mask : (H, W) bool, optional workspace (bin) region
    background : (H, W) float32, metres, optional depth of the empty bin (pixels within 2 cm of it
        are not affordable)

    Returns
    -------
    affordance : (H, W) float32 in [0, 1]
    description : str, what produced it
    """
    from multicup.affordance.analytic import analytic_affordance, workspace_keep

    if source == "analytic":
        maps = analytic_affordance(depth, intrinsics, T_world_camera=T_world_camera, mask=mask, background=background)
        return maps.affordance.astype(np.float32), "analytic backend"
    if source == "model":
        from multicup.affordance.network import load_default_model, load_model, predict

        model = load_model(weights) if weights else load_default_model()
        aff = predict(model, depth, intrinsics).affordance
        desc = f"network {Path(weights).name}" if weights else "shipped SG-U-Net++ network"
    else:
        from multicup.datasets.files import read_affordance

        aff = read_affordance(source, depth.shape)
        desc = f"file {Path(source).name}"
    if mask is not None or background is not None:
        aff = aff * workspace_keep(depth, mask=mask, background=background)
    return np.asarray(aff, np.float32), desc
