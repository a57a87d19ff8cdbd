"""Per-cup suction of the picking cell: its settings, a cup's holding force, and when a cup seals.

**Seal.** An activated cup seals when its rim ring lies on one object: ``rim_rays`` rays (one PyBullet
``rayTestBatch`` for all cups) are cast along ``-n_g`` through points on a circle of
``rim_radius_fraction x cup_radius`` around the cup centre, from ``ray_start_m`` above the lip plane to
as far below it as a bellows lip can reach (``reach_m`` plus what a lip tilted by the tolerance adds at
the rim, plus the flatness tolerance). The cup seals only if every rim ray hits, all hit the same
dynamic object (never the bin or the ground), the hits lie within ``flatness_tolerance_m`` of their
best-fit plane, that plane's normal is within ``tilt_tolerance_deg`` of the gripper axis, and the plane
is at most ``reach_m`` (the lip's stroke) below the lip centre. The first test that fails names the
reason (:data:`CONTACT_REASONS`; a rim that is too far away is ``partial_rim``).

What a sealed cup holds, and when it lets go: :mod:`multicup.cell.hold`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from multicup.errors import InputError

__all__ = ["SuctionConfig", "SealResult", "CONTACT_REASONS", "check_seals", "cup_forces_n"]

#: Why a cup did (not) seal, in the order the tests run.
CONTACT_REASONS = ("sealed", "no_surface", "partial_rim", "static_body", "several_bodies", "not_flat", "tilted")


class SuctionConfig(BaseModel):
    """Parameters of the suction model (frozen; unknown keys are errors). SI units.

    Attributes
    ----------
    rim_rays : int
        Rays around each cup's rim.
    rim_radius_fraction : float
        Radius of the ray circle as a fraction of the cup radius (the lip's contact line).
    ray_start_m, reach_m : float, metres
        Rays start ``ray_start_m`` above the lip plane; ``reach_m`` is the lip's stroke: the surface may
        be at most this far below the lip centre.
    flatness_tolerance_m : float, metres
        Largest distance of a rim hit from the best-fit plane of the rim hits.
    tilt_tolerance_deg : float, degrees
        Largest angle between the gripper axis and the fitted surface normal.
    vacuum_pressure_pa : float or None, pascals
        Overrides the gripper's ``vacuum_pressure_pa``.
    force_limit_n : float or None, newtons
        Overrides the per-cup holding force (default: pressure x cup area).
    lip_friction : float
        Coefficient of friction of the lip: shear capacity ``lip_friction x (F - tension)``.
    failure_hold_s : float, seconds
        How long a cup must be overloaded before it lets go (filters single-step solver spikes).
    constraint_force_factor : float
        Each cup's point-to-point constraint has ``maxForce`` = this x its force limit (a cap on what
        the solver may transmit; the failure tests decide when the cup lets go).
    bend_fraction : float
        The lips of ``n`` cups resist a bending (and twisting) moment of up to
        ``bend_fraction x sum F_i x r``; beyond it the bellows bend and the load swings.
    max_drift_m : float, metres
        A cup whose lip and its anchor on the object drift apart by more than this has lost its seal.
    shared_vacuum_line : bool
        All cups on one line: each leaking cup multiplies the pressure by ``1 - leak_pressure_loss``.
    leak_pressure_loss : float
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    rim_rays: int = Field(16, ge=3, le=256)
    rim_radius_fraction: float = Field(0.9, gt=0, le=1.0)
    ray_start_m: float = Field(0.01, gt=0)
    reach_m: float = Field(0.006, gt=0)
    flatness_tolerance_m: float = Field(0.002, gt=0)
    tilt_tolerance_deg: float = Field(15.0, gt=0, lt=90)
    vacuum_pressure_pa: float | None = Field(None, gt=0)
    force_limit_n: float | None = Field(None, gt=0)
    lip_friction: float = Field(0.6, gt=0)
    failure_hold_s: float = Field(0.02, ge=0)
    constraint_force_factor: float = Field(2.0, ge=1.0)
    bend_fraction: float = Field(0.3, ge=0, le=1)
    max_drift_m: float = Field(0.005, gt=0)
    shared_vacuum_line: bool = False
    leak_pressure_loss: float = Field(0.5, ge=0, le=1)


def cup_forces_n(gripper, config: SuctionConfig, n_leaking: int = 0) -> float:
    """Holding force of one sealed cup, newtons: pressure x cup area (or the override), less leaks.

    Parameters
    ----------
    gripper : GripperSpec
    config : SuctionConfig
    n_leaking : int
        Activated cups that did not seal (only matters with ``shared_vacuum_line``).
    """
    if config.force_limit_n is not None:
        force = config.force_limit_n
    else:
        pressure = config.vacuum_pressure_pa or gripper.vacuum_pressure_pa
        force = pressure * gripper.cup_area_m2
    if config.shared_vacuum_line and n_leaking > 0:
        force *= (1.0 - config.leak_pressure_loss) ** n_leaking
    return float(force)


