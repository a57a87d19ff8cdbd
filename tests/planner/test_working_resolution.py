"""The planner and the network at a working resolution (issue 17): a finer frame of the same scene gives
the same plan, and the network's maps come back at the input's resolution."""

import numpy as np
import pytest

import multicup
from multicup.affordance.network import NETWORK_PIXEL_M, load_default_model, predict
from multicup.config import PlannerConfig
from multicup.datasets.procedural import bin_scene
from multicup.errors import InputError
from multicup.geometry.decimate import Decimation


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(a[:, 2] @ b[:, 2], -1.0, 1.0))))


@pytest.fixture(scope="module")
def scenes():
    # 1920x1440 is 640x480 with 3x the focal length: its working pixels (f = 3, the centre of each 3x3
    # block) lie on the rays of the 640x480 pixels
    return bin_scene(seed=1), bin_scene(seed=1, width=1920, height=1440)


@pytest.mark.parametrize("gripper", ["two-cup", "four-cup"])
def test_a_three_times_finer_frame_gives_the_same_plan(scenes, gripper):
    low, high = scenes
    p_low = multicup.plan(low.observation, low.affordance, gripper)
    p_high = multicup.plan(high.observation, high.affordance, gripper)
    assert p_low.counts["working_factor"] == 1 and p_high.counts["working_factor"] == 3
    assert p_high.mode == p_low.mode == "multi"
    assert p_high.best.n_objects == p_low.best.n_objects
    assert np.linalg.norm(p_high.best.position - p_low.best.position) <= 0.002
    assert _angle_deg(p_high.best.rotation, p_low.best.rotation) <= 2.0
    # the same working cloud: the same number of affordable points and occupied voxels
    assert p_high.counts["affordable_points"] == p_low.counts["affordable_points"]
    assert p_high.counts["occupied_voxels"] == p_low.counts["occupied_voxels"]
    # the object map comes back at the input's resolution, each working label over its block
    assert p_high.objects.labels.shape == (1440, 1920)
    assert p_high.objects.n_objects == p_low.objects.n_objects
    np.testing.assert_array_equal(Decimation(3, (1440, 1920)).take(p_high.objects.labels), p_low.objects.labels)


def test_paper_mode_plans_at_the_input_resolution(scenes):
    assert PlannerConfig.paper().working_pixel_m is None
    low, _ = scenes
    cfg = PlannerConfig(working_pixel_m=None)
    p = multicup.plan(low.observation, low.affordance, "two-cup", cfg)
    assert p.counts["working_factor"] == 1
    # a coarse target halves a 640x480 frame of this bin (0.9 mm pixels): 2 mm -> f = 2
    p2 = multicup.plan(low.observation, low.affordance, "two-cup", PlannerConfig(working_pixel_m=0.002))
    assert p2.counts["working_factor"] == 2
    assert p2.objects.labels.shape == low.observation.shape


def test_bad_working_pixel_is_a_config_error():
    with pytest.raises(multicup.errors.ConfigError, match="working_pixel_m"):
        multicup.config.make_config(working_pixel_m=-0.001)


def test_network_at_a_working_resolution_is_the_decimated_frame_upsampled():
    s = bin_scene(seed=0)
    obs = s.observation
    model = load_default_model()
    dec = Decimation.choose(obs.depth, obs.intrinsics, NETWORK_PIXEL_M)
    assert dec.factor == 2  # 0.9 mm pixels to 2 mm
    maps = predict(model, obs.depth, obs.intrinsics, working_pixel_m=NETWORK_PIXEL_M)
    low = predict(model, dec.take(obs.depth), dec.intrinsics(obs.intrinsics))
    valid = obs.depth > 0
    assert maps.affordance.shape == obs.shape and maps.boundary.shape == obs.shape
    np.testing.assert_array_equal(maps.quality, dec.upsample(low.quality) * valid)
    np.testing.assert_array_equal(maps.boundary, dec.upsample(low.boundary))
    np.testing.assert_array_equal(dec.take(maps.boundary), low.boundary)
    # None keeps the input's resolution (the evaluation's condition)
    native = predict(model, obs.depth, obs.intrinsics)
    np.testing.assert_array_equal(native.quality, predict(model, obs.depth, obs.intrinsics, working_pixel_m=None).quality)
    with pytest.raises(InputError, match="needs Intrinsics"):
        predict(model, obs.depth, None, working_pixel_m=NETWORK_PIXEL_M)


def test_the_source_brings_back_the_same_maps_as_predict():
    from multicup.affordance.source import maps_fn

    s = bin_scene(seed=0, width=1280, height=960)
    obs = s.observation
    got = maps_fn("model")(obs.depth, obs.intrinsics)
    ref = predict(load_default_model(), obs.depth, obs.intrinsics, working_pixel_m=NETWORK_PIXEL_M)
    np.testing.assert_array_equal(got.affordance, ref.affordance.astype(np.float32))
    np.testing.assert_array_equal(got.boundary, ref.boundary)
