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
from tests.conftest import write_frame_files

# every case here: no child process outlives it (tests/conftest.py no_process_left)
pytestmark = pytest.mark.usefixtures("no_process_left")


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    """A good 640x480 frame (two boxes): depth .npy / .png, intrinsics .txt / .json, pose, affordance."""
    return write_frame_files(tmp_path_factory.mktemp("good"))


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


def _npy_header(p: Path, shape: tuple, descr: str = "<f4") -> Path:
    """An .npy file whose header claims ``shape`` but that holds 16 bytes of data (crafted or cut off)."""
    with open(p, "wb") as f:
        np.lib.format.write_array_header_1_0(f, {"descr": descr, "fortran_order": False, "shape": shape})
        f.write(b"\0" * 16)
    return p


def _h5(p: Path, *, group: bool = False, name: str = "results", shape=None, data=None) -> Path:
    import h5py

    with h5py.File(p, "w") as f:
        if group:
            f.create_group(name)
        elif shape is not None:
            f.create_dataset(name, shape=shape, dtype="f4", chunks=(1, 1, 100, 100))
        else:
            f.create_dataset(name, data=np.zeros((60, 80), np.float32) if data is None else data)
    return p


def _flip(p: Path, at: int) -> Path:
    """Damage one byte of a file (the PNG's first chunk type at 37: PIL then reports a SyntaxError)."""
    b = bytearray(p.read_bytes())
    b[at] ^= 0xA5
    p.write_bytes(bytes(b))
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
    ("simulate-frames-file", lambda g, d: [_text(d / "sim" / "frames", "x"), ["simulate", "--out", d / "sim"]][1],
     "frames there is a file"),
    ("simulate-report-dir", lambda g, d: [(d / "sim" / "report.md").mkdir(parents=True),
                                          ["simulate", "--out", d / "sim"]][1], "report.md there is a folder"),
    ("evaluate-out-file", lambda g, d: ["evaluate", "--dataset", "synthetic", "--path", d, "--out", _text(d / "f.txt", "x")],
     "must be a folder, got a file"),
    ("evaluate-out-proc", lambda g, d: ["evaluate", "--dataset", "synthetic", "--path", d, "--out", "/proc/ev"], "virtual file system"),
    ("evaluate-out-empty", lambda g, d: ["evaluate", "--dataset", "synthetic", "--path", d, "--out", ""], "must not be empty"),
    ("evaluate-report-dir", lambda g, d: [(d / "ev" / "report.md").mkdir(parents=True),
                                          ["evaluate", "--dataset", "synthetic", "--path", d, "--out", d / "ev"]][1],
     "report.md there is a folder"),
    ("evaluate-model-out-txt", lambda g, d: ["evaluate-model", "--out", d / "r.txt"], r"must end with \.json"),
    ("evaluate-model-out-empty", lambda g, d: ["evaluate-model", "--out", ""], "must not be empty"),
    ("evaluate-model-out-proc", lambda g, d: ["evaluate-model", "--out", "/proc/r.json"], "virtual file system"),
    ("evaluate-model-out-dir", lambda g, d: [(d / "r.json").mkdir(), ["evaluate-model", "--out", d / "r.json"]][1], "is a folder"),
    ("train-out-empty", lambda g, d: ["train", "--data", d, "--out", ""], "must not be empty"),
    ("train-out-proc", lambda g, d: ["train", "--data", d, "--out", "/proc/w.pt"], "virtual file system"),
    ("train-out-parent-file", lambda g, d: ["train", "--data", d, "--out", _text(d / "f.txt", "x") / "w.pt"], "is a file"),
    ("train-out-is-dir", lambda g, d: [(d / "w.pt").mkdir(), ["train", "--data", d, "--out", d / "w.pt"]][1], "is a folder"),
    ("demo-out-empty", lambda g, d: ["demo", "--out", ""], "must not be empty"),
    ("demo-out-file", lambda g, d: ["demo", "--out", _text(d / "f.txt", "x")], "is a file|must be a folder, got a file"),
    ("demo-out-proc", lambda g, d: ["demo", "--out", "/proc/demo"], "virtual file system"),
    ("demo-scene-dir", lambda g, d: [(d / "demo" / "scene.npz").mkdir(parents=True), ["demo", "--out", d / "demo"]][1],
     "scene.npz there is a folder"),
]


def _ids(cases):
    return [c[0] for c in cases]


def refused_cleanly(case, inputs, tmp_path, capsys) -> None:
    """Run one table case: a one-line refusal with exit code 2, and the case's folder unchanged."""
    _, build, pattern = case
    argv = build(inputs, tmp_path)
    before = snapshot(tmp_path)
    rc, err = run_bad(capsys, tmp_path, argv)
    assert_clean_refusal(rc, err, pattern)
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("case", OUTPUT_CASES, ids=_ids(OUTPUT_CASES))
def test_output_paths(case, inputs, tmp_path, capsys):
    refused_cleanly(case, inputs, tmp_path, capsys)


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
    data = json.loads((out / "plan.json").read_text())
    assert data["mode"] == "multi"
    assert (out / "plan.png").read_bytes()[:4] == b"\x89PNG"
    assert data["plan_png_sha256"] == hashlib.sha256((out / "plan.png").read_bytes()).hexdigest()  # the pair's seal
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


# --- category 0: bad files and arguments that were already refused (kept so that they stay so) -----------

GOOD_GRIPPER = "name: g\ncup_radius_m: 0.01\ncups_m: [[0.025, 0, 0], [-0.025, 0, 0]]\n"

