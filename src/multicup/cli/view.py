"""``multicup view``: the 3D view of a plan folder (``plan.json`` and the inputs it records).

Shows the point cloud coloured by the affordance, each cup of the best grasp (active: red, disabled:
translucent white, with its clearance above the surface), the approach axis (blue), the TCP frame, the
alternatives' active cups (orange), the world and camera frames and the camera frustum. It serves the
page on a local port until Ctrl-C; with ``--out FILE.html`` it writes one self-contained HTML file
instead (nothing is fetched from the network when it is opened). Needs the ``viz`` extra (viser).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from multicup.errors import InputError


def register(sub) -> None:
    p = sub.add_parser("view", help="3D view of a plan folder (viser): serve it locally or write one HTML file",
                       description=__doc__.split("\n\n")[1].replace("``", ""))
    p.add_argument("dir", metavar="DIR", help="a folder written by multicup plan or multicup demo")
    p.add_argument("--out", default=None, help="write a self-contained .html file instead of serving")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default: 127.0.0.1, this machine only)")
    p.add_argument("--port", type=int, default=8080, help="port to serve on (default: 8080; the next free one if taken)")
    p.add_argument("--alternatives", type=int, default=5, help="alternatives drawn (default: 5)")
    p.add_argument("--max-points", type=int, default=200_000, help="points drawn at most (default: 200000)")
    p.set_defaults(func=run)


def _read_plan(folder: Path) -> dict:
    from multicup.io.plan_document import PlanDocument

    if not folder.is_dir():
        raise InputError(f"plan folder not found: {folder}")
    doc = PlanDocument.read(folder)
    if doc.inputs is None:
        raise InputError(f"{folder / 'plan.json'} records no 'inputs' (plans written before multicup view existed): "
                         "run multicup plan or multicup demo again")
    return doc.data


def _plan_inputs(rec: dict, path: Path):
    """Read again what ``multicup plan`` read: (observation, affordance)."""
    from multicup.io.frame_source import FrameSource, load_frame

    frame = load_frame(FrameSource.from_record(rec, path))
    return frame.observation, frame.maps.affordance


def _demo_inputs(rec: dict, folder: Path):
    """The demo's scene.npz and affordance.png, beside plan.json."""
    from multicup.datasets.files import read_affordance
    from multicup.geometry.camera import Intrinsics
    from multicup.types import Observation

    scene_p = folder / rec.get("scene", "scene.npz")
    if not scene_p.is_file():
        raise InputError(f"{folder} has no {scene_p.name} (the demo's scene)")
    try:
        with np.load(scene_p, allow_pickle=False) as z:
            depth, K, T = z["depth"], z["intrinsics"], z["T_world_camera"]
    except (ValueError, OSError, KeyError) as exc:
        raise InputError(f"cannot read {scene_p}: {exc}") from None
    H, W = depth.shape
    obs = Observation(depth, Intrinsics.from_matrix(K, W, H), T)
    return obs, read_affordance(folder / rec.get("affordance", "affordance.png"), depth.shape)


def load_view(folder: str | Path, alternatives: int = 5, max_points: int = 200_000):
    """The :class:`~multicup.view.scene3d.Scene` of a plan folder (and the plan document)."""
    from multicup.gripper import load_gripper
    from multicup.view.scene3d import build_scene

    d = Path(folder)
    plan = _read_plan(d)
    rec = plan["inputs"]
    if rec.get("source") == "multicup demo":
        obs, aff = _demo_inputs(rec, d)
    else:
        obs, aff = _plan_inputs(rec, d / "plan.json")
    gripper = load_gripper(rec.get("gripper") or plan.get("gripper", "two-cup"))
    T = np.asarray(plan.get("T_world_camera", obs.T_world_camera), float)
    title = f"{d.name}: mode {plan['mode']}, gripper {gripper.name}"
    scene = build_scene(plan, obs.depth, obs.intrinsics, T, aff, gripper.cup_radius_m, n_cups=len(gripper.cups_m),
                        max_points=max_points, alternatives=alternatives, title=title)
    return scene, plan


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from multicup.outputs import atomic_write_text, check_output_file
    from multicup.view import render
    from multicup.view.scene3d import scene_summary

    if args.alternatives < 0:
        raise InputError(f"--alternatives must be >= 0, got {args.alternatives}")
    if args.max_points < 1:
        raise InputError(f"--max-points must be >= 1, got {args.max_points}")
    if not 0 <= args.port <= 65535:
        raise InputError(f"--port must be in 0 .. 65535, got {args.port}")
    out = check_output_file(args.out, (".html",)) if args.out else None
    render._viser()  # fail before any work when the extra is missing
    scene, plan = load_view(args.dir, args.alternatives, args.max_points)
    console = Console()
    s = scene_summary(scene)
    console.print(f"{scene.title}; {s['points']} points, best grasp: {s['active']} active and {s['disabled']} "
                  f"disabled cups (clearance mm: {s['clearance_mm']}), {s['alternatives']} alternatives",
                  highlight=False, markup=False)
    if out is not None:
        atomic_write_text(out, render.scene_html(scene))
        console.print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB): open it in a browser, no server needed",
                      highlight=False)
        return 0
    server = render.serve(scene, args.host, args.port)
    console.print(f"serving the view at http://{args.host}:{server.get_port()} (Ctrl-C to stop)", highlight=False)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0
