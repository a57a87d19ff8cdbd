"""Synthetic bin scenes in PyBullet: build a world in a client, render a depth camera, generate a scene.

Three layers, so that a picking-cell simulator can reuse the first two in a live client:

1. **World** — :class:`SimClient` (one ``DIRECT`` client, always pass its ``id``), :func:`build_bin`
   (a tote of 5 static boxes on a ground plane), :func:`plan_drop`, :func:`create_object_body`,
   :func:`settle`, and :func:`build_world`, which does all of it and returns a :class:`BinWorld`.
2. **Camera** — :func:`sample_camera` (randomised RealSense-like pose and intrinsics),
   :func:`look_at_pose`, :func:`opengl_projection`, :func:`render_depth` (metric z-depth and body ids).
3. **Scene** — :func:`generate_scene` (seeded, deterministic) returns a
   :class:`multicup.datasets.synthetic.SyntheticScene`; saving is in :mod:`multicup.datasets.synthetic`.

Frames: world z up, the bin floor's top at z = 0, bin centred at the origin, long side along x.
Camera: OpenCV optical frame (x right, y down, z forward); ``T_world_camera`` maps camera points into
the world. Depth is the camera-frame z in metres, 0 where nothing was rendered.
"""

from __future__ import annotations

import contextlib
import ctypes
import importlib.util
import logging
import math
import os
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Literal, Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from multicup.datasets.synthetic import FORMAT, SyntheticScene
from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.sim.objects import (
    ALL_FAMILIES,
    PRIMITIVE_FAMILIES,
    ObjectSpec,
    YcbModel,
    load_ycb_catalog,
    mesh_to_obj,
    sample_object,
    unit_sphere_mesh,
)
from multicup.sim.sensor import SensorNoiseConfig, apply_sensor_model, sample_sensor_params

logger = logging.getLogger(__name__)

Range = tuple[float, float]

# Where inside a pixel each rasterizer samples, in window coordinates from the pixel's lower-left
# corner (measured: the EGL/OpenGL renderer samples pixel centres, TinyRenderer pixel corners).
_RASTER_SAMPLE_OFFSET = {"egl": 0.5, "tiny": 0.0}
_BIN_RGBA = (0.35, 0.45, 0.60, 1.0)
_GROUND_RGBA = (0.30, 0.30, 0.30, 1.0)


# --------------------------------------------------------------------------------------------- client


def import_pybullet():
    """Import PyBullet (an optional dependency) without its banner on stdout."""
    try:
        with _c_stdout_silenced():
            import pybullet
    except ImportError as exc:
        raise ImportError("multicup.sim needs PyBullet: pip install multicup[sim]") from exc
    return pybullet


@contextlib.contextmanager
def _c_stdout_silenced() -> Iterator[None]:
    """Send C-level stdout and stderr (PyBullet's printf chatter) to /dev/null for the block.

    Only the file descriptors 1 and 2 of this process are redirected, and only while PyBullet runs;
    Python exceptions still propagate normally.
    """
    try:
        sys.stdout.flush()
        sys.stderr.flush()
        saved = [os.dup(1), os.dup(2)]
    except (OSError, ValueError, AttributeError):
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    try:
        yield
    finally:
        with contextlib.suppress(Exception):
            ctypes.CDLL(None).fflush(None)
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


