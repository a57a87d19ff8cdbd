"""Grasp checks: the normal direction check (Eq. 3), the distance check (Eq. 4), and, beyond the paper,
the disabled-cup collision check.

Two levels:

* :func:`voxel_normal_check` runs on every candidate (vectorised): each active cup's contact voxel must
  have a mean affordable-point normal within ``eps1`` of the gripper axis. The cup centre lies inside
  that voxel by construction (the TCP sits on the lattice corner ``m l + B_min`` and the cup's kernel
  cell is ``floor(R C^0 / l)``), so the voxel's mean normal is the normal at the contact, averaged over
  the >10 points the voxel holds.
* :func:`exact_checks` runs on the ranked candidates that are about to be returned: the contact point of
  each active cup is the affordable cloud point nearest to the cup centre; its normal must satisfy
  Eq. 3 and its distance to the TCP Eq. 4; and no disabled cup may collide with the scene.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

from multicup.config import PlannerConfig
from multicup.geometry.camera import Intrinsics
from multicup.geometry.voxels import voxel_means
from multicup.gripper import GripperSpec
from multicup.types import Candidates


@dataclass(frozen=True, eq=False)
class CheckSettings:
    """The gripper geometry and tolerances the exact checks apply (also read by the refinement and the
    single-cup fallback).

    Attributes
    ----------
    cups : (K, 3) float64, metres, cup centres ``C^0`` in the gripper frame
    cup_radius_m : float, metres
    eps1_rad : float, radians, Eq. 3's normal tolerance ``epsilon_1``
    eps2_m : float, metres, Eq. 4's distance tolerance ``epsilon_2``
    disabled_cup_check : bool, reject poses where the scene rises into a disabled cup
    collision_tolerance_m : float, metres, how far above the active cups' contact plane a point under a
        disabled cup may reach
    """

    cups: np.ndarray
    cup_radius_m: float
    eps1_rad: float
    eps2_m: float
    disabled_cup_check: bool = True
    collision_tolerance_m: float = 0.003

    @classmethod
    def from_config(cls, config: PlannerConfig, gripper: GripperSpec) -> "CheckSettings":
        """The planner's settings for ``gripper`` (``eps1_deg`` converted to radians)."""
        return cls(gripper.cups, gripper.cup_radius_m, float(np.deg2rad(config.eps1_deg)), config.eps2_m,
                   config.disabled_cup_check, config.collision_tolerance_m)

    @property
    def cup_distances(self) -> np.ndarray:
        """(K,) float64, metres, distances ``d^0_{c_i}`` of the cup centres from the TCP."""
        return np.linalg.norm(self.cups, axis=1)


def voxel_mean_normals(ids: np.ndarray, normals: np.ndarray, n_voxels: int) -> np.ndarray:
    """Unit mean normal of the points in each occupied voxel: (n_voxels, 3) float64.

    ``ids`` (P,) is each point's occupied-voxel id (:func:`multicup.geometry.voxels.occupied_ids`).
    """
    acc = voxel_means(ids, normals, n_voxels)
    norm = np.linalg.norm(acc, axis=1, keepdims=True)
    return acc / np.where(norm > 0, norm, 1.0)


def normal_table(voxel_normals: np.ndarray, axes: np.ndarray, eps1: float) -> np.ndarray:
    """(P_occ + 1, A) bool: voxel ``i``'s mean normal within ``eps1`` of axis ``a``; the last row stands
    for an inactive cup and is all True."""
    table = np.ones((len(voxel_normals) + 1, len(axes)), bool)
    table[:-1] = (voxel_normals @ axes.T) > np.cos(eps1)
    return table