FILE_CASES: list[Case] = [
    ("depth-missing", lambda g, d: plan_args(g, d, depth=d / "missing.npy"), "not found"),
    ("depth-is-dir", lambda g, d: plan_args(g, d, depth=d), "not a file"),
    ("depth-png-no-scale", lambda g, d: plan_args(g, d, depth=g / "depth.png"), "depth scale"),
    ("depth-scale-zero", lambda g, d: plan_args(g, d, depth=g / "depth.png", depth_scale=0), "depth scale must be > 0"),
    ("depth-scale-negative", lambda g, d: plan_args(g, d, depth=g / "depth.png", depth_scale=-1e-3), "depth scale must be > 0"),
    ("depth-scale-nan", lambda g, d: plan_args(g, d, depth=g / "depth.png", depth_scale="nan"), "depth scale must be > 0"),
    ("depth-scale-inf", lambda g, d: plan_args(g, d, depth=g / "depth.png", depth_scale="inf"), "depth scale must be > 0"),
    ("depth-scale-word", lambda g, d: plan_args(g, d, depth_scale="abc"), "invalid float"),
    ("depth-inf", lambda g, d: plan_args(g, d, depth=_npy(d / "i.npy", np.full((480, 640), np.inf, np.float32))), "infinite"),
    ("depth-negative", lambda g, d: plan_args(g, d, depth=_npy(d / "n.npy", np.full((480, 640), -0.5, np.float32))), "negative"),
    ("depth-zero", lambda g, d: plan_args(g, d, depth=_npy(d / "z.npy", np.zeros((480, 640), np.float32))), "no valid pixel"),
    ("depth-all-nan", lambda g, d: plan_args(g, d, depth=_npy(d / "z.npy", np.full((480, 640), np.nan, np.float32))), "no valid pixel"),
    ("depth-3d", lambda g, d: plan_args(g, d, depth=_npy(d / "b.npy", np.zeros((3, 480, 640), np.float32))), "2-D"),
    ("depth-hw3", lambda g, d: plan_args(g, d, depth=_npy(d / "b.npy", np.ones((480, 640, 3), np.float32))), "2-D"),
    ("depth-1d", lambda g, d: plan_args(g, d, depth=_npy(d / "b.npy", np.ones(640, np.float32))), "2-D"),
    ("depth-empty", lambda g, d: plan_args(g, d, depth=_npy(d / "b.npy", np.ones((0, 640), np.float32))), "empty"),
    ("depth-junk-npy", lambda g, d: plan_args(g, d, depth=_text(d / "j.npy", "junk")), "cannot read"),
    ("depth-empty-npy", lambda g, d: plan_args(g, d, depth=_text(d / "j.npy", "")), "cannot read"),
    ("depth-junk-png", lambda g, d: plan_args(g, d, depth=_text(d / "j.png", "junk"), depth_scale=1e-3), "cannot read"),
    ("depth-8bit-png", lambda g, d: plan_args(g, d, depth=[Image.fromarray(np.ones((480, 640), np.uint8)).save(d / "e.png"), d / "e.png"][1],
                                              depth_scale=1e-3), "8-bit"),
    ("depth-rgb-png", lambda g, d: plan_args(g, d, depth=[Image.fromarray(np.ones((480, 640, 3), np.uint8)).save(d / "e.png"), d / "e.png"][1],
                                             depth_scale=1e-3), "8-bit|single-channel"),
    ("depth-suffix", lambda g, d: plan_args(g, d, depth=_text(d / "d.csv", "1,2")), "unsupported file type"),
    ("depth-npy-header-40GB", lambda g, d: plan_args(g, d, depth=_npy_header(d / "b.npy", (100000, 100000))), "more than 50000000 elements|shorter than its header says"),
    ("depth-npy-cut-off", lambda g, d: plan_args(g, d, depth=_npy_header(d / "b.npy", (480, 640))), "shorter than its header says"),
    ("depth-npy-header-int-huge", lambda g, d: plan_args(g, d, depth=_npy_header(d / "b.npy", (2**40, 2**20), "<u2"),
                                                          depth_scale=1e-3), "more than 50000000 elements|shorter than its header says"),
    ("depth-png-huge", lambda g, d: plan_args(g, d, depth=[Image.new("I;16", (10000, 6000)).save(d / "h.png"), d / "h.png"][1],
                                              depth_scale=1e-3), "10000x6000: more than 50000000 pixels"),
    ("aff-npy-header-huge", lambda g, d: plan_args(g, d, affordance=_npy_header(d / "a.npy", (100000, 100000))), "more than 50000000|shorter than its header"),
    ("mask-npy-header-huge", lambda g, d: plan_args(g, d, mask=_npy_header(d / "m.npy", (100000, 100000), "|b1")), "more than 50000000|shorter than its header"),
    ("intr-npy-header-huge", lambda g, d: plan_args(g, d, intrinsics=_npy_header(d / "K.npy", (100000, 100000), "<f8")), "more than 50000000|shorter than its header"),
    ("instances-npy-cut-off", lambda g, d: plan_args(g, d, instances=_npy_header(d / "i.npy", (480, 640), "<i4")), "shorter than its header"),
    ("depth-object-npy", lambda g, d: plan_args(g, d, depth=_npy(d / "o.npy", np.array([{"a": 1}], dtype=object))), "cannot read"),
    ("depth-int-no-scale", lambda g, d: plan_args(g, d, depth=_npy(d / "i.npy", np.ones((480, 640), np.uint16))), "holds integers"),
    ("depth-bool", lambda g, d: plan_args(g, d, depth=_npy(d / "b.npy", np.ones((480, 640), bool))), "float array|dtype"),
    ("intr-missing", lambda g, d: plan_args(g, d, intrinsics=d / "K.txt"), "not found"),
    ("intr-2x2", lambda g, d: plan_args(g, d, intrinsics=_text(d / "K.txt", "1 2\n3 4\n")), "3x3"),
    ("intr-negative-focal", lambda g, d: plan_args(g, d, intrinsics=_text(d / "K.txt", "-5 0 320\n0 600 240\n0 0 1\n")), "focal"),
    ("intr-zero-focal", lambda g, d: plan_args(g, d, intrinsics=_text(d / "K.txt", "0 0 320\n0 600 240\n0 0 1\n")), "focal"),
    ("intr-nan", lambda g, d: plan_args(g, d, intrinsics=_text(d / "K.txt", "nan 0 320\n0 600 240\n0 0 1\n")), "non-finite"),
    ("intr-bottom-row", lambda g, d: plan_args(g, d, intrinsics=_text(d / "K.txt", "600 0 320\n0 600 240\n0 0 2\n")), "must look like"),
    ("intr-principal-outside", lambda g, d: plan_args(g, d, intrinsics=_text(d / "K.txt", "600 0 3200\n0 600 240\n0 0 1\n")), "principal point"),
    ("intr-text-junk", lambda g, d: plan_args(g, d, intrinsics=_text(d / "K.txt", "a b c\n")), "cannot read"),
    ("intr-text-ragged", lambda g, d: plan_args(g, d, intrinsics=_text(d / "K.txt", "600 0 320\n0 600\n0 0 1\n")), "cannot read"),
    ("intr-npy-shape", lambda g, d: plan_args(g, d, intrinsics=_npy(d / "K.npy", np.eye(4))), "3x3"),
    ("intr-json-invalid", lambda g, d: plan_args(g, d, intrinsics=_text(d / "K.json", "{fx: 1")), "cannot read"),
    ("intr-json-keys", lambda g, d: plan_args(g, d, intrinsics=_json(d / "K.json", {"f": 600})), "must hold 'K'"),
    ("intr-json-list", lambda g, d: plan_args(g, d, intrinsics=_json(d / "K.json", [1, 2, 3])), "must hold 'K'"),
    ("pose-missing", lambda g, d: plan_args(g, d, camera_pose=d / "p.txt"), "not found"),
    ("pose-scaled", lambda g, d: plan_args(g, d, camera_pose=_text(d / "p.txt", "1 0 0 0\n0 1 0 0\n0 0 2 0\n0 0 0 1\n")), "rotation"),
    ("pose-reflection", lambda g, d: plan_args(g, d, camera_pose=_text(d / "p.txt", "-1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")), "rotation"),
    ("pose-last-row", lambda g, d: plan_args(g, d, camera_pose=_text(d / "p.txt", "1 0 0 0\n0 1 0 0\n0 0 1 0\n1 0 0 1\n")), "last row"),
    ("pose-3x3", lambda g, d: plan_args(g, d, camera_pose=_text(d / "p.txt", "1 0 0\n0 1 0\n0 0 1\n")), r"\(4, 4\)"),
    ("pose-nan", lambda g, d: plan_args(g, d, camera_pose=_text(d / "p.txt", "1 0 0 nan\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")), "non-finite"),
    ("aff-range", lambda g, d: plan_args(g, d, affordance=_npy(d / "a.npy", np.full((480, 640), 2.0, np.float32))), r"\[0, 1\]"),
    ("aff-negative", lambda g, d: plan_args(g, d, affordance=_npy(d / "a.npy", np.full((480, 640), -0.5, np.float32))), r"\[0, 1\]"),
    ("aff-aspect", lambda g, d: plan_args(g, d, affordance=_npy(d / "a.npy", np.zeros((100, 640), np.float32))), "aspect"),
    ("aff-ratio", lambda g, d: plan_args(g, d, affordance=_npy(d / "a.npy", np.zeros((192, 256), np.float32))), "not an integer ratio"),
    ("aff-nan", lambda g, d: plan_args(g, d, affordance=_npy(d / "a.npy", np.full((480, 640), np.nan, np.float32))), "non-finite"),
    ("aff-int", lambda g, d: plan_args(g, d, affordance=_npy(d / "a.npy", np.ones((480, 640), np.int32))), "float array"),
    ("aff-3d", lambda g, d: plan_args(g, d, affordance=_npy(d / "a.npy", np.ones((2, 480, 640), np.float32))), "2-D"),
    ("aff-missing", lambda g, d: plan_args(g, d, affordance=d / "a.npy"), "not found"),
    ("aff-suffix", lambda g, d: plan_args(g, d, affordance=_text(d / "a.txt", "1")), "unsupported file type"),
    ("aff-h5-junk", lambda g, d: plan_args(g, d, affordance=_text(d / "a.h5", "junk")), "cannot read"),
    ("aff-h5-group", lambda g, d: plan_args(g, d, affordance=_h5(d / "a.h5", group=True)), "no dataset 'results'"),
    ("aff-h5-missing", lambda g, d: plan_args(g, d, affordance=_h5(d / "a.h5", name="other")), "no dataset 'results'"),
    ("aff-h5-huge", lambda g, d: plan_args(g, d, affordance=_h5(d / "a.h5", shape=(1, 3, 100000, 100000))), "more than 50000000"),
    ("aff-h5-strings", lambda g, d: plan_args(g, d, affordance=_h5(d / "a.h5", data=np.array([b"ab", b"cd"]))), "must hold numbers"),
    ("aff-h5-3d", lambda g, d: plan_args(g, d, affordance=_h5(d / "a.h5", data=np.zeros((3, 60, 80), np.float32))), "must be"),
    ("aff-rgb-png", lambda g, d: plan_args(g, d, affordance=[Image.fromarray(np.ones((480, 640, 3), np.uint8)).save(d / "a.png"), d / "a.png"][1]),
     "greyscale"),
    ("weights-without-model", lambda g, d: plan_args(g, d, weights=g / "aff.npy"), "--weights applies"),
    ("mask-shape", lambda g, d: plan_args(g, d, mask=_npy(d / "m.npy", np.ones((10, 10), bool))), "mask"),
    ("mask-missing", lambda g, d: plan_args(g, d, mask=d / "m.npy"), "not found"),
    ("background-shape", lambda g, d: plan_args(g, d, background=_npy(d / "b.npy", np.ones((10, 10), np.float32))), "background"),
    ("color-shape", lambda g, d: plan_args(g, d, color=[Image.fromarray(np.ones((10, 10, 3), np.uint8)).save(d / "c.png"), d / "c.png"][1]),
     "colour image"),
    ("instances-float", lambda g, d: plan_args(g, d, instances=_npy(d / "i.npy", np.ones((480, 640), np.float32))), "integer labels"),
    ("instances-negative", lambda g, d: plan_args(g, d, instances=_npy(d / "i.npy", -np.ones((480, 640), np.int32))), "negative"),
    ("instances-shape", lambda g, d: plan_args(g, d, instances=_npy(d / "i.npy", np.ones((48, 64), np.int32))), "the depth is"),
    ("gripper-unknown", lambda g, d: plan_args(g, d, gripper="seven-cup"), "unknown gripper"),
    ("gripper-missing-file", lambda g, d: plan_args(g, d, gripper=d / "g.yaml"), "cannot read"),
    ("gripper-not-utf8", lambda g, d: plan_args(g, d, gripper=[(d / "g.yaml").write_bytes(b"name: \xd1\x8c\xff\n"), d / "g.yaml"][1]),
     "not UTF-8 text"),
    ("aff-png-broken-chunk", lambda g, d: plan_args(g, d, affordance=[Image.fromarray(np.zeros((480, 640), np.uint8)).save(d / "a.png"),
                                                                      _flip(d / "a.png", 37), d / "a.png"][2]), "cannot read"),
    ("gripper-bad-yaml", lambda g, d: plan_args(g, d, gripper=_text(d / "g.yaml", "name: [unclosed\n")), "not valid YAML"),
    ("gripper-list-yaml", lambda g, d: plan_args(g, d, gripper=_text(d / "g.yaml", "- 1\n- 2\n")), "must hold a mapping"),
    ("gripper-one-cup", lambda g, d: plan_args(g, d, gripper=_text(d / "g.yaml", "name: g\ncup_radius_m: 0.01\ncups_m: [[0.02, 0, 0]]\n")),
     "at least 2 cups"),
    ("gripper-typo", lambda g, d: plan_args(g, d, gripper=_text(d / "g.yaml", GOOD_GRIPPER + "colour: red\n")), "colour"),
    ("gripper-off-plane", lambda g, d: plan_args(g, d, gripper=_text(d / "g.yaml", "name: g\ncup_radius_m: 0.01\ncups_m: [[0.025, 0, 0.01], [-0.025, 0, 0]]\n")),
     "coplanar"),
    ("gripper-duplicates", lambda g, d: plan_args(g, d, gripper=_text(d / "g.yaml", "name: g\ncup_radius_m: 0.01\ncups_m: [[0.025, 0, 0], [0.025, 0, 0]]\n")),
     "duplicates"),
    ("threshold-one", lambda g, d: plan_args(g, d, affordance_threshold=1.0), "affordance_threshold"),
    ("threshold-negative", lambda g, d: plan_args(g, d, affordance_threshold=-0.1), "affordance_threshold"),
    ("boundary-threshold", lambda g, d: plan_args(g, d, boundary_threshold=2), "boundary_threshold"),
    ("backend-choice", lambda g, d: plan_args(g, d, backend="fast"), "invalid choice"),
    ("encoding-choice", lambda g, d: plan_args(g, d, encoding="octal"), "invalid choice"),
    ("aff-cmd-weights-analytic", lambda g, d: aff_args(g, d, weights=g / "aff.npy"), "--weights applies"),
    ("aff-cmd-cup-radius", lambda g, d: aff_args(g, d, cup_radius=-1), "cup_radius"),
    ("aff-cmd-stride", lambda g, d: aff_args(g, d, stride=0), "stride"),
    ("aff-cmd-depth-missing", lambda g, d: aff_args(g, d, depth=d / "x.npy"), "not found"),
    ("scenes-n-zero", lambda g, d: ["scenes", "generate", "--n", 0, "--out", d / "s"], "--n must be >= 1"),
    ("scenes-seed-negative", lambda g, d: ["scenes", "generate", "--n", 1, "--seed", -1, "--out", d / "s"], "--seed must be >= 0"),
    ("scenes-workers-zero", lambda g, d: ["scenes", "generate", "--n", 1, "--workers", 0, "--out", d / "s"], "--workers must be >= 1"),
    ("scenes-layout", lambda g, d: ["scenes", "generate", "--n", 1, "--layout", "heap", "--out", d / "s"], "--layout must be one of"),
    ("scenes-range", lambda g, d: ["scenes", "generate", "--n", 1, "--wall-slant", "5", "--out", d / "s"], "LO,HI"),
    ("scenes-objects-dir", lambda g, d: ["scenes", "generate", "--n", 1, "--objects-dir", d / "ycb", "--out", d / "s"], "--objects-dir not found"),
    ("scenes-packed-p", lambda g, d: ["scenes", "generate", "--n", 1, "--layout", "mixed", "--packed-probability", 2, "--out", d / "s"],
     "--packed-probability"),
    ("simulate-trials-zero", lambda g, d: ["simulate", "--trials", 0, "--out", d / "sim"], "--trials must be >= 1"),
    ("simulate-workers-zero", lambda g, d: ["simulate", "--workers", 0, "--out", d / "sim"], "--workers must be >= 1"),
    ("simulate-seed-negative", lambda g, d: ["simulate", "--seed", -1, "--out", d / "sim"], "--seed must be >= 0"),
    ("simulate-mass", lambda g, d: ["simulate", "--max-object-mass", "heavy", "--out", d / "sim"], "--max-object-mass"),
    ("simulate-mass-zero", lambda g, d: ["simulate", "--max-object-mass", "0", "--out", d / "sim"], "--max-object-mass must be > 0"),
    ("simulate-objects-dir", lambda g, d: ["simulate", "--objects-dir", d / "ycb", "--out", d / "sim"], "--objects-dir not found"),
    ("simulate-objects-choice", lambda g, d: ["simulate", "--objects", "toys", "--out", d / "sim"], "invalid choice"),
    ("simulate-count-zero", lambda g, d: ["simulate", "--count", 0, "--affordance", "oracle", "--out", d / "sim"], "count: Input should be greater than or equal to 1"),
    ("simulate-count-negative", lambda g, d: ["simulate", "--count", -1, "--affordance", "oracle", "--out", d / "sim"], "count"),
    ("simulate-wave-zero", lambda g, d: ["simulate", "--wave-size", 0, "--affordance", "oracle", "--out", d / "sim"], "wave_size"),
    ("simulate-width-tiny", lambda g, d: ["simulate", "--width", 1, "--affordance", "oracle", "--out", d / "sim"], "width: Input should be greater than or equal to 32"),
    ("simulate-height-huge", lambda g, d: ["simulate", "--height", 100000, "--affordance", "oracle", "--out", d / "sim"], "height: Input should be less than or equal to 2048"),
    ("simulate-frames-negative", lambda g, d: ["simulate", "--frames", -1, "--affordance", "oracle", "--out", d / "sim"], "frames"),
    ("simulate-max-attempts-zero", lambda g, d: ["simulate", "--max-attempts", 0, "--affordance", "oracle", "--out", d / "sim"], "max_attempts"),
    ("simulate-gripper-unknown", lambda g, d: ["simulate", "--gripper", "nope", "--affordance", "oracle", "--out", d / "sim"], "unknown gripper"),
    ("scenes-width-zero", lambda g, d: ["scenes", "generate", "--n", 1, "--width", 0, "--out", d / "s"], "width: Input should be greater than or equal to 16"),
    ("scenes-size-huge", lambda g, d: ["scenes", "generate", "--n", 1, "--width", 100000, "--height", 100000, "--out", d / "s"], "less than or equal to 4096"),
    ("scenes-objects-reversed", lambda g, d: ["scenes", "generate", "--n", 1, "--min-objects", 5, "--max-objects", 2, "--out", d / "s"], "n_objects must be"),
    ("scenes-objects-negative", lambda g, d: ["scenes", "generate", "--n", 1, "--min-objects", -1, "--out", d / "s"], "n_objects must be"),
    ("scenes-family-unknown", lambda g, d: ["scenes", "generate", "--n", 1, "--families", "foo", "--out", d / "s"], "unknown object families"),
    ("scenes-families-empty", lambda g, d: ["scenes", "generate", "--n", 1, "--families", ",", "--out", d / "s"], "--families must name at least one family"),
    ("aff-cmd-cone-huge", lambda g, d: aff_args(g, d, cone_deg=1000), "cone_half_angle_deg"),
    ("aff-cmd-cone-negative", lambda g, d: aff_args(g, d, cone_deg=-5), "cone_half_angle_deg"),
    ("aff-cmd-cup-radius-huge", lambda g, d: aff_args(g, d, cup_radius=5), "cup_radius"),
    ("aff-cmd-stride-huge", lambda g, d: aff_args(g, d, stride=100000), "stride"),
    ("demo-gripper-unknown", lambda g, d: ["demo", "--gripper", "nope", "--out", d / "demo"], "unknown gripper"),
    ("demo-layout", lambda g, d: ["demo", "--layout", "heap", "--out", d / "demo"], "--layout must be one of"),
    ("demo-seed", lambda g, d: ["demo", "--seed", -3, "--out", d / "demo"], "--seed must be >= 0"),
    ("no-command", lambda g, d: [], "required"),
    ("plan-no-out", lambda g, d: plan_args(g, d, out=None), "required"),
]


