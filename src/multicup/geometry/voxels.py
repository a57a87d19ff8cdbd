"""Binary voxel grid of a point cloud (paper Sec. 5.3)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from multicup.errors import InputError

#: Most cells a dense voxel grid may have: about 0.4 GB for its counts, occupancy and cell ids together
#: (a 640x480 bin scene at l = 5 mm has about 0.6 million; a 1.2 m x 1 m x 1 m pallet 10 million).
MAX_GRID_CELLS = 20_000_000


@dataclass(frozen=True)
class VoxelGrid:
    """A binary occupancy grid on an axis-aligned lattice of cell size ``l``.

    Cell ``(i, j, k)`` covers ``[origin + (i, j, k) * l, origin + (i, j, k) * l + l)``.

    Attributes
    ----------
    occupancy : (X, Y, Z) bool
        True where the cell holds more than ``point_threshold`` points.
    counts : (X, Y, Z) int32
        Number of points in each cell.
    origin : (3,) float64, metres
        ``B_min``, the minimum corner of the points' bounding box.
    voxel_size : float, metres
        ``l``.
    """

    occupancy: np.ndarray
    counts: np.ndarray
    origin: np.ndarray
    voxel_size: float

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(X, Y, Z)``."""
        return tuple(int(s) for s in self.occupancy.shape)  # type: ignore[return-value]

    def occupied_indices(self) -> np.ndarray:
        """(P_occ, 3) int64 indices of occupied cells, in C order."""
        return np.argwhere(self.occupancy)

    @cached_property
    def id_grid(self) -> np.ndarray:
        """(X, Y, Z) int64: the index of each occupied cell in :meth:`occupied_indices`, -1 elsewhere
        (computed once per grid)."""
        occ = self.occupied_indices()
        vid = np.full(self.shape, -1, dtype=np.int64)
        vid[occ[:, 0], occ[:, 1], occ[:, 2]] = np.arange(len(occ))
        return vid

    def cell_of(self, points: np.ndarray) -> np.ndarray:
        """Integer cell index of points: (..., 3) metres -> (..., 3) int64 (may lie outside the grid)."""
        return np.floor((np.asarray(points, np.float64) - self.origin) / self.voxel_size).astype(np.int64)

    def corner(self, idx: np.ndarray) -> np.ndarray:
        """Minimum corner of cells: (..., 3) int -> (..., 3) float64 metres (``idx * l + B_min``)."""
        return np.asarray(idx, np.float64) * self.voxel_size + self.origin


def grid_cells(points: np.ndarray, voxel_size: float) -> tuple[np.ndarray, float]:
    """The span (3,) of ``points`` (N, 3), metres, and the cells of the dense grid that
    :func:`voxelize` would allocate over it at ``voxel_size`` (metres), without allocating it."""
    span = points.max(axis=0) - points.min(axis=0)
    return span, float(np.prod(np.floor(span / voxel_size) + 1))


def voxelize(points: np.ndarray, voxel_size: float, point_threshold: int = 10,
             max_cells: int = MAX_GRID_CELLS) -> VoxelGrid:
    """Voxel-downsample points into a binary grid.

    The grid spans the points' bounding box: ``B_min = min(points)`` and
    ``N = floor((B_max - B_min) / l) + 1`` cells per axis. (The paper writes ``floor((B_max - B_min) / l)``,
    which leaves the points at ``B_max`` outside the grid; the ``+ 1`` keeps every point.)

    Parameters
    ----------
    points : (P, 3) float, metres, world frame, finite
    voxel_size : float, metres, > 0 (``l``)
    point_threshold : int
        A cell is occupied when it holds *more than* this many points (paper: 10).
    max_cells : int
        Refuse a grid of more cells than this before allocating it (:data:`MAX_GRID_CELLS`).

    Returns
    -------
    VoxelGrid

    Raises
    ------
    InputError
        Bad points or cell size, or a grid of more than ``max_cells`` cells (the message gives the span).
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise InputError(f"points must be (P, 3), got {points.shape}")
    if points.shape[0] == 0:
        raise InputError("points is empty: no cell can be occupied")
    if not np.all(np.isfinite(points)):
        raise InputError("points has non-finite values")
    if not voxel_size > 0:
        raise InputError(f"voxel_size must be > 0, got {voxel_size}")
    origin = points.min(axis=0)
    span, cells = grid_cells(points, voxel_size)
    if cells > max_cells:
        raise InputError(
            f"the points span {span[0]:.3g} x {span[1]:.3g} x {span[2]:.3g} m: a voxel grid of "
            f"{cells:.3g} cells at {voxel_size} m, more than {max_cells}")
    idx = np.floor((points - origin) / voxel_size).astype(np.int64)
    shape = tuple(int(s) for s in idx.max(axis=0) + 1)
    lin = np.ravel_multi_index((idx[:, 0], idx[:, 1], idx[:, 2]), shape)
    counts = np.bincount(lin, minlength=int(np.prod(shape))).astype(np.int32).reshape(shape)
    return VoxelGrid(counts > point_threshold, counts, origin, float(voxel_size))


def occupied_ids(grid: VoxelGrid, points: np.ndarray) -> np.ndarray:
    """Occupied-voxel id (index into :meth:`VoxelGrid.occupied_indices`) of each point, -1 if its cell
    is not occupied: (P, 3) metres -> (P,) int64."""
    vid = grid.id_grid
    cell = np.clip(grid.cell_of(points), 0, np.array(grid.shape) - 1)
    return vid[cell[:, 0], cell[:, 1], cell[:, 2]]


def voxel_means(ids: np.ndarray, values: np.ndarray, n_voxels: int) -> np.ndarray:
    """Mean of ``values`` (P, C) over the points of each occupied voxel: (n_voxels, C) float64."""
    ok = ids >= 0
    cnt = np.bincount(ids[ok], minlength=n_voxels)
    out = np.stack([np.bincount(ids[ok], weights=values[ok, c], minlength=n_voxels) for c in range(values.shape[1])], axis=1)
    return out / np.maximum(cnt, 1)[:, None]
