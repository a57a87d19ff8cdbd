"""Object families for synthetic bin scenes, with realistic sizes and masses.

Each family draws an :class:`ObjectSpec` (shape, size, mass, friction, colour) from a passed
``np.random.Generator``. Masses of the primitives come from a sampled density times the shape's volume;
YCB models get their published mass where we know it, otherwise an estimate from their size.
This module does not import PyBullet: :mod:`multicup.sim.bodies` turns specs into bodies.

Families
--------
``box``
    Retail cuboids, each edge uniform in 3-20 cm, density 150-400 kg/m^3 (cardboard with content).
``sphere``
    Fruit-like balls, diameter 5-10 cm, density 850-950 kg/m^3.
``ellipsoid``
    Fruit-like (lemon, potato, mango): full axes a in 6-12 cm, b and c in 4-8 cm (never longer than a),
    density 850-1050 kg/m^3. Rendered and collided as a scaled unit-sphere mesh (its convex hull is the
    ellipsoid itself, so collision and rendering agree), see :func:`unit_sphere_mesh`.
``cylinder``
    Cans and bottles, diameter 6-8 cm, height 8-20 cm, density 400-1000 kg/m^3 (full can ~900, a
    half-empty bottle ~400).
``ycb``
    The models of an objects folder (one sub-folder per object with ``model.urdf``), see
    :func:`load_ycb_catalog`.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from multicup.errors import InputError

PRIMITIVE_FAMILIES = ("box", "sphere", "ellipsoid", "cylinder")
ALL_FAMILIES = PRIMITIVE_FAMILIES + ("ycb",)

# Friction of cardboard, plastic and fruit skin on plastic totes: roughly 0.3-0.8.
FRICTION_RANGE = (0.4, 0.8)

# Masses of the YCB objects (kg) from the YCB object-set paper's table (Calli et al., "The YCB Object and
# Model Set", 2015). The cracker box, sugar box, mustard and apple values are also quoted in the data
# folder's README; the others were taken from the published table, not re-checked here.
YCB_MASSES_KG = {
    "cracker_box": 0.411,
    "sugar_box": 0.514,
    "mustard_bottle": 0.603,
    "pudding_box": 0.187,
    "gelatin_box": 0.097,
    "plastic_banana": 0.066,
    "plastic_strawberry": 0.018,
    "plastic_apple": 0.068,
    "plastic_lemon": 0.029,
    "plastic_peach": 0.033,
    "plastic_pear": 0.049,
    "plastic_orange": 0.047,
    "plastic_plum": 0.025,
    "pitcher": 0.178,
    "bleach_cleanser": 1.131,
    "bowl": 0.147,
    "mug": 0.118,
    "power_drill": 0.895,
    "scissors": 0.082,
}

# Our estimates (kg) for the OCRTOC objects of the ycb data folder, from their size and what they are.
ESTIMATED_MASSES_KG = {
    "conditioner": 0.30,  # 6.6 x 3.9 x 16.2 cm bottle, ~250 ml
    "glue_1": 0.08,  # glue bottle, 2.9 x 6.1 x 12.1 cm
    "lipton_tea": 0.10,  # box of tea bags, 15.4 x 6.9 x 8.6 cm
    "orion_pie": 0.30,  # box of chocolate pies, 11.7 x 5.9 x 9.5 cm
    "potato_chip_1": 0.20,  # chips can, 7.1 x 20.9 cm
    "remote_controller_1": 0.12,  # with batteries
    "repellent": 0.25,  # spray can, 21.4 cm
    "shampoo": 0.35,  # 4.2 x 16.9 x 6.3 cm bottle
    "soap": 0.12,  # soap bar in its box
    "toothpaste_1": 0.14,  # toothpaste in its box
}

# Unknown models: mass = bounding-box volume x this density, clipped to the range below. Household
# objects fill about half their box with water-like content: ~300 kg/m^3 of bounding volume.
UNKNOWN_BULK_DENSITY = 300.0
UNKNOWN_MASS_RANGE_KG = (0.02, 1.5)


@dataclass(frozen=True)
class ObjectSpec:
    """One object to drop into the bin.

    Parameters
    ----------
    family : str
        ``box``, ``sphere``, ``ellipsoid``, ``cylinder`` or ``ycb`` (the cell's sets add ``mug``, ``bowl``).
    name : str
        The family for primitives, the model folder name for ``ycb``.
    shape : str
        How :mod:`multicup.sim.bodies` builds it: ``box``, ``sphere``, ``ellipsoid``, ``cylinder``, ``urdf``,
        or the vessels ``mug`` and ``bowl`` of the picking cell's sets (:mod:`multicup.sim.object_sets`).
    size_m : (3,) tuple of float, metres
        Full extents along the body's own x, y, z axes (cylinders: ``(d, d, h)`` with the axis along z;
        ``ycb``: the collision mesh's bounding box).
    mass_kg : float
    bounding_radius_m : float
        Radius of a sphere about the body origin that contains the object (for drop placement).
    friction : float
        Lateral friction coefficient.
    rgba : (4,) tuple of float
        Colour (only matters for RGB, which is not stored).
    urdf_path : str or None
        ``model.urdf`` of a ``ycb`` object.
    mass_source : str
        ``density`` (sampled density x volume), ``ycb`` (published mass) or ``estimate``.
    bevel_m : float, metres
        ``box`` only: the top and bottom edges are chamfered by this much (:func:`bevelled_box_mesh`),
        as the rounded edges of real cartons and packs are; 0 = a sharp cuboid. The mass stays the
        cuboid's.
    """

    family: str
    name: str
    shape: str
    size_m: tuple[float, float, float]
    mass_kg: float
    bounding_radius_m: float
    friction: float
    rgba: tuple[float, float, float, float]
    urdf_path: str | None = None
    mass_source: str = "density"
    bevel_m: float = 0.0


@dataclass(frozen=True)
class YcbModel:
    """One model of an objects folder.

    Parameters
    ----------
    name : str
        Folder name.
    urdf_path : Path
        Its ``model.urdf``.
    size_m : (3,) tuple of float, metres
        Bounding box of the collision mesh in the model frame.
    bounding_radius_m : float
        Largest distance of a collision vertex from the model origin.
    mass_kg : float
    mass_source : str
        ``ycb`` or ``estimate``.
    """

    name: str
    urdf_path: Path
    size_m: tuple[float, float, float]
    bounding_radius_m: float
    mass_kg: float
    mass_source: str


def random_colour(rng: np.random.Generator) -> tuple[float, float, float, float]:
    """An opaque RGBA colour, each channel uniform in 0.15-0.95 (three draws from ``rng``)."""
    r, g, b = (float(c) for c in rng.uniform(0.15, 0.95, size=3))
    return (r, g, b, 1.0)


def random_friction(rng: np.random.Generator) -> float:
    """A lateral friction coefficient uniform in :data:`FRICTION_RANGE` (one draw from ``rng``)."""
    return float(rng.uniform(*FRICTION_RANGE))


def sample_box(rng: np.random.Generator) -> ObjectSpec:
    """A retail box: edges uniform in 3-20 cm, density 150-400 kg/m^3."""
    size = rng.uniform(0.03, 0.20, size=3)
    density = rng.uniform(150.0, 400.0)
    mass = max(float(np.prod(size) * density), 0.01)
    return ObjectSpec(
        family="box", name="box", shape="box", size_m=tuple(float(s) for s in size), mass_kg=mass,
        bounding_radius_m=float(np.linalg.norm(size) / 2), friction=random_friction(rng), rgba=random_colour(rng),
    )


def sample_sphere(rng: np.random.Generator) -> ObjectSpec:
    """A fruit-like ball: diameter 5-10 cm, density 850-950 kg/m^3."""
    d = float(rng.uniform(0.05, 0.10))
    density = rng.uniform(850.0, 950.0)
    mass = float(math.pi / 6 * d**3 * density)
    return ObjectSpec(
        family="sphere", name="sphere", shape="sphere", size_m=(d, d, d), mass_kg=mass,
        bounding_radius_m=d / 2, friction=random_friction(rng), rgba=random_colour(rng),
    )


def sample_ellipsoid(rng: np.random.Generator) -> ObjectSpec:
    """A fruit-like ellipsoid: long axis 6-12 cm, the other two 4-8 cm (at most the long one)."""
    a = float(rng.uniform(0.06, 0.12))
    b, c = (float(min(x, a)) for x in rng.uniform(0.04, 0.08, size=2))
    density = rng.uniform(850.0, 1050.0)
    mass = float(math.pi / 6 * a * b * c * density)
    return ObjectSpec(
        family="ellipsoid", name="ellipsoid", shape="ellipsoid", size_m=(a, b, c), mass_kg=mass,
        bounding_radius_m=a / 2, friction=random_friction(rng), rgba=random_colour(rng),
    )


def sample_cylinder(rng: np.random.Generator) -> ObjectSpec:
    """A can or bottle: diameter 6-8 cm, height 8-20 cm, density 400-1000 kg/m^3."""
    d = float(rng.uniform(0.06, 0.08))
    h = float(rng.uniform(0.08, 0.20))
    density = rng.uniform(400.0, 1000.0)
    mass = float(math.pi / 4 * d**2 * h * density)
    return ObjectSpec(
        family="cylinder", name="cylinder", shape="cylinder", size_m=(d, d, h), mass_kg=mass,
        bounding_radius_m=float(math.hypot(d, h) / 2), friction=random_friction(rng), rgba=random_colour(rng),
    )


def sample_ycb(rng: np.random.Generator, catalog: Sequence[YcbModel]) -> ObjectSpec:
    """A model drawn uniformly from ``catalog`` (see :func:`load_ycb_catalog`)."""
    if not catalog:
        raise InputError("the ycb family needs an objects folder with at least one model (objects_dir)")
    model = catalog[int(rng.integers(len(catalog)))]
    return ObjectSpec(
        family="ycb", name=model.name, shape="urdf", size_m=model.size_m, mass_kg=model.mass_kg,
        bounding_radius_m=model.bounding_radius_m, friction=random_friction(rng), rgba=(1.0, 1.0, 1.0, 1.0),
        urdf_path=str(model.urdf_path), mass_source=model.mass_source,
    )


_PRIMITIVE_SAMPLERS: dict[str, Callable[[np.random.Generator], ObjectSpec]] = {
    "box": sample_box,
    "sphere": sample_sphere,
    "ellipsoid": sample_ellipsoid,
    "cylinder": sample_cylinder,
}


def sample_object(family: str, rng: np.random.Generator, *, catalog: Sequence[YcbModel] = ()) -> ObjectSpec:
    """Draw one object of ``family``.

    Parameters
    ----------
    family : str
        One of :data:`ALL_FAMILIES`.
    rng : np.random.Generator
    catalog : sequence of YcbModel, keyword-only
        The models for the ``ycb`` family.

    Examples
    --------
    >>> spec = sample_object("sphere", np.random.default_rng(0))
    >>> 0.05 <= spec.size_m[0] <= 0.10
    True
    """
    if family == "ycb":
        return sample_ycb(rng, catalog)
    try:
        sampler = _PRIMITIVE_SAMPLERS[family]
    except KeyError:
        raise InputError(f"unknown object family {family!r}; choose from {', '.join(ALL_FAMILIES)}") from None
    return sampler(rng)


def unit_sphere_mesh(n_lat: int = 12, n_lon: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """A UV sphere of radius 1 (scale it per axis to get an ellipsoid).

    With 24 segments the largest gap between the mesh and a 4 cm-radius sphere is 0.34 mm.

    Returns
    -------
    vertices : (V, 3) float64, unit radius
    indices : (F * 3,) int32, counter-clockwise triangles seen from outside
    """
    verts = [(0.0, 0.0, 1.0)]
    for i in range(1, n_lat):
        theta = math.pi * i / n_lat
        for j in range(n_lon):
            phi = 2 * math.pi * j / n_lon
            verts.append((math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), math.cos(theta)))
    verts.append((0.0, 0.0, -1.0))
    last = len(verts) - 1
    idx: list[int] = []
    for j in range(n_lon):
        idx += [0, 1 + j, 1 + (j + 1) % n_lon]
    for i in range(n_lat - 2):
        for j in range(n_lon):
            a = 1 + i * n_lon + j
            b = 1 + i * n_lon + (j + 1) % n_lon
            idx += [a, a + n_lon, b, b, a + n_lon, b + n_lon]
    ring = 1 + (n_lat - 2) * n_lon
    for j in range(n_lon):
        idx += [last, ring + (j + 1) % n_lon, ring + j]
    return np.array(verts, dtype=np.float64), np.array(idx, dtype=np.int32)


def bevelled_box_mesh(size_m: tuple[float, float, float], bevel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """A cuboid centred on its origin whose four top and four bottom edges are chamfered at 45 deg.

    Two flush boxes of this shape meet in a V-groove ``bevel_m`` deep and ``2 bevel_m`` wide, which a
    depth camera can see (sharp cuboids meet without any trace in the depth).

    Parameters
    ----------
    size_m : (3,) float, metres, full extents x, y, z
    bevel_m : float, metres, > 0 and less than half of every extent

    Returns
    -------
    vertices : (16, 3) float64 ; indices : (F * 3,) int32, counter-clockwise triangles seen from outside

    Examples
    --------
    >>> v, f = bevelled_box_mesh((0.06, 0.04, 0.03), 0.002)
    >>> v.shape, len(f) // 3, float(v[:, 2].max()), round(float(np.abs(v[v[:, 2] == v[:, 2].max(), 0]).max()), 6)
    ((16, 3), 28, 0.015, 0.028)
    """
    from scipy.spatial import ConvexHull

    hx, hy, hz = (float(s) / 2 for s in size_m)
    b = float(bevel_m)
    if not (0 < b < min(hx, hy, hz)):
        raise InputError(f"bevel_m must be > 0 and below half of every box extent {tuple(size_m)}, got {bevel_m}")
    rings = [(hx - b, hy - b, hz), (hx, hy, hz - b), (hx, hy, -hz + b), (hx - b, hy - b, -hz)]
    verts = np.array([(sx * x, sy * y, z) for x, y, z in rings for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))])
    tri = ConvexHull(verts).simplices.copy()
    # orient every triangle outwards (counter-clockwise seen from outside)
    a, bb, c = verts[tri[:, 0]], verts[tri[:, 1]], verts[tri[:, 2]]
    flip = np.einsum("ij,ij->i", np.cross(bb - a, c - a), (a + bb + c) / 3) < 0
    tri[flip] = tri[flip][:, ::-1]
    return verts, tri.ravel().astype(np.int32)


def mesh_to_obj(vertices: np.ndarray, indices: np.ndarray) -> str:
    """Wavefront OBJ text of a triangle mesh: vertices (V, 3) float, indices (F * 3,) int (0-based)."""
    lines = [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in np.asarray(vertices, dtype=np.float64)]
    tri = np.asarray(indices, dtype=np.int64).reshape(-1, 3) + 1
    lines += [f"f {a} {b} {c}" for a, b, c in tri]
    return "\n".join(lines) + "\n"


def _obj_vertices(path: Path) -> np.ndarray:
    rows = []
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            if line.startswith("v "):
                rows.append(line.split()[1:4])
    if not rows:
        raise InputError(f"mesh has no vertices: {path}")
    return np.asarray(rows, dtype=np.float64)


def _collision_vertices(urdf: Path) -> np.ndarray:
    """Vertices (P, 3) of the first collision mesh of a one-link URDF, scaled, in the link frame."""
    try:
        root = ET.parse(urdf).getroot()
    except (ET.ParseError, OSError) as exc:
        raise InputError(f"cannot read URDF {urdf}: {exc}") from None
    mesh = root.find(".//collision/geometry/mesh")
    if mesh is None or not mesh.get("filename"):
        raise InputError(f"URDF has no collision mesh: {urdf}")
    scale = np.array([float(s) for s in (mesh.get("scale") or "1 1 1").split()], dtype=np.float64)
    mesh_path = urdf.parent / mesh.get("filename")
    if not mesh_path.is_file():
        raise InputError(f"collision mesh named in {urdf} not found: {mesh_path}")
    try:
        return _obj_vertices(mesh_path) * scale
    except ValueError as exc:
        raise InputError(f"cannot parse mesh {mesh_path}: {exc}") from None


def load_ycb_catalog(objects_dir: str | Path) -> tuple[YcbModel, ...]:
    """Index an objects folder: every sub-folder with a ``model.urdf`` is one model, sorted by name.

    Sizes are read from the collision meshes (Wavefront OBJ); masses from :data:`YCB_MASSES_KG`, then
    :data:`ESTIMATED_MASSES_KG`, else bounding volume x :data:`UNKNOWN_BULK_DENSITY`.

    Parameters
    ----------
    objects_dir : path
        For example the ``ycb`` data folder (28 YCB/OCRTOC models).

    Returns
    -------
    tuple of YcbModel, sorted by name (so a seed picks the same models on every machine).

    Raises
    ------
    InputError
        If the folder is missing, holds no ``*/model.urdf``, or a model's collision mesh cannot be read.
    """
    root = Path(objects_dir)
    if not root.is_dir():
        raise InputError(f"objects folder not found: {root}")
    urdfs = sorted(p for p in root.glob("*/model.urdf") if p.is_file())
    if not urdfs:
        raise InputError(f"objects folder {root} has no sub-folders with a model.urdf")
    models = []
    for urdf in urdfs:
        name = urdf.parent.name
        verts = _collision_vertices(urdf)
        size = verts.max(axis=0) - verts.min(axis=0)
        radius = float(np.linalg.norm(verts, axis=1).max())
        if name in YCB_MASSES_KG:
            mass, source = YCB_MASSES_KG[name], "ycb"
        elif name in ESTIMATED_MASSES_KG:
            mass, source = ESTIMATED_MASSES_KG[name], "estimate"
        else:
            mass = float(np.clip(np.prod(size) * UNKNOWN_BULK_DENSITY, *UNKNOWN_MASS_RANGE_KG))
            source = "estimate"
        models.append(
            YcbModel(name, urdf.resolve(), tuple(float(s) for s in size), radius, float(mass), source)
        )
    return tuple(models)