@pytest.mark.parametrize("case", FILE_CASES, ids=_ids(FILE_CASES))
def test_bad_files_and_arguments(case, inputs, tmp_path, capsys):
    _, build, pattern = case
    argv = build(inputs, tmp_path)
    before = snapshot(tmp_path)
    rc, err = run_bad(capsys, tmp_path, argv)
    if "required" in pattern or "invalid choice" in pattern or "invalid float" in pattern or "LO,HI" in pattern:
        assert rc == 2 and "Traceback" not in err and re.search(pattern, err), err  # argparse: usage + one error line
    else:
        assert_clean_refusal(rc, err, pattern)
    assert snapshot(tmp_path) == before


# --- category 1: unbounded work from the extent of the points --------------------------------------------


def _far_patch(g: Path, d: Path, z: float) -> Path:
    depth = np.load(g / "depth.npy").copy()
    depth[400:460, 20:80] = z
    aff = np.load(g / "aff.npy").copy()
    aff[400:460, 20:80] = 1.0
    np.save(d / "aff_far.npy", aff)
    return _npy(d / "depth_far.npy", depth)


EXTENT_CASES: list[Case] = [
    ("depth-millimetres", lambda g, d: plan_args(g, d, depth=_npy(d / "mm.npy", np.load(g / "depth.npy") * 1000)),
     "is the depth in millimetres.*0.001 metres per unit .*--depth-scale"),
    ("depth-png-scale-as-metres", lambda g, d: plan_args(g, d, depth=g / "depth.png", depth_scale=1.0), "is the depth in millimetres"),
    ("depth-png-scale-mm-for-dmm", lambda g, d: plan_args(g, d, depth=g / "depth.png", depth_scale=0.1), "is the depth in millimetres"),
    ("depth-npy-scale-1000", lambda g, d: plan_args(g, d, depth_scale=1000), "is the depth in millimetres"),
    ("focal-tiny", lambda g, d: plan_args(g, d, intrinsics=_text(d / "K.txt", "1e-3 0 320\n0 1e-3 240\n0 0 1\n")),
     "focal length .* tiny"),
    ("focal-json-tiny", lambda g, d: plan_args(g, d, intrinsics=_json(d / "K.json", {"fx": 0.5, "fy": 0.5, "cx": 320, "cy": 240})),
     "focal length .* tiny"),
    ("far-patch-5m", lambda g, d: plan_args(g, d, depth=_far_patch(g, d, 5.0), affordance=d / "aff_far.npy",
                                            workspace="none"), "limit the plan to the bin"),
    ("far-patch-10m", lambda g, d: plan_args(g, d, depth=_far_patch(g, d, 10.0), affordance=d / "aff_far.npy",
                                            workspace="none"), "limit the plan to the bin"),
    ("far-patch-19m", lambda g, d: plan_args(g, d, depth=_far_patch(g, d, 19.0), affordance=d / "aff_far.npy",
                                            workspace="none"), "limit the plan to the bin"),
    ("gripper-cups-metres-apart", lambda g, d: plan_args(g, d, gripper=_text(d / "g.yaml", "name: g\ncup_radius_m: 0.01\ncups_m: [[2, 0, 0], [-2, 0, 0]]\n")),
     "from the TCP"),
]


