"""Synthetic bin scenes: randomised settings, building the world, and one seeded scene.

:class:`SceneConfig` says how a scene is randomised; :func:`build_world` builds a bin with dropped and
settled objects in a live client (on :mod:`multicup.sim.world`, :mod:`multicup.sim.drop` and
:mod:`multicup.sim.bodies`); :func:`generate_scene` (seeded, deterministic) adds a sampled camera
(:mod:`multicup.sim.camera`) and the sensor model (:mod:`multicup.sim.sensor`) and returns a
:class:`multicup.datasets.synthetic.SyntheticScene`; saving is in :mod:`multicup.datasets.synthetic`, a
whole dataset in :mod:`multicup.sim.dataset`.

Frames: world z up, the bin floor's top at z = 0, bin centred at the origin, long side along x.
Camera: OpenCV optical frame (x right, y down, z forward); ``T_world_camera`` maps camera points into
the world. Depth is the camera-frame z in metres, 0 where nothing was rendered.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal, Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_serializer, model_validator

from multicup.datasets.synthetic import FORMAT, SyntheticScene
from multicup.errors import InputError
from multicup.sim.bodies import create_object_body
from multicup.sim.bullet_client import SimClient
from multicup.sim.camera import render_depth, sample_camera
from multicup.sim.drop import plan_drop, settle
from multicup.sim.object_specs import ALL_FAMILIES, PRIMITIVE_FAMILIES, YcbModel, load_ycb_catalog, sample_object
from multicup.sim.packing import PackingConfig, plan_packing
from multicup.sim.sensor import SensorNoiseConfig, apply_sensor_model, sample_sensor_params
from multicup.sim.surroundings import (
    SurroundingsConfig,
    TableConfig,
    build_table,
    build_tote_surroundings,
    draw_table,
)
from multicup.sim.world import BinSpec, BinWorld, PlacedObject, build_bin, is_inside_bin, setup_physics

Range = tuple[float, float]
#: Tote layouts: random drops, packed totes, or either per scene (``mixed``).
LAYOUTS = ("drop", "packed", "mixed")
#: Every layout of the generator: the tote layouts and objects on a table (no tote, no ``bin``).
SCENE_LAYOUTS = LAYOUTS + ("table",)
#: Settings that exist only for the packed layouts; left out of a ``drop`` configuration's dump, so the
#: files (manifest and scene JSON) of the drop datasets are the same as before layouts existed.
_LAYOUT_KEYS = ("layout", "packed_probability", "packing")


class SceneConfig(BaseModel):
    """How to randomise a synthetic scene (frozen; unknown keys are errors). Distances in metres.

    Ranges are ``(low, high)`` and drawn uniformly; ``n_objects`` is inclusive. Pixel sizes are given
    for a 640 px wide image and scaled to ``width``. See ``docs/scenes.md`` for the reason of each range.

    ``layout``: ``drop`` (objects of ``families`` dropped at random, ``n_objects`` of them), ``packed``
    (a packed tote, :func:`multicup.sim.packing.plan_packing` with ``packing``; ``families`` and
    ``n_objects`` do not apply), ``mixed`` (packed with probability ``packed_probability`` per scene,
    else drop), or ``table`` (no tote: objects dropped, or boxes packed with probability
    ``packed_probability``, on a table top, :class:`multicup.sim.surroundings.TableConfig` ``table``).

    ``surroundings`` (tote layouts only; None = the tote alone, as before the option existed):
    neighbouring totes, a table around the tote, a floor far below
    (:class:`multicup.sim.surroundings.SurroundingsConfig`). ``table`` and ``surroundings`` are left
    out of the dump when they do not apply, so the files of the other settings stay as they were.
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
    layout: Literal["drop", "packed", "mixed", "table"] = "drop"
    packed_probability: float = Field(0.5, ge=0, le=1)
    packing: PackingConfig = PackingConfig()
    table: TableConfig = TableConfig()
    surroundings: SurroundingsConfig | None = None

    @model_serializer(mode="wrap")
    def _dump(self, handler) -> dict[str, Any]:
        data = handler(self)
        if self.layout == "drop":
            for key in _LAYOUT_KEYS:
                data.pop(key, None)
        if self.layout != "table":
            data.pop("table", None)
        if self.surroundings is None:
            data.pop("surroundings", None)
        return data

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
        if self.layout == "table" and self.surroundings is not None:
            raise ValueError("surroundings are for the tote layouts; the table layout has its own (table)")
        return self


