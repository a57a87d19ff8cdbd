"""Large frames stay cheap: the analytic backend at its working resolution, the plot bounded in size."""

import io

import numpy as np
from PIL import Image

import multicup
import multicup.view.pictures as viz
from multicup.affordance.analytic import analytic_affordance
from multicup.affordance.source import ANALYTIC_PIXEL_M, maps_fn
from multicup.datasets.procedural import bin_scene
from multicup.geometry.decimate import Decimation


def test_the_analytic_backend_runs_at_its_working_resolution():
    s = bin_scene(seed=0, width=1280, height=960)  # 0.45 mm pixels: f = 2 for a 1 mm target
    obs = s.observation
    dec = Decimation.choose(obs.depth, obs.intrinsics, ANALYTIC_PIXEL_M)
    assert dec.factor == 2
    aff = maps_fn("analytic")(obs.depth, obs.intrinsics, obs.T_world_camera).affordance
    low = analytic_affordance(dec.take(obs.depth), dec.intrinsics(obs.intrinsics), T_world_camera=obs.T_world_camera)
    assert aff.shape == obs.shape
    np.testing.assert_array_equal(dec.take(aff), low.affordance.astype(np.float32) * (dec.take(obs.depth) > 0))
    # a 640x480 frame of the same bin keeps its resolution: the backend's result is unchanged there
    s0 = bin_scene(seed=0)
    a0 = maps_fn("analytic")(s0.observation.depth, s0.observation.intrinsics, s0.observation.T_world_camera).affordance
    ref = analytic_affordance(s0.observation.depth, s0.observation.intrinsics, T_world_camera=s0.observation.T_world_camera)
    np.testing.assert_array_equal(a0, ref.affordance.astype(np.float32))


def test_the_plan_figure_is_bounded(monkeypatch):
    s = bin_scene(seed=0)
    p = multicup.plan(s.observation, s.affordance, "two-cup")
    monkeypatch.setattr(viz, "MAX_FIGURE_PX", 200)
    png = viz.plan_figure_png(p, s.affordance, s.observation.intrinsics, s.observation.depth, show_objects=True)
    w, h = Image.open(io.BytesIO(png)).size
    assert max(w, h) <= 200 * 1.05 and w > h
