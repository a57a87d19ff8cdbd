"""Single-cup fallback (paper Sec. 5.1 and its ref. [39]): when no multi-cup grasp survives, grasp the
highest-affordance point with the one cup that reaches it with the least motion.

The gripper axis is set to the point's normal by the smallest rotation from the current gripper
orientation (so the rotation about the axis is kept), and each cup ``i`` would put the TCP at
``p - R C^0_i``; the cup whose TCP is closest to the current TCP wins. Beyond the paper, with the
disabled-cup check on, a choice whose other cups would hit the scene is skipped in favour of the next
cup or the next-best point.
"""

from __future__ import annotations

import numpy as np

from multicup.planner.checks import SceneSurface, disabled_cup_collisions
from multicup.types import Candidates, Grasp


def align_rotation(R_current: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """The rotation closest to ``R_current`` whose z column is ``axis``: (3, 3), (3,) -> (3, 3)."""
    a = R_current[:, 2]
    b = axis / np.linalg.norm(axis)
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if c < -1 + 1e-9:
        perp = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(perp) < 1e-6:
            perp = np.cross(a, [0.0, 1.0, 0.0])
        perp /= np.linalg.norm(perp)
        R_align = 2 * np.outer(perp, perp) - np.eye(3)
    else:
        vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
        R_align = np.eye(3) + vx + vx @ vx / (1 + c)
    return R_align @ R_current


def plan_single_cup(
    affordance: np.ndarray,
    mask: np.ndarray,
    cloud_world: np.ndarray,
    normals_world: np.ndarray,
    cups: np.ndarray,
    cup_radius: float,
    surface: SceneSurface | None,
    T_world_tcp_current: np.ndarray,
    max_grasps: int = 21,
    max_points: int = 256,
    min_separation_m: float = 0.01,
    collision_tolerance: float = 0.003,
) -> list[Grasp]:
    """Ranked single-cup grasps, best first (empty if no pixel is affordable).

    Parameters
    ----------
    affordance : (H, W) float in [0, 1]
    mask : (H, W) bool, affordable pixels with valid points and normals
    cloud_world, normals_world : (H, W, 3) float, world frame
    cups : (K, 3) float, metres, gripper frame
    surface : SceneSurface or None; when given, the disabled-cup collision check is applied
    T_world_tcp_current : (4, 4) float, the gripper's current pose
    """
    v, u = np.nonzero(mask)
    if len(v) == 0:
        return []
    order = np.lexsort((u, v, -affordance[v, u]))[: max_points * 8]
    v, u = v[order], u[order]
    R_cur = T_world_tcp_current[:3, :3]
    tcp_cur = T_world_tcp_current[:3, 3]
    K = len(cups)
    out: list[Grasp] = []
    taken: list[np.ndarray] = []
    for vi, ui in zip(v, u):
        if len(out) >= max_grasps or len(taken) >= max_points:
            break
        p = cloud_world[vi, ui]
        if any(np.linalg.norm(p - q) < min_separation_m for q in taken):
            continue
        taken.append(p)
        R = align_rotation(R_cur, normals_world[vi, ui])
        tcps = p[None, :] - cups @ R.T  # (K, 3): TCP if cup i sits on p
        motion = np.linalg.norm(tcps - tcp_cur, axis=1)
        for i in np.argsort(motion, kind="stable"):
            active = np.zeros(K, bool)
            active[i] = True
            centres = tcps[i] + cups @ R.T
            if surface is not None:
                c = Candidates(tcps[i][None], R[None], centres[None], active[None], np.full((1, K), -1), np.zeros(1, np.int64))
                if not disabled_cup_collisions(c, surface, cup_radius, np.zeros(1), collision_tolerance)[0]:
                    continue
            out.append(
                Grasp(
                    mode="single", position=tcps[i], rotation=R, cup_centers=centres, active_cups=active,
                    n_objects=1, contact_labels=(), score=float(affordance[vi, ui]),
                    scores={"affordance": float(affordance[vi, ui]), "motion_m": float(motion[i])},
                )
            )
            break
    return out
