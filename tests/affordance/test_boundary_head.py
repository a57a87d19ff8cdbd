"""The boundary head of SG-U-Net++: off by default and bit-identical without it, shapes, predict, files."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from multicup.affordance.network import (
    BOUNDARY_CHANNEL,
    UNetPlusPlus,
    UNetPPConfig,
    default_model_path,
    load_default_model,
    load_model,
    predict,
    save_model,
)
from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics

SMALL = UNetPPConfig(levels=3, base_width=8)


def _depth(h: int = 61, w: int = 83, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    d = rng.uniform(0.45, 0.55, (h, w)).astype(np.float32)
    d[rng.random((h, w)) < 0.05] = 0.0
    return d


def _pair(config: UNetPPConfig, seed: int = 0) -> tuple[UNetPlusPlus, UNetPlusPlus]:
    torch.manual_seed(seed)
    plain = UNetPlusPlus(config).eval()
    torch.manual_seed(seed)
    head = UNetPlusPlus(config.model_copy(update={"boundary_head": True})).eval()
    return plain, head


def test_the_head_is_off_by_default_and_adds_one_output():
    assert UNetPPConfig().boundary_head is False and UNetPPConfig().out_channels == 2
    assert UNetPPConfig(boundary_head=True).out_channels == 3 and BOUNDARY_CHANNEL == 2
    plain, head = _pair(SMALL)
    assert not hasattr(plain, "boundary")
    x = torch.randn(2, 2, 37, 50)
    assert plain(x).shape == (2, 2, 37, 50) and head(x).shape == (2, 3, 37, 50)


@pytest.mark.parametrize("config", [SMALL, SMALL.model_copy(update={"scale_channel": True, "residual_width": 4}),
                                    UNetPPConfig(levels=2, base_width=8, stem_stride=1)])
def test_the_head_leaves_the_affordance_bit_identical(config):
    """Built last, the head does not shift the other modules' initial weights, and it feeds nothing back:
    the same seed gives the same trunk and the same quality / approachability logits, bit for bit."""
    plain, head = _pair(config)
    shared = plain.state_dict()
    for k, v in head.state_dict().items():
        if not k.startswith("boundary."):
            assert torch.equal(v, shared[k]), k
    assert set(head.state_dict()) - set(shared) == {k for k in head.state_dict() if k.startswith("boundary.")}
    x = torch.randn(1, config.in_channels, 45, 70)
    with torch.inference_mode():
        assert torch.equal(head(x)[:, :2], plain(x))


def test_predict_returns_the_boundary_map_for_a_model_with_the_head():
    plain, head = _pair(SMALL)
    d = _depth()
    a, b = predict(plain, d), predict(head, d)
    assert a.boundary is None
    assert b.boundary is not None and b.boundary.shape == d.shape and b.boundary.dtype == np.float32
    assert 0.0 <= b.boundary.min() and b.boundary.max() <= 1.0
    assert (b.boundary > 0).all()  # defined on missing depth too
    np.testing.assert_array_equal(a.quality, b.quality)
    np.testing.assert_array_equal(a.approachability, b.approachability)


def test_affordance_maps_checks_the_boundary_shape():
    from multicup.affordance.maps import AffordanceMaps

    q = np.zeros((4, 5), np.float32)
    assert AffordanceMaps(q, q).boundary is None
    with pytest.raises(InputError, match="boundary"):
        AffordanceMaps(q, q, boundary=np.zeros((5, 4), np.float32))


def test_save_load_round_trip_with_the_head(tmp_path):
    _, head = _pair(SMALL.model_copy(update={"scale_channel": True}))
    path = save_model(head, tmp_path / "m.pt")
    back = load_model(path)
    assert back.config.boundary_head
    d = _depth()
    K = Intrinsics(80.0, 80.0, 41.0, 30.0, d.shape[1], d.shape[0])
    a, b = predict(head, d, K), predict(back, d, K)
    np.testing.assert_array_equal(a.boundary, b.boundary)
    np.testing.assert_array_equal(a.quality, b.quality)


@pytest.mark.skipif(not default_model_path().is_file(), reason="no bundled model")
def test_shipped_weights_have_the_head_and_their_affordance_is_the_trunks():
    """The shipped model has the boundary head (stage 11: the head alone trained on the stage-10 trunk):
    without the head's weights it is a model without the head whose affordance is bit-identical (the head
    feeds nothing back); predict returns a boundary map in [0, 1]; the file stays far under 10 MB."""
    shipped = load_default_model()
    assert shipped.config.boundary_head is True
    plain = UNetPlusPlus(shipped.config.model_copy(update={"boundary_head": False})).eval()
    plain.load_state_dict({k: v for k, v in shipped.state_dict().items() if not k.startswith("boundary.")})
    d = _depth(96, 128)
    K = Intrinsics(120.0, 120.0, 63.5, 47.5, 128, 96)
    a, b = predict(shipped, d, K), predict(plain, d, K)
    np.testing.assert_array_equal(a.quality, b.quality)
    np.testing.assert_array_equal(a.approachability, b.approachability)
    assert b.boundary is None and a.boundary.shape == d.shape
    assert 0.0 <= float(a.boundary.min()) and float(a.boundary.max()) <= 1.0
    assert default_model_path().stat().st_size <= 10 * 2**20
