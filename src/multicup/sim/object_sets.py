"""Object sets of the picking cell (paper Table 2: boxes, fruits, daily necessities), as object specs.

The paper names the sets but not their objects; what it does say fixes their scale: the robot cleared
50 boxes, 50 fruits and 51 daily necessities from one bin, "in a cluttered scene", so the objects of a
set fit in a bin together. The procedural sets therefore come from catalogues of real products of
picking-cell size (our choice of typical dimensions, each draw jittered: cartons +-3 % per edge,
ellipsoidal fruits +-8 %, balls uniform in their diameter range):

``boxes``
    :data:`RETAIL_BOXES`, ten small retail cartons (tea, gelatin, pudding, soap, toothpaste, medicine,
    snack, sugar, cereal bars, cosmetics), 2.5-19 cm, 0.05-0.51 kg; the tea, gelatin, pudding and sugar
    sizes and masses are the YCB ones (Calli et al. 2015).
``fruits``
    :data:`FRUITS`, eight kinds at the diameters of common produce grades: apple 70-85 mm, orange
    65-80 mm, peach 60-75 mm, lime 50-60 mm (balls), lemon 75 x 58 mm, plum 55 x 50 x 48 mm,
    mandarin 65 x 65 x 50 mm, kiwi 70 x 52 x 50 mm (ellipsoids, +-8 %), density 830-1000 kg/m^3.
    They roll.
``daily``
    cans and bottles (cylinders of :func:`multicup.sim.object_specs.sample_cylinder`) 40 %, packages
    (:data:`RETAIL_BOXES`) 30 %, mugs 15 % (open shell with a handle), bowls 15 %.
``packed-boxes`` (ours, not the paper's)
    whole packed bins of the scene generator's packed layout (:func:`multicup.sim.packing.plan_packing`,
    boxes only: :data:`PACKED_BOXES_PACKING`): one to three SKUs of identical boxes per bin, flush in
    grids (gaps 0-3 mm, yaw jitter +-1 deg, chamfered edges), in one or two layers. Drawn a bin at a
    time with :func:`plan_packed_boxes`, never one object at a time.

An earlier version drew boxes with every edge uniform in 3-20 cm and fruits as balls of 5-10 cm and
ellipsoids of 6-12 cm (the families of :mod:`multicup.sim.object_specs`, which the affordance network is
trained on): 50 such boxes (about 77 l, the mean of 2000 draws) do not fit in a 48 l bin, so they came in waves of 17 and lay
apart, and random sizes rarely put two tops at one height. Those families are still used by the scene
generator. With ``objects_dir`` (e.g. the shared YCB/OCRTOC folder) the set's models are used instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from multicup.errors import InputError
from multicup.sim.object_specs import ObjectSpec, load_ycb_catalog, random_colour, random_friction, sample_object
from multicup.sim.packing import PackingConfig, PackingPlan, plan_packing
from multicup.sim.world import BinSpec


@dataclass(frozen=True)
class RetailBox:
    """A retail carton: ``size_m`` = (length, width, height) in metres, ``mass_kg`` full."""

    name: str
    size_m: tuple[float, float, float]
    mass_kg: float


@dataclass(frozen=True)
class FruitKind:
    """A fruit kind: a ball of diameter in ``diameter_m`` = (lo, hi) metres, or an ellipsoid of full
    axes ``axes_m`` (scaled by a factor uniform in 0.92-1.08); ``density`` in kg/m^3."""

    name: str
    shape: str  # "sphere" | "ellipsoid"
    diameter_m: tuple[float, float] | None
    axes_m: tuple[float, float, float] | None
    density: float


#: The ``boxes`` catalogue (also the packages of ``daily``).
RETAIL_BOXES: tuple[RetailBox, ...] = (
    RetailBox("tea", (0.154, 0.086, 0.069), 0.10),
    RetailBox("gelatin", (0.089, 0.073, 0.029), 0.097),
    RetailBox("pudding", (0.110, 0.089, 0.035), 0.187),
    RetailBox("soap", (0.095, 0.065, 0.035), 0.12),
    RetailBox("toothpaste", (0.190, 0.045, 0.040), 0.14),
    RetailBox("medicine", (0.100, 0.060, 0.025), 0.05),
    RetailBox("snack", (0.117, 0.095, 0.059), 0.30),
    RetailBox("sugar", (0.176, 0.092, 0.045), 0.514),
    RetailBox("cereal_bar", (0.130, 0.100, 0.045), 0.20),
    RetailBox("cosmetic", (0.080, 0.080, 0.050), 0.08),
)

#: The ``fruits`` catalogue.
FRUITS: tuple[FruitKind, ...] = (
    FruitKind("apple", "sphere", (0.070, 0.085), None, 830.0),
    FruitKind("orange", "sphere", (0.065, 0.080), None, 870.0),
    FruitKind("peach", "sphere", (0.060, 0.075), None, 900.0),
    FruitKind("lime", "sphere", (0.050, 0.060), None, 950.0),
    FruitKind("lemon", "ellipsoid", None, (0.075, 0.058, 0.058), 950.0),
    FruitKind("plum", "ellipsoid", None, (0.055, 0.050, 0.048), 950.0),
    FruitKind("mandarin", "ellipsoid", None, (0.065, 0.065, 0.050), 880.0),
    FruitKind("kiwi", "ellipsoid", None, (0.070, 0.052, 0.050), 1000.0),
)

#: Procedural mixes of each object set: (kind, weight).
PROCEDURAL_MIX = {
    "boxes": (("retail_box", 1.0),),
    "fruits": (("fruit", 1.0),),
    "daily": (("cylinder", 0.4), ("retail_box", 0.3), ("mug", 0.15), ("bowl", 0.15)),
}
#: Object sets whose bins are filled by placing a packing plan (:func:`plan_packed_boxes`), not by drops.
PACKED_SETS = ("packed-boxes",)
#: The packed layout of ``packed-boxes``: the scene generator's boxes (its defaults), never fruit.
PACKED_BOXES_PACKING = PackingConfig(fruit_probability=0.0)
# YCB/OCRTOC models of the shared ycb folder by set (daily: every model that is not a fruit).
_YCB_BOXES = ("cracker_box", "sugar_box", "pudding_box", "gelatin_box", "lipton_tea", "orion_pie", "soap", "toothpaste_1")
_YCB_FRUIT_WORDS = ("apple", "banana", "lemon", "orange", "peach", "pear", "plum", "strawberry")


def retail_box_spec(rng: np.random.Generator) -> ObjectSpec:
    """One carton of :data:`RETAIL_BOXES` (uniform), each edge jittered by +-3 % (mass with the volume)."""
    item = RETAIL_BOXES[int(rng.integers(len(RETAIL_BOXES)))]
    jitter = rng.uniform(0.97, 1.03, 3)
    size = tuple(float(s * f) for s, f in zip(item.size_m, jitter, strict=True))
    return ObjectSpec(
        family="box", name=item.name, shape="box", size_m=size, mass_kg=float(item.mass_kg * np.prod(jitter)),
        bounding_radius_m=float(np.linalg.norm(size) / 2), friction=random_friction(rng),
        rgba=random_colour(rng), mass_source="estimate",
    )


def fruit_spec(rng: np.random.Generator) -> ObjectSpec:
    """One fruit of :data:`FRUITS` (uniform kind); mass = ellipsoid volume x the kind's density."""
    kind = FRUITS[int(rng.integers(len(FRUITS)))]
    if kind.shape == "sphere":
        d = float(rng.uniform(*kind.diameter_m))
        size = (d, d, d)
    else:
        f = float(rng.uniform(0.92, 1.08))
        size = tuple(float(a * f) for a in kind.axes_m)
    mass = math.pi / 6.0 * float(np.prod(size)) * kind.density
    return ObjectSpec(
        family=kind.shape, name=kind.name, shape=kind.shape, size_m=size, mass_kg=float(mass),
        bounding_radius_m=float(max(size) / 2), friction=random_friction(rng), rgba=random_colour(rng),
        mass_source="estimate",
    )