@pytest.mark.parametrize("case", EXTENT_CASES, ids=_ids(EXTENT_CASES))
def test_unbounded_work_is_refused_before_allocation(case, inputs, tmp_path, capsys):
    import resource

    _, build, pattern = case
    argv = build(inputs, tmp_path)
    before = snapshot(tmp_path)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # kB
    rc, err = run_bad(capsys, tmp_path, argv)
    assert_clean_refusal(rc, err, pattern)
    assert snapshot(tmp_path) == before
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0 < 500_000  # no GB allocation on the way


@pytest.mark.parametrize("z", [5.0, 19.0])
def test_the_detected_workspace_leaves_a_far_patch_out(z, inputs, tmp_path, capsys):
    """The default workspace (detected from the depth) plans the bin and ignores a patch metres behind it,
    which ``--workspace none`` refuses (above)."""
    import json

    from multicup.cli import main

    argv = plan_args(inputs, tmp_path, depth=_far_patch(inputs, tmp_path, z), affordance=tmp_path / "aff_far.npy")
    assert main([str(a) for a in argv]) == 0
    doc = json.loads((tmp_path / "out" / "plan.json").read_text())
    assert doc["best"] is not None
    assert doc["surroundings"]["kind"] != "none"


def test_voxelize_refuses_a_huge_grid_before_allocating():
    from multicup.errors import InputError
    from multicup.geometry.voxels import voxelize

    pts = np.array([[0.0, 0.0, 0.0], [100.0, 100.0, 100.0]])
    with pytest.raises(InputError, match="voxel grid of 8.*cells"):
        voxelize(pts, 0.005)
    assert voxelize(pts[:1], 0.005).shape == (1, 1, 1)


