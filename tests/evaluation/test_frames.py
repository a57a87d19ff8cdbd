"""The frames benchmark: the reader, the figures on known answers, the report and the command end to end."""

import io
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import multicup.datasets.procedural as P
from multicup.affordance.source import SourceMaps
from multicup.cli import main
from multicup.datasets.frames import RealFrame, read_frames, read_support
from multicup.errors import InputError
from multicup.evaluation.frames import (
    CATEGORIES,
    categorise_cups,
    evaluate_frames,
    object_coverage,
    true_object_count,
    unlabelled_affordance,
)
from multicup.evaluation.frames_report import overlay_png, report_markdown, totals, write_frames_report
from multicup.geometry.camera import Intrinsics
from multicup.gripper import load_gripper
from multicup.planner.limits import cup_pixels
from multicup.types import Grasp, Observation, Plan

REPO = Path(__file__).resolve().parents[2]
REAL_LABELS = REPO / "data" / "labels" / "realsense_totes"


# --- a tiny labelled frame: two boxes on a floor (the floor is the support surface) ----------------------

@pytest.fixture(scope="module")
def scene():
    return P.two_boxes_scene()


def write_labelled_frame(d: Path, scene, name: str = "boxes", *, manifest: bool = True, extra: dict | None = None,
                         depth_scale: float = 1e-4) -> Path:
    """Depth (PNG in ``depth_scale`` units), intrinsics.json, camera pose, colour; instances (box i -> i + 1) and support
    (floor = 1, a 20 px band at the left edge = 2) in ``d / "labels"``; the manifest there too."""
    d.mkdir(parents=True, exist_ok=True)
    obs = scene.observation
    K = obs.intrinsics
    Image.fromarray(np.rint(obs.depth / depth_scale).astype(np.uint16)).save(d / f"{name}.depth.png")
    (d / "intrinsics.json").write_text(json.dumps({"fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy}))
    np.savetxt(d / "pose.txt", obs.T_world_camera)
    Image.fromarray(np.full(obs.depth.shape + (3,), 90, np.uint8)).save(d / f"{name}.color.png")
    lab = d / "labels"
    lab.mkdir(exist_ok=True)
    Image.fromarray((scene.segmentation + 1).astype(np.uint16)).save(lab / f"{name}.instances.png")
    support = np.where(scene.segmentation < 0, 1, 0).astype(np.uint8)
    support[:, :20] = 2
    Image.fromarray(support).save(lab / f"{name}.support.png")
    if manifest:
        entry = {"name": name, "depth": f"{name}.depth.png", "depth_scale": depth_scale, "intrinsics": "intrinsics.json",
                 "color": f"{name}.color.png", "camera_pose": "pose.txt"} | (extra or {})
        import yaml

        (lab / "frames.yaml").write_text(yaml.safe_dump({"frames": [entry]}))
    return lab


def truth_maps(scene):
    return {"truth": lambda depth, K, T: SourceMaps(scene.affordance)}


# --- the reader -------------------------------------------------------------------------------------------

def test_reader_reads_the_manifest_and_the_labels(tmp_path, scene):
    lab = write_labelled_frame(tmp_path, scene)
    (fr,) = read_frames(tmp_path, lab)
    assert isinstance(fr, RealFrame) and fr.name == "boxes" and fr.labelled
    assert np.abs(fr.depth - scene.observation.depth).max() < 1e-4  # depth_scale 1e-4 honoured
    assert np.allclose(fr.T_world_camera, scene.observation.T_world_camera)
    assert fr.color.shape == (480, 640, 3) and fr.instances.dtype == np.int64 and fr.support.dtype == np.uint8
    assert set(np.unique(fr.instances)) == {0, 1, 2} and set(np.unique(fr.support)) == {0, 1, 2}


def test_reader_without_a_manifest_reads_every_depth_png(tmp_path, scene):
    write_labelled_frame(tmp_path, scene, manifest=False, depth_scale=1e-3)
    depth_mm = np.rint(scene.observation.depth * 1000).astype(np.uint16)
    depth_mm[0, 0] = 65535  # beyond 5 m: missing
    Image.fromarray(depth_mm).save(tmp_path / "boxes.depth.png")
    Image.fromarray(depth_mm).save(tmp_path / "other.depth.png")
    frames = read_frames(tmp_path)  # labels: the frames folder itself, where there are none
    assert [f.name for f in frames] == ["boxes", "other"]
    assert frames[0].color is not None and frames[1].color is None and not frames[0].labelled
    assert frames[0].depth[0, 0] == 0  # beyond max_depth_m
    assert np.abs(frames[0].depth - scene.observation.depth)[1:].max() <= 5e-4  # 0.001 m units
    assert read_frames(tmp_path, tmp_path / "labels")[0].labelled


@pytest.mark.parametrize("extra, match", [
    ({"depth": "missing.depth.png"}, r"frames\[0\]\.depth: file not found"),
    ({"depth_scale": -1}, r"frames\[0\]\.depth_scale: must be a number > 0"),
    ({"depth_scale": "mm"}, r"frames\[0\]\.depth_scale"),
    ({"max_depth_m": 0.1}, r"frames\[0\]\.max_depth_m: no depth reading"),
    ({"camera_pose": "nope.txt"}, r"frames\[0\]\.camera_pose: file not found"),
    ({"colour": "x.png"}, r"frames\[0\]\.colour is not a key"),
    ({"name": "a/b"}, r"frames\[0\]\.name"),
])
def test_reader_errors_name_the_key(tmp_path, scene, extra, match):
    lab = write_labelled_frame(tmp_path, scene, extra=extra)
    with pytest.raises(InputError, match=match):
        read_frames(tmp_path, lab)


def test_reader_errors_on_folders_and_labels(tmp_path, scene):
    with pytest.raises(InputError, match="frames folder not found"):
        read_frames(tmp_path / "nope")
    with pytest.raises(InputError, match="no frames.yaml and no"):
        read_frames(tmp_path)
    lab = write_labelled_frame(tmp_path, scene)
    Image.fromarray(np.full((480, 640), 3, np.uint8)).save(lab / "boxes.support.png")
    with pytest.raises(InputError, match="only 0"):
        read_frames(tmp_path, lab)
    with pytest.raises(InputError, match="is 2x2"):
        read_support(lab / "boxes.support.png", (2, 2))
    (lab / "frames.yaml").write_text("frames: []\n")
    with pytest.raises(InputError, match="non-empty list"):
        read_frames(tmp_path, lab)


# --- the figures, on known answers ------------------------------------------------------------------------

def _world_points(scene, pixels, depth=None):
    """World points at ``pixels`` (v, u) on the scene's depth (or at ``depth`` metres)."""
    obs = scene.observation
    vv, uu = np.array(pixels).T
    d = obs.depth[vv, uu] if depth is None else np.full(len(vv), depth)
    K = obs.intrinsics
    cam = np.stack([(uu - K.cx) * d / K.fx, (vv - K.cy) * d / K.fy, d], axis=1)
    return cam @ obs.T_world_camera[:3, :3].T + obs.T_world_camera[:3, 3]


def test_categorise_cups_on_known_pixels(scene):
    obs = scene.observation
    inst = scene.segmentation + 1
    support = np.where(scene.segmentation < 0, 1, 0).astype(np.uint8)
    support[:, :20] = 2
    box = tuple(np.argwhere(inst == 1)[0])
    pts = _world_points(scene, [box, (10, 300), (100, 5)])
    outside = _world_points(scene, [(240, 320)])[0] + [5.0, 0, 0]  # far beside the image
    behind = obs.T_world_camera[:3, 3] + [0, 0, 1.0]  # above the camera (behind it)
    pts = np.vstack([pts, outside, behind])
    assert cup_pixels(pts, obs.intrinsics, obs.T_world_camera)[:3].tolist() == [list(box), [10, 300], [100, 5]]
    cats = categorise_cups(pts, obs.intrinsics, obs.T_world_camera, inst, support)
    assert cats == ("object", "support", "container", "elsewhere", "elsewhere")
    assert categorise_cups(pts, obs.intrinsics, obs.T_world_camera, inst, None)[:3] == ("object", "elsewhere", "elsewhere")


def test_true_object_count_of_a_hand_made_grasp(scene):
    obs = scene.observation
    inst = scene.segmentation + 1
    b1, b2 = (tuple(np.argwhere(inst == k)[0]) for k in (1, 2))
    centres = _world_points(scene, [b1, b2, (10, 300)])

    def grasp(active, claimed):
        return Grasp("multi", centres.mean(0), np.eye(3), centres, np.array(active), claimed, (0,) * sum(active), 1.0)

    assert true_object_count(grasp([True, True, False], 2), obs.intrinsics, obs.T_world_camera, inst) == 2
    assert true_object_count(grasp([True, False, True], 2), obs.intrinsics, obs.T_world_camera, inst) == 1
    assert true_object_count(grasp([False, False, True], 1), obs.intrinsics, obs.T_world_camera, inst) == 0


def test_coverage_small_and_big_objects():
    K = Intrinsics(500.0, 500.0, 99.5, 99.5, 200, 200)
    depth = np.full((200, 200), 0.5, np.float32)  # a 10 mm cup: a disk of 10 px radius
    inst = np.zeros((200, 200), np.int64)
    inst[10:25, 10:25] = 1  # 15 x 15 px: smaller than the cup
    inst[60:160, 60:160] = 7  # 100 x 100 px
    aff = np.ones((200, 200), np.float32)
    ids, cov = object_coverage(aff, inst, depth, K, 0.01, 0.5)
    assert ids.tolist() == [1, 7] and cov.tolist() == [False, True]
    # exactly one cup footprint of affordable pixels is enough; one pixel less is not
    aff = np.zeros((200, 200), np.float32)
    dv, du = np.mgrid[-10:11, -10:11]
    aff[100 + dv[dv**2 + du**2 <= 100], 100 + du[dv**2 + du**2 <= 100]] = 0.9
    assert object_coverage(aff, inst, depth, K, 0.01, 0.5)[1].tolist() == [False, True]
    aff[100, 110] = 0.4
    assert object_coverage(aff, inst, depth, K, 0.01, 0.5)[1].tolist() == [False, False]
    assert object_coverage(aff, inst, np.zeros_like(depth), K, 0.01, 0.5)[1].tolist() == [False, False]


def test_unlabelled_fraction_is_exact():
    aff = np.zeros((4, 5), np.float32)
    aff[0, :] = 0.9  # 5 affordable pixels, 2 of them on no object
    aff[1, 0] = 0.5  # not above the threshold
    depth = np.ones((4, 5), np.float32)
    depth[0, 4] = 0  # invalid depth: not counted
    inst = np.zeros((4, 5), np.int64)
    inst[0, 1:3] = 3
    assert unlabelled_affordance(aff, depth, inst, 0.5) == (4, 2)


def test_a_plan_on_two_labelled_boxes(tmp_path, scene):
    lab = write_labelled_frame(tmp_path, scene)
    frames = read_frames(tmp_path, lab)
    seen = []
    res = evaluate_frames(frames, [load_gripper("two-cup")], ("truth",), maps_fns=truth_maps(scene),
                          on_plan=lambda *a: seen.append(a[2]), progress=seen.append)
    (row,) = res.plans
    assert row.mode == "multi" and row.best_cups == ("object", "object")
    assert row.claimed == row.true == 2 and row.agree
    assert len(row.all_cups) >= 2 and set(row.all_cups) <= set(CATEGORIES)
    assert row.plan_ms > 0 and row.plan_total_ms > 0 and seen == ["truth", "boxes"]
    (m,) = res.maps
    assert m.n_unlabelled == 0 and m.n_affordable == int((scene.affordance > 0.5).sum())
    (c,) = res.coverage
    assert c.n_objects == 2  # the truth's margin is one cup radius: a 20 mm wide strip, about one footprint
    t = totals(res)
    assert t["per_plan"]["two-cup / truth"]["landing_best"]["counts"]["object"] == 2
    assert t["per_plan"]["two-cup / truth"]["claimed_vs_true"] == {"grasps": 1, "agree": 1, "rate": 1.0}
    assert t["unlabelled"]["truth"]["fraction"] == 0.0
    md = report_markdown(res, "multicup evaluate ...", {})
    assert "| boxes | two-cup | truth | multi | 2 | 2 (1.00) | 0 (0.00) | 0 (0.00) | 0 (0.00) |" in md
    png = overlay_png(frames[0], _plan(frames[0], scene), 0.01, title="boxes")
    im = Image.open(io.BytesIO(png))
    assert im.size == (640, 480)
    written = write_frames_report(tmp_path / "out", res, {"overlays/boxes_two-cup.png": png}, "cmd")
    assert [p.name for p in written] == ["results.json", "boxes_two-cup.png", "report.md"]


def _plan(frame, scene):
    import multicup

    return multicup.plan(Observation(frame.depth, frame.intrinsics, frame.T_world_camera), scene.affordance, "two-cup")


def test_unlabelled_frames_report_na(tmp_path, scene):
    write_labelled_frame(tmp_path, scene, manifest=False, depth_scale=1e-3)
    frames = read_frames(tmp_path)  # no labels in the frames folder
    big = np.zeros((960, 1280), np.float32)
    res = evaluate_frames(frames, [load_gripper("two-cup")], ("truth",), maps_fns=truth_maps(scene))
    (row,) = res.plans
    assert row.best_cups is None and row.true is None and row.agree is None and res.coverage == ()
    md = report_markdown(res, "cmd", {})
    assert "Totals: n/a (no frame has instance labels)." in md
    assert totals(res)["unlabelled"]["truth"]["fraction"] is None
    # a large frame's overlay is scaled down to 960 px
    K = Intrinsics(1000.0, 1000.0, 639.5, 479.5, 1280, 960)
    fr = RealFrame("big", big + 0.5, K, frames[0].T_world_camera)
    empty = Plan("none", None, [], {}, {}, "two-cup", frames[0].T_world_camera)
    assert Image.open(io.BytesIO(overlay_png(fr, empty, 0.01))).size == (960, 720)


# --- the command ------------------------------------------------------------------------------------------

def test_cli_end_to_end(tmp_path, scene):
    lab = write_labelled_frame(tmp_path / "frames", scene)
    out = tmp_path / "out"
    rc = main(["evaluate", "--dataset", "frames", "--path", str(tmp_path / "frames"), "--labels", str(lab),
               "--gripper", "two-cup", "--out", str(out)])
    assert rc == 0
    report = (out / "report.md").read_text()
    assert "## Coverage" in report and "| **total** | two-cup | 2 |" in report
    data = json.loads((out / "results.json").read_text())
    assert data["backends"] == ["model", "analytic"] and len(data["plans"]) == 2
    assert set(data["totals"]["coverage"]["two-cup"]["backends"]) == {"model", "analytic"}
    assert data["overlays"] == {"boxes_two-cup": "overlays/boxes_two-cup.png"}
    assert (out / "overlays" / "boxes_two-cup.png").stat().st_size > 1000
    for row in data["plans"]:
        assert len(row["all_cups"]) >= len(row["best_cups"]) and set(row["all_cups"]) <= set(CATEGORIES)


@pytest.mark.parametrize("argv, match", [
    (["--dataset", "frames", "--path", "NOPE"], "frames folder not found"),
    (["--dataset", "frames", "suction-fcn", "--path", "A", "B"], "run it and suction-fcn as separate calls"),
    (["--dataset", "frames", "--path", "A", "--labels", "L1", "L2"], "one --labels per frames --path"),
    (["--dataset", "suction-fcn", "--path", "A", "--labels", "L"], "--labels is for --dataset frames"),
])
def test_cli_refuses_in_one_line(tmp_path, capsys, argv, match):
    argv = [a.replace("NOPE", str(tmp_path / "nope")) for a in argv]
    assert main(["evaluate", *argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert match in err and len(err.splitlines()) == 1


# --- the real frames --------------------------------------------------------------------------------------

def test_real_labelled_frame_analytic(shared_data):
    frames_dir = shared_data / "realsense_totes"
    if not (frames_dir / "intrinsics.json").exists():
        pytest.skip(f"real frames not found at {frames_dir} (set MULTICUP_SHARED_DATA)")
    if not REAL_LABELS.is_dir():
        pytest.skip(f"no labels for the real frames at {REAL_LABELS}")
    labelled = [f for f in read_frames(frames_dir, REAL_LABELS) if f.labelled]
    if not labelled:
        pytest.skip(f"no frame in {REAL_LABELS} has instance labels yet")
    grippers = [load_gripper("two-cup"), load_gripper("four-cup")]
    res = evaluate_frames(labelled[:1], grippers, ("analytic",))
    assert len(res.plans) == 2 and len(res.coverage) == 2
    for row in res.plans:
        assert set(row.all_cups) <= set(CATEGORIES) and set(row.best_cups) <= set(CATEGORIES)
        assert row.mode != "none" or row.best_cups == ()
        assert len(row.all_cups) >= len(row.best_cups) and (row.claimed is None) == (row.mode == "none")
    t = totals(res)
    for v in t["per_plan"].values():
        for which in ("landing_best", "landing_all"):
            land = v[which]
            assert sum(land["counts"].values()) == land["cups"]
            assert all(f is None or 0 <= f <= 1 for f in land["fractions"].values())
    for c in res.coverage:
        assert 0 <= c.n_covered <= c.n_objects == res.frames[0].n_objects
    (m,) = res.maps
    assert 0 <= m.n_unlabelled <= m.n_affordable


def test_unknown_backend_is_refused(tmp_path, scene):
    frames = read_frames(tmp_path, write_labelled_frame(tmp_path, scene))
    with pytest.raises(InputError, match="backends must be among model, analytic"):
        evaluate_frames(frames, [load_gripper("two-cup")], ("oracle",))
    with pytest.raises(InputError, match="no function for backend 'model'"):
        evaluate_frames(frames, [load_gripper("two-cup")], ("model",), maps_fns=truth_maps(scene))
