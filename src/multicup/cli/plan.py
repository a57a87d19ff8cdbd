"""``multicup plan``: plan a grasp on one depth image and write ``plan.json`` and ``plan.png``."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from multicup.errors import InputError


def add_planner_options(p: argparse.ArgumentParser) -> None:
    """Options shared by the commands that run the planner."""
    from multicup.gripper import bundled_grippers

    p.add_argument("--gripper", default="two-cup",
                   help=f"bundled preset ({', '.join(bundled_grippers())}) or a gripper YAML file (default: two-cup)")
    p.add_argument("--backend", choices=("sparse", "dense"), default="sparse", help="convolution backend (default: sparse)")
    p.add_argument("--encoding", choices=("bitmask", "decimal"), default=None, help="cup-ID kernel encoding (default: bitmask; decimal with --paper)")
    p.add_argument("--device", default="cpu", help="torch device of the dense backend (default: cpu)")
    p.add_argument("--affordance-threshold", type=float, default=0.5, help="a pixel is affordable above this (default: 0.5)")
    p.add_argument("--boundary-threshold", type=float, default=None,
                   help="object regions are cut where the network's boundary map exceeds this (default: the planner's, 0.7; 1 = never)")
    p.add_argument("--no-seal-check", action="store_true",
                   help="neither the per-cup seal check nor the ranking by expected objects: the paper's checks and "
                        "maxObj-first ranking (--paper implies it)")
    p.add_argument("--paper", action="store_true", help="paper-faithful settings: decimal encoding, full gamma circle, paper ranking, no disabled-cup check")
    p.add_argument("--workspace", default=None, metavar="auto|none|x0,y0,z0,x1,y1,z1",
                   help="'auto' (default, 'none' with --mask or --background): find the support surface and a "
                        "container's walls and rim in the depth and plan only on what lies in the container or above "
                        "the support (never on them); 'none': plan everywhere; or a "
                        "box of the world frame (metres): points outside are not affordable and no active cup lies "
                        "outside (write --workspace=-0.2,... when it starts with a minus sign)")
    p.add_argument("--roi", default=None, metavar="u0,v0,u1,v1",
                   help="plan only inside this pixel region of the depth image (columns then rows, inclusive)")


def _numbers(text: str, n: int, what: str, kind=float) -> tuple:
    """``"a,b,c"`` -> n numbers of ``kind``; a one-line InputError naming the option otherwise."""
    parts = str(text).split(",")
    try:
        if len(parts) != n:
            raise ValueError
        vals = tuple(kind(x) for x in parts)
    except ValueError:
        raise InputError(f"{what} must be {n} comma-separated {'integers' if kind is int else 'numbers'}, got {text!r}") from None
    return vals


def planner_config(args: argparse.Namespace):
    """PlannerConfig from the shared options."""
    from multicup.config import PlannerConfig, make_config

    kw = dict(backend=args.backend, device=args.device, affordance_threshold=args.affordance_threshold)
    if args.encoding is not None:
        kw["encoding"] = args.encoding
    if args.boundary_threshold is not None:
        kw["boundary_threshold"] = args.boundary_threshold
    if getattr(args, "no_merge_across_gaps", False):
        kw["merge_across_gaps"] = False
    workspace = getattr(args, "workspace", None)
    if workspace is None and (getattr(args, "mask", None) or getattr(args, "background", None)):
        workspace = "none"  # the user's mask or empty-bin depth already says where the workspace is
    if workspace in ("auto", "none"):
        kw["auto_workspace"] = workspace == "auto"
    elif workspace is not None:
        kw["workspace_m"] = _numbers(workspace, 6, "--workspace")
    if getattr(args, "roi", None):
        kw["roi_px"] = _numbers(args.roi, 4, "--roi", int)
    cfg = PlannerConfig.paper(**kw) if args.paper else make_config(**kw)
    return cfg.without_seal_check() if getattr(args, "no_seal_check", False) else cfg


def register(sub) -> None:
    p = sub.add_parser(
        "plan",
        help="plan a multi-cup grasp on a depth image",
        description=("Plan a multi-cup grasp (single-cup fallback) on one depth image; writes DIR/plan.json and DIR/plan.png. "
                     "Exit code 0 when a plan was written, also one that found no grasp (mode 'none' in plan.json); "
                     "2 for bad input (one line on stderr, nothing written)."),
    )
    p.add_argument("--depth", default=None,
                   help="depth image: 16-bit PNG (with --depth-scale) or .npy in metres, (H, W) or (H, W, 1) "
                        "(required unless --bag)")
    p.add_argument("--depth-scale", type=float, default=None,
                   help="metres per depth unit of a 16-bit PNG (e.g. 0.0001 Suction FCN, 0.001 RealSense; default "
                        "with a GraspNet meta.mat: 1 / its factor_depth; with --bag: 0.001 for 16UC1)")
    p.add_argument("--intrinsics", default=None,
                   help="camera intrinsics: 3x3 .txt (Suction FCN layout), .npy, .json, autolab .intr, or a GraspNet / "
                        "SuctionNet meta.mat (required unless --bag)")
    bag = p.add_argument_group("ROS bag input", "instead of --depth and --intrinsics: a depth image and its CameraInfo "
                                                "from a ROS 2 (.db3, .mcap, bag folder) or ROS 1 (.bag) bag (the ros extra)")
    bag.add_argument("--bag", default=None, help="the bag: a ROS 2 bag folder, its .db3 / .mcap file, or a ROS 1 .bag")
    bag.add_argument("--depth-topic", default=None, help="sensor_msgs/Image depth topic, 16UC1 (mm) or 32FC1 (m)")
    bag.add_argument("--info-topic", default=None, help="sensor_msgs/CameraInfo topic of the same camera")
    bag.add_argument("--index", type=int, default=None, help="the depth message to plan on, 0-based (default 0; -1: the last)")
    bag.add_argument("--stamp", type=float, default=None,
                     help="instead of --index: the depth message whose header stamp (seconds) is nearest, within 0.05 s")
    p.add_argument("--camera-pose", default=None, help="T_world_camera 4x4 (.txt, .npy, .json); default: camera turned 180 deg about x")
    p.add_argument("--affordance", default="model", help="'model' (the shipped SG-U-Net++, default), 'analytic', or a map file: .png, .npy or Suction FCN .h5")
    p.add_argument("--weights", default=None, help="weights file for --affordance model (default: the shipped one)")
    p.add_argument("--mask", default=None, help="workspace (bin region) mask: .png or .npy, non-zero = inside")
    p.add_argument("--background", default=None, help="depth of the empty bin (same format and scale as --depth): pixels within 2 cm of it are not affordable")
    p.add_argument("--color", default=None, help="optional colour image drawn under the overlay")
    p.add_argument("--instances", default=None, help="instance label image from your own segmenter: .png (8/16-bit) or integer .npy of the depth's shape, 0 = no object; defines the objects instead of the clustering")
    p.add_argument("--no-merge-across-gaps", action="store_true", help="do not merge regions on one plane across gaps of missing depth (the paper's clustering; --paper implies it)")
    p.add_argument("--show-objects", action="store_true", help="draw the object map's outlines in plan.png")
    p.add_argument("--yaw-range", default=None, metavar="LO,HI",
                   help="the wrist's yaw range in degrees (e.g. --yaw-range=-90,90: a leading minus needs the =): each grasp is turned by the gripper's "
                        "symmetry into the equivalent pose inside it, cups relabelled (default: the gripper YAML's "
                        "yaw_range_deg, else none)")
    p.add_argument("--out", default=None, help="output folder (plan.json and plan.png)")
    p.add_argument("--schema", action="store_true", help="print the JSON Schema of plan.json (and of the service's plan reply) and exit")
    add_planner_options(p)
    p.set_defaults(func=run)


def _check_sources(args: argparse.Namespace) -> None:
    """Either --depth and --intrinsics, or --bag with both topics; --index / --stamp only with --bag."""
    bag = getattr(args, "bag", None)
    if bag:
        given = [o for o, v in (("--depth", args.depth), ("--intrinsics", args.intrinsics)) if v]
        if given:
            raise InputError(f"--bag reads the depth and the intrinsics from the bag: drop {' and '.join(given)}")
        missing = [o for o, v in (("--depth-topic", args.depth_topic), ("--info-topic", args.info_topic)) if not v]
        if missing:
            raise InputError(f"--bag needs {' and '.join(missing)} (the depth image and its CameraInfo)")
        if args.index is not None and args.stamp is not None:
            raise InputError("give --index or --stamp, not both")
        return
    extra = [o for o, v in (("--depth-topic", getattr(args, "depth_topic", None)),
                            ("--info-topic", getattr(args, "info_topic", None)),
                            ("--index", getattr(args, "index", None)), ("--stamp", getattr(args, "stamp", None)))
             if v is not None]
    if extra:
        raise InputError(f"{', '.join(extra)} {'is' if len(extra) == 1 else 'are'} for --bag: give --bag FILE")
    missing = [o for o, v in (("--depth", args.depth), ("--intrinsics", args.intrinsics)) if not v]
    if missing:
        raise InputError(f"give {' and '.join(missing)} (or --bag FILE --depth-topic T --info-topic T)")


def frame_source(args: argparse.Namespace):
    """The :class:`~multicup.io.frame_source.FrameSource` the command line names (flags checked first,
    so that a message names the flag)."""
    from multicup.io.frame_source import FrameSource

    _check_sources(args)
    if args.weights and args.affordance != "model":
        raise InputError("--weights applies to --affordance model only")
    return FrameSource(depth=args.depth, intrinsics=args.intrinsics, bag=getattr(args, "bag", None),
                       depth_topic=getattr(args, "depth_topic", None), info_topic=getattr(args, "info_topic", None),
                       index=getattr(args, "index", None), stamp=getattr(args, "stamp", None),
                       depth_scale=args.depth_scale, camera_pose=args.camera_pose, affordance=args.affordance,
                       weights=args.weights, mask=args.mask, background=args.background,
                       instances=getattr(args, "instances", None))


def summary_lines(plan) -> list[str]:
    """A short human summary of a plan."""
    lines = [f"mode: {plan.mode}  gripper: {plan.gripper}"]
    if plan.best is not None:
        b = plan.best
        lines.append(
            f"best: active cups {''.join('1' if a else '0' for a in b.active_cups)}, objects {b.n_objects}, "
            f"TCP {np.round(b.position, 4).tolist()} m, axis {np.round(b.axis, 3).tolist()}, score {b.score:.3f}"
        )
        lines.append(f"alternatives: {len(plan.alternatives)}")
    stages = ", ".join(f"{k} {v:.1f}" for k, v in plan.timing_ms.items() if k != "total")
    lines.append(f"time [ms]: {stages}; total {plan.timing_ms['total']:.1f}")
    return lines


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from multicup.gripper import load_gripper, with_yaw_range
    from multicup.io.frame_source import load_frame
    from multicup.io.plan_document import PLAN_FILES, write_plan_outputs
    from multicup.outputs import check_output_folder
    from multicup.planner.pipeline import plan as run_plan

    if args.schema:
        from multicup.io.plan_document import plan_schema

        print(json.dumps(plan_schema(), indent=2))
        return 0
    if args.out is None:
        raise InputError("--out FOLDER is required (or --schema, to print the plan document's JSON Schema)")
    out = check_output_folder(args.out, PLAN_FILES)
    gripper = load_gripper(args.gripper)
    if args.yaw_range is not None:
        gripper = with_yaw_range(gripper, _numbers(args.yaw_range, 2, "--yaw-range"), source="--yaw-range")
    cfg = planner_config(args)
    frame = load_frame(frame_source(args))
    obs, maps = frame.observation, frame.maps
    record = replace(frame.inputs, origin="multicup plan",
                     gripper=str(Path(args.gripper).resolve()) if Path(args.gripper).is_file() else args.gripper)
    background = None
    if args.color:
        from multicup.datasets.files import read_color

        background = read_color(args.color, obs.shape)
    result = run_plan(obs, maps.affordance, gripper, cfg, boundary=maps.boundary, instances=frame.instances)
    write_plan_outputs(out, result, maps.affordance, obs.intrinsics, background if background is not None else obs.depth,
                       extra={"inputs": record.to_dict(), "affordance_source": frame.affordance_source},
                       show_objects=args.show_objects, gripper=gripper)
    console = Console(stderr=False)
    console.print(f"affordance: {frame.affordance_source}", highlight=False)
    for line in summary_lines(result):
        console.print(line, highlight=False, markup=False)
    console.print(f"wrote {out / 'plan.json'} and {out / 'plan.png'}; 3D view: multicup view {out}", highlight=False)
    return 0