def build_world(
    client: SimClient, rng: np.random.Generator, config: SceneConfig, *, catalog: Sequence[YcbModel] = (),
    layout: Literal["drop", "packed"] | None = None, rng_surroundings: np.random.Generator | None = None,
) -> tuple[BinWorld, dict[str, Any]]:
    """Build a bin, fill it (random drops or a packed arrangement), settle, remove the escaped objects.

    Parameters
    ----------
    client : SimClient
        A fresh client (gravity and time step are set here).
    rng : np.random.Generator
    config : SceneConfig
    catalog : sequence of YcbModel, keyword-only
        Models for the ``ycb`` family.
    layout : ``"drop"``, ``"packed"`` or None, keyword-only
        None: ``config.layout``, where ``mixed`` is decided with one draw from ``rng`` (after the bin's).
        (The ``table`` layout is :func:`build_table_world`.)
    rng_surroundings : np.random.Generator, optional, keyword-only
        The stream of ``config.surroundings`` (default: a child spawned from ``rng``, which draws nothing
        from it); the tote and its objects are drawn from ``rng`` as without surroundings.

    Returns
    -------
    world : BinWorld
        Objects that ended inside the bin, labelled 1..M in drop (or placement) order.
    info : dict
        ``dropped`` (objects placed), ``removed``, ``steps``, ``settled``, ``time_step_s``; for a packed
        layout also ``packing`` (:attr:`multicup.sim.packing.PackingPlan.params`).
    """
    setup_physics(client, time_step_s=config.time_step_s, solver_iterations=config.solver_iterations)
    wall_h = float(rng.uniform(*config.bin_wall_height_range_m))
    # Drawn only when slanted walls are asked for, so the vertical-wall datasets keep their streams.
    slant = float(rng.uniform(*config.bin_wall_slant_range_deg)) if config.bin_wall_slant_range_deg[1] > 0 else 0.0
    bin_spec = BinSpec((*config.bin_inner_xy_m, wall_h), config.bin_wall_thickness_m, slant)
    sur = config.surroundings
    bin_ids, ground_id = build_bin(client, bin_spec, ground=config.ground and sur is None)

    if layout is None:
        layout = config.layout
        if layout == "mixed":
            layout = "packed" if rng.random() < config.packed_probability else "drop"
    packing = None
    if layout == "packed":
        specs, positions, quats, packing = _packed_objects(rng, bin_spec, config.packing)
    else:
        specs, positions, quats = _dropped_objects(rng, config, catalog, bin_spec)
    n = len(specs)
    bodies = [create_object_body(client, s, pos, q) for s, pos, q in zip(specs, positions, quats, strict=True)]
    if sur is None:
        # out of play while settling: below the floor's top outside the bin's footprint (fell over a wall)
        fell_out = lambda pos: pos[2] < 0.0 and not is_inside_bin((pos[0], pos[1], 0.0), bin_spec)  # noqa: E731
        steps, settled, gone = settle(client, bodies, max_steps=config.max_settle_steps, out_of_play=fell_out)
        placed = [PlacedObject(0, b, s) for b, s in zip(bodies, specs, strict=True) if b not in gone]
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
    else:
        world, info = _settle_with_surroundings(client, config, bin_spec, bin_ids, bodies, specs, catalog,
                                                rng_surroundings if rng_surroundings is not None else rng.spawn(1)[0])
    if packing is not None:
        info["packing"] = packing
    return world, info


