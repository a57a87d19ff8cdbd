"""The 3D scene of a plan as plain data, built without a viewer (so it is tested without a browser).

Everything is in the plan's world frame, metres. The scene holds

* the point cloud of the depth image, coloured by the affordance (viridis above 0.05, grey below);
* each cup of the best grasp as a short cylinder along the gripper axis ``n_g``: active cups opaque
  red (as in ``plan.png``), disabled cups translucent white, each with its clearance (the gap between the
  cup's rim plane and the surface under it, along ``n_g``: how close a disabled cup comes to what lies
  below, :func:`cup_clearance`);
* the approach axis (blue, from 15 cm above the TCP down to it, along ``-n_g``) and the TCP frame;
* the alternatives' active cups (orange) and approach axes;
* the world frame and the camera frame with its frustum (the image corners at 10 cm).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.geometry.transforms import apply_transform

#: Colours (RGB uint8) of the scene's parts.
ACTIVE_COLOR = (230, 30, 30)
DISABLED_COLOR = (235, 235, 235)
ALTERNATIVE_COLOR = (255, 150, 30)
APPROACH_COLOR = (30, 90, 230)
FRUSTUM_COLOR = (40, 40, 40)
UNAFFORDABLE_COLOR = (175, 175, 175)
#: Opacity of a disabled cup (active cups are opaque).
DISABLED_OPACITY = 0.45
#: Drawn length of a cup (along n_g), of the approach axis, and the frustum's depth, metres.
CUP_LENGTH_M = 0.012
APPROACH_LENGTH_M = 0.15
FRUSTUM_DEPTH_M = 0.10


@dataclass(frozen=True)
class Points:
    """A coloured point cloud: ``positions`` (P, 3) float32 world metres, ``colors`` (P, 3) uint8."""

    name: str
    positions: np.ndarray
    colors: np.ndarray
    point_size: float


@dataclass(frozen=True)
class Cup:
    """One suction cup as a closed cylinder mesh.

    Attributes
    ----------
    name : str, scene path (``/best/cup_0``)
    grasp : str, ``"best"`` or ``"alternative k"``
    index : int, the cup's index in the gripper
    active : bool
    center : (3,) float64, the cup's contact centre, world metres
    axis : (3,) float64, unit gripper axis n_g (out of the surface)
    radius : float, metres
    vertices : (V, 3) float32 world metres; the cylinder runs from ``center`` to ``center + CUP_LENGTH_M * axis``
    faces : (F, 3) int32
    color : (3,) uint8 tuple
    opacity : float in (0, 1]
    clearance_m : float or None, the gap along ``axis`` between the rim plane and the surface under the cup
        (:func:`cup_clearance`; negative: the surface pokes into the cup); None when no point lies under it
    seal : str or None, the seal check's reason for the cup (``sealed``, ``disabled``, ...)
    """

    name: str
    grasp: str
    index: int
    active: bool
    center: np.ndarray
    axis: np.ndarray
    radius: float
    vertices: np.ndarray
    faces: np.ndarray
    color: tuple
    opacity: float
    clearance_m: float | None
    seal: str | None = None


@dataclass(frozen=True)
class Frame:
    """A coordinate frame: ``rotation`` (3, 3) frame -> world, ``position`` (3,) world metres."""

    name: str
    position: np.ndarray
    rotation: np.ndarray
    axes_length: float


@dataclass(frozen=True)
class Lines:
    """Line segments ``segments`` (L, 2, 3) float32 world metres, one colour."""

    name: str
    segments: np.ndarray
    color: tuple
    thickness: float


@dataclass(frozen=True)
class Label:
    """A text label at ``position`` (3,) world metres."""

    name: str
    text: str
    position: np.ndarray


@dataclass(frozen=True)
class Scene:
    """The view of one plan. ``look_at`` / ``camera_position``: a starting viewpoint (world metres)."""

    points: list[Points] = field(default_factory=list)
    cups: list[Cup] = field(default_factory=list)
    frames: list[Frame] = field(default_factory=list)
    lines: list[Lines] = field(default_factory=list)
    labels: list[Label] = field(default_factory=list)
    look_at: np.ndarray = field(default_factory=lambda: np.zeros(3))
    camera_position: np.ndarray = field(default_factory=lambda: np.ones(3))
    title: str = ""

    def cups_of(self, grasp: str) -> list[Cup]:
        """The cups of one grasp (``"best"`` or ``"alternative k"``)."""
        return [c for c in self.cups if c.grasp == grasp]


def cylinder_mesh(center: np.ndarray, axis: np.ndarray, radius: float, length: float,
                  segments: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """A closed cylinder from ``center`` to ``center + length * axis``: ``(vertices (2S+2, 3) float32,
    faces (4S, 3) int32)``.

    Examples
    --------
    >>> v, f = cylinder_mesh(np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.01, 0.02, segments=8)
    >>> v.shape, f.shape, round(float(v[:, 2].max()), 6)
    ((18, 3), (32, 3), 0.02)
    """
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    helper = np.array([1.0, 0, 0]) if abs(axis[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    w = np.cross(axis, u)
    t = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = radius * (np.cos(t)[:, None] * u + np.sin(t)[:, None] * w)
    c = np.asarray(center, float)
    bottom, top = c + ring, c + ring + length * axis
    verts = np.vstack([bottom, top, c[None], (c + length * axis)[None]])
    S = segments
    i = np.arange(S)
    j = (i + 1) % S
    sides = np.concatenate([np.stack([i, j, S + j], 1), np.stack([i, S + j, S + i], 1)])
    caps = np.concatenate([np.stack([np.full(S, 2 * S), j, i], 1), np.stack([np.full(S, 2 * S + 1), S + i, S + j], 1)])
    return verts.astype(np.float32), np.concatenate([sides, caps]).astype(np.int32)


def affordance_colors(affordance: np.ndarray) -> np.ndarray:
    """(P,) affordance in [0, 1] -> (P, 3) uint8: viridis at 0.05 and above, grey below."""
    import matplotlib

    rgb = (matplotlib.colormaps["viridis"](np.clip(affordance, 0, 1))[:, :3] * 255).astype(np.uint8)
    rgb[affordance < 0.05] = UNAFFORDABLE_COLOR
    return rgb


def cup_clearance(points_world: np.ndarray, center: np.ndarray, axis: np.ndarray, radius: float) -> float | None:
    """The gap along ``axis`` between the cup's rim plane (through ``center``, normal ``axis``) and the
    surface under the cup: the 95th percentile of the heights of ``points_world`` (P, 3) inside the cup's
    footprint (lateral distance < ``radius``), so that one noisy pixel does not decide it; negative when
    the surface rises above the rim plane; None when no point lies in the footprint.

    Examples
    --------
    >>> pts = np.array([[0.0, 0.0, -0.004], [0.0, 0.002, -0.004], [0.5, 0.0, 0.3]])  # the last: outside
    >>> round(cup_clearance(pts, np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.01), 6)
    0.004
    """
    d = np.asarray(points_world, float) - np.asarray(center, float)
    h = d @ axis
    lateral = np.linalg.norm(d - h[:, None] * axis, axis=1)
    inside = lateral < radius
    if not np.any(inside):
        return None
    return float(-np.percentile(h[inside], 95))


def _grasp_fields(g: dict, n_cups: int, what: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    try:
        pos = np.asarray(g["position"], float).reshape(3)
        R = np.asarray(g["rotation"], float).reshape(3, 3)
        centres = np.asarray(g["cup_centers"], float).reshape(-1, 3)
        active = np.asarray(g["active_cups"], bool).reshape(-1)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"plan {what} lacks a readable position, rotation, cup_centers or active_cups: {exc}") from None
    if len(centres) != len(active) or (n_cups and len(active) != n_cups):
        raise InputError(f"plan {what}: {len(centres)} cup centres, {len(active)} active flags, the gripper has {n_cups} cups")
    return pos, R, centres, active


def build_scene(plan: dict, depth: np.ndarray, intrinsics: Intrinsics, T_world_camera: np.ndarray,
                affordance: np.ndarray, cup_radius: float, *, n_cups: int = 0, max_points: int = 200_000,
                alternatives: int = 5, title: str = "") -> Scene:
    """The 3D scene of a plan.

    Parameters
    ----------
    plan : the ``plan.json`` document (world frame): ``best`` and ``alternatives`` with ``position``,
        ``rotation``, ``cup_centers``, ``active_cups``
    depth : (H, W) float32, metres, 0 = invalid
    intrinsics : Intrinsics of ``depth``
    T_world_camera : (4, 4) float64
    affordance : (H, W) float in [0, 1]
    cup_radius : float, metres
    n_cups : the gripper's number of cups (0: not checked)
    max_points : at most this many points are drawn (a regular pixel stride; the clearances use all points)
    alternatives : at most this many alternatives are drawn

    Returns
    -------
    :class:`Scene`

    Raises
    ------
    InputError
        A depth, affordance or intrinsics of different sizes, a depth without a valid pixel, a grasp
        without its fields.
    """
    depth = np.asarray(depth, np.float32)
    if depth.shape != tuple(intrinsics.shape) or np.shape(affordance) != depth.shape:
        raise InputError(f"depth {depth.shape}, affordance {np.shape(affordance)} and intrinsics {intrinsics.shape} "
                         "must have one size")
    valid = depth > 0
    if not valid.any():
        raise InputError("the depth image has no valid pixel")
    cloud_world = apply_transform(T_world_camera, intrinsics.unproject(depth))
    all_pts = cloud_world[valid]
    stride = max(1, int(np.ceil(np.sqrt(valid.sum() / max_points))))
    sub = np.zeros_like(valid)
    sub[::stride, ::stride] = True
    sub &= valid
    pts = cloud_world[sub].astype(np.float32)
    colors = affordance_colors(np.asarray(affordance, np.float32)[sub])
    pitch = float(np.median(depth[valid])) / intrinsics.fx * stride
    scene = Scene(title=title)  # filled below; look_at / camera_position set at the end
    scene.points.append(Points("/cloud", pts, colors, point_size=max(0.8 * pitch, 5e-4)))
    # the world and the camera
    scene.frames.append(Frame("/world", np.zeros(3), np.eye(3), 0.05))
    cam_pos, cam_R = T_world_camera[:3, 3].astype(float), T_world_camera[:3, :3].astype(float)
    scene.frames.append(Frame("/camera", cam_pos, cam_R, 0.05))
    scene.lines.append(_frustum(intrinsics, T_world_camera))
    # the grasps
    grasps = ([("best", plan["best"])] if plan.get("best") else []) + [
        (f"alternative {k + 1}", g) for k, g in enumerate((plan.get("alternatives") or [])[:alternatives])]
    approach = []
    for grasp, g in grasps:
        pos, R, centres, active = _grasp_fields(g, n_cups, grasp)
        axis = R[:, 2] / np.linalg.norm(R[:, 2])
        best = grasp == "best"
        reasons = (g.get("seal") or {}).get("reasons") or [None] * len(active)
        prefix = "/best" if best else f"/alternatives/{grasp.split()[-1]}"
        for k, (c, a) in enumerate(zip(centres, active, strict=True)):
            if not best and not a:
                continue  # the alternatives show their active cups only
            v, f = cylinder_mesh(c, axis, cup_radius, CUP_LENGTH_M if best else CUP_LENGTH_M / 2)
            color = (ACTIVE_COLOR if a else DISABLED_COLOR) if best else ALTERNATIVE_COLOR
            clearance = cup_clearance(all_pts, c, axis, cup_radius) if best else None
            scene.cups.append(Cup(f"{prefix}/cup_{k}", grasp, k, bool(a), c, axis, float(cup_radius), v, f, color,
                                  1.0 if a else DISABLED_OPACITY, clearance, reasons[k] if k < len(reasons) else None))
            if best:
                gap = "no depth under it" if clearance is None else f"clearance {clearance * 1000:.1f} mm"
                state = "active" if a else "disabled"
                scene.labels.append(Label(f"{prefix}/cup_{k}/label", f"cup {k} {state}, {gap}",
                                          c + (CUP_LENGTH_M + 0.005) * axis))
        if best:
            scene.frames.append(Frame("/best/tcp", pos, R, 0.04))
            tilt = float(np.degrees(np.arccos(np.clip(axis @ np.array([0, 0, 1.0]), -1, 1))))
            err = (g.get("scores") or {}).get("max_normal_error_deg")
            against = "" if err is None else f", axis to the contact normals <= {float(err):.1f} deg"
            scene.labels.append(Label("/best/label", f"best: {int(active.sum())} of {len(active)} cups, "
                                      f"{g.get('n_objects', '?')} objects, tilt {tilt:.1f} deg from world z{against}",
                                      pos + APPROACH_LENGTH_M * axis))
            scene.lines.append(Lines("/best/approach", np.array([[pos + APPROACH_LENGTH_M * axis, pos]], np.float32),
                                     APPROACH_COLOR, 0.002))
        else:
            approach.append([pos + APPROACH_LENGTH_M / 2 * axis, pos])
    if approach:
        scene.lines.append(Lines("/alternatives/approach", np.array(approach, np.float32), ALTERNATIVE_COLOR, 0.001))
    centre = np.asarray(plan["best"]["position"], float) if plan.get("best") else np.median(all_pts, axis=0)
    # start between the camera and the grasp, a little to the side, so the tilt and the cups' heights show
    back = cam_pos - centre
    back = back / max(float(np.linalg.norm(back)), 1e-9)
    side = np.cross(back, [0.0, 0.0, 1.0])
    side = side / np.linalg.norm(side) if np.linalg.norm(side) > 1e-6 else np.array([1.0, 0, 0])
    return Scene(scene.points, scene.cups, scene.frames, scene.lines, scene.labels, look_at=centre,
                 camera_position=centre + 0.22 * back + 0.12 * side, title=title)



def _frustum(intrinsics: Intrinsics, T_world_camera: np.ndarray) -> Lines:
    """The camera's view as lines from its centre to the image corners at ``FRUSTUM_DEPTH_M``, world frame."""
    W, H = intrinsics.width, intrinsics.height
    cam_pos = T_world_camera[:3, 3].astype(float)
    corners_px = np.array([[-0.5, -0.5], [W - 0.5, -0.5], [W - 0.5, H - 0.5], [-0.5, H - 0.5]])
    corners_cam = np.column_stack([(corners_px[:, 0] - intrinsics.cx) / intrinsics.fx,
                                   (corners_px[:, 1] - intrinsics.cy) / intrinsics.fy, np.ones(4)]) * FRUSTUM_DEPTH_M
    corners = apply_transform(T_world_camera, corners_cam)
    segs = [np.stack([cam_pos, c]) for c in corners] + [np.stack([corners[k], corners[(k + 1) % 4]]) for k in range(4)]
    return Lines("/camera/frustum", np.array(segs, np.float32), FRUSTUM_COLOR, 0.0015)

def scene_summary(scene: Scene) -> dict:
    """Counts of a scene, e.g. for the CLI's output and for tests: points, cups of the best grasp
    (active / disabled), alternatives drawn, and each best cup's clearance in millimetres."""
    best = scene.cups_of("best")
    return {"points": int(sum(len(p.positions) for p in scene.points)),
            "best_cups": len(best), "active": sum(c.active for c in best), "disabled": sum(not c.active for c in best),
            "alternatives": len({c.grasp for c in scene.cups if c.grasp != "best"}),
            "clearance_mm": [None if c.clearance_m is None else round(c.clearance_m * 1000, 1) for c in best]}
