"""``multicup bench``: median time of each planner stage, and the dense/sparse ratio, on a synthetic
640x480 bin scene and (when present) the real Suction FCN frame; then the plan and the network at
several camera resolutions of the synthetic bin (ratios to 640x480 from the same run), the cold start
of fresh processes (their first plan) and the overhead of ``multicup serve`` (:mod:`multicup.perf.benchmarks`).
See ``docs/benchmarks.md``."""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

from multicup.errors import InputError


def register(sub) -> None:
    p = sub.add_parser("bench", help="benchmark the planner stages", description=__doc__)
    p.add_argument("--repeats", type=int, default=7, help="runs per workload (default: 7)")
    p.add_argument("--dense-orientations", type=int, default=0, help="orientations (evenly spaced over the sampled set) in the dense/sparse comparison; 0 = all (default)")
    p.add_argument("--data", default=None, help="shared data folder (default: $MULTICUP_SHARED_DATA or ../shared/data)")
    p.add_argument("--grippers", nargs="+", default=["two-cup", "four-cup"])
    p.add_argument("--resolutions", nargs="*", default=None, metavar="WxH",
                   help="camera resolutions of the synthetic bin (default: 640x480 1280x720 1920x1200 2064x1544; "
                        "none: skip)")
    p.add_argument("--cold-start-runs", type=int, default=3, help="fresh processes whose first plan is timed (0: skip)")
    p.add_argument("--skip-dense", action="store_true", help="skip the dense/sparse comparison (the slow part)")
    p.add_argument("--service-requests", type=int, default=21,
                   help="requests timed through multicup serve on loopback (0: skip; needs the serve extra)")
    p.add_argument("--against", nargs="+", default=None, metavar="REF",
                   help="A/B mode: time the real frames and the synthetic bins in each REF (a git commit of this "
                        "checkout, or a folder with src/multicup) and in this tree, fresh processes alternating, and "
                        "print medians and ratios (this tree / the first REF); nothing else is timed")
    p.add_argument("--rounds", type=int, default=3, help="A/B rounds (one process per tree each; default: 3)")
    p.add_argument("--bins", type=int, default=1, help="synthetic 640x480 bins among the A/B and real-frame "
                   "workloads (default: 1)")
    p.add_argument("--skip-real", action="store_true", help="skip the fresh-process table of the real frames and "
                   "bins in a plain run (the stage tables stay)")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the A/B or real-frame table as JSON")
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
    from multicup.planner.front_end import affordable_cloud
    from multicup.planner.kernels import build_kernels
    from multicup.planner.orientations import sample_orientations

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
    from multicup.perf.benchmarks import RESOLUTIONS, parse_resolution

    if args.repeats < 1:
        raise InputError(f"--repeats must be >= 1, got {args.repeats}")
    if args.service_requests < 0:
        raise InputError(f"--service-requests must be >= 0, got {args.service_requests}")
    if args.cold_start_runs < 0:
        raise InputError(f"--cold-start-runs must be >= 0, got {args.cold_start_runs}")
    if args.rounds < 1:
        raise InputError(f"--rounds must be >= 1, got {args.rounds}")
    if args.bins < 0:
        raise InputError(f"--bins must be >= 0, got {args.bins}")
    resolutions = RESOLUTIONS if args.resolutions is None else [parse_resolution(r) for r in args.resolutions]
    data = Path(args.data or os.environ.get("MULTICUP_SHARED_DATA") or Path(__file__).resolve().parents[4] / "shared" / "data")
    if args.against:
        return _ab(args, data)
    import torch
    from rich.console import Console

    from multicup.config import PlannerConfig
    from multicup.gripper import load_gripper

    console = Console() if sys.stdout.isatty() else Console(width=200)
    cfg = PlannerConfig()
    console.print(f"multicup bench: {args.repeats} runs per workload, torch threads {torch.get_num_threads()}, cpus {os.cpu_count()}", highlight=False)
    from multicup.perf.stages import stage_profiles
    from multicup.perf.workloads import find_workloads

    found = find_workloads(data if data.is_dir() else None, args.bins)
    for line in found.skipped:
        console.print(f"skipped: {line}", highlight=False)
    profiles = stage_profiles(found.items, tuple(args.grippers), args.repeats, cfg)
    _print_stages(console, profiles, args.grippers, args.repeats)
    sparse_peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    console.print(f"peak resident memory after all sparse plans: {sparse_peak_mb:.0f} MB", highlight=False)
    if not args.skip_real:
        from multicup.perf.ab import run_ab, this_tree

        res = run_ab([this_tree()], found.items, rounds=1, repeats=args.repeats, grippers=tuple(args.grippers))
        _print_ab(console, res, args, f"real frames and synthetic bins, one fresh process, median of {args.repeats}")
    if resolutions:
        _print_resolutions(console, resolutions, args.grippers, args.repeats)
    if args.cold_start_runs:
        from multicup.perf.benchmarks import cold_start

        c = cold_start(args.cold_start_runs, args.grippers[0])
        console.print(f"cold start ({args.grippers[0]}, 640x480 synthetic bin, affordance given): the first plans of "
                      f"fresh processes report {c['cold_ms']:.1f} ms (median of {args.cold_start_runs}; whole process "
                      f"{c['process_s']:.2f} s), warm {c['warm_ms']:.1f} ms: ratio {c['ratio']:.2f}", highlight=False)
    if args.service_requests:
        from multicup.perf.benchmarks import service_overhead

        o = service_overhead(args.service_requests, args.grippers[0])
        console.print(f"service ({args.grippers[0]}, 640x480 synthetic bin, affordance sent): round trip "
                      f"{o['round_trip_ms']:.1f} ms, reported plan {o['plan_ms']:.1f} ms, overhead {o['overhead_ms']:.1f} ms "
                      f"(the service's own work {o['service_ms']:.1f} ms, encoding and transport {o['transport_ms']:.1f} ms; "
                      f"medians of {args.service_requests})", highlight=False)
    if args.skip_dense:
        return 0
    for name, obs, aff in _workloads(data):
        for gname in args.grippers:
            gripper = load_gripper(gname)
            td, ts, n, eq = _dense_vs_sparse(obs, aff, gripper, cfg, args.dense_orientations)
            console.print(
                f"{name}, {gname}: convolution on {n} orientations: dense {td * 1e3:.1f} ms, sparse {ts * 1e3:.2f} ms, "
                f"ratio {td / max(ts, 1e-9):.0f}x, identical hits: {eq}", highlight=False)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    console.print(f"peak resident memory with the dense comparisons: {peak_mb:.0f} MB", highlight=False)
    return 0


