"""Overview frames of the cell (bin, tote, gripper) as PNG pictures, for reports."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from multicup.sim.camera import render_rgb

if TYPE_CHECKING:
    from multicup.cell.picking import PickingCell


def save_frame(cell: PickingCell, path: str | Path, size: tuple[int, int] = (480, 360)) -> None:
    """Write an RGB render of the cell, seen from the front (-y) and above, to ``path`` (PNG).

    ``size`` is (width, height) in pixels.
    """
    from PIL import Image

    target = [cell.tote_center[0] / 2, 0.0, 0.1]
    rgb = render_rgb(cell.client, [target[0] - 0.15, -1.05, 0.95], target, size, fov_deg=50.0, near_m=0.1, far_m=5.0)
    Image.fromarray(rgb).save(path)
