"""What a real camera sees beyond the tote: neighbouring totes, a table around it, a floor far below,
and the table-top layout (objects on a large table, no tote).

Real RealSense frames of picking cells (``../shared/data/realsense_totes``) show more than one tote:
full neighbouring totes beside the target one, the hall floor 1-2.5 m from the camera, a table or seat
around the objects. :class:`SurroundingsConfig` (``SceneConfig.surroundings``) adds these to a tote
scene, :class:`TableConfig` (``SceneConfig.table``, layout ``table``) builds a table top instead of a
tote. The static bodies are made here; the objects are planned by :mod:`multicup.sim.drop` and
:mod:`multicup.sim.packing` and settled by :func:`multicup.sim.scene_gen.build_world`.

Segmentation (see ``docs/scenes.md``): a neighbouring tote's floor and walls are 0 like the main tote
(containers are never picked); the table, the far floor and the clutter on it are -1 (background);
the objects inside neighbouring totes are objects (ids after the main tote's) with
``contents_label="object"`` (the default) or background with ``"background"``.

Frames: world z up, the main tote's floor top (or the table top) at z = 0, metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from multicup.sim.bullet_client import SimClient
from multicup.sim.world import BIN_RGBA, GROUND_RGBA, BinSpec, _static_box, build_bin

Range = tuple[float, float]
#: Sides a neighbouring tote can stand on: unit steps in the world x-y plane.
SIDES = ((1, 0), (-1, 0), (0, 1), (0, -1))
TABLE_RGBA = (0.62, 0.55, 0.40, 1.0)
CLUTTER_RGBA = (0.40, 0.40, 0.45, 1.0)
#: Thickness of a table top, metres.
TABLE_THICKNESS_M = 0.03


def _check_ranges(model: BaseModel, names: tuple[str, ...]) -> None:
    for name in names:
        a, b = getattr(model, name)
        if not 0 <= a <= b:
            raise ValueError(f"{name} must be (low, high) with 0 <= low <= high, got {(a, b)}")


def _check_counts(model: BaseModel, names: tuple[str, ...], most: int) -> None:
    for name in names:
        lo, hi = getattr(model, name)
        if not 0 <= lo <= hi <= most:
            raise ValueError(f"{name} must be (min, max) with 0 <= min <= max <= {most}, got {(lo, hi)}")


class SurroundingsConfig(BaseModel):
    """What a tote scene shows around the main tote (frozen; unknown keys are errors). Metres.

    Ranges are ``(low, high)``, drawn uniformly; integer ranges inclusive. ``neighbours``: how many
    neighbouring totes, each on another side of the main one (+-x, +-y), ``neighbour_gap_range_m`` apart
    (wall to wall), their inner x-y size the main tote's times ``neighbour_scale_range`` (drawn per tote)
    and their wall height from the scene's wall-height range; each is filled with probability
    ``neighbour_fill_probability``: packed (probability ``neighbour_packed_probability``, the scene's
    ``PackingConfig``) or ``neighbour_objects`` objects of the scene's families dropped in.
    ``contents_label``: the segmentation of the neighbours' objects (``object``: ids after the main
    tote's; ``background``: -1). ``table_probability``: a table top under the totes (their floors stand
    on it), reaching ``table_margin_range_m`` beyond them on each side. ``far_floor_probability``: the
    floor lies ``floor_below_range_m`` under the main tote's floor (else it is the ground just under the
    totes, as without surroundings), with ``clutter`` static boxes of ``clutter_size_range_m`` edges on
    it, outside the totes' and the table's footprint.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    neighbours: tuple[int, int] = (1, 3)
    neighbour_gap_range_m: Range = (0.0, 0.06)
    neighbour_scale_range: Range = (0.9, 1.3)
    neighbour_fill_probability: float = Field(0.8, ge=0, le=1)
    neighbour_packed_probability: float = Field(0.5, ge=0, le=1)
    neighbour_objects: tuple[int, int] = (3, 12)
    contents_label: Literal["object", "background"] = "object"
    table_probability: float = Field(0.5, ge=0, le=1)
    table_margin_range_m: Range = (0.05, 0.5)
    far_floor_probability: float = Field(0.8, ge=0, le=1)
    floor_below_range_m: Range = (0.6, 1.6)
    clutter: tuple[int, int] = (0, 4)
    clutter_size_range_m: Range = (0.1, 0.6)

    @model_validator(mode="after")
    def _check(self) -> "SurroundingsConfig":
        _check_counts(self, ("neighbours",), 4)
        _check_counts(self, ("neighbour_objects", "clutter"), 50)
        _check_ranges(self, ("neighbour_gap_range_m", "neighbour_scale_range", "table_margin_range_m",
                             "floor_below_range_m", "clutter_size_range_m"))
        if self.neighbour_scale_range[0] <= 0 or self.floor_below_range_m[0] < 0.05:
            raise ValueError("neighbour_scale_range must be > 0 and floor_below_range_m >= 0.05 m")
        return self


