"""Pose variants of a single-cup grasp whose gripper collides: turned about the cup's axis, then tilted.

A cell policy (the planner plans one pose per grasp): the active cup stays on its contact point and the
rest of the gripper swings clear (of a wall, say). Rotations are (3, 3) matrices, positions metres,
world frame; ``cups`` (K, 3) are the cup centres in the gripper frame.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from multicup.planner.single_cup import align_rotation
from multicup.types import Grasp


def single_cup_variants(grasp: Grasp, cups: np.ndarray, tilt_deg: float) -> list[Grasp]:
    """The poses tried for a single-cup grasp whose gripper collides, in order: turned about the cup's
    axis (:func:`yaw_variants`), then tilted by ``tilt_deg`` about the cup's contact point in 8
    directions (:func:`tilt_variants`), each of those also turned. The active cup stays on its point."""
    out = yaw_variants(grasp, cups)
    if tilt_deg > 0:
        for t in tilt_variants(grasp, cups, tilt_deg):
            out.append(t)
            out.extend(yaw_variants(t, cups))
    return out


def tilt_variants(grasp: Grasp, cups: np.ndarray, tilt_deg: float, directions: int = 8) -> list[Grasp]:
    """A single-cup grasp with its axis tilted by ``tilt_deg`` about its active cup's centre, towards
    ``directions`` azimuths in the gripper's x-y plane; the cup stays on its point and its axis stays
    within ``tilt_deg`` of the planned one (the seal test then judges the tilt against the surface)."""
    k = int(np.flatnonzero(grasp.active_cups)[0])
    c = grasp.cup_centers[k]
    R0 = grasp.rotation
    a = math.radians(tilt_deg)
    out = []
    for j in range(directions):
        phi = 2.0 * math.pi * j / directions
        # tipped towards x sin(phi) - y cos(phi): the rotation by tilt_deg about x cos(phi) + y sin(phi)
        towards = R0[:, 0] * math.sin(phi) - R0[:, 1] * math.cos(phi)
        R = align_rotation(R0, R0[:, 2] * math.cos(a) + towards * math.sin(a))
        tcp = c - R @ cups[k]
        out.append(dataclasses.replace(grasp, position=tcp, rotation=R, cup_centers=tcp + cups @ R.T))
    return out


def yaw_variants(grasp: Grasp, cups: np.ndarray, step_deg: float = 30.0) -> list[Grasp]:
    """A single-cup grasp turned about its active cup's axis (the cup stays on its point), in steps of
    ``step_deg`` alternating sides (+30, -30, +60, ...); the rest of the gripper swings around it."""
    k = int(np.flatnonzero(grasp.active_cups)[0])
    c = grasp.cup_centers[k]
    out = []
    for i in range(1, int(round(180.0 / step_deg)) + 1):
        for sign in ((1,) if i * step_deg >= 180.0 - 1e-9 else (1, -1)):
            a = math.radians(sign * i * step_deg)
            Rz = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
            R = grasp.rotation @ Rz
            # keep the active cup where it was: rotate about the axis through it
            tcp = c - R @ cups[k]
            out.append(dataclasses.replace(grasp, position=tcp, rotation=R, cup_centers=tcp + cups @ R.T))
    return out
