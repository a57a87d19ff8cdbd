"""The static world of a live client: physics settings, bins and totes, the in-bin rule, labels.

Frames: world z up, a container's floor top at z = 0, its long side along x; the bin of a synthetic
scene (and of the picking cell) is centred at the origin, the picking cell's tote beside it (+x).

* :func:`setup_physics` - gravity, time step and the deterministic solver settings every world uses.
* :class:`BinSpec` and :func:`build_bin` - an open box (floor + 4 walls, static) for the bin and the
  tote alike, optionally with a ground plane under it.
* :func:`is_inside_bin` - the one rule for "this point is in that container"; its floor tolerance is a
  parameter because its two callers test different points (see the function).
* :func:`label_image` - PyBullet body ids of a rendered image to segmentation labels.
* :class:`PlacedObject` and :class:`BinWorld` - object bodies in a bin (the synthetic scene's state).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from multicup.sim.bullet_client import SimClient
from multicup.sim.object_specs import ObjectSpec

#: Colours of the bin, the picking cell's tote and the ground (they only matter for RGB frames).
BIN_RGBA = (0.35, 0.45, 0.60, 1.0)
TOTE_RGBA = (0.55, 0.35, 0.25, 1.0)
GROUND_RGBA = (0.30, 0.30, 0.30, 1.0)
#: Lateral friction of the bin's boxes (``None`` in :func:`build_bin`: PyBullet's default, 0.5).
BIN_FRICTION = 0.6


def setup_physics(client: SimClient, *, time_step_s: float, solver_iterations: int, gravity_mps2: float = 9.81) -> None:
    """Gravity along world -z, the time step (seconds) and a deterministic solver.

    ``deterministicOverlappingPairs`` makes the broad phase's pair order (and so every simulated outcome)
    independent of memory layout; ``solver_iterations`` is the constraint solver's iteration count.
    """
    p, cid = client.p, client.id
    p.setGravity(0, 0, -gravity_mps2, physicsClientId=cid)
    p.setTimeStep(time_step_s, physicsClientId=cid)
    p.setPhysicsEngineParameter(
        deterministicOverlappingPairs=1, numSolverIterations=solver_iterations, physicsClientId=cid
    )


@dataclass(frozen=True)
class BinSpec:
    """A box-shaped container (a bin or a tote).

    Parameters
    ----------
    inner_size_m : (3,) tuple of float, metres
        Inner length (x), width (y) and wall height (z, from the floor's top).
    wall_thickness_m : float, metres
    wall_slant_deg : float, degrees
        Draft angle of the walls from vertical, leaning outwards (a tapered tote like the one in the
        Suction FCN frame). 0 = vertical walls. The inner length and width are the floor's; at the rim
        the opening is ``2 h tan(slant)`` larger in both directions.
    floor_thickness_m : float or None, metres
        None (default): the wall thickness. The floor's top is at z = 0, its bottom (and the ground's
        top) at ``z = -floor_thickness_m``. The picking cell's tote has a 5 cm floor: objects dropped
        into it reach about 2 m/s, 1.7 cm per step at 120 Hz, and would tunnel through a 1 cm one.
    center_xy_m : (2,) tuple of float, metres
        Centre of the floor in the world's x-y plane.
    """

    inner_size_m: tuple[float, float, float] = (0.40, 0.30, 0.13)
    wall_thickness_m: float = 0.01
    wall_slant_deg: float = 0.0
    floor_thickness_m: float | None = None
    center_xy_m: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if not 0.0 <= self.wall_slant_deg < 60.0:
            raise ValueError(f"wall_slant_deg must lie in [0, 60), got {self.wall_slant_deg}")
        if self.floor_thickness_m is not None and not self.floor_thickness_m > 0:
            raise ValueError(f"floor_thickness_m must be > 0, got {self.floor_thickness_m}")

    @property
    def floor_m(self) -> float:
        """Thickness of the floor, metres."""
        return self.wall_thickness_m if self.floor_thickness_m is None else self.floor_thickness_m

    def interior_box_m(self, above_rim_m: float = 0.3) -> tuple[float, float, float, float, float, float]:
        """The box a cell would give the planner as its workspace (``PlannerConfig.workspace_m``): the
        opening at the rim (wider than the floor for slanted walls), from just below the floor's top to
        ``above_rim_m`` over the rim (objects piled above it): ``(x0, y0, z0, x1, y1, z1)``, metres."""
        lx, ly, h = self.inner_size_m
        grow = h * float(np.tan(np.radians(self.wall_slant_deg)))
        cx, cy = self.center_xy_m
        return (cx - lx / 2 - grow, cy - ly / 2 - grow, -0.005, cx + lx / 2 + grow, cy + ly / 2 + grow, h + above_rim_m)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BinSpec:
        """The inverse of :meth:`to_dict` (other keys, such as the scene file's ``ground``, are ignored)."""
        keys = ("inner_size_m", "wall_thickness_m", "wall_slant_deg", "floor_thickness_m", "center_xy_m")
        kw = {k: (tuple(d[k]) if isinstance(d[k], list) else d[k]) for k in keys if k in d}
        return cls(**kw)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the scene file's ``bin``); settings at their defaults are left out."""
        d: dict[str, Any] = {"inner_size_m": list(self.inner_size_m), "wall_thickness_m": self.wall_thickness_m}
        if self.wall_slant_deg:
            d["wall_slant_deg"] = self.wall_slant_deg
        if self.floor_thickness_m is not None:
            d["floor_thickness_m"] = self.floor_thickness_m
        if any(self.center_xy_m):
            d["center_xy_m"] = list(self.center_xy_m)
        return d


def is_inside_bin(position: np.ndarray, bin_spec: BinSpec, *, floor_tolerance_m: float = 0.0,
                  max_height_m: float | None = None) -> bool:
    """True when a world point lies within a container's inner walls (in x, y) and above its floor.

    Parameters
    ----------
    position : (3,) float, world, metres
    bin_spec : BinSpec
    floor_tolerance_m : float, keyword-only, metres
        The point may lie this far below the floor's top (z = 0). The rule is one; the points its callers
        test differ, and so do their tolerances (each kept as it was, so that no outcome changes):
        the synthetic scene generator tests an object's *base position* with 0 (a body origin below the
        floor means the object fell out; its datasets were made with 0), the picking cell tests the
        centre of an object's *bounding box* with 5 mm (:data:`multicup.cell.picking.FLOOR_TOLERANCE_M`:
        solver penetration and a thin object lying on the floor may put that centre a few millimetres
        low).
    max_height_m : float or None, keyword-only, metres
        Also require ``z <= max_height_m`` (the cell's tote: at most 5 cm above its rim).
    """
    ix, iy, _ = bin_spec.inner_size_m
    cx, cy = bin_spec.center_xy_m
    x, y, z = position
    return (abs(x - cx) <= ix / 2 and abs(y - cy) <= iy / 2 and z >= -floor_tolerance_m
            and (max_height_m is None or z <= max_height_m))


def _static_box(client: SimClient, half_extents, position, rgba, quaternion_xyzw=(0.0, 0.0, 0.0, 1.0),
                friction: float | None = BIN_FRICTION) -> int:
    p, cid = client.p, client.id
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(half_extents), physicsClientId=cid)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=list(half_extents), rgbaColor=list(rgba), physicsClientId=cid)
    body = p.createMultiBody(0.0, col, vis, basePosition=list(position), baseOrientation=list(quaternion_xyzw),
                             physicsClientId=cid)
    if friction is not None:
        p.changeDynamics(body, -1, lateralFriction=friction, physicsClientId=cid)
    return body


