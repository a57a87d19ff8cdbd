"""The floating gripper of the picking cell: a rigid body driven through a force-limited constraint.

The body's base frame is the TCP of the gripper spec (cups in its x-y plane, axis ``z = n_g``). Its
collision geometry and mass are the spec's ``body`` (:class:`multicup.gripper.GripperBodySpec`, the
``body:`` section of the gripper's YAML), all in one compound base:

* one cylinder per cup, radius ``cup_radius_m``, from the lip (z = 0) up ``body.cup_length_m``;
* a plate over all cups (``body.plate_margin_m`` beyond the outermost cup, ``body.plate_thickness_m``
  thick);
* a wrist cylinder above the plate (``body.wrist_radius_m`` x ``body.wrist_length_m``), standing in for
  the tool flange and the end of the arm, so that reaching deep next to a bin wall can collide.

A fixed constraint from the world to the base (``maxForce`` = the drive force) pulls the body towards
its target pose. The robot therefore moves what it holds by forces: a held object is accelerated
through the suction constraints, and the drive can be weakened during the approach so that pressing on
a pile pushes objects instead of crushing through them.

:class:`ApproachProbe` is a non-colliding copy of the same shapes used to test poses for collisions
before moving (``getClosestPoints``).
"""

from __future__ import annotations

import numpy as np

from multicup.geometry.rotations import rotation_to_quaternion_xyzw
from multicup.geometry.transforms import pose_matrix
from multicup.gripper import GripperBodySpec, GripperSpec

__all__ = ["GRIPPER_GROUP", "RAY_MASK", "GripperBody", "ApproachProbe", "pybullet_pose"]

#: Collision group of the gripper body (bit 3; PyBullet uses 1 for dynamic and 2 for static bodies).
GRIPPER_GROUP = 8
#: Ray ``collisionFilterMask`` that sees everything but the gripper.
RAY_MASK = 0xFFFF & ~GRIPPER_GROUP


def pybullet_pose(position, quaternion_xyzw, p) -> np.ndarray:
    """(4, 4) transform from a PyBullet position and ``quaternion_xyzw`` (``p``: the pybullet module)."""
    return pose_matrix(position, np.asarray(p.getMatrixFromQuaternion(quaternion_xyzw), dtype=np.float64).reshape(3, 3))


def _shapes(client, cups: np.ndarray, cup_radius: float, geo: GripperBodySpec, visual: bool) -> int:
    p, cid = client.p, client.id
    types, radii, lengths, halves, frames = [], [], [], [], []
    for c in cups:
        types.append(p.GEOM_CYLINDER)
        radii.append(cup_radius)
        lengths.append(geo.cup_length_m)
        halves.append([0, 0, 0])
        frames.append([float(c[0]), float(c[1]), geo.cup_length_m / 2])
    ext = np.abs(cups[:, :2]).max(axis=0) + cup_radius + geo.plate_margin_m
    types.append(p.GEOM_BOX)
    radii.append(0)
    lengths.append(0)
    halves.append([float(ext[0]), float(ext[1]), geo.plate_thickness_m / 2])
    frames.append([0.0, 0.0, geo.cup_length_m + geo.plate_thickness_m / 2])
    types.append(p.GEOM_CYLINDER)
    radii.append(geo.wrist_radius_m)
    lengths.append(geo.wrist_length_m)
    halves.append([0, 0, 0])
    frames.append([0.0, 0.0, geo.cup_length_m + geo.plate_thickness_m + geo.wrist_length_m / 2])
    if visual:
        colours = [[0.15, 0.15, 0.15, 1.0]] * len(cups) + [[0.8, 0.5, 0.1, 1.0], [0.6, 0.6, 0.65, 1.0]]
        return p.createVisualShapeArray(
            types, radii=radii, lengths=lengths, halfExtents=halves, visualFramePositions=frames,
            rgbaColors=colours, physicsClientId=cid,
        )
    return p.createCollisionShapeArray(
        types, radii=radii, lengths=lengths, halfExtents=halves, collisionFramePositions=frames, physicsClientId=cid,
    )


