"""The planner's object map: known-answer scenes for the boundary cut, the merge across gaps of missing
depth and the user's instances; the paper's clustering unchanged; bad inputs refused."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

import multicup
from multicup.affordance.boundaries import boundary_labels
from multicup.config import PlannerConfig
from multicup.datasets import procedural as P
from multicup.errors import ConfigError, InputError
from multicup.planner.clustering import cluster_affordable
from multicup.planner.gaps import merge_across_gaps
from multicup.planner.leaks import split_at_leaks
from multicup.types import ObjectMap

TWO = multicup.load_gripper("two-cup")


@pytest.fixture(scope="module")
def flush():
    """Two 40 x 60 x 50 mm boxes touching along x = 0 (one height, no gap) and an affordance that spans the
    seam (the union's top minus a cup radius at its outer edges), as a network predicts on a packed tote."""
    scene = P.two_boxes_scene(gap=0.0)
    K, T = P.look_down_camera(0.6)
    union = P.render([P.Box(np.array([0.0, 0.0, 0.025]), np.array([0.08, 0.06, 0.05]))], K, T)
    assert np.array_equal(union.observation.depth, scene.observation.depth)
    seg = scene.segmentation + 1  # 0 = floor, 1 and 2 = the boxes
    return scene, union.affordance, seg


def _cup_boxes(plan, scene, seg):
    """The true object (segmentation label) under each active cup of the best grasp."""
    K = scene.observation.intrinsics
    T_cw = np.linalg.inv(scene.observation.T_world_camera)
    c = plan.best.cup_centers[plan.best.active_cups]
    vu = np.rint(K.project(c @ T_cw[:3, :3].T + T_cw[:3, 3])).astype(int)
    return sorted(int(seg[v, u]) for v, u in vu)


def test_flush_boxes_are_one_object_without_a_boundary_map(flush):
    scene, aff, _ = flush
    plan = multicup.plan(scene.observation, aff, TWO)
    assert plan.objects.source == "clustering" and plan.objects.n_objects == 1
    assert plan.best.n_objects == 1 and plan.to_dict()["objects"] == {"source": "clustering", "count": 1}


def test_flush_boxes_split_by_the_boundary_map_one_cup_on_each(flush):
    scene, aff, seg = flush
    boundary = boundary_labels(seg).astype(np.float32)
    plan = multicup.plan(scene.observation, aff, TWO, boundary=boundary)
    assert plan.objects.n_objects == 2 and plan.mode == "multi"
    assert plan.best.n_objects == 2 and plan.best.active_cups.all()
    assert _cup_boxes(plan, scene, seg) == [1, 2]
    # below the threshold the map cuts nothing
    weak = multicup.plan(scene.observation, aff, TWO, PlannerConfig(boundary_threshold=0.99), boundary=boundary * 0.9)
    assert weak.objects.n_objects == 1


def test_a_seam_found_with_a_leak_still_splits_the_boxes(flush):
    """The boundary map finds the seam except over 10 px (under one cup diameter, 33 px here): the leak split
    keeps the two boxes apart; without it the regions run through the leak and the boxes read as one."""
    scene, aff, seg = flush
    boundary = boundary_labels(seg).astype(np.float32)
    rows = np.flatnonzero((seg[:, :-1] != seg[:, 1:]).any(axis=1) & (seg[:, :-1] > 0).any(axis=1))
    seam_cols = np.flatnonzero(((seg[:, :-1] == 1) & (seg[:, 1:] == 2)).any(axis=0))
    assert len(seam_cols) == 1 and len(rows) > 40
    v = int(np.median(rows))
    boundary[v - 5:v + 5, seam_cols[0] - 3:seam_cols[0] + 5] = 0.0  # the leak: 10 rows across the band
    leaky = multicup.plan(scene.observation, aff, TWO, boundary=boundary)
    assert leaky.objects.n_objects == 2 and leaky.best.n_objects == 2
    assert _cup_boxes(leaky, scene, seg) == [1, 2]
    off = multicup.plan(scene.observation, aff, TWO, PlannerConfig(leak_cup_radii=0.0), boundary=boundary)
    assert off.objects.n_objects == 1
    assert PlannerConfig.paper().leak_cup_radii == 0.0


def test_paper_mode_ignores_the_boundary_map(flush):
    scene, aff, seg = flush
    cfg = PlannerConfig.paper()
    assert cfg.boundary_threshold == 1.0 and not cfg.merge_across_gaps
    a = multicup.plan(scene.observation, aff, TWO, cfg)
    b = multicup.plan(scene.observation, aff, TWO, cfg, boundary=boundary_labels(seg).astype(np.float32))
    assert np.array_equal(a.objects.labels, b.objects.labels) and b.objects.n_objects == 1
    da, db = a.to_dict(), b.to_dict()
    for d in (da, db):
        d.pop("timing_ms")
    assert da == db


def test_instances_define_the_objects(flush):
    scene, aff, seg = flush
    plan = multicup.plan(scene.observation, aff, TWO, instances=seg)
    assert plan.objects.source == "instances" and plan.objects.n_objects == 2
    assert plan.objects.instance_ids.tolist() == [1, 2]
    assert plan.best.n_objects == 2 and _cup_boxes(plan, scene, seg) == [1, 2]
    assert plan.to_dict()["objects"] == {"source": "instances", "count": 2, "instance_ids": [1, 2]}
    # each affordable pixel has its instance's object, label 0 none
    lab = plan.objects.labels
    assert set(np.unique(lab)) == {-1, 0, 1}
    assert np.all(seg[lab == 0] == 1) and np.all(seg[lab == 1] == 2)


def test_instances_override_the_clustering():
    scene = P.two_boxes_scene()  # 10 mm apart: the clustering sees two objects
    assert multicup.plan(scene.observation, scene.affordance, TWO).objects.n_objects == 2
    one = np.where(scene.segmentation >= 0, 7, 0)  # the user says: one object
    plan = multicup.plan(scene.observation, scene.affordance, TWO, instances=one)
    assert plan.objects.n_objects == 1 and plan.objects.instance_ids.tolist() == [7]
    assert plan.best.n_objects == 1
    none = multicup.plan(scene.observation, scene.affordance, TWO, instances=np.zeros_like(one))
    assert none.mode == "none" and none.best is None  # label 0 is no object: never picked


def _banded(width_px: int = 11, offset_m: float = 0.0):
    """The 150 x 100 mm box with a vertical band of missing depth across its top (and the floor); with
    ``offset_m`` the right part of the top is raised (a step hidden in the gap)."""
    scene = P.large_box_scene()
    d = scene.observation.depth.copy()
    c0 = 320 - width_px // 2
    d[:, c0 : c0 + width_px] = 0.0
    if offset_m:
        right = (scene.segmentation == 0) & (np.arange(d.shape[1]) >= c0 + width_px)[None, :]
        d[right] -= offset_m
    obs = multicup.Observation(d, scene.observation.intrinsics, scene.observation.T_world_camera)
    return obs, scene.affordance * (d > 0)


def test_a_face_across_a_band_of_missing_depth_is_one_object():
    obs, aff = _banded()
    merged = multicup.plan(obs, aff, TWO)
    assert PlannerConfig().merge_across_gaps
    assert merged.objects.n_objects == 1 and merged.best.n_objects == 1
    apart = multicup.plan(obs, aff, TWO, PlannerConfig(merge_across_gaps=False))
    assert apart.objects.n_objects == 2
    assert multicup.plan(obs, aff, TWO, PlannerConfig.paper()).objects.n_objects == 2


def test_no_merge_across_a_gap_that_hides_a_step_or_a_boundary():
    obs, aff = _banded(offset_m=0.01)  # 10 mm step inside the gap: two planes
    assert multicup.plan(obs, aff, TWO).objects.n_objects == 2
    obs, aff = _banded()
    cut = np.zeros(obs.shape, np.float32)
    cut[:, 310:331] = 1.0  # the boundary map marks the gap: never merged across
    assert multicup.plan(obs, aff, TWO, boundary=cut).objects.n_objects == 2


def test_merge_never_joins_regions_that_touch():
    # regions 1 and 2 touch (a cut between them); both touch the gap on one plane: no merge
    labels = np.zeros((20, 30), np.int32)
    labels[2:18, 2:12] = 1
    labels[2:18, 18:28] = 2
    labels[2:5, 12:18] = 2  # 2 reaches over and touches 1
    missing = np.zeros((20, 30), bool)
    missing[6:18, 13:17] = True
    pts = np.zeros((20, 30, 3), np.float32)
    pts[..., 0], pts[..., 1] = np.meshgrid(np.arange(30) * 1e-3, np.arange(20) * 1e-3)
    nrm = np.zeros((20, 30, 3), np.float32)
    nrm[..., 2] = 1.0
    out = merge_across_gaps(labels, missing, None, pts, nrm, jump_m=0.004, crease_deg=25.0)
    assert out is labels
    labels[2:5, 12:18] = 0
    out = merge_across_gaps(labels, missing, None, pts, nrm, jump_m=0.004, crease_deg=25.0)
    assert set(np.unique(out)) == {0, 1}
    tilted = nrm.copy()
    tilted[:, 18:] = [np.sin(0.6), 0.0, np.cos(0.6)]  # 34 deg apart: a crease, no merge
    out = merge_across_gaps(labels, missing, None, pts, tilted, jump_m=0.004, crease_deg=25.0)
    assert set(np.unique(out)) == {0, 1, 2}


def test_cluster_affordable_without_cut_or_merge_is_unchanged():
    rng = np.random.default_rng(3)
    scene = P.bin_scene(seed=1)
    K = scene.observation.intrinsics
    pts = K.unproject(scene.observation.depth)
    from multicup.geometry.normals import normals_from_depth

    nrm = normals_from_depth(scene.observation.depth, K)
    mask = (scene.affordance > 0.5) & np.isfinite(nrm[..., 0]) & (rng.random(scene.affordance.shape) < 0.95)
    a = cluster_affordable(mask, pts, nrm)
    b = cluster_affordable(mask, pts, nrm, cut=np.zeros(mask.shape, bool))
    assert isinstance(a, ObjectMap) and a.source == "clustering" and a.instance_ids is None
    assert np.array_equal(a.labels, b.labels) and np.array_equal(a.centres, b.centres)


def test_object_map_contract():
    with pytest.raises(ValueError, match="int32"):
        ObjectMap(np.zeros((2, 2), np.int64), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64))
    with pytest.raises(ValueError, match="source"):
        ObjectMap(np.zeros((2, 2), np.int32), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64), "magic")
    m = ObjectMap(np.array([[0, -1]], np.int32), np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]), np.array([1]))
    assert m.n_objects == m.n_clusters == 1 and m.label_map is m.labels
    cloud = np.array([[[0.0, 0.0, 2.0], [5.0, 5.0, 5.0]]])
    assert m.distance_map(cloud)[0, 0] == 1.0 and np.isnan(m.distance_map(cloud)[0, 1])


