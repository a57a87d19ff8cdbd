"""Object-count accuracy on hand-made scenes with known answers (issue 14 item 5)."""

import numpy as np
import pytest

from multicup.errors import InputError
from multicup.evaluation.object_counts import (
    centre_labels,
    count_objects,
    footprint_labels,
    grasp_object_counts,
    labelled_surface,
)
from multicup.geometry.camera import Intrinsics
from multicup.geometry.transforms import apply_transform, default_T_world_camera
from multicup.types import Grasp

H, W, F = 120, 120, 600.0  # 1 px = 0.75 mm at 0.45 m; the 10 mm cup radius is ~13 px there
K = Intrinsics(F, F, 59.5, 59.5, W, H)
T = default_T_world_camera()
FLOOR, TOP = 0.50, 0.45  # camera distance of the bin floor and of the two box tops (50 mm high)
RADIUS = 0.01


def _two_boxes():
    """Two 50 mm boxes on the bin floor, a 4 px gap (cols 60-63) between them; the top rows are background.

    Box 1: rows 20-100, cols 10-59; box 2: rows 20-100, cols 64-110.
    """
    depth = np.full((H, W), FLOOR, np.float32)
    seg = np.zeros((H, W), np.int32)
    seg[:4] = -1
    depth[20:101, 10:60], seg[20:101, 10:60] = TOP, 1
    depth[20:101, 64:111], seg[20:101, 64:111] = TOP, 2
    return depth, seg


def _world(rc, z):
    """World point of pixel ``(row, col)`` at camera distance ``z``."""
    v, u = rc
    return apply_transform(T, np.array([[(u - K.cx) * z / F, (v - K.cy) * z / F, z]]))[0]


def _grasp(centres, claimed, active=None):
    c = np.asarray(centres, float)
    act = np.ones(len(c), bool) if active is None else np.asarray(active)
    return Grasp("multi", c.mean(axis=0), np.eye(3), c, act, claimed, (0,) * int(act.sum()), 0.0)


@pytest.fixture(scope="module")
def scene():
    depth, seg = _two_boxes()
    return depth, seg, labelled_surface(depth, seg, K, T)


def test_one_cup_on_each_box_is_two_objects(scene):
    depth, seg, surf = scene
    g = _grasp([_world((60, 30), TOP), _world((60, 90), TOP)], claimed=2)
    r = grasp_object_counts(g, seg, K, T, surf, RADIUS)
    for rule in ("centre", "footprint"):
        assert r[f"labels_{rule}"] == [1, 2]
        assert r[f"true_objects_{rule}"] == 2 and r[f"cups_on_nothing_{rule}"] == 0 and r[f"agree_{rule}"]
    one = grasp_object_counts(_grasp(g.cup_centers, claimed=1), seg, K, T, surf, RADIUS)
    assert one["claimed"] == 1 and not one["agree_centre"] and not one["agree_footprint"]


def test_a_cup_off_the_objects_lands_on_nothing(scene):
    depth, seg, surf = scene
    g = _grasp([_world((60, 30), TOP), _world((112, 60), FLOOR)], claimed=2)  # the second on the bin floor
    r = grasp_object_counts(g, seg, K, T, surf, RADIUS)
    for rule in ("centre", "footprint"):
        assert r[f"labels_{rule}"] == [1, 0]
        assert r[f"true_objects_{rule}"] == 1 and r[f"cups_on_nothing_{rule}"] == 1 and not r[f"agree_{rule}"]
    # only active cups count
    half = grasp_object_counts(_grasp(g.cup_centers, 1, active=[True, False]), seg, K, T, surf, RADIUS)
    assert half["labels_centre"] == [1] and half["cups_on_nothing_footprint"] == 0 and half["agree_footprint"]


def test_footprint_majority_differs_from_the_centre_on_an_edge(scene):
    """A cup at box-top height whose centre is just past box 1's edge, over the gap: its centre pixel is
    the bin floor (no object), its footprint is box 1's top (the floor, 50 mm below, is not within 10 mm)."""
    depth, seg, surf = scene
    edge = _world((60, 60), TOP)
    assert centre_labels(edge[None], seg, K, T).tolist() == [0]
    assert footprint_labels(surf, edge[None], RADIUS).tolist() == [1]
    g = _grasp([_world((60, 30), TOP), edge], claimed=1)
    r = grasp_object_counts(g, seg, K, T, surf, RADIUS)
    assert (r["true_objects_centre"], r["cups_on_nothing_centre"], r["agree_centre"]) == (1, 1, True)
    assert (r["true_objects_footprint"], r["cups_on_nothing_footprint"], r["agree_footprint"]) == (1, 0, True)
    # a cup centred between the boxes: box 1 (cols 48-59) outweighs box 2 (cols 64-72) in the footprint
    assert footprint_labels(surf, _world((60, 61), TOP)[None], RADIUS).tolist() == [1]


def test_out_of_image_behind_the_camera_and_empty_footprints(scene):
    depth, seg, surf = scene
    far = _world((60, 400), TOP)  # projects outside the image
    behind = apply_transform(T, np.array([[0.0, 0.0, -0.2]]))[0]
    assert centre_labels(np.array([far, behind]), seg, K, T).tolist() == [-1, -1]
    above = _world((60, 30), 0.30)  # 150 mm above box 1: no surface point within the radius
    assert footprint_labels(surf, above[None], RADIUS).tolist() == [-1]
    assert centre_labels(np.array([_world((1, 30), FLOOR)]), seg, K, T).tolist() == [-1]  # background pixel
    assert centre_labels(np.zeros((0, 3)), seg, K, T).shape == (0,)
    assert footprint_labels(surf, np.zeros((0, 3)), RADIUS).shape == (0,)


def test_count_objects():
    assert count_objects([1, 1]) == (1, 0)
    assert count_objects([3, 3, 0, 5]) == (2, 1)
    assert count_objects([-1, 0]) == (0, 2)
    assert count_objects([]) == (0, 0)


def test_bad_input(scene):
    depth, seg, surf = scene
    with pytest.raises(InputError, match=r"cup centres must be \(n, 3\), got \(2,\)"):
        centre_labels(np.zeros(2), seg, K, T)
    with pytest.raises(InputError, match="radius must be > 0"):
        footprint_labels(surf, np.zeros((1, 3)), 0.0)
    with pytest.raises(InputError, match="equal"):
        labelled_surface(depth[:10], seg, K, T)
