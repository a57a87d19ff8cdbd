"""Depth cameras in a live client: poses, randomised intrinsics, rendering (metric depth, body ids, RGB).

Camera frame: OpenCV optical (x right, y down, z forward); ``T_world_camera`` (4, 4) maps camera points
into the world (z up). Depth is the camera-frame z in metres, 0 where nothing was rendered. Pixels are
``(row, col) = (v, u)``; PyBullet's OpenGL conventions are converted here and nowhere else.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.sim.bullet_client import SimClient

if TYPE_CHECKING:
    from multicup.sim.scene_gen import SceneConfig

# Where inside a pixel each rasterizer samples, in window coordinates from the pixel's lower-left
# corner (measured: the EGL/OpenGL renderer samples pixel centres, TinyRenderer pixel corners).
_RASTER_SAMPLE_OFFSET = {"egl": 0.5, "tiny": 0.0}


@dataclass(frozen=True)
class CameraSample:
    """A sampled camera: intrinsics, pose and the drawn parameters (for the scene file)."""

    intrinsics: Intrinsics
    T_world_camera: np.ndarray
    params: dict[str, Any]


def look_at_pose(position_world, target_world, yaw_rad: float = 0.0) -> np.ndarray:
    """``T_world_camera`` (4, 4) of a camera at ``position_world`` whose optical axis hits ``target_world``.

    With ``yaw_rad = 0`` the image x axis is the world +x axis projected onto the image plane (for a
    camera looking straight down: image right = world +x, image down = world -y); ``yaw_rad`` turns the
    image about the optical axis.
    """
    c = np.asarray(position_world, dtype=np.float64)
    z = np.asarray(target_world, dtype=np.float64) - c
    z /= np.linalg.norm(z)
    r0 = np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0])
    x = r0 - np.dot(r0, z) * z
    if np.linalg.norm(x) < 1e-6:
        raise InputError("look_at_pose: the yaw reference direction is parallel to the optical axis")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, c
    return T


def sample_camera(rng: np.random.Generator, config: SceneConfig) -> CameraSample:
    """Draw a RealSense-like camera looking into the bin.

    The camera is ``height_m`` above the floor top, its optical axis tilted ``tilt_deg`` from straight
    down, coming from ``azimuth_deg`` (any side), aimed at a point on the floor up to
    ``camera_offset_max_m`` from the bin centre, and turned ``yaw_deg`` about the optical axis.
    """
    w, h = config.width, config.height
    height = float(rng.uniform(*config.camera_height_range_m))
    tilt = math.radians(rng.uniform(*config.camera_tilt_range_deg))
    azimuth = float(rng.uniform(0.0, 2 * math.pi))
    yaw = math.radians(rng.uniform(*config.camera_yaw_range_deg))
    off_r = config.camera_offset_max_m * math.sqrt(rng.random())
    off_a = rng.uniform(0.0, 2 * math.pi)
    target = np.array([off_r * math.cos(off_a), off_r * math.sin(off_a), 0.0])
    horiz = height * math.tan(tilt)
    position = target + np.array([-horiz * math.cos(azimuth), -horiz * math.sin(azimuth), height])
    T = look_at_pose(position, target, yaw)

    fx = float(rng.uniform(*config.focal_scale_range) * config.focal_ref * w)
    fy = float(fx * rng.uniform(0.995, 1.005))
    px = config.principal_offset_px * w / 640.0
    cx = float((w - 1) / 2 + rng.uniform(-px, px))
    cy = float((h - 1) / 2 + rng.uniform(-px, px))
    K = Intrinsics(fx, fy, cx, cy, w, h)
    params = {
        "height_m": height, "tilt_deg": math.degrees(tilt), "azimuth_deg": math.degrees(azimuth),
        "yaw_deg": math.degrees(yaw), "look_at_m": target.tolist(), "position_m": position.tolist(),
        "fx": fx, "fy": fy, "cx": cx, "cy": cy, "near_m": config.near_m, "far_m": config.far_m,
    }
    return CameraSample(K, T, params)


def opengl_projection(
    intrinsics: Intrinsics, near_m: float, far_m: float, *, sample_offset_px: float = 0.5
) -> np.ndarray:
    """OpenGL projection matrix (4, 4, row-major) equivalent to pinhole intrinsics.

    Maps OpenGL eye coordinates (x right, y up, z backward) to clip space so that the rasterizer's
    sample for output pixel ``(v, u)`` (row 0 at the top, as PyBullet returns images) lies on the ray of
    the OpenCV pixel centre ``(u, v)``. ``sample_offset_px`` is where in a pixel the rasterizer samples,
    from its lower-left corner in window coordinates: 0.5 for OpenGL/EGL, 0.0 for TinyRenderer.
    """
    w, h = intrinsics.width, intrinsics.height
    o = sample_offset_px
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * intrinsics.fx / w
    P[0, 2] = 1.0 - 2.0 * (intrinsics.cx + o) / w
    P[1, 1] = 2.0 * intrinsics.fy / h
    P[1, 2] = 2.0 * (intrinsics.cy + 1.0 - o) / h - 1.0
    P[2, 2] = -(far_m + near_m) / (far_m - near_m)
    P[2, 3] = -2.0 * far_m * near_m / (far_m - near_m)
    P[3, 2] = -1.0
    return P


def opengl_depth_to_metric(buffer: np.ndarray, near_m: float, far_m: float) -> np.ndarray:
    """OpenGL depth-buffer values in [0, 1] to camera z-depth in metres: ``f n / (f - d (f - n))``."""
    d = np.asarray(buffer, dtype=np.float64)
    return far_m * near_m / (far_m - d * (far_m - near_m))


def render_depth(
    client: SimClient, intrinsics: Intrinsics, T_world_camera: np.ndarray, *, near_m: float = 0.1, far_m: float = 3.0
) -> tuple[np.ndarray, np.ndarray]:
    """Render metric depth and body ids from a pinhole camera.

    Parameters
    ----------
    client : SimClient
    intrinsics : Intrinsics
    T_world_camera : (4, 4) float
        OpenCV optical camera frame to world.
    near_m, far_m : float, keyword-only
        Clipping planes.

    Returns
    -------
    depth : (H, W) float32, metres (camera z), 0 = nothing rendered
    body_ids : (H, W) int32, PyBullet body unique ids, -1 = nothing
    """
    p = client.p
    w, h = intrinsics.width, intrinsics.height
    T_world_gl = np.asarray(T_world_camera, dtype=np.float64) @ np.diag([1.0, -1.0, -1.0, 1.0])
    view = np.linalg.inv(T_world_gl)
    proj = opengl_projection(intrinsics, near_m, far_m, sample_offset_px=_RASTER_SAMPLE_OFFSET[client.renderer])
    with client.silenced():
        _, _, _, buf, seg = p.getCameraImage(
            w, h, view.T.reshape(-1).tolist(), proj.T.reshape(-1).tolist(), shadow=0,
            renderer=client.render_flag, physicsClientId=client.id,
        )
    buf = np.asarray(buf, dtype=np.float64).reshape(h, w)
    body_ids = np.asarray(seg, dtype=np.int64).reshape(h, w)
    body_ids = np.where(body_ids < 0, -1, body_ids & ((1 << 24) - 1)).astype(np.int32)
    depth = np.where(body_ids >= 0, opengl_depth_to_metric(buf, near_m, far_m), 0.0).astype(np.float32)
    return depth, body_ids


def render_rgb(client: SimClient, eye_world, target_world, size: tuple[int, int], *, fov_deg: float = 50.0,
               near_m: float = 0.1, far_m: float = 5.0) -> np.ndarray:
    """An RGB view (for pictures, not for the planner) from ``eye_world`` towards ``target_world``.

    Parameters
    ----------
    client : SimClient
    eye_world, target_world : (3,) float, world, metres
    size : (width, height), pixels
    fov_deg : float, keyword-only, degrees (vertical field of view); world +z is up in the image

    Returns
    -------
    (height, width, 3) uint8
    """
    p, cid = client.p, client.id
    view = p.computeViewMatrix(list(eye_world), list(target_world), [0, 0, 1], physicsClientId=cid)
    proj = p.computeProjectionMatrixFOV(fov_deg, size[0] / size[1], near_m, far_m, physicsClientId=cid)
    with client.silenced():
        _, _, rgb, _, _ = p.getCameraImage(size[0], size[1], view, proj, shadow=0, renderer=client.render_flag,
                                           physicsClientId=cid)
    return np.asarray(rgb, dtype=np.uint8).reshape(size[1], size[0], 4)[..., :3]
