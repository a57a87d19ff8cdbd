"""Single-cup fallback (paper Sec. 5.1 and its ref. [39]): when no multi-cup grasp survives, grasp the
highest-affordance point with the one cup that reaches it with the least motion.

The gripper axis is set to the point's normal by the smallest rotation from the current gripper
orientation (so the rotation about the axis is kept), and each cup ``i`` would put the TCP at
``p - R C^0_i``; the cup whose TCP is closest to the current TCP wins. Beyond the paper, with the
disabled-cup check on, a choice whose other cups would hit the scene is skipped in favour of the next
cup or the next-best point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from multicup.config import PlannerConfig
from multicup.gripper import GripperSpec
from multicup.planner.checks import CheckSettings, SceneSurface, disabled_cup_collisions
from multicup.planner.front_end import AffordableCloud
from multicup.types import Candidates, Grasp, Observation, SingleCupTerms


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


def align_rotations(R_current: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """:func:`align_rotation` of many: (G, 3, 3), (G, 3) -> (G, 3, 3) (the same rotations up to rounding)."""
    R = np.asarray(R_current, np.float64)
    a = R[:, :, 2]
    b = np.asarray(axes, np.float64)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    v = np.cross(a, b)
    c = np.einsum("gc,gc->g", a, b)
    G = len(R)
    vx = np.zeros((G, 3, 3))
    vx[:, 0, 1], vx[:, 0, 2] = -v[:, 2], v[:, 1]
    vx[:, 1, 0], vx[:, 1, 2] = v[:, 2], -v[:, 0]
    vx[:, 2, 0], vx[:, 2, 1] = -v[:, 1], v[:, 0]
    opposite = c < -1 + 1e-9
    with np.errstate(divide="ignore", invalid="ignore"):
        R_align = np.eye(3) + vx + np.matmul(vx, vx) / (1 + c)[:, None, None]
    out = np.matmul(R_align, R)
    for g in np.flatnonzero(opposite):  # a half turn: the rare case, done one by one
        out[g] = align_rotation(R[g], b[g])
    return out


def default_current_pose(observation: Observation) -> np.ndarray:
    """The gripper's pose before the grasp when none is given: at the camera, axis straight up (+z):
    (4, 4) float64, world frame.

    The paper's camera sits in the centre of the gripper at the robot's home position.
    """
    T = np.eye(4)
    T[:3, 3] = observation.T_world_camera[:3, 3]
    return T


@dataclass(frozen=True, eq=False)
class SingleCupSettings:
    """Settings of :func:`plan_single_cup`.

    Attributes
    ----------
    checks : CheckSettings, the cups; with ``checks.disabled_cup_check`` a choice whose other cups would
        hit the scene is skipped
    max_grasps : int, grasps returned at most
    max_points : int, highest-affordance points tried at most
    min_separation_m : float, metres, least distance between the grasped points of two grasps
    """

    checks: CheckSettings
    max_grasps: int = 21
    max_points: int = 256
    min_separation_m: float = 0.01

    @classmethod
    def from_config(cls, config: PlannerConfig, gripper: GripperSpec) -> "SingleCupSettings":
        """The planner's fallback: the best grasp and ``max_alternatives`` alternatives."""
        return cls(CheckSettings.from_config(config, gripper), max_grasps=1 + config.max_alternatives)


def plan_single_cup(
    affordance: np.ndarray,
    cloud: AffordableCloud,
    surface: SceneSurface,
    T_world_tcp_current: np.ndarray,
    settings: SingleCupSettings,
) -> list[Grasp]:
    """Ranked single-cup grasps, best first (empty if no pixel is affordable).

    Parameters
    ----------
    affordance : (H, W) float in [0, 1]
    cloud : AffordableCloud, the front end: ``mask`` (H, W) bool (affordable pixels with valid points and
        normals), ``cloud_world`` and ``normals_world`` (H, W, 3) world frame
    surface : SceneSurface, read by the disabled-cup check (when ``settings.checks`` has it on)
    T_world_tcp_current : (4, 4) float, the gripper's current pose, world frame
    settings : SingleCupSettings
    """
    mask = cloud.mask
    cups, cup_radius = settings.checks.cups, settings.checks.cup_radius_m
    max_grasps, max_points, min_separation_m = settings.max_grasps, settings.max_points, settings.min_separation_m
    v, u = np.nonzero(mask)
    if len(v) == 0:
        return []
    cloud_world, normals_world = cloud.cloud_world, cloud.normals_world
    check = settings.checks.disabled_cup_check
    order = np.lexsort((u, v, -affordance[v, u]))[: max_points * 8]
    v, u = v[order], u[order]
    R_cur = T_world_tcp_current[:3, :3]
    tcp_cur = T_world_tcp_current[:3, 3]
    K = len(cups)
    out: list[Grasp] = []
    taken: list[np.ndarray] = []
    for vi, ui in zip(v, u, strict=True):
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
            if check:
                c = Candidates(tcps[i][None], R[None], centres[None], active[None], np.full((1, K), -1), np.zeros(1, np.int64))
                if not disabled_cup_collisions(c, surface, cup_radius, np.zeros(1), settings.checks.collision_tolerance_m)[0]:
                    continue
            out.append(
                Grasp(
                    mode="single", position=tcps[i], rotation=R, cup_centers=centres, active_cups=active,
                    n_objects=1, contact_labels=(), score=float(affordance[vi, ui]),
                    terms=SingleCupTerms(float(affordance[vi, ui]), float(motion[i])),
                )
            )
            break
    return out