class GripperBody:
    """A floating gripper body in a live client, moved by a force-limited fixed constraint.

    Parameters
    ----------
    client : multicup.sim.bullet_client.SimClient
    gripper : GripperSpec
        Its cups and its ``body`` (geometry and mass).
    T_world_tcp : (4, 4) float
        Start pose (and first target).
    drive_force_n : float, keyword-only, newtons
        ``maxForce`` of the drive constraint (also the torque limit of its angular rows, N m).
    visual : bool, keyword-only
        Give the body visual shapes (only for rendered frames; the planner's camera never sees it).
    """

    def __init__(self, client, gripper: GripperSpec, T_world_tcp: np.ndarray, *, drive_force_n: float = 300.0,
                 visual: bool = True) -> None:
        self.client = client
        self.spec = gripper
        self.geometry = geometry = gripper.body
        self.cups = gripper.cups
        p, cid = client.p, client.id
        col = _shapes(client, self.cups, gripper.cup_radius_m, geometry, visual=False)
        vis = _shapes(client, self.cups, gripper.cup_radius_m, geometry, visual=True) if visual else -1
        T = np.asarray(T_world_tcp, dtype=np.float64)
        q = rotation_to_quaternion_xyzw(T[:3, :3]).tolist()
        self.id = p.createMultiBody(geometry.mass_kg, col, vis, T[:3, 3].tolist(), q, physicsClientId=cid)
        p.setCollisionFilterGroupMask(self.id, -1, GRIPPER_GROUP, 0xFFFF, physicsClientId=cid)
        p.changeDynamics(self.id, -1, lateralFriction=0.8, linearDamping=0.0, angularDamping=0.0, physicsClientId=cid)
        self.drive = p.createConstraint(
            self.id, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], T[:3, 3].tolist(), childFrameOrientation=q,
            physicsClientId=cid,
        )
        self.drive_force_n = float(drive_force_n)
        p.changeConstraint(self.drive, maxForce=self.drive_force_n, physicsClientId=cid)
        self.target = T.copy()

    def set_target(self, T_world_tcp: np.ndarray) -> None:
        """Move the drive's target pose (the body follows within the force limit)."""
        T = np.asarray(T_world_tcp, dtype=np.float64)
        self.target = T.copy()
        q = rotation_to_quaternion_xyzw(T[:3, :3]).tolist()
        self.client.p.changeConstraint(
            self.drive, jointChildPivot=T[:3, 3].tolist(), jointChildFrameOrientation=q, maxForce=self.drive_force_n,
            physicsClientId=self.client.id,
        )

    def set_drive_force(self, force_n: float) -> None:
        """Change the drive's force limit (newtons)."""
        self.drive_force_n = float(force_n)
        self.client.p.changeConstraint(self.drive, maxForce=self.drive_force_n, physicsClientId=self.client.id)

    def teleport(self, T_world_tcp: np.ndarray) -> None:
        """Put the body (and its target) at a pose at rest, without simulating the way there."""
        p, cid = self.client.p, self.client.id
        T = np.asarray(T_world_tcp, dtype=np.float64)
        p.resetBasePositionAndOrientation(self.id, T[:3, 3].tolist(), rotation_to_quaternion_xyzw(T[:3, :3]).tolist(), physicsClientId=cid)
        p.resetBaseVelocity(self.id, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
        self.set_target(T)

    def pose(self) -> np.ndarray:
        """Current ``T_world_tcp`` (4, 4)."""
        pos, quat = self.client.p.getBasePositionAndOrientation(self.id, physicsClientId=self.client.id)
        return pybullet_pose(pos, quat, self.client.p)

    def cup_centers_world(self, T_world_tcp: np.ndarray | None = None) -> np.ndarray:
        """(K, 3) lip centres in the world at ``T_world_tcp`` (default: the current pose)."""
        T = self.pose() if T_world_tcp is None else np.asarray(T_world_tcp, dtype=np.float64)
        return self.cups @ T[:3, :3].T + T[:3, 3]

    def touching(self) -> list[int]:
        """Bodies in contact with the gripper now (sorted ids)."""
        pts = self.client.p.getContactPoints(bodyA=self.id, physicsClientId=self.client.id)
        return sorted({int(c[2]) for c in pts})


class ApproachProbe:
    """A static, non-colliding copy of the gripper's shapes for collision queries at arbitrary poses."""

    def __init__(self, client, gripper: GripperSpec) -> None:
        self.client = client
        p, cid = client.p, client.id
        col = _shapes(client, gripper.cups, gripper.cup_radius_m, gripper.body, visual=False)
        self.id = p.createMultiBody(0.0, col, -1, [0, 0, -10.0], physicsClientId=cid)
        p.setCollisionFilterGroupMask(self.id, -1, 0, 0, physicsClientId=cid)

    def penetration(self, T_world_tcp: np.ndarray, bodies, margin_m: float = 0.0) -> tuple[float, int]:
        """Deepest overlap of the gripper at ``T_world_tcp`` with any of ``bodies``.

        Returns
        -------
        depth : float, metres, >= 0 (0 when nothing is within ``margin_m``)
        body : int, the body of the deepest overlap (-1 if none)
        """
        p, cid = self.client.p, self.client.id
        T = np.asarray(T_world_tcp, dtype=np.float64)
        p.resetBasePositionAndOrientation(self.id, T[:3, 3].tolist(), rotation_to_quaternion_xyzw(T[:3, :3]).tolist(), physicsClientId=cid)
        worst, who = 0.0, -1
        for b in bodies:
            for c in p.getClosestPoints(self.id, int(b), margin_m, physicsClientId=cid):
                if -c[8] > worst:
                    worst, who = -float(c[8]), int(b)
        return worst, who

    def park(self) -> None:
        """Move the probe out of the way (below the ground)."""
        self.client.p.resetBasePositionAndOrientation(self.id, [0, 0, -10.0], [0, 0, 0, 1], physicsClientId=self.client.id)
