"""Known-answer scenes of the support and container detection (multicup.geometry.surroundings)."""

from __future__ import annotations

import numpy as np
import pytest

import multicup
from multicup.datasets.procedural import Box, look_down_camera, render
from multicup.geometry.camera import Intrinsics
from multicup.geometry.height_grid import fill_basins, hull_mask
from multicup.geometry.surroundings import detect_surroundings
from tests.conftest import SHARED_DATA as SHARED

AUTO = multicup.PlannerConfig()  # the default: the workspace detected from the depth
assert AUTO.auto_workspace


def _box(x, y, sx, sy, sz, z0=0.0):
    return Box(np.array([x, y, z0 + sz / 2]), np.array([sx, sy, sz]))


def _tote(cx=0.0, cy=0.0, lx=0.40, ly=0.30, wall=0.15, t=0.01):
    """Four walls of an open tote standing on the floor (inner size lx x ly)."""
    return [_box(cx, cy + (ly + t) / 2, lx + 2 * t, t, wall), _box(cx, cy - (ly + t) / 2, lx + 2 * t, t, wall),
            _box(cx + (lx + t) / 2, cy, t, ly, wall), _box(cx - (lx + t) / 2, cy, t, ly, wall)]


def _keep_on(scene, surr, index):
    """Fraction of object ``index``'s pixels that are kept."""
    m = scene.segmentation == index
    return float(surr.keep[m].mean()) if m.any() else float("nan")


def test_fill_basins_fills_an_enclosed_pit_only():
    h = np.zeros((20, 20))
    h[5:15, 5:15] = -1.0  # a pit
    h[5:15, 5:8] = 0.0
    h[0:20, 17:20] = -2.0  # a trench open to the border drains
    f = fill_basins(h)
    assert np.all(f >= h)
    assert np.allclose(f[6:14, 9:14], 0.0) and np.allclose(f[:, 18], -2.0)


def test_hull_mask_of_an_l_shape_is_its_triangle_closure():
    m = np.zeros((10, 10), bool)
    m[1:9, 1] = True
    m[8, 1:9] = True
    hull = hull_mask(m)
    assert hull[1, 1] and hull[8, 8] and hull[6, 3] and not hull[2, 7]


def test_table_with_objects_and_arm_bases_beside_it():
    """A table top (the support) with two boxes; two robot arm bases rise from the floor beyond the table
    at the edge of the view: neither the table nor the arm bases are kept, both boxes are."""
    K, T = look_down_camera(0.9, fx=500.0)
    table = _box(0.0, 0.0, 0.50, 0.40, 0.30)
    objects = [table, _box(-0.06, 0.0, 0.08, 0.10, 0.05, z0=0.30), _box(0.08, 0.02, 0.06, 0.06, 0.04, z0=0.30),
               _box(-0.38, 0.0, 0.12, 0.12, 0.55), _box(0.38, 0.0, 0.12, 0.12, 0.55)]
    s = render(objects, K, T)
    surr = detect_surroundings(s.observation.depth, K)
    assert surr.kind == "support"
    assert _keep_on(s, surr, 0) < 0.01  # the table top
    assert _keep_on(s, surr, 1) > 0.9 and _keep_on(s, surr, 2) > 0.9
    assert _keep_on(s, surr, 3) < 0.01 and _keep_on(s, surr, 4) < 0.01  # the arm bases
    assert (surr.keep & (s.segmentation == -1)).sum() == 0  # the floor
    p = multicup.plan(s.observation, s.affordance, "two-cup", AUTO)
    assert p.surroundings is not None and p.surroundings.kind == "support"


def test_an_object_touching_an_arm_base_in_the_image_is_kept():
    """A box at the table's edge whose image touches a robot's base (seen from above: a step of 25 cm, no
    side face) that rises from beyond the table and leaves the view: the base is split off at the
    height jump and dropped, the box is kept."""
    K = Intrinsics(500.0, 500.0, 319.5, 239.5, 640, 480)
    depth = np.full((480, 640), 0.90)  # the floor
    depth[60:420, 80:520] = 0.60  # the table
    depth[200:280, 440:520] = 0.56  # a box on it, at its right edge
    depth[150:330, 520:640] = 0.31  # the base beyond the edge, 25 cm above the box
    depth[220:260, 150:210] = 0.55  # another box, in the middle
    surr = detect_surroundings(depth, K)
    assert surr.kind == "support"
    assert surr.keep[205:275, 445:515].mean() > 0.9 and surr.keep[225:255, 155:205].mean() > 0.9
    table = np.zeros(depth.shape, bool)
    table[65:415, 85:435] = True
    table[215:265, 145:215] = False
    assert surr.keep[150:330, 525:640].mean() < 0.01 and surr.keep[table].mean() < 0.01


def test_a_band_of_missing_depth_does_not_split_the_support():
    """A shadow band with no depth across the whole table: both halves are one support, and the objects
    on either side of it are kept."""
    K, T = look_down_camera(0.9, fx=500.0)
    objects = [_box(0.0, 0.0, 0.60, 0.50, 0.30), _box(-0.12, 0.0, 0.08, 0.10, 0.05, z0=0.30),
               _box(0.12, 0.0, 0.08, 0.10, 0.05, z0=0.30)]
    s = render(objects, K, T)
    depth = s.observation.depth.copy()
    c = depth.shape[1] // 2
    depth[:, c - 6 : c + 6] = 0.0
    surr = detect_surroundings(depth, K)
    assert surr.kind == "support"
    assert _keep_on(s, surr, 1) > 0.9 and _keep_on(s, surr, 2) > 0.9
    assert (surr.keep & (s.segmentation == 0)).sum() == 0  # the table top, both halves


