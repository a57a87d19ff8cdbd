"""Affordance source selection: one function per source, the same maps as the backends, the file case."""

from __future__ import annotations

import numpy as np
import pytest

import multicup.datasets.procedural as P
from multicup.affordance.analytic import analytic_affordance
from multicup.affordance.source import BACKENDS, affordance_fn, compute_affordance, describe, loaded_affordance_fn
from multicup.affordance.workspace import workspace_keep
from multicup.errors import InputError


def _scene():
    s = P.two_boxes_scene()
    return s, s.observation


def test_analytic_source_is_the_analytic_backend():
    s, obs = _scene()
    fn = affordance_fn("analytic")
    aff = fn(obs.depth, obs.intrinsics, obs.T_world_camera)
    ref = analytic_affordance(obs.depth, obs.intrinsics, T_world_camera=obs.T_world_camera).affordance
    assert aff.dtype == np.float32 and np.array_equal(aff, ref.astype(np.float32))
    bg = np.full(obs.depth.shape, float(obs.depth.max()), np.float32)
    with_bg = affordance_fn("analytic", background=bg)(obs.depth, obs.intrinsics, obs.T_world_camera)
    ref_bg = analytic_affordance(obs.depth, obs.intrinsics, T_world_camera=obs.T_world_camera, background=bg)
    assert np.array_equal(with_bg, ref_bg.affordance.astype(np.float32))
    same, desc = compute_affordance("analytic", obs.depth, obs.intrinsics, obs.T_world_camera)
    assert np.array_equal(same, aff) and desc == "analytic backend" == describe("analytic")
    assert set(BACKENDS) == {"model", "analytic"}


def test_loaded_map_is_limited_to_the_workspace_and_checked():
    s, obs = _scene()
    aff = np.random.default_rng(0).random(obs.depth.shape)
    assert np.array_equal(loaded_affordance_fn(aff)(obs.depth, obs.intrinsics, None), aff.astype(np.float32))
    mask = np.zeros(obs.depth.shape, bool)
    mask[:, : obs.depth.shape[1] // 2] = True
    out = loaded_affordance_fn(aff, mask=mask)(obs.depth, obs.intrinsics, None)
    assert out.dtype == np.float32
    assert np.array_equal(out, (aff * workspace_keep(obs.depth, mask=mask)).astype(np.float32))
    with pytest.raises(InputError, match="does not match"):
        loaded_affordance_fn(aff[:-1])(obs.depth, obs.intrinsics, None)


def test_unknown_source_is_an_input_error():
    with pytest.raises(InputError, match="model, analytic"):
        affordance_fn("oracle")
    _, obs = _scene()
    with pytest.raises(InputError):
        compute_affordance("heatmap.png", obs.depth, obs.intrinsics)  # files: multicup.io.frame_source.frame_maps


def test_file_source_reads_the_map_and_keeps_the_backends(tmp_path):
    from multicup.io.frame_source import frame_maps as compute_maps

    def compute_any(*args, **kwargs):
        maps, desc = compute_maps(*args, **kwargs)
        return maps.affordance, desc

    from multicup.datasets.files import read_affordance

    _, obs = _scene()
    aff = np.random.default_rng(1).random(obs.depth.shape).astype(np.float32)
    path = tmp_path / "aff.npy"
    np.save(path, aff)
    bg = np.full(obs.depth.shape, float(obs.depth.max()), np.float32)
    out, desc = compute_any(str(path), obs.depth, obs.intrinsics, obs.T_world_camera, background=bg)
    ref = read_affordance(path, obs.depth.shape) * workspace_keep(obs.depth, background=bg)
    assert desc == "file aff.npy" and np.array_equal(out, ref.astype(np.float32))
    a, d = compute_any("analytic", obs.depth, obs.intrinsics, obs.T_world_camera)
    b, _ = compute_affordance("analytic", obs.depth, obs.intrinsics, obs.T_world_camera)
    assert d == "analytic backend" and np.array_equal(a, b)
