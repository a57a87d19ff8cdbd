"""Pose-error metrics of planned grasps (paper Table 1, Eq. 3 and Eq. 4), per active cup.

For every active cup of a grasp:

* contact point ``cp`` = the cloud point nearest to the cup centre;
* contact normal ``n_cp`` = the normal of the plane fitted to the cloud within one cup radius of ``cp``
  (the cup's footprint). A normal from a handful of neighbours would measure sensor noise, not the
  grasp;
* position error (Eq. 4) = ``| |cp - P| - d0 |``, the contact's distance to the TCP against the cup's
  design distance;
* orientation error (Eq. 3) = ``arccos(n_cp . n_g)``;
* plane offset = ``|(cp - C) . n_g|``, how far the contact lies off the cup plane along the axis (a cup
  hovering above or pressing into the surface), which Eq. 4 alone does not see.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from multicup.geometry.planes import footprint_planes
from multicup.types import Grasp


@dataclass(frozen=True)
class CupErrors:
    """Errors of the active cups of a set of grasps (one row per active cup).

    Attributes
    ----------
    grasp : (M,) int, index of the grasp in the evaluated list
    cup : (M,) int, cup index
    position_error : (M,) float, metres
    orientation_error_deg : (M,) float, degrees
    plane_offset : (M,) float, metres
    footprint_points : (M,) int, cloud points in the footprint
    """

    grasp: np.ndarray
    cup: np.ndarray
    position_error: np.ndarray
    orientation_error_deg: np.ndarray
    plane_offset: np.ndarray
    footprint_points: np.ndarray

    def rows(self) -> list[dict]:
        """One JSON-ready dict per cup."""
        return [
            {"grasp": int(g), "cup": int(c), "position_error_m": float(p), "orientation_error_deg": float(o),
             "plane_offset_m": float(f), "footprint_points": int(n)}
            for g, c, p, o, f, n in zip(self.grasp, self.cup, self.position_error, self.orientation_error_deg,
                                        self.plane_offset, self.footprint_points, strict=True)
        ]


def grasp_errors(grasps: list[Grasp], cloud_world: np.ndarray, cups: np.ndarray, cup_radius: float,
                 tree: cKDTree | None = None) -> CupErrors:
    """Per-cup errors of ``grasps`` against the scene cloud.

    Parameters
    ----------
    grasps : list of Grasp (world frame)
    cloud_world : (P, 3) float, metres: the valid scene points, world frame
    cups : (K, 3) float, metres, gripper-frame cup centres
    cup_radius : float, metres
    tree : optional cKDTree over ``cloud_world``
    """
    tree = tree or cKDTree(cloud_world)
    g_idx, k_idx, centres, axes, tcps = [], [], [], [], []
    for i, g in enumerate(grasps):
        for k in np.flatnonzero(g.active_cups):
            g_idx.append(i)
            k_idx.append(k)
            centres.append(g.cup_centers[k])
            axes.append(g.axis)
            tcps.append(g.position)
    if not g_idx:
        z = np.zeros(0)
        return CupErrors(z.astype(int), z.astype(int), z, z, z, z.astype(int))
    centres, axes, tcps = np.array(centres), np.array(axes), np.array(tcps)
    k_idx = np.array(k_idx)
    cp, n, _, npts = footprint_planes(tree, cloud_world, centres, cup_radius, up=axes)
    d0 = np.linalg.norm(cups[k_idx], axis=1)
    pos = np.abs(np.linalg.norm(cp - tcps, axis=1) - d0)
    ori = np.degrees(np.arccos(np.clip(np.einsum("mc,mc->m", n, axes), -1, 1)))
    off = np.abs(np.einsum("mc,mc->m", cp - centres, axes))
    return CupErrors(np.array(g_idx), k_idx, pos, ori, off, npts)


def mean_sd(x: np.ndarray) -> tuple[float, float]:
    """Mean and (population) standard deviation, NaN-safe; (nan, nan) for no data."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return float("nan"), float("nan")
    return float(x.mean()), float(x.std())
