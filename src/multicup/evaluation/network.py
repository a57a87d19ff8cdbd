"""The network's headline figures: held-out scenes, inference latency and the real Suction FCN frame.

What ``multicup evaluate-model`` measures (``docs/model.md``, "Measured figures"):

1. **Held-out synthetic scenes** against their analytic labels (:func:`heldout_figures`): the precision
   of the top ``top_percent`` % pixels and the IoU of the affordable mask at each predicted threshold,
   per scene and summarised, with the metric of the training's validation
   (:func:`multicup.affordance.metrics.affordance_scores`). Several folders are summarised each and
   pooled (:func:`pool_figures`). A model with the boundary head also gets the boundary precision /
   recall / F1 at 2 px tolerance against the segmentation's boundary labels
   (:func:`multicup.affordance.metrics.boundary_matches`, counts pooled over the scenes), over every pixel
   of the image and over the pixels with valid depth.
2. **Latency** of :func:`multicup.affordance.network.predict` at 320x240 and 640x480 on a random depth
   image, the median and minimum of ``runs`` timed runs after a warm-up (:func:`latency`), with the
   torch threads the caller set.
3. **The real Suction FCN demo frame** (SR300, 640x480; :func:`suction_fcn_check`): the share of the
   top ``top_percent`` % pixels of the network's map (depth only; no mask, no background) that lie on
   objects, i.e. where the frame's depth differs from the empty-tote background by more than 2 cm
   (among the top pixels where both depths are valid), and how many of them the Suction FCN output
   (``test-results.h5``, channel 1, upsampled) rates >= 0.5. The model runs at the native 640x480
   and on the frame subsampled by 2 (320x240, the pixel footprint of the training scenes; the map is
   upsampled bilinearly back).

:func:`evaluate_model` runs the chosen figures and returns one JSON-ready dict; every number in it is
measured by the call, except ``validation``, read from a training record.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Collection, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from multicup.affordance.metrics import affordance_scores, boundary_matches, boundary_prf
from multicup.affordance.network import UNetPlusPlus, predict
from multicup.affordance.params import AnalyticParams
from multicup.datasets.files import read_intrinsics
from multicup.datasets.synthetic import list_scenes, load_scene
from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.training.labels import scene_boundary, scene_labels

__all__ = [
    "FIGURES",
    "boundary_figures",
    "evaluate_model",
    "heldout_figures",
    "latency",
    "pool_figures",
    "summarise_network",
    "suction_fcn_check",
    "validation_figures",
]

#: The figures :func:`evaluate_model` can measure: 1 held-out scenes, 2 latency, 3 the Suction FCN frame.
FIGURES = (1, 2, 3)

#: Metres between the frame's depth and the empty tote's beyond which a pixel is on an object.
OBJECT_DEPTH_GAP_M = 0.02


def summarise_network(precision: Sequence[float | None], iou: dict[float, Sequence[float]]) -> dict[str, Any]:
    """Mean, median and minimum of per-scene figures.

    Parameters
    ----------
    precision : per-scene top-k % precision; None where a scene had no valid pixel (left out)
    iou : per-scene IoU lists keyed by predicted threshold

    Returns
    -------
    dict with ``precision_mean``, ``precision_median``, ``precision_min`` and ``iou``
    (``{str(threshold): {"mean", "median", "min"}}``)
    """
    prec = [p for p in precision if p is not None]
    if not prec:
        raise InputError("precision: no scene with a valid pixel to rank")
    return {
        "precision_mean": float(np.mean(prec)),
        "precision_median": float(np.median(prec)),
        "precision_min": float(np.min(prec)),
        "iou": {str(t): {"mean": float(np.mean(v)), "median": float(np.median(v)), "min": float(np.min(v))} for t, v in iou.items()},
    }


def boundary_figures(per_scene: Sequence[dict[str, int]]) -> dict[str, Any]:
    """Boundary figures of scenes from their :func:`~multicup.affordance.metrics.boundary_matches` counts.

    Returns
    -------
    dict with ``precision``, ``recall``, ``f1`` (of the counts pooled over the scenes, see
    :func:`~multicup.affordance.metrics.boundary_prf`), ``f1_mean`` / ``f1_min`` (per scene) and the
    pooled ``counts``
    """
    pooled = {k: int(sum(c[k] for c in per_scene)) for k in ("pred", "pred_matched", "true", "true_matched")}
    precision, recall, f1 = boundary_prf(pooled)
    per_f1 = [boundary_prf(c)[2] for c in per_scene]
    return {"precision": precision, "recall": recall, "f1": f1, "f1_mean": float(np.mean(per_f1)),
            "f1_min": float(np.min(per_f1)), "counts": pooled}


def _check_settings(top_percent: float, pred_thresholds: Sequence[float]) -> None:
    if not 0.0 < top_percent <= 100.0:
        raise InputError(f"top_percent must be in (0, 100], got {top_percent}")
    if not pred_thresholds:
        raise InputError("pred_thresholds must hold at least one threshold")
    for t in pred_thresholds:
        if not 0.0 <= t < 1.0:
            raise InputError(f"pred_thresholds must lie in [0, 1), got {t}")


def heldout_figures(
    model: UNetPlusPlus,
    scene_dir: str | os.PathLike,
    *,
    top_percent: float = 1.0,
    pred_thresholds: Sequence[float] = (0.5, 0.25),
    limit: int | None = None,
    params: AnalyticParams = AnalyticParams(),
) -> dict[str, Any]:
    """Top-k % precision and mask IoU of the network on each scene of a held-out folder.

    Parameters
    ----------
    model : UNetPlusPlus
    scene_dir : folder of synthetic scenes (``scene_XXXXX.npz`` + ``.json``); their analytic labels are
        cached beside them (:func:`multicup.training.labels.scene_labels`)
    top_percent : float, % of the valid pixels ranked for the precision
    pred_thresholds : predicted affordance > T = affordable, one IoU per T
    limit : int, optional, use only the first ``limit`` scenes
    params : AnalyticParams of the labels

    Returns
    -------
    dict
        :func:`summarise_network`'s figures, ``scenes`` (count) and ``per_scene`` (``precision``: list of float
        or None, aligned with the scenes; ``iou``: ``{str(threshold): list of float}``), so that folders
        can be pooled. With a boundary head also ``boundary`` / ``boundary_valid``
        (:func:`boundary_figures` over every pixel / the valid-depth pixels) and
        ``per_scene["boundary"]`` / ``per_scene["boundary_valid"]`` (the counts of each scene).

    Raises
    ------
    InputError
        If the folder has no complete scene, or a setting is out of range.
    """
    _check_settings(top_percent, pred_thresholds)
    if limit is not None and limit < 1:
        raise InputError(f"limit must be >= 1, got {limit}")
    paths = list_scenes(scene_dir)
    if limit:
        paths = paths[:limit]
    if not paths:
        raise InputError(f"no scenes (scene_XXXXX.npz + .json) in {str(scene_dir)!r}")
    prec: list[float | None] = []
    iou: dict[float, list[float]] = {t: [] for t in pred_thresholds}
    counts: list[dict[str, int]] = []
    counts_valid: list[dict[str, int]] = []
    for p in paths:
        scene = load_scene(p)
        q, a = scene_labels(p, params, scene=scene)
        H, W = scene.depth.shape
        maps = predict(model, scene.depth, Intrinsics.from_matrix(scene.intrinsics, W, H))
        valid = np.isfinite(scene.depth) & (scene.depth > 0)
        pr, ious = affordance_scores(maps.affordance, q * a, valid, top_percent=top_percent, pred_thresholds=pred_thresholds)
        prec.append(float(pr) if np.isfinite(pr) else None)  # None: no valid pixel to rank
        for t, v in zip(pred_thresholds, ious, strict=True):
            iou[t].append(v)
        if maps.boundary is not None:
            label = scene_boundary(p, params, scene=scene)
            counts.append(boundary_matches(maps.boundary, label))
            counts_valid.append(boundary_matches(maps.boundary, label, valid=valid))
    per_scene: dict[str, Any] = {"precision": prec, "iou": {str(t): v for t, v in iou.items()}}
    out = summarise_network(prec, iou) | {"scenes": len(paths), "per_scene": per_scene}
    if counts:
        per_scene["boundary"], per_scene["boundary_valid"] = counts, counts_valid
        out["boundary"], out["boundary_valid"] = boundary_figures(counts), boundary_figures(counts_valid)
    return out


def pool_figures(folders: Sequence[dict[str, Any]], pred_thresholds: Sequence[float]) -> dict[str, Any]:
    """:func:`summarise_network` over the scenes of several :func:`heldout_figures` results, with ``scenes``."""
    prec: list[float | None] = []
    iou: dict[float, list[float]] = {t: [] for t in pred_thresholds}
    for r in folders:
        prec += r["per_scene"]["precision"]
        for t in pred_thresholds:
            iou[t] += r["per_scene"]["iou"][str(t)]
    out = summarise_network(prec, iou) | {"scenes": len(iou[pred_thresholds[0]])}
    if all("boundary" in r["per_scene"] for r in folders):
        for key in ("boundary", "boundary_valid"):
            out[key] = boundary_figures([c for r in folders for c in r["per_scene"][key]])
    return out


def latency(model: UNetPlusPlus, *, runs: int = 21, seed: int = 0) -> dict[str, dict[str, float]]:
    """Wall-clock time of :func:`~multicup.affordance.network.predict` at 320x240 and 640x480.

    A seeded random depth image (0.4-0.6 m, a 615 px focal length at 640 wide, scaled), one warm-up run,
    then ``runs`` timed runs with the torch threads as set by the caller.

    Returns
    -------
    ``{"320x240": {"median_ms", "min_ms"}, "640x480": {...}}``, milliseconds
    """
    if runs < 1:
        raise InputError(f"runs must be >= 1, got {runs}")
    out = {}
    for h, w in [(240, 320), (480, 640)]:
        d = np.random.default_rng(seed).uniform(0.4, 0.6, (h, w)).astype(np.float32)
        K = Intrinsics(615.0 * w / 640, 615.0 * w / 640, w / 2, h / 2, w, h)
        predict(model, d, K)
        ts = []
        for _ in range(runs):
            t0 = time.perf_counter()
            predict(model, d, K)
            ts.append(time.perf_counter() - t0)
        out[f"{w}x{h}"] = {"median_ms": float(np.median(ts) * 1e3), "min_ms": float(np.min(ts) * 1e3)}
    return out


def _upsample(a: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Bilinear resize of a (h, w) map to ``shape`` (H, W) with PIL; float32."""
    from PIL import Image

    return np.asarray(Image.fromarray(a.astype(np.float32)).resize((shape[1], shape[0]), Image.BILINEAR), dtype=np.float32)