def test_a_bin_sized_scene_is_not_refused(inputs):
    import multicup

    s = P.bin_scene(seed=0, n_objects=6)
    p = multicup.plan(s.observation, s.affordance, "two-cup")
    assert p.mode in ("multi", "single")


# --- category 3: value types in JSON / YAML inputs ---------------------------------------------------------

_FX = {"fx": 600.0, "fy": 600.0, "cx": 320.0, "cy": 240.0}
_K = [[600.0, 0, 320.0], [0, 600.0, 240.0], [0, 0, 1]]
_T = [[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 0.6], [0, 0, 0, 1]]


def _intr_json(**change):
    return lambda g, d: plan_args(g, d, intrinsics=_json(d / "K.json", {**_FX, **change}))


def _k_json(K):
    return lambda g, d: plan_args(g, d, intrinsics=_json(d / "K.json", {"K": K}))


def _pose_json(T, wrap=True):
    return lambda g, d: plan_args(g, d, camera_pose=_json(d / "p.json", {"T_world_camera": T} if wrap else T))


def _gripper_yaml(text):
    return lambda g, d: plan_args(g, d, gripper=_text(d / "g.yaml", text))


TYPE_CASES: list[Case] = [
    ("fx-string", _intr_json(fx="abc"), "'fx' must be a number"),
    ("fx-numeric-string", _intr_json(fx="600"), "'fx' must be a number"),
    ("fx-true", _intr_json(fx=True), "'fx' must be a number, got true"),
    ("fy-false", _intr_json(fy=False), "'fy' must be a number, got false"),
    ("cx-null", _intr_json(cx=None), "'cx' must be a number, got null"),
    ("cy-list", _intr_json(cy=[240]), "'cy' must be a number"),
    ("cy-object", _intr_json(cy={"v": 240}), "'cy' must be a number"),
    ("K-ragged", _k_json([[600.0, 0, 320.0], [0, 600.0], [0, 0, 1]]), "row 1 must hold 3 numbers"),
    ("K-two-rows", _k_json([[600.0, 0, 320.0], [0, 600.0, 240.0]]), "3x3 list of rows, got 2 rows"),
    ("K-bool-entry", _k_json([[True, 0, 320.0], [0, 600.0, 240.0], [0, 0, 1]]), r"entry \[0\]\[0\] must be a number, got true"),
    ("K-string-entry", _k_json([[600.0, 0, "320"], [0, 600.0, 240.0], [0, 0, 1]]), r"entry \[0\]\[2\] must be a number"),
    ("K-null-entry", _k_json([[600.0, 0, 320.0], [0, None, 240.0], [0, 0, 1]]), r"entry \[1\]\[1\] must be a number, got null"),
    ("K-flat", _k_json([600.0, 0, 320.0, 0, 600.0, 240.0, 0, 0, 1]), "3x3 list of rows, got 9 rows"),
    ("K-scalar", _k_json(600.0), "3x3 list of rows"),
    ("K-string", _k_json("eye"), "3x3 list of rows"),
    ("K-row-scalar", _k_json([[600.0, 0, 320.0], 5, [0, 0, 1]]), "row 1 must hold 3 numbers"),
    ("K-nested-deeper", _k_json([[[600.0], 0, 320.0], [0, 600.0, 240.0], [0, 0, 1]]), r"entry \[0\]\[0\] must be a number"),
    ("K-npy-bool", lambda g, d: plan_args(g, d, intrinsics=_npy(d / "K.npy", np.eye(3, dtype=bool))), "must hold real numbers"),
    ("K-npy-complex", lambda g, d: plan_args(g, d, intrinsics=_npy(d / "K.npy", np.eye(3, dtype=complex))), "must hold real numbers"),
    ("K-npy-string", lambda g, d: plan_args(g, d, intrinsics=_npy(d / "K.npy", np.array([["1"] * 3] * 3))), "must hold real numbers"),
    ("pose-ragged", _pose_json([[1, 0, 0, 0], [0, -1, 0], [0, 0, -1, 0.6], [0, 0, 0, 1]]), "row 1 must hold 4 numbers"),
    ("pose-ragged-unwrapped", _pose_json([[1, 0, 0, 0], [0, -1, 0, 0, 9], [0, 0, -1, 0.6], [0, 0, 0, 1]], wrap=False),
     "row 1 must hold 4 numbers"),
    ("pose-bool", _pose_json([[True, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 0.6], [0, 0, 0, 1]]), r"entry \[0\]\[0\] must be a number, got true"),
    ("pose-string", _pose_json([[1, 0, 0, "0"], [0, -1, 0, 0], [0, 0, -1, 0.6], [0, 0, 0, 1]]), r"entry \[0\]\[3\] must be a number"),
    ("pose-null", _pose_json(None), "4x4 list of rows"),
    ("pose-3-rows", _pose_json(_T[:3]), "4x4 list of rows, got 3 rows"),
    ("pose-missing-key", lambda g, d: plan_args(g, d, camera_pose=_json(d / "p.json", {"T": _T})), "must hold 'T_world_camera'"),
    ("pose-invalid-json", lambda g, d: plan_args(g, d, camera_pose=_text(d / "p.json", "[[1, 0")), "cannot read"),
    ("pose-npy-bool", lambda g, d: plan_args(g, d, camera_pose=_npy(d / "p.npy", np.eye(4, dtype=bool))), "must hold real numbers"),
    ("gripper-radius-true", _gripper_yaml("name: g\ncup_radius_m: true\ncups_m: [[0.025, 0, 0], [-0.025, 0, 0]]\n"),
     "cup_radius_m: Input should be a valid number"),
    ("gripper-radius-string", _gripper_yaml("name: g\ncup_radius_m: '0.01'\ncups_m: [[0.025, 0, 0], [-0.025, 0, 0]]\n"),
     "cup_radius_m: Input should be a valid number"),
    ("gripper-cup-bool", _gripper_yaml("name: g\ncup_radius_m: 0.01\ncups_m: [[0.025, true, 0], [-0.025, 0, 0]]\n"),
     r"cups_m\.0\.1: Input should be a valid number"),
    ("gripper-cup-string", _gripper_yaml("name: g\ncup_radius_m: 0.01\ncups_m: [['0.025', 0, 0], [-0.025, 0, 0]]\n"),
     r"cups_m\.0\.0: Input should be a valid number"),
    ("gripper-cup-ragged", _gripper_yaml("name: g\ncup_radius_m: 0.01\ncups_m: [[0.025, 0], [-0.025, 0, 0]]\n"), r"cups_m\.0\.2"),
    ("gripper-cup-long", _gripper_yaml("name: g\ncup_radius_m: 0.01\ncups_m: [[0.025, 0, 0, 0], [-0.025, 0, 0]]\n"), r"cups_m\.0"),
    ("gripper-cups-scalar", _gripper_yaml("name: g\ncup_radius_m: 0.01\ncups_m: 3\n"), "cups_m: Input should be a valid list"),
    ("gripper-pressure-bool", _gripper_yaml(GOOD_GRIPPER + "vacuum_pressure_pa: yes\n"), "vacuum_pressure_pa: Input should be a valid number"),
    ("gripper-body-bool", _gripper_yaml(GOOD_GRIPPER + "body: {mass_kg: true}\n"), r"body\.mass_kg: Input should be a valid number"),
    ("gripper-body-string", _gripper_yaml(GOOD_GRIPPER + "body: {wrist_length_m: long}\n"), r"body\.wrist_length_m"),
    ("gripper-name-missing", _gripper_yaml("cup_radius_m: 0.01\ncups_m: [[0.025, 0, 0], [-0.025, 0, 0]]\n"), "name: Field required"),
    ("gripper-empty-file", _gripper_yaml(""), "must hold a mapping"),
]