def vessel_spec(kind: str, rng: np.random.Generator) -> ObjectSpec:
    """A procedural mug (with handle) or bowl: an open shell of boxes on a disc
    (:func:`multicup.sim.bodies.vessel_parts`)."""
    if kind == "mug":
        d, h, mass = rng.uniform(0.075, 0.09), rng.uniform(0.08, 0.105), rng.uniform(0.25, 0.38)
        size = (d + 0.025, d, h)
    else:
        d, h, mass = rng.uniform(0.12, 0.17), rng.uniform(0.05, 0.075), rng.uniform(0.15, 0.35)
        size = (d, d, h)
    rgba = tuple(float(c) for c in rng.uniform(0.2, 0.95, 3)) + (1.0,)
    return ObjectSpec(
        family=kind, name=kind, shape=kind, size_m=tuple(float(s) for s in size), mass_kg=float(mass),
        bounding_radius_m=float(math.hypot(max(size[:2]) / 2, h / 2)), friction=random_friction(rng),
        rgba=rgba, mass_source="estimate",
    )


def sample_set_object(objects: str, rng: np.random.Generator, catalog: Sequence = (), *,
                      max_mass_kg: float | None = None, max_draws: int = 200):
    """Draw one object of an object set (an :class:`multicup.sim.object_specs.ObjectSpec`).

    Procedural by default (:data:`PROCEDURAL_MIX`); with a ``catalog`` (YCB models of the set,
    :func:`set_catalog`) one of its models, uniformly. With ``max_mass_kg`` heavier draws are drawn
    again (from the same generator).
    """
    if objects in PACKED_SETS:
        raise InputError(f"objects {objects!r} come a packed bin at a time: use plan_packed_boxes")
    if objects not in PROCEDURAL_MIX:
        raise InputError(f"objects must be one of {', '.join(PROCEDURAL_MIX)}, got {objects!r}")
    for _ in range(max_draws):
        spec = _draw_set_object(objects, rng, catalog)
        if max_mass_kg is None or spec.mass_kg <= max_mass_kg:
            return spec
    raise InputError(f"no {objects!r} object of at most {max_mass_kg:.3f} kg in {max_draws} draws")


