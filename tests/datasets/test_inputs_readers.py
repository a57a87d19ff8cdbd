"""The inputs people have: (H, W, 1) depth arrays, autolab .intr files, GraspNet / SuctionNet meta.mat, the
nested GraspNet / SuctionNet layout (issue 19). Fixtures are written here; the real GraspNet frame in
shared/data is used when present."""

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from PIL import Image

import multicup.datasets.procedural as P
from multicup.cli import main
from multicup.datasets import graspnet
from multicup.datasets.files import intrinsics_depth_scale, read_depth, read_graspnet_meta, read_intrinsics
from multicup.errors import InputError
from tests.conftest import write_frame_files

W, H = 640, 480


def _intr_dict(K, width=W, height=H):
    """An autolab ``CameraIntrinsics.save`` document (``_K`` is written as 0 upstream)."""
    return {"_frame": "primesense_overhead", "_fx": K[0, 0], "_fy": K[1, 1], "_cx": K[0, 2], "_cy": K[1, 2],
            "_skew": 0.0, "_height": height, "_width": width, "_K": 0}


@pytest.fixture(scope="module")
def frame(tmp_path_factory):
    d = write_frame_files(tmp_path_factory.mktemp("frame"))
    K = np.loadtxt(d / "K.txt")
    np.save(d / "depth_hw1.npy", np.load(d / "depth.npy")[..., None])  # autolab DepthImage layout
    (d / "camera.intr").write_text(json.dumps(_intr_dict(K)))
    depth_mm = np.rint(np.load(d / "depth.npy") * 1000).astype(np.uint16)
    Image.fromarray(depth_mm).save(d / "depth_mm.png")
    scipy.io.savemat(d / "meta.mat", {"intrinsic_matrix": K, "factor_depth": np.array([[1000.0]]),
                                      "cls_indexes": np.array([[1, 2]])})
    return d


def _plan(tmp_path, *args, affordance=None):
    """``multicup plan`` with the frame's affordance file (``aff.npy`` beside the depth: no backend to run)."""
    out = tmp_path / "out"
    aff = affordance or Path(str(args[1])).parent / "aff.npy"
    rc = main([str(a) for a in ["plan", *args, "--affordance", aff, "--out", out]])
    return rc, out


# --- known answers ---------------------------------------------------------------------------------------


def test_hw1_depth_is_squeezed(frame):
    assert read_depth(frame / "depth_hw1.npy").shape == (H, W)


def test_intr_file_gives_the_same_intrinsics_as_the_matrix(frame):
    a = read_intrinsics(frame / "camera.intr", W, H)
    assert a == read_intrinsics(frame / "K.txt", W, H)


def test_meta_mat_gives_intrinsics_and_depth_scale(frame):
    assert read_intrinsics(frame / "meta.mat", W, H) == read_intrinsics(frame / "K.txt", W, H)
    assert intrinsics_depth_scale(frame / "meta.mat") == pytest.approx(1e-3)
    assert intrinsics_depth_scale(frame / "K.txt") is None
    K, factor, ids = read_graspnet_meta(frame / "meta.mat")
    assert K.shape == (3, 3) and factor == 1000.0 and ids.tolist() == [1, 2]


def test_plan_reads_an_hw1_array_and_an_intr_file(frame, tmp_path, capsys):
    rc, out = _plan(tmp_path, "--depth", frame / "depth_hw1.npy", "--intrinsics", frame / "camera.intr",
                    "--camera-pose", frame / "pose.txt")
    assert rc == 0, capsys.readouterr().err
    data = json.loads((out / "plan.json").read_text())
    assert data["mode"] == "multi" and data["best"]["n_objects"] == 2


def test_plan_takes_the_depth_scale_from_meta_mat(frame, tmp_path, capsys):
    """No --depth-scale: meta.mat's factor_depth (1000) makes the millimetre PNG metric."""
    rc, out = _plan(tmp_path, "--depth", frame / "depth_mm.png", "--intrinsics", frame / "meta.mat",
                    "--camera-pose", frame / "pose.txt")
    assert rc == 0, capsys.readouterr().err
    data = json.loads((out / "plan.json").read_text())
    assert data["mode"] == "multi"
    assert data["best"]["position"][2] == pytest.approx(0.05, abs=0.005)  # the box tops are 50 mm high