def _print_resolutions(console, resolutions, grippers, repeats: int) -> None:
    from rich.table import Table

    from multicup.perf.benchmarks import resolution_timings

    rows = resolution_timings(resolutions, grippers=grippers, repeats=repeats)
    base = rows[0]
    table = Table(title=f"synthetic bin at each resolution (median of {repeats}; ratio to {base.width}x{base.height})")
    for col in ("resolution", "working f", *[f"{g} ms (ratio)" for g in grippers], "network ms (ratio)", "peak MB"):
        table.add_column(col, justify="right")
    for r in rows:
        cells = [f"{r.plan_ms[g]:.1f} ({r.plan_ms[g] / base.plan_ms[g]:.2f})" for g in grippers]
        net = f"{r.network_ms:.1f} ({r.network_ms / base.network_ms:.2f})" if r.network_ms is not None else "-"
        table.add_row(f"{r.width}x{r.height}", str(r.working_factor), *cells, net, f"{r.peak_mb:.0f}")
    console.print(table)


def _ab(args: argparse.Namespace, data: Path) -> int:
    from contextlib import ExitStack

    from rich.console import Console

    from multicup.perf.ab import checkout, run_ab, summary, this_tree
    from multicup.perf.workloads import find_workloads

    console = Console() if sys.stdout.isatty() else Console(width=160)
    found = find_workloads(data if data.is_dir() else None, args.bins)
    for line in found.skipped:
        console.print(f"skipped: {line}", highlight=False)
    with ExitStack() as stack:
        trees = [stack.enter_context(checkout(ref)) for ref in args.against] + [this_tree()]
        console.print(f"multicup bench --against: {len(found.items)} workloads, {args.rounds} rounds of one process per "
                      f"tree (alternating), median of {args.repeats} runs each; trees: "
                      + ", ".join(f"{t.label} ({t.src})" for t in trees), highlight=False)
        res = run_ab(trees, found.items, rounds=args.rounds, repeats=args.repeats, grippers=tuple(args.grippers),
                     progress=lambda m: console.print(m, highlight=False))
    _print_ab(console, res, args, f"A/B, {args.rounds} rounds, medians over rounds (ms); ratio = {res.trees[-1]} / {res.trees[0]}")
    s = summary(res, {w.name for w in found.items if w.affordance is None})
    console.print(f"geometric means of the ratios: network on the real frames {s['network_real']:.2f}, plan on the "
                  f"real frames with network maps {s['plan_real']:.2f}, plan on the others {s['plan_other']:.2f}, end to "
                  f"end (network + plan) on the real frames {s['end_to_end_real']:.2f}", highlight=False)
    return 0


def _print_ab(console, res, args, title: str) -> None:
    from rich.table import Table

    from multicup.outputs import atomic_write_text

    table = Table(title=title)
    table.add_column("workload", no_wrap=True)
    for t in res.trees:
        table.add_column(f"{t} ms (min-max)", justify="right")
    if len(res.trees) > 1:
        table.add_column("ratio", justify="right")
        for t in res.trees[:-1]:
            table.add_column(f"same best as {t}", justify="center")
    for row in res.rows():
        cells = [f"{m:.1f} ({lo:.0f}-{hi:.0f})" for m, (lo, hi) in zip(row["ms"], row["range"], strict=True)]
        if len(res.trees) > 1:
            cells += [f"{row['ratio']:.2f}"] + ["-" if s is None else ("yes" if s else "NO") for s in row["same_best"]]
        table.add_row(row["key"], *cells)
    console.print(table)
    console.print("peak resident memory per tree: " + ", ".join(f"{t} {m:.0f} MB" for t, m in zip(res.trees, res.peak_mb, strict=True)),
                  highlight=False)
    if args.json:
        import json

        atomic_write_text(args.json, json.dumps(res.to_dict(), indent=1) + "\n")
        console.print(f"wrote {args.json}", highlight=False)


def _print_stages(console, profiles, grippers, repeats: int) -> None:
    from rich.table import Table

    for g in grippers:
        rows = [p for p in profiles if p.gripper == g]
        if not rows:
            continue
        table = Table(title=f"{g}: median ms of each stage over {repeats} plans (network: its maps, not in total)")
        table.add_column("stage", no_wrap=True)
        for p in rows:
            table.add_column(p.workload.replace("_", " "), justify="right")
        stages = list(dict.fromkeys(k for p in rows for k in p.stages_ms))
        stages = [k for k in stages if k != "total"] + ["total"]
        table.add_row("network", *[f"{p.network_ms:.1f}" if p.network_ms is not None else "-" for p in rows])
        for st in stages:
            table.add_row(st, *[f"{p.stages_ms[st]:.1f}" if st in p.stages_ms else "" for p in rows])
        table.add_row("mode", *[p.mode for p in rows])
        console.print(table)
