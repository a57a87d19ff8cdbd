"""Per-cup seal check of planned grasps (beyond the paper; ``PlannerConfig.seal_check``).

The paper's checks look at each cup's contact point: its normal within ``eps1`` of the gripper axis
(Eq. 3) and its distance from the TCP (Eq. 4). A cup that passes them can still leak: its rim hangs
over an edge, straddles two objects, or sits on a curved or tilted patch. In the picking cell these
are the ``partial_rim``, ``several_bodies`` and ``tilted`` seal failures that cost most multi-object
picks. This module looks at the rim instead, on the sensed depth image, with the project's one seal
model (:func:`multicup.geometry.ring.fit_ring`, SuctionNet's ring):

1. the cup centre is moved along its camera ray onto the sensed surface (kept as it is where that
   pixel has no depth);
2. ``ring_points`` points on a circle of ``rim_radius_m`` around it, perpendicular to the gripper axis,
   are projected onto the surface along the camera rays, and a plane is fitted to them;
3. the tests, in order, the first failing one naming the reason (:data:`SEAL_REASONS`):

   - ``no_surface``: a ring point falls outside the image or on missing depth;
   - ``several_objects``: a ring pixel is labelled with another object than the cup's contact in the
     object map (a rim across the seam of two flush boxes; pixels of no object do not count);
   - ``partial_rim``: a ring point lies more than ``max_offset_m`` (the lip's stroke) above or below
     the centre along the axis (the rim falls off an edge);
   - ``tilted``: the fitted plane's normal is more than ``max_tilt_deg`` off the gripper axis;
   - ``weak``: the seal score (SuctionNet's ``clip(1 - D / max_deformation_m)``, ``D`` the RMS
     deformation of the ring) is below ``min_score``;
   - else ``sealed``.

The gates' defaults are the simulated cell's suction model (a 6 mm lip stroke, a 15 deg tilt
tolerance); ``min_score`` and the calibration of the score to a probability
(:meth:`SealSettings.probability`) come from the cell's outcomes on validation seeds
(``docs/sealing.md``). What the planner does with the result: :mod:`multicup.planner.expected`.
Frames: the grasp and its cups in the world frame, the depth image in the camera frame; metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from multicup.config import PlannerConfig
from multicup.geometry.ring import fit_ring
from multicup.gripper import GripperSpec
from multicup.planner.checks import SceneSurface

#: Why a cup passes (``sealed``) or fails the check, in the order the tests run.
SEAL_REASONS = ("sealed", "no_surface", "several_objects", "partial_rim", "tilted", "weak")


@dataclass(frozen=True)
class SealSettings:
    """What the seal check reads from :class:`PlannerConfig` and the gripper.

    Attributes
    ----------
    rim_radius_m : float, metres, radius of the ring (``seal_rim_fraction`` x the cup radius)
    ring_points : int
    max_deformation_m : float, metres, SuctionNet's ``D_max``
    max_offset_m : float, metres, the lip's stroke
    max_tilt_deg : float, degrees
    min_score : float in [0, 1]
    logit_intercept, logit_slope : float, the calibration ``p = 1 / (1 + exp(-(a + b s)))``
    """

    rim_radius_m: float
    ring_points: int
    max_deformation_m: float
    max_offset_m: float
    max_tilt_deg: float
    min_score: float
    logit_intercept: float
    logit_slope: float

    @classmethod
    def from_config(cls, config: PlannerConfig, gripper: GripperSpec) -> "SealSettings":
        """The settings of ``config`` for ``gripper``'s cups."""
        return cls(config.seal_rim_fraction * gripper.cup_radius_m, config.seal_ring_points,
                   config.seal_max_deformation_m, config.seal_max_offset_m, config.seal_max_tilt_deg,
                   config.seal_min_score, config.seal_logit_intercept, config.seal_logit_slope)

    def probability(self, score: np.ndarray) -> np.ndarray:
        """Calibrated probability that a cup with seal score ``score`` (any shape, in [0, 1]) seals in
        the cell: the logistic curve fitted on validation seeds (``docs/sealing.md``)."""
        z = self.logit_intercept + self.logit_slope * np.asarray(score, np.float64)
        return 1.0 / (1.0 + np.exp(-z))