def voxel_normal_check(
    contacts: np.ndarray, axis_slot: np.ndarray, voxel_normals: np.ndarray, axes: np.ndarray, eps1: float,
    table: np.ndarray | None = None,
) -> np.ndarray:
    """Eq. 3 on the contact voxels of every candidate.

    Parameters
    ----------
    contacts : (N, K) int, occupied-voxel id under each cup, -1 for inactive cups
    axis_slot : (N,) int, index of each candidate's gripper axis in ``axes``
    voxel_normals : (P_occ, 3) float, unit mean normal per occupied voxel
    axes : (A, 3) float, unit gripper axes
    eps1 : float, radians
    table : optional, :func:`normal_table` of these normals and axes (computed when not given)

    Returns
    -------
    (N,) bool, True where every active cup's voxel normal is within ``eps1`` of the axis.
    """
    if len(contacts) == 0:
        return np.zeros(0, bool)
    if table is None:
        table = normal_table(voxel_normals, axes, eps1)
    # one flat gather per cup, each over the candidates that still pass only
    A = table.shape[1]
    flat = np.ascontiguousarray(table).ravel()
    slot = np.asarray(axis_slot, np.int64)
    ids = np.where(contacts >= 0, contacts, len(voxel_normals)).astype(np.int64, copy=False)
    ok = flat[ids[:, 0] * A + slot]
    for k in range(1, contacts.shape[1]):
        live = np.flatnonzero(ok)
        ok[live] = flat[ids[live, k] * A + slot[live]]
    return ok


def voxel_normal_check_reference(contacts: np.ndarray, axis_slot: np.ndarray, voxel_normals: np.ndarray,
                                 axes: np.ndarray, eps1: float, table: np.ndarray | None = None) -> np.ndarray:
    """The first form of :func:`voxel_normal_check` (a 2-D gather per cup over every candidate), the tests'
    reference."""
    if len(contacts) == 0:
        return np.zeros(0, bool)
    if table is None:
        table = normal_table(voxel_normals, axes, eps1)
    ids = np.where(contacts >= 0, contacts, len(voxel_normals))
    ok = np.ones(len(contacts), bool)
    for k in range(contacts.shape[1]):
        ok &= table[ids[:, k], axis_slot]
    return ok


@dataclass(frozen=True)
class SceneSurface:
    """What the exact checks look at.

    Attributes
    ----------
    points : (P, 3) float64, metres, world: affordable points
    normals : (P, 3) float64, unit, world: their normals
    tree : cKDTree over ``points``
    depth : (H, W) float64, metres: the whole depth image (0 or NaN invalid); the planner reads the scene
        at some pixels only, so the cloud is unprojected on demand (:meth:`camera_points`)
    intrinsics : Intrinsics
    T_world_camera : (4, 4) float64
    """

    points: np.ndarray
    normals: np.ndarray
    tree: cKDTree
    depth: np.ndarray
    intrinsics: Intrinsics
    T_world_camera: np.ndarray

    @cached_property
    def T_camera_world(self) -> np.ndarray:
        """(4, 4) float64, the inverse of ``T_world_camera``."""
        R, t = self.T_world_camera[:3, :3], self.T_world_camera[:3, 3]
        T = np.eye(4)
        T[:3, :3] = R.T
        T[:3, 3] = -R.T @ t
        return T

    @property
    def image_shape(self) -> tuple[int, int]:
        """``(H, W)`` of the depth image."""
        return self.depth.shape[:2]

    def camera_points(self, vv: np.ndarray, uu: np.ndarray) -> np.ndarray:
        """The organised cloud at integer pixels ``(vv, uu)`` (equal shapes S), camera frame: (*S, 3)
        float64 metres, NaN where the depth is invalid (:meth:`Intrinsics.unproject_pixels`)."""
        return self.intrinsics.unproject_pixels(self.depth, vv, uu)

    def world_points(self, vv: np.ndarray, uu: np.ndarray) -> np.ndarray:
        """The cloud at integer pixels ``(vv, uu)``, world frame, metres (NaN invalid)."""
        T = self.T_world_camera
        return self.camera_points(vv, uu) @ T[:3, :3].T + T[:3, 3]


