"""Sub-voxel refinement of planned grasps (beyond the paper).

The lattice puts the TCP on a voxel corner and the gripper axis on a 5-degree bin, which leaves
millimetre offsets and degree-level tilts. For each returned multi-cup grasp:

1. for every active cup, the contact point (the scene point nearest to the cup centre) and the plane
   fitted to the scene points within one cup radius of it (the cup's footprint), on the whole depth
   image, not only the affordable pixels: the cup touches whatever is there;
2. the gripper axis becomes the normalised mean of the active cups' footprint normals, reached by the
   smallest rotation from the current orientation (the rotation about the axis is kept);
3. the TCP moves along the new axis so that the active cups' centres lie, on average, on their footprint
   planes (Eq. 4's design distances then hold by construction), and laterally not at all;
4. steps 1-3 run twice; then Eq. 3 (footprint normals vs the axis), Eq. 4 and the disabled-cup check
   are evaluated again, and the refined grasp replaces the original only if it passes, every active cup
   lies within ``max_offset_m`` (4 mm) of its footprint plane (contacts that no single plane can reach,
   such as two boxes of different heights, keep the lattice grasp), and its mean normal error is not
   worse.

Optional lateral search (``search_m > 0``, off by default): each grasp is also refined from TCPs shifted
by up to ``search_steps`` steps of ``search_m`` along the gripper's x and y axes and turned by
``+-search_yaw_deg`` about its axis, and the passing variant with the smallest mean footprint angle is
kept, if it is no worse than the unshifted start (the refined one, or the lattice grasp where that
failed) and each of its active cups lies within half a cup radius (plus ``max_offset_m``) of an affordable
point. The search may move a cup centre by at most one cup radius (shift plus the turn at the
farthest cup), so each cup's footprint still overlaps the one it was planned with. Measured on
our synthetic scenes (``docs/evaluation/report.md``), it lowers the angle to the *sensed* footprint
planes but not the angle to the noise-free surface: it selects poses where the sensor noise happens to
agree, which is why it is off.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np

from multicup.config import PlannerConfig
from multicup.errors import ConfigError
from multicup.geometry.rotations import rotation_zyz
from multicup.gripper import GripperSpec
from multicup.planner.checks import CheckSettings, SceneSurface, disabled_cup_collisions, image_footprints
from multicup.planner.single_cup import align_rotations
from multicup.types import Candidates, CheckDiagnostics, Grasp


class Refined(NamedTuple):
    """One grasp after :func:`refine_grasps`.

    Attributes
    ----------
    grasp : Grasp, the refined grasp where it passed, else the input grasp
    refined : bool, the refinement passed
    mean_angle : float, radians, mean angle between the active cups' footprint normals and ``grasp``'s axis
    """

    grasp: Grasp
    refined: bool
    mean_angle: float


@dataclass(frozen=True, eq=False)
class RefineSettings:
    """Settings of :func:`refine_grasps`.

    Attributes
    ----------
    checks : CheckSettings, the cups and the tolerances the refined pose must pass again
    iterations : int, axis-and-TCP updates (steps 1-3 of the module docstring)
    max_offset_m : float, metres, how far an active cup may sit from its footprint plane
    search_m : float, metres, lateral search step (0: no shifts)
    search_steps : int, lateral search steps each way
    search_yaw_deg : float, degrees, lateral search turn about the axis (0: no turn)
    """

    checks: CheckSettings
    iterations: int = 2
    max_offset_m: float = 0.004
    search_m: float = 0.0
    search_steps: int = 1
    search_yaw_deg: float = 0.0

    @classmethod
    def from_config(cls, config: PlannerConfig, gripper: GripperSpec) -> "RefineSettings":
        """The planner's refinement of grasps of ``gripper`` (the lateral search as configured)."""
        return cls(CheckSettings.from_config(config, gripper), search_m=config.refine_search_m,
                   search_steps=config.refine_search_steps, search_yaw_deg=config.refine_search_yaw_deg)

    @property
    def searches(self) -> bool:
        """The lateral search is on."""
        return self.search_m > 0 or self.search_yaw_deg > 0