def test_real_graspnet_frame_with_its_meta_mat(shared_data, tmp_path, capsys):
    """The frame of the issue: GraspNet's depth.png and meta.mat, no --depth-scale (the affordance: the
    workspace mask, so that no backend runs)."""
    d = shared_data / "graspnet_example"
    if not (d / "meta.mat").exists():
        pytest.skip(f"GraspNet example frame not found at {d} (set MULTICUP_SHARED_DATA)")
    intr = read_intrinsics(d / "meta.mat", 1280, 720)
    assert intr.fx == pytest.approx(631.54864502) and intr.cy == pytest.approx(366.49904066)
    assert intrinsics_depth_scale(d / "meta.mat") == pytest.approx(1e-3)
    mask = np.asarray(Image.open(d / "workspace_mask.png"), bool)
    np.save(tmp_path / "aff.npy", np.where(mask, 0.9, 0.0).astype(np.float32))
    rc, out = _plan(tmp_path, "--depth", d / "depth.png", "--intrinsics", d / "meta.mat", affordance=tmp_path / "aff.npy")
    assert rc == 0, capsys.readouterr().err
    data = json.loads((out / "plan.json").read_text())
    assert data["mode"] in ("multi", "single") and data["inputs"]["depth_scale"] == pytest.approx(1e-3)
    assert 0.2 < -data["best"]["position"][2] < 1.6  # metric: the table lies 0.23 .. 1.59 m from the camera


# --- exceptions ------------------------------------------------------------------------------------------


def _write_json(p, obj):
    p.write_text(json.dumps(obj))
    return p


@pytest.mark.parametrize("edit, words", [
    (lambda d: d.pop("_cy"), "'_cy'"),
    (lambda d: d.update(_fx="525"), "'_fx' must be a number"),
    (lambda d: d.update(_width=1280, _height=720), "1280x720 image"),
    (lambda d: d.update(_fx=-1.0), "focal"),
])
def test_bad_intr_files(frame, tmp_path, edit, words):
    d = _intr_dict(np.loadtxt(frame / "K.txt"))
    edit(d)
    with pytest.raises(InputError, match=words):
        read_intrinsics(_write_json(tmp_path / "bad.intr", d), W, H)


def test_intr_that_is_not_json(tmp_path):
    (tmp_path / "x.intr").write_text("fx 525")
    with pytest.raises(InputError, match="cannot read intrinsics"):
        read_intrinsics(tmp_path / "x.intr", W, H)


@pytest.mark.parametrize("content, words", [
    ({"factor_depth": np.array([[1000.0]])}, "no 'intrinsic_matrix'"),
    ({"intrinsic_matrix": np.eye(3)}, "no 'factor_depth'"),
    ({"intrinsic_matrix": np.eye(4), "factor_depth": 1000.0}, "3x3"),
    ({"intrinsic_matrix": np.eye(3), "factor_depth": 0.0}, "factor_depth must be > 0"),
    ({"intrinsic_matrix": np.eye(3), "factor_depth": np.array([1.0, 2.0])}, "one number"),
])
def test_bad_meta_mat(tmp_path, content, words):
    scipy.io.savemat(tmp_path / "meta.mat", content)
    with pytest.raises(InputError, match=words):
        read_intrinsics(tmp_path / "meta.mat", W, H)


def test_meta_mat_that_is_not_a_mat_file(tmp_path):
    (tmp_path / "meta.mat").write_bytes(b"\xff\xfe not a MATLAB file" * 20)
    with pytest.raises(InputError, match="cannot read intrinsics .* MATLAB"):
        read_intrinsics(tmp_path / "meta.mat", W, H)


def test_cli_refuses_a_bad_intr_file_in_one_line(frame, tmp_path, capsys):
    bad = _write_json(tmp_path / "bad.intr", {"_fx": 1.0})
    rc, out = _plan(tmp_path, "--depth", frame / "depth_hw1.npy", "--intrinsics", bad)
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "'_fy'" in err and "Traceback" not in err
    assert not out.exists()


def test_hw2_depth_is_still_refused(tmp_path):
    np.save(tmp_path / "d.npy", np.ones((4, 5, 2), np.float32))
    with pytest.raises(InputError, match=r"2-D \(H, W\)"):
        read_depth(tmp_path / "d.npy")


# --- the nested GraspNet / SuctionNet layout -------------------------------------------------------------


def _small_frame():
    """A 160x120 tabletop with two boxes (metres) and its K."""
    K, T = P.look_down_camera(0.5, width=160, height_px=120, fx=150.0)
    s = P.render(P._boxes([(-0.025, 0.0), (0.025, 0.0)], [(0.04, 0.06, 0.05)] * 2), K, T)
    return s.observation.depth, K


