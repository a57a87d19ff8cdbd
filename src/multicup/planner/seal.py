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
3. the ring's measurements: its SuctionNet seal score (``clip(1 - D / max_deformation_m)``, ``D`` the
   RMS deformation), the tilt of the fitted plane to the gripper axis, the largest offset of a ring
   point from the centre along the axis (a rim falling off an edge), the cup's standoff spread (how
   much farther from its surface the cup stands than the grasp's nearest cup: the rigid gripper stops
   when that one touches), whether every ring point has depth, and whether a ring pixel carries
   another object's label in the object map (a rim across the seam of two flush boxes);
4. the probability that the cup seals, a logistic function of those measurements
   (:meth:`SealSettings.probability`), fitted on the cell's outcomes on validation seeds
   (``docs/sealing.md``, :mod:`multicup.cell.calibration`);
5. the cup passes (``sealed``) when that probability is at least ``min_probability`` (0.5: a cup more
   likely to leak than to seal fails); a failing cup's reason (:data:`SEAL_REASONS`) names the
   measurement that lowers its probability most.

What the planner does with the result: :mod:`multicup.planner.expected`.
Frames: the grasp and its cups in the world frame, the depth image in the camera frame; metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from multicup.config import PlannerConfig
from multicup.geometry.ring import fit_ring
from multicup.gripper import GripperSpec
from multicup.planner.checks import SceneSurface

#: Why a cup passes (``sealed``) or fails the check (the measurement that lowered its probability most).
SEAL_REASONS = ("sealed", "no_surface", "several_objects", "partial_rim", "standoff", "tilted", "weak")


#: The measurements of the calibrated model, in the order of ``SealSettings.coefficients``: each with the
#: ``PlannerConfig`` field of its coefficient and the sign physics demands of it (+1: >= 0, -1: <= 0; a
#: better score never lowers the probability, more tilt, offset or standoff, an incomplete ring or
#: another object under it never raise it). The intercept is ``seal_logit_intercept``.
FEATURES = (("score", "seal_logit_score", 1), ("tilt_deg", "seal_logit_tilt", -1),
            ("offset_mm", "seal_logit_offset", -1), ("standoff_mm", "seal_logit_standoff", -1),
            ("incomplete", "seal_logit_incomplete", -1), ("other_object", "seal_logit_other_object", -1))


def seal_probability(intercept: float, coefficients, X: np.ndarray) -> np.ndarray:
    """(N,) float64, the model's probability ``1 / (1 + exp(-(intercept + X . coefficients)))`` of (N, 6)
    measurements (:func:`feature_matrix`)."""
    terms = np.asarray(X, np.float64) * np.asarray(coefficients, np.float64)[None, :]
    return 1.0 / (1.0 + np.exp(-(intercept + terms.sum(axis=1))))


@dataclass(frozen=True)
class SealSettings:
    """What the seal check reads from :class:`PlannerConfig` and the gripper.

    Attributes
    ----------
    rim_radius_m : float, metres, radius of the ring (``seal_rim_fraction`` x the cup radius)
    ring_points : int
    max_deformation_m : float, metres, SuctionNet's ``D_max``
    intercept : float
    coefficients : tuple of 6 float, per :data:`FEATURES`: seal score (per unit), rim tilt (per degree),
        largest ring offset (per mm), standoff spread (per mm), incomplete ring (0/1), another object
        under the ring (0/1)
    min_probability : float in [0, 1]
    """

    rim_radius_m: float
    ring_points: int
    max_deformation_m: float
    intercept: float
    coefficients: tuple[float, ...]
    min_probability: float

    @classmethod
    def from_config(cls, config: PlannerConfig, gripper: GripperSpec) -> "SealSettings":
        """The settings of ``config`` for ``gripper``'s cups."""
        coef = tuple(float(getattr(config, field)) for _, field, _ in FEATURES)
        return cls(config.seal_rim_fraction * gripper.cup_radius_m, config.seal_ring_points,
                   config.seal_max_deformation_m, config.seal_logit_intercept, coef, config.seal_min_probability)

    def probability(self, measures: "CupMeasures", spread_m: np.ndarray | None = None) -> np.ndarray:
        """(M,) float64, the calibrated probability that each cup seals in the cell
        (:func:`seal_probability`, ``docs/sealing.md``)."""
        return seal_probability(self.intercept, self.coefficients, feature_matrix(measures, spread_m))


