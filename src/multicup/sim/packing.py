"""Packed tote layouts: box SKUs flush in rows and grids, touching layers of fruit-like shapes.

:func:`plan_packing` arranges objects in a bin and returns their start poses (a :class:`PackingPlan`);
:func:`multicup.sim.scene_gen.build_world` creates the bodies and settles them. This module is pure (no
PyBullet): everything random comes from a passed ``np.random.Generator``.

An arrangement is a few *strips* side by side along the bin's x axis, one per variety (a box SKU, or a
fruit of one kind and size). A strip holds columns of objects; a column runs along y:

* ``grid`` (boxes): columns ``fx + gap`` apart, objects ``fy + gap`` apart in a column; each column is
  shifted along y with probability ``shift_probability`` (by up to half an object, or the free space),
  so some rows are staggered.
* ``hex`` (fruit): the hexagonal packing of equal circles, scaled to the object's footprint (an affine
  map keeps ellipses of one orientation touching): columns ``(fx + gap) sqrt(3) / 2`` apart, every other
  one offset by half a pitch.

``fx, fy`` is the footprint's axis-aligned extent at the largest yaw jitter, so no two objects overlap
at their start poses; the face-to-face gap is ``gap`` plus what the jitter and the per-object size
spread of the fruit leave (0-3 mm). Boxes of a strip may get a second layer over some of its columns
(a height step where it ends); fruit lies in one layer.

Frames: world z up, the floor's top at z = 0; positions in metres, orientations ``quaternion_xyzw``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from multicup.sim.object_specs import ObjectSpec, random_colour, random_friction
from multicup.sim.world import BinSpec

Range = tuple[float, float]
#: Clearance kept between an arrangement and the bin's inner walls, metres.
WALL_CLEARANCE_M = 0.002
#: Start height of a body's bottom above its support, metres (it drops onto it while settling).
DROP_CLEARANCE_M = 0.0005


class PackingConfig(BaseModel):
    """How to randomise a packed tote (frozen; unknown keys are errors). Distances in metres.

    Ranges are ``(low, high)``, drawn uniformly (box edges: uniformly in log); integer ranges are
    inclusive. ``fruit_probability``: share of fruit totes (else boxes); ``box_skus``: SKUs per tote
    (strips side by side along x); ``gap_range_m``: the drawn gap between boxes (one per tote);
    ``yaw_jitter_deg``: largest yaw of a box (uniform in +-); ``shift_probability``: per column, shifted
    along y by up to half a box; ``two_layer_probability``: per box strip, a second layer over its
    first 1..n columns (where two boxes fit under the rim); ``fill_range``: share of the last strip's
    columns that are filled (a partly picked tote); ``box_bevel_range_m``: per SKU, the chamfer of
    its boxes' top and bottom edges (``ObjectSpec.bevel_m``: real cartons have rounded edges, and flush
    sharp cuboids would meet without any trace in the depth); ``fruit_size_spread``: each fruit is its variety's size
    times a factor in ``[1 - spread, 1]``.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    fruit_probability: float = Field(0.3, ge=0, le=1)
    box_skus: tuple[int, int] = (1, 3)
    box_length_range_m: Range = (0.05, 0.20)
    box_width_range_m: Range = (0.04, 0.14)
    box_height_range_m: Range = (0.03, 0.12)
    box_density_range: Range = (150.0, 400.0)
    box_bevel_range_m: Range = (0.0015, 0.004)
    gap_range_m: Range = (0.0, 0.003)
    yaw_jitter_deg: float = Field(1.0, ge=0, le=5)
    shift_probability: float = Field(0.3, ge=0, le=1)
    two_layer_probability: float = Field(0.4, ge=0, le=1)
    fill_range: Range = (0.6, 1.0)
    fruit_varieties: tuple[int, int] = (1, 2)
    fruit_ellipsoid_probability: float = Field(0.5, ge=0, le=1)
    sphere_diameter_range_m: Range = (0.06, 0.09)
    ellipsoid_axes_ranges_m: tuple[Range, Range, Range] = ((0.07, 0.11), (0.05, 0.07), (0.04, 0.06))
    fruit_size_spread: float = Field(0.03, ge=0, le=0.2)
    fruit_density_range: Range = (850.0, 1050.0)
    fruit_gap_range_m: Range = (0.0, 0.001)

    @model_validator(mode="after")
    def _check(self) -> "PackingConfig":
        for name in ("box_skus", "fruit_varieties"):
            lo, hi = getattr(self, name)
            if not 1 <= lo <= hi <= 6:
                raise ValueError(f"{name} must be (min, max) with 1 <= min <= max <= 6, got {(lo, hi)}")
        ranges = ["box_length_range_m", "box_width_range_m", "box_height_range_m", "box_density_range", "box_bevel_range_m",
                  "gap_range_m", "fill_range", "sphere_diameter_range_m", "fruit_density_range", "fruit_gap_range_m"]
        for name in ranges:
            a, b = getattr(self, name)
            if not 0 <= a <= b:
                raise ValueError(f"{name} must be (low, high) with 0 <= low <= high, got {(a, b)}")
        if self.fill_range[1] > 1 or self.fill_range[0] <= 0:
            raise ValueError(f"fill_range must lie in (0, 1], got {self.fill_range}")
        if min(self.box_length_range_m[0], self.box_width_range_m[0], self.box_height_range_m[0],
               self.sphere_diameter_range_m[0]) < 0.02:
            raise ValueError("box and fruit sizes must be >= 0.02 m")
        return self


