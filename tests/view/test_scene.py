"""The 3D view (issue 19): the scene is built and checked without a browser or a server; the viser
rendering (the ``viz`` extra) writes a self-contained HTML file."""

import json

import numpy as np
import pytest

from multicup.cli import main
from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.geometry.transforms import default_T_world_camera
from multicup.view.scene3d import (
    ACTIVE_COLOR,
    ALTERNATIVE_COLOR,
    CUP_LENGTH_M,
    DISABLED_COLOR,
    build_scene,
    cup_clearance,
    cylinder_mesh,
    scene_summary,
)
from tests.conftest import write_frame_files

# every case here: no child process outlives it (tests/conftest.py no_process_left)
pytestmark = pytest.mark.usefixtures("no_process_left")

W, H = 160, 120
K = Intrinsics(150.0, 150.0, (W - 1) / 2, (H - 1) / 2, W, H)
T = default_T_world_camera()  # world z = -camera z: a surface at depth d lies at world z = -d


def _step_depth():
    """A floor 0.5 m below the camera, with its right half (columns >= 80) 2 cm further down."""
    depth = np.full((H, W), 0.5, np.float32)
    depth[:, W // 2:] = 0.52
    return depth


def _grasp(x_cups, active, z=-0.5):
    """A grasp facing the camera (gripper axis = world +z) with cups at x = ``x_cups``, y = 0."""
    centres = [[x, 0.0, z] for x in x_cups]
    return {"position": [float(np.mean(x_cups)), 0.0, z], "rotation": np.eye(3).tolist(), "cup_centers": centres,
            "active_cups": active, "n_objects": 1, "scores": {"max_normal_error_deg": 1.5},
            "seal": {"reasons": ["sealed" if a else "disabled" for a in active]}}


def _plan():
    # pixel column 80 of the 0.5 m floor is x = 0.5 * (80 - 79.5) / 150 ~ 0: cups at x < 0 are on the upper half
    best = _grasp([-0.06, -0.03, 0.03, 0.06], [True, True, False, False])
    alts = [_grasp([-0.05, -0.02, 0.02, 0.05], [True, False, True, False]) for _ in range(7)]
    return {"mode": "multi", "best": best, "alternatives": alts}


@pytest.fixture(scope="module")
def scene():
    depth = _step_depth()
    return build_scene(_plan(), depth, K, T, np.full((H, W), 0.8, np.float32), cup_radius=0.01, n_cups=4,
                       max_points=5000, alternatives=3)


def test_cups_of_the_best_grasp_and_their_colours(scene):
    best = scene.cups_of("best")
    assert [c.index for c in best] == [0, 1, 2, 3]
    assert [c.active for c in best] == [True, True, False, False]
    assert {c.color for c in best if c.active} == {ACTIVE_COLOR}
    assert {c.color for c in best if not c.active} == {DISABLED_COLOR}
    assert all(c.opacity == 1.0 for c in best if c.active) and all(c.opacity < 1 for c in best if not c.active)
    assert [c.seal for c in best] == ["sealed", "sealed", "disabled", "disabled"]
    assert ACTIVE_COLOR != DISABLED_COLOR != ALTERNATIVE_COLOR


def test_clearances_show_how_far_the_disabled_cups_hang_over_the_step(scene):
    """Active cups sit on the 0.5 m floor (clearance 0); the disabled ones hang 2 cm over the lower half."""
    clear = [c.clearance_m for c in scene.cups_of("best")]
    np.testing.assert_allclose(clear, [0.0, 0.0, 0.02, 0.02], atol=1e-4)
    assert scene_summary(scene)["clearance_mm"] == [0.0, 0.0, 20.0, 20.0]
    assert any("cup 2 disabled, clearance 20.0 mm" == lb.text for lb in scene.labels)


def test_alternatives_show_their_active_cups_only(scene):
    alt = [c for c in scene.cups if c.grasp != "best"]
    assert len({c.grasp for c in alt}) == 3  # alternatives=3 of 7
    assert all(c.active and c.color == ALTERNATIVE_COLOR for c in alt) and len(alt) == 3 * 2


def test_points_frames_axis_and_frustum(scene):
    (cloud,) = scene.points
    assert 0 < len(cloud.positions) <= 5000 and cloud.colors.shape == (len(cloud.positions), 3)
    assert cloud.colors.dtype == np.uint8
    np.testing.assert_allclose(np.sort(np.unique(np.round(cloud.positions[:, 2], 4))), [-0.52, -0.5], atol=1e-4)
    names = {f.name for f in scene.frames}
    assert names == {"/world", "/camera", "/best/tcp"}
    lines = {ln.name: ln.segments for ln in scene.lines}
    assert lines["/camera/frustum"].shape == (8, 2, 3)
    top, tcp = lines["/best/approach"][0]
    np.testing.assert_allclose(tcp, [0.0, 0.0, -0.5], atol=1e-6)
    np.testing.assert_allclose(top - tcp, [0, 0, 0.15], atol=1e-6)  # along +n_g: approach is along -n_g
    assert lines["/alternatives/approach"].shape == (3, 2, 3)
    assert any("tilt 0.0 deg" in lb.text and "<= 1.5 deg" in lb.text for lb in scene.labels)


def test_cylinder_mesh_and_clearance_known_answers():
    v, f = cylinder_mesh(np.array([1.0, 2.0, 3.0]), np.array([0.0, 1.0, 0.0]), 0.01, CUP_LENGTH_M, segments=12)
    assert v.shape == (26, 3) and f.shape == (48, 3) and f.max() == 25
    np.testing.assert_allclose(np.linalg.norm(v[:12] - [1, 2, 3], axis=1), 0.01, rtol=1e-5)
    np.testing.assert_allclose(v[:, 1].max() - 2.0, CUP_LENGTH_M, rtol=1e-5)
    assert cup_clearance(np.array([[5.0, 5.0, 5.0]]), np.zeros(3), np.array([0, 0, 1.0]), 0.01) is None
    poke = np.array([[0.0, 0.0, 0.003]])
    assert cup_clearance(poke, np.zeros(3), np.array([0, 0, 1.0]), 0.01) == pytest.approx(-0.003)


def test_build_scene_refusals():
    depth = _step_depth()
    with pytest.raises(InputError, match="one size"):
        build_scene(_plan(), depth, K, T, np.zeros((10, 10)), 0.01)
    with pytest.raises(InputError, match="no valid pixel"):
        build_scene(_plan(), np.zeros_like(depth), K, T, np.zeros_like(depth), 0.01)
    with pytest.raises(InputError, match="the gripper has 2 cups"):
        build_scene(_plan(), depth, K, T, np.zeros_like(depth), 0.01, n_cups=2)
    bad = _plan()
    del bad["best"]["rotation"]
    with pytest.raises(InputError, match="plan best lacks"):
        build_scene(bad, depth, K, T, np.zeros_like(depth), 0.01)
    empty = build_scene({"mode": "none", "best": None, "alternatives": []}, depth, K, T, np.zeros_like(depth), 0.01)
    assert empty.cups == [] and len(empty.points) == 1


# --- from a plan folder ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def plan_dir(tmp_path_factory):
    d = write_frame_files(tmp_path_factory.mktemp("frame"))
    out = d / "plan"
    assert main([str(a) for a in ["plan", "--depth", d / "depth.npy", "--intrinsics", d / "K.txt", "--camera-pose",
                                  d / "pose.txt", "--affordance", d / "aff.npy", "--gripper", "four-cup",
                                  "--out", out]]) == 0
    return out


def test_a_plan_folder_gives_its_scene(plan_dir):
    from multicup.cli.view import load_view

    scene, plan = load_view(plan_dir, alternatives=2)
    best = scene.cups_of("best")
    assert len(best) == 4 and [c.active for c in best] == plan["best"]["active_cups"]
    assert sum(c.active for c in best) == plan["best"]["n_active"]
    np.testing.assert_allclose([c.center for c in best], plan["best"]["cup_centers"])
    for c in best:
        if c.active:  # an active cup sits on the surface it was planned on
            assert abs(c.clearance_m) < 0.003
    assert plan["inputs"]["depth_sha256"] and plan["inputs"]["image_size"] == [640, 480]


def test_view_refusals(plan_dir, tmp_path, capsys):
    def refused(argv, words):
        rc = main(["view", *map(str, argv)])
        err = capsys.readouterr().err
        assert rc == 2 and words in err and len(err.strip().splitlines()) == 1, err

    pytest.importorskip("viser", reason="the viz extra (viser) is not installed: pip install -e '.[viz]'")
    refused([tmp_path / "nothing"], "plan folder not found")
    refused([tmp_path], "has no plan.json")
    (tmp_path / "plan.json").write_text(json.dumps({"mode": "multi", "best": None}))
    refused([tmp_path], "records no 'inputs'")
    refused([plan_dir, "--out", tmp_path / "v.png"], "must end with .html")
    doc = json.loads((plan_dir / "plan.json").read_text())
    changed = tmp_path / "changed"
    changed.mkdir()
    depth = np.load(doc["inputs"]["depth"])
    np.save(changed / "depth.npy", depth + 0.001)
    doc["inputs"]["depth"] = str(changed / "depth.npy")
    (changed / "plan.json").write_text(json.dumps(doc))
    refused([changed], "has changed since the plan")
    assert not (tmp_path / "v.png").exists()


def test_view_writes_a_self_contained_html_file(plan_dir, tmp_path, capsys):
    pytest.importorskip("viser", reason="the viz extra (viser) is not installed: pip install -e '.[viz]'")
    out = tmp_path / "view.html"
    assert main(["view", str(plan_dir), "--out", str(out)]) == 0
    text = out.read_text()
    assert text.startswith("<!doctype html>") and "window.__VISER_EMBED_DATA__=" in text
    assert "<script src=" not in text and '<link rel="stylesheet"' not in text  # nothing loaded from elsewhere
    stdout = capsys.readouterr().out
    assert "disabled cups" in stdout and "wrote" in stdout
    assert "Websocket" not in stdout and "Server stopped" not in stdout  # viser's banner is not printed for a file


def test_the_view_is_served_on_a_loopback_port(scene):
    """What ``multicup view DIR`` does without --out: the page answers on 127.0.0.1 (port 0: a free one)."""
    pytest.importorskip("viser", reason="the viz extra (viser) is not installed: pip install -e '.[viz]'")
    import urllib.request

    from multicup.view.render import serve

    server = serve(scene, "127.0.0.1", 0)
    try:
        port = server.get_port()
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as r:
            assert r.status == 200 and b"<html" in r.read().lower()
    finally:
        server.stop()


def test_a_demo_folder_gives_its_scene(tmp_path):
    """``multicup demo``'s set: plan.json's inputs name scene.npz and affordance.png beside it."""
    from multicup.cli.view import load_view
    from multicup.view.pictures import affordance_png

    depth = _step_depth()
    np.savez_compressed(tmp_path / "scene.npz", depth=depth, depth_clean=depth, segmentation=np.zeros((H, W), np.int32),
                        intrinsics=K.matrix, T_world_camera=T)
    (tmp_path / "affordance.png").write_bytes(affordance_png(np.full((H, W), 0.8, np.float32)))
    doc = _plan() | {"gripper": "four-cup", "T_world_camera": T.tolist(),
                     "inputs": {"source": "multicup demo", "scene": "scene.npz", "affordance": "affordance.png",
                                "gripper": "four-cup"}}
    (tmp_path / "plan.json").write_text(json.dumps(doc))
    scene, _ = load_view(tmp_path, alternatives=0)
    assert [c.active for c in scene.cups] == [True, True, False, False]  # no alternatives drawn
    np.testing.assert_allclose([c.clearance_m for c in scene.cups], [0, 0, 0.02, 0.02], atol=1e-4)
    (tmp_path / "scene.npz").unlink()
    with pytest.raises(InputError, match="has no scene.npz"):
        load_view(tmp_path)
