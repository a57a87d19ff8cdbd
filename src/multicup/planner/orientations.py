"""Gripper orientation sampling (paper Sec. 5.4, Algorithm 2) with the offline normal-to-axis map M.

Directions on the upper hemisphere are binned by azimuth ``theta = ii * da - pi`` and polar angle
``phi = jj * da`` (Eq. 6, 7). Two choices differ from the paper's text (docs/algorithm.md):

* the paper's index range ``ii = 0 .. pi/da`` covers only half of the azimuth circle; we use the whole
  circle, ``ii = 0 .. 2 pi/da - 1``, so normals facing any side are reachable;
* at the pole (``jj = 0``) every ``ii`` names the same direction; those bins are merged into one, so
  the vertical axis is not sampled 72 times.

Normals are assigned to the nearest bin (rounding, not truncation). Gamma is sampled over the whole
circle ``(-pi, pi]`` at the same interval, as the paper's text says (its index range again covers half).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np

from multicup.geometry.rotations import direction_from_angles, rotation_zyz, spherical_angles


@dataclass(frozen=True)
class DirectionBins:
    """The discrete directions of the upper hemisphere at one angle step.

    Attributes
    ----------
    step : float, radians
    n_theta, n_phi : int
        Number of azimuth and polar bins before pole merging.
    theta, phi : (D,) float64, radians
        Angles of each unique direction (the pole appears once, with theta = -pi).
    directions : (D, 3) float64
        Unit vectors.
    bin_to_dir : (n_theta, n_phi) int64
        Index into the unique directions for each ``(ii, jj)`` bin.
    """

    step: float
    n_theta: int
    n_phi: int
    theta: np.ndarray
    phi: np.ndarray
    directions: np.ndarray
    bin_to_dir: np.ndarray


@dataclass(frozen=True)
class OrientationMap:
    """The offline map ``M: (ii, jj) -> {(ii', jj')}`` as a boolean adjacency over unique directions.

    The planner reads only the rows of the normal bins it samples from (:meth:`rows`), computed when
    asked: a fresh process does not pay for the whole ``(D, D)`` table (D = 1297 at 5 degrees).

    Attributes
    ----------
    bins : DirectionBins
    eps1 : float, radians
    """

    bins: DirectionBins
    eps1: float

    def rows(self, entries: np.ndarray) -> np.ndarray:
        """(E, D) bool: ``feasible[entries]``, each row the same numbers as in :attr:`feasible`."""
        d = self.bins.directions
        out = np.zeros((len(entries), len(d)), bool)
        for r, e in enumerate(np.asarray(entries, np.int64).tolist()):
            # one matrix-vector product per row: the same arithmetic whichever rows are asked for
            out[r] = d @ d[e] > np.cos(self.eps1)
        return out

    @cached_property
    def feasible(self) -> np.ndarray:
        """(D, D) bool, read-only: ``feasible[a, b]``, gripper axis direction ``b`` within ``eps1`` of normal
        direction ``a``."""
        table = self.rows(np.arange(len(self.bins.directions)))
        table.setflags(write=False)
        return table


def _n_bins(step_rad: float) -> tuple[int, int]:
    n_theta = int(round(2 * np.pi / step_rad))
    n_phi = int(np.floor(np.pi / 2 / step_rad + 1e-9)) + 1
    return n_theta, n_phi


@lru_cache(maxsize=16)
def direction_bins(step_deg: float) -> DirectionBins:
    """Unique hemisphere directions at ``step_deg`` (cached; returned arrays are read-only)."""
    step = np.deg2rad(step_deg)
    n_theta, n_phi = _n_bins(step)
    ii, jj = np.meshgrid(np.arange(n_theta), np.arange(n_phi), indexing="ij")
    bin_to_dir = np.empty((n_theta, n_phi), dtype=np.int64)
    bin_to_dir[:, 0] = 0  # the pole: one direction for every ii
    rest = np.arange(n_theta * (n_phi - 1)).reshape(n_theta, n_phi - 1) + 1
    bin_to_dir[:, 1:] = rest
    theta = np.empty(1 + n_theta * (n_phi - 1))
    phi = np.empty_like(theta)
    theta[0], phi[0] = -np.pi, 0.0
    theta[1:] = (ii[:, 1:] * step - np.pi).ravel()
    phi[1:] = (jj[:, 1:] * step).ravel()
    directions = direction_from_angles(theta, phi)
    for a in (theta, phi, directions, bin_to_dir):
        a.setflags(write=False)
    return DirectionBins(step, n_theta, n_phi, theta, phi, directions, bin_to_dir)


@lru_cache(maxsize=16)
def orientation_map(step_deg: float, eps1_deg: float) -> OrientationMap:
    """The map from normal bins to feasible gripper-axis bins, once per ``(step, eps1)`` (cached; its rows
    are computed when read)."""
    return OrientationMap(direction_bins(step_deg), float(np.deg2rad(eps1_deg)))


def normal_bins(normals: np.ndarray, bins: DirectionBins) -> np.ndarray:
    """Unique-direction index of each normal (nearest ``(ii, jj)`` bin); -1 for downward normals.

    Parameters
    ----------
    normals : (P, 3) float, unit, world frame

    Returns
    -------
    (P,) int64
    """
    theta, phi = spherical_angles(normals)
    ii = np.rint((theta + np.pi) / bins.step).astype(np.int64) % bins.n_theta
    jj = np.rint(phi / bins.step).astype(np.int64)
    out = np.full(len(normals), -1, dtype=np.int64)
    ok = jj < bins.n_phi
    out[ok] = bins.bin_to_dir[ii[ok], jj[ok]]
    return out


@dataclass(frozen=True)
class OrientationSamples:
    """Sampled gripper orientations ``S_O``.

    Attributes
    ----------
    rotations : (O, 3, 3) float64
        ``R_z(theta) R_y(phi) R_z(gamma)``; the last column is the gripper axis ``n_g``.
    axis_index : (O,) int64
        Unique-direction index of each sample's gripper axis (samples with the same index share n_g).
    theta, phi, gamma : (O,) float64, radians
    entry_bins : (E,) int64
        The normal bins used as entries of M (top fraction by count).
    n_unique_normal_bins : int
    """

    rotations: np.ndarray
    axis_index: np.ndarray
    theta: np.ndarray
    phi: np.ndarray
    gamma: np.ndarray
    entry_bins: np.ndarray
    n_unique_normal_bins: int

    def __len__(self) -> int:
        return int(self.rotations.shape[0])


def gamma_samples(step_deg: float, symmetry_order: int = 1) -> np.ndarray:
    """Gamma values ``kk * da - pi`` covering ``(-pi, -pi + 2 pi / symmetry_order]``: (G,) float64 radians.

    With ``symmetry_order = n`` > 1 (a gripper that maps onto itself when turned by ``2 pi / n`` about
    its axis), the other ``n - 1`` copies of the range give the same cup positions with the cup IDs
    permuted, so one period suffices.
    """
    step = np.deg2rad(step_deg)
    n = int(round(2 * np.pi / step / max(1, symmetry_order)))
    return np.arange(1, n + 1) * step - np.pi


def sample_orientations(
    normals: np.ndarray, step_deg: float, eps1_deg: float, top_fraction: float = 0.1, symmetry_order: int = 1
) -> OrientationSamples:
    """Algorithm 2: orientations whose axis is within eps1 of the most frequent normal directions.

    Parameters
    ----------
    normals : (P, 3) float, unit, world frame (normals of the affordable points)
    step_deg : float, degrees (``Delta alpha``)
    eps1_deg : float, degrees
    top_fraction : float
        Keep the unique normal bins whose counts are in the top ``top_fraction`` (at least one bin).
    symmetry_order : int
        Sample gamma over one symmetry period of the gripper only (see :func:`gamma_samples`).

    Returns
    -------
    OrientationSamples (empty when no normal points upwards)
    """
    omap = orientation_map(float(step_deg), float(eps1_deg))
    bins = omap.bins
    idx = normal_bins(normals, bins)
    idx = idx[idx >= 0]
    if idx.size == 0:
        empty = np.zeros(0)
        return OrientationSamples(np.zeros((0, 3, 3)), np.zeros(0, np.int64), empty, empty, empty, np.zeros(0, np.int64), 0)
    uniq, counts = np.unique(idx, return_counts=True)
    n_keep = max(1, int(np.ceil(top_fraction * len(uniq))))
    order = np.lexsort((uniq, -counts))  # by count, descending; ties by bin index (deterministic)
    entries = np.sort(uniq[order[:n_keep]])
    axes = np.flatnonzero(omap.rows(entries).any(axis=0))
    gammas = gamma_samples(step_deg, symmetry_order)
    axis_index = np.repeat(axes, len(gammas))
    theta = bins.theta[axis_index]
    phi = bins.phi[axis_index]
    gamma = np.tile(gammas, len(axes))
    R = rotation_zyz(theta, phi, gamma)
    return OrientationSamples(R, axis_index, theta, phi, gamma, entries, int(len(uniq)))
