"""The planner's per-cup seal check on known geometry, the expected-object ranking on hand-made grasps,
and paper mode without either."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import multicup
from multicup.config import PlannerConfig
from multicup.datasets.procedural import Box, large_box_scene, look_down_camera, render, tilted_plane_scene
from multicup.gripper import load_gripper
from multicup.planner.expected import expected_objects, rank_by_expected, seal_grasps
from multicup.planner.front_end import depth_surface
from multicup.planner.seal import SealSettings, cup_seals, measure_cups
from multicup.types import Grasp, SealReport

GRIPPER = load_gripper("two-cup")
SETTINGS = SealSettings.from_config(PlannerConfig(), GRIPPER)
UP = np.array([[0.0, 0.0, 1.0]])


def _check(scene, centre, axis=UP, **kw):
    return cup_seals(depth_surface(scene.observation), np.atleast_2d(centre), axis, SETTINGS, **kw)


def test_flat_face_seals():
    # the top of a 60 mm tall box, far from its edges: the ring lies flat on the face
    s = _check(large_box_scene(), [0.0, 0.0, 0.06])
    assert s.reasons == ("sealed",)
    assert s.scores[0] > 0.99 and s.tilt_deg[0] < 1.0 and s.probabilities[0] > 0.99


def test_cup_over_an_edge_fails():
    # the cup centre 4 mm inside the box's +x edge (the 150 mm box spans x in [-0.075, 0.075]): part of
    # the rim hangs 60 mm above the floor
    s = _check(large_box_scene(), [0.071, 0.0, 0.06])
    assert s.reasons == ("partial_rim",) and s.probabilities[0] < 0.01


def test_twenty_degree_tilt_fails_and_five_passes():
    # the gripper axis straight down onto a plate tilted by 20 deg: the rim plane is 20 deg off the axis
    centre = [0.0, 0.0, 0.10 + 0.005 / np.cos(np.deg2rad(20))]
    s = _check(tilted_plane_scene(20.0), centre)
    assert s.reasons == ("tilted",) and s.probabilities[0] < 0.5
    assert s.tilt_deg[0] == pytest.approx(20.0, abs=1.0)
    s5 = _check(tilted_plane_scene(5.0), [0.0, 0.0, 0.10 + 0.005 / np.cos(np.deg2rad(5))])
    assert s5.reasons == ("sealed",)
    assert s5.tilt_deg[0] == pytest.approx(5.0, abs=1.0)
    assert s5.probabilities[0] < _check(large_box_scene(), [0.0, 0.0, 0.06]).probabilities[0]


def test_rim_on_missing_depth_and_across_a_seam():
    scene = large_box_scene()
    depth = scene.observation.depth.copy()
    v, u = 240, 320  # the image centre, above the box's centre
    depth[v - 30 : v + 30, u + 8 : u + 12] = 0.0  # a band of missing depth through the ring (~10 px radius)
    obs = dataclasses.replace(scene.observation, depth=depth)
    m = measure_cups(depth_surface(obs), np.array([[0.0, 0.0, 0.06]]), UP, SETTINGS.rim_radius_m, SETTINGS.ring_points,
                     SETTINGS.max_deformation_m)
    assert not m.complete[0] and m.scores[0] == 0.0
    s = cup_seals(depth_surface(obs), np.array([[0.0, 0.0, 0.06]]), UP, SETTINGS)
    whole = _check(scene, [0.0, 0.0, 0.06])
    # an incomplete ring lowers the probability (such cups sealed 75 % of the time in the cell)
    assert s.probabilities[0] < whole.probabilities[0]
    assert s.reasons == (("sealed",) if s.probabilities[0] >= SETTINGS.min_probability else ("no_surface",))
    strict = dataclasses.replace(SETTINGS, min_probability=0.999)
    assert cup_seals(depth_surface(obs), np.array([[0.0, 0.0, 0.06]]), UP, strict).reasons == ("no_surface",)
    # two objects meeting flush under the ring: the label image says the rim crosses a seam
    labels = np.zeros(depth.shape, np.int32)
    labels[:, u + 8 :] = 1
    s = _check(scene, [0.0, 0.0, 0.06], contact_labels=np.array([0]), label_image=labels)
    assert s.reasons == ("several_objects",)
    s = _check(scene, [0.0, 0.0, 0.06], contact_labels=np.array([0]), label_image=np.where(labels == 1, -1, 0))
    assert s.reasons == ("sealed",)  # pixels of no object do not count


def test_a_failing_cup_is_switched_off_and_a_one_cup_grasp_dropped():
    # a 300 x 100 mm box: the two-cup gripper (50 mm pitch) with one cup on the face, one over the edge
    scene = render([Box(np.array([0.0, 0.0, 0.03]), np.array([0.30, 0.10, 0.06]))], *look_down_camera(0.6))
    cfg = PlannerConfig()
    surface = depth_surface(scene.observation)

    def grasp(x0: float) -> Grasp:
        centres = np.array([[x0 - 0.025, 0.0, 0.06], [x0 + 0.025, 0.0, 0.06]])
        return Grasp("multi", centres.mean(axis=0), np.eye(3), centres, np.array([True, True]), 2, (0, 1), 0.0)

    on = grasp(0.0)
    edge = grasp(0.123)  # the second cup's centre 2 mm inside the box's +x edge (x = 0.15)
    out = seal_grasps([edge, on], surface, None, cfg, GRIPPER, multi=True)
    assert len(out) == 1 and np.allclose(out[0].position, on.position)
    assert out[0].seal.reasons == ("sealed", "sealed")
    # single-cup grasps keep their cup and their place
    single = dataclasses.replace(edge, mode="single", active_cups=np.array([False, True]), contact_labels=(1,), n_objects=1)
    kept = seal_grasps([single], surface, None, cfg, GRIPPER, multi=False)
    assert len(kept) == 1 and kept[0].seal.reasons == ("disabled", "partial_rim")
    assert kept[0].seal.expected_objects == 0.0
    # a sound single-cup grasp (no contact labels, as the single-cup planner makes them) holds its object
    flat = dataclasses.replace(single, cup_centers=on.cup_centers, position=on.position, contact_labels=())
    sealed = seal_grasps([flat], surface, None, cfg, GRIPPER, multi=False)[0].seal
    assert sealed.reasons == ("disabled", "sealed")
    assert sealed.expected_objects == pytest.approx(sealed.p_any) and sealed.p_any > 0.9


def _report(E: float, p_any: float) -> SealReport:
    return SealReport((1.0, 1.0), ("sealed", "sealed"), (0.5, 0.5), E, p_any)


def _hand_grasp(n_objects: int, J: float, E: float, p_any: float) -> Grasp:
    return Grasp("multi", np.zeros(3), np.eye(3), np.zeros((2, 3)), np.array([True, True]), n_objects,
                 (0, n_objects - 1), J, seal=_report(E, p_any))


def test_a_risky_two_object_grasp_loses_to_a_sure_one():
    # two objects whose cups seal with p = 0.45 each: E = 0.9; one object under two sure cups: E = 0.9999
    E2, p2 = expected_objects(np.array([0, 1]), np.array([0.45, 0.45]))
    E1, p1 = expected_objects(np.array([0, 0]), np.array([0.99, 0.99]))
    risky, sure = _hand_grasp(2, 1.0, E2, p2), _hand_grasp(1, -5.0, E1, p1)
    assert rank_by_expected([risky, sure], 0.05) == [sure, risky]
    # a sound two-object grasp wins over the sure one-object grasp
    E3, p3 = expected_objects(np.array([0, 1]), np.array([0.95, 0.95]))
    sound = _hand_grasp(2, -9.0, E3, p3)
    assert rank_by_expected([sure, sound], 0.05)[0] is sound
    # near-ties (E within the tie) go to the safer grasp, whatever came first
    a, b = _hand_grasp(2, 0.0, 1.0, 0.75), _hand_grasp(1, 0.0, 0.99, 0.99)
    assert rank_by_expected([a, b], 0.05) == [b, a]
    # a tolerance, not bins: two objects at p = 0.515 (E = 1.03) against a sure single object (E = 0.9999)
    E4, p4 = expected_objects(np.array([0, 1]), np.array([0.515, 0.515]))
    assert rank_by_expected([_hand_grasp(2, 5.0, E4, p4), sure], 0.05)[0] is sure
    # equal E and P_any: J decides (the score, or the keys given)
    lo, hi = _hand_grasp(1, -1.0, 0.99, 0.99), _hand_grasp(1, 2.0, 0.99, 0.99)
    assert rank_by_expected([lo, hi], 0.05) == [hi, lo]
    assert rank_by_expected([lo, hi], 0.05, [(1, 0.5), (0, 9.0)]) == [lo, hi]  # refined first


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(-1, 3), st.floats(0.0, 1.0)), min_size=1, max_size=6))
def test_expected_objects_bounds(cups):
    labels = np.array([c[0] for c in cups])
    p = np.array([c[1] for c in cups])
    E, p_any = expected_objects(labels, p)
    n_obj = len(np.unique(labels[labels >= 0]))
    assert -1e-9 <= E <= n_obj + 1e-9
    assert -1e-9 <= p_any <= 1.0 + 1e-9
    # E never exceeds the sum of the cups' probabilities, and at least one object is held whenever E > 0
    assert E <= p[labels >= 0].sum() + 1e-9
    assert E <= n_obj * p_any + 1e-9


def test_paper_mode_has_no_seal_check():
    scene = large_box_scene()
    paper = multicup.plan(scene.observation, scene.affordance, GRIPPER, PlannerConfig.paper())
    assert all(g.seal is None for g in [paper.best, *paper.alternatives])
    assert "seal" not in paper.best.to_dict()
    ours = multicup.plan(scene.observation, scene.affordance, GRIPPER, PlannerConfig())
    d = ours.best.to_dict()["seal"]
    assert d["reasons"] == ["sealed", "sealed"] and 0 < d["expected_objects"] <= 1.0
    # without the seal check and the expected-object ranking no grasp is annotated and the stage never runs
    off = PlannerConfig(seal_check=False, rank_expected_objects=False)
    plain = multicup.plan(scene.observation, scene.affordance, GRIPPER, off)
    assert all(g.seal is None for g in [plain.best, *plain.alternatives])
    assert "seal_check" not in plain.timing_ms


def test_a_cup_over_a_lower_box_stands_off():
    # two boxes 60 mm and 50 mm tall, side by side; a grasp level with the taller top: the gripper stops
    # when the first cup touches, and the second cup's lip hangs 10 mm above the lower top
    boxes = [Box(np.array([-0.03, 0.0, 0.03]), np.array([0.05, 0.08, 0.06])),
             Box(np.array([0.03, 0.0, 0.025]), np.array([0.05, 0.08, 0.05]))]
    scene = render(boxes, *look_down_camera(0.6))
    centres = np.array([[-0.025, 0.0, 0.06], [0.025, 0.0, 0.06]])
    surface = depth_surface(scene.observation)
    m = measure_cups(surface, centres, np.repeat(UP, 2, axis=0), SETTINGS.rim_radius_m, SETTINGS.ring_points,
                     SETTINGS.max_deformation_m)
    assert m.spread_m() == pytest.approx([0.0, 0.010], abs=0.001)
    s = cup_seals(surface, centres, np.repeat(UP, 2, axis=0), SETTINGS)
    assert s.probabilities[1] < s.probabilities[0] - 0.1  # the shipped fit: -0.37 per mm of standoff
    strict = dataclasses.replace(SETTINGS, min_probability=0.9)
    assert cup_seals(surface, centres, np.repeat(UP, 2, axis=0), strict).reasons == ("sealed", "standoff")


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(-1, 3), st.floats(0.0, 1.0)), min_size=0, max_size=8))
def test_expected_objects_equals_the_numpy_products(cups):
    labels = np.array([c[0] for c in cups], np.int64)
    p = np.array([c[1] for c in cups], np.float64)
    q = 1.0 - p
    E = sum(1.0 - float(np.prod(q[labels == o])) for o in np.unique(labels[labels >= 0]))
    assert expected_objects(labels, p) == (round(E, 12), round(1.0 - float(np.prod(q)), 12))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(st.one_of(st.none(), st.floats(-0.05, 0.05)), min_size=1, max_size=6), min_size=1, max_size=12))
def test_grouped_spread_equals_the_spread_of_each_grasp(groups):
    from multicup.planner.seal import CupMeasures, grouped_spread_m

    s = np.array([np.nan if x is None else x for g in groups for x in g], np.float64)
    ends = np.cumsum([len(g) for g in groups])
    z = np.zeros(len(s))

    def grasp(a: int, b: int) -> CupMeasures:  # one grasp's cups out of the batch
        return CupMeasures(z[a:b], z[a:b].astype(bool), z[a:b].astype(bool), z[a:b], z[a:b], s[a:b])

    each = np.concatenate([grasp(int(e) - len(g), int(e)).spread_m() for g, e in zip(groups, ends, strict=True)])
    assert np.array_equal(grouped_spread_m(s, ends), each)
