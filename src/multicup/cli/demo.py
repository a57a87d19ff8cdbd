"""``multicup demo``: the main job on the built-in default.

A seeded synthetic bin scene (PyBullet, 640x480, noisy depth), the shipped SG-U-Net++ affordance and the
two-cup planner; writes the scene, the affordance and the plan pictures plus ``plan.json`` to the output
folder and prints a short summary.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def register(sub) -> None:
    p = sub.add_parser("demo", help="plan on a seeded synthetic bin scene", description=__doc__.split("\n\n")[1])
    p.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    p.add_argument("--seed", type=int, default=0, help="scene seed (default: 0)")
    p.add_argument("--gripper", default="two-cup", help="bundled preset or YAML file (default: two-cup)")
    p.add_argument("--affordance", choices=("model", "analytic"), default="model",
                   help="affordance source (default: the shipped network)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from multicup.affordance.source import compute_affordance
    from multicup.cli.plan import summary_lines, write_plan_outputs
    from multicup.errors import ModelError
    from multicup.geometry.camera import Intrinsics
    from multicup.gripper import load_gripper
    from multicup.outputs import atomic_write_bytes, atomic_write_with
    from multicup.planner.pipeline import plan
    from multicup.sim.scene import SceneConfig, generate_scene
    from multicup.types import Observation
    from multicup.viz import affordance_png

    console = Console()
    gripper = load_gripper(args.gripper)
    with console.status("building the scene (PyBullet)"):
        scene = generate_scene(args.seed, 0, SceneConfig(width=640, height=480))
    H, W = scene.depth.shape
    intr = Intrinsics.from_matrix(scene.intrinsics, W, H)
    obs = Observation(scene.depth, intr, scene.T_world_camera)
    # the workspace a cell would configure: the bin's footprint (the analytic backend cannot tell the
    # floor around the bin from an object top; the network is trained to)
    bin_mask = scene.segmentation >= 0

    def analytic():
        aff, desc = compute_affordance("analytic", obs.depth, intr, obs.T_world_camera, mask=bin_mask)
        return aff, desc + " (bin workspace mask)"

    try:
        if args.affordance == "analytic":
            aff, desc = analytic()
        else:
            aff, desc = compute_affordance(args.affordance, obs.depth, intr, obs.T_world_camera)
    except ModelError as exc:
        console.print(f"[yellow]note:[/] {exc}; using the analytic backend with the bin workspace mask instead")
        aff, desc = analytic()
    result = plan(obs, aff, gripper)
    out = Path(args.out)
    atomic_write_with(out / "scene.npz", lambda f: np.savez_compressed(
        f, depth=scene.depth, depth_clean=scene.depth_clean, segmentation=scene.segmentation,
        intrinsics=scene.intrinsics, T_world_camera=scene.T_world_camera))
    atomic_write_bytes(out / "affordance.png", affordance_png(aff))
    write_plan_outputs(out, result, aff, intr, obs.depth,
                       extra={"scene": {"source": "multicup.sim.scene.generate_scene", "seed": args.seed, "index": 0,
                                        "objects": len(scene.metadata.get("objects", []))},
                              "affordance_source": desc})
    console.print(f"multicup demo: synthetic bin (seed {args.seed}, {len(scene.metadata.get('objects', []))} objects, "
                  f"{W}x{H}), affordance: {desc}, gripper: {gripper.name}", highlight=False)
    for line in summary_lines(result):
        console.print(line, highlight=False, markup=False)
    console.print(f"wrote {out}/scene.npz, affordance.png, plan.png, plan.json", highlight=False)
    return 0