class SimClient:
    """One PyBullet ``DIRECT`` physics client; a context manager that always disconnects.

    Parameters
    ----------
    renderer : {"tiny", "egl"}, keyword-only
        ``egl`` tries the EGL renderer plugin (loaded before any body) and silently falls back to
        TinyRenderer if it cannot load; :attr:`renderer` says which one is in use.
    quiet : bool, keyword-only
        Silence PyBullet's C-level stdout messages during client calls made through :meth:`silenced`.
    """

    def __init__(self, *, renderer: Literal["tiny", "egl"] = "tiny", quiet: bool = True) -> None:
        self.p = import_pybullet()
        self.quiet = quiet
        with self.silenced():
            self.id: int = self.p.connect(self.p.DIRECT)
        if self.id < 0:
            raise RuntimeError("pybullet.connect(DIRECT) failed")
        self.renderer: str = "tiny"
        self._plugin = -1
        self._tmp: tempfile.TemporaryDirectory | None = None
        self._n_mesh_files = 0
        if renderer == "egl":
            self._load_egl()

    def _load_egl(self) -> None:
        try:
            spec = importlib.util.find_spec("eglRenderer")
            if spec is None or not spec.origin:
                return
            with self.silenced():
                plugin = self.p.loadPlugin(spec.origin, "_eglRendererPlugin", physicsClientId=self.id)
        except Exception:  # any failure: fall back to TinyRenderer
            logger.debug("EGL renderer plugin did not load; using TinyRenderer", exc_info=True)
            return
        if plugin >= 0:
            self._plugin = plugin
            self.renderer = "egl"

    def mesh_file(self, text: str) -> str:
        """Write OBJ text to a new file in this client's temporary folder; returns its path.

        The EGL renderer cannot draw meshes passed as vertex lists, so visual meshes go through files.
        The folder is deleted by :meth:`close`.
        """
        if self._tmp is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="multicup-sim-")
        self._n_mesh_files += 1
        path = Path(self._tmp.name) / f"mesh_{self._n_mesh_files:04d}.obj"
        path.write_text(text, encoding="utf-8")
        return str(path)

    def silenced(self):
        """Context manager that hides PyBullet's stdout chatter when ``quiet``."""
        return _c_stdout_silenced() if self.quiet else contextlib.nullcontext()

    @property
    def render_flag(self) -> int:
        """The ``renderer`` argument for ``getCameraImage``."""
        return self.p.ER_BULLET_HARDWARE_OPENGL if self.renderer == "egl" else self.p.ER_TINY_RENDERER

    def close(self) -> None:
        """Unload the plugin and disconnect (idempotent)."""
        if self.id < 0:
            return
        with self.silenced():
            try:
                if self._plugin >= 0:
                    self.p.unloadPlugin(self._plugin, physicsClientId=self.id)
            finally:
                self.p.disconnect(physicsClientId=self.id)
                self.id = -1
                if self._tmp is not None:
                    self._tmp.cleanup()
                    self._tmp = None

    def __enter__(self) -> "SimClient":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------------------------------- world


