"""Procedural test scenes rendered by ray casting in numpy (no physics engine needed).

Boxes (any pose) and spheres on a floor at world z = 0, seen by a pinhole camera. Each scene comes with
a ground-truth single-cup affordance: a pixel is affordable when it lies on a box's upward face at
least ``margin`` (default: one cup radius) from that face's edges. These are the known-answer scenes of
the test suite and the built-in scene of ``multicup demo`` / ``multicup bench``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from multicup.geometry.camera import Intrinsics
from multicup.geometry.rotations import rotation_zyz
from multicup.types import Observation


@dataclass(frozen=True)
class Box:
    """A cuboid: centre (3,) metres, world; rotation (3, 3) box->world; size (3,) full edge lengths, metres."""

    center: np.ndarray
    size: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    affordable: bool = True


@dataclass(frozen=True)
class Sphere:
    """A sphere: centre (3,) metres, world; radius, metres."""

    center: np.ndarray
    radius: float


@dataclass(frozen=True)
class ProceduralScene:
    """A rendered scene.

    Attributes
    ----------
    observation : Observation (depth in metres, intrinsics, T_world_camera)
    affordance : (H, W) float32 in {0, 1}, ground truth
    segmentation : (H, W) int32, -1 = floor, i = object i (in ``objects`` order)
    objects : list of Box | Sphere
    """

    observation: Observation
    affordance: np.ndarray
    segmentation: np.ndarray
    objects: list


def look_down_camera(height: float, *, width: int = 640, height_px: int = 480, fx: float = 615.0,
                     xy: tuple[float, float] = (0.0, 0.0), tilt_deg: float = 0.0) -> tuple[Intrinsics, np.ndarray]:
    """A camera ``height`` metres above the floor looking straight down (optionally tilted about world x).

    Returns
    -------
    intrinsics : Intrinsics
    T_world_camera : (4, 4) float64
    """
    K = Intrinsics(fx, fx, (width - 1) / 2, (height_px - 1) / 2, width, height_px)
    R = np.diag([1.0, -1.0, -1.0])
    if tilt_deg:
        t = np.deg2rad(tilt_deg)
        Rx = np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])
        R = Rx @ R
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = [xy[0], xy[1], height]
    return K, T


def render(objects: list, intrinsics: Intrinsics, T_world_camera: np.ndarray, margin: float = 0.010,
           floor: bool = True) -> ProceduralScene:
    """Ray-cast ``objects`` (and the floor z = 0) into a depth image with ground-truth affordance."""
    H, W = intrinsics.shape
    v, u = np.indices((H, W), dtype=np.float64)
    d_cam = np.stack([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, np.ones_like(u)], -1)
    R, o = T_world_camera[:3, :3], T_world_camera[:3, 3]
    d = d_cam @ R.T  # world directions; t is the camera-frame depth
    t_best = np.full((H, W), np.inf)
    seg = np.full((H, W), -1, np.int32)
    aff = np.zeros((H, W), np.float32)
    if floor:
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -o[2] / d[..., 2]
        t_best = np.where((t > 0) & np.isfinite(t), t, np.inf)
    for i, ob in enumerate(objects):
        if isinstance(ob, Box):
            Rb = np.asarray(ob.rotation, float)
            ol = Rb.T @ (o - np.asarray(ob.center, float))
            dl = d @ Rb  # world -> box frame
            half = np.asarray(ob.size, float) / 2
            with np.errstate(divide="ignore", invalid="ignore"):
                t1 = (-half - ol) / dl
                t2 = (half - ol) / dl
            tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
            tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
            hit = (tmax >= tmin) & (tmin > 0)
            closer = hit & (tmin < t_best)
            if not closer.any():
                continue
            t_best = np.where(closer, tmin, t_best)
            seg[closer] = i
            aff[closer] = 0.0
            if ob.affordable:
                p = ol + tmin[..., None] * dl  # box-frame hit points
                up_axis = int(np.argmax(np.abs(Rb[2])))  # box axis closest to world z
                sign = np.sign(Rb[2, up_axis])
                on_top = np.abs(p[..., up_axis] - sign * half[up_axis]) < 1e-6 + 1e-4
                others = [a for a in range(3) if a != up_axis]
                inner = np.ones((H, W), bool)
                for a in others:
                    inner &= np.abs(p[..., a]) <= half[a] - margin
                aff[closer & on_top & inner] = 1.0
        elif isinstance(ob, Sphere):
            c = np.asarray(ob.center, float)
            oc = o - c
            b = d @ oc
            a = np.einsum("hwc,hwc->hw", d, d)
            disc = b * b - a * (oc @ oc - ob.radius**2)
            with np.errstate(invalid="ignore"):
                t = (-b - np.sqrt(disc)) / a
            closer = (disc > 0) & (t > 0) & (t < t_best)
            t_best = np.where(closer, t, t_best)
            seg[closer] = i
            aff[closer] = 0.0
        else:  # pragma: no cover
            raise TypeError(f"unknown object type {type(ob).__name__}")
    depth = np.where(np.isfinite(t_best), t_best, 0.0).astype(np.float32)
    return ProceduralScene(Observation(depth, intrinsics, T_world_camera), aff, seg, list(objects))


def _boxes(centres_xy, sizes) -> list[Box]:
    """Boxes standing on the floor (z = 0): centres (x, y) and full sizes (sx, sy, sz), metres."""
    out = []
    for xy, s in zip(centres_xy, sizes, strict=True):
        s = np.asarray(s, float)
        out.append(Box(np.array([xy[0], xy[1], s[2] / 2]), s))
    return out


def two_boxes_scene(gap: float = 0.010, width: float = 0.040, camera_height: float = 0.6) -> ProceduralScene:
    """Two equal boxes side by side along x whose tops a two-cup gripper (50 mm) can span."""
    pitch = width + gap
    boxes = _boxes([(-pitch / 2, 0.0), (pitch / 2, 0.0)], [(width, 0.06, 0.05)] * 2)
    return render(boxes, *look_down_camera(camera_height))


def large_box_scene(camera_height: float = 0.6) -> ProceduralScene:
    """One 150 x 100 x 60 mm box: both cups of a two-cup gripper fit on its top."""
    return render([Box(np.array([0.0, 0.0, 0.03]), np.array([0.15, 0.10, 0.06]))], *look_down_camera(camera_height))


def small_object_scene(camera_height: float = 0.6) -> ProceduralScene:
    """One 30 x 30 x 40 mm box: too small for two cups, so only a single-cup grasp exists."""
    return render([Box(np.array([0.0, 0.0, 0.02]), np.array([0.03, 0.03, 0.04]))], *look_down_camera(camera_height))


def tilted_plane_scene(tilt_deg: float = 20.0, camera_height: float = 0.6) -> ProceduralScene:
    """A 200 x 200 mm plate tilted ``tilt_deg`` about the world y axis, centred 0.1 m above the floor."""
    Rb = rotation_zyz(0.0, np.deg2rad(tilt_deg), 0.0)
    return render([Box(np.array([0.0, 0.0, 0.10]), np.array([0.20, 0.20, 0.01]), Rb)], *look_down_camera(camera_height))


def four_boxes_scene(gap: float = 0.010, width: float = 0.040, camera_height: float = 0.6) -> ProceduralScene:
    """Four equal boxes on a 2 x 2 grid whose tops a four-cup gripper (50 mm square) can reach at once."""
    p = (width + gap) / 2
    xy = [(p, p), (-p, p), (-p, -p), (p, -p)]
    return render(_boxes(xy, [(width, width, 0.05)] * 4), *look_down_camera(camera_height))


def bin_scene(seed: int = 0, *, n_objects: int = 12, width: int = 640, height: int = 480,
              camera_height: float = 0.65, extra: tuple = ()) -> ProceduralScene:
    """A cluttered bin of boxes (random sizes, heights and yaw on a jittered grid) with bin walls.

    The walls are boxes marked not affordable; ``extra`` objects are added as given. Deterministic for a
    given ``seed``.
    """
    rng = np.random.default_rng(seed)
    inner = np.array([0.40, 0.30])
    wall_h, wall_t = 0.12, 0.01
    objs: list = [
        Box(np.array([0.0, inner[1] / 2 + wall_t / 2, wall_h / 2]), np.array([inner[0] + 2 * wall_t, wall_t, wall_h]), affordable=False),
        Box(np.array([0.0, -inner[1] / 2 - wall_t / 2, wall_h / 2]), np.array([inner[0] + 2 * wall_t, wall_t, wall_h]), affordable=False),
        Box(np.array([inner[0] / 2 + wall_t / 2, 0.0, wall_h / 2]), np.array([wall_t, inner[1], wall_h]), affordable=False),
        Box(np.array([-inner[0] / 2 - wall_t / 2, 0.0, wall_h / 2]), np.array([wall_t, inner[1], wall_h]), affordable=False),
    ]
    nx, ny = 4, 3
    cells = [(ix, iy) for ix in range(nx) for iy in range(ny)]
    rng.shuffle(cells)
    cw, ch = inner[0] / nx, inner[1] / ny
    for ix, iy in cells[:n_objects]:
        sx = rng.uniform(0.04, cw - 0.012)
        sy = rng.uniform(0.04, ch - 0.012)
        sz = rng.uniform(0.03, 0.09)
        yaw = rng.uniform(-0.15, 0.15)
        cx = -inner[0] / 2 + (ix + 0.5) * cw + rng.uniform(-0.004, 0.004)
        cy = -inner[1] / 2 + (iy + 0.5) * ch + rng.uniform(-0.004, 0.004)
        objs.append(Box(np.array([cx, cy, sz / 2]), np.array([sx, sy, sz]), rotation_zyz(yaw, 0.0, 0.0)))
    objs += list(extra)
    fx = 615.0 * width / 640
    return render(objs, *look_down_camera(camera_height, width=width, height_px=height, fx=fx))


#: The tote of :func:`bin_scene` in the world frame: inner box (x0, y0, z0, x1, y1, z1), metres.
BIN_INNER_BOX_M = (-0.20, -0.15, -0.01, 0.20, 0.15, 0.12)


def cell_scene(seed: int = 0, width: int = 640, height: int = 480) -> ProceduralScene:
    """:func:`bin_scene` seen from 0.8 m with what a table-top cell shows beside the tote: two robot-like
    arm bases (affordable flat tops 0.16 m high, taller than the tote's walls) on either side of it, and a
    large flat part lying on the table. A planner without workspace limits grasps them; with
    ``BIN_INNER_BOX_M`` as the workspace it must not (:mod:`multicup.planner.limits`)."""
    outside = [
        Box(np.array([0.30, 0.0, 0.08]), np.array([0.10, 0.12, 0.16])),   # arm base, right
        Box(np.array([-0.30, 0.0, 0.08]), np.array([0.10, 0.12, 0.16])),  # arm base, left
        Box(np.array([0.0, 0.25, 0.02]), np.array([0.20, 0.08, 0.04])),   # a part on the table
    ]
    return bin_scene(seed, width=width, height=height, camera_height=0.8, extra=tuple(outside))
