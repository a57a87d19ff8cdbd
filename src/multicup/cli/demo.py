"""``multicup demo``: the main job on the built-in default.

A seeded synthetic tote (PyBullet, 640x480, noisy depth; by default a packed tote of boxes), the shipped
SG-U-Net++ affordance and the two-cup planner; writes the scene, the affordance and the plan pictures
plus ``plan.json`` to the output folder, prints a short summary, and checks the best grasp against the
scene's true segmentation: the object under each active cup.

The default (``--layout packed --seed 0``) is a tote of 20 boxes in which the best grasp puts its two
cups on two different boxes.
"""

from __future__ import annotations

import argparse

import numpy as np

from multicup.errors import InputError

#: The demo's default scene: seed 0 of the packed layout (20 boxes in flush rows).
DEMO_LAYOUT = "packed"
DEFAULT_SEED = 0


def register(sub) -> None:
    p = sub.add_parser("demo", help="plan on a seeded synthetic tote", description=__doc__.split("\n\n")[1])
    p.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED, help=f"scene seed (default: {DEFAULT_SEED})")
    p.add_argument("--layout", default=DEMO_LAYOUT, metavar="LAYOUT",
                   help=f"drop, packed or mixed (as multicup scenes generate; default: {DEMO_LAYOUT})")
    p.add_argument("--gripper", default="two-cup", help="bundled preset or YAML file (default: two-cup)")
    p.add_argument("--affordance", choices=("model", "analytic"), default="model",
                   help="affordance source (default: the shipped network)")
    p.set_defaults(func=run)


def true_objects_under_cups(grasp, segmentation: np.ndarray, intrinsics, T_world_camera: np.ndarray) -> list[int]:
    """The true segmentation label under each active cup's centre (in cup order; <= 0: no object).

    Parameters
    ----------
    grasp : Grasp (world frame)
    segmentation : (H, W) int32, -1 background, 0 bin, k >= 1 object k
    intrinsics : Intrinsics
    T_world_camera : (4, 4) float64
    """
    from multicup.evaluation.object_counts import centre_labels

    centres = np.asarray(grasp.cup_centers, dtype=np.float64)[np.asarray(grasp.active_cups, dtype=bool)]
    return [int(v) for v in centre_labels(centres, segmentation, intrinsics, T_world_camera)]