@dataclass(frozen=True)
class PackingPlan:
    """Start poses of a packed arrangement.

    Attributes
    ----------
    specs : list of ObjectSpec, one per object (in placement order: the segmentation labels 1..M)
    positions : (M, 3) float64, world, metres
    quaternions_xyzw : (M, 4) float64
    params : dict
        JSON-ready record of what was drawn (the scene file's ``packing``).
    """

    specs: list[ObjectSpec]
    positions: np.ndarray
    quaternions_xyzw: np.ndarray
    params: dict[str, Any]


@dataclass(frozen=True)
class _Variety:
    """One SKU or fruit kind: a template spec, its footprint at the largest jitter, and a pattern."""

    family: str
    size_m: tuple[float, float, float]  # body axes; the body's x lies along world x (yaw 0)
    density: float
    pattern: Literal["grid", "hex"]
    yaw_jitter_rad: float
    spread: float = 0.0  # fruit: each object is scaled by a factor in [1 - spread, 1]
    bevel_m: float = 0.0  # boxes: the chamfer of the top and bottom edges (ObjectSpec.bevel_m)

    @property
    def footprint(self) -> tuple[float, float]:
        """Axis-aligned x, y extent of the object at the largest yaw jitter, metres."""
        sx, sy = self.size_m[0], self.size_m[1]
        t = self.yaw_jitter_rad
        return sx * math.cos(t) + sy * math.sin(t), sy * math.cos(t) + sx * math.sin(t)

    def pitch(self, gap: float) -> tuple[float, float]:
        """Centre spacing (between columns along x, within a column along y), metres."""
        fx, fy = self.footprint
        if self.pattern == "hex":
            return (fx + gap) * math.sqrt(3) / 2, fy + gap
        return fx + gap, fy + gap

    def strip_width(self, n_columns: int, gap: float) -> float:
        return (n_columns - 1) * self.pitch(gap)[0] + self.footprint[0]


def _yaw_quaternion(yaw: float) -> list[float]:
    return [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]


def _spec(v: _Variety, size: tuple[float, float, float], rng: np.random.Generator) -> ObjectSpec:
    if v.family == "box":
        volume = size[0] * size[1] * size[2]
        shape = "box"
    else:
        volume = math.pi / 6 * size[0] * size[1] * size[2]
        shape = v.family
    return ObjectSpec(
        family=v.family, name=v.family, shape=shape, size_m=size, mass_kg=max(volume * v.density, 0.01),
        bounding_radius_m=float(np.linalg.norm(size) / 2) if shape == "box" else max(size) / 2,
        friction=random_friction(rng), rgba=random_colour(rng), bevel_m=v.bevel_m if shape == "box" else 0.0,
    )


def _log_uniform(rng: np.random.Generator, bounds: Range) -> float:
    """One draw, uniform in log between ``bounds`` (so small SKUs, many per tote, are as common as big ones)."""
    return float(np.exp(rng.uniform(math.log(bounds[0]), math.log(bounds[1]))))