def suction_fcn_check(model: UNetPlusPlus, demo_dir: str | os.PathLike, *, top_percent: float = 1.0) -> dict[str, Any]:
    """Where the network's top pixels fall on the real Suction FCN demo frame (figure 3).

    Parameters
    ----------
    model : UNetPlusPlus
    demo_dir : the ``suction_fcn_demo`` folder (``test-image.depth.png``, ``test-background.depth.png``
        (16-bit, 0.1 mm), ``test-camera-intrinsics.txt``, ``test-results.h5``)
    top_percent : float, % of the valid pixels taken as the top pixels

    Returns
    -------
    dict
        ``image``, ``valid_pixels``, ``both_valid_pixels``, ``object_share_of_both_valid`` and, for
        ``native_640x480``, ``subsampled_320x240`` and ``suction_fcn_itself`` (the reference), the
        ``top_pixels``, ``top_with_both_valid``, ``on_object_share``, ``fcn_ge_0.5_share``,
        ``fcn_ge_0.5_count`` and ``min_top_affordance``.
    """
    import h5py
    from PIL import Image

    demo = Path(demo_dir)
    if not (demo / "test-image.depth.png").is_file():
        raise InputError(f"demo_dir: the Suction FCN demo frame is not in {str(demo)!r}")
    if not 0.0 < top_percent <= 100.0:
        raise InputError(f"top_percent must be in (0, 100], got {top_percent}")
    depth = np.asarray(Image.open(demo / "test-image.depth.png"), dtype=np.float32) / 10000.0
    bg = np.asarray(Image.open(demo / "test-background.depth.png"), dtype=np.float32) / 10000.0
    with h5py.File(demo / "test-results.h5", "r") as f:
        fcn = np.asarray(f["results"][0, 1], dtype=np.float32)
    fcn = _upsample(fcn, depth.shape)
    valid = depth > 0
    both = valid & (bg > 0)
    on_object = both & (np.abs(depth - bg) > OBJECT_DEPTH_GAP_M)
    res: dict[str, Any] = {
        "image": f"{depth.shape[1]}x{depth.shape[0]}",
        "valid_pixels": int(valid.sum()),
        "both_valid_pixels": int(both.sum()),
        "object_share_of_both_valid": float(on_object.sum() / both.sum()),
    }

    def score(aff: np.ndarray) -> dict[str, Any]:
        v = np.flatnonzero(valid)
        k = max(1, math.ceil(v.size * top_percent / 100.0))
        top = v[np.argsort(-aff.ravel()[v], kind="stable")[:k]]
        tb = top[both.ravel()[top]]
        return {
            "top_pixels": int(k),
            "top_with_both_valid": int(tb.size),
            "on_object_share": float(on_object.ravel()[tb].mean()) if tb.size else float("nan"),
            "fcn_ge_0.5_share": float((fcn.ravel()[top] >= 0.5).mean()),
            "fcn_ge_0.5_count": int((fcn.ravel()[top] >= 0.5).sum()),
            "min_top_affordance": float(aff.ravel()[top].min()),
        }

    K = read_intrinsics(demo / "test-camera-intrinsics.txt", depth.shape[1], depth.shape[0])
    native = predict(model, depth, K).affordance
    res["native_640x480"] = score(native)
    half_depth = depth[::2, ::2].copy()
    half = _upsample(predict(model, half_depth, K.scaled(*half_depth.shape)).affordance, depth.shape) * valid
    res["subsampled_320x240"] = score(half)
    res["suction_fcn_itself"] = score(fcn * valid)
    return res


