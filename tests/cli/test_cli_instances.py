"""``multicup plan --instances``: the user's instance labels define the objects; bad label files give one
line, exit 2 and no output; a GraspNet-layout label PNG on the real GraspNet frame."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import multicup.datasets.procedural as P
from multicup.cli import main


@pytest.fixture(scope="module")
def flush(tmp_path_factory):
    """Two flush boxes with an affordance across their seam (one object to the clustering)."""
    d = tmp_path_factory.mktemp("flush")
    s = P.two_boxes_scene(gap=0.0)
    K, T = P.look_down_camera(0.6)
    union = P.render([P.Box(np.array([0.0, 0.0, 0.025]), np.array([0.08, 0.06, 0.05]))], K, T)
    np.save(d / "depth.npy", s.observation.depth)
    np.savetxt(d / "K.txt", s.observation.intrinsics.matrix)
    np.save(d / "aff.npy", union.affordance)
    lab = (s.segmentation + 1).astype(np.uint8)  # 0 floor, 1 and 2 the boxes
    Image.fromarray(lab).save(d / "label8.png")
    Image.fromarray(lab.astype(np.uint16) * 1000).save(d / "label16.png")
    np.save(d / "label.npy", lab.astype(np.int32))
    return d


def _plan(d: Path, out: Path, *extra) -> int:
    return main([str(x) for x in ["plan", "--depth", d / "depth.npy", "--intrinsics", d / "K.txt", "--affordance",
                                  d / "aff.npy", "--out", out, *extra]])


def test_plan_json_keeps_its_keys_and_adds_objects_last(flush, tmp_path):
    assert _plan(flush, tmp_path / "a", "--show-objects") == 0
    data = json.loads((tmp_path / "a" / "plan.json").read_text())
    keys = list(data)
    assert keys[-1] == "objects" and keys[-2] == "affordance_source"
    assert data["objects"] == {"source": "clustering", "count": 1} and data["best"]["n_objects"] == 1
    assert (tmp_path / "a" / "plan.png").exists()


@pytest.mark.parametrize("name, ids", [("label8.png", [1, 2]), ("label16.png", [1000, 2000]), ("label.npy", [1, 2])])
def test_instances_file_defines_the_objects(flush, tmp_path, name, ids):
    assert _plan(flush, tmp_path, "--instances", flush / name) == 0
    data = json.loads((tmp_path / "plan.json").read_text())
    assert data["objects"] == {"source": "instances", "count": 2, "instance_ids": ids}
    assert data["best"]["n_objects"] == 2 and sorted(data["best"]["contact_labels"]) == [0, 1]


def test_no_merge_across_gaps_option():
    from multicup.cli import build_parser
    from multicup.cli.plan import planner_config

    base = ["plan", "--depth", "d", "--intrinsics", "k", "--out", "o"]
    parse = build_parser().parse_args
    assert planner_config(parse(base)).merge_across_gaps
    assert not planner_config(parse(base + ["--no-merge-across-gaps"])).merge_across_gaps
    assert not planner_config(parse(base + ["--paper"])).merge_across_gaps


def _save(p: Path, arr) -> Path:
    np.save(p, arr) if p.suffix == ".npy" else Image.fromarray(arr).save(p)
    return p


@pytest.mark.parametrize(
    "make, words",
    [
        (lambda d: d / "missing.png", "instances file not found"),
        (lambda d: _save(d / "small.png", np.zeros((240, 320), np.uint8)), "240x320, the depth is 480x640"),
        (lambda d: _save(d / "float.npy", np.zeros((480, 640), np.float32)), "integer labels"),
        (lambda d: _save(d / "bool.npy", np.zeros((480, 640), bool)), "integer labels"),
        (lambda d: _save(d / "neg.npy", np.full((480, 640), -3, np.int16)), "negative labels"),
        (lambda d: _save(d / "rgb.png", np.zeros((480, 640, 3), np.uint8)), "single-channel"),
        (lambda d: (d / "junk.png").write_text("junk") and d / "junk.png", "cannot read instances"),
        (lambda d: (d / "junk.npy").write_text("junk") and d / "junk.npy", "cannot read instances"),
        (lambda d: (d / "lab.txt").write_text("1") and d / "lab.txt", "unsupported file type"),
    ],
)
def test_bad_instances_one_line_exit_2_no_output(flush, tmp_path, make, words):
    out = tmp_path / "out"
    bad = make(tmp_path)
    r = subprocess.run([sys.executable, "-m", "multicup.cli", "plan", "--depth", str(flush / "depth.npy"), "--intrinsics",
                        str(flush / "K.txt"), "--affordance", str(flush / "aff.npy"), "--instances", str(bad),
                        "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr
    assert re.search(words, lines[0]), lines[0]
    assert not out.exists() or not any(out.iterdir())


def test_instances_on_the_graspnet_frame(shared_data, tmp_path):
    """The real GraspNet RealSense frame with a label PNG in GraspNet's layout (8-bit, object ids of
    ``cls_indexes``, 0 = background). The example folder ships no ``label/`` image, so the objects
    are made here: connected regions standing > 1 cm above the table plane."""
    from scipy import ndimage

    from multicup.datasets import graspnet

    d = shared_data / "graspnet_example"
    if not (d / "meta.mat").exists():
        pytest.skip(f"GraspNet example frame not found at {d} (set MULTICUP_SHARED_DATA)")
    f = graspnet.load_frame(d)
    depth, K = f.observation.depth, f.observation.intrinsics
    valid = f.workspace_mask & (depth > 0)
    pts = K.unproject(depth)
    A = np.c_[pts[valid][:, :2], np.ones(int(valid.sum()))]
    z = pts[valid][:, 2]
    coef = np.linalg.lstsq(A, z, rcond=None)[0]
    for _ in range(3):  # refit to the table only
        keep = np.abs(z - A @ coef) < 0.01
        coef = np.linalg.lstsq(A[keep], z[keep], rcond=None)[0]
    table = pts[..., 0] * coef[0] + pts[..., 1] * coef[1] + coef[2]
    comp, n = ndimage.label(valid & (pts[..., 2] < table - 0.01))
    sizes = ndimage.sum(np.ones_like(depth), comp, np.arange(1, n + 1))
    big = np.argsort(sizes)[::-1][:4] + 1  # the four largest regions get four of the frame's object ids
    label = np.zeros(depth.shape, np.uint8)
    for k, obj_id in zip(big, f.object_ids[:4], strict=True):
        label[comp == k] = obj_id
    (tmp_path / "label").mkdir()
    Image.fromarray(label).save(tmp_path / "label" / "0000.png")
    aff = ndimage.binary_erosion(label > 0, iterations=6).astype(np.float32)
    np.save(tmp_path / "aff.npy", aff)
    np.save(tmp_path / "K.npy", K.matrix)
    out = tmp_path / "out"
    rc = main([str(x) for x in ["plan", "--depth", d / "depth.png", "--depth-scale", "1e-3", "--intrinsics", tmp_path / "K.npy",
                                "--affordance", tmp_path / "aff.npy", "--instances", tmp_path / "label" / "0000.png",
                                "--out", out]])
    assert rc == 0
    data = json.loads((out / "plan.json").read_text())
    assert data["objects"]["source"] == "instances"
    ids = data["objects"]["instance_ids"]
    assert set(ids) <= set(f.object_ids[:4].tolist()) and len(ids) == data["objects"]["count"] >= 2
    # every active cup's contact label is an instance whose pixels lie under the cup
    best = data["best"]
    T_cw = np.linalg.inv(np.asarray(data["T_world_camera"]))
    cups = np.asarray(best["cup_centers"])[np.asarray(best["active_cups"])]
    vu = np.rint(K.project(cups @ T_cw[:3, :3].T + T_cw[:3, 3])).astype(int)
    under = [int(label[v, u]) for v, u in vu]
    if best["mode"] == "multi":
        assert [ids[c] for c in best["contact_labels"]] == under
