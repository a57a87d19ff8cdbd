"""Training the boundary head: labels and their cache, the zoom, the metric, warm start, the loop, the CLI
and the held-out figures."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from multicup.affordance.boundaries import boundary_labels
from multicup.affordance.metrics import boundary_matches, boundary_prf
from multicup.affordance.network import UNetPlusPlus, load_model, predict
from multicup.datasets.synthetic import load_scene
from multicup.errors import ConfigError
from multicup.evaluation.network import heldout_figures, pool_figures
from multicup.geometry.camera import Intrinsics
from multicup.training import TrainConfig, labels_path, scene_labels, train
from multicup.training.data import SceneDataset, collate, random_flip, random_zoom
from multicup.training.labels import scene_boundary
from multicup.training.losses import boundary_loss
from multicup.training.warm_start import widened_state, widens
from tests.training.test_training import TINY_MODEL, write_scenes

HEAD = TINY_MODEL.model_copy(update={"boundary_head": True})


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    d = tmp_path_factory.mktemp("bscenes")
    return d, write_scenes(d)


@pytest.fixture(scope="module")
def plain_weights(scenes, tmp_path_factory):
    """Weights without the head, trained for two steps."""
    data, _ = scenes
    out = tmp_path_factory.mktemp("plain") / "a.pt"
    train(data, out, _config(epochs=1, max_steps=2, model=TINY_MODEL, boundary_weight=0.0))
    return out


def _config(**kw) -> TrainConfig:
    base = dict(epochs=1, batch_size=2, val_fraction=0.34, seed=0, learning_rate=5e-3, model=HEAD, boundary_weight=1.0)
    base.update(kw)
    return TrainConfig(**base)


# --- labels and their cache ---------------------------------------------------------------------


def test_the_cache_holds_the_boundary_and_old_caches_keep_their_analytic_maps(tmp_path):
    paths = write_scenes(tmp_path, n=1)
    scene = load_scene(paths[0])
    q, a = scene_labels(paths[0])
    cache = labels_path(paths[0])
    with np.load(cache) as z:
        assert set(z.files) == {"quality", "approachability", "key", "boundary", "boundary_key"}
        np.testing.assert_array_equal(z["boundary"], boundary_labels(scene.segmentation))
    np.testing.assert_array_equal(scene_boundary(paths[0]), boundary_labels(scene.segmentation))
    # a cache written before the boundary labels existed: its analytic maps are kept, the boundary added
    with np.load(cache) as z:
        old = {k: z[k] for k in ("quality", "approachability", "key")}
    np.savez_compressed(cache, **old)
    mtime = cache.stat().st_mtime_ns
    q2, a2 = scene_labels(paths[0])
    assert cache.stat().st_mtime_ns == mtime  # the analytic maps were read, not recomputed
    np.testing.assert_array_equal(q2, q)
    np.testing.assert_array_equal(a2, a)
    b = scene_boundary(paths[0])
    np.testing.assert_array_equal(b, boundary_labels(scene.segmentation))
    with np.load(cache) as z:
        for k, v in old.items():
            np.testing.assert_array_equal(z[k], v)
        assert "boundary" in z.files
    # another band is recomputed and replaces the stored one
    np.testing.assert_array_equal(scene_boundary(paths[0], band_px=1.0), boundary_labels(scene.segmentation, band_px=1.0))


def test_dataset_items_carry_the_boundary_and_the_zoom_recomputes_it(scenes):
    data, paths = scenes
    ds = SceneDataset(paths, TrainConfig().analytic, 0.1, boundary=True)
    x, y, v, seg = ds.item(0)
    assert y.shape == (3,) + x.shape[1:] and seg.dtype == np.int32
    np.testing.assert_array_equal(y[2], boundary_labels(seg))
    plain = SceneDataset(paths, TrainConfig().analytic, 0.1).item(0)
    np.testing.assert_array_equal(plain[1], y[:2])  # the affordance labels are the same
    rng = np.random.default_rng(3)
    xz, yz, vz, segz = random_zoom((x, y, v, seg), 1.0, 2.5, rng)
    assert not np.array_equal(segz, seg)
    np.testing.assert_array_equal(yz[2], boundary_labels(segz))  # a 2 px band in the zoomed image
    xf, yf, vf, segf = random_flip((x, y, v, seg), 1.0, rng)
    np.testing.assert_array_equal(yf[2], boundary_labels(segf))
    bx, by, bv = collate([(x, y, v, seg), (x[:, :-3, :-5], y[:, :-3, :-5], v[:-3, :-5], seg[:-3, :-5])], torch.device("cpu"))
    assert by.shape == (2, 3) + x.shape[1:]
    assert (by[1, 2, -3:] == -1).all() and (by[1, 2, :, -5:] == -1).all() and (by[1, :2, -3:] == 0).all()
    assert (by[1, 2, :-3, :-5] >= 0).all() and (by[0, 2] >= 0).all()


# --- the metric --------------------------------------------------------------------------------


def test_boundary_matches_on_hand_made_maps():
    label = np.zeros((20, 20))
    label[:, 10] = 1  # a true boundary column
    pred = np.zeros((20, 20))
    pred[:, 12] = 0.9  # 2 px off: every pixel matches both ways
    assert boundary_matches(pred, label) == {"pred": 20, "pred_matched": 20, "true": 20, "true_matched": 20}
    pred[:, 13] = 0.9  # 3 px off: wrong, and it recalls nothing
    pred[:5, 12] = 0.2  # below the threshold: not predicted; the true pixels there are 3 px from column 13
    c = boundary_matches(pred, label)
    assert c == {"pred": 35, "pred_matched": 15, "true": 20, "true_matched": 15}
    p, r, f1 = boundary_prf(c)
    assert p == pytest.approx(15 / 35) and r == 0.75 and f1 == pytest.approx(2 * p * r / (p + r))
    # a diagonal offset: (1, 1) is within 2 px (1.41), (2, 1) is not (2.24)
    one = np.zeros((5, 5))
    one[2, 2] = 1
    near = np.zeros((5, 5))
    near[3, 3] = 1
    far = np.zeros((5, 5))
    far[4, 3] = 1
    assert boundary_matches(near, one)["pred_matched"] == 1
    assert boundary_matches(far, one) == {"pred": 1, "pred_matched": 0, "true": 1, "true_matched": 0}
    # valid: pixels outside take no part in either set
    valid = np.ones((20, 20), bool)
    valid[:, 13] = False
    assert boundary_matches(pred, label, valid=valid) == {"pred": 15, "pred_matched": 15, "true": 20, "true_matched": 15}


def test_boundary_prf_edge_cases():
    assert boundary_prf({"pred": 0, "pred_matched": 0, "true": 5, "true_matched": 0}) == (1.0, 0.0, 0.0)
    assert boundary_prf({"pred": 0, "pred_matched": 0, "true": 0, "true_matched": 0}) == (1.0, 1.0, 1.0)
    assert boundary_prf({"pred": 3, "pred_matched": 0, "true": 0, "true_matched": 0}) == (0.0, 1.0, 0.0)
    empty = boundary_matches(np.zeros((4, 4)), np.zeros((4, 4)))
    assert empty == {"pred": 0, "pred_matched": 0, "true": 0, "true_matched": 0}


def test_boundary_loss_is_masked_bce_plus_dice():
    logit = torch.tensor([[[2.0, -2.0, 0.0]]])
    target = torch.tensor([[[1.0, 0.0, 1.0]]])
    valid = torch.tensor([[[True, True, False]]])
    expect = float(torch.nn.functional.softplus(torch.tensor(-2.0)))  # BCE of both valid pixels
    assert float(boundary_loss(logit, target, valid)) == pytest.approx(expect)
    assert float(boundary_loss(logit, target, valid, dice_weight=1.0)) > float(boundary_loss(logit, target, valid))


# --- config, warm start and the loop -------------------------------------------------------------


def test_config_checks_the_boundary_settings():
    with pytest.raises(ValidationError, match="boundary head"):
        TrainConfig(boundary_weight=1.0)
    with pytest.raises(ValidationError, match="boundary head"):
        TrainConfig(model=HEAD, train_only="boundary")  # nothing to train it with
    assert TrainConfig(model=HEAD).boundary_weight == 0.0
    assert widens(TINY_MODEL, HEAD) and widens(HEAD, HEAD) and not widens(HEAD, TINY_MODEL)
    assert widens(TINY_MODEL, HEAD.model_copy(update={"scale_channel": True, "residual_width": 4}))
    # under an existing boundary head a new input channel would shift its first convolution's inputs
    assert not widens(HEAD, HEAD.model_copy(update={"scale_channel": True}))


def test_warm_start_keeps_the_affordance_exactly_and_training_moves_the_head(scenes, plain_weights, tmp_path):
    data, paths = scenes
    old = load_model(plain_weights)
    wide = UNetPlusPlus(HEAD)
    wide.load_state_dict(widened_state(old.state_dict(), wide.state_dict()))
    sc = load_scene(paths[0])
    a, b = predict(old, sc.depth), predict(wide, sc.depth)
    np.testing.assert_array_equal(b.quality, a.quality)  # bit for bit at step 0
    np.testing.assert_array_equal(b.approachability, a.approachability)
    assert b.boundary is not None and a.boundary is None
    events = []
    r = train(data, tmp_path / "b.pt", _config(epochs=2, max_steps=4, boundary_dice_weight=0.5), init=plain_weights,
              progress=events.append)
    tuned = load_model(r.weights)
    assert tuned.config == HEAD
    assert not torch.equal(tuned.boundary[-1].weight, wide.boundary[-1].weight)
    for h in r.history:
        assert {"val_boundary_bce", "val_boundary_precision", "val_boundary_recall", "val_boundary_f1"} <= set(h)
        assert 0.0 <= h["val_boundary_f1"] <= 1.0
    rec = json.loads(r.record.read_text())
    assert rec["config"]["boundary_weight"] == 1.0 and rec["boundary_label_version"] == 1
    assert rec["config"]["model"]["boundary_head"] is True
    assert {e.stage for e in events} >= {"labels", "train", "val", "epoch"}


def test_train_only_the_boundary_head_leaves_the_rest_untouched(scenes, plain_weights, tmp_path):
    data, _ = scenes
    r = train(data, tmp_path / "b.pt", _config(max_steps=3, train_only="boundary", zoom_probability=0.5), init=plain_weights)
    old, new = load_model(plain_weights).state_dict(), load_model(r.weights).state_dict()
    for k, v in new.items():
        if not k.startswith("boundary."):
            assert torch.equal(v, old[k]), k  # weights and batch-norm statistics alike
    with pytest.raises(ConfigError, match="init"):
        train(data, tmp_path / "c.pt", _config(max_steps=1, train_only="boundary"))


def test_a_head_without_boundary_weight_is_not_trained_but_is_scored(scenes, plain_weights, tmp_path):
    data, _ = scenes
    r = train(data, tmp_path / "b.pt", _config(max_steps=2, boundary_weight=0.0), init=plain_weights)
    assert "val_boundary_f1" in r.history[-1]


# --- held-out figures and the CLI ----------------------------------------------------------------


def test_heldout_figures_report_the_boundary(scenes, plain_weights):
    data, paths = scenes
    model = UNetPlusPlus(HEAD)
    model.load_state_dict(widened_state(load_model(plain_weights).state_dict(), model.state_dict()))
    r = heldout_figures(model, data, limit=3)
    counts = []
    for p in paths[:3]:
        sc = load_scene(p)
        H, W = sc.depth.shape
        maps = predict(model, sc.depth, Intrinsics.from_matrix(sc.intrinsics, W, H))
        counts.append(boundary_matches(maps.boundary, boundary_labels(sc.segmentation)))
        assert r["per_scene"]["boundary_valid"][len(counts) - 1] == boundary_matches(
            maps.boundary, boundary_labels(sc.segmentation), valid=sc.depth > 0)
    assert r["per_scene"]["boundary"] == counts
    pooled = {k: sum(c[k] for c in counts) for k in counts[0]}
    assert r["boundary"]["counts"] == pooled
    assert (r["boundary"]["precision"], r["boundary"]["recall"], r["boundary"]["f1"]) == boundary_prf(pooled)
    both = pool_figures([r, r], (0.5, 0.25))
    assert both["boundary"]["f1"] == pytest.approx(r["boundary"]["f1"])
    assert "boundary" not in heldout_figures(load_model(plain_weights), data, limit=1)


def test_cli_trains_the_head_and_evaluate_model_reports_it(scenes, plain_weights, tmp_path, capsys):
    from multicup.cli import main

    data, _ = scenes
    out = tmp_path / "m.pt"
    rc = main(["train", "--data", str(data), "--out", str(out), "--epochs", "1", "--max-steps", "2", "--batch-size", "2",
               "--levels", "3", "--base-width", "8", "--val-fraction", "0.34", "--boundary-head", "--boundary-weight", "2",
               "--boundary-dice-weight", "0.5", "--init", str(plain_weights), "--train-only", "boundary"])
    assert rc == 0
    rec = json.loads(out.with_suffix(".json").read_text())
    assert rec["config"]["boundary_weight"] == 2.0 and rec["config"]["train_only"] == "boundary"
    capsys.readouterr()
    rc = main(["evaluate-model", "--weights", str(out), "--test-scenes", str(data), "--skip", "2,3",
               "--record", str(out.with_suffix(".json"))])
    text = capsys.readouterr().out
    assert rc == 0 and "boundary head (2 px tolerance" in text and "F1" in text
    assert "boundary (2 px) precision" in text  # from the record's validation
    rc = main(["train", "--data", str(data), "--out", str(tmp_path / "x.pt"), "--boundary-weight", "1"])
    assert rc != 0 and "boundary head" in capsys.readouterr().err


def test_the_boundary_loss_counts_missing_depth_but_not_the_padding():
    from multicup.training.validation import training_loss

    cfg = _config(boundary_weight=2.0)
    logits = torch.zeros(1, 3, 2, 3)
    y = torch.zeros(1, 3, 2, 3)
    y[0, 2] = torch.tensor([[1.0, 0.0, -1.0], [1.0, 0.0, -1.0]])  # last column: padding
    v = torch.zeros(1, 2, 3, dtype=torch.bool)  # no valid depth at all
    # affordance: no valid pixel, no loss; boundary: BCE of logit 0 = log 2 on the 4 labelled pixels
    assert float(training_loss(logits, y, v, cfg)) == pytest.approx(2.0 * np.log(2.0))