# --- category 4: impossible grippers -------------------------------------------------------------------------

PHYSICAL_CASES: list[Case] = [
    ("cups-overlap", _gripper_yaml("name: g\ncup_radius_m: 0.01\ncups_m: [[0.005, 0, 0], [-0.005, 0, 0]]\n"),
     "cups 0 and 1 overlap"),
    ("cups-overlap-four", _gripper_yaml("name: g\ncup_radius_m: 0.03\ncups_m: [[0.025, 0.025, 0], [-0.025, 0.025, 0], "
                                        "[0.025, -0.025, 0], [-0.025, -0.025, 0]]\n"), "overlap"),
    ("cups-overlap-third", _gripper_yaml("name: g\ncup_radius_m: 0.01\ncups_m: [[0.03, 0, 0], [-0.03, 0, 0], [0.035, 0.01, 0]]\n"),
     "cups 0 and 2 overlap"),
    ("radius-5m", _gripper_yaml("name: g\ncup_radius_m: 5\ncups_m: [[0.025, 0, 0], [-0.025, 0, 0]]\n"), r"cup_radius_m must lie in"),
    ("radius-mm-as-m", _gripper_yaml("name: g\ncup_radius_m: 10\ncups_m: [[25, 0, 0], [-25, 0, 0]]\n"), r"cup_radius_m must lie in"),
    ("radius-micro", _gripper_yaml("name: g\ncup_radius_m: 0.0001\ncups_m: [[0.025, 0, 0], [-0.025, 0, 0]]\n"), r"cup_radius_m must lie in"),
    ("radius-zero", _gripper_yaml("name: g\ncup_radius_m: 0\ncups_m: [[0.025, 0, 0], [-0.025, 0, 0]]\n"), r"cup_radius_m must be > 0"),
    ("radius-nan", _gripper_yaml("name: g\ncup_radius_m: .nan\ncups_m: [[0.025, 0, 0], [-0.025, 0, 0]]\n"), r"cup_radius_m must be > 0"),
    ("radius-inf", _gripper_yaml("name: g\ncup_radius_m: .inf\ncups_m: [[0.025, 0, 0], [-0.025, 0, 0]]\n"), r"cup_radius_m must be > 0"),
    ("cups-far", _gripper_yaml("name: g\ncup_radius_m: 0.01\ncups_m: [[0.8, 0, 0], [-0.025, 0, 0]]\n"), "cups 0 lie 0.8 m from the TCP"),
    ("cups-mm-as-m", _gripper_yaml("name: g\ncup_radius_m: 0.01\ncups_m: [[25, 0, 0], [-25, 0, 0]]\n"), "cups 0, 1 lie 25 m from the TCP"),
    ("cups-inf", _gripper_yaml("name: g\ncup_radius_m: 0.01\ncups_m: [[.inf, 0, 0], [-0.025, 0, 0]]\n"), "non-finite"),
    ("pressure-two-atmospheres", _gripper_yaml(GOOD_GRIPPER + "vacuum_pressure_pa: 200000\n"), "one atmosphere at most"),
    ("pressure-negative", _gripper_yaml(GOOD_GRIPPER + "vacuum_pressure_pa: -1\n"), "vacuum_pressure_pa must lie in"),
    ("body-negative-mass", _gripper_yaml(GOOD_GRIPPER + "body: {mass_kg: -1}\n"), "mass_kg must be > 0"),
    ("simulate-gripper-overlap", lambda g, d: ["simulate", "--gripper",
                                               _text(d / "g.yaml", "name: g\ncup_radius_m: 0.01\ncups_m: [[0.005, 0, 0], [-0.005, 0, 0]]\n"),
                                               "--out", d / "sim"], "overlap"),
]


