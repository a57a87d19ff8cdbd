"""Pinhole camera model (OpenCV optical frame: x right, y down, z forward).

Pixels are indexed ``(row, col) = (v, u)``. Depth is the z coordinate in the camera frame, in metres,
with 0 or NaN meaning "no reading".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from multicup.errors import InputError


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of a depth camera.

    Parameters
    ----------
    fx, fy : float, pixels
        Focal lengths.
    cx, cy : float, pixels
        Principal point (column, row).
    width, height : int, pixels
        Image size the intrinsics belong to.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if not np.isfinite(value):
                raise InputError(f"intrinsics {name} must be finite, got {value}")
        if self.fx <= 0 or self.fy <= 0:
            raise InputError(f"intrinsics focal lengths must be > 0, got fx={self.fx}, fy={self.fy}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise InputError(f"intrinsics image size must be > 0, got {self.width}x{self.height}")

    @classmethod
    def from_matrix(cls, K: np.ndarray, width: int, height: int) -> "Intrinsics":
        """Build from a (3, 3) camera matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``."""
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise InputError(f"intrinsics matrix must be (3, 3), got {K.shape}")
        if not np.all(np.isfinite(K)):
            raise InputError("intrinsics matrix has non-finite values")
        if abs(K[2, 2] - 1.0) > 1e-6 or abs(K[2, 0]) > 1e-9 or abs(K[2, 1]) > 1e-9 or abs(K[1, 0]) > 1e-9:
            raise InputError(f"intrinsics matrix must look like [[fx,s,cx],[0,fy,cy],[0,0,1]], got {K.tolist()}")
        return cls(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(width), int(height))

    @property
    def matrix(self) -> np.ndarray:
        """(3, 3) float64 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)`` of the image."""
        return (int(self.height), int(self.width))

    def scaled(self, height: int, width: int) -> "Intrinsics":
        """Intrinsics of the same camera for an image resized to ``(height, width)``."""
        sx = width / self.width
        sy = height / self.height
        return Intrinsics(
            self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5, width, height
        )

    def unproject(self, depth: np.ndarray, region: tuple[int, int, int, int] | None = None) -> np.ndarray:
        """Back-project a depth image to an organised point cloud in the camera frame.

        Parameters
        ----------
        depth : (H, W) float, metres, 0 or NaN = invalid
        region : (r0, r1, c0, c1), optional
            Back-project only the rows ``r0:r1`` and columns ``c0:c1`` (``depth`` is still the whole image).

        Returns
        -------
        points_cam : (H, W, 3) float64 (or the region's (r1 - r0, c1 - c0, 3)), metres; invalid pixels hold NaN.
        """
        depth = np.asarray(depth, dtype=np.float64)
        if depth.shape != self.shape:
            raise InputError(f"depth must be {self.shape} to match the intrinsics, got {depth.shape}")
        r0, r1, c0, c1 = (0, depth.shape[0], 0, depth.shape[1]) if region is None else region
        d = depth[r0:r1, c0:c1]
        z = np.where(d > 0, d, np.nan)
        out = np.empty(d.shape + (3,))
        np.divide((np.arange(c0, c1, dtype=np.float64) - self.cx)[None, :] * z, self.fx, out=out[..., 0])
        np.divide((np.arange(r0, r1, dtype=np.float64) - self.cy)[:, None] * z, self.fy, out=out[..., 1])
        out[..., 2] = z
        return out

    def unproject_pixels(self, depth: np.ndarray, vv: np.ndarray, uu: np.ndarray) -> np.ndarray:
        """Back-project only the integer pixels ``(vv, uu)`` (equal shapes S) of a depth image.

        Returns
        -------
        (*S, 3) float64, metres, camera frame: the same numbers as ``unproject(depth)[vv, uu]`` (NaN
        where the depth is invalid).
        """
        d = np.asarray(depth, dtype=np.float64)[vv, uu]
        z = np.where(d > 0, d, np.nan)
        out = np.empty(z.shape + (3,))
        np.divide((uu - self.cx) * z, self.fx, out=out[..., 0])
        np.divide((vv - self.cy) * z, self.fy, out=out[..., 1])
        out[..., 2] = z
        return out

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Project camera-frame points to pixel coordinates.

        Parameters
        ----------
        points_cam : (..., 3) float, metres, z > 0

        Returns
        -------
        vu : (..., 2) float64, pixels ``(row, col)``; NaN where z <= 0.
        """
        p = np.asarray(points_cam, dtype=np.float64)
        z = np.where(p[..., 2] > 0, p[..., 2], np.nan)
        u = p[..., 0] * self.fx / z + self.cx
        v = p[..., 1] * self.fy / z + self.cy
        return np.stack([v, u], axis=-1)
