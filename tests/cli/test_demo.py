"""``multicup demo``: the default packed tote, the check against the true segmentation, bad options."""

from __future__ import annotations

import json

import numpy as np
import pytest

from multicup.cli import main
from multicup.cli.demo import lifts_distinct_objects, true_objects_under_cups
from multicup.geometry.camera import Intrinsics
from multicup.geometry.transforms import default_T_world_camera
from multicup.types import Grasp


def _grasp(cup_centers, active, n_objects) -> Grasp:
    k = len(cup_centers)
    return Grasp(mode="multi", position=np.mean(cup_centers, axis=0), rotation=np.eye(3),
                 cup_centers=np.asarray(cup_centers, dtype=np.float64), active_cups=np.asarray(active, dtype=bool),
                 n_objects=n_objects, contact_labels=tuple(range(k)), score=0.0)


def test_true_objects_under_cups_reads_the_segmentation_at_each_active_cup():
    intr = Intrinsics(100.0, 100.0, 49.5, 39.5, 100, 80)
    seg = np.zeros((80, 100), np.int32)
    seg[:, :50], seg[:, 50:] = 3, 4  # two objects side by side in the image
    T = default_T_world_camera()  # world = camera turned about x: a point (x, -y, -z) in the world
    left, right = (-0.1, 0.0, -0.5), (0.1, 0.0, -0.5)
    assert true_objects_under_cups(_grasp([left, right], [True, True], 2), seg, intr, T) == [3, 4]
    assert true_objects_under_cups(_grasp([left, right], [True, False], 1), seg, intr, T) == [3]
    assert true_objects_under_cups(_grasp([left, (5.0, 0.0, -0.5)], [True, True], 2), seg, intr, T) == [3, -1]


@pytest.mark.parametrize("claimed, labels, ok", [(2, [3, 4], True), (2, [3, 3], False), (1, [3, 4], False),
                                                 (2, [3, 0], False), (2, [-1, -1], False), (3, [1, 2, 5], True)])
def test_lifts_distinct_objects_needs_a_claim_and_a_different_true_object_per_cup(claimed, labels, ok):
    assert lifts_distinct_objects(claimed, labels) is ok


def test_demo_default_packed_tote_lifts_two_different_objects(tmp_path, capsys):
    pytest.importorskip("pybullet", reason="needs pybullet (pip install multicup[sim])")
    pytest.importorskip("torch", reason="the demo's default affordance is the shipped network")
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out)]) == 0
    assert {p.name for p in out.iterdir()} >= {"scene.npz", "affordance.png", "plan.png", "plan.json"}
    data = json.loads((out / "plan.json").read_text())
    assert data["scene"]["layout"] == "packed" and data["scene"]["seed"] == 0
    if "analytic" in data["affordance_source"]:
        pytest.skip(f"the shipped network did not run here ({data['affordance_source']})")
    best, check = data["best"], data["best_true_objects"]
    assert best["n_objects"] >= 2 and check["distinct_objects"], f"best grasp on true objects {check['labels']}"
    seg = np.load(out / "scene.npz")["segmentation"]
    assert len(set(check["labels"])) >= 2 and set(check["labels"]) <= set(np.unique(seg[seg > 0]).tolist())
    assert "lifts 2 different objects" in capsys.readouterr().out


@pytest.mark.parametrize("argv, match", [(["--layout", "stacked"], "--layout must be one of drop, packed, mixed"),
                                         (["--seed", "-1"], "--seed must be >= 0")])
def test_demo_bad_option_is_a_one_line_error(tmp_path, capsys, argv, match):
    assert main(["demo", "--out", str(tmp_path / "demo"), *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and match in err
    assert not (tmp_path / "demo").exists()