# --- category 5: devices ---------------------------------------------------------------------------------

DEVICE_CASES: list[Case] = [
    ("device-banana", lambda g, d: plan_args(g, d, device="banana"), "device must be 'cpu', 'cuda', 'cuda:N' or 'mps'"),
    ("device-empty", lambda g, d: plan_args(g, d, device=""), "device must be"),
    ("device-cuda-word", lambda g, d: plan_args(g, d, device="cuda:first"), "device must be"),
    ("device-gpu", lambda g, d: plan_args(g, d, device="gpu"), "device must be"),
    ("device-upper", lambda g, d: plan_args(g, d, device="CPU"), "device must be"),
    ("device-cuda-7-dense", lambda g, d: plan_args(g, d, device="cuda:7", backend="dense"), "device 'cuda:7'"),
    ("device-cuda-99-dense", lambda g, d: plan_args(g, d, device="cuda:99", backend="dense"), "device 'cuda:99'"),
]


@pytest.mark.parametrize("case", TYPE_CASES + PHYSICAL_CASES + DEVICE_CASES, ids=_ids(TYPE_CASES + PHYSICAL_CASES + DEVICE_CASES))
def test_bad_values_one_line_exit_2(case, inputs, tmp_path, capsys):
    refused_cleanly(case, inputs, tmp_path, capsys)


def test_bundled_and_touching_grippers_stay_valid():
    from multicup.gripper import bundled_grippers, gripper_from_dict, load_gripper

    for name in bundled_grippers():
        load_gripper(name)
    touching = gripper_from_dict({"name": "t", "cup_radius_m": 0.01, "cups_m": [[0.01, 0, 0], [-0.01, 0, 0]]})
    assert touching.n_cups == 2  # cups that touch (centres two radii apart) do not overlap


def test_integer_values_are_numbers():
    from multicup.gripper import gripper_from_dict

    g = gripper_from_dict({"name": "i", "cup_radius_m": 0.01, "cups_m": [[0, 0.03, 0], [0, -0.03, 0]], "vacuum_pressure_pa": 50000})
    assert g.vacuum_pressure_pa == 50000.0 and g.cups[0, 1] == 0.03


def test_plan_on_a_device_that_exists_still_works(inputs, tmp_path, capsys):
    rc, err = run_bad(capsys, tmp_path, plan_args(inputs, tmp_path, device="cpu", backend="dense"))
    assert rc == 0, err


# --- category 8: the small ones ----------------------------------------------------------------------------


def test_hw1_depth_is_squeezed(inputs, tmp_path, capsys):
    depth = np.load(inputs / "depth.npy")[..., None]
    rc, err = run_bad(capsys, tmp_path, plan_args(inputs, tmp_path, depth=_npy(tmp_path / "d.npy", depth)))
    assert rc == 0, err
    assert json.loads((tmp_path / "out" / "plan.json").read_text())["mode"] == "multi"


def test_api_plan_takes_a_gripper_name():
    import multicup

    s = P.two_boxes_scene()
    by_name = multicup.plan(s.observation, s.affordance, "two-cup")
    by_spec = multicup.plan(s.observation, s.affordance, multicup.load_gripper("two-cup"))
    assert by_name.mode == by_spec.mode == "multi"
    np.testing.assert_allclose(by_name.best.position, by_spec.best.position)


@pytest.mark.parametrize("bad, error", [(3, "ConfigError"), (None, "ConfigError"), ("seven-cup", "ConfigError")])
def test_api_plan_refuses_other_grippers(bad, error):
    import multicup

    s = P.two_boxes_scene()
    with pytest.raises(getattr(multicup, error), match="gripper"):
        multicup.plan(s.observation, s.affordance, bad)


def test_api_plan_refuses_a_wrong_config_or_observation():
    import multicup

    s = P.two_boxes_scene()
    with pytest.raises(multicup.ConfigError, match="PlannerConfig"):
        multicup.plan(s.observation, s.affordance, "two-cup", {"voxel_size_m": 0.005})
    with pytest.raises(multicup.InputError, match="Observation"):
        multicup.plan(s.observation.depth, s.affordance, "two-cup")


def test_tiny_frame_plans_without_a_warning(tmp_path, capsys):
    import warnings

    _npy(tmp_path / "d.npy", np.full((1, 1), 0.5, np.float32))
    _npy(tmp_path / "a.npy", np.ones((1, 1), np.float32))
    _text(tmp_path / "K.txt", "500 0 0\n0 500 0\n0 0 1\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rc, err = run_bad(capsys, tmp_path, ["plan", "--depth", tmp_path / "d.npy", "--intrinsics", tmp_path / "K.txt",
                                             "--affordance", tmp_path / "a.npy", "--out", tmp_path / "o"])
    assert rc == 0 and err == ""
    assert json.loads((tmp_path / "o" / "plan.json").read_text())["mode"] == "none"