def _draw_set_object(objects: str, rng: np.random.Generator, catalog: Sequence):
    if catalog:
        return sample_object("ycb", rng, catalog=catalog)
    kinds, weights = zip(*PROCEDURAL_MIX[objects], strict=True)
    kind = kinds[int(rng.choice(len(kinds), p=np.asarray(weights) / sum(weights)))]
    if kind in ("mug", "bowl"):
        return vessel_spec(kind, rng)
    if kind == "retail_box":
        return retail_box_spec(rng)
    if kind == "fruit":
        return fruit_spec(rng)
    return sample_object(kind, rng)


def plan_packed_boxes(rng: np.random.Generator, bin_spec: BinSpec, *, max_mass_kg: float | None = None,
                      max_draws: int = 100) -> PackingPlan:
    """One packed bin of the ``packed-boxes`` set: :func:`multicup.sim.packing.plan_packing` with
    :data:`PACKED_BOXES_PACKING` (boxes only).

    Parameters
    ----------
    rng : np.random.Generator
    bin_spec : BinSpec
        The bin to pack (its floor top at z = 0).
    max_mass_kg : float or None, keyword-only
        A plan with a box heavier than this (kilograms) is drawn again, whole, from the same generator
        (a packed layout has no gap to leave where a box was dropped). About 1 in 1000 default plans has
        a box over the 0.96 kg of the bundled grippers' ``auto`` limit (the largest SKU, 20 x 14 x 12 cm
        at 400 kg/m^3, is 1.34 kg).
    max_draws : int, keyword-only
        Plans drawn before giving up.

    Returns
    -------
    PackingPlan
        ``specs``, ``positions (M, 3)`` world metres (box centres, 0.5 mm above their support),
        ``quaternions_xyzw (M, 4)``, ``params``; in placement order (each strip's lower layer, then its
        upper one), so any prefix of the plan keeps every upper box on a lower one.

    Examples
    --------
    >>> plan = plan_packed_boxes(np.random.default_rng(0), BinSpec(), max_mass_kg=0.96)
    >>> plan.params["kind"], max(s.mass_kg for s in plan.specs) <= 0.96
    ('boxes', True)
    """
    if max_mass_kg is not None and not max_mass_kg > 0:
        raise InputError(f"max_mass_kg must be > 0 or None, got {max_mass_kg!r}")
    if max_draws < 1:
        raise InputError(f"max_draws must be >= 1, got {max_draws!r}")
    for _ in range(max_draws):
        plan = plan_packing(rng, bin_spec, PACKED_BOXES_PACKING)
        if max_mass_kg is None or max(s.mass_kg for s in plan.specs) <= max_mass_kg:
            return plan
    raise InputError(f"no packed bin with every box at most {max_mass_kg:.3f} kg in {max_draws} draws "
                     "(raise max_object_mass_kg)")


def set_catalog(objects: str, objects_dir: Path | None) -> tuple:
    """The models of ``objects_dir`` that belong to an object set (empty without a folder)."""
    if objects_dir is None:
        return ()
    if objects in PACKED_SETS:
        raise InputError(f"the {objects!r} set is procedural: objects_dir does not apply, got {objects_dir}")
    models = load_ycb_catalog(objects_dir)
    is_fruit = lambda n: any(w in n for w in _YCB_FRUIT_WORDS)  # noqa: E731
    if objects == "boxes":
        chosen = [m for m in models if m.name in _YCB_BOXES or "box" in m.name]
    elif objects == "fruits":
        chosen = [m for m in models if is_fruit(m.name)]
    else:
        chosen = [m for m in models if not is_fruit(m.name)]
    if not chosen:
        raise InputError(f"objects folder {objects_dir} has no models for the {objects!r} set")
    return tuple(chosen)