def feature_matrix(m: "CupMeasures", spread_m: np.ndarray | None = None) -> np.ndarray:
    """(M, 6) float64, the measurements of :data:`FEATURES` (a ring with too few points for a plane
    counts as tilted by 90 deg; an unknown standoff as 0). ``spread_m`` (M,), metres: the standoff
    spreads when ``m`` holds the cups of several grasps (default: ``m.spread_m()``, one grasp)."""
    spread = m.spread_m() if spread_m is None else np.asarray(spread_m, np.float64)
    return np.stack([np.asarray(m.scores, np.float64), np.nan_to_num(m.tilt_deg, nan=90.0),
                     1e3 * np.nan_to_num(m.max_offset_m), 1e3 * spread,
                     (~np.asarray(m.complete, bool)).astype(np.float64), np.asarray(m.other_object, np.float64)], axis=1)


@dataclass(frozen=True)
class CupSeals:
    """The seal check of M cups.

    Attributes
    ----------
    scores : (M,) float64 in [0, 1], SuctionNet's seal score of the ring (0 where a ring point has no
        surface)
    reasons : tuple of M str, each one of :data:`SEAL_REASONS`
    tilt_deg : (M,) float64, degrees, angle between the fitted rim plane and the gripper axis
    probabilities : (M,) float64, the calibrated probability that each cup seals
    """

    scores: np.ndarray
    reasons: tuple[str, ...]
    tilt_deg: np.ndarray
    probabilities: np.ndarray

    @property
    def passed(self) -> np.ndarray:
        """(M,) bool, the cups whose reason is ``sealed``."""
        return np.array([r == "sealed" for r in self.reasons], bool)


@dataclass(frozen=True)
class CupMeasures:
    """What the ring of M cups reads on the sensed surface, before any tolerance is applied.

    Attributes
    ----------
    scores : (M,) float64 in [0, 1], SuctionNet's seal score (0 where a ring point has no surface)
    complete : (M,) bool, every ring point has a surface
    other_object : (M,) bool, a ring pixel is labelled with another object than the cup's contact
    max_offset_m : (M,) float64, metres, the largest ring-point offset from the centre along the axis
    tilt_deg : (M,) float64, degrees, angle between the ring's fitted plane and the gripper axis
    standoff_m : (M,) float64, metres, the cup centre's height above its surface point along the axis
        (NaN where the centre's pixel has no depth)
    """

    scores: np.ndarray
    complete: np.ndarray
    other_object: np.ndarray
    max_offset_m: np.ndarray
    tilt_deg: np.ndarray
    standoff_m: np.ndarray

    def spread_m(self) -> np.ndarray:
        """(M,) float64, metres: each cup's standoff less the smallest of the M cups' (one grasp's cups;
        0 where the standoff is unknown)."""
        if not np.isfinite(self.standoff_m).any():
            return np.zeros(len(self.standoff_m))
        return np.nan_to_num(self.standoff_m - np.nanmin(self.standoff_m), nan=0.0)


