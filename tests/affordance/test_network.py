"""SG-U-Net++: shapes, normalisation, safe save/load, errors."""

from __future__ import annotations

import io
import pickle

import numpy as np
import pytest
import torch

from multicup.affordance import network
from multicup.affordance.analytic import AffordanceMaps
from multicup.affordance.network import (
    UNetPlusPlus,
    UNetPPConfig,
    load_default_model,
    load_model,
    normalise_depth,
    predict,
    save_model,
)
from multicup.errors import InputError, ModelError

SMALL = UNetPPConfig(levels=3, base_width=8)


def _model(config: UNetPPConfig = SMALL, seed: int = 0) -> UNetPlusPlus:
    torch.manual_seed(seed)
    return UNetPlusPlus(config)


def _depth(h: int = 77, w: int = 101, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    d = rng.uniform(0.4, 0.6, (h, w)).astype(np.float32)
    d[rng.random((h, w)) < 0.05] = 0.0
    return d


# --- shapes ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "config",
    [UNetPPConfig(), SMALL, UNetPPConfig(levels=3, base_width=8, stem_stride=1),
     SMALL.model_copy(update={"residual_width": 4}), UNetPPConfig(levels=3, base_width=8, stem_stride=1, residual_width=4)],
)
@pytest.mark.parametrize("hw", [(77, 101), (1, 1), (32, 48), (33, 65)])
def test_forward_any_size(config, hw):
    model = _model(config).eval()
    x = torch.randn(2, 2, *hw)
    with torch.inference_mode():
        y = model(x)
    assert y.shape == (2, 2, *hw)
    assert torch.isfinite(y).all()


def test_default_model_is_small():
    model = UNetPlusPlus(UNetPPConfig())
    buf = io.BytesIO()
    torch.save(model.state_dict(), buf)
    assert buf.getbuffer().nbytes < 10e6
    assert sum(p.numel() for p in model.parameters()) < 2_000_000


def test_nested_skip_pathways_exist():
    model = UNetPlusPlus(UNetPPConfig(levels=4))
    names = set(model.nodes.keys())
    # encoder x{i}_0, nested nodes x{i}_{j} for i + j < levels
    assert names == {f"x{i}_{j}" for j in range(4) for i in range(4 - j)}
    # node x0_2 sees x0_0, x0_1 and the upsampled x1_1
    first_conv = model.nodes["x0_2"][0]
    assert first_conv.in_channels == 2 * 16 + 32


def test_predict_returns_maps_in_unit_range():
    depth = _depth()
    maps = predict(_model(), depth)
    assert isinstance(maps, AffordanceMaps)
    assert maps.quality.shape == depth.shape and maps.quality.dtype == np.float32
    for m in (maps.quality, maps.approachability, maps.affordance):
        assert m.min() >= 0.0 and m.max() <= 1.0
    assert np.all(maps.affordance[depth == 0] == 0.0)
    np.testing.assert_allclose(maps.affordance, maps.quality * maps.approachability)


def test_normalise_depth():
    depth = np.array([[0.5, 0.6], [0.0, np.nan]], np.float32)
    x = normalise_depth(depth, depth_scale=0.1)
    assert x.shape == (2, 2, 2) and x.dtype == np.float32
    np.testing.assert_allclose(x[0], [[-0.5, 0.5], [0.0, 0.0]], atol=1e-6)  # median 0.55
    np.testing.assert_array_equal(x[1], [[1, 1], [0, 0]])
    empty = normalise_depth(np.zeros((3, 4), np.float32))
    assert not empty.any()


def test_input_shift_invariance():
    # per-image median centring: the same scene 10 cm further away gives the same input
    depth = _depth(seed=1)
    far = np.where(depth > 0, depth + 0.1, 0.0).astype(np.float32)
    np.testing.assert_allclose(normalise_depth(depth), normalise_depth(far), atol=1e-5)


# --- save / load --------------------------------------------------------------------------------


def test_save_load_round_trip_gives_identical_outputs(tmp_path):
    model = _model()
    model.train()
    with torch.no_grad():  # move the batch-norm running statistics away from their defaults
        model(torch.randn(2, 2, 40, 40))
    path = save_model(model, tmp_path / "m.pt")
    loaded = load_model(path)
    assert loaded.config == model.config
    depth = _depth()
    a, b = predict(model, depth), predict(loaded, depth)
    np.testing.assert_array_equal(a.quality, b.quality)
    np.testing.assert_array_equal(a.approachability, b.approachability)
    # the file loads with the safe loader alone
    obj = torch.load(path, map_location="cpu", weights_only=True)
    assert obj["format"] == network.WEIGHTS_FORMAT and obj["config"] == SMALL.model_dump()


def test_missing_weights_file(tmp_path):
    with pytest.raises(ModelError, match="does not exist"):
        load_model(tmp_path / "nope.pt")


