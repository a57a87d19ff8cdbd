"""Scenes that hold more than the tote: the table layout, neighbouring totes, a far floor, other intrinsics
(the generator's core: ``test_scene.py``)."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
from pydantic import ValidationError

from multicup.errors import InputError
from multicup.geometry.transforms import apply_transform

pybullet = pytest.importorskip("pybullet", reason="needs pybullet (pip install multicup[sim])")

from multicup.cli.scenes import config_from_args  # noqa: E402  (after the importorskip)
from multicup.datasets.synthetic import load_scene, write_scene  # noqa: E402
from multicup.sim.scene_gen import SceneConfig, generate_scene  # noqa: E402
from multicup.sim.surroundings import SurroundingsConfig, TableConfig  # noqa: E402

SMALL = SceneConfig(width=160, height=120, n_objects=(4, 6))
TABLE = SMALL.model_copy(update={"layout": "table"})
#: neighbours on every side, a far floor, no table: the known answers below need all of them
AROUND = SurroundingsConfig(neighbours=(4, 4), neighbour_fill_probability=1.0, table_probability=0.0,
                            far_floor_probability=1.0, floor_below_range_m=(1.0, 1.0), clutter=(0, 0))
WIDE = dict(camera_height_range_m=(1.0, 1.2), camera_tilt_range_deg=(0.0, 5.0))


def _world_points(scene) -> np.ndarray:
    return apply_transform(scene.T_world_camera, scene.camera.unproject(scene.depth_clean))


def _arrays_equal(a, b) -> bool:
    return all(getattr(a, k).tobytes() == getattr(b, k).tobytes()
               for k in ("depth", "depth_clean", "segmentation", "intrinsics", "T_world_camera"))


# ------------------------------------------------------------------------------------------- table


@pytest.mark.parametrize("index", [0, 1, 2, 3])
def test_table_layout_has_no_bin_label_and_every_object_on_the_table(index):
    scene = generate_scene(7, index, TABLE.model_copy(update={"camera_height_range_m": (0.6, 1.0)}))
    seg = scene.segmentation
    assert not np.any(seg == 0)  # no tote
    assert np.any(seg == -1)  # the table (and what lies beyond it)
    meta = scene.metadata
    assert meta["layout"] == "table" and meta["bin"] is None
    assert meta["table"]["objects"] in ("drop", "packed")
    x0, y0, x1, y1 = meta["table"]["box_m"]
    assert meta["objects"], "objects left on the table"
    for o in meta["objects"]:
        x, y, z = o["position"]
        assert x0 <= x <= x1 and y0 <= y <= y1 and z > 0
    z = _world_points(scene)[..., 2]
    assert np.all(z[seg >= 1] > -0.002)  # every object pixel above the table plane
    top = (seg == -1) & (np.abs(z) < 0.002)
    assert top.any()  # the table's top is visible and labelled background


def test_table_layout_draws_both_object_kinds_and_a_far_floor():
    cfg = TABLE.model_copy(update={"table": TableConfig(table_x_range_m=(0.6, 0.6), table_y_range_m=(0.5, 0.5),
                                                        table_height_range_m=(0.8, 0.8)),
                                   "camera_height_range_m": (1.0, 1.1)})
    kinds = set()
    floor_seen = False
    for i in range(6):
        scene = generate_scene(3, i, cfg)
        kinds.add(scene.metadata["table"]["objects"])
        z = _world_points(scene)[..., 2]
        floor_seen |= bool(np.any((scene.segmentation == -1) & (np.abs(z + 0.8) < 0.003)))
        assert scene.metadata["table"]["floor_below_m"] == pytest.approx(0.8)
    assert kinds == {"drop", "packed"}
    assert floor_seen  # a small table under a high camera shows the floor 0.8 m below it


# ----------------------------------------------------------------------------------- surroundings


def test_neighbouring_totes_are_containers_and_their_contents_objects():
    scene = generate_scene(4, 0, SMALL.model_copy(update={"surroundings": AROUND, **WIDE}))
    meta = scene.metadata
    sur = meta["surroundings"]
    assert len(sur["neighbours"]) == 4 and sur["table_m"] is None and sur["floor_below_m"] == 1.0
    seg = scene.segmentation
    p = _world_points(scene)
    ix, iy, _ = meta["bin"]["inner_size_m"]
    t = meta["bin"]["wall_thickness_m"]
    outside = (np.abs(p[..., 0]) > ix / 2 + t + 0.003) | (np.abs(p[..., 1]) > iy / 2 + t + 0.003)
    assert np.any((seg == 0) & outside)  # neighbouring totes: non-object, label 0 like the bin
    main = [o for o in meta["objects"] if "container" not in o]
    others = [o for o in meta["objects"] if "container" in o]
    assert [o["id"] for o in main] == list(range(1, len(main) + 1))
    assert others and all(1 <= o["container"] <= 4 for o in others)
    assert all(o["id"] > len(main) for o in others)
    for o in main:
        assert abs(o["position"][0]) <= ix / 2 and abs(o["position"][1]) <= iy / 2
    # the floor lies 1 m under the tote's floor: camera distance > 2 m there
    floor = (seg == -1) & (np.abs(p[..., 2] + 1.0 + t) < 0.003)
    assert floor.any() and scene.depth_clean[floor].min() > 1.9


def test_neighbour_contents_can_be_background():
    cfg = SMALL.model_copy(update={"surroundings": AROUND.model_copy(update={"contents_label": "background"}), **WIDE})
    scene = generate_scene(4, 0, cfg)
    meta = scene.metadata
    assert meta["surroundings"]["neighbour_objects"] > 0
    assert all("container" not in o for o in meta["objects"])
    seg = scene.segmentation
    p = _world_points(scene)
    ix, iy, _ = meta["bin"]["inner_size_m"]
    outside = (np.abs(p[..., 0]) > ix / 2 + 0.02) | (np.abs(p[..., 1]) > iy / 2 + 0.02)
    assert not np.any((seg >= 1) & outside)  # no object label outside the main tote
    # the neighbours' objects are there in the depth: background pixels above the totes' floors
    assert np.any((seg == -1) & outside & (p[..., 2] > 0.01))


def test_surroundings_table_lies_under_the_totes():
    cfg = SMALL.model_copy(update={"surroundings": AROUND.model_copy(update={"table_probability": 1.0,
                                                                              "neighbours": (0, 0)}), **WIDE})
    scene = generate_scene(2, 1, cfg)
    sur = scene.metadata["surroundings"]
    assert sur["neighbours"] == [] and sur["table_m"] is not None
    z = _world_points(scene)[..., 2]
    t = scene.metadata["bin"]["wall_thickness_m"]
    assert np.any((scene.segmentation == -1) & (np.abs(z + t) < 0.002))  # the table top at the tote's base


# ------------------------------------------------------------------------------------- determinism


@pytest.mark.parametrize("update", [{"layout": "table"}, {"surroundings": SurroundingsConfig()},
                                    {"layout": "mixed", "surroundings": SurroundingsConfig()}])
def test_new_options_are_deterministic(update, tmp_path):
    cfg = SMALL.model_copy(update=update)
    a, b = generate_scene(9, 2, cfg), generate_scene(9, 2, cfg)
    assert _arrays_equal(a, b)
    assert json.dumps(a.metadata) == json.dumps(b.metadata)
    write_scene(tmp_path / "a", a)
    write_scene(tmp_path / "b", b)
    for suffix in (".npz", ".json"):
        name = f"scene_00002{suffix}"
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    loaded = load_scene(tmp_path / "a" / "scene_00002.npz")
    assert np.array_equal(loaded.segmentation, a.segmentation)


def test_surroundings_leave_the_camera_and_the_tote_as_without_them():
    plain = generate_scene(6, 3, SMALL)
    around = generate_scene(6, 3, SMALL.model_copy(update={"surroundings": SurroundingsConfig()}))
    assert np.array_equal(plain.T_world_camera, around.T_world_camera)
    assert plain.metadata["camera"] == around.metadata["camera"]
    assert plain.metadata["bin"] == around.metadata["bin"]
    assert plain.metadata["settle"]["dropped"] == around.metadata["settle"]["dropped"]


def test_defaults_leave_the_new_settings_out_of_the_dump():
    for cfg in (SceneConfig(), SceneConfig(layout="packed"), SceneConfig(layout="mixed")):
        dump = cfg.model_dump(mode="json")
        assert "table" not in dump and "surroundings" not in dump
    assert "table" in SceneConfig(layout="table").model_dump(mode="json")
    assert "surroundings" in SceneConfig(surroundings=SurroundingsConfig()).model_dump(mode="json")
    scene = generate_scene(5, 0, SMALL)
    assert "table" not in scene.metadata and "surroundings" not in scene.metadata


# --------------------------------------------------------------------------- camera and intrinsics


def test_camera_heights_and_tilts_of_real_cells_are_ranges():
    cfg = SMALL.model_copy(update={"camera_height_range_m": (0.4, 1.2), "camera_tilt_range_deg": (0.0, 20.0),
                                   "n_objects": (1, 1)})
    for i in range(4):
        cam = generate_scene(1, i, cfg).metadata["camera"]
        assert 0.4 <= cam["height_m"] <= 1.2 and 0.0 <= cam["tilt_deg"] <= 20.0


def test_focal_ref_gives_16_9_realsense_intrinsics():
    ns = argparse.Namespace(width=320, height=180, objects_dir=None, families=None, min_objects=1, max_objects=2,
                            no_noise=True, renderer="tiny", layout="drop", focal_ref=0.72)
    cfg = config_from_args(ns)
    scene = generate_scene(0, 0, cfg)
    assert scene.depth.shape == (180, 320)
    fx = scene.metadata["camera"]["fx"]
    assert 0.95 * 0.72 * 320 <= fx <= 1.05 * 0.72 * 320  # a 1280x720 D4xx colour stream (fx 917) binned by 4
    assert abs(scene.metadata["camera"]["cy"] - 89.5) <= 5


# -------------------------------------------------------------------------------------- bad settings


def test_bad_new_settings_are_refused():
    with pytest.raises(ValidationError, match="surroundings are for the tote layouts"):
        SceneConfig(layout="table", surroundings=SurroundingsConfig())
    with pytest.raises(ValidationError, match="neighbours"):
        SurroundingsConfig(neighbours=(0, 5))
    with pytest.raises(ValidationError):
        SurroundingsConfig(neighbour_count=(1, 2))  # typo: extra keys are refused
    with pytest.raises(ValidationError, match="table sizes"):
        TableConfig(table_x_range_m=(0.0, 1.0))
    base = dict(width=64, height=48, objects_dir=None, families=None, min_objects=1, max_objects=2, no_noise=True,
                renderer="tiny", layout="drop")
    with pytest.raises(InputError, match="--neighbour-contents needs --surroundings"):
        config_from_args(argparse.Namespace(**base, surroundings=False, neighbour_contents="background"))
    with pytest.raises(InputError, match="--focal-ref"):
        config_from_args(argparse.Namespace(**base, focal_ref=-1.0))
    with pytest.raises(InputError, match="surroundings are for the tote layouts"):
        config_from_args(argparse.Namespace(**{**base, "layout": "table"}, surroundings=True))
