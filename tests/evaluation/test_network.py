"""Held-out evaluation (``multicup evaluate-model``): known answers, the metric shared with validation,
errors, the Suction FCN frame and the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from multicup.affordance.metrics import affordance_scores
from multicup.affordance.network import predict, save_model
from multicup.datasets.synthetic import list_scenes, load_scene
from multicup.errors import InputError
from multicup.evaluation.network import (
    evaluate_model,
    heldout_figures,
    latency,
    pool_figures,
    suction_fcn_check,
    summarise_network,
    validation_figures,
)
from multicup.geometry.camera import Intrinsics
from multicup.training import init_model, mask_iou, scene_labels, top_percent_precision
from tests.training.test_training import TINY_MODEL, write_scenes


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    root = tmp_path_factory.mktemp("heldout")
    write_scenes(root / "a", n=3, seed=1)
    write_scenes(root / "b", n=2, seed=2)
    return root / "a", root / "b"


@pytest.fixture(scope="module")
def model():
    return init_model(TINY_MODEL, 3)


def test_summarise_known_answers():
    r = summarise_network([1.0, None, 0.5, 0.75], {0.5: [0.2, 0.4, 0.9]})
    assert r["precision_mean"] == 0.75 and r["precision_median"] == 0.75 and r["precision_min"] == 0.5
    assert r["iou"] == {"0.5": {"mean": pytest.approx(0.5), "median": 0.4, "min": 0.2}}
    with pytest.raises(InputError, match="precision"):
        summarise_network([None], {0.5: [0.1]})


def test_affordance_scores_are_the_two_metrics():
    rng = np.random.default_rng(0)
    pred, label = rng.random((20, 30)), rng.random((20, 30)) * (rng.random((20, 30)) > 0.5)
    valid = rng.random((20, 30)) > 0.1
    p, ious = affordance_scores(pred, label, valid, top_percent=5.0, pred_thresholds=(0.5, 0.25))
    assert p == top_percent_precision(pred, label, percent=5.0, valid=valid)
    assert ious == [mask_iou(pred, label, pred_threshold=t, valid=valid) for t in (0.5, 0.25)]


def test_heldout_figures_per_scene_match_the_metrics(folders, model):
    a, _ = folders
    r = heldout_figures(model, a, top_percent=2.0, pred_thresholds=(0.5, 0.1))
    assert r["scenes"] == 3 and len(r["per_scene"]["precision"]) == 3
    assert set(r["per_scene"]["iou"]) == {"0.5", "0.1"} and set(r["iou"]) == {"0.5", "0.1"}
    for i, p in enumerate(list_scenes(a)):  # each figure is the metric on predict's map vs the cached label
        scene = load_scene(p)
        q, ap = scene_labels(p)
        H, W = scene.depth.shape
        aff = predict(model, scene.depth, Intrinsics.from_matrix(scene.intrinsics, W, H)).affordance
        valid = np.isfinite(scene.depth) & (scene.depth > 0)
        assert r["per_scene"]["precision"][i] == top_percent_precision(aff, q * ap, percent=2.0, valid=valid)
        assert r["per_scene"]["iou"]["0.1"][i] == mask_iou(aff, q * ap, pred_threshold=0.1, valid=valid)
    assert r["precision_mean"] == pytest.approx(np.mean(r["per_scene"]["precision"]))
    assert heldout_figures(model, a, limit=1)["scenes"] == 1


def test_pooled_figures_are_over_all_scenes(folders, model):
    ra, rb = (heldout_figures(model, d) for d in folders)
    pooled = pool_figures([ra, rb], (0.5, 0.25))
    assert pooled["scenes"] == 5
    allp = ra["per_scene"]["precision"] + rb["per_scene"]["precision"]
    assert pooled["precision_mean"] == pytest.approx(np.mean(allp))
    assert pooled["iou"]["0.25"]["min"] == min(ra["per_scene"]["iou"]["0.25"] + rb["per_scene"]["iou"]["0.25"])


def test_evaluate_model_collects_the_chosen_figures(folders, model, tmp_path):
    record = tmp_path / "m.json"
    record.write_text(json.dumps({
        "best_epoch": 1, "split": {"train": ["x"] * 4, "val": ["y", "z"]}, "config": {"pred_threshold": 0.5},
        "history": [{"epoch": 0, "val_loss": 2.0, "val_iou": 0.1, "val_precision_top1pct": 0.2},
                    {"epoch": 1, "val_loss": 1.0, "val_iou": 0.3, "val_precision_top1pct": 0.4}],
    }))
    seen = []
    r = evaluate_model(model, weights="w.pt", test_scenes=[str(d) for d in folders], figures={1, 2}, runs=1,
                       record=record, progress=lambda kind, name, res, s: seen.append(kind))
    assert seen == ["validation", "folder", "folder", "pooled", "latency"]
    assert r["weights"] == "w.pt" and r["parameters"] == sum(p.numel() for p in model.parameters())
    assert set(r["figure1"]["folders"]) == {str(d) for d in folders} and r["figure1"]["pooled"]["scenes"] == 5
    assert set(r["figure2"]) == {"320x240", "640x480"} and r["figure2"]["640x480"]["min_ms"] > 0
    assert r["validation"]["best_epoch"] == 2 and r["validation"]["val_scenes"] == 2
    assert r["validation"]["val_iou"] == 0.3 and r["validation"]["iou_pred_threshold"] == 0.5
    assert "figure3" not in r
    r3 = evaluate_model(model, weights="w.pt", figures={3}, demo_dir=tmp_path / "nowhere")
    assert "figure3_skipped" in r3 and "figure1" not in r3
    json.dumps(r)  # JSON-ready


def test_latency_has_both_sizes(model):
    r = latency(model, runs=2)
    assert set(r) == {"320x240", "640x480"}
    assert all(0 < v["min_ms"] <= v["median_ms"] for v in r.values())


def test_errors_name_the_setting(folders, model, tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no scenes"):
        heldout_figures(model, tmp_path / "empty")
    with pytest.raises(InputError, match="top_percent"):
        heldout_figures(model, folders[0], top_percent=0.0)
    with pytest.raises(InputError, match="pred_thresholds"):
        heldout_figures(model, folders[0], pred_thresholds=(1.5,))
    with pytest.raises(InputError, match="limit"):
        heldout_figures(model, folders[0], limit=0)
    with pytest.raises(InputError, match="figures"):
        evaluate_model(model, weights="w", test_scenes=[folders[0]], figures={4})
    with pytest.raises(InputError, match="test_scenes"):
        evaluate_model(model, weights="w", figures={1})
    with pytest.raises(InputError, match="runs"):
        latency(model, runs=0)
    with pytest.raises(InputError, match="record"):
        validation_figures(tmp_path / "missing.json")
    for text in ("[1, 2]", '"a record"', '{"best_epoch": 0, "history": [3]}'):  # valid JSON, not a record
        (tmp_path / "odd.json").write_text(text)
        with pytest.raises(InputError, match="not a readable training record"):
            validation_figures(tmp_path / "odd.json")
    with pytest.raises(InputError, match="demo_dir"):
        suction_fcn_check(model, tmp_path)


def test_suction_fcn_frame_top_pixels_lie_on_objects(fcn_dir):
    from multicup.affordance.network import load_default_model

    r = suction_fcn_check(load_default_model(), fcn_dir)
    assert r["image"] == "640x480" and r["valid_pixels"] > 0
    assert 0.0 < r["object_share_of_both_valid"] < 1.0
    for name in ("native_640x480", "subsampled_320x240", "suction_fcn_itself"):
        s = r[name]
        assert s["top_pixels"] == math.ceil(r["valid_pixels"] / 100)
        assert 0 <= s["fcn_ge_0.5_count"] <= s["top_pixels"]
    # the README's figure: the shipped network's top 1 % pixels lie on objects
    assert r["native_640x480"]["on_object_share"] >= 0.95
    assert r["suction_fcn_itself"]["fcn_ge_0.5_share"] == 1.0


def test_cli_evaluate_model(folders, model, tmp_path, capsys):
    from multicup.cli import main

    weights = save_model(model, tmp_path / "tiny.pt")
    out = tmp_path / "r" / "figures.json"
    rc = main(["evaluate-model", "--weights", str(weights), "--test-scenes", str(folders[0]), str(folders[1]),
               "--skip", "2,3", "--threads", "1", "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "[1] held-out scenes" in text and "[1] all these held-out scenes pooled (5 scenes)" in text
    assert "[2]" not in text and "[3]" not in text
    r = json.loads(out.read_text())
    assert r["threads"] == 1 and r["weights"] == str(weights.resolve())
    expect = heldout_figures(model, folders[0])
    assert r["figure1"]["folders"][str(folders[0])] == json.loads(json.dumps(expect))
    assert main(["evaluate-model", "--skip", "4", "--test-scenes", str(folders[0])]) == 2
    assert main(["evaluate-model", "--skip", "2,3"]) == 2  # no --test-scenes
    assert main(["evaluate-model", "--test-scenes", str(tmp_path), "--skip", "2,3", "--weights", str(weights)]) == 2
    err = capsys.readouterr().err
    assert "--skip" in err and "--test-scenes" in err and "no scenes" in err
