"""``multicup evaluate-model``: the network's headline figures (held-out scenes, latency, Suction FCN).

The measuring is :func:`multicup.evaluation.network.evaluate_model`; this module parses, sets the torch
threads, prints one line per figure and writes the JSON record.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from multicup.errors import ConfigError


def register(sub) -> None:
    """Add the ``evaluate-model`` sub-command to ``sub`` (an argparse subparsers action)."""
    p = sub.add_parser(
        "evaluate-model",
        help="the affordance network's figures: held-out precision / IoU, latency, the Suction FCN frame",
        description=(
            "Measure the SG-U-Net++ figures of docs/model.md: [1] top-k% precision and IoU of the affordable mask on "
            "held-out synthetic scenes against their analytic labels (cached beside the scenes), and for a model with "
            "the boundary head its boundary precision / recall / F1 at 2 px tolerance, [2] the latency of "
            "predict at 320x240 and 640x480, [3] where the top pixels fall on the real Suction FCN demo frame. Every "
            "number printed is measured by this run, except the validation figures read from --record."
        ),
    )
    p.add_argument("--weights", default=None, metavar="FILE", help="weights file (default: the bundled model)")
    p.add_argument("--test-scenes", nargs="+", default=[], metavar="DIR",
                   help="held-out scene folder(s) for [1]; with several, each and all pooled")
    p.add_argument("--limit", type=int, default=None, metavar="N", help="use only the first N scenes of each folder")
    p.add_argument("--record", default=None, metavar="FILE.json", help="training record: also print its best epoch's validation figures")
    p.add_argument("--shared-data", default="../shared/data", metavar="DIR",
                   help="folder holding suction_fcn_demo/ for [3] (default: ../shared/data)")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default: 2)")
    p.add_argument("--runs", type=int, default=21, metavar="N", help="timed runs per size for [2] (default: 21)")
    p.add_argument("--top-percent", type=float, default=1.0, metavar="P", help="%% of the valid pixels ranked (default: 1)")
    p.add_argument("--pred-threshold", type=float, nargs="+", default=[0.5, 0.25], metavar="T",
                   help="predicted affordance > T = affordable; the first decides the target, the others are printed beside "
                        "it (default: 0.5, the planner's affordance_threshold, and 0.25, the metric before stage 10)")
    p.add_argument("--skip", default="", metavar="LIST", help="comma-separated figures to skip: 1,2,3")
    p.add_argument("--out", default=None, metavar="FILE.json", help="also write the results as JSON here")
    p.set_defaults(func=run)


def _skip(text: str) -> set[int]:
    out = set()
    for s in (s.strip() for s in text.split(",")):
        if not s:
            continue
        if s not in ("1", "2", "3"):
            raise ConfigError(f"--skip takes figures 1, 2, 3 separated by commas, got {text!r}")
        out.add(int(s))
    return out


def run(args: argparse.Namespace) -> int:
    import torch

    from multicup.affordance.network import default_model_path, load_default_model, load_model
    from multicup.evaluation.network import FIGURES, evaluate_model
    from multicup.outputs import atomic_write_json, check_output_file

    if args.out is not None:
        check_output_file(args.out, (".json",))
    if args.threads < 1:
        raise ConfigError(f"--threads must be >= 1, got {args.threads}")
    figures = set(FIGURES) - _skip(args.skip)
    if 1 in figures and not args.test_scenes:
        raise ConfigError("--test-scenes: give at least one held-out scene folder (or --skip 1)")
    torch.set_num_threads(args.threads)
    if args.weights:
        model, where = load_model(args.weights), str(Path(args.weights).resolve())
    else:
        model, where = load_default_model(), str(default_model_path())
    n_params = sum(p.numel() for p in model.parameters())
    print(f"weights: {where} ({n_params} parameters), torch {torch.__version__}, {args.threads} threads")
    thresholds = list(args.pred_threshold)
    demo = Path(args.shared_data) / "suction_fcn_demo"

    def on_result(kind: str, name: str, r: dict[str, Any], seconds: float) -> None:
        if kind == "validation":
            pk = next(k for k in r if k.startswith("val_precision"))
            boundary = ""
            if "val_boundary_f1" in r:
                boundary = (f", boundary (2 px) precision {r['val_boundary_precision']:.4f} recall "
                            f"{r['val_boundary_recall']:.4f} F1 {r['val_boundary_f1']:.4f}")
            print(
                f"[validation split, from {name}] best epoch {r['best_epoch']}: {r['val_scenes']} scenes, "
                f"val loss {r['val_loss']:.4f}, top-{args.top_percent:g}% precision {r[pk]:.4f}, "
                f"IoU (pred > {r['iou_pred_threshold']:g}) {r['val_iou']:.4f}{boundary}"
            )
        elif kind == "folder":
            _print_heldout(f"held-out scenes {name}", r, args.top_percent, thresholds, seconds)
        elif kind == "pooled":
            _print_heldout("all these held-out scenes pooled", r, args.top_percent, thresholds, None)
        elif kind == "latency":
            a, b = r["320x240"], r["640x480"]
            ok = a["median_ms"] <= 60 and b["median_ms"] <= 200
            print(
                f"[2] predict latency, {args.threads} threads, median of {args.runs} after a warm-up: 320x240 "
                f"{a['median_ms']:.1f} ms (min {a['min_ms']:.1f}), 640x480 {b['median_ms']:.1f} ms (min {b['min_ms']:.1f}) "
                f"-> targets <= 60 / <= 200 ms {'met' if ok else 'NOT met'}"
            )
        elif kind == "suction_fcn":
            _print_suction_fcn(name, r)

    results = evaluate_model(
        model,
        weights=where,
        test_scenes=args.test_scenes,
        figures=figures,
        limit=args.limit,
        record=args.record,
        demo_dir=demo,
        runs=args.runs,
        top_percent=args.top_percent,
        pred_thresholds=thresholds,
        progress=on_result,
    )
    if "figure3_skipped" in results:
        print(f"[3] skipped: the Suction FCN demo frame is not at {demo} (give --shared-data)")
    if args.out:
        atomic_write_json(args.out, results)
        print(f"wrote {args.out}")
    return 0


def _print_heldout(name: str, r: dict, top_percent: float, thresholds: list[float], seconds: float | None) -> None:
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
    b, bv = r.get("boundary"), r.get("boundary_valid")
    if b is not None:
        print(
            f"    boundary head (2 px tolerance, pixels pooled over the scenes): precision {b['precision']:.4f}, "
            f"recall {b['recall']:.4f}, F1 {b['f1']:.4f} (per scene mean {b['f1_mean']:.4f}, min {b['f1_min']:.4f}) "
            f"-> target F1 >= 0.85 {'met' if b['f1'] >= 0.85 else 'NOT met'}; valid-depth pixels only: precision "
            f"{bv['precision']:.4f}, recall {bv['recall']:.4f}, F1 {bv['f1']:.4f}"
        )


_FCN_LABELS = {
    "native_640x480": "ours, input 640x480",
    "subsampled_320x240": "ours, input subsampled to 320x240",
    "suction_fcn_itself": "Suction FCN output (reference)",
}


def _print_suction_fcn(demo: str, r: dict) -> None:
    print(
        f"[3] Suction FCN demo frame {demo}: {r['image']}, {r['valid_pixels']} valid pixels; "
        f"{r['object_share_of_both_valid']:.3f} of the pixels with both depths valid are objects (> 2 cm)"
    )
    for name, label in _FCN_LABELS.items():
        s = r[name]
        print(
            f"    {label}: top {s['top_pixels']} px, {s['top_with_both_valid']} with both depths valid, "
            f"on objects {s['on_object_share']:.4f} (target >= 0.95: {'met' if s['on_object_share'] >= 0.95 else 'NOT met'}); "
            f"Suction FCN >= 0.5 on {s['fcn_ge_0.5_count']} of them ({s['fcn_ge_0.5_share']:.4f})"
        )
