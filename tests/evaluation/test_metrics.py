"""Pose-error metrics on hand-built grasps with known errors."""

import dataclasses

import numpy as np
import pytest

from multicup.evaluation.metrics import grasp_errors, mean_sd
from multicup.gripper import load_gripper
from multicup.types import Grasp


def _plane(n_pts=40000, size=0.2, tilt_deg=0.0, z0=0.1, seed=0):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-size / 2, size / 2, (n_pts, 2))
    t = np.deg2rad(tilt_deg)
    z = z0 + xy[:, 0] * np.tan(t)
    return np.c_[xy, z], np.array([-np.sin(t), 0.0, np.cos(t)])


def _grasp(position, R, cups, active=None):
    centres = position + cups @ R.T
    act = np.ones(len(cups), bool) if active is None else np.asarray(active)
    return Grasp("multi", np.asarray(position, float), R, centres, act, 1, (0,) * int(act.sum()), 0.0)


def test_perfect_grasp_has_zero_error():
    g = load_gripper("two-cup")
    pts, n = _plane()
    grasp = _grasp([0.0, 0.0, 0.1], np.eye(3), g.cups)
    e = grasp_errors([grasp], pts, g.cups, g.cup_radius_m)
    assert len(e.position_error) == 2
    assert e.position_error.max() < 5e-4  # nearest of 40000 random points lies within a fraction of a mm
    assert e.orientation_error_deg.max() < 0.1
    assert e.plane_offset.max() < 1e-9


def test_known_tilt_hover_and_shift():
    g = load_gripper("two-cup")
    pts, n = _plane(tilt_deg=6.0)
    # gripper axis straight up over a plane tilted 6 deg: orientation error 6 deg per cup
    grasp = _grasp([0.0, 0.0, 0.1], np.eye(3), g.cups)
    e = grasp_errors([grasp], pts, g.cups, g.cup_radius_m)
    np.testing.assert_allclose(e.orientation_error_deg, 6.0, atol=0.2)
    # on a flat plane, a gripper hovering 3 mm above: plane offset 3 mm, position error ~ sqrt(25^2+3^2)-25
    flat, _ = _plane()
    hover = _grasp([0.0, 0.0, 0.103], np.eye(3), g.cups)
    e = grasp_errors([hover], flat, g.cups, g.cup_radius_m)
    np.testing.assert_allclose(e.plane_offset, 0.003, atol=2e-4)
    np.testing.assert_allclose(e.position_error, np.hypot(0.025, 0.003) - 0.025, atol=4e-4)
    # only active cups count
    half = dataclasses.replace(hover, active_cups=np.array([True, False]))
    assert len(grasp_errors([half], flat, g.cups, g.cup_radius_m).cup) == 1


def test_mean_sd_ignores_nan():
    assert mean_sd(np.array([1.0, 3.0, np.nan])) == (2.0, 1.0)
    m, s = mean_sd(np.array([]))
    assert np.isnan(m) and np.isnan(s)


def test_errors_against_the_true_surface(tmp_path):
    """A frame with a noise-free depth is also scored against it: with the sensed depth itself as the
    truth the two sets of figures coincide; with real noise the sensed-cloud figures differ from the true ones."""
    import multicup.datasets.procedural as P
    from multicup.evaluation.report import write_report
    from multicup.evaluation.table1 import EvalFrame, evaluate, summarise_table1
    from multicup.gripper import load_gripper
    from multicup.sim.sensor import smooth_noise

    s = P.two_boxes_scene()
    clean = s.observation.depth
    rng = np.random.default_rng(1)
    noisy = np.where(clean > 0, clean + 0.0015 * smooth_noise(rng, clean.shape, 12.0), 0).astype(np.float32)
    obs = dataclasses.replace(s.observation, depth=noisy)
    g = load_gripper("two-cup")
    same = evaluate("synthetic", [EvalFrame("f", obs, s.affordance, noisy, noisy > 0, truth_depth=noisy)], [g], ["refined"])
    for c in same.cups:
        for k in ("position_error_m", "orientation_error_deg", "plane_offset_m"):
            assert c[f"{k}_true"] == pytest.approx(c[k], abs=1e-9)
    res = evaluate("synthetic", [EvalFrame("f", obs, s.affordance, noisy, noisy > 0, truth_depth=clean)], [g], ["refined"])
    assert res.cups and all("orientation_error_deg_true" in c for c in res.cups)
    diff = [abs(c["orientation_error_deg_true"] - c["orientation_error_deg"]) for c in res.cups]
    assert max(diff) > 0.05
    s_ = summarise_table1(res, "two-cup", "refined")
    assert np.isfinite(s_["orientation_error_deg_true"][0])
    without = evaluate("synthetic", [EvalFrame("f", obs, s.affordance, noisy, noisy > 0)], [g], ["refined"])
    assert not np.isfinite(summarise_table1(without, "two-cup", "refined")["orientation_error_deg_true"][0])
    write_report(tmp_path, [res], ["two-cup"], ["refined"], "test", {})
    assert "noise-free surface" in (tmp_path / "report.md").read_text()


def test_synthetic_frames_keep_the_bin_as_the_workspace(tmp_path):
    """Pixels outside the bin and its contents (segmentation -1) are neither planned on nor scored."""
    from multicup.evaluation.sources import synthetic_frames
    from tests.training.test_training import write_scenes

    paths = write_scenes(tmp_path / "s", n=1)
    seg = np.load(paths[0])["segmentation"].copy()
    seg[:, :10] = -1  # a strip of ground beside the bin
    d = dict(np.load(paths[0]))
    d["segmentation"] = seg
    np.savez_compressed(paths[0], **d)
    (fr,) = synthetic_frames(tmp_path / "s", lambda depth, K, T: np.ones(depth.shape, np.float32), "test")
    outside = seg < 0
    assert outside.any() and (fr.affordance[outside] == 0).all() and (fr.affordance[~outside] == 1).all()
    assert not fr.region[outside].any() and (fr.truth_depth[outside] == 0).all()
    assert fr.region[~outside].any()
