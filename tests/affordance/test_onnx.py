"""The ONNX path of the network: export, the bundled graph, and maps equal to torch's (skipped without
onnxruntime; the export tests also need onnx)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from multicup.affordance import onnx_model
from multicup.affordance.network import UNetPlusPlus, UNetPPConfig, load_default_model, predict, save_model
from multicup.errors import ConfigError, ModelError
from multicup.outputs import file_sha256

ort = pytest.importorskip("onnxruntime", reason="onnxruntime is not installed (pip install 'multicup[onnx]')")


def _maps_equal(a, b, tol=1e-4):
    for name in ("quality", "approachability", "boundary"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            assert x.shape == y.shape and float(np.abs(x - y).max()) <= tol, name


def test_bundled_graph_comes_from_the_bundled_weights():
    graph = onnx_model.default_onnx_path()
    assert graph.is_file(), "re-export with `multicup export-onnx --out src/multicup/data/models/sgunetpp.onnx`"
    net = onnx_model.OnnxNetwork(graph)
    assert net.source_sha256 == file_sha256(onnx_model.default_model_path())
    assert net.config == load_default_model().config
    assert isinstance(onnx_model.load_network(runtime="auto"), onnx_model.OnnxNetwork)
    assert isinstance(onnx_model.load_network(), UNetPlusPlus)  # torch unless asked (not faster here)
    assert isinstance(onnx_model.load_network(runtime="torch"), UNetPlusPlus)


def test_bundled_graph_equals_torch_on_a_synthetic_frame():
    from multicup.datasets.procedural import bin_scene

    obs = bin_scene(0).observation
    torch_net, onnx_net = load_default_model(), onnx_model.load_network(runtime="onnx")
    _maps_equal(predict(torch_net, obs.depth, obs.intrinsics, working_pixel_m=0.002),
                predict(onnx_net, obs.depth, obs.intrinsics, working_pixel_m=0.002))


def test_bundled_graph_equals_torch_on_the_real_suction_fcn_frame(fcn_dir):
    from multicup.datasets.files import read_depth, read_intrinsics

    depth = read_depth(fcn_dir / "test-image.depth.png", 1e-4)
    K = read_intrinsics(fcn_dir / "test-camera-intrinsics.txt", 640, 480)
    torch_net, onnx_net = load_default_model(), onnx_model.load_network(runtime="onnx")
    for pitch in (None, 0.002):  # the input's resolution (not a multiple of 16 after the stem) and the working one
        _maps_equal(predict(torch_net, depth, K, working_pixel_m=pitch), predict(onnx_net, depth, K, working_pixel_m=pitch))


def test_export_of_other_weights_round_trips(tmp_path):
    pytest.importorskip("onnx", reason="the onnx package is not installed")
    torch.manual_seed(3)
    model = UNetPlusPlus(UNetPPConfig(levels=3, base_width=8, scale_channel=True, boundary_head=True))
    for m in model.modules():  # non-trivial batch-norm statistics, so that folding them is exercised
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
    weights = save_model(model, tmp_path / "small.pt")
    res = onnx_model.export_checked(weights, tmp_path / "small.onnx")
    assert res.max_abs_diff <= onnx_model.MAX_LOGIT_DIFF and res.path.is_file()
    net = onnx_model.load_network(res.path)
    assert net.config == model.config and net.source_sha256 == file_sha256(weights)
    depth, fx = onnx_model.test_frame(61, 83)
    from multicup.geometry.camera import Intrinsics

    K = Intrinsics(fx, fx, 41.0, 30.0, 83, 61)
    _maps_equal(predict(model, depth, K), predict(net, depth, K))


def test_bad_graphs_and_runtimes(tmp_path):
    with pytest.raises(ModelError, match="does not exist"):
        onnx_model.OnnxNetwork(tmp_path / "none.onnx")
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a graph")
    with pytest.raises(ModelError, match="cannot load ONNX file"):
        onnx_model.OnnxNetwork(junk)
    with pytest.raises(ConfigError, match="runtime must be"):
        onnx_model.load_network(runtime="tensorrt")
    with pytest.raises(ConfigError, match="needs runtime 'onnx'"):
        onnx_model.load_network(junk, runtime="torch")
