"""Packed tote layouts: the arrangement (pure), the settled world (PyBullet), the scene files, and the
unchanged ``drop`` layout."""

from __future__ import annotations

import copy
import hashlib
import json
import math

import numpy as np
import pytest
from pydantic import ValidationError

from multicup.sim.packing import PackingConfig, plan_packing, separation
from multicup.sim.world import BinSpec

BIN = BinSpec((0.40, 0.30, 0.13), 0.01)


def _yaw(quaternion_xyzw) -> float:
    x, y, z, w = quaternion_xyzw
    return 2.0 * math.atan2(z, w)


def _footprint(centre_xy, size_m, yaw) -> np.ndarray:
    """Corners (4, 2) of a box's footprint in the world x-y plane."""
    hx, hy = size_m[0] / 2, size_m[1] / 2
    c, s = math.cos(yaw), math.sin(yaw)
    corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    return corners @ np.array([[c, s], [-s, c]]) + np.asarray(centre_xy)


def _polygon_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Distance between two disjoint convex polygons, the least of their vertex-edge distances."""
    def point_edge(p, q, r):
        d = r - q
        t = np.clip(np.dot(p - q, d) / np.dot(d, d), 0.0, 1.0)
        return float(np.linalg.norm(p - (q + t * d)))

    best = math.inf
    for p_set, q_set in ((a, b), (b, a)):
        for p in p_set:
            for q, r in zip(q_set, np.roll(q_set, -1, axis=0), strict=True):
                best = min(best, point_edge(p, q, r))
    return best


def _overlap(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> bool:
    """Separating-axis test of two convex polygons: True when their interiors overlap by more than tol."""
    for poly in (a, b):
        for q, r in zip(poly, np.roll(poly, -1, axis=0), strict=True):
            n = np.array([-(r - q)[1], (r - q)[0]])
            pa, pb = a @ n, b @ n
            if pa.max() <= pb.min() + tol * np.linalg.norm(n) or pb.max() <= pa.min() + tol * np.linalg.norm(n):
                return False
    return True


def _touching_pairs(objects, tol_m: float = 0.003) -> int:
    """Pairs of objects on one level whose surfaces are within ``tol_m``: boxes from their footprints,
    spheres from their centres and diameters (the scene file's poses and sizes)."""
    n = 0
    for i, a in enumerate(objects):
        for b in objects[i + 1:]:
            if abs(a["position"][2] - b["position"][2]) > 0.01 or a["family"] != b["family"]:
                continue
            if a["family"] == "box":
                d = _polygon_distance(_footprint(a["position"][:2], a["size_m"], _yaw(a["quaternion_xyzw"])),
                                      _footprint(b["position"][:2], b["size_m"], _yaw(b["quaternion_xyzw"])))
            elif a["family"] == "sphere":
                d = math.dist(a["position"], b["position"]) - (a["size_m"][0] + b["size_m"][0]) / 2
            else:
                continue
            n += d <= tol_m
    return n


# ------------------------------------------------------------------------------------ arrangement (pure)


def test_separation_of_two_turned_squares_lets_them_touch():
    square = _footprint((0.0, 0.0), (1.0, 1.0), 0.0)
    turned = _footprint((0.0, 0.0), (1.0, 1.0), math.radians(2.0))
    d = separation(square, turned, 1)
    assert _overlap(square, turned + (0.0, d - 1e-3)) and not _overlap(square, turned + (0.0, d + 1e-9))
    assert separation(square, square + (5.0, 0.0), 1) == -math.inf  # side by side: any shift will do


@pytest.mark.parametrize("seed", range(40))
def test_plan_packing_is_deterministic_fits_the_floor_and_nothing_overlaps(seed):
    plan = plan_packing(np.random.default_rng(seed), BIN)
    again = plan_packing(np.random.default_rng(seed), BIN)
    assert np.array_equal(plan.positions, again.positions) and plan.params == again.params
    assert len(plan.specs) == plan.positions.shape[0] == sum(v["objects"] for v in plan.params["varieties"]) >= 1
    kind, gap = plan.params["kind"], plan.params["gap_m"]
    assert kind in ("boxes", "fruit") and 0.0 <= gap <= 0.003
    assert plan.params["layers"] in (1, 2) and (kind == "boxes" or plan.params["layers"] == 1)
    polys, levels = [], []
    for spec, pos, q in zip(plan.specs, plan.positions, plan.quaternions_xyzw, strict=True):
        assert spec.family == ("box" if kind == "boxes" else spec.family) and spec.family in ("box", "sphere", "ellipsoid")
        poly = _footprint(pos[:2], spec.size_m, _yaw(q))
        assert np.all(np.abs(poly) <= np.array([0.20, 0.15]) + 1e-9), "inside the floor"
        assert pos[2] - spec.size_m[2] / 2 > 0 and pos[2] + spec.size_m[2] / 2 <= BIN.inner_size_m[2] + 1e-9
        polys.append(poly)
        levels.append(round(pos[2] - spec.size_m[2] / 2, 2))
    if kind == "boxes":  # footprints of one layer never overlap
        for i in range(len(polys)):
            for j in range(i + 1, len(polys)):
                if levels[i] == levels[j]:
                    assert not _overlap(polys[i], polys[j])


def test_packing_draws_boxes_and_fruit_of_every_kind():
    plans = [plan_packing(np.random.default_rng(s), BIN) for s in range(60)]
    kinds = {p.params["kind"] for p in plans}
    families = {s.family for p in plans for s in p.specs}
    assert kinds == {"boxes", "fruit"} and families == {"box", "sphere", "ellipsoid"}
    assert any(p.params["layers"] == 2 for p in plans)
    assert max(len(p.specs) for p in plans) >= 30  # small SKUs fill a tote with many boxes


def test_packing_config_refuses_bad_settings():
    with pytest.raises(ValidationError, match="box_skus"):
        PackingConfig(box_skus=(3, 1))
    with pytest.raises(ValidationError, match="fill_range"):
        PackingConfig(fill_range=(0.0, 1.0))
    with pytest.raises(ValidationError):
        PackingConfig(gap_mm=1.0)  # typo: extra keys are refused


# ----------------------------------------------------------------------------- settled world (PyBullet)

pybullet = pytest.importorskip("pybullet", reason="needs pybullet (pip install multicup[sim])")

from multicup.sim.bullet_client import SimClient  # noqa: E402  (after the importorskip)
from multicup.sim.scene_gen import SceneConfig, build_world, generate_scene  # noqa: E402
from multicup.sim.world import is_inside_bin  # noqa: E402

PACKED = SceneConfig(width=96, height=72, layout="packed")


# seeds (scene index 0): one-layer boxes, ellipsoids, two-layer boxes, spheres with ellipsoids
@pytest.mark.parametrize("seed", [0, 1, 3, 2])
def test_packed_world_settles_in_place_inside_the_tote_touching_without_interpenetrating(seed):
    rng = np.random.default_rng([seed, 0]).spawn(4)[0]
    probe = copy.deepcopy(rng)
    wall_h = float(probe.uniform(*PACKED.bin_wall_height_range_m))
    start = plan_packing(probe, BinSpec((*PACKED.bin_inner_xy_m, wall_h), PACKED.bin_wall_thickness_m), PACKED.packing)
    with SimClient() as client:
        world, info = build_world(client, rng, PACKED, layout="packed")
        assert info["packing"] == start.params and info["removed"] == 0 and info["settled"]
        assert len(world.objects) == len(start.specs) >= 2
        p, cid = client.p, client.id
        ids = [o.body_id for o in world.objects]
        deepest, touching = 0.0, 0
        for k, o in enumerate(world.objects):
            pos, _ = world.pose(o)
            assert is_inside_bin(pos, world.bin)
            assert np.linalg.norm(pos - start.positions[k]) < 0.01, "settles where it was placed, nothing flies"
            deepest = min([deepest] + [c[8] for c in p.getContactPoints(bodyA=o.body_id, physicsClientId=cid)])
        for i, a in enumerate(ids):
            for b in ids[i + 1:]:
                touching += bool(p.getClosestPoints(a, b, 0.003, physicsClientId=cid))
    assert deepest > -0.001, f"objects interpenetrate by {-deepest * 1e3:.2f} mm"
    assert touching >= 1


# ----------------------------------------------------------------------------------------- scene files


def _file_digests(scene, tmp_path, name) -> tuple[str, str]:
    from multicup.datasets.synthetic import write_scene

    npz, js = write_scene(tmp_path / name, scene)
    return hashlib.sha256(npz.read_bytes()).hexdigest(), hashlib.sha256(js.read_bytes()).hexdigest()


@pytest.mark.parametrize("layout", ["packed", "mixed"])
def test_layout_scenes_are_deterministic_and_record_their_layout(tmp_path, layout):
    cfg = SceneConfig(width=96, height=72, layout=layout)
    a, b = generate_scene(7, 1, cfg), generate_scene(7, 1, cfg)
    assert _file_digests(a, tmp_path, "a") == _file_digests(b, tmp_path, "b")
    assert _file_digests(generate_scene(7, 2, cfg), tmp_path, "c") != _file_digests(a, tmp_path, "d")
    meta = a.metadata
    assert meta["layout"] in ("drop", "packed") and meta["config"]["layout"] == layout
    assert (meta["packing"] is None) == (meta["layout"] == "drop")
    ids = {o["id"] for o in meta["objects"]}
    assert set(np.unique(a.segmentation[a.segmentation > 0]).tolist()) <= ids == set(range(1, len(ids) + 1))


@pytest.mark.parametrize("index", [0, 1, 3, 5])
def test_packed_scenes_have_objects_touching_within_3_mm_by_their_poses_and_sizes(index):
    scene = generate_scene(0, index, SceneConfig(width=96, height=72, layout="packed"))
    meta = scene.metadata
    assert meta["layout"] == "packed" and meta["packing"]["kind"] in ("boxes", "fruit")
    objects = meta["objects"]
    assert all(abs(o["position"][0]) < 0.2 and abs(o["position"][1]) < 0.15 for o in objects)
    if {o["family"] for o in objects} <= {"box", "sphere"}:
        assert _touching_pairs(objects) >= 1, "at least two objects within 3 mm of each other"
    assert len(np.unique(scene.segmentation[scene.segmentation > 0])) >= 2  # labels per object, as for drops


def test_mixed_draws_both_layouts_each_scene_that_of_the_drop_or_packed_layout():
    cfg = SceneConfig(width=96, height=72, layout="mixed")
    layouts = [generate_scene(3, i, cfg).metadata["layout"] for i in range(8)]
    assert set(layouts) == {"drop", "packed"}
    for layout in ("drop", "packed"):
        i = layouts.index(layout)
        alone = SceneConfig(width=96, height=72) if layout == "drop" else SceneConfig(width=96, height=72, layout=layout)
        mixed, same = generate_scene(3, i, cfg), generate_scene(3, i, alone)
        assert np.array_equal(mixed.depth, same.depth) and np.array_equal(mixed.segmentation, same.segmentation)
        assert mixed.metadata["objects"] == same.metadata["objects"]


def test_drop_layout_files_are_those_of_before_layouts_existed():
    """The default scene's world and camera draws (machine-independent) and its JSON keys are unchanged."""
    cfg = SceneConfig()
    dumped = cfg.model_dump(mode="json")
    assert not {"layout", "packing", "packed_probability"} & set(dumped) and SceneConfig(**dumped) == cfg
    assert SceneConfig(layout="drop") == cfg and "layout" in SceneConfig(layout="packed").model_dump()
    meta = json.loads(json.dumps(generate_scene(5, 0, cfg).metadata))
    assert set(meta) == {"format", "seed", "index", "width", "height", "bin", "camera", "objects", "settle", "sensor",
                         "render", "config"}
    # values from the scene made before layouts existed (seed 5, index 0, default settings)
    assert meta["bin"]["inner_size_m"][2] == pytest.approx(0.13209355426873326, abs=1e-15)
    assert meta["camera"]["height_m"] == pytest.approx(0.6012615295628495, abs=1e-15)
    assert meta["settle"]["dropped"] == 15
    assert [(o["family"], round(o["size_m"][0], 6)) for o in meta["objects"][:4]] == [
        ("cylinder", 0.062522), ("ellipsoid", 0.119625), ("box", 0.113663), ("sphere", 0.083446)]


def test_cli_layout_option_reaches_the_scene_and_a_bad_one_is_a_one_line_error(tmp_path, capsys):
    from multicup.cli import main

    out = tmp_path / "packed"
    argv = ["scenes", "generate", "--n", "1", "--out", str(out), "--width", "80", "--height", "60", "--layout", "packed"]
    assert main(argv) == 0
    assert json.loads((out / "scene_00000.json").read_text())["layout"] == "packed"
    capsys.readouterr()
    assert main(["scenes", "generate", "--n", "1", "--out", str(tmp_path / "bad"), "--layout", "stacked"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--layout must be one of drop, packed, mixed, table, got 'stacked'" in err
    assert not (tmp_path / "bad").exists()
    assert main(["scenes", "generate", "--n", "1", "--out", str(tmp_path / "bad"), "--layout", "mixed",
                 "--packed-probability", "1.5"]) == 2


def test_bevelled_box_mesh_is_the_chamfered_cuboid():
    """The hull's volume is the cuboid's less the chamfers (prismatoid formula for each chamfered slab),
    every triangle faces outwards, and too large a chamfer is refused."""
    from scipy.spatial import ConvexHull

    from multicup.errors import InputError
    from multicup.sim.object_specs import bevelled_box_mesh

    size, b = (0.08, 0.05, 0.04), 0.003
    v, f = bevelled_box_mesh(size, b)
    X, Y, Z = size
    slab = b / 6 * ((X - 2 * b) * (Y - 2 * b) + 4 * (X - b) * (Y - b) + X * Y)
    assert ConvexHull(v).volume == pytest.approx(2 * slab + X * Y * (Z - 2 * b), rel=1e-9)
    assert np.abs(v).max(axis=0) == pytest.approx(np.array(size) / 2)
    tri = v[f.reshape(-1, 3)]
    outward = np.einsum("ij,ij->i", np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), tri.mean(axis=1))
    assert (outward > 0).all()
    with pytest.raises(InputError, match="bevel_m"):
        bevelled_box_mesh(size, 0.03)


def test_packed_boxes_are_bevelled():
    cfg = PackingConfig(fruit_probability=0.0)
    plan = plan_packing(np.random.default_rng(5), BIN, cfg)
    bevels = {s.bevel_m for s in plan.specs}
    assert all(cfg.box_bevel_range_m[0] <= b <= cfg.box_bevel_range_m[1] for b in bevels)
    assert all("bevel_m" in v for v in plan.params["varieties"])
