"""Per-cup suction model of the picking cell: when a cup seals, how much it holds, when it lets go.

**Seal.** An activated cup seals when its rim ring lies on one object: ``rim_rays`` rays (one PyBullet
``rayTestBatch`` for all cups) are cast along ``-n_g`` through points on a circle of
``rim_radius_fraction x cup_radius`` around the cup centre, from ``ray_start_m`` above the lip plane to
as far below it as a bellows lip can reach (``reach_m`` plus what a lip tilted by the tolerance adds at
the rim, plus the flatness tolerance). The cup seals only if every rim ray hits, all hit the same
dynamic object (never the bin or the ground), the hits lie within ``flatness_tolerance_m`` of their
best-fit plane, that plane's normal is within ``tilt_tolerance_deg`` of the gripper axis, and the plane
is at most ``reach_m`` (the lip's stroke) below the lip centre. The first test that fails names the
reason (:data:`SEAL_REASONS`; a rim that is too far away is ``partial_rim``).

**Hold.** Each sealed cup becomes a point-to-point constraint between its lip centre on the gripper
and the touched point of the object (a bellows cup is a ball joint that pulls), with ``maxForce`` a
multiple of the cup's force limit ``F`` (vacuum pressure x cup area by default). The lips of the cups
on one object also resist bending and twisting together, up to ``bend_fraction x sum F_i x r``: one
fixed constraint with that ``maxForce`` at the cups' centroid; a larger moment bends the bellows and the
load swings (so an off-centre load tips until it hangs below the cups, as with real bellows cups).

After every physics step the object's net wrench is read from its constraints and split over its cups
(:func:`cup_loads`, a bolt group): tension ``t`` (the pull along ``n_g``, plus the differential pull
that carries bending across the cups), shear, and each lip's share ``m`` of the lips' moment. A cup lets go when, for ``failure_hold_s`` in
a row, ``t + m / r > F`` (a lip peels about its edge) or the shear exceeds ``lip_friction x (F - t)``,
or at once when its lip and its anchor on the object have drifted more than ``max_drift_m`` apart (the
solver could not hold it). The most loaded failing cup goes first; the rest are judged again after the
next step (cascade). With no cup left the object drops. Disabled and unsealed cups hold nothing. With
``shared_vacuum_line`` every leaking (activated, unsealed) cup lowers the pressure of all cups by the
factor ``1 - leak_pressure_loss``.

Collisions between the gripper and a held object are off while it is held (the constraint is the
contact) and come back with :meth:`SuctionHold.restore_collisions` once it has fallen clear.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from multicup.errors import InputError

__all__ = [
    "SuctionConfig", "SealResult", "SEAL_REASONS", "check_seals", "cup_forces_n", "cup_loads", "HoldEvent",
    "SuctionHold",
]

#: Why a cup did (not) seal, in the order the tests run.
SEAL_REASONS = ("sealed", "no_surface", "partial_rim", "static_body", "several_bodies", "not_flat", "tilted")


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
    reason : str, one of :data:`SEAL_REASONS`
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
    client : multicup.sim.scene.SimClient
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


def cup_loads(
    force_world: np.ndarray, moment_gripper: np.ndarray, R_world_gripper: np.ndarray, offsets_gripper: np.ndarray,
    lip_moment_gripper: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split the load of one held object over the cups that hold it (a bolt group, least squares).

    The axial tension is shared equally, plus the part of the bending moment that the cups can carry
    by pulling differently (least squares over their offsets ``d_i`` from the pivot); the bending the
    cup layout cannot carry that way (all of it for one cup, the part about the cup line for two) is
    shared equally by the lips. The shear is shared equally; twist is not a lip load (the lips turn).

    Parameters
    ----------
    force_world : (3,) float, newtons
        Net force the object exerts on the gripper, world frame.
    moment_gripper : (3,) float, newton metres
        Net moment of that load about the pivot, gripper frame.
    R_world_gripper : (3, 3) float
    offsets_gripper : (n, 3) float, metres
        Cup lip centres minus the pivot (their centroid), gripper frame.
    lip_moment_gripper : (3,) float, optional
        The part of ``moment_gripper`` that the lips carry as a moment (the bending constraint's);
        default: whatever the cups cannot carry by differential tension.

    Returns
    -------
    tension : (n,) float64, newtons, axial pull on each cup (< 0: pressed)
    bending : (n,) float64, newton metres, moment each lip carries
    shear : (n,) float64, newtons, in-plane force on each lip

    Examples
    --------
    >>> t, m, s = cup_loads(np.array([0, 0, -10.0]), np.zeros(3), np.eye(3), np.array([[0.025, 0, 0], [-0.025, 0, 0]]))
    >>> t.round(3).tolist(), m.round(3).tolist(), s.round(3).tolist()
    ([5.0, 5.0], [0.0, 0.0], [0.0, 0.0])
    """
    F = np.asarray(R_world_gripper, dtype=np.float64).T @ np.asarray(force_world, dtype=np.float64)
    M = np.asarray(moment_gripper, dtype=np.float64)
    d = np.asarray(offsets_gripper, dtype=np.float64)[:, :2]
    n = len(d)
    T = -F[2]  # the object pulls the gripper along -n_g: tension
    m_target = np.array([M[1], -M[0]])  # the moment of tensions t_i at d_i is (-sum t dy, sum t dx)
    S = d.T @ d
    g = np.linalg.pinv(S, rcond=1e-9) @ m_target if n > 1 else np.zeros(2)
    tension = T / n + d @ g
    if lip_moment_gripper is None:
        resid = m_target - S @ g
        lip = float(np.hypot(resid[0], resid[1]))
    else:
        lip = float(np.hypot(lip_moment_gripper[0], lip_moment_gripper[1]))
    bending = np.full(n, lip / n)
    shear = np.full(n, float(math.hypot(F[0], F[1])) / n)
    return tension, bending, shear