def build_bin(client: SimClient, spec: BinSpec, *, ground: bool = True, rgba=BIN_RGBA,
              friction: float | None = BIN_FRICTION) -> tuple[tuple[int, ...], int | None]:
    """Add a container (floor + 4 walls, static boxes) and optionally a ground plane under it.

    The floor's top is at z = 0; the walls stand on the floor's rim from z = 0 to the wall height,
    leaning outwards by ``spec.wall_slant_deg`` (their inner faces pass through the floor's inner edges).

    Parameters
    ----------
    client : SimClient
    spec : BinSpec
    ground : bool, keyword-only
        Add a 6 x 6 m ground plane (10 cm thick) under the floor.
    rgba : (4,) float, keyword-only
    friction : float or None, keyword-only
        Lateral friction of the container's boxes; None keeps PyBullet's default (the cell's tote).

    Returns
    -------
    bin_body_ids : tuple of 5 int (floor, +x, -x, +y, -y walls)
    ground_body_id : int or None
    """
    ix, iy, h = spec.inner_size_m
    t, f = spec.wall_thickness_m, spec.floor_m
    cx, cy = spec.center_xy_m
    floor = _static_box(client, (ix / 2 + t, iy / 2 + t, f / 2), (cx + 0, cy + 0, -f / 2), rgba, friction=friction)
    walls = []
    a = math.radians(spec.wall_slant_deg)
    if a == 0.0:  # the original layout, kept so that the vertical-wall datasets render byte for byte as before
        for sx in (1, -1):
            walls.append(_static_box(client, (t / 2, iy / 2 + t, h / 2), (cx + sx * (ix / 2 + t / 2), cy + 0, h / 2),
                                     rgba, friction=friction))
        for sy in (1, -1):
            walls.append(_static_box(client, (ix / 2, t / 2, h / 2), (cx + 0, cy + sy * (iy / 2 + t / 2), h / 2),
                                     rgba, friction=friction))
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
                                     (cx + sx * (ix / 2 + off), cy + 0, zc), rgba, q, friction=friction))
        for sy in (1, -1):
            q = client.p.getQuaternionFromAxisAngle((1.0, 0.0, 0.0), -sy * a)
            walls.append(_static_box(client, (ix / 2 + grow + t, t / 2, half_len),
                                     (cx + 0, cy + sy * (iy / 2 + off), zc), rgba, q, friction=friction))
    ground_id = None
    if ground:
        ground_id = _static_box(client, (3.0, 3.0, 0.05), (cx + 0, cy + 0, -f - 0.05), GROUND_RGBA)
    return (floor, *walls), ground_id