@pytest.mark.parametrize(
    "kw, words",
    [
        (dict(boundary=np.zeros((10, 10), np.float32)), "boundary must be"),
        (dict(boundary="edges"), "boundary must be"),
        (dict(boundary=np.zeros((480, 640), np.uint8)), "float"),
        (dict(boundary=np.full((480, 640), 1.5, np.float32)), r"\[0, 1\]"),
        (dict(boundary=np.full((480, 640), np.nan, np.float32)), "NaN"),
        (dict(instances=np.zeros((480, 641), np.int32)), "label image"),
        (dict(instances=np.zeros((480, 640), np.float32)), "integer"),
        (dict(instances=np.zeros((480, 640), bool)), "integer"),
        (dict(instances=np.full((480, 640), -1, np.int32)), "negative"),
    ],
)
def test_bad_boundary_and_instances_are_refused(kw, words):
    scene = P.two_boxes_scene()
    with pytest.raises(InputError, match=words):
        multicup.plan(scene.observation, scene.affordance, TWO, **kw)


def test_settings_are_validated():
    with pytest.raises(ConfigError, match="boundary_threshold"):
        from multicup.config import make_config

        make_config(boundary_threshold=1.5)
    with pytest.raises(TypeError):
        multicup.plan(None, None, TWO, None, None, np.zeros((2, 2)))  # keyword-only


