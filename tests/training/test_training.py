"""Training: label cache, split, seeding, loss, metrics, a tiny run, resume and the CLI."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
import torch

from multicup.affordance.analytic import AnalyticParams
from multicup.affordance.network import UNetPlusPlus, UNetPPConfig, load_model
from multicup.errors import ConfigError, InputError, ModelError
from multicup.training import (
    TrainConfig,
    artifact_paths,
    init_model,
    labels_path,
    mask_iou,
    masked_bce,
    scene_labels,
    split_scenes,
    top_percent_precision,
    train,
)
from tests.affordance.test_analytic import camera, render

TINY_MODEL = UNetPPConfig(levels=3, base_width=8)


def write_scenes(directory, n: int = 6, seed: int = 0, h: int = 72, w: int = 96):
    """``n`` synthetic scenes (format multicup-scene/1) with 1-3 random boxes each, noisy depth with holes."""
    rng = np.random.default_rng(seed)
    K, T = camera(h, w, f=150.0, height=0.45)
    directory.mkdir(parents=True, exist_ok=True)
    for index in range(n):
        boxes, objects = [], []
        for k in range(1, int(rng.integers(1, 4)) + 1):
            cx, cy = rng.uniform(-0.08, 0.08, 2)
            sx, sy, sz = rng.uniform(0.04, 0.08), rng.uniform(0.04, 0.08), rng.uniform(0.03, 0.12)
            boxes.append(((cx - sx / 2, cy - sy / 2, 0.0), (cx + sx / 2, cy + sy / 2, sz), k))
            objects.append({"id": k, "family": "box", "size_m": [sx, sy, sz], "mass_kg": 0.2,
                            "position": [cx, cy, sz / 2], "quaternion_xyzw": [0.0, 0.0, 0.0, 1.0]})
        clean, seg = render(K, T, boxes)
        noisy = np.where(clean > 0, clean + rng.normal(0.0, 0.001, clean.shape), 0.0).astype(np.float32)
        noisy[rng.random(clean.shape) < 0.02] = 0.0
        np.savez_compressed(directory / f"scene_{index:05d}.npz", depth=noisy, depth_clean=clean, segmentation=seg,
                            intrinsics=K.matrix, T_world_camera=T)
        meta = {"format": "multicup-scene/1", "seed": seed, "index": index, "width": w, "height": h, "objects": objects}
        (directory / f"scene_{index:05d}.json").write_text(json.dumps(meta))
    return sorted(directory.glob("scene_?????.npz"))


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    d = tmp_path_factory.mktemp("scenes")
    return d, write_scenes(d)


# --- labels -------------------------------------------------------------------------------------


def test_labels_are_cached_and_invalidated(tmp_path):
    paths = write_scenes(tmp_path / "s", n=1)
    p = paths[0]
    cache = labels_path(p)
    assert cache.name == "scene_00000.labels.npz"
    q, a = scene_labels(p)
    assert cache.is_file() and q.shape == (72, 96) and q.dtype == np.float32 and a.dtype == np.float32
    assert q.max() > 0 and a.max() == 1.0
    stamp = cache.stat().st_mtime_ns
    q2, a2 = scene_labels(p)
    assert cache.stat().st_mtime_ns == stamp  # read from the cache
    np.testing.assert_array_equal(q, q2)
    np.testing.assert_array_equal(a, a2)
    q3, _ = scene_labels(p, AnalyticParams(cup_radius=0.02))  # other parameters: recomputed
    assert cache.stat().st_mtime_ns != stamp and np.count_nonzero(q3) < np.count_nonzero(q)
    cache.write_bytes(b"garbage")  # a corrupt cache is recomputed, not fatal
    q4, _ = scene_labels(p)
    np.testing.assert_array_equal(q, q4)
    assert not list(tmp_path.glob("s/.*.tmp"))  # atomic writes leave no temporary files


def test_labels_come_from_clean_depth_and_segmentation(tmp_path):
    from multicup.affordance.analytic import analytic_affordance
    from multicup.datasets.synthetic import load_scene

    p = write_scenes(tmp_path / "s", n=1, seed=3)[0]
    scene = load_scene(p)
    want = analytic_affordance(scene.depth_clean, scene.camera, segmentation=scene.segmentation, T_world_camera=scene.T_world_camera)
    q, a = scene_labels(p)
    np.testing.assert_array_equal(q, want.quality)
    np.testing.assert_array_equal(a, want.approachability)


# --- split and seeding --------------------------------------------------------------------------


def test_split_is_seeded_and_disjoint(tmp_path):
    from pathlib import Path

    paths = [Path(f"scene_{i:05d}.npz") for i in range(20)]
    tr, va = split_scenes(paths, 0.25, seed=0)
    assert len(va) == 5 and len(tr) == 15 and not set(tr) & set(va) and set(tr) | set(va) == set(paths)
    assert split_scenes(paths, 0.25, seed=0) == (tr, va)
    assert split_scenes(paths, 0.25, seed=1)[1] != va
    assert split_scenes(paths, 0.0, seed=0) == (paths, [])
    assert len(split_scenes(paths[:2], 0.01, seed=0)[1]) == 1  # at least one validation scene
    with pytest.raises(InputError):
        split_scenes(paths[:1], 0.2, seed=0)
    with pytest.raises(InputError):
        split_scenes([], 0.2, seed=0)


def test_same_seed_same_initial_weights():
    a, b, c = init_model(TINY_MODEL, 7), init_model(TINY_MODEL, 7), init_model(TINY_MODEL, 8)
    for (k, va), vb in zip(a.state_dict().items(), b.state_dict().values(), strict=True):
        assert torch.equal(va, vb), k
    assert any(not torch.equal(va, vc) for va, vc in zip(a.state_dict().values(), c.state_dict().values(), strict=True))


# --- loss and metrics ---------------------------------------------------------------------------


def test_masked_bce_ignores_invalid_pixels():
    torch.manual_seed(0)
    target = (torch.rand(2, 2, 8, 8) > 0.5).float()
    valid = torch.ones(2, 8, 8, dtype=torch.bool)
    valid[:, :4] = False
    logits = torch.randn(2, 2, 8, 8)
    other = logits.clone()
    other[:, :, :4] = 50.0 * (1 - 2 * target[:, :, :4])  # confidently wrong where invalid
    assert torch.allclose(masked_bce(logits, target, valid), masked_bce(other, target, valid))
    perfect = 50.0 * (2 * target - 1)
    assert float(masked_bce(perfect, target, valid)) < 1e-6
    assert float(masked_bce(logits, target, torch.zeros_like(valid))) == 0.0
    # a constant logit of 0 costs ln 2 per map
    assert np.isclose(float(masked_bce(torch.zeros(1, 2, 4, 4), torch.ones(1, 2, 4, 4), torch.ones(1, 4, 4, dtype=torch.bool))), 2 * np.log(2))


def test_top_percent_precision_known_answers():
    pred = np.arange(10000, dtype=float).reshape(100, 100)  # the top 1 % are flat indices 9900..9999
    label = np.zeros((100, 100))
    label.flat[9950:] = 1.0
    assert top_percent_precision(pred, label) == 0.5
    label.flat[9900:] = 0.3
    assert top_percent_precision(pred, label) == 1.0
    assert top_percent_precision(pred, label, label_threshold=0.5) == 0.0
    assert top_percent_precision(pred, label, percent=2.0) == 0.5  # top 200: 100 positives
    valid = np.zeros((100, 100), bool)
    valid.flat[:100] = True  # only 100 valid pixels -> the top 1 pixel (index 99) is negative
    assert top_percent_precision(pred, label, valid=valid) == 0.0
    assert np.isnan(top_percent_precision(pred, label, valid=np.zeros((100, 100), bool)))
    with pytest.raises(InputError):
        top_percent_precision(pred, label[:5])


def test_mask_iou_known_answers():
    a = np.zeros((10, 10))
    b = np.zeros((10, 10))
    a[:4] = 0.9  # 40 pixels
    b[2:6] = 0.5  # 40 pixels, 20 shared
    assert mask_iou(a, b) == pytest.approx(20 / 60)
    assert mask_iou(a, a) == 1.0
    assert mask_iou(np.zeros((3, 3)), np.zeros((3, 3))) == 1.0
    assert mask_iou(a, np.zeros((10, 10))) == 0.0
    assert mask_iou(a, b, pred_threshold=0.95) == 0.0  # nothing predicted
    valid = np.zeros((10, 10), bool)
    valid[2:4] = True
    assert mask_iou(a, b, valid=valid) == 1.0


# --- a tiny run ---------------------------------------------------------------------------------


def _tiny_config(**kw) -> TrainConfig:
    base = dict(epochs=10, batch_size=2, val_fraction=0.34, seed=0, learning_rate=5e-3, model=TINY_MODEL)
    base.update(kw)
    return TrainConfig(**base)


def test_tiny_training_run_lowers_the_loss_and_records_everything(scenes, tmp_path):
    data, paths = scenes
    out = tmp_path / "model.pt"
    events = []
    result = train(data, out, _tiny_config(), progress=events.append)
    weights, ckpt, record = artifact_paths(out)
    assert (result.weights, result.checkpoint, result.record) == (weights, ckpt, record)
    assert weights.is_file() and ckpt.is_file() and record.is_file()
    assert ckpt.name == "model.ckpt.pt" and record.name == "model.json"
    hist = result.history
    assert len(hist) == 10 and hist[-1]["steps"] == 20  # 4 training scenes, batches of 2
    assert hist[-1]["train_loss"] < 0.85 * hist[0]["train_loss"]
    for h in hist:
        assert {"val_loss", "val_iou", "val_precision_top1pct", "seconds"} <= set(h)
        assert 0.0 <= h["val_iou"] <= 1.0
    rec = json.loads(record.read_text())
    assert rec["seed"] == 0 and rec["config"]["model"] == TINY_MODEL.model_dump()
    assert len(rec["split"]["val"]) == 2 and len(rec["split"]["train"]) == 4
    assert rec["history"] == hist and rec["best_epoch"] == result.best_epoch
    assert rec["environment"]["torch"] == torch.__version__
    assert {e.stage for e in events} == {"labels", "train", "val", "epoch"}
    assert all(labels_path(p).is_file() for p in paths)
    model = load_model(weights)  # loads with the safe loader; so does the checkpoint
    assert model.config == TINY_MODEL and load_model(ckpt).config == TINY_MODEL
    best = min(range(len(hist)), key=lambda i: hist[i]["val_loss"])
    assert result.best_epoch == best


def test_same_seed_same_run(scenes, tmp_path):
    data, _ = scenes
    cfg = _tiny_config(epochs=1, max_steps=2)
    a = train(data, tmp_path / "a.pt", cfg).history
    b = train(data, tmp_path / "b.pt", cfg).history
    strip = lambda hist: [{k: v for k, v in h.items() if k != "seconds"} for h in hist]  # noqa: E731
    assert strip(a) == strip(b)
    wa, wb = torch.load(tmp_path / "a.pt", weights_only=True), torch.load(tmp_path / "b.pt", weights_only=True)
    assert all(torch.equal(wa["state_dict"][k], wb["state_dict"][k]) for k in wa["state_dict"])


def test_resume_continues_from_the_checkpoint(scenes, tmp_path):
    data, _ = scenes
    out = tmp_path / "r.pt"
    first = train(data, out, _tiny_config(epochs=2, max_steps=None, crop_size=48))
    assert [h["epoch"] for h in first.history] == [0, 1]
    more = train(data, out, _tiny_config(epochs=3, crop_size=48), resume=True)
    assert [h["epoch"] for h in more.history] == [0, 1, 2]
    assert more.history[:2] == first.history
    with pytest.raises(ModelError, match="other settings"):
        train(data, out, _tiny_config(epochs=4, crop_size=48, learning_rate=1e-4), resume=True)


def test_soft_dice_loss_known_answers_and_a_run_with_it(scenes, tmp_path):
    from multicup.training import soft_dice_loss

    t = torch.zeros(2, 2, 8, 8)
    t[:, :, 2:6, 2:6] = 1
    v = torch.ones(2, 8, 8, dtype=torch.bool)
    good = (t * 2 - 1) * 30
    assert float(soft_dice_loss(good, t, v)) == pytest.approx(0.0, abs=1e-6)
    assert float(soft_dice_loss(-good, t, v)) > 0.95
    half = good.clone()
    half[:, :, 2:4] = -30  # half of the mask missed: Dice 2/3
    assert float(soft_dice_loss(half, t, v)) == pytest.approx(1 - (2 * 8 + 1) / (8 + 16 + 1), abs=1e-4)
    v2 = v.clone()
    v2[:, 2:4] = False  # the missed half is not valid: it does not count
    assert float(soft_dice_loss(half, t, v2)) == pytest.approx(0.0, abs=1e-4)
    data, _ = scenes
    r = train(data, tmp_path / "dice.pt", _tiny_config(epochs=2, max_steps=4, dice_weight=1.0))
    assert r.history[-1]["steps"] == 4 and np.isfinite(r.history[-1]["train_loss"])


def test_init_fine_tunes_from_given_weights(scenes, tmp_path):
    data, _ = scenes
    first = train(data, tmp_path / "a.pt", _tiny_config(epochs=4, max_steps=8))
    # fine-tuning starts where the given weights are: its first validation loss is that of those weights,
    # which a fresh start with the same seed does not reproduce
    tuned = train(data, tmp_path / "b.pt", _tiny_config(epochs=1, max_steps=1, learning_rate=1e-12), init=first.weights)
    fresh = train(data, tmp_path / "c.pt", _tiny_config(epochs=1, max_steps=1, learning_rate=1e-12))
    # (one step at a negligible learning rate still moves the BatchNorm running statistics a little)
    best = first.history[first.best_epoch]["val_loss"]
    assert tuned.history[0]["val_loss"] == pytest.approx(best, rel=1e-2)
    assert abs(fresh.history[0]["val_loss"] - best) > 5 * abs(tuned.history[0]["val_loss"] - best)
    assert json.loads(artifact_paths(tmp_path / "b.pt")[2].read_text())["init_weights"] == str(first.weights.resolve())
    other = TINY_MODEL.model_copy(update={"base_width": TINY_MODEL.base_width * 2})
    with pytest.raises(ModelError, match="architecture"):
        train(data, tmp_path / "d.pt", _tiny_config(epochs=1, max_steps=1, model=other), init=first.weights)


def test_no_validation_keeps_the_last_epoch(scenes, tmp_path):
    data, _ = scenes
    result = train(data, tmp_path / "nv.pt", _tiny_config(epochs=2, val_fraction=0.0, max_steps=4))
    assert result.best_epoch == 1 and "val_loss" not in result.history[-1]


def test_empty_folder_raises_input_error(tmp_path):
    with pytest.raises(InputError):
        train(tmp_path, tmp_path / "m.pt", _tiny_config())


# --- CLI ----------------------------------------------------------------------------------------


def _parser():
    from multicup.cli import affordance as cli

    parser = argparse.ArgumentParser(prog="multicup")
    sub = parser.add_subparsers(dest="command", required=True)
    cli.register(sub)
    return parser


def test_register_adds_train_and_affordance():
    parser = _parser()
    args = parser.parse_args(["train", "--data", "d", "--out", "m.pt"])
    assert callable(args.func) and args.epochs == 30 and args.seed == 0
    args = parser.parse_args(["affordance", "--depth", "d.npy", "--intrinsics", "k.json", "--out", "a.png"])
    assert callable(args.func) and args.backend == "model"


def test_cli_train_and_affordance(scenes, tmp_path, capsys):
    from PIL import Image

    from multicup.datasets.synthetic import load_scene

    data, paths = scenes
    parser = _parser()
    out = tmp_path / "cli.pt"
    args = parser.parse_args(["train", "--data", str(data), "--out", str(out), "--epochs", "1", "--batch-size", "2",
                              "--max-steps", "2", "--levels", "3", "--base-width", "8", "--val-fraction", "0.34"])
    assert args.func(args) == 0 and out.is_file() and out.with_suffix(".json").is_file()
    # not a terminal: plain progress lines as the run goes (a live bar would show only at the end)
    err = capsys.readouterr().err
    assert "analytic labels: 6 scenes ready" in err and "epoch 1/1 train 1/2 loss" in err and "epoch 1: train" in err
    assert err.index("epoch 1/1 train 1/2") < err.index("epoch 1: train") < err.index("training history")

    scene = load_scene(paths[0])
    np.save(tmp_path / "depth.npy", scene.depth)
    K = scene.camera
    (tmp_path / "k.json").write_text(json.dumps({"fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy}))
    for backend in ("analytic", "model"):
        png = tmp_path / f"aff_{backend}.png"
        argv = ["affordance", "--depth", str(tmp_path / "depth.npy"), "--intrinsics", str(tmp_path / "k.json"),
                "--backend", backend, "--out", str(png), "--save-maps", str(tmp_path / f"{backend}.npz")]
        if backend == "model":
            argv += ["--weights", str(out)]
        args = parser.parse_args(argv)
        assert args.func(args) == 0
        img = np.asarray(Image.open(png))
        assert img.shape == scene.depth.shape and img.dtype == np.uint8
        with np.load(tmp_path / f"{backend}.npz") as z:
            np.testing.assert_array_equal(img, np.round(z["affordance"] * 255).astype(np.uint8))
    assert "wrote" in capsys.readouterr().out


def test_cli_errors(tmp_path):
    from multicup.errors import ConfigError, MulticupError

    parser = _parser()
    args = parser.parse_args(["train", "--data", str(tmp_path), "--out", str(tmp_path / "m.pt"), "--val-fraction", "1.5"])
    with pytest.raises(ConfigError, match="val_fraction"):
        args.func(args)
    np.save(tmp_path / "d.npy", np.full((8, 8), 0.5, np.float32))
    (tmp_path / "k.json").write_text(json.dumps({"fx": 50, "fy": 50, "cx": 3.5, "cy": 3.5}))
    base = ["affordance", "--depth", str(tmp_path / "d.npy"), "--intrinsics", str(tmp_path / "k.json"), "--out", str(tmp_path / "a.png")]
    args = parser.parse_args(base + ["--backend", "analytic", "--weights", "w.pt"])
    with pytest.raises(InputError):
        args.func(args)
    args = parser.parse_args(base + ["--weights", str(tmp_path / "missing.pt")])
    with pytest.raises(ModelError):
        args.func(args)
    assert issubclass(ModelError, MulticupError)


def test_bf16_autocast_and_device_validation(scenes, tmp_path):
    from pydantic import ValidationError

    data, _ = scenes
    result = train(data, tmp_path / "bf16.pt", _tiny_config(epochs=1, max_steps=1, bf16=True))
    assert np.isfinite(result.history[0]["train_loss"]) and np.isfinite(result.history[0]["val_loss"])
    with pytest.raises(ValidationError):
        TrainConfig(device="gpu0")


def test_scale_channel_model_starts_from_one_without_it(scenes, tmp_path):
    from multicup.affordance.network import predict
    from multicup.datasets.synthetic import load_scene
    from multicup.geometry.camera import Intrinsics
    from multicup.training import widened_state

    data, paths = scenes
    first = train(data, tmp_path / "a.pt", _tiny_config(epochs=1, max_steps=2))
    old = load_model(first.weights)
    wide_cfg = TINY_MODEL.model_copy(update={"scale_channel": True})
    wide = UNetPlusPlus(wide_cfg)
    wide.load_state_dict(widened_state(old.state_dict(), wide.state_dict()))
    sc = load_scene(paths[0])
    K = Intrinsics.from_matrix(sc.intrinsics, sc.depth.shape[1], sc.depth.shape[0])
    # zero weights on the new input: the widened model computes what the old one did
    np.testing.assert_allclose(predict(wide, sc.depth, K).quality, predict(old, sc.depth).quality, atol=1e-6)
    r = train(data, tmp_path / "b.pt", _tiny_config(epochs=1, max_steps=2, model=wide_cfg), init=first.weights)
    assert load_model(r.weights).config.scale_channel and np.isfinite(r.history[-1]["train_loss"])
    with pytest.raises(ModelError, match="cannot widen"):
        widened_state({k: v[:1] if v.ndim == 4 else v for k, v in old.state_dict().items()}, wide.state_dict())


def test_zoom_scales_the_pixel_scale_channel():
    from multicup.training.data import random_zoom as _zoom

    rng = np.random.default_rng(0)
    x = np.zeros((3, 40, 40), np.float32)
    x[1] = 1.0
    x[2] = 0.5
    y = np.zeros((2, 40, 40), np.float32)
    xz, yz, valid = _zoom((x, y, x[1] > 0), 1.0, 2.0, rng)
    # a zoom by s is a camera with s x the focal length: 0.5 px/mm becomes 0.5 s, s in [1, 2]
    assert valid.all() and np.allclose(xz[2], xz[2][0, 0]) and 0.5 < xz[2][0, 0] <= 1.0
    assert yz.shape == y.shape


def test_flip_mirrors_a_scene_as_the_analytic_labels_would():
    """The mirror augmentation is label-consistent: the analytic labels of the mirrored scene, seen by the
    camera whose turn about its axis is reversed, are the mirrored labels (a tilted, turned camera)."""
    from multicup.affordance.analytic import analytic_affordance
    from multicup.geometry.rotations import rotation_zyz
    from multicup.training.data import random_flip as _flip

    h, w = 72, 96
    K, T = camera(h, w, f=150.0, height=0.5)
    T = T.copy()
    T[:3, :3] = T[:3, :3] @ rotation_zyz(np.radians(8.0), np.radians(20.0), 0.0)  # turned 8 deg, tilted 20 deg
    boxes = [((-0.09, -0.02, 0.0), (-0.02, 0.05, 0.06), 1), ((0.0, -0.06, 0.0), (0.06, 0.0, 0.12), 2),
             ((0.03, 0.02, 0.0), (0.08, 0.07, 0.03), 3)]
    depth, seg = render(K, T, boxes)
    maps = analytic_affordance(depth, K, segmentation=seg, T_world_camera=T)
    # the mirrored scene: world mirrored in x (gravity kept), the camera frame mirrored in x
    Mw, Mc = np.diag([-1.0, 1.0, 1.0]), np.diag([-1.0, 1.0, 1.0])
    Tm = np.eye(4)
    Tm[:3, :3], Tm[:3, 3] = Mw @ T[:3, :3] @ Mc, Mw @ T[:3, 3]
    mboxes = [((-hi[0], lo[1], lo[2]), (-lo[0], hi[1], hi[2]), k) for lo, hi, k in boxes]
    mdepth, mseg = render(K, Tm, mboxes)
    np.testing.assert_allclose(mdepth, depth[:, ::-1], atol=1e-9)  # cx = (W - 1) / 2: the same pixels
    mirrored = analytic_affordance(mdepth, K, segmentation=mseg, T_world_camera=Tm)
    x = np.stack([depth, depth > 0])
    y = np.stack([maps.quality, maps.approachability])
    fx, fy, fv = _flip((x, y, depth > 0), 1.0, np.random.default_rng(0))
    assert maps.affordance.max() > 0.5 and np.count_nonzero(maps.affordance) > 100  # something to compare
    np.testing.assert_array_equal(fx[0], mdepth)
    np.testing.assert_array_equal(fv, mdepth > 0)
    np.testing.assert_allclose(fy[0], mirrored.quality, atol=1e-4)
    np.testing.assert_allclose(fy[1], mirrored.approachability, atol=1e-4)
    # and probability 0 returns the item untouched, drawing nothing
    rng = np.random.default_rng(1)
    assert _flip((x, y, depth > 0), 0.0, rng)[0] is x and rng.random() == np.random.default_rng(1).random()


def test_residual_head_starts_from_the_model_without_it(scenes, tmp_path):
    """A model with the full-resolution residual head, widened from one without it (and without the
    scale channel), predicts exactly what that model did; fine-tuning from it moves the head."""
    from multicup.affordance.network import predict
    from multicup.datasets.synthetic import load_scene
    from multicup.geometry.camera import Intrinsics
    from multicup.training.warm_start import widened_state
    from multicup.training.warm_start import widens as _widens

    data, paths = scenes
    first = train(data, tmp_path / "a.pt", _tiny_config(epochs=1, max_steps=2))
    old = load_model(first.weights)
    cfg = TINY_MODEL.model_copy(update={"scale_channel": True, "residual_width": 6})
    assert _widens(TINY_MODEL, cfg) and _widens(cfg.model_copy(update={"residual_width": 0}), cfg)
    assert not _widens(cfg, TINY_MODEL)  # no narrowing
    assert not _widens(cfg.model_copy(update={"residual_width": 4}), cfg)  # another head
    assert not _widens(TINY_MODEL.model_copy(update={"base_width": 4}), cfg)
    # a head that exists already reads [input, features, logits]: adding an input channel would shift them
    assert not _widens(cfg.model_copy(update={"scale_channel": False}), cfg)
    wide = UNetPlusPlus(cfg)
    wide.load_state_dict(widened_state(old.state_dict(), wide.state_dict()))
    sc = load_scene(paths[0])
    K = Intrinsics.from_matrix(sc.intrinsics, sc.depth.shape[1], sc.depth.shape[0])
    a, b = predict(old, sc.depth), predict(wide, sc.depth, K)
    np.testing.assert_allclose(b.quality, a.quality, atol=1e-6)
    np.testing.assert_allclose(b.approachability, a.approachability, atol=1e-6)
    r = train(data, tmp_path / "b.pt", _tiny_config(epochs=1, max_steps=3, model=cfg), init=first.weights)
    tuned = load_model(r.weights)
    assert tuned.config.residual_width == 6
    assert float(tuned.residual[-1].weight.detach().abs().sum()) > 0  # the head's zero start was trained
    with pytest.raises(ModelError, match="lack"):
        widened_state({k: v for k, v in old.state_dict().items() if not k.startswith("head.")}, wide.state_dict())
    with pytest.raises(ModelError, match="architecture"):
        train(data, tmp_path / "c.pt", _tiny_config(epochs=1, max_steps=1, model=TINY_MODEL), init=r.weights)


def test_train_only_the_residual_head_leaves_the_rest_untouched(scenes, tmp_path):
    from pydantic import ValidationError

    data, _ = scenes
    first = train(data, tmp_path / "a.pt", _tiny_config(epochs=1, max_steps=2))
    cfg = TINY_MODEL.model_copy(update={"residual_width": 4})
    r = train(data, tmp_path / "b.pt", _tiny_config(epochs=1, max_steps=2, model=cfg, train_only="residual"), init=first.weights)
    old, new = load_model(first.weights).state_dict(), load_model(r.weights).state_dict()
    for k, v in new.items():
        if k.startswith("residual."):
            continue
        assert torch.equal(v, old[k]), k  # weights and batch-norm statistics alike
    tuned = load_model(r.weights)
    assert tuned.residual[-1].weight.abs().sum() > 0  # the head's last convolution starts at zero and was trained
    fresh_bn = next(m for m in UNetPlusPlus(cfg).residual if isinstance(m, torch.nn.BatchNorm2d))
    head_bn = next(m for m in tuned.residual if isinstance(m, torch.nn.BatchNorm2d))
    assert not torch.equal(head_bn.running_mean, fresh_bn.running_mean)  # the head's own statistics do update
    with pytest.raises(ConfigError, match="init"):  # a head on a frozen random network is no use
        train(data, tmp_path / "c.pt", _tiny_config(epochs=1, max_steps=1, model=cfg, train_only="residual"))
    with pytest.raises(ValidationError, match="residual head"):
        _tiny_config(train_only="residual")


def test_cli_train_rejects_residual_only_without_a_head(tmp_path, capsys):
    from multicup.cli import main

    rc = main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "m.pt"), "--train-only", "residual"])
    err = capsys.readouterr().err
    assert rc != 0 and "residual head" in err and "Traceback" not in err


def test_iou_metric_uses_the_planners_affordable_threshold():
    """The affordable mask the IoU measures is the one the planner keeps (affordance > its threshold)."""
    import inspect

    from multicup.config import PlannerConfig

    assert TrainConfig().pred_threshold == PlannerConfig().affordance_threshold
    assert inspect.signature(mask_iou).parameters["pred_threshold"].default == PlannerConfig().affordance_threshold


def test_resume_accepts_checkpoints_older_than_newer_settings(scenes, tmp_path):
    """A checkpoint written before a setting existed resumes when the run keeps that setting's default;
    metric settings (pred_threshold, top_percent) may change; a real change of setting is refused."""
    from multicup.training.checkpoint import same_settings as _same_settings
    from multicup.training.config import RESUME_MAY_CHANGE

    cfg = _tiny_config(epochs=1, max_steps=1)
    comparable = cfg.model_dump(exclude=RESUME_MAY_CHANGE)
    old = {k: v for k, v in comparable.items() if k != "train_only"}
    old["model"] = {k: v for k, v in old["model"].items() if k != "residual_width"}
    old["pred_threshold"] = 0.25  # what checkpoints of stages 1-10 hold
    assert _same_settings(json.dumps(old), comparable)
    assert not _same_settings(json.dumps({**old, "learning_rate": 0.5}), comparable)
    assert not _same_settings(json.dumps({**old, "model": {**old["model"], "residual_width": 4}}), comparable)
    assert not _same_settings("not json", comparable) and not _same_settings(None, comparable)
    data, _ = scenes
    out = tmp_path / "r.pt"
    train(data, out, cfg)
    r = train(data, out, _tiny_config(epochs=2, max_steps=2, pred_threshold=0.3), resume=True)
    assert [h["epoch"] for h in r.history] == [0, 1]
