"""Depth-frame statistics for fitting the sensor model: flying pixels at a step (known answer), the plane
residual fit on a plane of known noise, and the real RealSense frames against the fitted ranges."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from multicup.geometry.camera import Intrinsics
from multicup.sim.sensor import SensorNoiseConfig, SensorParams, apply_sensor_model, far_side_of_step
from multicup.sim.sensor_stats import (
    fit_sigma_model,
    frame_stats,
    plane_residuals,
    quantisation_step,
    real_frame_regions,
    step_pixels,
)
from tests.conftest import SHARED_DATA

K = Intrinsics(300.0, 300.0, 159.5, 119.5, 320, 240)
LABELS = Path(__file__).resolve().parents[2] / "data" / "labels"


def _step_scene() -> np.ndarray:
    """A floor at 0.8 m with a block top at 0.6 m, columns 120-199 (a vertical step at column 120 and 200)."""
    depth = np.full((240, 320), 0.8)
    depth[80:160, 120:200] = 0.6
    return depth


def _quiet(**kw) -> SensorParams:
    base = dict(sigma_const_m=0.0, sigma_quad_per_m=0.0, baseline_m=0.0, edge_hole_probability=0.0,
                grazing_start_deg=89.0, grazing_full_deg=90.0, blob_count_mean=0.0, speckle_probability=0.0,
                quantisation_m=0.0)
    return SensorParams(**{**base, **kw})


def test_flying_pixels_lie_on_the_far_side_between_foreground_and_background():
    depth = _step_scene()
    params = _quiet(flying_pixel_probability=1.0, flying_pixel_width_px=2.0)
    noisy = apply_sensor_model(depth, K, params, np.random.default_rng(0)).astype(np.float64)
    changed = np.abs(noisy - depth) > 1e-6
    rows = slice(90, 150)
    # the two far-side columns left and right of the block fly, the block (near side) keeps its depth
    assert changed[rows, 118:120].all() and changed[rows, 200:202].all()
    assert not changed[rows, 120:200].any() and not changed[rows, :118].any() and not changed[rows, 202:].any()
    fly = noisy[changed]
    assert np.all((fly > 0.6 + 0.01) & (fly < 0.8 - 0.01))
    # the statistic sees them, and none without the term
    at_step, flying = step_pixels(noisy, 0.03)
    assert flying[rows, 118:120].mean() > 0.7 and not flying[rows, 120:200].any()
    assert not flying[rows, :117].any() and not flying[rows, 203:].any()
    plain = apply_sensor_model(depth, K, _quiet(), np.random.default_rng(0))
    assert not step_pixels(plain, 0.03)[1].any() and step_pixels(plain, 0.03)[0].any()


def test_far_side_of_step_gives_the_foreground_depth():
    far_side, fg = far_side_of_step(_step_scene(), 0.01, 1.0)
    assert far_side[120, 119] and far_side[120, 200] and not far_side[120, 120] and not far_side[120, 118]
    assert fg[120, 119] == pytest.approx(0.6)


def test_flying_term_off_keeps_the_old_draws():
    """With probability 0 the model draws nothing more, so its output is unchanged."""
    cfg = SensorNoiseConfig(flying_pixel_probability_range=(0.0, 0.0))
    from multicup.sim.sensor import sample_sensor_params

    p = sample_sensor_params(np.random.default_rng(3), cfg, 320)
    assert p.flying_pixel_probability == 0.0
    a = apply_sensor_model(_step_scene(), K, p, np.random.default_rng(4))
    b = apply_sensor_model(_step_scene(), K, p, np.random.default_rng(4))
    np.testing.assert_array_equal(a, b)


def test_plane_fit_recovers_a_known_sigma():
    rng = np.random.default_rng(1)
    v, u = np.indices((240, 320), dtype=np.float64)
    plane = 0.7 + 0.0004 * (u - 160) + 0.0002 * (v - 120)  # a tilted plane, metres
    sigma = 0.0015
    noisy = np.round((plane + sigma * rng.standard_normal(plane.shape)) / 1e-3) * 1e-3
    noisy[rng.random(plane.shape) < 0.01] = 0.0  # a few holes
    noisy[100:104, 50:54] += 0.05  # outliers
    tiles = plane_residuals(noisy, np.ones(plane.shape, np.int64))
    assert tiles["depth_m"].size == (240 // 32) * (320 // 32)
    assert quantisation_step(noisy) == pytest.approx(1e-3)
    c, q = fit_sigma_model(tiles["depth_m"], tiles["sigma_m"], quantisation_m=1e-3)
    assert c + q * 0.7**2 == pytest.approx(sigma, rel=0.1)


def test_sigma_model_fit_on_two_depths():
    z = np.repeat([0.5, 0.9], 10)
    s = 0.0004 + 0.002 * z**2
    c, q = fit_sigma_model(z, s)
    assert c == pytest.approx(0.0004, abs=1e-6) and q == pytest.approx(0.002, rel=1e-3)


def test_frame_stats_of_a_clean_step():
    depth = _step_scene()
    depth[0:20, :] = 2.2
    st = frame_stats(depth, np.ones(depth.shape, np.int64))
    assert st["edge_hole_fraction"] == 0 and st["flat_hole_fraction"] == 0 and st["flying_pixel_fraction"] == 0
    assert st["far_fraction"] == pytest.approx(20 / 240)


@pytest.mark.skipif(not (SHARED_DATA / "realsense_totes").is_dir(),
                    reason=f"real RealSense frames not found at {SHARED_DATA / 'realsense_totes'} (set MULTICUP_SHARED_DATA)")
def test_real_frames_lie_within_the_fitted_ranges():
    from multicup.datasets.frames import read_frames

    cfg = SensorNoiseConfig()
    frames = read_frames(SHARED_DATA / "realsense_totes", LABELS / "realsense_totes")
    # the tile fit sees about 0.8 of the model's sigma (it absorbs part of the correlated noise), so a
    # frame's tile sigma must lie between 0.7 x the range's low end and the range's high end
    lo = lambda z: cfg.sigma_const_m_range[0] + cfg.sigma_quad_per_m_range[0] * z * z  # noqa: E731
    hi = lambda z: cfg.sigma_const_m_range[1] + cfg.sigma_quad_per_m_range[1] * z * z  # noqa: E731
    for f in frames[:3]:
        st = frame_stats(f.depth, real_frame_regions(f))
        z, s = np.median(st["tiles"]["depth_m"]), np.median(st["tiles"]["sigma_m"])
        assert 0.7 * lo(z) <= s <= hi(z), f.name
        assert st["quantisation_m"] == pytest.approx(cfg.quantisation_m)
        assert 0.0 <= st["edge_hole_fraction"] <= 0.2, f.name
        assert 0.02 <= st["flying_pixel_fraction"] <= 0.5, f.name
        assert st["far_fraction"] < 0.25, f.name
        if st["far_fraction"] > 0.05:  # the tote frames see the floor at ~2.2 m
            valid = f.depth[f.depth > 0]
            assert np.percentile(valid, 99) < cfg.max_range_m, f.name
