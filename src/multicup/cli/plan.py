"""``multicup plan``: plan a grasp on one depth image and write ``plan.json`` and ``plan.png``."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from multicup.errors import InputError


def add_planner_options(p: argparse.ArgumentParser) -> None:
    """Options shared by the commands that run the planner."""
    p.add_argument("--gripper", default="two-cup", help="bundled preset (two-cup, four-cup, two-cup-wide) or a gripper YAML file (default: two-cup)")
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
    p.add_argument("--out", required=True, help="output folder")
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


def _abs(path: str | None) -> str | None:
    return None if path is None else str(Path(path).expanduser().resolve())


def _sha256(path: str | Path) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_observation(args: argparse.Namespace, record: dict | None = None):
    """The observation named on the command line: --depth and --intrinsics, or a frame of --bag.

    Returns
    -------
    observation, depth_scale (metres per unit of the depth files: --depth-scale, else what the inputs set,
    e.g. a meta.mat's 1 / factor_depth; None for metric inputs)

    ``record``, when given, is filled with what ``plan.json``'s ``inputs`` entry keeps (absolute paths,
    the frame read from a bag, the depth file's sha256) so that ``multicup view`` can read the same
    observation again.
    """
    from multicup.datasets.files import intrinsics_depth_scale, read_camera_pose, read_depth, read_intrinsics
    from multicup.geometry.transforms import default_T_world_camera
    from multicup.types import Observation

    _check_sources(args)
    T = read_camera_pose(args.camera_pose) if args.camera_pose else default_T_world_camera()
    depth_scale = args.depth_scale
    rec: dict = {}
    if getattr(args, "bag", None):
        from multicup.datasets.rosbag import read_bag_frame

        fr = read_bag_frame(args.bag, args.depth_topic, args.info_topic, index=args.index, stamp=args.stamp,
                            depth_scale=args.depth_scale)
        depth, intr = fr.depth, fr.intrinsics
        rec.update(bag=_abs(args.bag), depth_topic=args.depth_topic, info_topic=args.info_topic, index=fr.index,
                   stamp_s=fr.stamp_s, encoding=fr.encoding, frame_id=fr.frame_id, messages=fr.count)
    else:
        if depth_scale is None:
            depth_scale = intrinsics_depth_scale(args.intrinsics)
        depth = read_depth(args.depth, depth_scale)
        H, W = depth.shape
        intr = read_intrinsics(args.intrinsics, W, H)
        rec.update(depth=_abs(args.depth), depth_sha256=_sha256(args.depth), intrinsics=_abs(args.intrinsics))
    if record is not None:
        record.update(rec)
        record.update(depth_scale=depth_scale, camera_pose=_abs(args.camera_pose),
                      intrinsics_matrix=intr.matrix.tolist(), image_size=[intr.width, intr.height])
    return Observation(depth, intr, T), depth_scale


def load_inputs(args: argparse.Namespace, record: dict | None = None):
    """Read the observation named on the command line and compute or read its affordance.

    Returns
    -------
    observation, :class:`~multicup.affordance.source.SourceMaps` (affordance and, from a network with the
    boundary head, the boundary map), description of the affordance source, instances (H, W) int64 or
    None (``--instances``; read before the affordance is computed, so a bad file fails fast)

    ``record``, when given, is filled with the inputs' entry of ``plan.json`` (:func:`read_observation`,
    plus the affordance source and the workspace files).
    """
    from multicup.datasets.affordance_source import BACKENDS, compute_maps
    from multicup.datasets.files import read_workspace

    obs, depth_scale = read_observation(args, record)
    depth, intr, T = obs.depth, obs.intrinsics, obs.T_world_camera
    instances = None
    if getattr(args, "instances", None):
        from multicup.datasets.files import read_instances

        instances = read_instances(args.instances, depth.shape)
    mask, background = read_workspace(args.mask, args.background, depth.shape, depth_scale)
    if args.weights and args.affordance != "model":
        raise InputError("--weights applies to --affordance model only")
    if args.affordance not in BACKENDS and not Path(args.affordance).exists():
        raise InputError(f"affordance file not found: {args.affordance} (or use 'model' or 'analytic')")
    maps, desc = compute_maps(args.affordance, obs.depth, intr, T, mask, background, args.weights)
    if record is not None:
        record.update(affordance=args.affordance if args.affordance in BACKENDS else _abs(args.affordance),
                      weights=_abs(args.weights), mask=_abs(args.mask), background=_abs(args.background))
    return obs, maps, desc, instances


#: The files of one plan output set, in the order they are renamed into place (``plan.json`` last).
PLAN_FILES = ("plan.png", "plan.json")


def plan_output_files(out: Path, plan, affordance: np.ndarray, intrinsics, background=None, extra: dict | None = None,
                      *, show_objects: bool = False, gripper=None) -> dict:
    """The writers of ``plan.png`` and ``plan.json`` (:func:`multicup.robot.plan_document`, the robot
    conventions from ``gripper``: default the bundled preset the plan names) for
    :func:`multicup.outputs.write_output_set`; with ``show_objects`` the plot outlines the object map."""
    import hashlib

    from multicup.gripper import load_gripper
    from multicup.outputs import bytes_writer, json_writer
    from multicup.robot import plan_document

    gripper = gripper if gripper is not None else load_gripper(plan.gripper)
    from multicup.view.pictures import plan_figure_png

    png = plan_figure_png(plan, affordance, intrinsics, background, show_objects=show_objects)
    # the pair's seal: a reader can tell a plan.png of another run (a kill between the two renames)
    data = plan_document(plan, gripper, {"plan_png_sha256": hashlib.sha256(png).hexdigest()} | (extra or {}))
    return {out / "plan.png": bytes_writer(png), out / "plan.json": json_writer(data)}


def write_plan_outputs(out: Path, plan, affordance: np.ndarray, intrinsics, background=None, extra: dict | None = None,
                       *, show_objects: bool = False, gripper=None) -> None:
    """Write plan.json and plan.png as one set (both to temporary names, then renamed: a failure leaves
    the earlier pair untouched)."""
    from multicup.outputs import write_output_set

    write_output_set(plan_output_files(out, plan, affordance, intrinsics, background, extra, show_objects=show_objects,
                                       gripper=gripper))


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

    from multicup.gripper import load_gripper
    from multicup.outputs import check_output_folder
    from multicup.planner.pipeline import plan as run_plan

    out = check_output_folder(args.out, PLAN_FILES)
    gripper = load_gripper(args.gripper)
    cfg = planner_config(args)
    inputs = {"source": "multicup plan"}
    obs, maps, aff_desc, instances = load_inputs(args, inputs)
    inputs["gripper"] = args.gripper if not Path(args.gripper).is_file() else _abs(args.gripper)
    aff = maps.affordance
    background = None
    if args.color:
        from multicup.datasets.files import read_color

        background = read_color(args.color, obs.shape)
    result = run_plan(obs, aff, gripper, cfg, boundary=maps.boundary, instances=instances)
    write_plan_outputs(out, result, aff, obs.intrinsics, background if background is not None else obs.depth,
                       extra={"inputs": inputs, "affordance_source": aff_desc}, show_objects=args.show_objects,
                       gripper=gripper)
    console = Console(stderr=False)
    console.print(f"affordance: {aff_desc}", highlight=False)
    for line in summary_lines(result):
        console.print(line, highlight=False, markup=False)
    console.print(f"wrote {out / 'plan.json'} and {out / 'plan.png'}; 3D view: multicup view {out}", highlight=False)
    return 0