@dataclass(frozen=True)
class CheckResult:
    """Per-candidate outcome of :func:`exact_checks`.

    Attributes
    ----------
    ok : (N,) bool, every check passed
    normal_ok, distance_ok, collision_ok : (N,) bool
    contact_points : (N, K, 3) float64, nearest affordable point of each active cup (NaN for the others)
    angle_error : (N, K) float64, radians, ``arccos(n_cp . n_g)`` (active cups; NaN otherwise)
    distance_error : (N, K) float64, metres, ``|d_cp - d_c0|`` (active cups; NaN otherwise)
    """

    ok: np.ndarray
    normal_ok: np.ndarray
    distance_ok: np.ndarray
    collision_ok: np.ndarray
    contact_points: np.ndarray
    angle_error: np.ndarray
    distance_error: np.ndarray


#: Samples across a cup footprint's pixel window, per side (at most, odd: the centre is one; the
#: refinement's plane fits).
FOOTPRINT_SAMPLES = 17
#: Largest half-side of a cup's pixel window (the checks and the footprints).
MAX_WINDOW_PX = 64
#: Samples across a disabled cup's pixel window, per side (the collision check), and the coarse pass's.
CUP_SAMPLES = 11
CUP_COARSE = (2, 5, 8)


def cup_window_px(intrinsics: Intrinsics, centres_cam: np.ndarray, reach_m: float) -> np.ndarray:
    """(M,) int64: the half-side ``ceil(reach_m f / z) + 1`` pixels (at most ``MAX_WINDOW_PX``) of the
    window that covers ``reach_m`` around each camera-frame point (``f = max(fx, fy)``, ``z`` its depth,
    at least 1 mm; 1 m where it is NaN)."""
    z = np.maximum(np.nan_to_num(np.asarray(centres_cam, np.float64)[:, 2], nan=1.0), 1e-3)
    f = max(intrinsics.fx, intrinsics.fy)
    return np.minimum(np.ceil(reach_m * f / z).astype(np.int64) + 1, MAX_WINDOW_PX)


def disabled_cup_collisions(
    cands: Candidates, surface: SceneSurface, cup_radius: float, contact_heights: np.ndarray, tolerance: float
) -> np.ndarray:
    """(N,) bool: True where no disabled cup has scene points rising into it.

    A scene point collides with a disabled cup when it lies within the cup radius of the cup axis and
    more than ``tolerance`` above the plane of the active cups' contact points (measured along
    ``n_g``; ``contact_heights`` (N,) is that plane's offset from the cup plane). Points come from
    the whole depth image (not only affordable pixels): ``CUP_SAMPLES`` x ``CUP_SAMPLES`` pixels evenly
    over the window of half-side ``r = ceil(cup_radius f / z) + 1`` pixels (at most 64) around the
    projection of the cup centre, at the cup's own depth ``z``. The window depends on the cup alone, so a
    candidate's outcome does not depend on the others checked with it (the selection relies on that,
    :mod:`multicup.planner.selection`).
    """
    N, K, _ = cands.cup_centers.shape
    ok = np.ones(N, bool)
    disabled = ~cands.active
    if not disabled.any():
        return ok
    n_idx, k_idx = np.nonzero(disabled)
    C = cands.cup_centers[n_idx, k_idx]  # (M, 3)
    axis = cands.rotations[n_idx, :, 2]
    T = surface.T_camera_world
    C_cam = C @ T[:3, :3].T + T[:3, 3]
    vu = surface.intrinsics.project(C_cam)
    r_px = cup_window_px(surface.intrinsics, C_cam, cup_radius).astype(np.float64)
    base = contact_heights[n_idx]
    # (the test runs in the camera frame: heights and distances do not depend on the frame)
    axis_cam = axis @ T[:3, :3].T
    t = np.linspace(-1.0, 1.0, CUP_SAMPLES)
    # Coarse pass on a sub-grid of the same samples (centre included): a hit there is a hit of the full
    # check, so only the cups that pass it need the full grid (same result, less work).
    bad = _cup_hits(surface, vu, r_px, C_cam, axis_cam, base, cup_radius, tolerance, t[list(CUP_COARSE)])
    rest = np.flatnonzero(~bad)
    if len(rest):
        bad[rest] = _cup_hits(surface, vu[rest], r_px[rest], C_cam[rest], axis_cam[rest], base[rest], cup_radius,
                              tolerance, t)
    ok[n_idx[bad]] = False
    return ok