def grouped_spread_m(standoff_m: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """:meth:`CupMeasures.spread_m` of consecutive groups of cups at once (the grasps of a batch): group
    ``g`` holds cups ``ends[g - 1]:ends[g]`` (each group non-empty); (M,) float64, metres."""
    s = np.asarray(standoff_m, np.float64)
    ends = np.asarray(ends, np.int64)
    if len(s) == 0:
        return np.zeros(0)
    starts = np.concatenate(([0], ends[:-1]))
    low = np.fmin.reduceat(s, starts)  # NaN only where a group has no finite standoff
    return np.nan_to_num(s - np.repeat(low, ends - starts), nan=0.0)


def measure_cups(surface: SceneSurface, centres: np.ndarray, axes: np.ndarray, rim_radius_m: float, ring_points: int,
                 max_deformation_m: float, *, contact_labels: np.ndarray | None = None,
                 label_image: np.ndarray | None = None) -> CupMeasures:
    """Steps 1-2 of the module docstring for M cups: (M, 3) world centres and unit axes; see
    :func:`cup_seals` for the keyword arguments."""
    centres = np.asarray(centres, np.float64).reshape(-1, 3)
    axes = np.asarray(axes, np.float64).reshape(-1, 3)
    M = len(centres)
    if M == 0:
        z = np.zeros(0)
        return CupMeasures(z, z.astype(bool), z.astype(bool), z, z, z)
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
    fit = fit_ring(surface.camera_points, surface.intrinsics, p, a_cam, rim_radius_m, ring_points)
    cos = np.clip(np.einsum("mc,mc->m", fit.plane_normals, a_cam), -1.0, 1.0)
    other = np.zeros(M, bool)
    if contact_labels is not None and label_image is not None:
        ring_lab = np.asarray(label_image)[fit.pixels[..., 0], fit.pixels[..., 1]]
        own = np.asarray(contact_labels).reshape(M, 1)
        other = ((ring_lab >= 0) & (ring_lab != own) & fit.has_surface & (own >= 0)).any(axis=1)
    standoff = np.where(on, np.einsum("mc,mc->m", c_cam - at, a_cam), np.nan)
    return CupMeasures(fit.score(max_deformation_m, np.inf), fit.complete, other, fit.max_offset,
                       np.degrees(np.arccos(cos)), standoff)


#: A failing cup is named after the first of these that holds (the cell's suction model: a 6 mm lip
#: stroke), else after the measurement that lowers its probability most.
NAMED_LIMITS_M = 0.006


def judge(measures: CupMeasures, settings: SealSettings,
          spread_m: np.ndarray | None = None) -> tuple[tuple[str, ...], np.ndarray]:
    """Step 5 of the module docstring: ``(reasons, probabilities)``, a reason of :data:`SEAL_REASONS`
    and the calibrated probability (M,) of each cup. ``measures`` holds the cups of one grasp, or of
    several with their standoff spreads ``spread_m`` (M,) computed grasp by grasp.

    A failing cup's reason: ``several_objects`` if another object lies under its ring, else
    ``partial_rim`` if a ring point lies more than :data:`NAMED_LIMITS_M` off the centre, else
    ``standoff`` if it stands that much farther from its surface than the nearest cup, else
    ``no_surface`` if its ring is incomplete, else the measurement whose term lowers the logit most
    (``tilted`` or ``weak``)."""
    spread = measures.spread_m() if spread_m is None else np.asarray(spread_m, np.float64)
    X = feature_matrix(measures, spread)
    prob = seal_probability(settings.intercept, settings.coefficients, X)
    tilt_term = settings.coefficients[1] * X[:, 1]
    score_term = settings.coefficients[0] * (X[:, 0] - 1.0)  # against a perfect score of 1
    reasons = []
    for m, p in enumerate(prob):
        if p >= settings.min_probability:
            reasons.append("sealed")
        elif measures.other_object[m]:
            reasons.append("several_objects")
        elif np.nan_to_num(measures.max_offset_m[m]) > NAMED_LIMITS_M:
            reasons.append("partial_rim")
        elif spread[m] > NAMED_LIMITS_M:
            reasons.append("standoff")
        elif not measures.complete[m]:
            reasons.append("no_surface")
        else:
            reasons.append("tilted" if tilt_term[m] <= score_term[m] else "weak")
    return tuple(reasons), prob


def cup_seals(surface: SceneSurface, centres: np.ndarray, axes: np.ndarray, settings: SealSettings, *,
              contact_labels: np.ndarray | None = None, label_image: np.ndarray | None = None) -> CupSeals:
    """The seal check of the M active cups of one grasp (see the module docstring).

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
    m = measure_cups(surface, centres, axes, settings.rim_radius_m, settings.ring_points, settings.max_deformation_m,
                     contact_labels=contact_labels, label_image=label_image)
    reasons, prob = judge(m, settings)
    return CupSeals(m.scores, reasons, m.tilt_deg, prob)