@dataclass(frozen=True)
class CupSeals:
    """The seal check of M cups.

    Attributes
    ----------
    scores : (M,) float64 in [0, 1], SuctionNet's seal score of the ring (0 where a ring point has no
        surface)
    reasons : tuple of M str, each one of :data:`SEAL_REASONS`
    tilt_deg : (M,) float64, degrees, angle between the fitted rim plane and the gripper axis
    """

    scores: np.ndarray
    reasons: tuple[str, ...]
    tilt_deg: np.ndarray

    @property
    def passed(self) -> np.ndarray:
        """(M,) bool, the cups whose reason is ``sealed``."""
        return np.array([r == "sealed" for r in self.reasons], bool)


def cup_seals(surface: SceneSurface, centres: np.ndarray, axes: np.ndarray, settings: SealSettings, *,
              contact_labels: np.ndarray | None = None, label_image: np.ndarray | None = None) -> CupSeals:
    """The seal check of cups (see the module docstring).

    Parameters
    ----------
    surface : SceneSurface (its depth image, intrinsics and ``T_world_camera`` are read)
    centres : (M, 3) float, metres, world: cup centres
    axes : (M, 3) float, unit, world: the gripper axis at each cup (pointing away from the surface)
    settings : SealSettings
    contact_labels : (M,) int, optional, keyword-only: each cup's object (-1: none)
    label_image : (H, W) int, optional, keyword-only: the object map's labels (-1: no object); with
        ``contact_labels``, enables the ``several_objects`` test

    Returns
    -------
    CupSeals
    """
    centres = np.asarray(centres, np.float64).reshape(-1, 3)
    axes = np.asarray(axes, np.float64).reshape(-1, 3)
    M = len(centres)
    if M == 0:
        return CupSeals(np.zeros(0), (), np.zeros(0))
    T = surface.T_camera_world
    c_cam = centres @ T[:3, :3].T + T[:3, 3]
    a_cam = axes @ T[:3, :3].T
    H, W = surface.image_shape
    vu = surface.intrinsics.project(c_cam)
    v = np.rint(np.nan_to_num(vu[:, 0], nan=-1.0))
    u = np.rint(np.nan_to_num(vu[:, 1], nan=-1.0))
    inside = (v >= 0) & (v < H) & (u >= 0) & (u < W)
    at = surface.camera_points(np.where(inside, v, 0).astype(np.int64), np.where(inside, u, 0).astype(np.int64))
    on = inside & np.isfinite(at[:, 2])
    p = np.where(on[:, None], at, c_cam)
    fit = fit_ring(surface.camera_points, surface.intrinsics, p, a_cam, settings.rim_radius_m, settings.ring_points)
    scores = fit.score(settings.max_deformation_m, np.inf)
    cos = np.clip(np.einsum("mc,mc->m", fit.plane_normals, a_cam), -1.0, 1.0)
    tilt = np.degrees(np.arccos(cos))
    other = np.zeros(M, bool)
    if contact_labels is not None and label_image is not None:
        ring_lab = np.asarray(label_image)[fit.pixels[..., 0], fit.pixels[..., 1]]
        own = np.asarray(contact_labels).reshape(M, 1)
        other = ((ring_lab >= 0) & (ring_lab != own) & fit.has_surface & (own >= 0)).any(axis=1)
    reasons = []
    for m in range(M):
        if not fit.complete[m]:
            reasons.append("no_surface")
        elif other[m]:
            reasons.append("several_objects")
        elif fit.max_offset[m] > settings.max_offset_m:
            reasons.append("partial_rim")
        elif not tilt[m] <= settings.max_tilt_deg:
            reasons.append("tilted")
        elif scores[m] < settings.min_score:
            reasons.append("weak")
        else:
            reasons.append("sealed")
    return CupSeals(scores, tuple(reasons), tilt)
