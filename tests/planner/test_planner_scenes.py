"""Known-answer synthetic scenes through the whole planner."""

import numpy as np
import pytest

import multicup.datasets.procedural as P
from multicup.config import PlannerConfig
from multicup.gripper import load_gripper
from multicup.planner.pipeline import plan


def _object_under(scene, points):
    vu = scene.observation.intrinsics.project((points - scene.observation.T_world_camera[:3, 3]) @ scene.observation.T_world_camera[:3, :3])
    v, u = np.rint(vu[:, 0]).astype(int), np.rint(vu[:, 1]).astype(int)
    return scene.segmentation[v, u]


def test_two_boxes_two_cups_two_objects():
    s = P.two_boxes_scene()
    p = plan(s.observation, s.affordance, load_gripper("two-cup"))
    assert p.mode == "multi" and p.best.n_objects == 2
    assert p.best.active_cups.all()
    assert sorted(_object_under(s, p.best.cup_centers).tolist()) == [0, 1]
    assert 0 < len(p.alternatives) <= 20


def test_one_large_box_both_cups_on_it():
    s = P.large_box_scene()
    p = plan(s.observation, s.affordance, load_gripper("two-cup"))
    assert p.mode == "multi" and p.best.n_objects == 1 and p.best.active_cups.all()
    assert _object_under(s, p.best.cup_centers).tolist() == [0, 0]


def test_small_object_falls_back_to_single_cup():
    s = P.small_object_scene()
    p = plan(s.observation, s.affordance, load_gripper("two-cup"))
    assert p.mode == "single" and p.best.active_cups.sum() == 1
    c = p.best.cup_centers[p.best.active_cups][0]
    assert _object_under(s, c[None])[0] == 0
    # the cup sits on the highest-affordance point, the axis along its normal (straight up)
    assert p.best.axis[2] > 0.999


def test_tilted_plane_axis_follows_the_normal():
    s = P.tilted_plane_scene(20.0)
    p = plan(s.observation, s.affordance, load_gripper("two-cup"))
    normal = np.array([np.sin(np.deg2rad(20)), 0, np.cos(np.deg2rad(20))])
    assert p.mode == "multi"
    assert np.degrees(np.arccos(p.best.axis @ normal)) < 11.5
    for g in p.alternatives:
        assert np.degrees(np.arccos(g.axis @ normal)) < 11.5


def test_four_cup_gripper_over_four_boxes():
    s = P.four_boxes_scene()
    p = plan(s.observation, s.affordance, load_gripper("four-cup"))
    assert p.mode == "multi" and p.best.active_cups.sum() == 4 and p.best.n_objects == 4
    assert sorted(_object_under(s, p.best.cup_centers).tolist()) == [0, 1, 2, 3]


def test_no_affordable_pixel_gives_mode_none():
    s = P.two_boxes_scene()
    p = plan(s.observation, np.zeros_like(s.affordance), load_gripper("two-cup"))
    assert p.mode == "none" and p.best is None and p.alternatives == []
    assert p.to_dict()["best"] is None


@pytest.mark.parametrize("backend,encoding", [("dense", "bitmask"), ("sparse", "decimal")])
def test_backends_and_encodings_give_the_same_plan(backend, encoding):
    s = P.two_boxes_scene()
    g = load_gripper("two-cup")
    ref = plan(s.observation, s.affordance, g)
    other = plan(s.observation, s.affordance, g, PlannerConfig(backend=backend, encoding=encoding))
    assert ref.counts == other.counts
    np.testing.assert_array_equal(ref.best.position, other.best.position)
    np.testing.assert_array_equal(ref.best.active_cups, other.best.active_cups)


def test_disabled_cup_collision_check():
    # a low box beside a tall one: a two-cup grasp with one cup on the low box and the other cup
    # disabled over the tall box would crash; with the check on no returned grasp does that
    boxes = [P.Box(np.array([0.0, 0.0, 0.02]), np.array([0.03, 0.03, 0.04])),
             P.Box(np.array([0.0, 0.05, 0.06]), np.array([0.06, 0.04, 0.12]), affordable=False),
             P.Box(np.array([0.0, -0.05, 0.06]), np.array([0.06, 0.04, 0.12]), affordable=False),
             P.Box(np.array([0.05, 0.0, 0.06]), np.array([0.04, 0.06, 0.12]), affordable=False),
             P.Box(np.array([-0.05, 0.0, 0.06]), np.array([0.04, 0.06, 0.12]), affordable=False)]
    s = P.render(boxes, *P.look_down_camera(0.6))
    on = plan(s.observation, s.affordance, load_gripper("two-cup"))
    off = plan(s.observation, s.affordance, load_gripper("two-cup"), PlannerConfig(disabled_cup_check=False))
    assert off.mode == "single"  # the paper's fallback ignores the walls around the small box
    assert on.mode == "none"  # every single-cup choice puts the disabled cup into a wall