@dataclass(frozen=True)
class SealResult:
    """The seal test of one cup.

    Attributes
    ----------
    sealed : bool
    reason : str, one of :data:`CONTACT_REASONS`
    body_id : int, PyBullet body under the rim (-1 if none or several)
    contact_world : (3,) float64, centroid of the rim hits (NaN if none), metres
    normal_world : (3,) float64, fitted surface normal, towards the gripper (NaN if undefined)
    tilt_deg : float, angle between that normal and the gripper axis (NaN if undefined)
    flatness_m : float, largest distance of a rim hit from the fitted plane (NaN if undefined)
    gap_m : float, distance of the fitted plane below the lip centre along ``-n_g`` (< 0: pressed in; NaN if undefined)
    """

    sealed: bool
    reason: str
    body_id: int
    contact_world: np.ndarray
    normal_world: np.ndarray
    tilt_deg: float
    flatness_m: float
    gap_m: float


def _rim_offsets(n: int, radius: float) -> np.ndarray:
    a = 2.0 * math.pi * np.arange(n) / n
    return np.stack([radius * np.cos(a), radius * np.sin(a), np.zeros(n)], axis=1)


def check_seals(
    client,
    cup_centers_world: np.ndarray,
    rotation_world: np.ndarray,
    cup_radius_m: float,
    object_ids,
    config: SuctionConfig,
    *,
    ray_mask: int = -1,
) -> list[SealResult]:
    """Seal test of several cups of one gripper (one ``rayTestBatch`` call).

    Parameters
    ----------
    client : multicup.sim.bullet_client.SimClient
    cup_centers_world : (K, 3) float, metres
        Lip centres of the cups to test.
    rotation_world : (3, 3) float
        Gripper orientation; column 2 is ``n_g`` (out of the surface; the cups face ``-n_g``).
    cup_radius_m : float, metres
    object_ids : collection of int
        Dynamic object bodies a cup may seal on (anything else counts as ``static_body``).
    config : SuctionConfig
    ray_mask : int, keyword-only
        ``collisionFilterMask`` of the rays (leave out the gripper's collision group).

    Returns
    -------
    list of K SealResult, in cup order.
    """
    centers = np.asarray(cup_centers_world, dtype=np.float64).reshape(-1, 3)
    R = np.asarray(rotation_world, dtype=np.float64)
    if R.shape != (3, 3):
        raise InputError(f"rotation_world must be (3, 3), got {R.shape}")
    K = len(centers)
    if K == 0:
        return []
    axis = R[:, 2]
    n = config.rim_rays
    rim = _rim_offsets(n, config.rim_radius_fraction * cup_radius_m) @ R.T  # (n, 3) world offsets
    points = centers[:, None, :] + rim[None, :, :]  # (K, n, 3) rim points on the lip plane
    # a lip tilted by up to the tolerance reaches this far below the lip plane at the rim
    below = config.reach_m + config.rim_radius_fraction * cup_radius_m * math.tan(math.radians(config.tilt_tolerance_deg))
    below += config.flatness_tolerance_m
    start = points + config.ray_start_m * axis
    end = points - below * axis
    with client.silenced():
        hits = client.p.rayTestBatch(
            start.reshape(-1, 3).tolist(), end.reshape(-1, 3).tolist(), collisionFilterMask=ray_mask,
            physicsClientId=client.id,
        )
    length = config.ray_start_m + below
    body = np.array([h[0] for h in hits], dtype=np.int64).reshape(K, n)
    frac = np.array([h[2] for h in hits], dtype=np.float64).reshape(K, n)
    pos = np.array([h[3] for h in hits], dtype=np.float64).reshape(K, n, 3)
    objects = set(int(b) for b in object_ids)
    tol_tilt = math.radians(config.tilt_tolerance_deg)
    nan3 = np.full(3, np.nan)
    out: list[SealResult] = []
    for k in range(K):
        hit = body[k] >= 0
        if not hit.any():
            out.append(SealResult(False, "no_surface", -1, nan3.copy(), nan3.copy(), math.nan, math.nan, math.nan))
            continue
        P = pos[k][hit]
        contact = P.mean(axis=0)
        gap = float(np.mean(frac[k][hit] * length - config.ray_start_m))
        ids = set(int(b) for b in body[k][hit])
        if not hit.all():
            reason = "partial_rim"
        elif not ids <= objects:
            reason = "static_body"
        elif len(ids) > 1:
            reason = "several_bodies"
        else:
            reason = ""
        normal, flatness, tilt = nan3.copy(), math.nan, math.nan
        if len(P) >= 3:
            _, _, vt = np.linalg.svd(P - contact)
            normal = vt[2] if np.dot(vt[2], axis) >= 0 else -vt[2]
            flatness = float(np.max(np.abs((P - contact) @ normal)))
            tilt = float(math.acos(min(1.0, max(-1.0, float(np.dot(normal, axis))))))
            # distance from the lip centre along -n_g to the fitted plane
            gap = float(np.dot(centers[k] - contact, normal) / max(float(np.dot(axis, normal)), 1e-6))
        if not reason:
            if flatness > config.flatness_tolerance_m:
                reason = "not_flat"
            elif tilt > tol_tilt:
                reason = "tilted"
            elif gap > config.reach_m:
                reason = "partial_rim"
            else:
                reason = "sealed"
        bid = int(next(iter(ids))) if len(ids) == 1 else -1
        out.append(SealResult(reason == "sealed", reason, bid, contact, normal, math.degrees(tilt), flatness, gap))
    return out
