#!/usr/bin/env python
"""Measure the SG-U-Net++ figures of docs/model.md ("Measured figures").

1. Held-out synthetic scenes vs the analytic labels: precision of the top 1 % pixels and IoU of the
   affordable mask (the metrics of ``multicup.affordance.training``) at each ``--pred-threshold``; the
   validation figures read from ``--record`` are at the threshold that record names.
2. Inference latency of ``predict`` at 320x240 and 640x480 with ``torch.set_num_threads(THREADS)``.
3. The real Suction FCN demo frame (SR300, 640x480): share of the top 1 % pixels of our affordance map
   (depth only; no mask, no background) that lie on objects, i.e. where the frame's depth differs from
   the empty-tote background by more than 2 cm (among the top pixels where both depths are valid), and
   how many of them the Suction FCN output (test-results.h5, channel 1, upsampled) rates >= 0.5.
   The model is run at the native 640x480 and on the frame subsampled by 2 (320x240, the pixel
   footprint of the training scenes; the map is upsampled bilinearly back to 640x480).

Usage (from the repository root)::

    .venv/bin/python scripts/evaluate_model.py [--weights FILE] [--test-scenes out/scenes_test]
        [--record FILE.json] [--shared-data ../shared/data] [--threads 2] [--runs 21]

Every number printed is measured by this run (except the validation figures, read from --record).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def _load(weights: str | None):
    from multicup.affordance.network import default_model_path, load_default_model, load_model

    if weights:
        return load_model(weights), str(Path(weights).resolve())
    return load_default_model(), str(default_model_path())


def figure1(model, scene_dir: Path, top_percent: float, pred_thresholds: list[float], limit: int | None) -> dict:
    """Top-1 % precision and IoU at each of ``pred_thresholds`` on each scene of ``scene_dir`` (labels
    cached beside the scenes). The per-scene values are kept (``per_scene``) so that folders can be pooled."""
    from multicup.affordance.analytic import AnalyticParams
    from multicup.affordance.network import predict
    from multicup.affordance.training import mask_iou, scene_labels, top_percent_precision
    from multicup.datasets.synthetic import list_scenes, load_scene
    from multicup.geometry.camera import Intrinsics

    paths = list_scenes(scene_dir)
    if limit:
        paths = paths[:limit]
    if not paths:
        raise SystemExit(f"no scenes in {scene_dir}")
    params = AnalyticParams()
    prec: list[float | None] = []
    iou: dict[float, list[float]] = {t: [] for t in pred_thresholds}
    for p in paths:
        scene = load_scene(p)
        q, a = scene_labels(p, params, scene=scene)
        H, W = scene.depth.shape
        maps = predict(model, scene.depth, Intrinsics.from_matrix(scene.intrinsics, W, H))
        valid = np.isfinite(scene.depth) & (scene.depth > 0)
        label_aff = q * a
        pr = top_percent_precision(maps.affordance, label_aff, percent=top_percent, valid=valid)
        prec.append(float(pr) if np.isfinite(pr) else None)  # None: no valid pixel to rank
        for t in pred_thresholds:
            iou[t].append(mask_iou(maps.affordance, label_aff, pred_threshold=t, valid=valid))
    return _summary(prec, iou) | {"scenes": len(paths), "per_scene": {"precision": prec, "iou": {str(t): v for t, v in iou.items()}}}


def _summary(prec: list[float | None], iou: dict[float, list[float]]) -> dict:
    prec = [p for p in prec if p is not None]
    return {
        "precision_mean": float(np.mean(prec)),
        "precision_median": float(np.median(prec)),
        "precision_min": float(np.min(prec)),
        "iou": {str(t): {"mean": float(np.mean(v)), "median": float(np.median(v)), "min": float(np.min(v))} for t, v in iou.items()},
    }


def _print_figure1(name: str, r: dict, top_percent: float, thresholds: list[float], seconds: float | None) -> None:
    t0 = thresholds[0]
    main_iou = r["iou"][str(t0)]
    ok = r["precision_mean"] >= 0.95 and main_iou["mean"] >= 0.8
    others = "".join(f"; IoU (pred > {t:g}) {r['iou'][str(t)]['mean']:.4f}" for t in thresholds[1:])
    took = "" if seconds is None else f" ({seconds:.0f} s)"
    print(
        f"[1] {name} ({r['scenes']} scenes): top-{top_percent:g}% precision "
        f"mean {r['precision_mean']:.4f} (median {r['precision_median']:.4f}, min {r['precision_min']:.4f}); "
        f"IoU (pred > {t0:g}) mean {main_iou['mean']:.4f} (median {main_iou['median']:.4f}, "
        f"min {main_iou['min']:.4f}){others} -> targets >= 0.95 / >= 0.8 {'met' if ok else 'NOT met'}{took}"
    )


def figure2(model, threads: int, runs: int) -> dict:
    import torch

    from multicup.affordance.network import predict
    from multicup.geometry.camera import Intrinsics

    torch.set_num_threads(threads)
    out = {}
    for h, w in [(240, 320), (480, 640)]:
        d = np.random.default_rng(0).uniform(0.4, 0.6, (h, w)).astype(np.float32)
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
    from PIL import Image

    return np.asarray(Image.fromarray(a.astype(np.float32)).resize((shape[1], shape[0]), Image.BILINEAR), dtype=np.float32)


def figure3(model, demo: Path, top_percent: float) -> dict:
    import h5py
    from PIL import Image

    from multicup.affordance.network import predict

    depth = np.asarray(Image.open(demo / "test-image.depth.png"), dtype=np.float32) / 10000.0
    bg = np.asarray(Image.open(demo / "test-background.depth.png"), dtype=np.float32) / 10000.0
    with h5py.File(demo / "test-results.h5", "r") as f:
        fcn = np.asarray(f["results"][0, 1], dtype=np.float32)
    fcn = _upsample(fcn, depth.shape)
    valid = depth > 0
    both = valid & (bg > 0)
    on_object = both & (np.abs(depth - bg) > 0.02)
    res = {
        "image": f"{depth.shape[1]}x{depth.shape[0]}",
        "valid_pixels": int(valid.sum()),
        "both_valid_pixels": int(both.sum()),
        "object_share_of_both_valid": float(on_object.sum() / both.sum()),
    }

    def score(aff: np.ndarray) -> dict:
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

    from multicup.datasets.files import read_intrinsics

    K = read_intrinsics(demo / "test-camera-intrinsics.txt", depth.shape[1], depth.shape[0])
    native = predict(model, depth, K).affordance
    res["native_640x480"] = score(native)
    half_depth = depth[::2, ::2].copy()
    half = _upsample(predict(model, half_depth, K.scaled(*half_depth.shape)).affordance, depth.shape) * valid
    res["subsampled_320x240"] = score(half)
    res["suction_fcn_itself"] = score(fcn * valid)
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", default=None, help="weights file (default: the bundled model)")
    ap.add_argument("--test-scenes", nargs="+", default=[str(REPO / "out" / "scenes_test")],
                    help="held-out scene folder(s); with several, each and all pooled (default: out/scenes_test)")
    ap.add_argument("--limit", type=int, default=None, help="use only the first N scenes of each test folder")
    ap.add_argument("--record", default=None, help="training record JSON: also print its best epoch's validation figures")
    ap.add_argument("--shared-data", default=str(REPO.parent / "shared" / "data"), help="shared data folder (default: ../shared/data)")
    ap.add_argument("--threads", type=int, default=2, help="torch threads for the benchmark (default: 2)")
    ap.add_argument("--runs", type=int, default=21, help="timed runs per size (default: 21)")
    ap.add_argument("--top-percent", type=float, default=1.0)
    ap.add_argument("--pred-threshold", type=float, nargs="+", default=[0.5, 0.25],
                    help="predicted affordance > T = affordable; the first decides the target, the others are "
                         "printed beside it (default: 0.5, the planner's affordance_threshold, and 0.25, the metric before stage 10)")
    ap.add_argument("--skip", default="", help="comma-separated figures to skip: 1,2,3")
    ap.add_argument("--json", default=None, help="also write the results as JSON here")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    model, where = _load(args.weights)
    n_params = sum(p.numel() for p in model.parameters())
    results: dict = {"weights": where, "parameters": n_params, "torch": torch.__version__, "threads": args.threads}
    print(f"weights: {where} ({n_params} parameters), torch {torch.__version__}, {args.threads} threads")

    if args.record:
        rec = json.loads(Path(args.record).read_text())
        best = rec.get("best_epoch")
        h = next((e for e in rec["history"] if e["epoch"] == best), None)
        if h:
            results["validation"] = {"best_epoch": best + 1, "val_scenes": len(rec["split"]["val"]), **h}
            pk = next(k for k in h if k.startswith("val_precision"))
            print(
                f"[validation split, from {args.record}] best epoch {best + 1}: {len(rec['split']['val'])} scenes, "
                f"val loss {h['val_loss']:.4f}, top-{args.top_percent:g}% precision {h[pk]:.4f}, "
                f"IoU (pred > {rec['config'].get('pred_threshold', 0.25):g}) {h['val_iou']:.4f}"
            )

    if "1" not in skip:
        pooled_prec: list[float | None] = []
        pooled_iou: dict[float, list[float]] = {t: [] for t in args.pred_threshold}
        results["figure1"] = {"folders": {}}
        for folder in args.test_scenes:
            t0 = time.perf_counter()
            r1 = figure1(model, Path(folder), args.top_percent, args.pred_threshold, args.limit)
            results["figure1"]["folders"][folder] = r1
            _print_figure1(f"held-out scenes {folder}", r1, args.top_percent, args.pred_threshold, time.perf_counter() - t0)
            pooled_prec += r1["per_scene"]["precision"]
            for t in args.pred_threshold:
                pooled_iou[t] += r1["per_scene"]["iou"][str(t)]
        if len(args.test_scenes) > 1:
            pooled = _summary(pooled_prec, pooled_iou) | {"scenes": len(pooled_iou[args.pred_threshold[0]])}
            results["figure1"]["pooled"] = pooled
            _print_figure1("all these held-out scenes pooled", pooled, args.top_percent, args.pred_threshold, None)

    if "2" not in skip:
        r2 = figure2(model, args.threads, args.runs)
        results["figure2"] = r2
        a, b = r2["320x240"], r2["640x480"]
        ok = a["median_ms"] <= 60 and b["median_ms"] <= 200
        print(
            f"[2] predict latency, {args.threads} threads, median of {args.runs} after a warm-up: 320x240 "
            f"{a['median_ms']:.1f} ms (min {a['min_ms']:.1f}), 640x480 {b['median_ms']:.1f} ms (min {b['min_ms']:.1f}) "
            f"-> targets <= 60 / <= 200 ms {'met' if ok else 'NOT met'}"
        )

    if "3" not in skip:
        demo = Path(args.shared_data) / "suction_fcn_demo"
        if not (demo / "test-image.depth.png").is_file():
            print(f"[3] skipped: the Suction FCN demo frame is not at {demo} (give --shared-data)")
        else:
            r3 = figure3(model, demo, args.top_percent)
            results["figure3"] = r3
            print(
                f"[3] Suction FCN demo frame {demo}: {r3['image']}, {r3['valid_pixels']} valid pixels; "
                f"{r3['object_share_of_both_valid']:.3f} of the pixels with both depths valid are objects (> 2 cm)"
            )
            for name in ("native_640x480", "subsampled_320x240", "suction_fcn_itself"):
                s = r3[name]
                label = {
                    "native_640x480": "ours, input 640x480",
                    "subsampled_320x240": "ours, input subsampled to 320x240",
                    "suction_fcn_itself": "Suction FCN output (reference)",
                }[name]
                print(
                    f"    {label}: top {s['top_pixels']} px, {s['top_with_both_valid']} with both depths valid, "
                    f"on objects {s['on_object_share']:.4f} (target >= 0.95: {'met' if s['on_object_share'] >= 0.95 else 'NOT met'}); "
                    f"Suction FCN >= 0.5 on {s['fcn_ge_0.5_count']} of them ({s['fcn_ge_0.5_share']:.4f})"
                )
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
