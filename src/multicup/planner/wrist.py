"""A wrist's range: each grasp turned by the gripper's symmetry into the equivalent pose whose yaw the
wrist can reach.

A gripper whose cup set maps onto itself when turned by ``2 pi / n`` about its axis
(:meth:`multicup.gripper.GripperSpec.cup_permutations`) reaches the same cup positions in ``n`` poses that
differ by that turn: the grasp is physically the same, but the wrist's yaw (``a`` of the robot TCP's ZYX
Euler angles, :mod:`multicup.robot`) differs by multiples of ``360 / n`` degrees. A wrist with a limited
range, or one that must not wind its hose, needs the pose inside its range, with the cups relabelled: cup
``j`` of the turned gripper is switched on where cup ``perm[j]`` was. The TCP does not move.

Choice, for ``GripperSpec.yaw_range_deg = (lo, hi)``: the planned pose when its yaw is inside; else the
equivalent pose inside whose yaw is nearest the range's centre; else (no equivalent fits) the equivalent
pose nearest the range, marked as outside (``Grasp.yaw_in_range`` False).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from multicup.geometry.rotations import FLIP_Z, euler_zyx_deg
from multicup.gripper import GripperSpec
from multicup.types import Grasp


def tcp_yaw_deg(rotation: np.ndarray) -> float:
    """Yaw ``a`` (degrees, in (-180, 180]) of the robot TCP's ZYX Euler angles for a gripper-frame rotation."""
    return euler_zyx_deg(np.asarray(rotation, np.float64) @ FLIP_Z)[0]


def turn_grasp(grasp: Grasp, theta_rad: float, perm: np.ndarray) -> Grasp:
    """``grasp`` with the gripper turned by ``theta_rad`` about its axis, ``perm`` from
    :meth:`GripperSpec.cup_permutations`: cup ``j`` of the result sits where cup ``perm[j]`` was, with its
    activation, its contact label and its seal check. Position and scores are unchanged."""
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    perm = np.asarray(perm, np.int64)
    active_old = np.asarray(grasp.active_cups, bool)
    label_of = dict(zip(np.flatnonzero(active_old).tolist(), grasp.contact_labels, strict=True))
    active = active_old[perm]
    labels = tuple(label_of[int(perm[j])] for j in np.flatnonzero(active))
    seal = grasp.seal
    if seal is not None:
        new_index = np.argsort(perm)  # old cup i is new cup new_index[i]
        seal = dataclasses.replace(
            seal, scores=tuple(seal.scores[p] for p in perm), reasons=tuple(seal.reasons[p] for p in perm),
            probabilities=tuple(seal.probabilities[p] for p in perm),
            switched_off=tuple(sorted(int(new_index[i]) for i in seal.switched_off)))
    return dataclasses.replace(grasp, rotation=np.asarray(grasp.rotation, np.float64) @ Rz,
                               cup_centers=np.asarray(grasp.cup_centers)[perm], active_cups=active,
                               contact_labels=labels, seal=seal)


def into_yaw_range(grasp: Grasp, gripper: GripperSpec) -> Grasp:
    """The equivalent pose of ``grasp`` inside ``gripper.yaw_range_deg`` (module docstring), with
    ``yaw_turn_deg`` (the turn applied, degrees) and ``yaw_in_range`` set; ``grasp`` as it is without a range."""
    if gripper.yaw_range_deg is None:
        return grasp
    lo, hi = (float(x) for x in gripper.yaw_range_deg)
    centre = 0.5 * (lo + hi)
    options = []
    for theta, perm in gripper.cup_permutations():
        g = grasp if theta == 0.0 else turn_grasp(grasp, theta, perm)
        a = tcp_yaw_deg(g.rotation)
        outside = max(lo - a, a - hi, 0.0)
        options.append((outside, abs(a - centre), theta, g))
    first = options[0]
    # the planned pose when it fits; else the fitting one nearest the centre; else the nearest to the range
    best = first if first[0] == 0.0 else min(options, key=lambda o: (o[0], o[1]))
    outside, _, theta, g = best
    return dataclasses.replace(g, yaw_turn_deg=math.degrees(theta), yaw_in_range=outside == 0.0)
