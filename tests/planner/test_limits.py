"""Workspace limits (multicup.planner.limits): a box in the world and a pixel region of the image, on a
cell scene with affordable surfaces outside the tote (robot-like arm bases, a part on the table)."""

import numpy as np
import pytest

import multicup
from multicup.config import PlannerConfig, make_config
from multicup.datasets.procedural import BIN_INNER_BOX_M, cell_scene
from multicup.errors import ConfigError
from multicup.geometry.transforms import apply_transform
from multicup.planner.limits import grasp_within_limits, inside_box, roi_mask
from multicup.types import Grasp


@pytest.fixture(scope="module")
def scene():
    return cell_scene(seed=0)


def _grasps(p):
    return [p.best] + p.alternatives if p.best is not None else []


def _outside(grasps, box):
    return [g for g in grasps if not inside_box(g.cup_centers[g.active_cups], box).all()]


def _tote_roi(scene) -> tuple[int, int, int, int]:
    """The tote's inner box projected into the image: its pixel bounding box."""
    x0, y0, z0, x1, y1, z1 = BIN_INNER_BOX_M
    corners = np.array([[x, y, z] for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)])
    T_cw = np.linalg.inv(scene.observation.T_world_camera)
    vu = scene.observation.intrinsics.project(apply_transform(T_cw, corners))
    return (int(np.floor(vu[:, 1].min())), int(np.floor(vu[:, 0].min())), int(np.ceil(vu[:, 1].max())),
            int(np.ceil(vu[:, 0].max())))


def test_without_limits_the_planner_grasps_outside_the_tote(scene):
    p = multicup.plan(scene.observation, scene.affordance, "two-cup", PlannerConfig(auto_workspace=False))
    assert len(_outside(_grasps(p), BIN_INNER_BOX_M)) > 0  # the arm bases and the part are affordable


def test_the_detected_workspace_keeps_every_active_cup_inside_the_tote(scene):
    for gripper in ("two-cup", "four-cup"):
        p = multicup.plan(scene.observation, scene.affordance, gripper)  # the default: the detected workspace
        assert p.surroundings is not None and p.surroundings.kind == "container"
        assert p.mode == "multi"
        assert _outside(_grasps(p), BIN_INNER_BOX_M) == []


def test_a_workspace_box_keeps_every_active_cup_inside(scene):
    cfg = PlannerConfig(workspace_m=BIN_INNER_BOX_M)
    for gripper in ("two-cup", "four-cup"):
        p = multicup.plan(scene.observation, scene.affordance, gripper, cfg)
        assert p.mode == "multi"
        assert _outside(_grasps(p), BIN_INNER_BOX_M) == []


def test_a_pixel_region_keeps_every_active_cup_inside_it(scene):
    roi = _tote_roi(scene)
    p = multicup.plan(scene.observation, scene.affordance, "two-cup", PlannerConfig(roi_px=roi))
    assert p.mode == "multi"
    T_cw = np.linalg.inv(scene.observation.T_world_camera)
    for g in _grasps(p):
        vu = scene.observation.intrinsics.project(apply_transform(T_cw, g.cup_centers[g.active_cups]))
        assert (vu[:, 1] >= roi[0] - 0.5).all() and (vu[:, 1] <= roi[2] + 0.5).all()
        assert (vu[:, 0] >= roi[1] - 0.5).all() and (vu[:, 0] <= roi[3] + 0.5).all()
    assert _outside(_grasps(p), BIN_INNER_BOX_M) == []  # the tote's pixels hold no arm base


def test_limits_on_hand_made_grasps():
    box = (0.0, 0.0, 0.0, 1.0, 1.0, 1.0)
    g = Grasp("multi", np.array([0.5, 0.5, 0.5]), np.eye(3), np.array([[0.5, 0.5, 0.5], [1.2, 0.5, 0.5]]),
              np.array([True, True]), 2, (0, 1), 0.0)
    assert not grasp_within_limits(g, box)
    off = Grasp("multi", g.position, g.rotation, g.cup_centers, np.array([True, False]), 1, (0,), 0.0)
    assert grasp_within_limits(off, box)  # a disabled cup may overhang
    np.testing.assert_array_equal(roi_mask((3, 4), (1, 0, 2, 1)),
                                  [[0, 1, 1, 0], [0, 1, 1, 0], [0, 0, 0, 0]])