def _box_varieties(rng: np.random.Generator, cfg: PackingConfig, wall_h: float) -> list[_Variety]:
    n = int(rng.integers(cfg.box_skus[0], cfg.box_skus[1] + 1))
    out = []
    for _ in range(n):
        length, width, height = (_log_uniform(rng, r) for r in (
            cfg.box_length_range_m, cfg.box_width_range_m, cfg.box_height_range_m))
        length, width = max(length, width), min(length, width)  # (a clip would make many SKUs square)
        height = min(height, wall_h)
        along_x = bool(rng.random() < 0.5)
        size = (length, width, height) if along_x else (width, length, height)
        # the chamfer from a child generator, so the layout draws are those without it
        bevel = float(rng.spawn(1)[0].uniform(*cfg.box_bevel_range_m))
        bevel = min(bevel, 0.45 * min(size))
        out.append(_Variety("box", size, float(rng.uniform(*cfg.box_density_range)), "grid",
                            math.radians(cfg.yaw_jitter_deg), bevel_m=bevel))
    return out


def _fruit_varieties(rng: np.random.Generator, cfg: PackingConfig) -> list[_Variety]:
    n = int(rng.integers(cfg.fruit_varieties[0], cfg.fruit_varieties[1] + 1))
    out = []
    for _ in range(n):
        if rng.random() < cfg.fruit_ellipsoid_probability:
            a, b, c = (float(rng.uniform(*r)) for r in cfg.ellipsoid_axes_ranges_m)
            b, c = min(b, a), min(c, b, a)
            # lying flat (shortest axis up), the long axis along x or y; no yaw jitter (see the module doc)
            size = (a, b, c) if rng.random() < 0.5 else (b, a, c)
            family = "ellipsoid"
        else:
            d = float(rng.uniform(*cfg.sphere_diameter_range_m))
            size, family = (d, d, d), "sphere"
        out.append(_Variety(family, size, float(rng.uniform(*cfg.fruit_density_range)), "hex", 0.0,
                            cfg.fruit_size_spread))
    return out


def _rectangle(size_m, yaw: float) -> np.ndarray:
    """Corners (4, 2) of a footprint ``size_m[0] x size_m[1]`` turned by ``yaw`` about its centre."""
    hx, hy = size_m[0] / 2, size_m[1] / 2
    c, s = math.cos(yaw), math.sin(yaw)
    corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    return corners @ np.array([[c, s], [-s, c]])


def _profile(poly: np.ndarray, axis: int, u: float) -> tuple[float, float]:
    """Range of coordinate ``axis`` of a convex polygon (P, 2) on the line where the other one is ``u``."""
    other = 1 - axis
    vals = []
    for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        ua, ub = a[other], b[other]
        if min(ua, ub) - 1e-12 <= u <= max(ua, ub) + 1e-12:
            t = 0.0 if abs(ub - ua) < 1e-15 else (u - ua) / (ub - ua)
            vals += [a[axis] + t * (b[axis] - a[axis])] if abs(ub - ua) >= 1e-15 else [a[axis], b[axis]]
    return min(vals), max(vals)


def separation(poly_a: np.ndarray, poly_b: np.ndarray, axis: int) -> float:
    """The smallest shift of convex polygon ``b`` along ``axis`` (0 = x, 1 = y) that puts it past ``a``.

    Parameters
    ----------
    poly_a, poly_b : (P, 2) float, metres, in one frame (``b`` at shift 0)

    Returns
    -------
    float
        ``b`` shifted by at least this much along ``+axis`` touches ``a`` at most; ``-inf`` when the two
        do not overlap across ``axis`` (any shift will do).

    Examples
    --------
    >>> square = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    >>> float(separation(square, square, 1))
    2.0
    """
    other = 1 - axis
    lo = max(poly_a[:, other].min(), poly_b[:, other].min())
    hi = min(poly_a[:, other].max(), poly_b[:, other].max())
    if lo >= hi:
        return -math.inf
    us = np.concatenate([poly_a[:, other], poly_b[:, other]])
    us = us[(us >= lo) & (us <= hi)].tolist() + [lo, hi]
    # top of a minus bottom of b is piecewise linear in u; its maximum lies at a vertex (or an end)
    return max(_profile(poly_a, axis, u)[1] - _profile(poly_b, axis, u)[0] for u in us)