def test_corrupt_weights_file(tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"this is not a torch file" * 10)
    with pytest.raises(ModelError, match="cannot read"):
        load_model(junk)
    good = save_model(_model(), tmp_path / "good.pt")
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ModelError):
        load_model(truncated)


class _Evil:
    def __reduce__(self):
        return (print, ("unpickled arbitrary code",))


def test_arbitrary_pickle_is_refused(tmp_path):
    path = tmp_path / "evil.pt"
    with open(path, "wb") as f:
        torch.save({"format": network.WEIGHTS_FORMAT, "version": 1, "payload": _Evil()}, f, pickle_module=pickle)
    with pytest.raises(ModelError, match="cannot read") as err:
        load_model(path)
    assert "weights_only" not in str(err.value)  # never torch's advice to load it unsafely


def test_foreign_or_mismatched_files(tmp_path):
    plain = tmp_path / "plain.pt"
    torch.save(_model().state_dict(), plain)  # a bare state_dict has no architecture config
    with pytest.raises(ModelError, match="not a multicup"):
        load_model(plain)
    mismatched = tmp_path / "mismatch.pt"
    obj = torch.load(save_model(_model(), tmp_path / "a.pt"), weights_only=True)
    obj["config"] = UNetPPConfig(levels=3, base_width=16).model_dump()
    torch.save(obj, mismatched)
    with pytest.raises(ModelError, match="do not fit"):
        load_model(mismatched)
    bad_config = tmp_path / "badcfg.pt"
    obj["config"] = {"levels": 99}
    torch.save(obj, bad_config)
    with pytest.raises(ModelError, match="config"):
        load_model(bad_config)
    old = tmp_path / "old.pt"
    obj["version"] = 0
    torch.save(obj, old)
    with pytest.raises(ModelError, match="version"):
        load_model(old)


def test_load_default_model_missing_or_present(tmp_path, monkeypatch):
    monkeypatch.setattr(network, "_default_model_resource", lambda: tmp_path / "sgunetpp.pt")
    with pytest.raises(ModelError, match="no bundled"):
        load_default_model()
    save_model(_model(), tmp_path / "sgunetpp.pt")
    assert isinstance(load_default_model(), UNetPlusPlus)


def test_default_model_path_points_into_package_data():
    p = network.default_model_path()
    assert p.name == "sgunetpp.pt" and p.parent.name == "models" and p.parent.parent.name == "data"


# --- bad input ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros((20, 30), np.uint8),
        np.zeros((20, 30), np.uint16),
        np.zeros((20, 30, 3), np.float32),
        np.zeros((20,), np.float32),
        [[0.5, 0.5], [0.5, 0.5]],
    ],
)
def test_bad_depth_raises_input_error(bad):
    with pytest.raises(InputError):
        predict(_model(), bad)


def test_bad_tensor_shape_raises_input_error():
    with pytest.raises(InputError):
        _model()(torch.zeros(1, 3, 16, 16))


def test_config_is_validated():
    from pydantic import ValidationError

    with pytest.raises(ValidationError):
        UNetPPConfig(level=4)  # typo
    with pytest.raises(ValidationError):
        UNetPPConfig(stem_stride=3)


def test_scale_channel_input_and_intrinsics():
    depth = np.array([[0.5, 0.6], [0.0, np.nan]], np.float32)
    x = normalise_depth(depth, depth_scale=0.1, fx=600.0)
    assert x.shape == (3, 2, 2)
    np.testing.assert_allclose(x[2], [[1.2, 1.0], [0.0, 0.0]], rtol=1e-6)  # 600 px / (1000 x 0.5 m)
    np.testing.assert_array_equal(x[:2], normalise_depth(depth, depth_scale=0.1))
    with pytest.raises(InputError, match="fx"):
        normalise_depth(depth, fx=-1.0)
    cfg = SMALL.model_copy(update={"scale_channel": True})
    assert cfg.in_channels == 3 and SMALL.in_channels == 2
    model = _model(cfg)
    from multicup.geometry.camera import Intrinsics

    K = Intrinsics(600.0, 600.0, 50.0, 38.0, 101, 77)
    maps = predict(model, _depth(), K)
    assert maps.quality.shape == (77, 101)
    with pytest.raises(InputError, match="intrinsics"):
        predict(model, _depth())
    with pytest.raises(InputError, match="scale them"):
        predict(model, _depth(), Intrinsics(600.0, 600.0, 50.0, 38.0, 202, 154))
    # the channel is read: another focal length gives another map
    K2 = Intrinsics(300.0, 300.0, 50.0, 38.0, 101, 77)
    assert not np.allclose(predict(model, _depth(), K2).quality, maps.quality)
    assert np.array_equal(predict(_model(), _depth(), K).quality, predict(_model(), _depth()).quality)  # ignored without