def test_plan_is_deterministic():
    s = P.bin_scene(seed=3)
    g = load_gripper("two-cup")
    a, b = plan(s.observation, s.affordance, g), plan(s.observation, s.affordance, g)
    assert a.counts == b.counts
    assert [x.to_dict() for x in [a.best, *a.alternatives]] == [x.to_dict() for x in [b.best, *b.alternatives]]


def test_refinement_reduces_the_error_and_keeps_the_checks():
    from scipy.spatial import cKDTree

    from multicup.geometry.planes import footprint_planes

    s = P.tilted_plane_scene(20.0)
    g = load_gripper("two-cup")
    raw = plan(s.observation, s.affordance, g, PlannerConfig(refine=False))
    ref = plan(s.observation, s.affordance, g)
    assert ref.counts["refined"] >= 1
    normal = np.array([np.sin(np.deg2rad(20)), 0, np.cos(np.deg2rad(20))])
    err_raw = np.degrees(np.arccos(np.clip(raw.best.axis @ normal, -1, 1)))
    err_ref = np.degrees(np.arccos(np.clip(ref.best.axis @ normal, -1, 1)))
    assert err_ref < 0.5 < err_raw
    pc = s.observation.intrinsics.unproject(s.observation.depth)
    m = (s.affordance > 0.5) & np.isfinite(pc[..., 2])
    world = pc[m] @ s.observation.T_world_camera[:3, :3].T + s.observation.T_world_camera[:3, 3]
    tree = cKDTree(world)
    for grasp in [ref.best, *ref.alternatives]:
        c = grasp.cup_centers[grasp.active_cups]
        cp, n, _, _ = footprint_planes(tree, world, c, g.cup_radius_m, up=grasp.axis)
        assert np.all(np.degrees(np.arccos(np.clip(n @ grasp.axis, -1, 1))) < 11.5)
        assert np.all(np.abs(np.linalg.norm(cp - grasp.position, axis=1) - 0.025) < 0.01)
        assert np.all(np.abs((cp - c) @ grasp.axis) < 0.0021)  # the cups sit on the plate


def test_single_cup_only_is_the_single_object_baseline():
    s = P.two_boxes_scene()
    p = plan(s.observation, s.affordance, load_gripper("two-cup"), PlannerConfig(single_cup_only=True))
    assert p.mode == "single" and p.best.active_cups.sum() == 1
    assert "decoded" not in p.counts


def _noisy(scene, seed=0, sigma=0.0015, length_px=12.0):
    """The scene with smooth (correlated) depth noise, as the sensor model adds."""
    import dataclasses

    from multicup.sim.sensor import smooth_noise

    rng = np.random.default_rng(seed)
    d = scene.observation.depth
    noisy = np.where(d > 0, d + sigma * smooth_noise(rng, d.shape, length_px), 0).astype(np.float32)
    return dataclasses.replace(scene.observation, depth=noisy)


