"""``multicup bench``: median time of each planner stage, and the dense/sparse ratio, on a synthetic
640x480 bin scene and (when present) the real Suction FCN frame."""

from __future__ import annotations

import argparse
import os
import resource
import time
from pathlib import Path

import numpy as np


def register(sub) -> None:
    p = sub.add_parser("bench", help="benchmark the planner stages", description=__doc__)
    p.add_argument("--repeats", type=int, default=7, help="runs per workload (default: 7)")
    p.add_argument("--dense-orientations", type=int, default=0, help="orientations (evenly spaced over the sampled set) in the dense/sparse comparison; 0 = all (default)")
    p.add_argument("--data", default=None, help="shared data folder (default: $MULTICUP_SHARED_DATA or ../shared/data)")
    p.add_argument("--grippers", nargs="+", default=["two-cup", "four-cup"])
    p.set_defaults(func=run)


def _workloads(data: Path):
    from multicup.datasets.procedural import bin_scene

    s = bin_scene(seed=0)
    yield "synthetic bin 640x480", s.observation, s.affordance
    d = data / "suction_fcn_demo"
    if (d / "test-image.depth.png").exists():
        from multicup.datasets.files import read_affordance, read_depth, read_intrinsics
        from multicup.types import Observation

        depth = read_depth(d / "test-image.depth.png", 1e-4)
        K = read_intrinsics(d / "test-camera-intrinsics.txt", depth.shape[1], depth.shape[0])
        yield "Suction FCN frame 640x480", Observation(depth, K), read_affordance(d / "test-results.h5", depth.shape)


def _dense_vs_sparse(obs, aff, gripper, cfg, n_orient: int) -> tuple[float, float, int, bool]:
    """Time both backends on the planner's own orientation set (or an evenly spaced subset of it);
    returns (dense_s, sparse_s, n, equal)."""
    from multicup.geometry.voxels import voxelize
    from multicup.planner.convolution import dense_convolution, sparse_convolution
    from multicup.planner.decode import kernel_level
    from multicup.planner.kernels import build_kernels
    from multicup.planner.orientations import sample_orientations
    from multicup.planner.scene import affordable_cloud

    front = affordable_cloud(obs, aff, cfg)
    grid = voxelize(front.points, cfg.voxel_size_m, cfg.voxel_point_threshold)
    S = sample_orientations(front.normals, cfg.angle_step_deg, cfg.eps1_deg, cfg.top_normal_fraction, gripper.symmetry_order(cfg.angle_step_deg))
    n = len(S) if n_orient <= 0 else min(n_orient, len(S))
    sel = np.linspace(0, len(S) - 1, n).astype(int)
    R = S.rotations[sel]
    ks = build_kernels(R, gripper.cups, cfg.voxel_size_m)
    t = time.perf_counter()
    dh = dense_convolution(grid, ks)
    t_dense = time.perf_counter() - t
    t = time.perf_counter()
    sh = sparse_convolution(grid, ks)
    t_sparse = time.perf_counter() - t
    a, b = kernel_level(dh, ks, grid), sh.sorted()
    equal = np.array_equal(a.cell, b.cell) and np.array_equal(a.source, b.source) and np.array_equal(a.active, b.active)
    return t_dense, t_sparse, len(sel), equal


def run(args: argparse.Namespace) -> int:
    import torch
    from rich.console import Console
    from rich.table import Table

    from multicup.config import PlannerConfig
    from multicup.gripper import load_gripper
    from multicup.planner.pipeline import plan

    console = Console()
    data = Path(args.data or os.environ.get("MULTICUP_SHARED_DATA") or Path(__file__).resolve().parents[4] / "shared" / "data")
    cfg = PlannerConfig()
    console.print(f"multicup bench: {args.repeats} runs per workload, torch threads {torch.get_num_threads()}, cpus {os.cpu_count()}", highlight=False)
    workloads = list(_workloads(data))
    for name, obs, aff in workloads:
        for gname in args.grippers:
            gripper = load_gripper(gname)
            runs = [plan(obs, aff, gripper, cfg) for _ in range(args.repeats + 1)][1:]  # first run warms caches
            stages = list(runs[0].timing_ms)
            table = Table(title=f"{name}, {gname} (median of {args.repeats})")
            table.add_column("stage")
            table.add_column("ms", justify="right")
            for st in stages:
                table.add_row(st, f"{np.median([r.timing_ms.get(st, 0.0) for r in runs]):.1f}")
            console.print(table)
            c = runs[0].counts
            console.print(f"  mode {runs[0].mode}; counts: " + ", ".join(f"{k} {v}" for k, v in c.items()), highlight=False)
    sparse_peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    console.print(f"peak resident memory after all sparse plans: {sparse_peak_mb:.0f} MB", highlight=False)
    for name, obs, aff in workloads:
        for gname in args.grippers:
            gripper = load_gripper(gname)
            td, ts, n, eq = _dense_vs_sparse(obs, aff, gripper, cfg, args.dense_orientations)
            console.print(
                f"{name}, {gname}: convolution on {n} orientations: dense {td * 1e3:.1f} ms, sparse {ts * 1e3:.2f} ms, "
                f"ratio {td / max(ts, 1e-9):.0f}x, identical hits: {eq}", highlight=False)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    console.print(f"peak resident memory with the dense comparisons: {peak_mb:.0f} MB", highlight=False)
    return 0
