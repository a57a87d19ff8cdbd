"""The two per-pixel maps of a single-cup affordance (:class:`AffordanceMaps`).

Both the analytic method and the network return them; their product is the affordance the planner reads.
A network with the boundary head adds a third map, the object-boundary probability.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from multicup.errors import InputError

__all__ = ["AffordanceMaps"]


@dataclass(frozen=True)
class AffordanceMaps:
    """Per-pixel single-cup affordance of one depth image.

    Attributes
    ----------
    quality : (H, W) float32 in [0, 1]
        Grasp quality (seal x stability); 0 where the cup cannot seal.
    approachability : (H, W) float32 in [0, 1]
        1 where the cup and gripper body can approach along the normal, 0 where not.
    boundary : (H, W) float32 in [0, 1], or None
        Probability that the pixel lies within 2 px of a boundary between two objects or an object and
        the bin / background (:mod:`multicup.affordance.boundaries`); from a network with the boundary
        head (``UNetPPConfig.boundary_head``), None from the analytic method and other models.
    """

    quality: np.ndarray
    approachability: np.ndarray
    boundary: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.quality.ndim != 2 or self.quality.shape != self.approachability.shape:
            raise InputError(
                f"quality and approachability must be equal (H, W) maps, got {self.quality.shape} "
                f"and {self.approachability.shape}"
            )
        if self.boundary is not None and self.boundary.shape != self.quality.shape:
            raise InputError(f"boundary must be an (H, W) map like quality {self.quality.shape}, got {self.boundary.shape}")

    @property
    def affordance(self) -> np.ndarray:
        """(H, W) float32 in [0, 1]: quality x approachability."""
        return (self.quality * self.approachability).astype(np.float32, copy=False)

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)``."""
        return self.quality.shape  # type: ignore[return-value]
