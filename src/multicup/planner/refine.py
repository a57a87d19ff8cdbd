"""Sub-voxel refinement of planned grasps (beyond the paper).

The lattice puts the TCP on a voxel corner and the gripper axis on a 5-degree bin, which leaves
millimetre offsets and degree-level tilts. For each returned multi-cup grasp:

1. for every active cup, the contact point (the affordable cloud point nearest to the cup centre) and the
   plane fitted to the cloud within one cup radius of it (the cup's footprint);
2. the gripper axis becomes the normalised mean of the active cups' footprint normals, reached by the
   smallest rotation from the current orientation (the rotation about the axis is kept);
3. the TCP moves along the new axis so that the active cups' centres lie, on average, on their footprint
   planes (Eq. 4's design distances then hold by construction), and laterally not at all;
4. steps 1-3 run twice; then Eq. 3 (footprint normals vs the axis), Eq. 4 and the disabled-cup check
   are evaluated again, and the refined grasp replaces the original only if it passes, every active cup
   lies within ``max_offset`` (2 mm) of its footprint plane (contacts that no single plane can reach,
   such as two boxes of different heights, keep the lattice grasp), and its mean normal error is not
   worse.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from multicup.geometry.planes import footprint_planes
from multicup.planner.checks import SceneSurface, disabled_cup_collisions
from multicup.planner.single_cup import align_rotation
from multicup.types import Candidates, Grasp


def _errors(surface: SceneSurface, position, rotation, cups, active, radius):
    centres = position + cups @ rotation.T
    axis = rotation[:, 2]
    cp, n, _, npts = footprint_planes(surface.tree, surface.points, centres[active], radius, up=axis)
    ang = np.arccos(np.clip(n @ axis, -1, 1))
    d_err = np.abs(np.linalg.norm(cp - position, axis=1) - np.linalg.norm(cups[active], axis=1))
    offset = (cp - centres[active]) @ axis
    return centres, cp, n, ang, d_err, offset, npts


def refine_grasp(
    grasp: Grasp,
    surface: SceneSurface,
    cups: np.ndarray,
    cup_radius: float,
    eps1: float,
    eps2: float,
    disabled_cup_check: bool = True,
    collision_tolerance: float = 0.003,
    iterations: int = 2,
    max_offset: float = 0.002,
) -> tuple[Grasp, bool]:
    """Refine one grasp; returns ``(grasp, refined)`` where ``refined`` says whether it was replaced."""
    active = np.asarray(grasp.active_cups, bool)
    if active.sum() < 1:
        return grasp, False
    P, R = np.asarray(grasp.position, float), np.asarray(grasp.rotation, float)
    _, _, _, ang0, _, _, _ = _errors(surface, P, R, cups, active, cup_radius)
    for _ in range(iterations):
        centres, cp, n, ang, d_err, offset, npts = _errors(surface, P, R, cups, active, cup_radius)
        ok = np.isfinite(n).all(axis=1)
        if not ok.any():
            return grasp, False
        axis = n[ok].mean(axis=0)
        axis /= np.linalg.norm(axis)
        R = align_rotation(R, axis)
        centres = P + cups @ R.T
        # signed distance of each active cup centre from its footprint plane, along the new axis
        plane_off = np.einsum("mc,mc->m", cp[ok] - centres[active][ok], n[ok]) / np.maximum(n[ok] @ axis, 1e-6)
        P = P + axis * plane_off.mean()
    centres, cp, n, ang, d_err, offset, _ = _errors(surface, P, R, cups, active, cup_radius)
    passes = bool(
        np.all(np.isfinite(ang)) and np.all(ang < eps1) and np.all(d_err < eps2) and np.all(np.abs(offset) <= max_offset)
    )
    if passes and disabled_cup_check and (~active).any():
        c = Candidates(P[None], R[None], centres[None], active[None], np.full((1, len(cups)), -1), np.zeros(1, np.int64))
        passes = bool(disabled_cup_collisions(c, surface, cup_radius, np.array([offset.mean()]), collision_tolerance)[0])
    if not passes or np.nanmean(ang) > np.nanmean(ang0) + 1e-9:
        return grasp, False
    scores = dict(grasp.scores)
    scores["max_normal_error_deg"] = float(np.degrees(ang.max()))
    scores["max_distance_error_m"] = float(d_err.max())
    scores["refined"] = 1.0
    return dataclasses.replace(grasp, position=P, rotation=R, cup_centers=centres, scores=scores), True