def test_plot_outlines_the_objects(flush):
    from multicup.view.pictures import object_outlines, plan_figure_png

    lab = np.array([[-1, 0, 0, 1], [-1, 0, 0, 1]], np.int32)
    assert object_outlines(lab).tolist() == [[False, True, True, True], [False, True, True, True]]
    scene, aff, seg = flush
    plan = multicup.plan(scene.observation, aff, TWO, instances=seg)
    png = plan_figure_png(plan, aff, scene.observation.intrinsics, show_objects=True)
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and png != plan_figure_png(plan, aff, scene.observation.intrinsics)


# --- fragments: specks of a face are not objects -----------------------------------------------------


def test_absorb_fragments_joins_specks_to_the_nearest_object_and_keeps_objects():
    from multicup.planner.clustering import absorb_fragments

    lab = np.zeros((20, 40), np.int64)
    lab[:, :15] = 1                      # an object (300 px)
    lab[:, 25:] = 2                      # another object (300 px)
    lab[9:11, 16:18] = 3                 # a 4-px speck 1 px beside object 1
    lab[0:2, 20:22] = 4                  # a 4-px speck 5 px from both objects
    need = np.full(lab.shape, 50.0)
    out = absorb_fragments(lab, lab > 0, need, reach_px=3.0)
    assert set(np.unique(out[lab == 3])) == {1}
    assert set(np.unique(out[lab == 4])) == {0}
    assert np.array_equal(out[(lab == 1) | (lab == 2)], lab[(lab == 1) | (lab == 2)])
    # nothing large enough: unchanged (the single-cup fallback still sees every region)
    assert absorb_fragments(lab, lab > 0, np.full(lab.shape, 1e4), reach_px=3.0) is lab


