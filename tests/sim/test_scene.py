"""Synthetic bin scenes: geometry of the render, determinism, labels, object families, tapered totes
(the sensor model: ``test_sensor.py``; the in-bin rule, labels and containers: ``test_world.py``)."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.geometry.transforms import apply_transform
from multicup.sim import object_specs as obj

pybullet = pytest.importorskip("pybullet", reason="needs pybullet (pip install multicup[sim])")

from multicup.sim.bodies import create_object_body  # noqa: E402  (after the importorskip)
from multicup.sim.bullet_client import SimClient  # noqa: E402
from multicup.sim.camera import look_at_pose, render_depth  # noqa: E402
from multicup.sim.drop import plan_drop  # noqa: E402
from multicup.sim.scene_gen import SceneConfig, generate_scene  # noqa: E402
from multicup.sim.world import BinSpec, build_bin  # noqa: E402


def _shared_data() -> Path:
    env = os.environ.get("MULTICUP_SHARED_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[2].parent / "shared" / "data"


YCB_DIR = _shared_data() / "ycb"
SMALL = SceneConfig(width=160, height=120, n_objects=(4, 6))


def _world_points(scene) -> np.ndarray:
    return apply_transform(scene.T_world_camera, scene.camera.unproject(scene.depth_clean))


# ------------------------------------------------------------------------------------------- geometry


@pytest.mark.parametrize("renderer", ["tiny", "egl"])
def test_known_box_top_face_lands_at_its_height(renderer):
    """Unprojected top-face pixels of a box of known pose lie on its top face (depth, projection, pose)."""
    size = (0.12, 0.08, 0.05)
    centre = (0.03, -0.02, size[2] / 2)
    spec = obj.ObjectSpec("box", "box", "box", size, 0.3, 0.08, 0.5, (0.8, 0.2, 0.2, 1.0))
    K = Intrinsics(305.0, 306.0, 163.7, 116.2, 320, 240)  # off-centre principal point
    T = look_at_pose([0.15, 0.10, 0.70], [0.0, 0.0, 0.0], math.radians(7.0))  # ~15 deg tilt, yawed
    with SimClient(renderer=renderer) as client:
        if client.renderer != renderer:
            pytest.skip(f"the {renderer} renderer is not available here (fell back to {client.renderer})")
        bin_ids, _ = build_bin(client, BinSpec((0.40, 0.30, 0.13), 0.01))
        body = create_object_body(client, spec, centre, (0.0, 0.0, 0.0, 1.0))
        depth, body_ids = render_depth(client, K, T)
    assert depth.dtype == np.float32 and depth.shape == (240, 320)
    points_world = apply_transform(T, K.unproject(depth))
    top = size[2]
    on_box = body_ids == body
    assert on_box.sum() > 300
    # Pixels whose ray (from the intrinsics and pose alone) hits the top face at least 3 mm inside it.
    v, u = np.indices(depth.shape, dtype=np.float64)
    rays_world = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], axis=-1) @ T[:3, :3].T
    t = (top - T[2, 3]) / rays_world[..., 2]
    hit = T[:3, 3] + rays_world * t[..., None]
    top_face = (np.abs(hit[..., 0] - centre[0]) < size[0] / 2 - 0.003) & (
        np.abs(hit[..., 1] - centre[1]) < size[1] / 2 - 0.003
    )
    assert top_face.sum() > 200
    assert np.all(on_box[top_face])  # the render puts the box where the camera model says
    z = points_world[..., 2]
    assert np.max(np.abs(z[top_face] - top)) < 0.002
    assert np.max(np.linalg.norm(points_world[top_face] - hit[top_face], axis=-1)) < 0.002
    assert not np.any(on_box & (z > top + 0.002))  # nothing of the box above its top
    floor = np.isin(body_ids, bin_ids[:1])
    assert np.nanmax(np.abs(z[floor])) < 0.002


def test_drop_plan_starts_every_object_above_the_rim_without_overlaps():
    rng = np.random.default_rng(4)
    specs = [obj.sample_object(f, rng) for f in ["box", "sphere", "ellipsoid", "cylinder"] * 5]
    bin_spec = BinSpec((0.40, 0.30, 0.13), 0.01)
    positions, quats = plan_drop(rng, specs, bin_spec)
    radii = np.array([s.bounding_radius_m for s in specs])
    assert np.all(positions[:, 2] - radii > 0.13)
    assert np.all(np.abs(positions[:, 0]) <= 0.20) and np.all(np.abs(positions[:, 1]) <= 0.15)
    gaps = np.linalg.norm(positions[:, None] - positions[None], axis=-1) - (radii[:, None] + radii[None])
    assert np.all(gaps[~np.eye(len(specs), dtype=bool)] > 0)
    np.testing.assert_allclose(np.linalg.norm(quats, axis=1), 1.0)


def test_look_at_pose_straight_down_is_the_default_frame():
    T = look_at_pose([0.0, 0.0, 1.0], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(T[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-12)


# ---------------------------------------------------------------------------------------- determinism


def test_same_seed_and_index_give_identical_scenes_and_other_indices_differ():
    a = generate_scene(11, 4, SMALL)
    b = generate_scene(11, 4, SMALL)
    for key in ("depth", "depth_clean", "segmentation", "intrinsics", "T_world_camera"):
        assert getattr(a, key).tobytes() == getattr(b, key).tobytes(), key
    assert json.dumps(a.metadata) == json.dumps(b.metadata)
    c = generate_scene(11, 5, SMALL)
    assert not np.array_equal(a.depth_clean, c.depth_clean)
    assert a.metadata["camera"] != c.metadata["camera"]


def test_noise_off_leaves_world_and_camera_unchanged():
    noisy = generate_scene(2, 1, SMALL)
    clean = generate_scene(2, 1, SMALL.model_copy(update={"noise": False}))
    assert np.array_equal(noisy.depth_clean, clean.depth_clean)
    assert np.array_equal(clean.depth, clean.depth_clean)
    assert not np.array_equal(noisy.depth, noisy.depth_clean)
    assert clean.metadata["sensor"] is None and noisy.metadata["sensor"] is not None


# ------------------------------------------------------------------------------------ labels and bin


def test_segmentation_ids_match_the_objects_and_their_poses():
    scene = generate_scene(5, 0, SceneConfig())
    objects = scene.objects
    ids = [o["id"] for o in objects]
    assert ids == list(range(1, len(objects) + 1))
    seg_ids = set(np.unique(scene.segmentation).tolist())
    assert seg_ids <= {-1, 0, *ids}
    assert len(seg_ids - {-1, 0}) >= 1
    points = _world_points(scene)
    for o in objects:
        mask = scene.segmentation == o["id"]
        if not mask.any():
            continue  # fully hidden under others
        radius = 0.5 * float(np.linalg.norm(o["size_m"])) + 0.005
        dist = np.linalg.norm(points[mask] - np.asarray(o["position"]), axis=1)
        assert dist.max() < radius, (o["id"], o["family"], dist.max(), radius)
    inner = scene.metadata["bin"]["inner_size_m"]
    for o in objects:
        x, y, z = o["position"]
        assert abs(x) <= inner[0] / 2 and abs(y) <= inner[1] / 2 and z >= 0
        assert len(o["quaternion_xyzw"]) == 4 and o["mass_kg"] > 0


def test_bin_floor_walls_and_rim_are_visible():
    scene = generate_scene(0, 3, SceneConfig(camera_tilt_range_deg=(20.0, 25.0)))
    bin_px = scene.segmentation == 0
    assert bin_px.mean() > 0.05
    z = _world_points(scene)[..., 2]
    wall_h = scene.metadata["bin"]["inner_size_m"][2]
    assert np.any(bin_px & (np.abs(z) < 0.002))  # floor
    assert np.any(bin_px & (z > 0.03) & (z < wall_h - 0.005))  # inner wall faces
    assert np.any(bin_px & (np.abs(z - wall_h) < 0.002))  # rim
    assert np.any(scene.segmentation == -1)  # ground around the bin


def test_camera_and_intrinsics_stay_in_their_ranges():
    cfg = SceneConfig(width=640, height=480)
    for i in range(3):
        cam = generate_scene(1, i, cfg.model_copy(update={"n_objects": (1, 1)})).metadata["camera"]
        assert 0.5 <= cam["height_m"] <= 0.9 and 0.0 <= cam["tilt_deg"] <= 25.0
        assert 0.95 * 0.96 * 640 <= cam["fx"] <= 1.05 * 0.96 * 640
        assert abs(cam["cx"] - 319.5) <= 10 and abs(cam["cy"] - 239.5) <= 10


# --------------------------------------------------------------------------------------- bad settings


def test_bad_settings_raise_clear_errors():
    with pytest.raises(ValidationError, match="unknown object families"):
        SceneConfig(families=("cube",))
    with pytest.raises(ValidationError, match="objects_dir"):
        SceneConfig(families=("box", "ycb"))
    with pytest.raises(ValidationError, match="n_objects"):
        SceneConfig(n_objects=(5, 2))
    with pytest.raises(ValidationError):
        SceneConfig(widht=320)  # typo: extra keys are refused
    with pytest.raises(InputError, match="seed"):
        generate_scene(-1, 0, SMALL)
    with pytest.raises(InputError, match="objects folder not found"):
        generate_scene(0, 0, SceneConfig(families=("ycb",), objects_dir="/nonexistent/ycb"))


# ------------------------------------------------------------------------------------ object families


@pytest.mark.parametrize("family", obj.PRIMITIVE_FAMILIES)
def test_primitive_families_have_realistic_sizes_and_masses(family):
    rng = np.random.default_rng(0)
    for _ in range(200):
        s = obj.sample_object(family, rng)
        size = np.asarray(s.size_m)
        if family == "box":
            assert np.all((size >= 0.03) & (size <= 0.20))
            density = s.mass_kg / np.prod(size)
            assert 150 - 1e-6 <= density <= 400 + 1e-6 or s.mass_kg == 0.01
        elif family == "sphere":
            assert 0.05 <= size[0] <= 0.10
            assert 850 <= s.mass_kg / (math.pi / 6 * size[0] ** 3) <= 950
        elif family == "ellipsoid":
            assert 0.06 <= size[0] <= 0.12 and np.all(size[1:] <= size[0]) and np.all(size[1:] >= 0.04)
        elif family == "cylinder":
            assert 0.06 <= size[0] <= 0.08 and 0.08 <= size[2] <= 0.20
        assert s.bounding_radius_m >= size.max() / 2 - 1e-12


def test_unknown_family_is_an_input_error():
    with pytest.raises(InputError, match="unknown object family"):
        obj.sample_object("cube", np.random.default_rng(0))


@pytest.mark.skipif(not YCB_DIR.is_dir(), reason=f"YCB data not found at {YCB_DIR} (set MULTICUP_SHARED_DATA)")
def test_ycb_family_loads_models_with_real_masses_and_renders_them():
    catalog = obj.load_ycb_catalog(YCB_DIR)
    by_name = {m.name: m for m in catalog}
    assert len(catalog) >= 10
    assert by_name["cracker_box"].mass_kg == pytest.approx(0.411) and by_name["cracker_box"].mass_source == "ycb"
    assert all(m.mass_source in ("ycb", "estimate") for m in catalog)
    spec = obj.sample_ycb(np.random.default_rng(0), [by_name["sugar_box"]])
    with SimClient() as client:  # the URDF's 0.1 kg placeholder is replaced in the simulation
        body = create_object_body(client, spec, (0.0, 0.0, 0.3), (0.0, 0.0, 0.0, 1.0))
        assert client.p.getDynamicsInfo(body, -1, physicsClientId=client.id)[0] == pytest.approx(0.514)
    assert all(0.01 < max(m.size_m) < 0.4 for m in catalog)  # metres
    cfg = SceneConfig(width=160, height=120, families=("ycb",), objects_dir=YCB_DIR, n_objects=(3, 4))
    scene = generate_scene(0, 0, cfg, catalog=catalog)
    assert scene.objects and all(o["family"] == "ycb" and o["name"] in by_name for o in scene.objects)
    assert all(o["mass_kg"] == by_name[o["name"]].mass_kg for o in scene.objects)
    assert (scene.segmentation >= 1).sum() > 50


def test_ycb_catalog_refuses_folders_without_models(tmp_path):
    with pytest.raises(InputError, match="no sub-folders"):
        obj.load_ycb_catalog(tmp_path)


def test_egl_that_fails_to_load_falls_back_to_tiny_renderer(monkeypatch):
    import importlib.util
    import types

    real = importlib.util.find_spec
    broken = types.SimpleNamespace(origin="/nonexistent/eglRenderer.so")
    fake = lambda name, *a: broken if name == "eglRenderer" else real(name, *a)  # noqa: E731
    monkeypatch.setattr(importlib.util, "find_spec", fake)
    with SimClient(renderer="egl") as client:
        assert client.renderer == "tiny"
        build_bin(client, BinSpec())
        K = Intrinsics(60.0, 60.0, 31.5, 23.5, 64, 48)
        depth, _ = render_depth(client, K, look_at_pose([0, 0, 0.8], [0, 0, 0]))
        assert np.all(depth > 0)
    assert client.id == -1  # disconnected


# ------------------------------------------------------------------------------------ tapered totes


@pytest.mark.parametrize("slant_deg", [0.0, 12.0, 25.0])
def test_slanted_walls_inner_faces_run_from_the_floor_edge_out_to_the_rim(slant_deg):
    spec = BinSpec((0.40, 0.30, 0.20), 0.01, slant_deg)
    ix, iy, h = spec.inner_size_m
    grow = h * math.tan(math.radians(slant_deg))
    with SimClient() as client:
        build_bin(client, spec, ground=False)
        p, cid = client.p, client.id
        for f in (0.25, 0.5, 0.75):  # a vertical ray just inside the inner face at height f * h
            for start, end in (
                ((ix / 2 + f * grow - 0.004, 0.0, 1.0), (ix / 2 + f * grow - 0.004, 0.0, -1.0)),
                ((0.0, -(iy / 2 + f * grow - 0.004), 1.0), (0.0, -(iy / 2 + f * grow - 0.004), -1.0)),
            ):
                hit = p.rayTest(start, end, physicsClientId=cid)[0]
                if slant_deg == 0.0:
                    assert hit[3][2] == pytest.approx(0.0, abs=1e-4)  # straight down to the floor
                else:  # hits the slanted face a little below f * h (the ray is 4 mm inside)
                    expect = f * h - 0.004 / math.tan(math.radians(slant_deg))
                    assert hit[3][2] == pytest.approx(max(expect, 0.0), abs=1e-3)
        if slant_deg == 0.0:
            return
        # the corners are closed: a ray down the rim's diagonal corner lands on a wall, not outside
        hit = p.rayTest((ix / 2 + grow - 0.002, iy / 2 + grow - 0.002, 1.0),
                        (ix / 2 + grow - 0.002, iy / 2 + grow - 0.002, -1.0), physicsClientId=cid)[0]
        assert hit[0] >= 0 and hit[3][2] > h - 0.02


def test_slanted_bin_is_recorded_and_checked():
    assert "wall_slant_deg" not in BinSpec().to_dict()  # vertical-wall scene files are unchanged
    assert BinSpec(wall_slant_deg=10.0).to_dict()["wall_slant_deg"] == 10.0
    with pytest.raises(ValueError, match="wall_slant_deg"):
        BinSpec(wall_slant_deg=75.0)
    with pytest.raises(ValidationError, match="bin_wall_slant_range_deg"):
        SceneConfig(bin_wall_slant_range_deg=(10.0, 70.0))
    scene = generate_scene(0, 0, SMALL.model_copy(update={"bin_wall_slant_range_deg": (10.0, 20.0)}))
    assert 10.0 <= scene.metadata["bin"]["wall_slant_deg"] <= 20.0