def refine_grasps(grasps: list[Grasp], surface: SceneSurface, settings: RefineSettings) -> list[Refined]:
    """Refine grasps together (one KD-tree query per step for all their cups), optionally with the
    lateral search of the module docstring.

    Parameters
    ----------
    grasps : list of Grasp, world frame
    surface : SceneSurface, the scene the footprints are fitted to and the checks read
    settings : RefineSettings

    Returns
    -------
    list of Refined, one per input grasp, in order: the refined grasp where it passed (``refined=True``,
    its diagnostics from the refined pose), else the original.
    """
    if not grasps:
        return []
    if settings.searches:
        plain = dataclasses.replace(settings, search_m=0.0, search_yaw_deg=0.0)
        return _search(grasps, surface, settings, lambda variants: refine_grasps(variants, surface, plain))
    chk = settings.checks
    cups, cup_radius, eps1, eps2 = chk.cups, chk.cup_radius_m, chk.eps1_rad, chk.eps2_m
    max_offset = settings.max_offset_m
    G = len(grasps)
    act = np.stack([np.asarray(g.active_cups, bool) for g in grasps])  # (G, K)
    P = np.stack([np.asarray(g.position, float) for g in grasps])
    R = np.stack([np.asarray(g.rotation, float) for g in grasps])
    gi, ki = np.nonzero(act)  # one row per active cup

    def footprints(P, R):
        centres = P[:, None, :] + np.einsum("gij,kj->gki", R, cups)
        axis = R[:, :, 2]
        cp, n, _ = image_footprints(surface, centres[gi, ki], cup_radius, axis[gi])
        return centres, axis, cp, n

    start = footprints(P, R)  # the original pose: the angles to beat, and the first iteration's footprints
    _, axis0, _, n0 = start
    ang0 = np.arccos(np.clip(np.einsum("mc,mc->m", n0, axis0[gi]), -1, 1))
    P1, R1 = P.copy(), R.copy()
    for it in range(settings.iterations):
        centres, axis, cp, n = start if it == 0 else footprints(P1, R1)
        ok = np.isfinite(n).all(axis=1)
        acc = np.zeros((G, 3))
        np.add.at(acc, gi[ok], n[ok])
        norm = np.linalg.norm(acc, axis=1)
        good = norm > 0
        new_axis = np.where(good[:, None], acc / np.maximum(norm, 1e-12)[:, None], axis)
        R1 = np.where(good[:, None, None], align_rotations(R1, np.where(good[:, None], new_axis, R1[:, :, 2])), R1)
        centres = P1[:, None, :] + np.einsum("gij,kj->gki", R1, cups)
        dot = np.maximum(np.einsum("mc,mc->m", n, new_axis[gi]), 1e-6)
        off = np.where(ok, np.einsum("mc,mc->m", cp - centres[gi, ki], np.nan_to_num(n)) / dot, 0.0)
        shift = np.bincount(gi, weights=off, minlength=G) / np.maximum(np.bincount(gi[ok], minlength=G), 1)
        P1 = P1 + new_axis * shift[:, None]
    centres, axis, cp, n = footprints(P1, R1)
    ang = np.arccos(np.clip(np.einsum("mc,mc->m", n, axis[gi]), -1, 1))
    d_err = np.abs(np.linalg.norm(cp - P1[gi], axis=1) - np.linalg.norm(cups[ki], axis=1))
    offset = np.einsum("mc,mc->m", cp - centres[gi, ki], axis[gi])
    bad_cup = ~np.isfinite(ang) | (ang >= eps1) | (d_err >= eps2) | (np.abs(offset) > max_offset)
    passes = np.bincount(gi, weights=bad_cup.astype(float), minlength=G) == 0
    mean_new = np.bincount(gi, weights=np.nan_to_num(ang, nan=np.pi), minlength=G) / np.maximum(act.sum(1), 1)
    mean_old = np.bincount(gi, weights=np.nan_to_num(ang0, nan=np.pi), minlength=G) / np.maximum(act.sum(1), 1)
    passes &= mean_new <= mean_old + 1e-9
    if chk.disabled_cup_check and passes.any() and (~act[passes]).any():
        heights = np.bincount(gi, weights=offset, minlength=G) / np.maximum(act.sum(1), 1)
        c = Candidates(P1, R1, centres, act, np.full(act.shape, -1), np.zeros(G, np.int64))
        sub = np.flatnonzero(passes)
        passes[sub] = disabled_cup_collisions(c.take(sub), surface, cup_radius, heights[sub], chk.collision_tolerance_m)
    out = []
    for g, grasp in enumerate(grasps):
        if not passes[g]:
            out.append(Refined(grasp, False, float(mean_old[g])))
            continue
        m = gi == g
        diag = CheckDiagnostics(float(np.degrees(ang[m].max())), float(d_err[m].max()))
        moved = dataclasses.replace(grasp, position=P1[g], rotation=R1[g], cup_centers=centres[g], diagnostics=diag,
                                    refined=True)
        out.append(Refined(moved, True, float(mean_new[g])))
    return out


