"""The planner on the real Suction FCN frame and the network's real output (skipped when absent)."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from multicup.config import PlannerConfig
from multicup.datasets.files import read_affordance, read_depth, read_intrinsics
from multicup.geometry.normals import normals_from_depth
from multicup.geometry.planes import footprint_planes
from multicup.geometry.transforms import apply_rotation, apply_transform
from multicup.gripper import load_gripper
from multicup.planner.pipeline import plan
from multicup.types import Observation


@pytest.fixture(scope="module")
def frame(fcn_dir):
    depth = read_depth(fcn_dir / "test-image.depth.png", 1e-4)
    K = read_intrinsics(fcn_dir / "test-camera-intrinsics.txt", 640, 480)
    aff = read_affordance(fcn_dir / "test-results.h5", depth.shape)
    return Observation(depth, K), aff


def test_readers_give_known_units(frame):
    obs, aff = frame
    valid = obs.depth[obs.depth > 0]
    assert 0.60 < np.median(valid) < 0.70  # README: median 0.650 m
    assert aff.shape == (480, 640) and 0 <= aff.min() and aff.max() < 0.95
    assert abs(obs.intrinsics.fx - 616.521545) < 1e-6


@pytest.mark.parametrize("gripper", ["two-cup", "four-cup"])
def test_grasps_satisfy_eq3_and_eq4(frame, gripper):
    """Unrefined grasps, checked at the nearest affordable point and its normal (the paper's check)."""
    obs, aff = frame
    g = load_gripper(gripper)
    p = plan(obs, aff, g, PlannerConfig(refine=False))
    assert p.mode == "multi" and p.best.active_cups.sum() >= 2
    # independent re-check: nearest affordable cloud point of each active cup, its normal, its distance
    pc = obs.intrinsics.unproject(obs.depth)
    n = normals_from_depth(obs.depth, obs.intrinsics)
    m = (aff > 0.5) & np.isfinite(n).all(-1)
    pts = apply_transform(obs.T_world_camera, pc[m])
    nrm = apply_rotation(obs.T_world_camera, n[m])
    tree = cKDTree(pts)
    for grasp in [p.best, *p.alternatives]:
        c = grasp.cup_centers[grasp.active_cups]
        _, i = tree.query(c)
        ang = np.degrees(np.arccos(np.clip(nrm[i] @ grasp.axis, -1, 1)))
        d = np.abs(np.linalg.norm(pts[i] - grasp.position, axis=1) - g.cup_distances[grasp.active_cups])
        assert np.all(ang < 11.5), ang
        assert np.all(d < 0.01), d


@pytest.mark.parametrize("gripper", ["two-cup", "four-cup"])
def test_refined_grasps_satisfy_eq3_and_eq4_on_footprint_planes(frame, gripper):
    """Refined grasps (the default), checked against the plane fitted to the scene under each cup's
    footprint (all valid points, as the evaluation metric does)."""
    obs, aff = frame
    g = load_gripper(gripper)
    p = plan(obs, aff, g)
    assert p.mode == "multi" and p.counts["refined"] >= 1
    pc = obs.intrinsics.unproject(obs.depth)
    m = np.isfinite(pc[..., 2])
    pts = apply_transform(obs.T_world_camera, pc[m])
    tree = cKDTree(pts)
    for grasp in [p.best, *p.alternatives]:
        c = grasp.cup_centers[grasp.active_cups]
        cp, n, _, _ = footprint_planes(tree, pts, c, g.cup_radius_m, up=grasp.axis)
        if grasp.refined:
            assert np.all(np.degrees(np.arccos(np.clip(n @ grasp.axis, -1, 1))) < 11.5)
        d = np.abs(np.linalg.norm(cp - grasp.position, axis=1) - g.cup_distances[grasp.active_cups])
        assert np.all(d < 0.01)
