"""Inputs that once gave a plan with no hint of what went wrong: each is now a one-line error, or a plan
whose ``warnings`` say why nothing was planned."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import multicup
from multicup.cli import main
from multicup.datasets.procedural import two_boxes_scene
from multicup.errors import ConfigError, InputError
from multicup.io.plan_document import PlanDocument
from tests.conftest import write_frame_files

# every case here: no child process outlives it (tests/conftest.py no_process_left)
pytestmark = pytest.mark.usefixtures("no_process_left")


@pytest.fixture(scope="module")
def scene():
    return two_boxes_scene()


def test_an_roi_outside_the_image_is_refused(scene):
    with pytest.raises(InputError, match=r"ROI \[700, 10, 800, 20\] .* wholly outside the 640x480 image"):
        multicup.plan(scene.observation, scene.affordance, "two-cup", multicup.PlannerConfig(roi_px=(700, 10, 800, 20)))


@pytest.mark.parametrize("settings, instances, warning", [
    ({"roi_px": (0, 0, 20, 20)}, None, "no affordable pixel lies inside the ROI"),
    ({"workspace_m": (5, 5, 5, 6, 6, 6)}, None, "no affordable pixel lies inside the workspace box"),
    ({}, "zeros", "the instance labels name no object"),
])
def test_limits_that_leave_nothing_say_so(scene, settings, instances, warning):
    obs = scene.observation
    inst = np.zeros(obs.shape, np.int64) if instances == "zeros" else None
    p = multicup.plan(obs, scene.affordance, "two-cup", multicup.PlannerConfig(**settings), instances=inst)
    assert p.mode == "none" and p.best is None and len(p.warnings) == 1 and p.warnings[0].startswith(warning)
    assert p.to_dict()["warnings"] == list(p.warnings)


def test_a_plan_without_trouble_has_no_warnings_key(scene):
    p = multicup.plan(scene.observation, scene.affordance, "two-cup")
    assert p.mode == "multi" and p.warnings == () and "warnings" not in p.to_dict()


def test_millimetres_are_refused_whatever_the_backend_and_limits(scene):
    o = scene.observation
    mm = multicup.Observation(o.depth * 1000, o.intrinsics, o.T_world_camera)
    for cfg in (multicup.PlannerConfig(), multicup.PlannerConfig(auto_workspace=False),
                multicup.PlannerConfig(workspace_m=(-1, -1, -1, 1, 1, 1))):
        with pytest.raises(InputError, match="millimetres"):
            multicup.plan(mm, scene.affordance, "two-cup", cfg)


def test_a_device_the_machine_lacks_is_refused_on_any_backend(scene):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    with pytest.raises(ConfigError, match="CUDA is not available"):
        multicup.plan(scene.observation, scene.affordance, "two-cup", multicup.PlannerConfig(device="cuda"))


def test_the_cli_writes_the_warnings_and_refuses_an_roi_off_the_image(tmp_path, capsys):
    d = write_frame_files(tmp_path)
    base = ["plan", "--depth", str(d / "depth.npy"), "--intrinsics", str(d / "K.txt"), "--affordance", str(d / "aff.npy")]
    assert main([*base, "--out", str(tmp_path / "a"), "--workspace", "5,5,5,6,6,6"]) == 0
    doc = json.loads((tmp_path / "a" / "plan.json").read_text())
    assert doc["mode"] == "none" and doc["warnings"] == ["no affordable pixel lies inside the workspace box"]
    capsys.readouterr()
    assert main([*base, "--out", str(tmp_path / "b"), "--roi", "900,0,950,10"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "wholly outside the 640x480 image" in err and not (tmp_path / "b").exists()


@pytest.mark.parametrize("where, value", [("rotation", [[math.nan] * 3] * 3), ("position", [0.0, math.inf, 0.0]),
                                          ("rotation", [[1.0, 0.0], [0.0, 1.0]])])
def test_a_plan_with_a_non_finite_pose_is_refused_by_the_reader(scene, tmp_path, where, value, capsys):
    d = write_frame_files(tmp_path)
    assert main(["plan", "--depth", str(d / "depth.npy"), "--intrinsics", str(d / "K.txt"), "--affordance",
                 str(d / "aff.npy"), "--out", str(tmp_path / "p")]) == 0
    path = tmp_path / "p" / "plan.json"
    doc = json.loads(path.read_text())
    doc["alternatives"][0][where] = value
    doc.pop("format")  # (a hand-edited file: the suite's schema check skips documents without it)
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=rf"alternatives\[0\]\.{where} must be"):
        PlanDocument.read(path)
    capsys.readouterr()
    assert main(["view", str(tmp_path / "p"), "--out", str(tmp_path / "v.html")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "must be" in err and "Traceback" not in err