def test_lateral_search_never_fits_worse_and_keeps_the_checks():
    import dataclasses

    from scipy.spatial import cKDTree

    from multicup.planner.checks import SceneSurface
    from multicup.planner.front_end import affordable_cloud
    from multicup.planner.refine import RefineSettings, refine_grasps, search_variants

    s = P.bin_scene(seed=2)
    obs = _noisy(s)
    g = load_gripper("two-cup")
    cfg = PlannerConfig(refine=False)
    raw = plan(obs, s.affordance, g, cfg)
    grasps = [raw.best, *raw.alternatives]
    assert len(grasps) >= 5
    front = affordable_cloud(obs, s.affordance, cfg)
    surface = SceneSurface(front.points, front.normals, cKDTree(front.points), front.depth, obs.intrinsics,
                           np.asarray(obs.T_world_camera, np.float64))
    settings = RefineSettings.from_config(cfg, g)  # eps1 11.5 deg, eps2 0.01 m, disabled-cup check, 0.002 m
    assert (settings.checks.eps1_rad, settings.checks.eps2_m, settings.checks.collision_tolerance_m) == (np.deg2rad(11.5), 0.01, 0.002)
    plain = refine_grasps(grasps, surface, settings)
    searched = refine_grasps(grasps, surface, dataclasses.replace(settings, search_m=0.0025, search_yaw_deg=2.5))
    assert len(searched) == len(grasps)
    assert sum(ok for _, ok, _ in searched) >= sum(ok for _, ok, _ in plain)
    for (_, okp, ap), (gs, oks, as_), g0 in zip(plain, searched, grasps, strict=True):
        if okp:
            assert oks and as_ <= ap + 1e-9  # the unshifted start is among the variants
        if not oks:
            assert gs is g0  # nothing passed: the lattice grasp comes back untouched
        else:
            assert gs.refined and gs.diagnostics.max_normal_error_deg < 11.5 and gs.diagnostics.max_distance_error_m < 0.01
            lateral = (gs.position - g0.position) - ((gs.position - g0.position) @ gs.axis) * gs.axis
            assert np.linalg.norm(lateral) < 0.0025 * np.sqrt(2) + 0.003  # a search step, plus the re-tilt
    assert any(as_ < ap - 1e-6 for (_, okp, ap), (_, _, as_) in zip(plain, searched, strict=True) if okp)  # it did search
    variants, owner = search_variants(grasps[:2], g.cups, 0.0025, 1, 2.5)
    assert len(variants) == 2 * 9 * 3 and owner.tolist() == [0] * 27 + [1] * 27
    assert np.allclose(variants[0].position, grasps[0].position) and np.allclose(variants[0].rotation, grasps[0].rotation)
    R0 = grasps[0].rotation
    shifts, turns = set(), set()
    for v in variants[:27]:
        assert np.allclose(v.rotation.T @ v.rotation, np.eye(3)) and np.allclose(v.axis, grasps[0].axis)  # same axis
        d = v.position - grasps[0].position
        assert abs(d @ grasps[0].axis) < 1e-12  # shifted across the axis only
        shifts.add(tuple(np.rint(d @ R0[:, :2] / 0.0025).astype(int)))
        turns.add(round(float(np.degrees(np.arctan2(*(R0.T @ v.rotation)[[1, 0], 0]))), 6))
        # the cups keep their distance from the TCP and from each other
        assert np.allclose(np.linalg.norm(v.cup_centers - v.position, axis=1), 0.025)
        assert np.isclose(np.linalg.norm(v.cup_centers[0] - v.cup_centers[1]), 0.05)
    assert shifts == {(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1)} and turns == {-2.5, 0.0, 2.5}


def test_lateral_search_is_off_by_default_and_bounded():
    from multicup.errors import ConfigError

    cfg = PlannerConfig()
    assert cfg.refine_search_m == 0 and cfg.refine_search_yaw_deg == 0
    s = P.bin_scene(seed=2)
    g = load_gripper("four-cup")
    # 2 cm steps would carry cups 3 cm and more off their planned footprints: refused, naming the settings
    with pytest.raises(ConfigError, match="refine_search_m"):
        plan(s.observation, s.affordance, g, PlannerConfig(refine_search_m=0.02, refine_search_steps=1))
    # within the bound, every searched grasp keeps its active cups on affordable points and moves them
    # by at most one cup radius
    base = plan(s.observation, s.affordance, g, PlannerConfig(refine=False))
    p = plan(s.observation, s.affordance, g, PlannerConfig(refine_search_m=0.0025, refine_search_yaw_deg=2.5))
    pc = s.observation.intrinsics.unproject(s.observation.depth)
    T = s.observation.T_world_camera
    aff_pts = pc[s.affordance > 0.5] @ T[:3, :3].T + T[:3, 3]
    from scipy.spatial import cKDTree

    tree = cKDTree(aff_pts)
    for grasp in [p.best, *p.alternatives]:
        d, _ = tree.query(grasp.cup_centers[grasp.active_cups])
        assert np.all(d < 0.005 + 0.004)
    starts = [b.cup_centers for b in [base.best, *base.alternatives]]
    for grasp in [p.best, *p.alternatives]:
        moved = min(np.linalg.norm(grasp.cup_centers - c, axis=1).max() for c in starts)
        assert moved < 0.010 + 0.004  # the search's bound plus the re-tilt and the move onto the surface
