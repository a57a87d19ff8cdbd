"""Dataset readers on the real frames and the evaluation command end to end."""

import json

import numpy as np
import pytest

from multicup.cli import main
from multicup.datasets import graspnet, suction_fcn
from multicup.errors import InputError


def test_suction_fcn_reader(fcn_dir):
    f = suction_fcn.load_frame(fcn_dir)
    assert f.observation.shape == (480, 640) and f.affordance_source == "network"
    assert f.background_depth is not None and f.color.shape == (480, 640, 3)
    assert abs(f.observation.intrinsics.cx - 311.354492) < 1e-6
    with pytest.raises(InputError, match="8-bit"):
        suction_fcn.load_frame(fcn_dir, depth_file=fcn_dir / "test-image.depth.ourdata.png")


def test_suction_fcn_label_png(tmp_path):
    lab = np.zeros((4, 5), np.uint8)
    lab[1, 1], lab[2, 2] = 128, 255
    from PIL import Image

    Image.fromarray(lab).save(tmp_path / "l.png")
    aff = suction_fcn.read_label_affordance(tmp_path / "l.png", (4, 5))
    assert aff[1, 1] == 1 and aff[2, 2] == 0 and aff.sum() == 1
    lab[0, 0] = 7
    Image.fromarray(lab).save(tmp_path / "bad.png")
    with pytest.raises(InputError, match="only 0, 128, 255"):
        suction_fcn.read_label_affordance(tmp_path / "bad.png", (4, 5))


def test_graspnet_reader(shared_data):
    d = shared_data / "graspnet_example"
    if not (d / "meta.mat").exists():
        pytest.skip(f"GraspNet example frame not found at {d}")
    f = graspnet.load_frame(d)
    assert f.observation.shape == (720, 1280) and f.factor_depth == 1000.0
    assert f.object_ids.tolist() == [1, 3, 6, 9, 23, 27, 52, 62, 39]
    valid = f.observation.depth[f.workspace_mask & (f.observation.depth > 0)]
    assert 0.40 < np.median(valid) < 0.50  # README: median 451 mm inside the workspace
    assert abs(f.observation.intrinsics.fx - 631.54864502) < 1e-6


def test_evaluate_command_on_the_real_frames(fcn_dir, shared_data, tmp_path):
    rc = main(["evaluate", "--dataset", "suction-fcn", "--path", str(fcn_dir), "--gripper", "two-cup",
               "--out", str(tmp_path)])
    assert rc == 0
    report = (tmp_path / "report.md").read_text()
    assert "6.28e-03" in report and "paper-faithful" in report and "ours" in report
    data = json.loads((tmp_path / "results.json").read_text())
    cups = data["results"][0]["cups"]
    assert {c["mode"] for c in cups} == {"paper", "refined"}
    assert all(c["position_error_m"] < 0.01 for c in cups)  # Eq. 4 holds for every evaluated cup
    assert (tmp_path / "errors.png").exists() and list((tmp_path / "overlays").glob("*.png"))
    assert data["results"][0]["skipped"]  # the 8-bit ourdata frame is refused, with its reason