def _settle_with_surroundings(client: SimClient, config: SceneConfig, bin_spec: BinSpec, bin_ids, bodies, specs,
                              catalog, rng: np.random.Generator) -> tuple[BinWorld, dict[str, Any]]:
    """Build the surroundings (neighbouring totes and their contents, table, floor), settle everything,
    and remove what ended outside its tote. The main tote's objects are labelled 1..M, the neighbours'
    (with ``contents_label="object"``) M+1.. in tote order; ``info["surroundings"]`` says what was drawn."""
    sur = config.surroundings
    built = build_tote_surroundings(client, rng, bin_spec, sur, config.bin_wall_height_range_m)
    totes = [bin_spec, *built.neighbours]
    owner = {b: 0 for b in bodies}
    all_specs = dict(zip(bodies, specs, strict=True))
    for k, (spec, rec) in enumerate(zip(built.neighbours, built.params["neighbours"], strict=True), start=1):
        if rec["contents"] == "packed":
            arr = plan_packing(rng, spec, config.packing)
            nspecs, npos, nq = arr.specs, arr.positions, arr.quaternions_xyzw
        elif rec["contents"] == "drop":
            m = int(rng.integers(sur.neighbour_objects[0], sur.neighbour_objects[1] + 1))
            fams = [config.families[int(i)] for i in rng.integers(len(config.families), size=m)]
            nspecs = [sample_object(f, rng, catalog=catalog) for f in fams]
            npos, nq = plan_drop(rng, nspecs, spec) if nspecs else (np.zeros((0, 3)), np.zeros((0, 4)))
        else:
            continue
        for s, pos, q in zip(nspecs, npos, nq, strict=True):
            b = create_object_body(client, s, pos, q)
            owner[b], all_specs[b] = k, s
    inside_any = lambda pos: any(is_inside_bin((pos[0], pos[1], 0.0), t) for t in totes)  # noqa: E731
    fell_out = lambda pos: pos[2] < 0.0 and not inside_any(pos)  # noqa: E731
    watched = list(owner)
    steps, settled, gone = settle(client, watched, max_steps=config.max_settle_steps, out_of_play=fell_out)
    p, cid = client.p, client.id
    kept = [b for b in watched if b not in gone]
    escaped = [b for b in kept
               if not is_inside_bin(np.asarray(p.getBasePositionAndOrientation(b, physicsClientId=cid)[0]), totes[owner[b]])]
    for b in escaped:
        p.removeBody(b, physicsClientId=cid)
    kept = [b for b in kept if b not in escaped]
    if escaped and kept:
        more, settled, _ = settle(client, kept, max_steps=max(config.max_settle_steps // 4, 1))
        steps += more
    main = [b for b in kept if owner[b] == 0]
    others = [b for b in kept if owner[b] != 0]
    objects = [PlacedObject(k, b, all_specs[b]) for k, b in enumerate(main, start=1)]
    background: list[PlacedObject] = []
    if sur.contents_label == "object":
        objects += [PlacedObject(k, b, all_specs[b], owner[b]) for k, b in enumerate(others, start=len(main) + 1)]
    else:
        background = [PlacedObject(0, b, all_specs[b], owner[b]) for b in others]
    world = BinWorld(client, bin_spec, bin_ids, None, objects, container_body_ids=built.container_body_ids,
                     background_body_ids=built.background_body_ids, background_objects=background)
    n_main = sum(1 for b in owner if owner[b] == 0)
    removed_main = sum(1 for b in list(gone) + escaped if owner[b] == 0)
    info = {"dropped": n_main, "removed": removed_main, "steps": steps, "settled": settled,
            "time_step_s": config.time_step_s,
            "surroundings": built.params | {"neighbour_objects": len(others),
                                            "neighbour_removed": len(owner) - n_main - len(others)}}
    return world, info



def _packed_objects(rng: np.random.Generator, bin_spec: BinSpec, packing: PackingConfig):
    """A packed arrangement in ``bin_spec``: specs, positions (M, 3), ``quaternions_xyzw`` (M, 4), and its
    record (``packing`` of the scene file)."""
    arrangement = plan_packing(rng, bin_spec, packing)
    return arrangement.specs, arrangement.positions, arrangement.quaternions_xyzw, arrangement.params


def _dropped_objects(rng: np.random.Generator, config: SceneConfig, catalog: Sequence[YcbModel], bin_spec: BinSpec):
    """``config.n_objects`` objects of ``config.families`` drawn at random, with their drop poses over
    ``bin_spec``: specs, positions (M, 3), ``quaternions_xyzw`` (M, 4)."""
    n = int(rng.integers(config.n_objects[0], config.n_objects[1] + 1))
    families = [config.families[int(i)] for i in rng.integers(len(config.families), size=n)]
    specs = [sample_object(f, rng, catalog=catalog) for f in families]
    positions, quats = plan_drop(rng, specs, bin_spec)
    return specs, positions, quats

def build_table_world(
    client: SimClient, rng: np.random.Generator, config: SceneConfig, *, catalog: Sequence[YcbModel] = (),
    packed: bool = False, rng_surroundings: np.random.Generator | None = None,
) -> tuple[BinWorld, dict[str, Any]]:
    """The ``table`` layout: objects dropped (or, ``packed``, boxes packed) on a table top, no tote.

    The table top is at z = 0, the floor ``config.table.table_height_range_m`` below it, with static
    clutter on the floor beyond the table's edge (drawn from ``rng_surroundings``; default: a child spawned
    from ``rng``). Objects that leave the table while settling are removed. The returned world has no
    bin bodies (segmentation: objects 1..M, everything else -1); its ``bin`` is the objects' area as a
    wall-less box (nothing is built from it).

    Returns
    -------
    world : BinWorld
    info : dict
        As :func:`build_world`'s, plus ``table`` (the drawn table, floor and clutter) and, packed, ``packing``.
    """
    setup_physics(client, time_step_s=config.time_step_s, solver_iterations=config.solver_iterations)
    rng_s = rng_surroundings if rng_surroundings is not None else rng.spawn(1)[0]
    cfg = config.table
    table = draw_table(rng_s, cfg, config.bin_inner_xy_m)
    built = build_table(client, rng_s, table, cfg)
    packing = None
    if packed:
        wall_h = float(rng.uniform(*config.bin_wall_height_range_m))  # the packing's height limit
        specs, positions, quats, packing = _packed_objects(
            rng, table.area_bin(wall_h), config.packing.model_copy(update={"fruit_probability": 0.0}))
    else:
        specs, positions, quats = _dropped_objects(rng, config, catalog, table.area_bin(cfg.drop_height_m))
    bodies = [create_object_body(client, s, pos, q) for s, pos, q in zip(specs, positions, quats, strict=True)]
    off_table = lambda pos: not table.on_table(pos)  # noqa: E731
    steps, settled, gone = settle(client, bodies, max_steps=config.max_settle_steps, out_of_play=off_table)
    placed = [PlacedObject(0, b, s) for b, s in zip(bodies, specs, strict=True) if b not in gone]
    world = BinWorld(client, table.area_bin(0.0), (), None, placed, background_body_ids=built.background_body_ids)
    escaped = [o for o in placed if not table.on_table(world.pose(o)[0])]
    for o in escaped:
        world.remove(o)
    if escaped and world.objects:
        more, settled, _ = settle(client, [o.body_id for o in world.objects], max_steps=max(config.max_settle_steps // 4, 1))
        steps += more
    world.objects = [PlacedObject(k, o.body_id, o.spec) for k, o in enumerate(world.objects, start=1)]
    info = {"dropped": len(specs), "removed": len(gone) + len(escaped), "steps": steps, "settled": settled,
            "time_step_s": config.time_step_s, "table": built.params | {"objects": "packed" if packed else "drop"}}
    if packing is not None:
        info["packing"] = packing
    return world, info


def generate_scene(
    seed: int, index: int, config: SceneConfig | None = None, *, catalog: Sequence[YcbModel] | None = None
) -> SyntheticScene:
    """Generate scene ``index`` of the dataset with ``seed``: deterministic in ``(seed, index, config)``.

    The generator is ``np.random.default_rng([seed, index])``, split with ``spawn(5)`` into world,
    camera, sensor, layout and surroundings streams, so switching the noise off leaves the world and
    camera unchanged, and a scene of a ``mixed`` dataset has the arrays of the ``drop`` or ``packed`` one
    (the layout stream decides ``mixed``, and ``table``'s drop or packed; the first three streams are
    those of ``spawn(3)``, which the datasets were made with; the fifth draws the surroundings and the
    table, so they leave the other streams as they were).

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
        int32 (-1 background, 0 bin (and neighbouring totes), k object), ``intrinsics`` (3, 3),
        ``T_world_camera`` (4, 4), metadata.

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
    # spawn(5)'s first four children are spawn(4)'s (and its first three spawn(3)'s)
    rng_world, rng_camera, rng_sensor, rng_layout, rng_surroundings = np.random.default_rng(
        [int(seed), int(index)]).spawn(5)
    layout = config.layout
    if layout == "mixed":
        layout = "packed" if rng_layout.random() < config.packed_probability else "drop"
    table_packed = layout == "table" and bool(rng_layout.random() < config.packed_probability)

    camera = sample_camera(rng_camera, config)
    with SimClient(renderer=config.renderer) as client:
        if layout == "table":
            world, settle_info = build_table_world(client, rng_world, config, catalog=catalog, packed=table_packed,
                                                   rng_surroundings=rng_surroundings)
        else:
            world, settle_info = build_world(client, rng_world, config, catalog=catalog, layout=layout,
                                             rng_surroundings=rng_surroundings)
        packing = settle_info.pop("packing", None)
        table = settle_info.pop("table", None)
        surroundings = settle_info.pop("surroundings", None)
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
        "bin": None if layout == "table" else world.bin.to_dict() | {"ground": config.ground},
        "camera": camera.params,
        "objects": objects,
        "settle": settle_info,
        "sensor": sensor,
        "render": {"renderer": renderer},
        "config": config.model_dump(mode="json"),
    }
    if config.layout != "drop":  # left out of the drop scenes, whose files stay as they were
        metadata["layout"] = layout
        metadata["packing"] = packing
    if table is not None:
        metadata["table"] = table
    if surroundings is not None:
        metadata["surroundings"] = surroundings
    return SyntheticScene(
        depth=depth,
        depth_clean=depth_clean,
        segmentation=segmentation,
        intrinsics=camera.intrinsics.matrix,
        T_world_camera=camera.T_world_camera,
        metadata=metadata,
    )