def _search(grasps: list[Grasp], surface: SceneSurface, settings: RefineSettings,
            refine: Callable[[list[Grasp]], list[Refined]]) -> list[Refined]:
    """The lateral search of the module docstring; ``refine`` refines a list of grasps without it."""
    cups, cup_radius, max_offset = settings.checks.cups, settings.checks.cup_radius_m, settings.max_offset_m
    step_m, steps, yaw_deg = settings.search_m, settings.search_steps, settings.search_yaw_deg
    reach = search_reach(cups, step_m, steps, yaw_deg)
    if reach > cup_radius + 1e-12:
        raise ConfigError(
            f"the lateral search reaches {reach * 1e3:.1f} mm (refine_search_m x refine_search_steps x sqrt 2 plus "
            f"refine_search_yaw_deg at the farthest cup), more than the cup radius ({cup_radius * 1e3:.1f} mm)")
    variants, owner = search_variants(grasps, cups, step_m, steps, yaw_deg)
    res = refine(variants)
    # a variant counts only if its active cups still sit on affordable points
    n_act = np.array([int(v.active_cups.sum()) for v in variants])
    dist, _ = surface.tree.query(np.concatenate([v.cup_centers[v.active_cups] for v in variants]), k=1)
    off = np.bincount(np.repeat(np.arange(len(variants)), n_act), weights=dist > cup_radius / 2 + max_offset,
                      minlength=len(variants))
    out = []
    for g in range(len(grasps)):
        idx = np.flatnonzero(owner == g)  # idx[0] is the unshifted grasp
        start = res[idx[0]].mean_angle  # its refined angle, or the lattice grasp's where that failed
        ok = [int(i) for i in idx
              if res[i].refined and (i == idx[0] or off[i] == 0 and res[i].mean_angle <= start + 1e-9)]
        out.append(res[min(ok, key=lambda i: res[i].mean_angle)] if ok else Refined(grasps[g], False, start))
    return out


def search_reach(cups: np.ndarray, step_m: float, steps: int, yaw_deg: float) -> float:
    """How far (metres) the lateral search can move a cup centre: the diagonal shift plus the arc of the
    turn at the cup farthest from the TCP."""
    r = float(np.max(np.linalg.norm(np.asarray(cups, float)[:, :2], axis=1))) if len(cups) else 0.0
    return float(np.sqrt(2.0) * step_m * steps + r * np.deg2rad(yaw_deg))


def search_variants(grasps: list[Grasp], cups: np.ndarray, step_m: float, steps: int,
                    yaw_deg: float) -> tuple[list[Grasp], np.ndarray]:
    """The lateral-search start poses of every grasp, the unshifted one first.

    Returns
    -------
    variants : list of Grasp, ``(2 steps + 1)^2 x (3 if yaw_deg > 0 else 1)`` per grasp (one shift,
        the unshifted one, when ``step_m`` is 0)
    owner : (V,) int, index of the grasp each variant comes from

    Raises
    ------
    ConfigError
        If ``step_m`` or ``yaw_deg`` is negative or ``steps`` is below 1.
    """
    if not (step_m >= 0 and yaw_deg >= 0 and int(steps) == steps and steps >= 1):
        raise ConfigError(f"lateral search needs step_m >= 0, yaw_deg >= 0 and steps >= 1, got {step_m}, {yaw_deg}, {steps}")
    n = steps if step_m > 0 else 0
    shifts = [(0, 0)] + [(i, j) for i in range(-n, n + 1) for j in range(-n, n + 1) if (i, j) != (0, 0)]
    turns = [rotation_zyz(0.0, 0.0, np.deg2rad(a)) for a in ([0.0, -yaw_deg, yaw_deg] if yaw_deg > 0 else [0.0])]
    variants, owner = [], []
    for g, grasp in enumerate(grasps):
        R = np.asarray(grasp.rotation, float)
        for i, j in shifts:
            P = np.asarray(grasp.position, float) + R[:, 0] * (i * step_m) + R[:, 1] * (j * step_m)
            for Rz in turns:
                R2 = R @ Rz  # turned about the gripper's own axis
                variants.append(dataclasses.replace(grasp, position=P, rotation=R2, cup_centers=P + cups @ R2.T))
                owner.append(g)
    return variants, np.asarray(owner)
