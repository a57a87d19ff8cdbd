"""Holding with sealed suction cups: constraints that carry the load and let go when overloaded.

Each sealed cup becomes a point-to-point constraint between its lip centre on the gripper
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

from multicup.cell.suction import SealResult, SuctionConfig

__all__ = ["cup_loads", "HoldEvent", "SuctionHold"]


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
            Holding force of each sealed cup (:func:`multicup.cell.suction.cup_forces_n`).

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