def test_no_grasp_exits_0_with_mode_none(inputs, tmp_path, capsys):
    """Documented (docs/robustness.md): a plan that finds no grasp is a result, not an error."""
    _npy(tmp_path / "a.npy", np.zeros((480, 640), np.float32))
    rc, err = run_bad(capsys, tmp_path, plan_args(inputs, tmp_path, affordance=tmp_path / "a.npy"))
    assert rc == 0, err
    assert json.loads((tmp_path / "out" / "plan.json").read_text())["mode"] == "none"


# --- property tests: whatever the values, a result or a one-line domain error, never another exception -------

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_json_scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True),
                          st.text(max_size=5))
_json_values = st.recursive(_json_scalars, lambda inner: st.lists(inner, max_size=5), max_leaves=20)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(fx=_json_values, K=_json_values, use_k=st.booleans())
def test_any_json_intrinsics_give_intrinsics_or_an_input_error(tmp_path, fx, K, use_k):
    from multicup.datasets.files import read_intrinsics
    from multicup.errors import InputError

    data = {"K": K} if use_k else {"fx": fx, "fy": 600.0, "cx": 320.0, "cy": 240.0}
    p = tmp_path / "K.json"
    p.write_text(json.dumps(data))
    try:
        intr = read_intrinsics(p, 640, 480)
    except InputError as exc:
        assert "\n" not in str(exc)
    else:
        assert intr.fx > 0 and (use_k or not isinstance(fx, bool))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(T=_json_values)
def test_any_json_pose_gives_a_transform_or_an_input_error(tmp_path, T):
    from multicup.datasets.files import read_camera_pose
    from multicup.errors import InputError

    p = tmp_path / "p.json"
    p.write_text(json.dumps({"T_world_camera": T}))
    try:
        read_camera_pose(p)
    except InputError as exc:
        assert "\n" not in str(exc)


_coord = st.one_of(st.floats(-2, 2, allow_nan=False), st.integers(-1, 1), st.booleans(), st.just("0.1"), st.none())


@settings(max_examples=80, deadline=None)
@given(cups=st.lists(st.lists(_coord, min_size=2, max_size=4), min_size=0, max_size=5),
       radius=st.one_of(st.floats(-1, 10), st.just(float("nan")), st.sampled_from([0.01, 0.005, 0.02]), st.booleans(), st.text(max_size=3)))
def test_any_gripper_is_a_spec_or_a_config_error(cups, radius):
    from multicup.errors import ConfigError
    from multicup.gripper import gripper_from_dict

    try:
        g = gripper_from_dict({"name": "h", "cups_m": cups, "cup_radius_m": radius})
    except ConfigError as exc:
        assert "\n" not in str(exc)
    else:  # what is accepted is physical: cups apart by two radii at least, within reach, a sane radius
        c = g.cups
        d = np.linalg.norm(c[:, None] - c[None], axis=-1) + np.eye(len(c)) * 1e9
        assert d.min() >= 2 * g.cup_radius_m - 1e-9 and np.linalg.norm(c, axis=1).max() <= 0.5
        assert 0.0005 <= g.cup_radius_m <= 0.1


@settings(max_examples=60, deadline=None)
@given(shape=st.lists(st.integers(0, 4), min_size=0, max_size=4),
       dtype=st.sampled_from([np.float32, np.float64, np.uint16, np.int32, bool, np.complex64]),
       fill=st.sampled_from([0.0, 0.5, -1.0, np.nan, np.inf]))
def test_any_depth_array_is_valid_or_an_input_error(shape, dtype, fill):
    import warnings

    from multicup.errors import InputError
    from multicup.images import validate_depth

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        arr = np.full(shape, fill).astype(dtype)
    try:
        d = validate_depth(arr)
    except InputError as exc:
        assert "\n" not in str(exc)
    else:
        assert d.ndim == 2 and d.dtype == np.float32 and np.all(np.isfinite(d)) and (d > 0).any()


# --- damaged files: seeded mutations of good files give a domain error or a result, never another exception --


def _mutations(data: bytes, rng, n: int):
    for _ in range(n):
        b, k = bytearray(data), rng.randrange(4)
        if k == 0:
            yield bytes(b[: rng.randrange(len(b) + 1)])  # cut off
        elif k == 1:
            for _ in range(rng.randrange(1, 20)):
                b[rng.randrange(len(b))] = rng.randrange(256)  # flipped bytes
            yield bytes(b)
        elif k == 2:
            yield bytes(b[: rng.randrange(len(b))]) + bytes(rng.randrange(256) for _ in range(rng.randrange(50)))
        else:
            yield bytes(rng.randrange(256) for _ in range(rng.randrange(200)))  # noise


@pytest.mark.parametrize("suffix", [".npy", ".png", ".json", ".txt", ".yaml", ".h5"])
def test_damaged_files_give_domain_errors(suffix, inputs, tmp_path):
    import random
    import warnings

    import h5py

    from multicup.datasets import files as F
    from multicup.errors import MulticupError
    from multicup.gripper import load_gripper

    depth = np.load(inputs / "depth.npy")
    if suffix == ".png":
        Image.fromarray(np.rint(depth * 10000).astype(np.uint16)).save(tmp_path / "g.png")
    elif suffix == ".h5":
        with h5py.File(tmp_path / "g.h5", "w") as f:
            f.create_dataset("results", data=np.zeros((1, 3, 60, 80), np.float32))
    good = {".npy": (inputs / "depth.npy").read_bytes(), ".txt": (inputs / "K.txt").read_bytes(),
            ".json": json.dumps(_FX).encode(), ".yaml": GOOD_GRIPPER.encode()}.get(suffix) or (tmp_path / f"g{suffix}").read_bytes()
    shape = (480, 640)
    readers = {
        ".npy": [F.read_depth, lambda p: F.read_affordance(p, shape), lambda p: F.read_mask(p, shape),
                 lambda p: F.read_instances(p, shape), lambda p: F.read_intrinsics(p, 640, 480), F.read_camera_pose],
        ".png": [lambda p: F.read_depth(p, 1e-4), lambda p: F.read_affordance(p, shape), lambda p: F.read_mask(p, shape),
                 lambda p: F.read_color(p, shape), lambda p: F.read_instances(p, shape)],
        ".json": [lambda p: F.read_intrinsics(p, 640, 480), F.read_camera_pose],
        ".txt": [lambda p: F.read_intrinsics(p, 640, 480), F.read_camera_pose],
        ".yaml": [load_gripper],
        ".h5": [lambda p: F.read_affordance(p, shape)],
    }[suffix]
    rng = random.Random(16)
    p = tmp_path / f"m{suffix}"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for data in _mutations(good, rng, 60):
            p.write_bytes(data)
            for read in readers:
                try:
                    read(p)
                except MulticupError as exc:
                    assert "\n" not in str(exc)
