"""``multicup evaluate``: the paper's Table 1 on affordance datasets (Suction FCN, SuctionNet, synthetic)."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("evaluate", help="pose accuracy of planned grasps on affordance datasets (Table 1)",
                       description=__doc__)
    p.add_argument("--dataset", nargs="+", required=True, choices=("suction-fcn", "suctionnet", "synthetic"),
                   help="dataset formats, each with a --path in the same order")
    p.add_argument("--path", nargs="+", required=True, help="one folder per --dataset")
    p.add_argument("--gripper", nargs="+", default=["two-cup", "four-cup"], help="grippers (default: two-cup four-cup)")
    p.add_argument("--no-refine", action="store_true", help="only the paper-faithful planner (no refinement)")
    p.add_argument("--refine-search", action="store_true",
                   help="also evaluate the refinement with the lateral search (PlannerConfig.refine_search_m, off by default)")
    p.add_argument("--synthetic-affordance", default="model", choices=("model", "analytic"),
                   help="affordance of synthetic scenes (default: the shipped network)")
    p.add_argument("--limit", type=int, default=None, help="at most this many synthetic scenes")
    p.add_argument("--out", required=True, help="output folder for report.md, results.json, errors.png, overlays")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rich.progress import Progress

    from multicup.errors import InputError
    from multicup.evaluation import sources
    from multicup.evaluation.report import write_report
    from multicup.evaluation.table1 import evaluate
    from multicup.gripper import load_gripper
    from multicup.outputs import atomic_write_bytes
    from multicup.viz import plan_figure_png

    if len(args.dataset) != len(args.path):
        raise InputError(f"give one --path per --dataset: {len(args.dataset)} datasets, {len(args.path)} paths")
    grippers = [load_gripper(g) for g in args.gripper]
    if args.no_refine and args.refine_search:
        raise InputError("--refine-search needs the refinement: drop --no-refine")
    modes = ["paper"] if args.no_refine else ["paper", "refined"] + (["search"] if args.refine_search else [])
    out = Path(args.out)
    loaded = []
    for ds, path in zip(args.dataset, args.path, strict=True):
        skipped: list[dict] = []
        if ds == "suction-fcn":
            frames = sources.suction_fcn_frames(path, skipped)
        elif ds == "suctionnet":
            frames = sources.suctionnet_frames(path, skipped)
        else:
            from multicup.affordance.source import compute_affordance

            src = args.synthetic_affordance
            frames = sources.synthetic_frames(path, lambda d, K, T, src=src: compute_affordance(src, d, K, T)[0],
                                              note=f"synthetic: our generator's scenes, affordance from the {src} backend, workspace = the bin and its contents (segmentation >= 0)",
                                              limit=args.limit)
        if not frames:
            raise InputError(f"no evaluable {ds} frame in {path}")
        loaded.append((ds, frames, skipped))
    overlays: dict[str, str] = {}
    results = []
    total = sum(len(f) for _, f, _ in loaded) * len(grippers) * len(modes)

    def keep_overlay(ds, fr, g, mode, p):
        if len(overlays) >= 12 or mode != ("paper" if args.no_refine else "refined"):
            return
        name = f"overlays/{ds}_{fr.name}_{g.name}.png"
        atomic_write_bytes(out / name, plan_figure_png(p, fr.affordance, fr.observation.intrinsics, fr.background,
                                                       title=f"{ds} {fr.name}, {g.name}, {mode}"))
        overlays[f"{ds} {fr.name} {g.name}"] = name

    with Progress(transient=True) as bar:
        task = bar.add_task("evaluating", total=total)
        for ds, frames, skipped in loaded:
            res = evaluate(ds, frames, grippers, modes,
                           on_plan=lambda fr, g, mode, p, ds=ds: keep_overlay(ds, fr, g, mode, p),
                           progress=lambda: bar.advance(task))
            res.skipped.extend(skipped)
            results.append(res)
    command = "multicup evaluate " + " ".join(shlex.quote(a) for a in sys.argv[sys.argv.index("evaluate") + 1:]) if "evaluate" in sys.argv else "multicup evaluate ..."
    write_report(out, results, [g.name for g in grippers], modes, command, overlays)
    print(f"wrote {out / 'report.md'}, results.json, errors.png and {len(overlays)} overlays")
    return 0