@dataclass(frozen=True)
class BinSpec:
    """A box-shaped tote.

    Parameters
    ----------
    inner_size_m : (3,) tuple of float, metres
        Inner length (x), width (y) and wall height (z, from the floor's top).
    wall_thickness_m : float, metres
        Also the floor's thickness; the floor's bottom (and the ground) is at ``z = -wall_thickness_m``.
    wall_slant_deg : float, degrees
        Draft angle of the walls from vertical, leaning outwards (a tapered tote like the one in the
        Suction FCN frame). 0 = vertical walls. The inner length and width are the floor's; at the rim
        the opening is ``2 h tan(slant)`` larger in both directions.
    """

    inner_size_m: tuple[float, float, float] = (0.40, 0.30, 0.13)
    wall_thickness_m: float = 0.01
    wall_slant_deg: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.wall_slant_deg < 60.0:
            raise ValueError(f"wall_slant_deg must lie in [0, 60), got {self.wall_slant_deg}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the scene file's ``bin``)."""
        d = {"inner_size_m": list(self.inner_size_m), "wall_thickness_m": self.wall_thickness_m}
        if self.wall_slant_deg:
            d["wall_slant_deg"] = self.wall_slant_deg
        return d


@dataclass(frozen=True)
class PlacedObject:
    """An object body in a live client: ``id`` (the segmentation label, >= 1), PyBullet body id, spec."""

    id: int
    body_id: int
    spec: ObjectSpec


@dataclass
class BinWorld:
    """A bin with objects in a live :class:`SimClient` (the state a picking simulator keeps stepping).

    Attributes
    ----------
    client : SimClient
    bin : BinSpec
    bin_body_ids : tuple of int
        Floor and the 4 walls (segmentation label 0).
    ground_body_id : int or None
        The ground plane around the bin (segmentation label -1, like nothing).
    objects : list of PlacedObject
        Objects in the bin, labels 1..M.
    """

    client: SimClient
    bin: BinSpec
    bin_body_ids: tuple[int, ...]
    ground_body_id: int | None
    objects: list[PlacedObject] = field(default_factory=list)

    def pose(self, obj: PlacedObject) -> tuple[np.ndarray, np.ndarray]:
        """World position (3,) metres and ``quaternion_xyzw`` (4,) of an object's base."""
        p = self.client.p
        pos, quat = p.getBasePositionAndOrientation(obj.body_id, physicsClientId=self.client.id)
        return np.asarray(pos, dtype=np.float64), np.asarray(quat, dtype=np.float64)

    def labels(self, body_ids: np.ndarray) -> np.ndarray:
        """Map a PyBullet body-id image (-1 = nothing) to segmentation labels.

        Returns
        -------
        (H, W) int32: -1 = nothing or ground, 0 = bin, k = object with ``id`` k.
        """
        body_ids = np.asarray(body_ids)
        known = list(self.bin_body_ids) + [o.body_id for o in self.objects]
        if self.ground_body_id is not None:
            known.append(self.ground_body_id)
        lut = np.full(max(known + [int(body_ids.max(initial=-1))]) + 2, -1, dtype=np.int32)
        lut[np.asarray(self.bin_body_ids) + 1] = 0
        for o in self.objects:
            lut[o.body_id + 1] = o.id
        return lut[np.clip(body_ids, -1, None) + 1]

    def object_records(self) -> list[dict[str, Any]]:
        """The scene file's ``objects`` list (world frame, metres)."""
        out = []
        for o in self.objects:
            pos, quat = self.pose(o)
            out.append(
                {
                    "id": o.id,
                    "family": o.spec.family,
                    "name": o.spec.name,
                    "size_m": list(o.spec.size_m),
                    "mass_kg": o.spec.mass_kg,
                    "mass_source": o.spec.mass_source,
                    "friction": o.spec.friction,
                    "position": pos.tolist(),
                    "quaternion_xyzw": quat.tolist(),
                }
            )
        return out

    def remove(self, obj: PlacedObject) -> None:
        """Take an object out of the simulation."""
        self.client.p.removeBody(obj.body_id, physicsClientId=self.client.id)
        self.objects.remove(obj)


def _static_box(client: SimClient, half_extents, position, rgba, quaternion_xyzw=(0.0, 0.0, 0.0, 1.0)) -> int:
    p, cid = client.p, client.id
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(half_extents), physicsClientId=cid)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=list(half_extents), rgbaColor=list(rgba), physicsClientId=cid)
    body = p.createMultiBody(0.0, col, vis, basePosition=list(position), baseOrientation=list(quaternion_xyzw),
                             physicsClientId=cid)
    p.changeDynamics(body, -1, lateralFriction=0.6, physicsClientId=cid)
    return body