def label_image(body_ids: np.ndarray, labels: Mapping[int, int]) -> np.ndarray:
    """Map a PyBullet body-id image to segmentation labels.

    Parameters
    ----------
    body_ids : (H, W) int, PyBullet body unique ids, -1 = nothing
    labels : mapping of body id -> label
        Bodies not in it (and nothing) get -1.

    Returns
    -------
    (H, W) int32

    Examples
    --------
    >>> label_image(np.array([[-1, 3], [5, 7]]), {3: 0, 5: 2}).tolist()
    [[-1, 0], [2, -1]]
    """
    body_ids = np.asarray(body_ids)
    lut = np.full(max(list(labels) + [int(body_ids.max(initial=-1))]) + 2, -1, dtype=np.int32)
    for body, label in labels.items():
        lut[body + 1] = label
    return lut[np.clip(body_ids, -1, None) + 1]


@dataclass(frozen=True)
class PlacedObject:
    """An object body in a live client: ``id`` (the segmentation label, >= 1), PyBullet body id, spec, and
    ``container``: 0 for the bin, k >= 1 for the k-th neighbouring tote of a scene with surroundings."""

    id: int
    body_id: int
    spec: ObjectSpec
    container: int = 0


@dataclass
class BinWorld:
    """A bin with objects in a live :class:`SimClient` (the state a synthetic scene is rendered from).

    Attributes
    ----------
    client : SimClient
    bin : BinSpec
    bin_body_ids : tuple of int
        Floor and the 4 walls (segmentation label 0).
    ground_body_id : int or None
        The ground plane around the bin (segmentation label -1, like nothing).
    objects : list of PlacedObject
        Objects in the bin (and, in a scene with surroundings, those of the neighbouring totes that are
        labelled as objects), labels 1..M.
    container_body_ids : tuple of int
        Other containers (neighbouring totes; segmentation label 0, like the bin).
    background_body_ids : tuple of int
        Static surroundings (a table, a far floor, clutter; label -1).
    background_objects : list of PlacedObject
        Object bodies labelled as background (-1): the neighbouring totes' contents with
        ``SurroundingsConfig.contents_label="background"``.
    """

    client: SimClient
    bin: BinSpec
    bin_body_ids: tuple[int, ...]
    ground_body_id: int | None
    objects: list[PlacedObject] = field(default_factory=list)
    container_body_ids: tuple[int, ...] = ()
    background_body_ids: tuple[int, ...] = ()
    background_objects: list[PlacedObject] = field(default_factory=list)

    def pose(self, obj: PlacedObject) -> tuple[np.ndarray, np.ndarray]:
        """World position (3,) metres and ``quaternion_xyzw`` (4,) of an object's base."""
        p = self.client.p
        pos, quat = p.getBasePositionAndOrientation(obj.body_id, physicsClientId=self.client.id)
        return np.asarray(pos, dtype=np.float64), np.asarray(quat, dtype=np.float64)

    def labels(self, body_ids: np.ndarray) -> np.ndarray:
        """Map a PyBullet body-id image (-1 = nothing) to segmentation labels (:func:`label_image`).

        Returns
        -------
        (H, W) int32: -1 = nothing or ground, 0 = bin, k = object with ``id`` k.
        """
        containers = {b: 0 for b in (*self.bin_body_ids, *self.container_body_ids)}
        return label_image(body_ids, containers | {o.body_id: o.id for o in self.objects})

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
                | ({"bevel_m": o.spec.bevel_m} if o.spec.bevel_m > 0 else {})
                | ({"container": o.container} if o.container else {})
            )
        return out

    def remove(self, obj: PlacedObject) -> None:
        """Take an object out of the simulation."""
        self.client.p.removeBody(obj.body_id, physicsClientId=self.client.id)
        self.objects.remove(obj)