def _grid_columns(rng: np.random.Generator, v: _Variety, gap: float, n_columns: int, x_start: float,
                  y_range: tuple[float, float], shift_probability: float) -> list[list[tuple[float, float, float]]]:
    """Columns of boxes ``(x, y, yaw)`` along y, each as close to the last as the yaws allow plus ``gap``."""
    lo, hi = y_range
    columns: list[list[tuple[float, float, float]]] = []
    prev: list[tuple[float, float, float]] = []
    for _ in range(n_columns):
        shifted = rng.random() < shift_probability
        y = lo + (float(rng.uniform(0.0, 0.5)) * (v.size_m[1] + gap) if shifted else 0.0)
        items: list[tuple[float, np.ndarray, float]] = []
        while True:
            yaw = float(rng.uniform(-v.yaw_jitter_rad, v.yaw_jitter_rad)) if v.yaw_jitter_rad else 0.0
            poly = _rectangle(v.size_m, yaw)
            y = y - poly[:, 1].min() if not items else items[-1][0] + separation(items[-1][1], poly, 1) + gap
            if y + poly[:, 1].max() > hi:
                break
            items.append((y, poly, yaw))
        if not items:
            break
        top = max(yi + p[:, 1].max() for yi, p, _ in items)
        bottom = min(yi + p[:, 1].min() for yi, p, _ in items)
        dy = 0.0 if shifted else (hi - top + lo - bottom) / 2  # the others are centred in the free space
        items = [(yi + dy, p, yaw) for yi, p, yaw in items]
        if not prev:
            x = x_start - min(p[:, 0].min() for _, p, _ in items)
        else:
            need = [separation(pa + (xa, ya), pb + (0.0, yb), 0) for xa, ya, pa in prev for yb, pb, _ in items]
            x = max(need) + gap if max(need) > -math.inf else prev[0][0] + v.pitch(gap)[0]
        columns.append([(x, yi, yaw) for yi, _, yaw in items])
        prev = [(x, yi, p) for yi, p, _ in items]
    return columns


def _hex_columns(v: _Variety, gap: float, n_columns: int, x_start: float,
                 y_range: tuple[float, float]) -> list[list[tuple[float, float, float]]]:
    """Columns ``(x, y, 0)`` of the hexagonal packing scaled to the footprint, centred in y."""
    lo, hi = y_range
    fx, fy = v.footprint
    px, py = v.pitch(gap)
    n_rows = max(int(math.floor((hi - lo - fy) / py)) + 1, 1)
    y0 = lo + fy / 2 + max(hi - lo - ((n_rows - 1) * py + fy), 0.0) / 2
    columns = []
    for j in range(n_columns):
        start = y0 + (py / 2 if j % 2 else 0.0)  # the odd columns: the last object may not fit
        ys = [start + i * py for i in range(n_rows) if start + i * py + fy / 2 <= hi + 1e-9]
        columns.append([(x_start + fx / 2 + j * px, y, 0.0) for y in ys])
    return columns


def _allocate_columns(rng: np.random.Generator, varieties: list[_Variety], gap: float, length: float) -> list[int]:
    """Columns per strip so that the strips (``gap`` apart) fit in ``length``; 0 = the variety is dropped.

    Each strip but the last gets a random number of columns that leaves room for one column of each
    later variety; the last fills what is left.
    """
    counts = []
    used = 0.0
    for i, v in enumerate(varieties):
        reserve = sum(w.footprint[0] + gap for w in varieties[i + 1:])
        avail = length - used - (gap if used else 0.0) - reserve
        fx, px = v.footprint[0], v.pitch(gap)[0]
        most = int(math.floor((avail - fx) / px)) + 1 if avail >= fx else 0
        n = int(rng.integers(1, most + 1)) if (most > 1 and i < len(varieties) - 1) else max(most, 0)
        counts.append(n)
        if n > 0:
            used += (gap if used else 0.0) + v.strip_width(n, gap)
    return counts


