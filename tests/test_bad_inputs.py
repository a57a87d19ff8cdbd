"""The bad-input battery (issue 16): every bad file, argument or output path gives one line on stderr,
exit code 2, no traceback and nothing written or changed on disk.

Each case builds its inputs in its own folder, takes a snapshot of the folder (names, sizes, contents'
hashes), runs the command in this process (``multicup.cli.main``) and checks the snapshot again. The
categories are the issue's: 1 unbounded work, 2 output paths, 3 value types in JSON / YAML files,
4 impossible grippers, 5 devices, 8 the small ones (plus 0: other bad files and arguments).
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
from PIL import Image

import multicup.datasets.procedural as P
from multicup.cli import main


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    """A good 640x480 frame (two boxes): depth .npy / .png, intrinsics .txt / .json, pose, affordance."""
    d = tmp_path_factory.mktemp("good")
    s = P.two_boxes_scene()
    np.save(d / "depth.npy", s.observation.depth)
    Image.fromarray(np.rint(s.observation.depth * 10000).astype(np.uint16)).save(d / "depth.png")
    np.savetxt(d / "K.txt", s.observation.intrinsics.matrix)
    np.savetxt(d / "pose.txt", s.observation.T_world_camera)
    np.save(d / "aff.npy", s.affordance)
    return d


def snapshot(root: Path) -> dict[str, str]:
    """Every path under ``root`` with a hash of its content (folders as 'dir')."""
    out = {}
    for p in sorted(root.rglob("*")):
        out[str(p.relative_to(root))] = "dir" if p.is_dir() else hashlib.sha1(p.read_bytes()).hexdigest()
    return out


def run_bad(capsys, workdir: Path, argv: list) -> tuple[int, str]:
    """Run ``multicup argv`` in this process; return (exit code, stderr)."""
    capsys.readouterr()
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse usage errors
        rc = exc.code
    return rc, capsys.readouterr().err


def assert_clean_refusal(rc: int, err: str, pattern: str) -> None:
    lines = err.strip().splitlines()
    assert rc == 2, err
    assert "Traceback" not in err
    assert len(lines) == 1, err
    assert re.search(pattern, lines[0]), lines[0]


# --- helpers that write bad files -------------------------------------------------------------------


def _npy(p: Path, arr) -> Path:
    np.save(p, arr)
    return p


def _text(p: Path, s: str) -> Path:
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(s)
    return p


def _json(p: Path, obj) -> Path:
    return _text(p, json.dumps(obj))


def plan_args(g: Path, d: Path, **over) -> list:
    """``plan`` with the good inputs, the options in ``over`` (``depth_scale`` -> ``--depth-scale``) replaced."""
    base = {"depth": g / "depth.npy", "intrinsics": g / "K.txt", "affordance": g / "aff.npy", "out": d / "out"}
    base.update(over)
    argv = ["plan"]
    for k, v in base.items():
        if v is None:
            continue
        argv += [f"--{k.replace('_', '-')}", v]
    return argv


def aff_args(g: Path, d: Path, **over) -> list:
    base = {"depth": g / "depth.npy", "intrinsics": g / "K.txt", "backend": "analytic", "out": d / "aff.png"}
    base.update(over)
    argv = ["affordance"]
    for k, v in base.items():
        argv += [f"--{k.replace('_', '-')}", v]
    return argv


Case = tuple[str, Callable[[Path, Path], list], str]

# category 2: output paths -------------------------------------------------------------------------

OUTPUT_CASES: list[Case] = [
    ("plan-out-empty", lambda g, d: plan_args(g, d, out=""), "must not be empty"),
    ("plan-out-proc", lambda g, d: plan_args(g, d, out="/proc/multicup-out"), "virtual file system"),
    ("plan-out-sys", lambda g, d: plan_args(g, d, out="/sys/multicup-out"), "virtual file system"),
    ("plan-out-dev", lambda g, d: plan_args(g, d, out="/dev/multicup-out"), "virtual file system"),
    ("plan-out-is-file", lambda g, d: plan_args(g, d, out=_text(d / "f.txt", "x")), "must be a folder, got a file"),
    ("plan-out-parent-file", lambda g, d: plan_args(g, d, out=_text(d / "f.txt", "x") / "sub"), "is a file|must be a folder, got a file"),
    ("plan-out-grandparent-file", lambda g, d: plan_args(g, d, out=_text(d / "f.txt", "x") / "a" / "b"), "is a file|must be a folder, got a file"),
    ("plan-json-is-dir", lambda g, d: [(d / "out" / "plan.json").mkdir(parents=True), plan_args(g, d)][1], "plan.json there is a folder"),
    ("plan-png-is-dir", lambda g, d: [(d / "out" / "plan.png").mkdir(parents=True), plan_args(g, d)][1], "plan.png there is a folder"),
    ("aff-out-empty", lambda g, d: aff_args(g, d, out=""), "must not be empty"),
    ("aff-out-jpg", lambda g, d: aff_args(g, d, out=d / "x.jpg"), r"must end with \.png"),
    ("aff-out-no-suffix", lambda g, d: aff_args(g, d, out=d / "aff"), r"must end with \.png"),
    ("aff-out-tiff", lambda g, d: aff_args(g, d, out=d / "aff.tiff"), r"must end with \.png"),
    ("aff-out-is-dir", lambda g, d: [(d / "a.png").mkdir(), aff_args(g, d, out=d / "a.png")][1], "is a folder"),
    ("aff-out-proc", lambda g, d: aff_args(g, d, out="/proc/aff.png"), "virtual file system"),
    ("aff-out-sys", lambda g, d: aff_args(g, d, out="/sys/aff.png"), "virtual file system"),
    ("aff-out-parent-file", lambda g, d: aff_args(g, d, out=_text(d / "f.txt", "x") / "aff.png"), "is a file|must be a folder, got a file"),
    ("aff-save-maps-npy", lambda g, d: aff_args(g, d, save_maps=d / "m.npy"), r"--save-maps .* must end with \.npz"),
    ("aff-save-maps-empty", lambda g, d: aff_args(g, d, save_maps=""), "--save-maps must not be empty"),
    ("aff-save-maps-dir", lambda g, d: [(d / "m.npz").mkdir(), aff_args(g, d, save_maps=d / "m.npz")][1], "is a folder"),
    ("aff-save-maps-proc", lambda g, d: aff_args(g, d, save_maps="/proc/m.npz"), "virtual file system"),
    ("scenes-out-empty", lambda g, d: ["scenes", "generate", "--n", 1, "--out", ""], "must not be empty"),
    ("scenes-out-proc", lambda g, d: ["scenes", "generate", "--n", 1, "--out", "/proc/scenes"], "virtual file system"),
    ("scenes-out-file", lambda g, d: ["scenes", "generate", "--n", 1, "--out", _text(d / "f.txt", "x")], "is a file|must be a folder, got a file"),
    ("scenes-out-parent-file", lambda g, d: ["scenes", "generate", "--n", 1, "--out", _text(d / "f.txt", "x") / "s"], "is a file|must be a folder, got a file"),
    ("scenes-manifest-dir", lambda g, d: [(d / "s" / "manifest.json").mkdir(parents=True),
                                          ["scenes", "generate", "--n", 1, "--out", d / "s"]][1], "manifest.json there is a folder"),
    ("simulate-out-empty", lambda g, d: ["simulate", "--out", ""], "must not be empty"),
    ("simulate-out-proc", lambda g, d: ["simulate", "--out", "/proc/sim"], "virtual file system"),
    ("simulate-out-sys", lambda g, d: ["simulate", "--out", "/sys/sim"], "virtual file system"),
    ("simulate-out-file", lambda g, d: ["simulate", "--out", _text(d / "f.txt", "x")], "is a file|must be a folder, got a file"),
    ("simulate-out-parent-file", lambda g, d: ["simulate", "--out", _text(d / "f.txt", "x") / "sim"], "is a file|must be a folder, got a file"),
    ("simulate-run-json-dir", lambda g, d: [(d / "sim" / "run.json").mkdir(parents=True),
                                            ["simulate", "--out", d / "sim"]][1], "run.json there is a folder"),
    ("simulate-report-dir", lambda g, d: [(d / "sim" / "report.md").mkdir(parents=True),
                                          ["simulate", "--out", d / "sim"]][1], "report.md there is a folder"),
    ("demo-out-empty", lambda g, d: ["demo", "--out", ""], "must not be empty"),
    ("demo-out-file", lambda g, d: ["demo", "--out", _text(d / "f.txt", "x")], "is a file|must be a folder, got a file"),
    ("demo-out-proc", lambda g, d: ["demo", "--out", "/proc/demo"], "virtual file system"),
    ("demo-scene-dir", lambda g, d: [(d / "demo" / "scene.npz").mkdir(parents=True), ["demo", "--out", d / "demo"]][1],
     "scene.npz there is a folder"),
]


def _ids(cases):
    return [c[0] for c in cases]


@pytest.mark.parametrize("case", OUTPUT_CASES, ids=_ids(OUTPUT_CASES))
def test_output_paths(case, inputs, tmp_path, capsys):
    _, build, pattern = case
    argv = build(inputs, tmp_path)
    before = snapshot(tmp_path)
    rc, err = run_bad(capsys, tmp_path, argv)
    assert_clean_refusal(rc, err, pattern)
    assert snapshot(tmp_path) == before


# --- output sets: all or nothing ------------------------------------------------------------------------


def test_a_failed_write_leaves_the_previous_set(tmp_path):
    from multicup.outputs import bytes_writer, write_output_set

    write_output_set({tmp_path / "plan.png": bytes_writer(b"old png"), tmp_path / "plan.json": bytes_writer(b"old json")})

    def boom(f):
        f.write(b"half")
        raise OSError(28, "No space left on device")

    from multicup.errors import OutputError

    with pytest.raises(OutputError, match="No space left"):
        write_output_set({tmp_path / "plan.png": bytes_writer(b"new png"), tmp_path / "plan.json": boom})
    assert (tmp_path / "plan.png").read_bytes() == b"old png"
    assert (tmp_path / "plan.json").read_bytes() == b"old json"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.json", "plan.png"]  # no temporaries left


def test_an_interrupted_write_leaves_the_previous_set(tmp_path):
    from multicup.outputs import bytes_writer, write_output_set

    write_output_set({tmp_path / "a.png": bytes_writer(b"old"), tmp_path / "a.npz": bytes_writer(b"old")})

    def interrupt(f):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_output_set({tmp_path / "a.png": bytes_writer(b"new"), tmp_path / "a.npz": interrupt})
    assert [(tmp_path / n).read_bytes() for n in ("a.png", "a.npz")] == [b"old", b"old"]
    assert len(list(tmp_path.iterdir())) == 2


def test_plan_writes_both_files_of_a_set_and_replaces_an_old_set(inputs, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "plan.json").write_text("{}")
    (out / "plan.png").write_bytes(b"old")
    rc, err = run_bad(capsys, tmp_path, plan_args(inputs, tmp_path))
    assert rc == 0, err
    assert json.loads((out / "plan.json").read_text())["mode"] == "multi"
    assert (out / "plan.png").read_bytes()[:4] == b"\x89PNG"
    assert sorted(p.name for p in out.iterdir()) == ["plan.json", "plan.png"]


def test_a_failed_plan_leaves_the_previous_set(inputs, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "plan.json").write_text('{"old": true}')
    (out / "plan.png").write_bytes(b"old")
    rc, err = run_bad(capsys, tmp_path, plan_args(inputs, tmp_path, depth=tmp_path / "missing.npy"))
    assert_clean_refusal(rc, err, "not found")
    assert json.loads((out / "plan.json").read_text()) == {"old": True} and (out / "plan.png").read_bytes() == b"old"


def test_affordance_png_and_maps_are_one_set(inputs, tmp_path, capsys):
    rc, err = run_bad(capsys, tmp_path, aff_args(inputs, tmp_path, save_maps=tmp_path / "m.npz", stride=4))
    assert rc == 0, err
    assert (tmp_path / "aff.png").read_bytes()[:4] == b"\x89PNG"
    assert set(np.load(tmp_path / "m.npz")) >= {"quality", "approachability", "affordance"}