def build_bin(client: SimClient, spec: BinSpec, *, ground: bool = True) -> tuple[tuple[int, ...], int | None]:
    """Add the tote (floor + 4 walls, static boxes) and optionally a ground plane under it.

    The floor's top is at z = 0; the walls stand on the floor's rim from z = 0 to the wall height,
    leaning outwards by ``spec.wall_slant_deg`` (their inner faces pass through the floor's inner edges).

    Returns
    -------
    bin_body_ids : tuple of 5 int (floor, +x, -x, +y, -y walls)
    ground_body_id : int or None
    """
    ix, iy, h = spec.inner_size_m
    t = spec.wall_thickness_m
    floor = _static_box(client, (ix / 2 + t, iy / 2 + t, t / 2), (0, 0, -t / 2), _BIN_RGBA)
    walls = []
    a = math.radians(spec.wall_slant_deg)
    if a == 0.0:  # the original layout, kept so that the vertical-wall datasets render byte for byte as before
        for sx in (1, -1):
            walls.append(_static_box(client, (t / 2, iy / 2 + t, h / 2), (sx * (ix / 2 + t / 2), 0, h / 2), _BIN_RGBA))
        for sy in (1, -1):
            walls.append(_static_box(client, (ix / 2, t / 2, h / 2), (0, sy * (iy / 2 + t / 2), h / 2), _BIN_RGBA))
    else:
        # A slanted wall: a slab of slant length h / cos(a), tilted outwards about its long axis; the
        # inner face runs from the floor's inner edge (z = 0) to the rim (z = h). Along its length it
        # spans the rim's opening, so the corners are closed (the extra length lies outside the bin).
        half_len = h / (2 * math.cos(a))
        grow = h * math.tan(a)
        off = h / 2 * math.tan(a) + t / 2 * math.cos(a)
        zc = h / 2 - t / 2 * math.sin(a)
        for sx in (1, -1):
            q = client.p.getQuaternionFromAxisAngle((0.0, 1.0, 0.0), sx * a)
            walls.append(_static_box(client, (t / 2, iy / 2 + grow + t, half_len),
                                     (sx * (ix / 2 + off), 0, zc), _BIN_RGBA, q))
        for sy in (1, -1):
            q = client.p.getQuaternionFromAxisAngle((1.0, 0.0, 0.0), -sy * a)
            walls.append(_static_box(client, (ix / 2 + grow + t, t / 2, half_len),
                                     (0, sy * (iy / 2 + off), zc), _BIN_RGBA, q))
    ground_id = None
    if ground:
        ground_id = _static_box(client, (3.0, 3.0, 0.05), (0, 0, -t - 0.05), _GROUND_RGBA)
    return (floor, *walls), ground_id


def create_object_body(client: SimClient, spec: ObjectSpec, position, quaternion_xyzw) -> int:
    """Create a dynamic body for ``spec`` at a world pose; returns its PyBullet body id."""
    p, cid = client.p, client.id
    sx, sy, sz = spec.size_m
    if spec.shape == "urdf":
        with client.silenced():
            body = p.loadURDF(
                spec.urdf_path, list(position), list(quaternion_xyzw),
                flags=p.URDF_ENABLE_CACHED_GRAPHICS_SHAPES, physicsClientId=cid,
            )
        p.changeDynamics(body, -1, mass=spec.mass_kg, physicsClientId=cid)
    else:
        rgba = list(spec.rgba)
        if spec.shape == "box":
            half = [sx / 2, sy / 2, sz / 2]
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
            vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=cid)
        elif spec.shape == "sphere":
            col = p.createCollisionShape(p.GEOM_SPHERE, radius=sx / 2, physicsClientId=cid)
            vis = p.createVisualShape(p.GEOM_SPHERE, radius=sx / 2, rgbaColor=rgba, physicsClientId=cid)
        elif spec.shape == "cylinder":
            col = p.createCollisionShape(p.GEOM_CYLINDER, radius=sx / 2, height=sz, physicsClientId=cid)
            vis = p.createVisualShape(p.GEOM_CYLINDER, radius=sx / 2, length=sz, rgbaColor=rgba, physicsClientId=cid)
        elif spec.shape == "ellipsoid":
            # The scale is baked into the vertices and every ellipsoid gets its own file: the EGL
            # renderer caches meshes by file name and would reuse the first one's meshScale.
            verts, idx = unit_sphere_mesh()
            verts = verts * (np.array(spec.size_m) / 2)
            obj = client.mesh_file(mesh_to_obj(verts, idx))
            col = p.createCollisionShape(p.GEOM_MESH, vertices=verts.tolist(), physicsClientId=cid)
            vis = p.createVisualShape(p.GEOM_MESH, fileName=obj, rgbaColor=rgba, physicsClientId=cid)
        else:
            raise InputError(f"unknown object shape {spec.shape!r}")
        body = p.createMultiBody(spec.mass_kg, col, vis, list(position), list(quaternion_xyzw), physicsClientId=cid)
    p.changeDynamics(
        body, -1, lateralFriction=spec.friction, rollingFriction=0.002, spinningFriction=0.002, physicsClientId=cid
    )
    return body


