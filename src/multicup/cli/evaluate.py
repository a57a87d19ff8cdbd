"""``multicup evaluate``: the paper's Table 1 on affordance datasets (Suction FCN, SuctionNet, synthetic), or the
frames benchmark on real, labelled frames (``--dataset frames``)."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import numpy as np


def register(sub) -> None:
    p = sub.add_parser("evaluate", help="pose accuracy of planned grasps on affordance datasets (Table 1); --dataset frames: "
                       "where grasps land on real, labelled frames",
                       description=__doc__)
    p.add_argument("--dataset", nargs="+", required=True, choices=("suction-fcn", "suctionnet", "synthetic", "frames"),
                   help="dataset formats, each with a --path in the same order; frames: real, labelled frames "
                        "(docs/evaluation/frames.md), run on their own")
    p.add_argument("--path", nargs="+", required=True, help="one folder per --dataset")
    p.add_argument("--labels", nargs="+", default=None, metavar="DIR",
                   help="frames: one labels folder (instances, support, frames.yaml) per frames --path "
                        "(default: the frames folder itself)")
    p.add_argument("--gripper", nargs="+", default=["two-cup", "four-cup"], help="grippers (default: two-cup four-cup)")
    p.add_argument("--no-refine", action="store_true", help="only the paper-faithful planner (no refinement)")
    p.add_argument("--refine-search", action="store_true",
                   help="also evaluate the refinement with the lateral search (PlannerConfig.refine_search_m, off by default)")
    p.add_argument("--synthetic-affordance", default="model", choices=("model", "analytic"),
                   help="affordance of synthetic scenes (default: the shipped network)")
    p.add_argument("--weights", default=None,
                   help="network weights for --synthetic-affordance model (default: the shipped ones); a model "
                        "with the boundary head also gets the boundary precision / recall / F1")
    p.add_argument("--limit", type=int, default=None,
                   help="at most this many synthetic scenes; for suctionnet's nested layout "
                        "(scenes/scene_XXXX/<camera>/{depth,meta}/NNNN.*), at most this many frames per scene and camera")
    p.add_argument("--camera", nargs="+", default=None, metavar="NAME",
                   help="suctionnet's nested layout: only these camera folders (realsense, kinect; default: all)")
    p.add_argument("--noise-free", action="store_true",
                   help="also evaluate every synthetic folder in the paper's SG-U-Net++ condition: planned on the "
                        "noise-free depth (depth_clean), scored against the true surface (dataset synthetic-noise-free)")
    p.add_argument("--out", required=True, help="output folder for report.md, results.json, errors.png, overlays")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rich.progress import Progress

    if "frames" in args.dataset:
        return _run_frames(args)

    from multicup.errors import InputError
    from multicup.evaluation import sources
    from multicup.evaluation.report import write_report
    from multicup.evaluation.table1 import NOISE_FREE, evaluate
    from multicup.gripper import load_gripper
    from multicup.outputs import atomic_write_bytes, check_output_folder
    from multicup.view.pictures import plan_figure_png

    if len(args.dataset) != len(args.path):
        raise InputError(f"give one --path per --dataset: {len(args.dataset)} datasets, {len(args.path)} paths")
    if args.labels is not None:
        raise InputError("--labels is for --dataset frames")
    grippers = [load_gripper(g) for g in args.gripper]
    if args.noise_free and "synthetic" not in args.dataset:
        raise InputError("--noise-free is for synthetic scenes: add --dataset synthetic")
    if args.weights and args.synthetic_affordance != "model":
        raise InputError("--weights is for --synthetic-affordance model")
    if args.no_refine and args.refine_search:
        raise InputError("--refine-search needs the refinement: drop --no-refine")
    if args.limit is not None and args.limit < 1:
        raise InputError(f"--limit must be >= 1, got {args.limit}")
    modes = ["paper"] if args.no_refine else ["paper", "refined"] + (["search"] if args.refine_search else [])
    out = check_output_folder(args.out, ("report.md", "results.json", "errors.png"))
    loaded = []
    synthetic_maps = None
    boundary_matches = None
    if "synthetic" in args.dataset:
        from multicup.affordance.metrics import boundary_matches  # noqa: F811
    for ds, path in zip(args.dataset, args.path, strict=True):
        skipped: list[dict] = []
        if ds == "suction-fcn":
            frames = sources.suction_fcn_frames(path, skipped)
        elif ds == "suctionnet":
            frames = sources.suctionnet_frames(path, skipped, limit_per_scene=args.limit,
                                               cameras=tuple(args.camera) if args.camera else None)
        else:
            src = args.synthetic_affordance
            what = f"the network {Path(args.weights).name}" if args.weights and src == "model" else f"the {src} backend"
            note = f"synthetic: our generator's scenes, affordance from {what}, workspace = the bin and its contents (segmentation >= 0)"
            maps = synthetic_maps or (synthetic_maps := _SyntheticMaps(src, args.weights))
            for name, noise_free in [(ds, False)] + ([(NOISE_FREE, True)] if args.noise_free else []):
                frames = sources.synthetic_frames(
                    path, maps.affordance, limit=args.limit, noise_free=noise_free, boundary_fn=maps.boundary,
                    note=note + (", planned on the noise-free depth_clean (the paper's condition)" if noise_free else ""))
                if not frames:
                    raise InputError(f"no evaluable {ds} frame in {path}")
                loaded.append((name, frames, skipped))
            continue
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
                           progress=lambda: bar.advance(task), boundary_matches=boundary_matches)
            res.skipped.extend(skipped)
            results.append(res)
    write_report(out, results, [g.name for g in grippers], modes, _command(), overlays)
    print(f"wrote {out / 'report.md'}, results.json, errors.png and {len(overlays)} overlays")
    return 0


def _command() -> str:
    """The command line as run (for the report)."""
    if "evaluate" not in sys.argv:
        return "multicup evaluate ..."
    return "multicup evaluate " + " ".join(shlex.quote(a) for a in sys.argv[sys.argv.index("evaluate") + 1:])


def _run_frames(args: argparse.Namespace) -> int:
    """``--dataset frames``: the frames benchmark (:mod:`multicup.evaluation.frames`)."""
    from rich.progress import Progress

    from multicup.datasets.frames import read_frames
    from multicup.errors import InputError
    from multicup.evaluation.frames import evaluate_frames
    from multicup.evaluation.frames_report import overlay_png, write_frames_report
    from multicup.gripper import load_gripper
    from multicup.outputs import check_output_folder

    if set(args.dataset) != {"frames"}:
        others = " ".join(sorted(set(args.dataset) - {"frames"}))
        raise InputError(f"--dataset frames runs on its own: run it and {others} as separate calls")
    if len(args.dataset) != len(args.path):
        raise InputError(f"give one --path per --dataset: {len(args.dataset)} datasets, {len(args.path)} paths")
    labels = args.labels if args.labels is not None else args.path
    if len(labels) != len(args.path):
        raise InputError(f"give one --labels per frames --path: {len(args.path)} paths, {len(labels)} --labels")
    for flag, on in (("--no-refine", args.no_refine), ("--refine-search", args.refine_search),
                     ("--noise-free", args.noise_free), ("--camera", args.camera is not None),
                     ("--synthetic-affordance analytic", args.synthetic_affordance != "model")):
        if on:
            raise InputError(f"{flag} is not for --dataset frames (the default planner on both backends)")
    if args.limit is not None and args.limit < 1:
        raise InputError(f"--limit must be >= 1, got {args.limit}")
    grippers = [load_gripper(g) for g in args.gripper]
    out = check_output_folder(args.out, ("report.md", "results.json"), folders=("overlays",))
    frames = [f for path, lab in zip(args.path, labels, strict=True) for f in read_frames(path, lab)]
    names = [f.name for f in frames]
    if len(set(names)) != len(names):
        raise InputError(f"frame {next(n for n in names if names.count(n) > 1)} appears in two --path folders")
    frames = frames[: args.limit]
    overlays: dict[str, bytes] = {}

    def keep_overlay(fr, g, backend, p, aff):
        if backend == "model":
            overlays[f"overlays/{fr.name}_{g.name}.png"] = overlay_png(fr, p, g.cup_radius_m,
                                                                       title=f"{fr.name}, {g.name}, {backend}: {p.mode}")

    with Progress(transient=True) as bar:
        task = bar.add_task("frames", total=len(frames))
        result = evaluate_frames(frames, grippers, weights=args.weights, on_plan=keep_overlay,
                                 progress=lambda name: bar.update(task, advance=1, description=name))
    write_frames_report(out, result, overlays, _command())
    print(f"wrote {out / 'report.md'}, results.json and {len(overlays)} overlays ({len(frames)} frames)")
    return 0


class _SyntheticMaps:
    """The affordance and boundary maps of synthetic scenes from one source, the network loaded once.

    ``affordance(depth, K, T)`` is what :func:`multicup.affordance.source.compute_affordance` gives for
    the source; ``boundary(depth, K, T)`` the network's boundary map of the same depth (None for the
    analytic backend and for models without the boundary head), from the same inference: the maps of
    the last depth image are kept.
    """

    def __init__(self, source: str, weights: str | None = None) -> None:
        self.source = source
        self.weights = weights
        self._net = None
        self._last: tuple = (None, None, None)

    def _maps(self, depth, K, T):
        if self._last[0] is not depth:
            if self.source == "model":
                from multicup.affordance.network import load_default_model, load_model, predict

                self._net = self._net or (load_model(self.weights) if self.weights else load_default_model())
                m = predict(self._net, depth, K)
                # at the input's resolution, as the Table 1 figures were measured (multicup plan runs the
                # network at NETWORK_PIXEL_M: docs/benchmarks.md)
                self._last = (depth, np.asarray(m.affordance, np.float32), getattr(m, "boundary", None))
            else:
                from multicup.affordance.source import compute_affordance

                self._last = (depth, compute_affordance(self.source, depth, K, T)[0], None)
        return self._last

    def affordance(self, depth, K, T=None):
        """(H, W) float32 affordance of ``depth``."""
        return self._maps(depth, K, T)[1]

    def boundary(self, depth, K, T=None):
        """(H, W) float32 boundary probability of ``depth``, or None."""
        return self._maps(depth, K, T)[2]