class TableConfig(BaseModel):
    """The ``table`` layout: objects on a large table top, no tote (frozen; unknown keys are errors). Metres.

    The table top (at z = 0, ``table_x_range_m`` x ``table_y_range_m``) is shifted so that the objects'
    area (the scene's ``bin_inner_xy_m`` times ``area_scale_range``, about the origin, where the camera
    looks) stays on it ``edge_margin_m`` from its edges; the objects are dropped onto that area from
    ``drop_height_m`` or packed on it (probability ``SceneConfig.packed_probability``; boxes only: fruit
    rolls off a table). The floor is ``table_height_range_m`` below the top, with ``clutter`` static boxes
    of ``clutter_size_range_m`` edges on it beyond the table's edge (chairs, bins, crates).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    table_x_range_m: Range = (0.6, 2.0)
    table_y_range_m: Range = (0.5, 1.4)
    area_scale_range: Range = (0.8, 1.4)
    edge_margin_m: float = Field(0.03, ge=0)
    drop_height_m: float = Field(0.03, ge=0, le=0.5)
    table_height_range_m: Range = (0.4, 1.0)
    clutter: tuple[int, int] = (0, 4)
    clutter_size_range_m: Range = (0.1, 0.6)

    @model_validator(mode="after")
    def _check(self) -> "TableConfig":
        _check_counts(self, ("clutter",), 50)
        _check_ranges(self, ("table_x_range_m", "table_y_range_m", "area_scale_range", "table_height_range_m",
                             "clutter_size_range_m"))
        if min(self.table_x_range_m[0], self.table_y_range_m[0], self.area_scale_range[0],
               self.table_height_range_m[0]) <= 0:
            raise ValueError("table sizes, area scales and table heights must be > 0")
        return self


@dataclass
class Surroundings:
    """Static bodies around a scene's objects (built in a live client).

    Attributes
    ----------
    neighbours : list of BinSpec
        The neighbouring totes (their floor tops at z = 0).
    container_body_ids : tuple of int
        The neighbours' floors and walls (segmentation 0).
    background_body_ids : tuple of int
        Table, far floor, clutter (segmentation -1, like nothing).
    table_box_m : (x0, y0, x1, y1) or None
        The table top's footprint, metres.
    params : dict
        What was drawn (the scene file's ``surroundings`` or ``table``).
    """

    neighbours: list[BinSpec] = field(default_factory=list)
    container_body_ids: tuple[int, ...] = ()
    background_body_ids: tuple[int, ...] = ()
    table_box_m: tuple[float, float, float, float] | None = None
    params: dict[str, Any] = field(default_factory=dict)


def _footprint(spec: BinSpec) -> tuple[float, float, float, float]:
    """Outer x-y box of a tote (walls included), ``(x0, y0, x1, y1)``."""
    ix, iy, _ = spec.inner_size_m
    t = spec.wall_thickness_m
    cx, cy = spec.center_xy_m
    return cx - ix / 2 - t, cy - iy / 2 - t, cx + ix / 2 + t, cy + iy / 2 + t


def _union(boxes) -> tuple[float, float, float, float]:
    b = np.asarray(list(boxes), dtype=np.float64)
    return float(b[:, 0].min()), float(b[:, 1].min()), float(b[:, 2].max()), float(b[:, 3].max())


def _clutter(client: SimClient, rng: np.random.Generator, n_range, size_range, floor_z: float,
             keep_out: tuple[float, float, float, float], reach_m: float) -> tuple[list[int], list[dict]]:
    """``n`` static boxes on the floor (top at ``floor_z``) within ``reach_m`` of the origin, outside ``keep_out``."""
    n = int(rng.integers(n_range[0], n_range[1] + 1))
    ids, records = [], []
    for _ in range(n):
        size = rng.uniform(*size_range, size=3)
        x, y = 0.0, 0.0
        for _ in range(20):  # a free spot; give up on a crowded floor
            x, y = rng.uniform(-reach_m, reach_m, size=2)
            half = size[:2].max() / 2 * np.sqrt(2)
            if x + half < keep_out[0] or x - half > keep_out[2] or y + half < keep_out[1] or y - half > keep_out[3]:
                break
        else:
            continue
        yaw = float(rng.uniform(0, np.pi))
        q = client.p.getQuaternionFromEuler((0.0, 0.0, yaw))
        ids.append(_static_box(client, size / 2, (x, y, floor_z + size[2] / 2), CLUTTER_RGBA, q))
        records.append({"size_m": size.tolist(), "position": [float(x), float(y), floor_z + float(size[2]) / 2],
                        "yaw_deg": float(np.degrees(yaw))})
    return ids, records


def build_tote_surroundings(client: SimClient, rng: np.random.Generator, main: BinSpec, config: SurroundingsConfig,
                            wall_height_range_m: Range) -> Surroundings:
    """Neighbouring totes, a table and the floor around the main tote (already built, without a ground:
    the floor is made here, just under the totes or far below).

    Draws from ``rng`` only; the main tote's world stream is not touched.
    """
    out = Surroundings()
    n = int(rng.integers(config.neighbours[0], config.neighbours[1] + 1))
    sides = [SIDES[int(i)] for i in rng.permutation(len(SIDES))[:n]]
    mx0, my0, mx1, my1 = _footprint(main)
    walls: list[int] = []
    records = []
    for sx, sy in sides:
        s = rng.uniform(*config.neighbour_scale_range, size=2)
        ix, iy = main.inner_size_m[0] * s[0], main.inner_size_m[1] * s[1]
        h = float(rng.uniform(*wall_height_range_m))
        gap = float(rng.uniform(*config.neighbour_gap_range_m))
        t = main.wall_thickness_m
        slide = float(rng.uniform(-0.05, 0.05))  # along the shared side: totes on a rack are never lined up
        if sx:
            cx = (mx1 + gap + ix / 2 + t) if sx > 0 else (mx0 - gap - ix / 2 - t)
            cy = slide
        else:
            cy = (my1 + gap + iy / 2 + t) if sy > 0 else (my0 - gap - iy / 2 - t)
            cx = slide
        spec = BinSpec((ix, iy, h), t, 0.0, center_xy_m=(float(cx), float(cy)))
        ids, _ = build_bin(client, spec, ground=False, rgba=BIN_RGBA)
        walls.extend(ids)
        out.neighbours.append(spec)
        records.append(spec.to_dict())
    out.container_body_ids = tuple(walls)
    fill = [bool(rng.random() < config.neighbour_fill_probability) for _ in out.neighbours]
    packed = [bool(rng.random() < config.neighbour_packed_probability) for _ in out.neighbours]
    for r, f, p in zip(records, fill, packed, strict=True):
        r["contents"] = ("packed" if p else "drop") if f else "empty"

    background: list[int] = []
    hull = _union([_footprint(main)] + [_footprint(s) for s in out.neighbours])
    table = bool(rng.random() < config.table_probability)
    floor_far = bool(rng.random() < config.far_floor_probability)
    below = float(rng.uniform(*config.floor_below_range_m)) if floor_far else 0.0
    f = main.floor_m
    if table:
        m = rng.uniform(*config.table_margin_range_m, size=4)
        x0, y0, x1, y1 = hull[0] - m[0], hull[1] - m[1], hull[2] + m[2], hull[3] + m[3]
        out.table_box_m = (x0, y0, x1, y1)
        half = ((x1 - x0) / 2, (y1 - y0) / 2, TABLE_THICKNESS_M / 2)
        background.append(_static_box(client, half, ((x0 + x1) / 2, (y0 + y1) / 2, -f - TABLE_THICKNESS_M / 2),
                                      TABLE_RGBA))
    clutter_records: list[dict] = []
    if floor_far:
        floor_z = -f - below
        background.append(_static_box(client, (3.0, 3.0, 0.05), (0.0, 0.0, floor_z - 0.05), GROUND_RGBA))
        keep_out = out.table_box_m or hull
        ids, clutter_records = _clutter(client, rng, config.clutter, config.clutter_size_range_m, floor_z,
                                        keep_out, reach_m=1.5)
        background.extend(ids)
    else:  # the ground under the totes, as build_bin(ground=True) makes it
        background.append(_static_box(client, (3.0, 3.0, 0.05), (0.0, 0.0, -f - 0.05), GROUND_RGBA))
    out.background_body_ids = tuple(background)
    out.params = {"neighbours": records, "table_m": list(out.table_box_m) if out.table_box_m else None,
                  "floor_below_m": below if floor_far else None, "clutter": clutter_records,
                  "contents_label": config.contents_label}
    return out


@dataclass(frozen=True)
class TableSpec:
    """A drawn table top: footprint ``(x0, y0, x1, y1)`` (top at z = 0), the objects' area
    (``area_xy_m``, about the origin) and the floor's height below the top (metres)."""

    box_m: tuple[float, float, float, float]
    area_xy_m: tuple[float, float]
    below_m: float

    def on_table(self, position) -> bool:
        """True when a world point lies over the table top (x, y) and not below it."""
        x, y, z = position
        x0, y0, x1, y1 = self.box_m
        return x0 <= x <= x1 and y0 <= y <= y1 and z >= -0.005

    def area_bin(self, height_m: float) -> BinSpec:
        """The objects' area as a wall-less "bin" of ``height_m`` for :func:`multicup.sim.drop.plan_drop`
        and :func:`multicup.sim.packing.plan_packing` (nothing is built from it)."""
        return BinSpec((*self.area_xy_m, height_m), 0.01)

    def to_dict(self) -> dict[str, Any]:
        return {"box_m": list(self.box_m), "area_xy_m": list(self.area_xy_m), "floor_below_m": self.below_m}


def draw_table(rng: np.random.Generator, config: TableConfig, area_xy_m: tuple[float, float]) -> TableSpec:
    """Draw a table top around an objects' area of nominal size ``area_xy_m`` (scaled by ``area_scale_range``)."""
    s = float(rng.uniform(*config.area_scale_range))
    ax, ay = area_xy_m[0] * s, area_xy_m[1] * s
    tx = max(float(rng.uniform(*config.table_x_range_m)), ax + 2 * config.edge_margin_m)
    ty = max(float(rng.uniform(*config.table_y_range_m)), ay + 2 * config.edge_margin_m)
    ox = float(rng.uniform(-1, 1)) * (tx - ax - 2 * config.edge_margin_m) / 2
    oy = float(rng.uniform(-1, 1)) * (ty - ay - 2 * config.edge_margin_m) / 2
    below = float(rng.uniform(*config.table_height_range_m))
    return TableSpec((ox - tx / 2, oy - ty / 2, ox + tx / 2, oy + ty / 2), (ax, ay), below)


def build_table(client: SimClient, rng: np.random.Generator, table: TableSpec, config: TableConfig) -> Surroundings:
    """The table top (z = 0), the floor ``table.below_m`` under it and the clutter on the floor."""
    x0, y0, x1, y1 = table.box_m
    top = _static_box(client, ((x1 - x0) / 2, (y1 - y0) / 2, TABLE_THICKNESS_M / 2),
                      ((x0 + x1) / 2, (y0 + y1) / 2, -TABLE_THICKNESS_M / 2), TABLE_RGBA)
    floor_z = -table.below_m
    floor = _static_box(client, (3.0, 3.0, 0.05), (0.0, 0.0, floor_z - 0.05), GROUND_RGBA)
    ids, clutter = _clutter(client, rng, config.clutter, config.clutter_size_range_m, floor_z, table.box_m, reach_m=1.5)
    return Surroundings(background_body_ids=(top, floor, *ids), table_box_m=table.box_m,
                        params=table.to_dict() | {"clutter": clutter})