def validation_figures(record_path: str | os.PathLike) -> dict[str, Any] | None:
    """The best epoch's validation figures from a training record (``OUT.json`` of ``multicup train``).

    Returns
    -------
    dict or None
        ``best_epoch`` (1-based), ``val_scenes`` and the epoch's history entry (``val_loss``,
        ``val_precision_top...pct``, ``val_iou``, ...), plus ``iou_pred_threshold`` (the record's IoU
        threshold; 0.25 for records older than the setting); None if the record has no best epoch.
    """
    path = Path(record_path)
    try:
        rec = json.loads(path.read_text())
        best = rec.get("best_epoch")
        h = next((e for e in rec["history"] if e["epoch"] == best), None)
        if h is None:
            return None
        return {
            "best_epoch": best + 1,
            "val_scenes": len(rec["split"]["val"]),
            **h,
            "iou_pred_threshold": rec["config"].get("pred_threshold", 0.25),
        }
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:  # (a JSON list, a string, ...)
        raise InputError(f"record {str(path)!r} is not a readable training record ({type(exc).__name__}: {exc})") from None


def evaluate_model(
    model: UNetPlusPlus,
    *,
    weights: str,
    test_scenes: Sequence[str | os.PathLike] = (),
    figures: Collection[int] = FIGURES,
    limit: int | None = None,
    record: str | os.PathLike | None = None,
    demo_dir: str | os.PathLike | None = None,
    runs: int = 21,
    top_percent: float = 1.0,
    pred_thresholds: Sequence[float] = (0.5, 0.25),
    progress: Callable[[str, str, dict[str, Any], float], None] | None = None,
) -> dict[str, Any]:
    """Measure the chosen figures of a model; a JSON-ready dict.

    Parameters
    ----------
    model : UNetPlusPlus
    weights : str, where the weights came from (recorded as given)
    test_scenes : held-out scene folders (figure 1; needed when 1 is in ``figures``)
    figures : subset of :data:`FIGURES`
    limit : int, optional, first scenes of each folder only
    record : training record to read the validation figures from, optional
    demo_dir : the Suction FCN demo folder (figure 3); without it, or when the frame is not there,
        figure 3 is left out and ``figure3_skipped`` says why
    runs : timed runs per size (figure 2)
    top_percent, pred_thresholds : the metric settings (the first threshold is the headline one)
    progress : callable(kind, name, result, seconds), optional
        Called after each piece: ``("validation", path, ...)``, ``("folder", path, ...)``,
        ``("pooled", "", ...)``, ``("latency", "", ...)``, ``("suction_fcn", demo_dir, ...)``.

    Returns
    -------
    dict
        ``weights``, ``parameters``, ``torch``, ``threads`` and, as chosen, ``validation``, ``figure1``
        (``folders``: ``{folder: heldout_figures(...)}``, ``pooled`` with several folders), ``figure2``
        (:func:`latency`) and ``figure3`` (:func:`suction_fcn_check`).
    """
    import torch

    figures = set(figures)
    if not figures <= set(FIGURES):
        raise InputError(f"figures must be a subset of {FIGURES}, got {sorted(figures)}")
    _check_settings(top_percent, pred_thresholds)
    if 1 in figures and not test_scenes:
        raise InputError("test_scenes: give at least one held-out scene folder (or leave out figure 1)")
    if runs < 1:
        raise InputError(f"runs must be >= 1, got {runs}")

    def report(kind: str, name: str, result: dict[str, Any], t0: float) -> None:
        if progress:
            progress(kind, name, result, time.perf_counter() - t0)

    results: dict[str, Any] = {
        "weights": weights,
        "parameters": sum(p.numel() for p in model.parameters()),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
    }
    if record is not None:
        t0 = time.perf_counter()
        val = validation_figures(record)
        if val is not None:
            results["validation"] = val
            report("validation", str(record), val, t0)
    if 1 in figures:
        results["figure1"] = {"folders": {}}
        done = []
        for folder in test_scenes:
            t0 = time.perf_counter()
            r1 = heldout_figures(model, folder, top_percent=top_percent, pred_thresholds=pred_thresholds, limit=limit)
            results["figure1"]["folders"][str(folder)] = r1
            done.append(r1)
            report("folder", str(folder), r1, t0)
        if len(test_scenes) > 1:
            t0 = time.perf_counter()
            pooled = pool_figures(done, pred_thresholds)
            results["figure1"]["pooled"] = pooled
            report("pooled", "", pooled, t0)
    if 2 in figures:
        t0 = time.perf_counter()
        results["figure2"] = latency(model, runs=runs)
        report("latency", "", results["figure2"], t0)
    if 3 in figures:
        if demo_dir is None or not (Path(demo_dir) / "test-image.depth.png").is_file():
            results["figure3_skipped"] = f"the Suction FCN demo frame is not at {demo_dir}"
        else:
            t0 = time.perf_counter()
            results["figure3"] = suction_fcn_check(model, demo_dir, top_percent=top_percent)
            report("suction_fcn", str(demo_dir), results["figure3"], t0)
    return results