@pytest.mark.parametrize("kw, text", [
    (dict(workspace_m=(0, 0, 0, -1, 1, 1)), "each min below its max"),
    (dict(workspace_m=(0, 0, 0, float("nan"), 1, 1)), "finite"),
    (dict(roi_px=(10, 0, 5, 5)), "u0 <= u1"),
    (dict(roi_px=(-1, 0, 5, 5)), "none negative"),
])
def test_bad_limits_are_config_errors(kw, text):
    with pytest.raises(ConfigError, match=text):
        make_config(**kw)


def test_a_box_that_every_multi_cup_grasp_overhangs_falls_back_to_a_single_cup():
    from multicup.datasets.procedural import two_boxes_scene

    s = two_boxes_scene()  # two boxes 50 mm apart along x; a box ending at x = 18 mm cuts the right one
    box = (-0.1, -0.1, -0.1, 0.018, 0.1, 0.5)
    p = multicup.plan(s.observation, s.affordance, "two-cup", PlannerConfig(workspace_m=box))
    assert p.mode == "single"
    assert _outside(_grasps(p), box) == []
    assert multicup.plan(s.observation, s.affordance, "two-cup").mode == "multi"  # without the box: both boxes


def test_limits_at_a_working_resolution():
    s = cell_scene(seed=0, width=1280, height=960)  # f = 2
    roi = tuple(2 * x for x in _tote_roi(cell_scene(seed=0)))
    p = multicup.plan(s.observation, s.affordance, "two-cup", PlannerConfig(workspace_m=BIN_INNER_BOX_M, roi_px=roi))
    assert p.counts["working_factor"] == 2 and p.mode == "multi"
    assert _outside(_grasps(p), BIN_INNER_BOX_M) == []


def test_cups_on_mask_slack_equals_a_grown_mask():
    """The window looked at under each cup is the mask grown by a (2 s + 1) maximum filter, border included."""
    from scipy import ndimage

    from multicup.datasets.procedural import two_boxes_scene
    from multicup.planner.limits import cups_on_mask

    s = two_boxes_scene()
    obs = s.observation
    p = multicup.plan(obs, s.affordance, multicup.load_gripper("four-cup"), PlannerConfig(auto_workspace=False))
    grasps = [p.best, *p.alternatives]
    rng = np.random.default_rng(0)
    for trial in range(30):
        mask = rng.random(obs.shape) < rng.uniform(0.001, 0.05)
        if trial % 5 == 0:  # a mask that reaches the border only
            mask[:] = False
            mask[0, :] = mask[:, -1] = True
        for slack in (0, 1, 2):
            grown = ndimage.maximum_filter(mask, size=2 * slack + 1) if slack else mask
            for g in grasps:
                assert cups_on_mask(g, mask, obs.intrinsics, obs.T_world_camera, slack_px=slack) == \
                    cups_on_mask(g, grown, obs.intrinsics, obs.T_world_camera)


def test_cups_on_mask_slack_reaches_exactly_that_far():
    from multicup.datasets.procedural import two_boxes_scene
    from multicup.planner.limits import cup_pixels, cups_on_mask

    s = two_boxes_scene()
    obs = s.observation
    g = multicup.plan(obs, s.affordance, multicup.load_gripper("two-cup"), PlannerConfig(auto_workspace=False)).best
    px = cup_pixels(np.asarray(g.cup_centers)[g.active_cups], obs.intrinsics, obs.T_world_camera)
    for off in (1, 2, 3):
        mask = np.zeros(obs.shape, bool)
        mask[px[:, 0] + off, px[:, 1] - off] = True  # each cup's pixel moved off diagonally
        got = [cups_on_mask(g, mask, obs.intrinsics, obs.T_world_camera, slack_px=s) for s in (0, 1, 2, 3)]
        assert got == [s >= off for s in (0, 1, 2, 3)]