def test_fragment_rule_is_off_in_paper_mode_and_validated():
    from multicup.config import PlannerConfig, make_config
    from multicup.errors import ConfigError

    assert PlannerConfig.paper().min_object_footprints == 0.0 and PlannerConfig().min_object_footprints == 1.0
    with pytest.raises(ConfigError, match="min_object_footprints"):
        make_config(min_object_footprints=-1)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.0, 8.0))
def test_the_leak_split_only_refines_the_regions(seed, radius):
    """Random cuts on a random surface: every new region lies inside one old region (the split never joins
    two), the labels are 1..n, and the pixels that had a label keep one."""
    rng = np.random.default_rng(seed)
    core = rng.random((40, 50)) < 0.9
    cut = np.zeros_like(core)
    for _ in range(3):
        r = int(rng.integers(0, 40))
        cut[r, :] = rng.random(50) < 0.8
    core &= ~cut
    lab, n = ndimage.label(core)
    new, m = split_at_leaks(lab, core, cut, radius)
    assert m >= n and set(np.unique(new[new > 0])) == set(range(1, m + 1))
    assert np.array_equal(new > 0, lab > 0)
    for j in range(1, m + 1):
        assert len(np.unique(lab[new == j])) == 1


def test_object_statistics_of_no_object_is_empty():
    """A label map without any object (e.g. every affordable pixel a fragment) gives an empty object map
    (numpy's bincount of no pixels is an int array; this once failed on an in-place float divide)."""
    from multicup.planner.clustering import object_statistics

    om = object_statistics(np.full((10, 10), -1, np.int32), (0, 10, 0, 10), np.zeros((10, 10, 3)), np.zeros((10, 10, 3)))
    assert om.n_objects == 0 and om.centres.shape == (0, 3) and om.axes.shape == (0, 3)
