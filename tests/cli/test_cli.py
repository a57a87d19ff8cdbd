"""The CLI: a good run writes plan.json / plan.png; bad input gives one line, exit 2, no partial output."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import multicup.datasets.procedural as P
from multicup.cli import main
from tests.conftest import write_frame_files

KEYS = {"mode", "frame", "T_world_camera", "gripper", "best", "alternatives", "counts", "timing_ms"}
BEST_KEYS = {"position", "rotation", "quaternion_xyzw", "cup_centers", "active_cups", "n_objects", "contact_labels", "score", "scores"}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = write_frame_files(tmp_path_factory.mktemp("in"))
    s = P.two_boxes_scene()
    Image.fromarray((s.affordance[::8, ::8] * 255).astype(np.uint8)).save(d / "aff_small.png")
    return d


def _run(*args):
    return subprocess.run([sys.executable, "-m", "multicup.cli", *map(str, args)], capture_output=True, text=True)


def test_plan_writes_json_and_png(files, tmp_path):
    out = tmp_path / "out"
    rc = main([str(x) for x in ["plan", "--depth", files / "depth.png", "--depth-scale", "1e-4", "--intrinsics", files / "K.txt",
               "--camera-pose", files / "pose.txt", "--affordance", files / "aff.npy", "--out", out]])
    assert rc == 0
    data = json.loads((out / "plan.json").read_text())
    assert KEYS <= set(data) and BEST_KEYS <= set(data["best"])
    assert data["mode"] == "multi" and data["best"]["n_objects"] == 2 and data["frame"] == "world"
    assert "total" in data["timing_ms"] and len(data["best"]["quaternion_xyzw"]) == 4
    assert Image.open(out / "plan.png").size[0] > 100


def test_low_resolution_affordance_is_resized(files, tmp_path):
    rc = main([str(x) for x in ["plan", "--depth", files / "depth.npy", "--intrinsics", files / "K.txt", "--camera-pose", files / "pose.txt",
               "--affordance", files / "aff_small.png", "--gripper", "four-cup", "--out", tmp_path]])
    assert rc == 0 and (tmp_path / "plan.json").exists()


@pytest.mark.parametrize(
    "mutate, words",
    [
        (lambda f, d: ["--depth", d / "missing.npy"], "not found"),
        (lambda f, d: ["--depth", f / "depth.png"], "depth scale"),
        (lambda f, d: ["--depth", _write(d / "inf.npy", np.full((480, 640), np.inf, np.float32))], "infinite"),
        (lambda f, d: ["--depth", _write(d / "zero.npy", np.zeros((480, 640), np.float32))], "no valid pixel"),
        (lambda f, d: ["--depth", _write(d / "bad.npy", np.zeros((3, 480, 640), np.float32))], "2-D"),
        (lambda f, d: ["--depth", _text(d / "junk.npy", "junk")], "cannot read"),
        (lambda f, d: ["--intrinsics", _text(d / "K2.txt", "1 2\n3 4\n")], "3x3"),
        (lambda f, d: ["--intrinsics", _text(d / "K3.txt", "-5 0 320\n0 600 240\n0 0 1\n")], "focal"),
        (lambda f, d: ["--affordance", _write(d / "a.npy", np.full((480, 640), 2.0, np.float32))], r"\[0, 1\]"),
        (lambda f, d: ["--affordance", _write(d / "a2.npy", np.zeros((100, 640), np.float32))], "aspect"),
        (lambda f, d: ["--affordance", _write(d / "a3.npy", np.full((480, 640), np.nan, np.float32))], "non-finite"),
        (lambda f, d: ["--gripper", _text(d / "g.yaml", "name: g\ncup_radius_m: 0.01\ncups_m: [[0.02, 0, 0]]\n")], "at least 2 cups"),
        (lambda f, d: ["--gripper", _text(d / "g2.yaml", "name: g\ncup_radius_m: 0.01\ncolor: red\ncups_m: [[0.02,0,0],[-0.02,0,0]]\n")], "color"),
        (lambda f, d: ["--camera-pose", _text(d / "p.txt", "1 0 0 0\n0 1 0 0\n0 0 2 0\n0 0 0 1\n")], "rotation"),
    ],
)
def test_bad_input_one_line_exit_2_no_output(files, tmp_path, mutate, words):
    out = tmp_path / "out"
    base = {"--depth": files / "depth.npy", "--intrinsics": files / "K.txt", "--affordance": files / "aff.npy", "--out": out}
    extra = mutate(files, tmp_path)
    args = dict(base)
    args.update(dict(zip(extra[::2], extra[1::2], strict=False)))
    r = _run("plan", *[x for kv in args.items() for x in kv])
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr
    import re

    assert re.search(words, lines[0]), lines[0]
    assert not out.exists() or not any(out.iterdir())


def test_existing_outputs_survive_a_failed_run(files, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "plan.json").write_text('{"old": true}')
    r = _run("plan", "--depth", tmp_path / "missing.npy", "--intrinsics", files / "K.txt", "--affordance", files / "aff.npy", "--out", out)
    assert r.returncode == 2
    assert json.loads((out / "plan.json").read_text()) == {"old": True}


def test_usage_error_exits_2():
    r = _run("plan")
    assert r.returncode == 2 and "required" in r.stderr


def _write(p: Path, arr) -> Path:
    np.save(p, arr)
    return p


def _text(p: Path, s: str) -> Path:
    p.write_text(s)
    return p


def test_paper_mode_keeps_an_explicit_encoding():
    from multicup.cli import build_parser
    from multicup.cli.plan import planner_config

    base = ["plan", "--depth", "d", "--intrinsics", "k", "--out", "o"]
    parse = build_parser().parse_args
    assert planner_config(parse(base + ["--paper"])).encoding == "decimal"
    assert planner_config(parse(base + ["--paper", "--encoding", "bitmask"])).encoding == "bitmask"
    assert planner_config(parse(base)).encoding == "bitmask"
    assert not planner_config(parse(base + ["--paper"])).refine


def test_evaluate_refuses_search_without_refinement(tmp_path):
    r = _run("evaluate", "--dataset", "synthetic", "--path", tmp_path, "--no-refine", "--refine-search", "--out", tmp_path / "o")
    assert r.returncode == 2 and "--refine-search needs the refinement" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "o").exists()