def lifts_distinct_objects(claimed: int, labels: list[int]) -> bool:
    """True when a grasp claims >= 2 objects and every active cup is on a different true object.

    Examples
    --------
    >>> lifts_distinct_objects(2, [7, 8]), lifts_distinct_objects(2, [7, 7]), lifts_distinct_objects(1, [7, 8])
    (True, False, False)
    """
    return claimed >= 2 and len(labels) >= 2 and min(labels) >= 1 and len(set(labels)) == len(labels)


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from multicup.affordance.source import compute_maps
    from multicup.cli.plan import summary_lines
    from multicup.config import PlannerConfig
    from multicup.errors import ModelError
    from multicup.geometry.camera import Intrinsics
    from multicup.gripper import load_gripper
    from multicup.io.plan_document import PLAN_FILES, plan_output_files
    from multicup.outputs import bytes_writer, check_output_folder, write_output_set
    from multicup.planner.pipeline import plan
    from multicup.sim.scene_gen import LAYOUTS, SceneConfig, generate_scene
    from multicup.sim.world import BinSpec
    from multicup.types import Observation
    from multicup.view.pictures import affordance_png

    if args.layout not in LAYOUTS:
        raise InputError(f"--layout must be one of {', '.join(LAYOUTS)}, got {args.layout!r}")
    if args.seed < 0:
        raise InputError(f"--seed must be >= 0, got {args.seed}")
    out = check_output_folder(args.out, ("scene.npz", "affordance.png") + PLAN_FILES)
    console = Console()
    gripper = load_gripper(args.gripper)
    # the drop layout's configuration is the one the demo always used (the same scene for a seed)
    config = SceneConfig(width=640, height=480) if args.layout == "drop" else SceneConfig(
        width=640, height=480, layout=args.layout)
    with console.status("building the scene (PyBullet)"):
        scene = generate_scene(args.seed, 0, config)
    H, W = scene.depth.shape
    intr = Intrinsics.from_matrix(scene.intrinsics, W, H)
    obs = Observation(scene.depth, intr, scene.T_world_camera)
    # the workspace a cell would configure: the bin's footprint (the analytic backend cannot tell the
    # floor around the bin from an object top; the network is trained to)
    bin_mask = scene.segmentation >= 0

    def analytic():
        maps, desc = compute_maps("analytic", obs.depth, intr, obs.T_world_camera, mask=bin_mask)
        return maps, desc + " (bin workspace mask)"

    try:
        if args.affordance == "analytic":
            maps, desc = analytic()
        else:
            maps, desc = compute_maps(args.affordance, obs.depth, intr, obs.T_world_camera)
    except ModelError as exc:
        console.print(f"[yellow]note:[/] {exc}; using the analytic backend with the bin workspace mask instead")
        maps, desc = analytic()
    aff = maps.affordance
    # the tote's interior as the planner's workspace: a cell configures it once (docs/integration.md)
    workspace = BinSpec.from_dict(scene.metadata["bin"]).interior_box_m()
    result = plan(obs, aff, gripper, PlannerConfig(workspace_m=workspace), boundary=maps.boundary)
    layout = scene.metadata.get("layout", "drop")
    n_scene = len(scene.metadata.get("objects", []))
    labels = true_objects_under_cups(result.best, scene.segmentation, intr, scene.T_world_camera) if result.best else []
    claimed = result.best.n_objects if result.best else 0
    ok = lifts_distinct_objects(claimed, labels)
    scene_info = {"source": "multicup.sim.scene_gen.generate_scene", "seed": args.seed, "index": 0, "layout": layout,
                  "objects": n_scene, "workspace_m": list(workspace)}
    if scene.metadata.get("packing"):
        scene_info["packing_kind"] = scene.metadata["packing"]["kind"]
    files = {out / "scene.npz": lambda f: np.savez_compressed(
        f, depth=scene.depth, depth_clean=scene.depth_clean, segmentation=scene.segmentation,
        intrinsics=scene.intrinsics, T_world_camera=scene.T_world_camera),
        out / "affordance.png": bytes_writer(affordance_png(aff))}
    files.update(plan_output_files(out, result, aff, intr, obs.depth,
                                   extra={"scene": scene_info,
                                          # what multicup view reads: the files of this set, beside plan.json
                                          "inputs": {"source": "multicup demo", "scene": "scene.npz",
                                                     "affordance": "affordance.png", "gripper": _gripper_ref(args.gripper)},
                                          "affordance_source": desc,
                                          "best_true_objects": {"labels": labels, "distinct_objects": ok}},
                                   gripper=gripper))
    write_output_set(files)  # the four files as one set: a failure leaves the previous demo's intact
    console.print(f"multicup demo: synthetic tote (seed {args.seed}, {layout} layout, {n_scene} objects, {W}x{H}), "
                  f"affordance: {desc}, gripper: {gripper.name}", highlight=False)
    for line in summary_lines(result):
        console.print(line, highlight=False, markup=False)
    if result.best is not None:
        verdict = (f"lifts {len(labels)} different objects" if ok else
                   "does not lift two or more different objects")
        console.print(f"true objects under the active cups: {', '.join(map(str, labels))} "
                      f"(segmentation labels) - the best grasp {verdict}", highlight=False)
    console.print(f"wrote {out}/scene.npz, affordance.png, plan.png, plan.json; 3D view: multicup view {out}",
                  highlight=False)
    return 0


def _gripper_ref(gripper: str) -> str:
    """The gripper as plan.json's inputs record it: a preset name, or a YAML file's absolute path."""
    from pathlib import Path

    return str(Path(gripper).resolve()) if Path(gripper).is_file() else gripper