def test_empty_tote_plans_nothing():
    K, T = look_down_camera(0.8, fx=500.0)
    s = render(_tote(), K, T)
    surr = detect_surroundings(s.observation.depth, K)
    assert surr.kind == "container" and not surr.floor_is_objects
    assert surr.keep.sum() == 0
    aff = np.ones(s.observation.shape, np.float32)  # everything affordable: still nothing to pick
    p = multicup.plan(s.observation, aff, "two-cup", AUTO)
    assert p.mode == "none"
    p_off = multicup.plan(s.observation, aff, "two-cup", multicup.PlannerConfig(auto_workspace=False))
    assert p_off.mode != "none"  # the floor and the rim are flat: without the detection they are picked


def test_tote_with_one_box_keeps_the_box_not_the_floor_or_walls():
    K, T = look_down_camera(0.8, fx=500.0)
    s = render(_tote() + [_box(0.05, 0.03, 0.12, 0.08, 0.06)], K, T)
    surr = detect_surroundings(s.observation.depth, K)
    assert surr.kind == "container"
    assert _keep_on(s, surr, 4) > 0.9
    assert (surr.keep & (s.segmentation < 4)).sum() == 0  # floor (-1) and the four walls
    assert surr.rim_height_m == pytest.approx(0.15, abs=0.01)
    p = multicup.plan(s.observation, s.affordance, "two-cup", AUTO)
    assert p.best is not None and all(c == 4 for c in np.asarray(p.best.contact_labels)[p.best.active_cups]) or \
        p.mode != "none"


def test_tote_whose_floor_is_hidden_by_a_full_layer_keeps_the_box_tops():
    """Twelve boxes fill the tote's floor (4 mm seams): the box tops are the lowest level, read as an
    object layer, and stay."""
    K, T = look_down_camera(0.8, fx=500.0)
    lx, ly, gap = 0.40, 0.30, 0.004
    bx, by = (lx - 3 * gap) / 4, (ly - 2 * gap) / 3
    boxes = [_box(-lx / 2 + bx / 2 + i * (bx + gap), -ly / 2 + by / 2 + j * (by + gap), bx, by, 0.08)
             for i in range(4) for j in range(3)]
    s = render(_tote() + boxes, K, T)
    surr = detect_surroundings(s.observation.depth, K)
    assert surr.kind == "container" and surr.floor_is_objects
    tops = (s.segmentation >= 4) & (s.affordance > 0)  # the box tops (a cup radius in from their edges)
    assert surr.keep[tops].mean() > 0.95


@pytest.mark.parametrize("tilt", [15.0, 20.0])
def test_tilted_camera_keeps_the_box_and_drops_the_table(tilt):
    K, T = look_down_camera(0.8, fx=500.0, tilt_deg=tilt, xy=(0.0, -0.8 * np.tan(np.radians(tilt))))
    objects = [_box(0.0, 0.0, 0.6, 0.5, 0.3), _box(0.0, 0.0, 0.10, 0.08, 0.05, z0=0.3)]
    s = render(objects, K, T)
    surr = detect_surroundings(s.observation.depth, K)
    assert surr.kind == "support"
    assert _keep_on(s, surr, 1) > 0.9 and _keep_on(s, surr, 0) < 0.01


def test_instances_label_zero_is_never_picked():
    """Two boxes, the second labelled 0 (no object) in the user's instances: no cup lands on it."""
    from multicup.datasets.procedural import two_boxes_scene

    s = two_boxes_scene()
    inst = np.where(s.segmentation == 0, 1, 0).astype(np.int64)
    p = multicup.plan(s.observation, s.affordance, "two-cup", instances=inst)
    assert p.best is not None
    grasps = [p.best] + list(p.alternatives)
    K, T = s.observation.intrinsics, s.observation.T_world_camera
    for g in grasps:
        c = np.asarray(g.cup_centers)[g.active_cups]
        pc = (c - T[:3, 3]) @ T[:3, :3]
        vu = np.rint(K.project(pc)).astype(int)
        assert np.all(inst[vu[:, 0], vu[:, 1]] > 0)


def test_paper_mode_detects_nothing():
    K, T = look_down_camera(0.8, fx=500.0)
    s = render(_tote(), K, T)
    p = multicup.plan(s.observation, np.ones(s.observation.shape, np.float32), "two-cup", multicup.PlannerConfig.paper())
    assert p.surroundings is None


@pytest.mark.skipif(not (SHARED / "realsense_totes").is_dir(), reason="../shared/data/realsense_totes is absent")
@pytest.mark.parametrize("name,kind", [("tote_packed_cartons", "container"), ("table_flat_boxes", "support"),
                                       ("tray_metal_parts", "container")])
def test_real_frames_find_their_container_or_support(name, kind):
    from multicup.datasets.files import read_depth, read_intrinsics

    d = SHARED / "realsense_totes"
    depth = read_depth(d / f"{name}.depth.png", 0.001)
    surr = detect_surroundings(depth, read_intrinsics(d / "intrinsics.json", 1280, 720))
    assert surr.kind == kind
    assert 0.01 < surr.keep.mean() < 0.3  # the objects, not the view
