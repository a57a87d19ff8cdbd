"""The synthetic-scene file format (write, read, list, resume) and the ``scenes generate`` command (the
dataset generator itself: ``tests/sim/test_dataset.py``)."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from multicup.datasets.synthetic import (
    FORMAT,
    SyntheticScene,
    ensure_manifest,
    is_complete,
    list_scenes,
    load_scene,
    missing_indices,
    scene_paths,
    write_scene,
)
from multicup.errors import InputError


def _handmade_scene(index: int = 0, h: int = 6, w: int = 8) -> SyntheticScene:
    """A tiny scene built in code (no PyBullet)."""
    rng = np.random.default_rng(index)
    depth_clean = rng.uniform(0.5, 0.9, (h, w)).astype(np.float32)
    depth = depth_clean.copy()
    depth[0, 0] = 0.0
    seg = np.zeros((h, w), dtype=np.int32)
    seg[2:4, 2:4] = 1
    seg[0, :] = -1
    T = np.diag([1.0, -1.0, -1.0, 1.0])
    T[2, 3] = 0.7
    K = np.array([[10.0, 0.0, 3.5], [0.0, 10.0, 2.5], [0.0, 0.0, 1.0]])
    metadata = {
        "format": FORMAT, "seed": 0, "index": index, "width": w, "height": h,
        "bin": {"inner_size_m": [0.4, 0.3, 0.13], "wall_thickness_m": 0.01},
        "camera": {"height_m": 0.7, "tilt_deg": 0.0},
        "objects": [{"id": 1, "family": "box", "name": "box", "size_m": [0.1, 0.1, 0.1], "mass_kg": 0.2,
                     "position": [0.0, 0.0, 0.05], "quaternion_xyzw": [0.0, 0.0, 0.0, 1.0]}],
    }
    return SyntheticScene(depth, depth_clean, seg, K, T, metadata)


# ------------------------------------------------------------------------------------------- format


def test_write_then_load_round_trips(tmp_path):
    scene = _handmade_scene(3)
    npz, js = write_scene(tmp_path, scene)
    assert (npz.name, js.name) == ("scene_00003.npz", "scene_00003.json")
    for path in (npz, js, tmp_path / "scene_00003"):
        back = load_scene(path)
        for key in ("depth", "depth_clean", "segmentation", "intrinsics", "T_world_camera"):
            a, b = getattr(scene, key), getattr(back, key)
            assert a.dtype == b.dtype and np.array_equal(a, b), key
        assert back.metadata == scene.metadata
    assert back.index == 3 and back.camera.fx == 10.0 and not back.depth.flags.writeable
    # the npz is a plain numpy archive
    with np.load(npz) as data:
        assert sorted(data.files) == sorted(["depth", "depth_clean", "segmentation", "intrinsics", "T_world_camera"])


def test_writing_twice_gives_byte_identical_files(tmp_path):
    a = write_scene(tmp_path / "a", _handmade_scene(1))
    b = write_scene(tmp_path / "b", _handmade_scene(1))
    for pa, pb in zip(a, b, strict=True):
        assert pa.read_bytes() == pb.read_bytes()


def test_scene_checks_shapes_and_ids():
    good = _handmade_scene()
    with pytest.raises(InputError, match="depth must be"):
        SyntheticScene(good.depth[:, :4], good.depth_clean, good.segmentation, good.intrinsics, good.T_world_camera,
                       good.metadata)
    with pytest.raises(InputError, match="T_world_camera"):
        SyntheticScene(good.depth, good.depth_clean, good.segmentation, good.intrinsics, np.eye(3), good.metadata)
    seg = good.segmentation.copy()
    seg[5, 5] = 7
    with pytest.raises(InputError, match="not in the objects list"):
        SyntheticScene(good.depth, good.depth_clean, seg, good.intrinsics, good.T_world_camera, good.metadata)
    with pytest.raises(InputError, match="format"):
        SyntheticScene(good.depth, good.depth_clean, good.segmentation, good.intrinsics, good.T_world_camera,
                       {**good.metadata, "format": "other/1"})


def test_missing_or_corrupt_files_raise_input_errors(tmp_path):
    npz, js = write_scene(tmp_path, _handmade_scene(0))
    js.unlink()
    with pytest.raises(InputError, match="not found"):
        load_scene(npz)
    write_scene(tmp_path, _handmade_scene(0))
    npz.write_bytes(b"not a zip file")
    with pytest.raises(InputError, match="corrupt scene arrays"):
        load_scene(npz)
    write_scene(tmp_path, _handmade_scene(0))
    js.write_text("{ truncated")
    with pytest.raises(InputError, match="corrupt scene metadata"):
        load_scene(js)
    with pytest.raises(InputError, match="not found"):
        load_scene(tmp_path / "scene_00099.npz")


def test_list_scenes_counts_only_complete_pairs(tmp_path):
    for i in (0, 1, 2, 10):
        write_scene(tmp_path, _handmade_scene(i))
    scene_paths(tmp_path, 1)[1].unlink()  # npz without json: incomplete
    (tmp_path / ".scene_00005.npz.abc.tmp").write_bytes(b"partial")  # a killed writer's temp file
    assert [p.name for p in list_scenes(tmp_path)] == ["scene_00000.npz", "scene_00002.npz", "scene_00010.npz"]
    assert missing_indices(tmp_path, 4) == [1, 3]
    assert missing_indices(tmp_path / "absent", 2) == [0, 1]
    assert is_complete(tmp_path, 2) and not is_complete(tmp_path, 1)
    with pytest.raises(InputError, match="not found"):
        list_scenes(tmp_path / "absent")


def test_manifest_refuses_other_settings(tmp_path):
    ensure_manifest(tmp_path, {"seed": 1, "config": {"width": 320}})
    ensure_manifest(tmp_path, {"seed": 1, "config": {"width": 320}})  # same: fine
    with pytest.raises(InputError, match="config.width"):
        ensure_manifest(tmp_path, {"seed": 1, "config": {"width": 640}})


# -------------------------------------------------------------------------- generation, resume, CLI

pybullet_needed = pytest.mark.skipif(
    __import__("importlib").util.find_spec("pybullet") is None, reason="needs pybullet (pip install multicup[sim])"
)


def _parser() -> argparse.ArgumentParser:
    from multicup.cli import scenes

    parser = argparse.ArgumentParser(prog="multicup")
    scenes.register(parser.add_subparsers(dest="command", required=True))
    return parser


def _small_config():
    from multicup.sim.scene_gen import SceneConfig

    return SceneConfig(width=96, height=72, n_objects=(2, 4))


@pybullet_needed
def test_generated_scene_round_trips_through_files(tmp_path):
    from multicup.sim.scene_gen import generate_scene

    scene = generate_scene(4, 2, _small_config())
    back = load_scene(write_scene(tmp_path, scene)[0])
    assert np.array_equal(back.depth, scene.depth) and np.array_equal(back.segmentation, scene.segmentation)
    assert back.metadata == json.loads(json.dumps(scene.metadata))
    assert back.metadata["format"] == "multicup-scene/1" and back.metadata["width"] == 96


@pybullet_needed
def test_cli_generate_writes_the_scenes(tmp_path, capsys):
    out = tmp_path / "scenes"
    args = _parser().parse_args(
        ["scenes", "generate", "--n", "2", "--out", str(out), "--seed", "1", "--width", "80", "--height", "60",
         "--families", "box,sphere", "--max-objects", "6"]
    )
    assert args.func(args) == 0
    assert [p.name for p in list_scenes(out)] == ["scene_00000.npz", "scene_00001.npz"]
    scene = load_scene(out / "scene_00001.json")
    assert scene.depth.shape == (60, 80) and {o["family"] for o in scene.objects} <= {"box", "sphere"}
    assert "2 scenes generated" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, match",
    [
        (["--n", "0"], "--n must be >= 1"),
        (["--n", "2", "--seed", "-3"], "--seed"),
        (["--n", "2", "--objects-dir", "/nonexistent/ycb"], "--objects-dir not found"),
        (["--n", "2", "--families", "box,ycb"], "ycb family needs objects_dir"),
        (["--n", "2", "--families", "box,cube"], "unknown object families"),
        (["--n", "2", "--min-objects", "9", "--max-objects", "3"], "n_objects"),
        (["--n", "2", "--width", "4"], "width"),
        (["--n", "2", "--families", " , "], "at least one family"),
        (["--n", "2", "--wall-slant", "10,70"], "bin_wall_slant_range_deg"),
        (["--n", "2", "--camera-tilt", "0,85"], "camera_tilt_range_deg"),
        (["--n", "2", "--wall-height", "0.1,0.5", "--camera-height", "0.4,0.6"], "camera_height_range_m"),
    ],
)
def test_cli_bad_input_is_a_clear_input_error(tmp_path, argv, match):
    args = _parser().parse_args(["scenes", "generate", "--out", str(tmp_path / "out"), *argv])
    with pytest.raises(InputError, match=match):
        args.func(args)
    assert not (tmp_path / "out").exists()  # nothing written before the settings are checked


def test_cli_range_options_reach_the_scene(tmp_path):
    pytest.importorskip("pybullet")
    out = tmp_path / "slant"
    args = _parser().parse_args(
        ["scenes", "generate", "--n", "1", "--out", str(out), "--width", "80", "--height", "60", "--families", "box",
         "--max-objects", "5", "--wall-slant", "12,20", "--wall-height", "0.2,0.25", "--camera-tilt", "30,35"]
    )
    assert args.func(args) == 0
    meta = load_scene(out / "scene_00000.json").metadata
    assert 12 <= meta["bin"]["wall_slant_deg"] <= 20 and 0.2 <= meta["bin"]["inner_size_m"][2] <= 0.25
    assert 30 <= meta["camera"]["tilt_deg"] <= 35


@pytest.mark.parametrize("text", ["10", "a,b", "20,10", "1,2,3", "nan,1"])
def test_cli_range_option_needs_two_ordered_numbers(text, capsys):
    with pytest.raises(SystemExit):
        _parser().parse_args(["scenes", "generate", "--n", "1", "--out", "x", "--wall-slant", text])
    assert "expected" in capsys.readouterr().err


def test_cli_refuses_an_output_file(tmp_path):
    pytest.importorskip("pybullet")
    target = tmp_path / "file"
    target.write_text("x")
    args = _parser().parse_args(["scenes", "generate", "--n", "1", "--out", str(target)])
    with pytest.raises(InputError, match="must be a folder"):
        args.func(args)


def test_scenes_command_registers_generate():
    parser = _parser()
    args = parser.parse_args(["scenes", "generate", "--n", "5", "--out", "x"])
    assert callable(args.func) and args.n == 5 and args.width == 320 and args.height == 240
    with pytest.raises(SystemExit):
        parser.parse_args(["scenes"])  # an action is required