def random_quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` uniformly random unit quaternions, (n, 4) float64, ``xyzw``."""
    q = rng.standard_normal((n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def plan_drop(
    rng: np.random.Generator, specs: Sequence[ObjectSpec], bin_spec: BinSpec
) -> tuple[np.ndarray, np.ndarray]:
    """Start poses above the bin: random x, y inside it, stacked so no two bounding spheres overlap.

    Each object starts with its bounding sphere above the rim, as low as the ones placed before allow;
    its centre is at least 0.75 bounding radii from the walls (or within the middle quarter of the bin).

    Returns
    -------
    positions : (N, 3) float64, world, metres
    quaternions_xyzw : (N, 4) float64
    """
    ix, iy, h = bin_spec.inner_size_m
    placed: list[tuple[float, float, float, float]] = []
    positions = np.zeros((len(specs), 3))
    for i, spec in enumerate(specs):
        r = spec.bounding_radius_m
        mx = max(ix / 2 - 0.75 * r, ix / 8)
        my = max(iy / 2 - 0.75 * r, iy / 8)
        x, y = rng.uniform(-mx, mx), rng.uniform(-my, my)
        # Heights at which this sphere would overlap an earlier one are intervals; take the lowest free
        # height above the rim (one pass over the intervals sorted by their lower end suffices).
        blocked = []
        for px, py, pz, pr in placed:
            reach2 = (r + pr + 0.002) ** 2
            d2 = (x - px) ** 2 + (y - py) ** 2
            if d2 < reach2:
                half = math.sqrt(reach2 - d2)
                blocked.append((pz - half, pz + half))
        z = h + r + 0.01
        for lo, hi in sorted(blocked):
            if lo < z < hi:
                z = hi
        placed.append((x, y, z, r))
        positions[i] = (x, y, z)
    return positions, random_quaternions(rng, len(specs))


def settle(
    client: SimClient,
    body_ids: Sequence[int],
    *,
    max_steps: int = 2000,
    min_steps: int = 60,
    check_every: int = 10,
    linear_speed_mps: float = 0.005,
    angular_speed_rps: float = 0.05,
    out_of_play: Callable[[np.ndarray], bool] | None = None,
) -> tuple[int, bool, list[int]]:
    """Step the simulation until every body is slower than the thresholds, or ``max_steps``.

    Parameters
    ----------
    client : SimClient
    body_ids : sequence of int
        Bodies to watch.
    max_steps, min_steps, check_every : int, keyword-only
        Step cap, steps before the first check, steps between checks.
    linear_speed_mps, angular_speed_rps : float, keyword-only
        "At rest" thresholds (m/s, rad/s) for every watched body.
    out_of_play : callable, optional, keyword-only
        ``out_of_play(position_world (3,)) -> bool``; such bodies are removed from the client at the next
        check (for example objects that fell out of the bin) and no longer watched.

    Returns
    -------
    steps : int
        Simulation steps taken (simulated time = steps x the client's time step).
    settled : bool
        False when the step cap was hit first.
    removed : list of int
        Body ids removed by ``out_of_play``.
    """
    p, cid = client.p, client.id
    watched = list(body_ids)
    removed: list[int] = []
    steps = 0
    while steps < max_steps:
        n = min(check_every, max_steps - steps)
        for _ in range(n):
            p.stepSimulation(physicsClientId=cid)
        steps += n
        if out_of_play is not None:
            for b in list(watched):
                pos, _ = p.getBasePositionAndOrientation(b, physicsClientId=cid)
                if out_of_play(np.asarray(pos)):
                    p.removeBody(b, physicsClientId=cid)
                    watched.remove(b)
                    removed.append(b)
        if steps < min_steps:
            continue
        lin = ang = 0.0
        for b in watched:
            v, w = p.getBaseVelocity(b, physicsClientId=cid)
            lin = max(lin, math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2))
            ang = max(ang, math.sqrt(w[0] ** 2 + w[1] ** 2 + w[2] ** 2))
        if lin < linear_speed_mps and ang < angular_speed_rps:
            return steps, True, removed
    return steps, False, removed


def is_inside_bin(position: np.ndarray, bin_spec: BinSpec) -> bool:
    """True when a world point is above the floor and within the inner walls (in x, y)."""
    ix, iy, _ = bin_spec.inner_size_m
    x, y, z = position
    return abs(x) <= ix / 2 and abs(y) <= iy / 2 and z >= 0.0


class SceneConfig(BaseModel):
    """How to randomise a synthetic scene (frozen; unknown keys are errors). Distances in metres.

    Ranges are ``(low, high)`` and drawn uniformly; ``n_objects`` is inclusive. Pixel sizes are given
    for a 640 px wide image and scaled to ``width``. See ``docs/scenes.md`` for the reason of each range.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    width: int = Field(320, ge=16, le=4096)
    height: int = Field(240, ge=16, le=4096)
    families: tuple[str, ...] = PRIMITIVE_FAMILIES
    objects_dir: Path | None = None
    n_objects: tuple[int, int] = (5, 15)
    bin_inner_xy_m: tuple[float, float] = (0.40, 0.30)
    bin_wall_height_range_m: Range = (0.12, 0.15)
    bin_wall_thickness_m: float = Field(0.01, gt=0, le=0.05)
    bin_wall_slant_range_deg: Range = (0.0, 0.0)
    ground: bool = True
    camera_height_range_m: Range = (0.5, 0.9)
    camera_tilt_range_deg: Range = (0.0, 25.0)
    camera_yaw_range_deg: Range = (-10.0, 10.0)
    camera_offset_max_m: float = Field(0.03, ge=0)
    focal_scale_range: Range = (0.95, 1.05)
    focal_ref: float = Field(0.96, gt=0)
    principal_offset_px: float = Field(10.0, ge=0)
    near_m: float = Field(0.1, gt=0)
    far_m: float = Field(3.0, gt=0)
    noise: bool = True
    sensor: SensorNoiseConfig = SensorNoiseConfig()
    renderer: Literal["tiny", "egl"] = "tiny"
    time_step_s: float = Field(1.0 / 240.0, gt=0, le=0.02)
    max_settle_steps: int = Field(2000, ge=1)
    solver_iterations: int = Field(50, ge=1, le=500)

    @model_validator(mode="after")
    def _check(self) -> "SceneConfig":
        if not self.families:
            raise ValueError("families must name at least one object family")
        bad = [f for f in self.families if f not in ALL_FAMILIES]
        if bad:
            raise ValueError(f"unknown object families {bad}; choose from {list(ALL_FAMILIES)}")
        if len(set(self.families)) != len(self.families):
            raise ValueError(f"families has duplicates: {list(self.families)}")
        if "ycb" in self.families and self.objects_dir is None:
            raise ValueError("the ycb family needs objects_dir (a folder of */model.urdf)")
        lo, hi = self.n_objects
        if not 1 <= lo <= hi <= 200:
            raise ValueError(f"n_objects must be (min, max) with 1 <= min <= max <= 200, got {self.n_objects}")
        for name in ("bin_wall_height_range_m", "bin_wall_slant_range_deg", "camera_height_range_m", "camera_tilt_range_deg",
                     "camera_yaw_range_deg", "focal_scale_range"):
            a, b = getattr(self, name)
            if not a <= b:
                raise ValueError(f"{name} must be (low, high) with low <= high, got {(a, b)}")
        if min(self.bin_inner_xy_m) <= 0 or self.bin_wall_height_range_m[0] <= 0 or self.focal_scale_range[0] <= 0:
            raise ValueError("bin sizes, wall heights and focal scales must be > 0")
        if not (0 <= self.bin_wall_slant_range_deg[0] and self.bin_wall_slant_range_deg[1] < 60):
            raise ValueError(f"bin_wall_slant_range_deg must lie in [0, 60), got {self.bin_wall_slant_range_deg}")
        if not (0 <= self.camera_tilt_range_deg[0] and self.camera_tilt_range_deg[1] < 80):
            raise ValueError(f"camera_tilt_range_deg must lie in [0, 80), got {self.camera_tilt_range_deg}")
        if self.camera_height_range_m[0] < self.bin_wall_height_range_m[1] + self.near_m:
            raise ValueError("camera_height_range_m must start above the wall height plus near_m")
        if not self.near_m < self.far_m:
            raise ValueError(f"need near_m < far_m, got {self.near_m}, {self.far_m}")
        return self


def build_world(
    client: SimClient, rng: np.random.Generator, config: SceneConfig, *, catalog: Sequence[YcbModel] = ()
) -> tuple[BinWorld, dict[str, Any]]:
    """Build a bin, drop a random number of random objects into it, settle, drop the escaped ones.

    Parameters
    ----------
    client : SimClient
        A fresh client (gravity and time step are set here).
    rng : np.random.Generator
    config : SceneConfig
    catalog : sequence of YcbModel, keyword-only
        Models for the ``ycb`` family.

    Returns
    -------
    world : BinWorld
        Objects that ended inside the bin, labelled 1..M in drop order.
    info : dict
        ``dropped``, ``removed``, ``steps``, ``settled``, ``time_step_s``.
    """
    p, cid = client.p, client.id
    p.setGravity(0, 0, -9.81, physicsClientId=cid)
    p.setTimeStep(config.time_step_s, physicsClientId=cid)
    p.setPhysicsEngineParameter(
        deterministicOverlappingPairs=1, numSolverIterations=config.solver_iterations, physicsClientId=cid
    )
    wall_h = float(rng.uniform(*config.bin_wall_height_range_m))
    # Drawn only when slanted walls are asked for, so the vertical-wall datasets keep their streams.
    slant = float(rng.uniform(*config.bin_wall_slant_range_deg)) if config.bin_wall_slant_range_deg[1] > 0 else 0.0
    bin_spec = BinSpec((*config.bin_inner_xy_m, wall_h), config.bin_wall_thickness_m, slant)
    bin_ids, ground_id = build_bin(client, bin_spec, ground=config.ground)

    n = int(rng.integers(config.n_objects[0], config.n_objects[1] + 1))
    families = [config.families[int(i)] for i in rng.integers(len(config.families), size=n)]
    specs = [sample_object(f, rng, catalog=catalog) for f in families]
    positions, quats = plan_drop(rng, specs, bin_spec)
    bodies = [create_object_body(client, s, pos, q) for s, pos, q in zip(specs, positions, quats)]

    ix, iy, _ = bin_spec.inner_size_m
    fell_out = lambda pos: pos[2] < 0.0 and (abs(pos[0]) > ix / 2 or abs(pos[1]) > iy / 2)  # noqa: E731
    steps, settled, gone = settle(client, bodies, max_steps=config.max_settle_steps, out_of_play=fell_out)
    placed = [PlacedObject(0, b, s) for b, s in zip(bodies, specs) if b not in gone]
    world = BinWorld(client, bin_spec, bin_ids, ground_id, placed)
    escaped = [o for o in placed if not is_inside_bin(world.pose(o)[0], bin_spec)]
    for o in escaped:
        world.remove(o)
    if escaped and world.objects:
        rest = [o.body_id for o in world.objects]
        more, settled, _ = settle(client, rest, max_steps=max(config.max_settle_steps // 4, 1))
        steps += more
    world.objects = [PlacedObject(k, o.body_id, o.spec) for k, o in enumerate(world.objects, start=1)]
    info = {"dropped": n, "removed": len(gone) + len(escaped), "steps": steps, "settled": settled,
            "time_step_s": config.time_step_s}
    return world, info


# --------------------------------------------------------------------------------------------- camera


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


# ---------------------------------------------------------------------------------------------- scene


def generate_scene(
    seed: int, index: int, config: SceneConfig | None = None, *, catalog: Sequence[YcbModel] | None = None
) -> SyntheticScene:
    """Generate scene ``index`` of the dataset with ``seed``: deterministic in ``(seed, index, config)``.

    The generator is ``np.random.default_rng([seed, index])``, split with ``spawn(3)`` into world,
    camera and sensor streams, so switching the noise off leaves the world and camera unchanged.

    Parameters
    ----------
    seed, index : int, >= 0
    config : SceneConfig, optional
    catalog : sequence of YcbModel, optional, keyword-only
        Pre-loaded ``objects_dir`` catalogue (loaded from ``config.objects_dir`` when omitted).

    Returns
    -------
    SyntheticScene
        ``depth`` (noisy, holes = 0) and ``depth_clean`` (H, W) float32 metres, ``segmentation`` (H, W)
        int32 (-1 background, 0 bin, k object), ``intrinsics`` (3, 3), ``T_world_camera`` (4, 4), metadata.

    Examples
    --------
    >>> scene = generate_scene(0, 0, SceneConfig(width=160, height=120))  # doctest: +SKIP
    >>> scene.depth.shape  # doctest: +SKIP
    (120, 160)
    """
    config = config or SceneConfig()
    for name, value in (("seed", seed), ("index", index)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise InputError(f"{name} must be an integer >= 0, got {value!r}")
    if catalog is None:
        catalog = load_ycb_catalog(config.objects_dir) if "ycb" in config.families else ()
    rng_world, rng_camera, rng_sensor = np.random.default_rng([int(seed), int(index)]).spawn(3)

    camera = sample_camera(rng_camera, config)
    with SimClient(renderer=config.renderer) as client:
        world, settle_info = build_world(client, rng_world, config, catalog=catalog)
        depth_clean, body_ids = render_depth(
            client, camera.intrinsics, camera.T_world_camera, near_m=config.near_m, far_m=config.far_m
        )
        segmentation = world.labels(body_ids)
        objects = world.object_records()
        renderer = client.renderer

    sensor = None
    depth = depth_clean.copy()
    if config.noise:
        params = sample_sensor_params(rng_sensor, config.sensor, config.width)
        depth = apply_sensor_model(depth_clean, camera.intrinsics, params, rng_sensor, segmentation=segmentation)
        sensor = params.to_dict()
    metadata = {
        "format": FORMAT,
        "seed": int(seed),
        "index": int(index),
        "width": config.width,
        "height": config.height,
        "bin": world.bin.to_dict() | {"ground": config.ground},
        "camera": camera.params,
        "objects": objects,
        "settle": settle_info,
        "sensor": sensor,
        "render": {"renderer": renderer},
        "config": config.model_dump(mode="json"),
    }
    return SyntheticScene(
        depth=depth,
        depth_clean=depth_clean,
        segmentation=segmentation,
        intrinsics=camera.intrinsics.matrix,
        T_world_camera=camera.T_world_camera,
        metadata=metadata,
    )