def plan_packing(rng: np.random.Generator, bin_spec: BinSpec, config: PackingConfig | None = None) -> PackingPlan:
    """Arrange a packed tote: box SKUs in grids (one or two layers), or fruit in hexagonal layers.

    Parameters
    ----------
    rng : np.random.Generator
    bin_spec : BinSpec
        The objects fit on its floor (inner x, y size), ``WALL_CLEARANCE_M`` from the walls; boxes are at
        most the wall height tall, and a second layer is laid only where two boxes fit under the rim.
    config : PackingConfig, optional

    Returns
    -------
    PackingPlan
        At least one object. ``params``: ``kind`` (``boxes`` or ``fruit``), ``gap_m``, ``yaw_jitter_deg``,
        ``layers``, ``varieties`` (``family``, ``size_m``, ``pattern``, ``columns``, ``objects``, ``second_layer_columns``).

    Examples
    --------
    >>> plan = plan_packing(np.random.default_rng(0), BinSpec())
    >>> plan.positions.shape[1], plan.params["kind"] in ("boxes", "fruit")
    (3, True)
    """
    cfg = config or PackingConfig()
    ix, iy, wall_h = bin_spec.inner_size_m
    cx, cy = bin_spec.center_xy_m
    fruit = bool(rng.random() < cfg.fruit_probability)
    if fruit:
        varieties = _fruit_varieties(rng, cfg)
        gap = float(rng.uniform(*cfg.fruit_gap_range_m))
    else:
        varieties = _box_varieties(rng, cfg, wall_h)
        gap = float(rng.uniform(*cfg.gap_range_m))
    length_x = ix - 2 * WALL_CLEARANCE_M
    counts = _allocate_columns(rng, varieties, gap, length_x)
    if not any(counts):  # nothing fits (a tiny bin): one object of the first variety, centred
        counts = [1] + [0] * (len(varieties) - 1)
    total_x = sum(v.strip_width(n, gap) for v, n in zip(varieties, counts, strict=True) if n) + gap * (
        sum(1 for n in counts if n) - 1)
    x = cx - ix / 2 + WALL_CLEARANCE_M + float(rng.uniform(0.0, max(length_x - total_x, 0.0)))
    specs: list[ObjectSpec] = []
    positions: list[tuple[float, float, float]] = []
    quats: list[list[float]] = []
    records = []
    layers = 1
    for v, n_cols in zip(varieties, counts, strict=True):
        if n_cols == 0:
            records.append({"family": v.family, "size_m": list(v.size_m), "pattern": v.pattern, "columns": 0,
                            "objects": 0, "second_layer_columns": 0})
            continue
        lo_y, hi_y = cy - iy / 2 + WALL_CLEARANCE_M, cy + iy / 2 - WALL_CLEARANCE_M
        last = all(n == 0 for n in counts[len(records) + 1:])
        # the last strip is the partly picked one: a fraction of its columns
        keep = max(1, int(round(n_cols * float(rng.uniform(*cfg.fill_range))))) if last else n_cols
        two = v.family == "box" and 2 * v.size_m[2] + 2 * DROP_CLEARANCE_M <= wall_h and bool(
            rng.random() < cfg.two_layer_probability)
        upper = int(rng.integers(1, keep + 1)) if two else 0
        layers = max(layers, 2 if upper else 1)
        if v.pattern == "grid":
            columns = _grid_columns(rng, v, gap, keep, x, (lo_y, hi_y), cfg.shift_probability)
        else:
            columns = _hex_columns(v, gap, keep, x, (lo_y, hi_y))
        n_before = len(specs)
        for level in range(2 if upper else 1):
            for j, column in enumerate(columns):
                if level == 1 and j >= upper:
                    break
                for xc, y, yaw in column:  # the upper layer repeats the lower one's poses
                    s = 1.0 - float(rng.uniform(0.0, v.spread)) if v.spread else 1.0
                    size = (v.size_m[0] * s, v.size_m[1] * s, v.size_m[2] * s)
                    z = level * (v.size_m[2] + DROP_CLEARANCE_M) + size[2] / 2 + DROP_CLEARANCE_M
                    specs.append(_spec(v, size, rng))
                    positions.append((xc, y, z))
                    quats.append(_yaw_quaternion(yaw))
        records.append({"family": v.family, "size_m": list(v.size_m), "pattern": v.pattern, "columns": keep,
                        "objects": len(specs) - n_before, "second_layer_columns": upper}
                       | ({"bevel_m": v.bevel_m} if v.bevel_m > 0 else {}))
        ends = [xc + _rectangle(v.size_m, yaw)[:, 0].max() for column in columns for xc, _, yaw in column]
        x = (max(ends) if ends else x + v.strip_width(n_cols, gap)) + gap
    params = {"kind": "fruit" if fruit else "boxes", "gap_m": gap,
              "yaw_jitter_deg": 0.0 if fruit else cfg.yaw_jitter_deg, "layers": layers, "varieties": records}
    return PackingPlan(specs, np.asarray(positions, dtype=np.float64).reshape(-1, 3),
                       np.asarray(quats, dtype=np.float64).reshape(-1, 4), params)
