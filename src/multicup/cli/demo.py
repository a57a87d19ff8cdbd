"""``multicup demo``: the main job on the built-in default scene.

A seeded procedural bin of boxes (ray-cast, 640x480), its ground-truth single-cup affordance, and the
two-cup planner; writes the scene, the affordance and the plan pictures plus ``plan.json``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def register(sub) -> None:
    p = sub.add_parser("demo", help="plan on the built-in synthetic bin scene", description=__doc__.split("\n\n")[1])
    p.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    p.add_argument("--seed", type=int, default=0, help="scene seed (default: 0)")
    p.add_argument("--gripper", default="two-cup", help="bundled preset or YAML file (default: two-cup)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from multicup.cli.plan import summary_lines, write_plan_outputs
    from multicup.datasets.procedural import bin_scene
    from multicup.gripper import load_gripper
    from multicup.outputs import atomic_write_bytes, atomic_write_with
    from multicup.planner.pipeline import plan
    from multicup.viz import affordance_png

    console = Console()
    gripper = load_gripper(args.gripper)
    scene = bin_scene(seed=args.seed)
    result = plan(scene.observation, scene.affordance, gripper)
    out = Path(args.out)
    atomic_write_with(out / "scene.npz", lambda f: np.savez_compressed(
        f, depth=scene.observation.depth, intrinsics=scene.observation.intrinsics.matrix,
        T_world_camera=scene.observation.T_world_camera, segmentation=scene.segmentation))
    atomic_write_bytes(out / "affordance.png", affordance_png(scene.affordance))
    write_plan_outputs(out, result, scene.affordance, scene.observation.intrinsics, scene.observation.depth,
                       extra={"scene": {"source": "procedural bin_scene", "seed": args.seed, "affordance": "ground truth"}})
    console.print(f"multicup demo: procedural bin scene (seed {args.seed}), ground-truth affordance, {gripper.name} gripper", highlight=False)
    for line in summary_lines(result):
        console.print(line, highlight=False, markup=False)
    console.print(f"wrote {out}/scene.npz, affordance.png, plan.png, plan.json", highlight=False)
    return 0