def _cup_hits(surface: SceneSurface, vu: np.ndarray, r_px: np.ndarray, C: np.ndarray, axis: np.ndarray,
              base: np.ndarray, cup_radius: float, tolerance: float, t: np.ndarray) -> np.ndarray:
    """(M,) bool: some scene point at the pixels ``vu + r_px (t_i, t_j)`` (rounded; ``t`` fractions of the
    window in [-1, 1]) lies within the cup radius of its axis and more than ``tolerance`` above ``base``
    (cup centres ``C`` and ``axis`` in the camera frame)."""
    H, W = surface.image_shape
    tv, tu = np.meshgrid(t, t, indexing="ij")
    vv = np.rint(vu[:, :1] + r_px[:, None] * tv.ravel()[None])
    uu = np.rint(vu[:, 1:] + r_px[:, None] * tu.ravel()[None])
    inside = (vv >= 0) & (vv < H) & (uu >= 0) & (uu < W)  # (False where NaN)
    vv = np.where(inside, vv, 0).astype(np.int64)
    uu = np.where(inside, uu, 0).astype(np.int64)
    rel = surface.camera_points(vv, uu) - C[:, None, :]  # (M, S, 3)
    h = np.einsum("msc,mc->ms", rel, axis)
    lateral2 = np.einsum("msc,msc->ms", rel, rel) - h * h  # squared distance from the cup axis
    with np.errstate(invalid="ignore"):
        hit = inside & (lateral2 < cup_radius * cup_radius) & (h > base[:, None] + tolerance)
    return hit.any(axis=1)


def exact_checks(cands: Candidates, surface: SceneSurface, settings: CheckSettings) -> CheckResult:
    """Eq. 3, Eq. 4 and (``settings.disabled_cup_check``) the disabled-cup check at the nearest affordable
    cloud point of each active cup of ``cands`` (N candidates, world frame)."""
    cup_distances, cup_radius = settings.cup_distances, settings.cup_radius_m
    eps1, eps2 = settings.eps1_rad, settings.eps2_m
    N, K, _ = cands.cup_centers.shape
    act = cands.active
    n_i, k_i = np.nonzero(act)  # only the active cups make contact
    _, nn = surface.tree.query(cands.cup_centers[n_i, k_i])
    cp = np.full((N, K, 3), np.nan)
    n_cp = np.full((N, K, 3), np.nan)
    cp[n_i, k_i] = surface.points[nn]
    n_cp[n_i, k_i] = surface.normals[nn]
    axis = cands.rotations[:, :, 2]
    cos = np.einsum("nkc,nc->nk", n_cp, axis)
    angle = np.arccos(np.clip(cos, -1, 1))
    d_cp = np.linalg.norm(cp - cands.positions[:, None, :], axis=-1)
    dist_err = np.abs(d_cp - cup_distances[None, :])
    normal_ok = np.all((angle < eps1) | ~act, axis=1)
    distance_ok = np.all((dist_err < eps2) | ~act, axis=1)
    collision_ok = np.ones(N, bool)
    todo = normal_ok & distance_ok
    if settings.disabled_cup_check and todo.any():
        h = np.einsum("nkc,nc->nk", cp - cands.cup_centers, axis)
        heights = np.where(act, h, 0.0).sum(axis=1) / np.maximum(act.sum(axis=1), 1)
        sub = np.flatnonzero(todo)
        collision_ok[sub] = disabled_cup_collisions(cands.take(sub), surface, cup_radius, heights[sub],
                                                   settings.collision_tolerance_m)
    return CheckResult(
        normal_ok & distance_ok & collision_ok, normal_ok, distance_ok, collision_ok, cp,
        np.where(act, angle, np.nan), np.where(act, dist_err, np.nan),
    )


