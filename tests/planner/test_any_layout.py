"""Grippers with a cup at the TCP (a line of three, a 3x3 grid): the planner's stages run on them."""

from __future__ import annotations

import math

import numpy as np
import pytest

import multicup
from multicup.datasets.procedural import bin_scene, two_boxes_scene
from multicup.gripper import gripper_from_dict, load_gripper, with_yaw_range
from multicup.planner.kernels import build_kernels
from multicup.planner.wrist import tcp_yaw_deg

CENTRED = ("three-cup-line", "nine-cup-grid")


@pytest.mark.parametrize("name, order, n", [("three-cup-line", 2, 3), ("nine-cup-grid", 4, 9)])
def test_the_presets_have_a_cup_at_the_tcp_and_their_symmetry(name, order, n):
    g = load_gripper(name)
    assert g.n_cups == n and np.isclose(g.cup_distances, 0).sum() == 1
    assert g.symmetry_order() == order
    centre = int(np.flatnonzero(np.isclose(g.cup_distances, 0))[0])
    assert all(p[centre] == centre for _, p in g.cup_permutations())  # the centre cup maps to itself


@pytest.mark.parametrize("encoding", ["bitmask", "decimal"])
@pytest.mark.parametrize("name", CENTRED)
def test_kernels_place_the_centre_cup_on_the_tcp_voxel(name, encoding):
    g = load_gripper(name)
    k = build_kernels(np.eye(3)[None], g.cups, 0.005, encoding)
    assert k.n_kernels == 1
    centre = int(np.flatnonzero(np.isclose(g.cup_distances, 0))[0])
    assert k.offsets[0, centre].tolist() == [0, 0, 0]  # the centre cup's cell is the TCP's
    assert len({tuple(o) for o in k.offsets[0].tolist()}) == g.n_cups  # every cup a cell of its own
    assert len(set(k.codes.tolist())) == g.n_cups  # and a code of its own


@pytest.mark.parametrize("name", CENTRED)
def test_two_boxes_are_lifted_together(name):
    s = two_boxes_scene()
    for cfg in (multicup.PlannerConfig(), multicup.PlannerConfig.paper(),
                multicup.PlannerConfig(backend="dense", encoding="decimal")):
        p = multicup.plan(s.observation, s.affordance, name, cfg)
        assert p.mode == "multi" and p.best.n_objects == 2 and len(set(p.best.contact_labels)) == 2
        # every active cup lies on a box top (z of the tops: above the floor)
        assert (p.best.cup_centers[p.best.active_cups][:, 2] > 0.01).all()


@pytest.mark.parametrize("name", CENTRED)
def test_a_bin_plan_keeps_its_grasps_checked_and_turns_into_a_wrist_range(name):
    s = bin_scene(seed=0)
    g = with_yaw_range(load_gripper(name), (-90, 90))
    p = multicup.plan(s.observation, s.affordance, g)
    assert p.mode == "multi" and len(p.alternatives) >= 1
    for x in (p.best, *p.alternatives):
        assert x.yaw_in_range and -90 - 1e-9 <= tcp_yaw_deg(x.rotation) <= 90 + 1e-9
        assert x.diagnostics is not None and x.diagnostics.max_normal_error_deg < 15.0
        assert np.allclose(x.cup_centers, x.position + g.cups @ np.asarray(x.rotation).T)


def test_a_centre_cup_alone_can_be_the_single_cup_grasp():
    s = two_boxes_scene()
    p = multicup.plan(s.observation, s.affordance, "three-cup-line", multicup.PlannerConfig(single_cup_only=True))
    assert p.mode == "single" and p.best.active_cups.sum() == 1


def test_a_cup_at_the_tcp_is_valid_but_a_duplicate_is_not():
    g = gripper_from_dict({"name": "t", "cup_radius_m": 0.01, "cups_m": [[0, 0, 0], [0.03, 0, 0]]})
    assert g.symmetry_order() == 1 and math.isclose(float(g.cup_distances.max()), 0.03)
    with pytest.raises(multicup.errors.ConfigError, match="duplicates"):
        gripper_from_dict({"name": "t", "cup_radius_m": 0.01, "cups_m": [[0, 0, 0], [0, 0, 0]]})