@dataclass(frozen=True)
class HoldEvent:
    """A cup letting go: ``cup`` (index), ``body_id``, ``dropped`` (no cup left on that body), ``reason``."""

    cup: int
    body_id: int
    dropped: bool
    reason: str


@dataclass
class _Group:
    body_id: int
    cups: list[int]
    p2p: dict[int, int] = field(default_factory=dict)  # cup -> point-to-point constraint
    anchor: dict[int, np.ndarray] = field(default_factory=dict)  # cup -> lip centre in the body's frame
    bend: int = -1
    overload_s: dict[int, float] = field(default_factory=dict)


def _quat_mul(client, qa, qb):
    return client.p.multiplyTransforms([0, 0, 0], qa, [0, 0, 0], qb)[1]


class SuctionHold:
    """The sealed cups of one gripper in a live client, as constraints that can let go.

    Parameters
    ----------
    client : SimClient
    gripper_body_id : int
        PyBullet body of the floating gripper (TCP = its base frame).
    cups_gripper : (K, 3) float, metres
        Cup lip centres in the gripper frame.
    cup_radius_m : float
    config : SuctionConfig
    """

    def __init__(self, client, gripper_body_id: int, cups_gripper: np.ndarray, cup_radius_m: float, config: SuctionConfig) -> None:
        self.client = client
        self.gripper_id = int(gripper_body_id)
        self.cups = np.asarray(cups_gripper, dtype=np.float64)
        self.radius = float(cup_radius_m)
        self.config = config
        self.force_n = np.zeros(len(self.cups))
        self._groups: dict[int, _Group] = {}
        self._no_collide: set[int] = set()
        self.peak_load_ratio = 0.0

    # -- queries
    @property
    def held_bodies(self) -> list[int]:
        """Bodies held by at least one cup, in attach order."""
        return [b for b, g in self._groups.items() if g.cups]

    def cups_on(self, body_id: int) -> list[int]:
        """Cup indices holding ``body_id``."""
        g = self._groups.get(int(body_id))
        return list(g.cups) if g else []

    def _pose(self, body: int) -> tuple[np.ndarray, tuple, np.ndarray]:
        p = self.client.p
        pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=self.client.id)
        R = np.asarray(p.getMatrixFromQuaternion(quat), dtype=np.float64).reshape(3, 3)
        return np.asarray(pos, dtype=np.float64), quat, R

    def bend_limit_nm(self, cups) -> float:
        """Moment (N m) the lips of ``cups`` resist before they bend: ``bend_fraction x sum F_i x r``."""
        return float(self.config.bend_fraction * self.force_n[list(cups)].sum() * self.radius)

    # -- attach / detach
    def attach(self, seals: dict[int, SealResult], force_n: float) -> list[int]:
        """Hold the bodies under the sealed cups.

        Parameters
        ----------
        seals : dict cup index -> SealResult
            The seal tests of the activated cups; only sealed ones attach.
        force_n : float, newtons
            Holding force of each sealed cup (:func:`cup_forces_n`).

        Returns
        -------
        list of int, the bodies now held.
        """
        by_body: dict[int, list[int]] = {}
        for k, s in sorted(seals.items()):
            if s.sealed:
                by_body.setdefault(s.body_id, []).append(int(k))
                self.force_n[k] = force_n
        p, cid = self.client.p, self.client.id
        gp, gq, gR = self._pose(self.gripper_id)
        for body, cups in by_body.items():
            if body not in self._no_collide:
                p.setCollisionFilterPair(self.gripper_id, body, -1, -1, 0, physicsClientId=cid)
                self._no_collide.add(body)
            g = _Group(body, cups)
            bp, bq, bR = self._pose(body)
            cap = self.config.constraint_force_factor
            for k in cups:
                lip_w = gp + gR @ self.cups[k]
                g.anchor[k] = bR.T @ (lip_w - bp)
                g.p2p[k] = p.createConstraint(
                    self.gripper_id, -1, body, -1, p.JOINT_POINT2POINT, [0, 0, 0], self.cups[k].tolist(),
                    g.anchor[k].tolist(), physicsClientId=cid,
                )
                p.changeConstraint(g.p2p[k], maxForce=cap * float(self.force_n[k]), physicsClientId=cid)
            pivot_g = self.cups[cups].mean(axis=0)
            _, bq_inv = p.invertTransform([0, 0, 0], bq)
            g.bend = p.createConstraint(
                self.gripper_id, -1, body, -1, p.JOINT_FIXED, [0, 0, 0], pivot_g.tolist(),
                (bR.T @ (gp + gR @ pivot_g - bp)).tolist(), [0, 0, 0, 1], _quat_mul(self.client, bq_inv, gq),
                physicsClientId=cid,
            )
            p.changeConstraint(g.bend, maxForce=self.bend_limit_nm(cups), physicsClientId=cid)
            self._groups[body] = g
        return list(by_body)

    def _drop_cup(self, g: _Group, k: int) -> None:
        p, cid = self.client.p, self.client.id
        p.removeConstraint(g.p2p.pop(k), physicsClientId=cid)
        g.anchor.pop(k, None)
        g.cups.remove(k)
        g.overload_s.pop(k, None)
        self.force_n[k] = 0.0
        if g.cups:
            p.changeConstraint(g.bend, maxForce=self.bend_limit_nm(g.cups), physicsClientId=cid)
        elif g.bend >= 0:
            p.removeConstraint(g.bend, physicsClientId=cid)
            g.bend = -1

    def release(self) -> list[int]:
        """Vent all cups; returns the bodies that were held. Collisions stay off until restored."""
        bodies = self.held_bodies
        for g in list(self._groups.values()):
            for k in list(g.cups):
                self._drop_cup(g, k)
        self._groups.clear()
        self.force_n[:] = 0.0
        return bodies

    def restore_collisions(self, existing_bodies) -> None:
        """Turn gripper collisions back on for formerly held bodies that still exist."""
        keep = set(int(b) for b in existing_bodies)
        p, cid = self.client.p, self.client.id
        for body in sorted(self._no_collide):
            if body in keep and body not in self._groups:
                p.setCollisionFilterPair(self.gripper_id, body, -1, -1, 1, physicsClientId=cid)
        self._no_collide = {b for b in self._no_collide if b in self._groups}

    # -- per step
    def loads(self, body_id: int) -> dict[int, tuple[float, float, float]]:
        """Per cup holding ``body_id``: (tension N, shear N, lip moment N m) after the last step.

        Computed from the net wrench of the object's constraints (:func:`cup_loads`), so that forces
        the solver passes back and forth between redundant point constraints do not count.
        """
        g = self._groups[int(body_id)]
        p, cid = self.client.p, self.client.id
        gp, _, gR = self._pose(self.gripper_id)
        pivot = self.cups[g.cups].mean(axis=0)
        F_net = np.zeros(3)
        M_net = np.zeros(3)  # gripper frame, about the pivot
        for k in g.cups:
            f_body = np.asarray(p.getConstraintState(g.p2p[k], physicsClientId=cid), dtype=np.float64)[:3]
            f_grip = gR.T @ -f_body  # load on the gripper, gripper frame
            F_net -= f_body
            M_net += np.cross(self.cups[k] - pivot, f_grip)
        M_lip = np.asarray(p.getConstraintState(g.bend, physicsClientId=cid), dtype=np.float64)[3:6]
        t, m, sh = cup_loads(F_net, M_net + M_lip, gR, self.cups[g.cups] - pivot, lip_moment_gripper=M_lip)
        return {k: (float(t[j]), float(sh[j]), float(m[j])) for j, k in enumerate(g.cups)}

    def check(self, dt: float) -> list[HoldEvent]:
        """Evaluate every held cup after a physics step of ``dt`` seconds; let overloaded ones go."""
        if not self._groups:
            return []
        events: list[HoldEvent] = []
        gp, _, gR = self._pose(self.gripper_id)
        for g in list(self._groups.values()):
            loads = self.loads(g.body_id)
            bp, _, bR = self._pose(g.body_id)
            failed = []
            for k, (t, shear, m) in loads.items():
                F = self.force_n[k]
                t_eq = t + m / self.radius
                self.peak_load_ratio = max(self.peak_load_ratio, t_eq / F)
                drift = float(np.linalg.norm(gp + gR @ self.cups[k] - (bp + bR @ g.anchor[k])))
                why = ""
                if drift > self.config.max_drift_m:
                    why = "drift"
                elif t_eq > F:
                    why = "tension"
                elif shear > self.config.lip_friction * max(F - t, 0.0):
                    why = "shear"
                if why:
                    g.overload_s[k] = g.overload_s.get(k, 0.0) + dt
                    if g.overload_s[k] >= self.config.failure_hold_s - 1e-12 or why == "drift":
                        failed.append((t_eq / F, k, why))
                else:
                    g.overload_s[k] = 0.0
            if not failed:
                continue
            # the most loaded cup goes first; the others are judged again after the next step
            _, k, why = max(failed)
            self._drop_cup(g, k)
            dropped = not g.cups
            if dropped:
                del self._groups[g.body_id]
            events.append(HoldEvent(k, g.body_id, dropped, why))
        return events
