"""The depth sensor model: holes at edges, projector shadows, depth-dependent and quantised noise, steep
surfaces, parameter ranges (no PyBullet needed)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.sim.sensor import (
    SensorNoiseConfig,
    SensorParams,
    apply_sensor_model,
    depth_sigma,
    projector_shadow_mask,
    sample_sensor_params,
)

K_SENSOR = Intrinsics(300.0, 300.0, 159.5, 119.5, 320, 240)


def _step_scene() -> np.ndarray:
    """A floor at 0.8 m with a 20 cm high block (at 0.6 m) in the middle."""
    depth = np.full((240, 320), 0.8)
    depth[80:160, 120:200] = 0.6
    return depth


def test_sensor_model_makes_holes_at_edges_and_keeps_its_input():
    depth = _step_scene()
    before = depth.copy()
    params = SensorParams(blob_count_mean=0, speckle_probability=0)
    noisy = apply_sensor_model(depth, K_SENSOR, params, np.random.default_rng(0))
    assert np.array_equal(depth, before)
    assert noisy.dtype == np.float32 and noisy.shape == depth.shape
    holes = noisy == 0
    assert 0.001 < holes.mean() < 0.2
    edge_band = np.zeros_like(holes)
    edge_band[78:162, 118:202] = True
    edge_band[82:158, 122:198] = False
    assert holes[edge_band].mean() > 0.3  # edges lose many pixels ...
    assert holes[100:140, 140:180].mean() < 0.01  # ... flat interiors almost none


def test_projector_shadow_falls_on_the_far_side_of_the_emitter():
    depth = _step_scene()
    right = projector_shadow_mask(depth, 300.0, 0.03)  # emitter on +x: shadow left of the block
    width = 300.0 * 0.03 * (1 / 0.6 - 1 / 0.8)  # 3.75 px
    assert right[120, 120 - int(width) : 120].all() and not right[120, 200:].any()
    left = projector_shadow_mask(depth, 300.0, -0.03)
    assert left[120, 200 : 200 + int(width)].all() and not left[120, :120].any()


def test_noise_grows_with_depth_and_is_quantised():
    params = SensorParams(
        baseline_m=0.0, edge_hole_probability=0.0, blob_count_mean=0.0, speckle_probability=0.0, quantisation_m=1e-4
    )
    rng = np.random.default_rng(1)
    stds = []
    for z in (0.5, 1.0):
        noisy = apply_sensor_model(np.full((240, 320), z), K_SENSOR, params, rng).astype(np.float64)
        assert np.all(noisy > 0)
        stds.append(np.std(noisy - z))
        q = noisy / 1e-4
        assert np.max(np.abs(q - np.round(q))) < 0.01
    expected = depth_sigma(np.array([0.5, 1.0]), params)
    np.testing.assert_allclose(stds, expected, rtol=0.25)
    assert stds[1] > 2 * stds[0]


def test_steep_surfaces_lose_pixels():
    """A plane turned 80 deg away from the camera loses most pixels; a fronto-parallel one almost none."""
    u = np.indices((240, 320), dtype=np.float64)[1]
    t = (u - K_SENSOR.cx) / K_SENSOR.fx
    with np.errstate(divide="ignore"):
        steep = 0.6 / (1.0 - math.tan(math.radians(80.0)) * t)  # z = 0.6 + tan(80 deg) x
    steep = np.where((steep > 0.3) & (steep < 1.4), steep, 0.0)
    params = SensorParams(baseline_m=0.0, edge_hole_probability=0.0, blob_count_mean=0.0, speckle_probability=0.0)
    rng = np.random.default_rng(0)
    noisy = apply_sensor_model(steep, K_SENSOR, params, rng)
    valid = steep > 0
    assert valid.sum() > 1000
    assert (noisy[valid] == 0).mean() > 0.4
    flat = apply_sensor_model(np.full((240, 320), 0.6), K_SENSOR, params, rng)
    assert (flat == 0).mean() < 0.001


def test_sensor_params_are_drawn_from_their_ranges_and_scaled():
    cfg = SensorNoiseConfig()
    p640 = sample_sensor_params(np.random.default_rng(3), cfg, 640)
    p320 = sample_sensor_params(np.random.default_rng(3), cfg, 320)
    assert p320.correlation_length_px == pytest.approx(p640.correlation_length_px / 2)
    assert cfg.sigma_const_m_range[0] <= p640.sigma_const_m <= cfg.sigma_const_m_range[1]
    assert 0.02 <= abs(p640.baseline_m) <= 0.05
    with pytest.raises(InputError):
        apply_sensor_model(np.zeros((10, 10)), K_SENSOR, p640, np.random.default_rng(0))