def image_footprints(surface: SceneSurface, centres: np.ndarray, radius: float, up: np.ndarray, *,
                     window_px: int | None = None, stride: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Contact point and footprint plane of cups on the whole organised cloud (not only affordable points).

    The contact is the scene point nearest to each cup centre within a pixel window around the centre's
    projection; the plane is fitted to the scene points within ``radius`` of the contact.

    Parameters
    ----------
    centres : (M, 3) float, metres, world ; radius : float, metres ; up : (M, 3) float, normal orientation

    Returns
    -------
    contact : (M, 3) float64 (NaN if no point) ; normals : (M, 3) float64 ; n_points : (M,) int64
    """
    M = len(centres)
    T = surface.T_camera_world
    C_cam = centres @ T[:3, :3].T + T[:3, 3]
    up_cam = np.asarray(up, np.float64) @ T[:3, :3].T
    vu = surface.intrinsics.project(C_cam)
    # one window for all (the nearest cup's, the largest)
    r_px = window_px or int(cup_window_px(surface.intrinsics, C_cam, 1.3 * radius).max(initial=1))
    H, W = surface.image_shape
    if stride:
        off = np.arange(-r_px, r_px + 1, stride)
    else:  # at most FOOTPRINT_SAMPLES a side, evenly and symmetrically over the window, the centre included
        off = np.unique(np.rint(np.linspace(-r_px, r_px, min(2 * r_px + 1, FOOTPRINT_SAMPLES))).astype(np.int64))
    dv, du = np.meshgrid(off, off, indexing="ij")
    vv = np.rint(np.nan_to_num(vu[:, 0], nan=-1e6))[:, None] + dv.ravel()[None]
    uu = np.rint(np.nan_to_num(vu[:, 1], nan=-1e6))[:, None] + du.ravel()[None]
    inside = (vv >= 0) & (vv < H) & (uu >= 0) & (uu < W)
    # in the camera frame (distances and planes do not depend on it); results mapped back to the world
    P = surface.camera_points(np.where(inside, vv, 0).astype(np.int64), np.where(inside, uu, 0).astype(np.int64))
    ok = inside & np.isfinite(P[..., 2])
    P[~ok] = 0.0  # (a fresh array; the masks below keep these points out, and no NaN reaches the products)
    rel0 = P - C_cam[:, None, :]
    d = np.where(ok, np.einsum("msc,msc->ms", rel0, rel0), np.inf)
    nearest = np.argmin(d, axis=1)
    contact = P[np.arange(M), nearest]
    has = np.isfinite(d[np.arange(M), nearest])
    contact[~has] = np.nan
    rel1 = P - contact[:, None, :]
    with np.errstate(invalid="ignore"):
        inr = ok & (np.einsum("msc,msc->ms", rel1, rel1) < radius * radius)
    cnt = inr.sum(axis=1)
    w = inr.astype(np.float64)
    # batched matrix products, measured 4-8x faster than the equivalent where/sum and einsum here
    mean = np.matmul(w[:, None, :], P)[:, 0] / np.maximum(cnt, 1)[:, None]
    rel = (P - mean[:, None, :]) * w[..., None]
    cov = np.matmul(rel.transpose(0, 2, 1), rel) / np.maximum(cnt, 1)[:, None, None]
    _, vecs = np.linalg.eigh(cov)
    n = vecs[:, :, 0]
    n = np.where((np.einsum("mc,mc->m", n, up_cam) < 0)[:, None], -n, n)
    n[cnt < 3] = np.nan
    Tw = surface.T_world_camera
    contact = contact @ Tw[:3, :3].T + Tw[:3, 3]
    n = n @ Tw[:3, :3].T
    return contact, n, cnt.astype(np.int64)