def write_graspnet_tree(root, scenes=("scene_0000", "scene_0001"), cameras=("realsense", "kinect"), n=3):
    """A GraspNet / SuctionNet-style tree: ``root/scenes/<scene>/<camera>/{depth,rgb,meta}/NNNN.*``."""
    depth, K = _small_frame()
    mm = np.rint(depth * 1000).astype(np.uint16)
    for s in scenes:
        for c in cameras:
            cam = root / "scenes" / s / c
            for sub in ("depth", "rgb", "meta"):
                (cam / sub).mkdir(parents=True, exist_ok=True)
            for i in range(n):
                Image.fromarray(mm).save(cam / "depth" / f"{i:04d}.png")
                Image.fromarray(np.full(mm.shape + (3,), 128, np.uint8)).save(cam / "rgb" / f"{i:04d}.png")
                scipy.io.savemat(cam / "meta" / f"{i:04d}.mat", {"intrinsic_matrix": K.matrix,
                                                                 "factor_depth": np.array([[1000.0]])})
    return root


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    return write_graspnet_tree(tmp_path_factory.mktemp("graspnet"))


def test_find_frames_walks_scenes_cameras_and_frames(tree):
    refs = graspnet.find_frames(tree)
    assert len(refs) == 2 * 2 * 3
    assert refs[0].name == "scene_0000_kinect_0000" and refs[-1].name == "scene_0001_realsense_0002"
    limited = graspnet.find_frames(tree, cameras=("realsense",), limit_per_scene=1)
    assert [r.name for r in limited] == ["scene_0000_realsense_0000", "scene_0001_realsense_0000"]
    # from a scene or a camera folder as well
    assert len(graspnet.find_frames(tree / "scenes" / "scene_0001")) == 6
    assert len(graspnet.find_frames(tree / "scenes" / "scene_0001" / "kinect", limit_per_scene=2)) == 2


def test_a_nested_frame_loads_in_metres(tree):
    ref = graspnet.find_frames(tree, limit_per_scene=1)[0]
    fr = graspnet.load_frame(ref.folder, ref.index)
    depth, K = _small_frame()
    assert fr.observation.shape == (120, 160) and fr.factor_depth == 1000.0
    np.testing.assert_allclose(fr.observation.depth, depth, atol=6e-4)
    assert fr.color is not None and fr.color.shape == (120, 160, 3)


def test_find_frames_refusals(tree, tmp_path):
    with pytest.raises(InputError, match="not found"):
        graspnet.find_frames(tmp_path / "nothing")
    with pytest.raises(InputError, match=">= 1"):
        graspnet.find_frames(tree, limit_per_scene=0)
    assert graspnet.find_frames(tmp_path) == []


def test_evaluate_walks_the_nested_layout(tree, tmp_path, capsys):
    out = tmp_path / "eval"
    rc = main(["evaluate", "--dataset", "suctionnet", "--path", str(tree), "--limit", "1", "--camera", "realsense",
               "--gripper", "two-cup", "--no-refine", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    res = json.loads((out / "results.json").read_text())
    text = json.dumps(res)
    assert "scene_0000_realsense_0000" in text and "scene_0001_realsense_0000" in text
    assert "kinect" not in text and "scene_0000_realsense_0001" not in text


def test_evaluate_refuses_a_bad_limit(tree, tmp_path, capsys):
    rc = main(["evaluate", "--dataset", "suctionnet", "--path", str(tree), "--limit", "0", "--out", str(tmp_path / "e")])
    err = capsys.readouterr().err
    assert rc == 2 and "--limit" in err and len(err.strip().splitlines()) == 1


def test_a_damaged_nested_frame_is_skipped_with_its_name(tree, tmp_path):
    from multicup.evaluation.sources import suctionnet_frames

    bad = write_graspnet_tree(tmp_path / "g", scenes=("scene_0005",), cameras=("realsense",), n=2)
    (bad / "scenes" / "scene_0005" / "realsense" / "meta" / "0001.mat").write_bytes(b"junk")
    skipped = []
    frames = suctionnet_frames(bad, skipped)
    assert [f.name for f in frames] == ["scene_0005_realsense_0000"]
    assert skipped[0]["frame"] == "scene_0005_realsense_0001" and "MATLAB" in skipped[0]["reason"]


def test_affordance_takes_the_depth_scale_from_meta_mat(shared_data, tmp_path):
    """``multicup affordance`` reads the GraspNet frame's depth scale from its meta.mat (1 / factor_depth)."""
    from multicup.cli import main

    g = shared_data / "graspnet_example"
    if not (g / "meta.mat").exists():
        pytest.skip(f"the GraspNet example frame is not in {g}")
    out = tmp_path / "aff.png"
    assert main(["affordance", "--depth", str(g / "depth.png"), "--intrinsics", str(g / "meta.mat"),
                 "--backend", "analytic", "--out", str(out)]) == 0
    assert out.exists()
