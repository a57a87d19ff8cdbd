"""Analytic affordance: known answers on hand-built scenes (boxes and plates in a bin, seen from above)."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from multicup.affordance.analytic import (
    AffordanceMaps,
    AnalyticParams,
    analytic_affordance,
    segment_from_depth,
    workspace_keep,
)
from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.geometry.normals import estimate_normals

# --- a tiny ray caster: axis-aligned boxes and rectangular plates, world z up, bin floor at z = 0 -------


def camera(h: int = 240, w: int = 320, f: float = 300.0, height: float = 0.5):
    """Intrinsics and T_world_camera of a camera ``height`` m above the floor centre, looking down."""
    K = Intrinsics(f, f, (w - 1) / 2, (h - 1) / 2, w, h)
    T = np.array([[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, height], [0, 0, 0, 1.0]])
    return K, T


def render(K, T, boxes=(), plates=(), bin_half=(0.25, 0.19), wall_h=0.15, wall_t=0.01):
    """Depth (H, W) float32 and segmentation (H, W) int32 of a bin (id 0) with boxes and plates.

    boxes: ``(lo_xyz, hi_xyz, id)``; plates: ``(centre, normal, e1, half_e1, half_e2, id)`` (world frame).
    """
    H, W = K.shape
    v, u = np.indices((H, W), dtype=np.float64)
    d = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], -1) @ T[:3, :3].T
    o = T[:3, 3]
    depth = np.full((H, W), np.inf)
    seg = np.full((H, W), -1, np.int32)
    bx, by = bin_half
    solids = list(boxes) + [
        ((-bx - wall_t, -by - wall_t, -0.01), (bx + wall_t, by + wall_t, 0.0), 0),
        ((-bx - wall_t, -by - wall_t, 0), (-bx, by + wall_t, wall_h), 0),
        ((bx, -by - wall_t, 0), (bx + wall_t, by + wall_t, wall_h), 0),
        ((-bx, -by - wall_t, 0), (bx, -by, wall_h), 0),
        ((-bx, by, 0), (bx, by + wall_t, wall_h), 0),
    ]
    with np.errstate(divide="ignore", invalid="ignore"):
        for lo, hi, k in solids:
            t1 = (np.asarray(lo, float) - o) / d
            t2 = (np.asarray(hi, float) - o) / d
            t_near = np.nanmax(np.minimum(t1, t2), -1)
            t_far = np.nanmin(np.maximum(t1, t2), -1)
            hit = (t_near <= t_far) & (t_near > 0) & (t_near < depth)
            depth[hit], seg[hit] = t_near[hit], k
        for c, n, e1, a, b, k in plates:
            c, n, e1 = (np.asarray(x, float) for x in (c, n, e1))
            n, e1 = n / np.linalg.norm(n), e1 / np.linalg.norm(e1)
            e2 = np.cross(n, e1)
            t = ((c - o) @ n) / (d @ n)
            x = o + t[..., None] * d - c
            hit = (t > 0) & (np.abs(x @ e1) <= a) & (np.abs(x @ e2) <= b) & (t < depth)
            depth[hit], seg[hit] = t[hit], k
    depth[~np.isfinite(depth)] = 0
    return depth.astype(np.float32), seg


def pixel(K, T, xyz):
    """(row, col) of a world point."""
    p = np.linalg.inv(T) @ np.append(np.asarray(xyz, float), 1.0)
    return int(round(K.cy + K.fy * p[1] / p[2])), int(round(K.cx + K.fx * p[0] / p[2]))


def tilted_plate(angle_deg: float, k: int = 1, centre=(0.0, 0.0, 0.15), half=0.06):
    a = np.radians(angle_deg)
    return (centre, (np.sin(a), 0.0, np.cos(a)), (0.0, 1.0, 0.0), half, half, k)


BOX = ((-0.06, -0.06, 0.0), (0.06, 0.06, 0.10), 1)
TWO_BOXES = [((-0.15, -0.06, 0), (-0.03, 0.06, 0.10), 1), ((0.03, -0.05, 0), (0.13, 0.05, 0.06), 2)]


@pytest.fixture(scope="module")
def box_scene():
    K, T = camera()
    depth, seg = render(K, T, [BOX])
    maps = analytic_affordance(depth, K, segmentation=seg, T_world_camera=T)
    return K, T, depth, seg, maps


def iou(a, b):
    return np.count_nonzero(a & b) / max(1, np.count_nonzero(a | b))


# --- smoke / shape ------------------------------------------------------------------------------


def test_outputs_are_float32_maps_in_unit_range(box_scene):
    K, T, depth, seg, maps = box_scene
    assert isinstance(maps, AffordanceMaps)
    for m in (maps.quality, maps.approachability, maps.affordance):
        assert m.shape == depth.shape and m.dtype == np.float32
        assert m.min() >= 0.0 and m.max() <= 1.0
    np.testing.assert_array_equal(maps.affordance, maps.quality * maps.approachability)


def test_default_camera_pose_and_flat_plane():
    K = Intrinsics(300.0, 300.0, 31.5, 31.5, 64, 64)
    maps = analytic_affordance(np.full((64, 64), 0.5, np.float32), K)
    assert maps.affordance[32, 32] > 0.9
    assert maps.quality[0, 0] == 0.0  # the rim leaves the image


# --- known answers ------------------------------------------------------------------------------


def test_flat_box_top_affordable_in_middle_not_across_edge(box_scene):
    K, T, depth, seg, maps = box_scene
    q, aff = maps.quality, maps.affordance
    centre = pixel(K, T, (0.0, 0.0, 0.10))
    assert aff[centre] > 0.9
    # on the edge and 5 mm inside it the 10 mm rim crosses the edge: no seal
    for x in (0.059, 0.055):
        assert q[pixel(K, T, (x, 0.0, 0.10))] == 0.0
        assert q[pixel(K, T, (0.0, -x, 0.10))] == 0.0
    # 20 mm inside the edge the rim fits: sealed, but less stable than the centre
    inner = pixel(K, T, (0.04, 0.0, 0.10))
    assert 0.5 <= q[inner] < q[centre]
    # quality falls off monotonically from the centre along a row
    row = q[centre[0], centre[1] : inner[1] + 1]
    assert np.all(np.diff(row) <= 1e-6)


def test_bin_and_background_never_affordable():
    K, T = camera()
    depth, seg = render(K, T, TWO_BOXES)
    maps = analytic_affordance(depth, K, segmentation=seg, T_world_camera=T)
    assert np.all(maps.quality[seg <= 0] == 0.0)
    assert np.all(maps.affordance[seg == 0] == 0.0)
    # while the open bin floor is approachable (nothing above it)
    assert maps.approachability[pixel(K, T, (0.0, 0.12, 0.0))] == 1.0
    for k in (1, 2):
        assert np.count_nonzero(maps.affordance[seg == k] > 0) > 100


def test_face_in_narrow_gap_between_tall_boxes_is_not_approachable():
    K, T = camera()
    small = ((-0.02, -0.04, 0.0), (0.02, 0.04, 0.04), 3)
    tall = [((-0.15, -0.08, 0.0), (-0.03, 0.08, 0.25), 1), ((0.03, -0.08, 0.0), (0.15, 0.08, 0.25), 2)]
    depth, seg = render(K, T, tall + [small])
    maps = analytic_affordance(depth, K, segmentation=seg, T_world_camera=T)
    c = pixel(K, T, (0.0, 0.0, 0.04))
    assert seg[c] == 3
    assert maps.quality[c] > 0.0  # the cup could seal there ...
    assert maps.approachability[c] == 0.0  # ... but the 35 mm body does not fit the 60 mm gap
    assert np.all(maps.affordance[seg == 3] == 0.0)
    assert maps.affordance[pixel(K, T, (-0.09, 0.0, 0.25))] > 0.5  # the tall tops stay affordable

    # control: the same small box alone is affordable
    depth, seg = render(K, T, [small])
    alone = analytic_affordance(depth, K, segmentation=seg, T_world_camera=T)
    assert alone.approachability[c] == 1.0 and alone.affordance[c] > 0.5


def test_face_next_to_taller_neighbour_is_blocked_only_near_it():
    K, T = camera()
    low = ((-0.14, -0.06, 0.0), (-0.01, 0.06, 0.05), 1)
    tall = ((0.0, -0.08, 0.0), (0.12, 0.08, 0.30), 2)  # 10 mm gap
    depth, seg = render(K, T, [low, tall])
    maps = analytic_affordance(depth, K, segmentation=seg, T_world_camera=T)
    near = pixel(K, T, (-0.025, 0.0, 0.05))  # 15 mm from the low box's edge, 25 mm from the tall box
    far = pixel(K, T, (-0.11, 0.0, 0.05))
    assert maps.quality[near] > 0.0 and maps.approachability[near] == 0.0
    assert maps.approachability[far] == 1.0 and maps.affordance[far] > 0.0


def test_face_steeper_than_the_cone_is_not_approachable():
    K, T = camera()
    for angle, approachable in ((70.0, False), (30.0, True)):
        depth, seg = render(K, T, plates=[tilted_plate(angle)])
        maps = analytic_affordance(depth, K, segmentation=seg, T_world_camera=T)
        c = pixel(K, T, (0.0, 0.0, 0.15))
        assert seg[c] == 1
        assert maps.quality[c] > 0.0, angle  # a flat face seals at any tilt
        assert maps.approachability[c] == float(approachable), angle
    # a narrower cone rejects the 30 degree face too
    narrow = analytic_affordance(depth, K, segmentation=seg, T_world_camera=T, params=AnalyticParams(cone_half_angle_deg=20.0))
    assert narrow.approachability[c] == 0.0


def test_cone_is_measured_in_the_world_frame():
    # the same flat top seen by a camera whose pose says it is rolled 70 degrees: the face is steep in the world
    K, T = camera()
    depth, seg = render(K, T, [BOX])
    roll = np.radians(70.0)
    R = np.array([[1, 0, 0], [0, np.cos(roll), -np.sin(roll)], [0, np.sin(roll), np.cos(roll)]])
    T_rolled = T.copy()
    T_rolled[:3, :3] = R @ T[:3, :3]
    c = pixel(K, T, (0.0, 0.0, 0.10))
    assert analytic_affordance(depth, K, segmentation=seg, T_world_camera=T).approachability[c] == 1.0
    assert analytic_affordance(depth, K, segmentation=seg, T_world_camera=T_rolled).approachability[c] == 0.0


def test_segmentation_free_mode_matches_segmented_mask():
    K, T = camera()
    depth, seg = render(K, T, TWO_BOXES)
    background, _ = render(K, T, [])
    with_seg = analytic_affordance(depth, K, segmentation=seg, T_world_camera=T).affordance > 0
    free = analytic_affordance(depth, K, T_world_camera=T, background=background).affordance > 0
    assert np.count_nonzero(with_seg) > 1000
    assert iou(with_seg, free) > 0.7


def test_segment_from_depth_separates_boxes_from_floor():
    K, T = camera()
    depth, _ = render(K, T, TWO_BOXES)
    points = K.unproject(depth)
    labels = segment_from_depth(points, estimate_normals(points), K)
    a = labels[pixel(K, T, (-0.09, 0.0, 0.10))]
    b = labels[pixel(K, T, (0.08, 0.0, 0.06))]
    floor = labels[pixel(K, T, (0.0, 0.15, 0.0))]
    assert min(a, b, floor) >= 1 and len({a, b, floor}) == 3


def test_noisy_depth_with_holes_gives_a_similar_mask():
    K, T = camera()
    depth, seg = render(K, T, TWO_BOXES)
    clean = analytic_affordance(depth, K, segmentation=seg, T_world_camera=T).affordance > 0
    rng = np.random.default_rng(0)
    noisy = depth + rng.normal(0.0, 0.001, depth.shape).astype(np.float32)
    noisy[rng.random(depth.shape) < 0.01] = 0.0
    maps = analytic_affordance(noisy, K, segmentation=seg, T_world_camera=T)
    assert iou(clean, maps.affordance > 0) > 0.8


def test_invalid_pixels_get_zero():
    K, T = camera()
    depth, seg = render(K, T, [BOX])
    depth[100:110, 150:170] = 0.0  # a large hole in the box top
    depth[135, 160] = 0.0  # and a one-pixel hole (filled for its neighbours, but itself not affordable)
    maps = analytic_affordance(depth, K, segmentation=seg, T_world_camera=T)
    assert np.all(maps.quality[100:110, 150:170] == 0.0)
    assert np.all(maps.approachability[100:110, 150:170] == 0.0)
    assert maps.quality[135, 160] == 0.0 and maps.approachability[135, 160] == 0.0
    assert maps.quality[135, 162] > 0.0  # its neighbour still seals


def test_mask_and_background_filter(box_scene):
    K, T, depth, seg, maps = box_scene
    none = analytic_affordance(depth, K, segmentation=seg, T_world_camera=T, mask=np.zeros(depth.shape, bool))
    assert not none.affordance.any()
    itself = analytic_affordance(depth, K, segmentation=seg, T_world_camera=T, background=depth)
    assert not itself.affordance.any()
    keep = workspace_keep(depth, background=depth + 0.05)  # 5 cm away from the "background": kept
    assert keep.all()
    left = np.zeros(depth.shape, bool)
    left[:, : depth.shape[1] // 2] = True
    half = analytic_affordance(depth, K, segmentation=seg, T_world_camera=T, mask=left)
    assert not half.affordance[:, depth.shape[1] // 2 :].any()
    assert half.affordance[:, : depth.shape[1] // 2].any()


def test_stride_interpolation_is_close_to_full_resolution(box_scene):
    K, T, depth, seg, maps = box_scene
    coarse = analytic_affordance(depth, K, segmentation=seg, T_world_camera=T, params=AnalyticParams(stride=2))
    assert coarse.affordance.shape == depth.shape
    assert iou(maps.affordance > 0, coarse.affordance > 0) > 0.85
    assert np.all(coarse.quality[seg <= 0] == 0.0)


def test_cup_radius_changes_the_sealable_area(box_scene):
    K, T, depth, seg, maps = box_scene
    big = analytic_affordance(depth, K, segmentation=seg, T_world_camera=T, params=AnalyticParams(cup_radius=0.03))
    assert 0 < np.count_nonzero(big.quality > 0) < np.count_nonzero(maps.quality > 0)


def test_deterministic(box_scene):
    K, T, depth, seg, maps = box_scene
    again = analytic_affordance(depth, K, segmentation=seg, T_world_camera=T)
    np.testing.assert_array_equal(again.quality, maps.quality)
    np.testing.assert_array_equal(again.approachability, maps.approachability)


# --- exceptions ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros((240, 320), np.uint8),
        np.zeros((240, 320, 3), np.float32),
        np.zeros((120, 160), np.float32),
        [[0.5] * 320] * 240,
    ],
)
def test_bad_depth_raises_input_error(bad):
    K, _ = camera()
    with pytest.raises(InputError):
        analytic_affordance(bad, K)


def test_bad_segmentation_mask_background_raise_input_error(box_scene):
    K, T, depth, seg, _ = box_scene
    with pytest.raises(InputError, match="segmentation"):
        analytic_affordance(depth, K, segmentation=seg[:10])
    with pytest.raises(InputError, match="integer"):
        analytic_affordance(depth, K, segmentation=seg.astype(np.float32))
    with pytest.raises(InputError, match="mask"):
        analytic_affordance(depth, K, mask=np.ones((5, 5), bool))
    with pytest.raises(InputError, match="background"):
        analytic_affordance(depth, K, background=np.ones((5, 5), np.float32))
    with pytest.raises(InputError):
        analytic_affordance(depth, K, T_world_camera=np.eye(3))


def test_params_are_validated():
    with pytest.raises(ValidationError):
        AnalyticParams(cup_radus=0.01)  # typo
    with pytest.raises(ValidationError):
        AnalyticParams(cup_radius=0.05, body_radius=0.03)
    with pytest.raises(ValidationError):
        AnalyticParams(normal_window=4)
    with pytest.raises(ValidationError):
        AnalyticParams(cone_half_angle_deg=120.0)
