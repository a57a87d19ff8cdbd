"""``multicup simulate``: picking trials in the simulated cell (paper Table 2) for each planner.

Every attempt is appended to ``DIR/attempts.jsonl`` as it ends and every finished trial to
``DIR/trials.jsonl``; running the same command again resumes (unfinished trials start over).
``DIR/report.md`` is rewritten at the end. See ``docs/simulation.md``. The runner is
:func:`multicup.cell.runner.run_benchmark`.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

from multicup.cell.config import PLANNERS
from multicup.errors import InputError, settings_error
from multicup.gripper import bundled_grippers

log = logging.getLogger(__name__)


def register(sub) -> None:
    """Add the ``simulate`` parser to ``sub`` (an argparse sub-parsers object)."""
    p = sub.add_parser("simulate", help="picking trials in the simulated cell (Table 2)", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--objects", nargs="+", default=["boxes"], choices=["boxes", "fruits", "daily", "packed-boxes"],
                   help="object sets (default: boxes); packed-boxes: bins of boxes placed flush, refilled "
                        "when empty (not in the paper)")
    p.add_argument("--planner", nargs="+", default=list(PLANNERS), choices=list(PLANNERS),
                   help="planners (default: all three): single, the single-cup baseline; multi, the multi-cup "
                        "planner (seal check, expected-object ranking); multi-j, the same ranked by the paper's J "
                        "(maxObj, then J; no seal check)")
    p.add_argument("--gripper", default="two-cup",
                   help=f"bundled gripper ({', '.join(bundled_grippers())}) or YAML file (default: two-cup)")
    p.add_argument("--count", type=int, default=None, help="objects per trial (default: 50 / 50 / 51 / 50)")
    p.add_argument("--trials", type=int, default=1, help="trials per object set and planner (default: 1)")
    p.add_argument("--seed", type=int, default=0, help="run seed (default: 0); trial t uses (seed, t, set)")
    p.add_argument("--workers", type=int, default=1, help="parallel trial processes (default: 1)")
    p.add_argument("--ray", action="store_true", help="run trials as Ray tasks (needs the ray extra)")
    p.add_argument("--objects-dir", default=None, help="folder of */model.urdf (e.g. the YCB folder) instead of procedural shapes")
    p.add_argument("--affordance", default="model", choices=["model", "oracle", "analytic"],
                   help="affordance source (default: model, the shipped SG-U-Net++ on the captured depth; "
                        "oracle: from the simulator's clean render and segmentation)")
    p.add_argument("--wave-size", type=int, default=None, help="most objects in the bin at once (default: all of them)")
    p.add_argument("--max-attempts", type=int, default=None, help="attempt limit per trial (default: 3 x count)")
    p.add_argument("--max-object-mass", default="auto",
                   help="redraw objects heavier than this many kg; 'auto' (default): what one cup holds with "
                        "a safety factor of 2; 'none': no limit")
    p.add_argument("--width", type=int, default=640, help="planner camera width (default: 640)")
    p.add_argument("--height", type=int, default=480, help="planner camera height (default: 480)")
    p.add_argument("--no-noise", action="store_true", help="give the planner the clean depth render")
    p.add_argument("--frames", type=int, default=2, help="attempts of trial 0 to render frames of (default: 2; 0 = none)")
    p.add_argument("--out", required=True, help="output folder (resumes if it holds the same run)")
    p.set_defaults(func=run)


def cell_configs(args: argparse.Namespace) -> dict:
    """One :class:`CellConfig` per object set from the parsed arguments."""
    from pydantic import ValidationError

    from multicup.cell.config import CellConfig

    out = {}
    for objects in args.objects:
        try:
            out[objects] = CellConfig(
                objects=objects, count=args.count, gripper=args.gripper, wave_size=args.wave_size,
                objects_dir=Path(args.objects_dir) if args.objects_dir else None, affordance=args.affordance,
                max_attempts=args.max_attempts, width=args.width, height=args.height, noise=not args.no_noise,
                frames=args.frames, max_object_mass_kg=_mass_arg(args.max_object_mass),
            )
        except ValidationError as exc:
            raise settings_error(exc, "invalid simulate setting") from None
    return out


def _mass_arg(value: str):
    v = str(value).strip().lower()
    if v in ("auto", "none"):
        return "auto" if v == "auto" else None
    try:
        mass = float(v)
    except ValueError:
        raise InputError(f"--max-object-mass must be a number of kg, 'auto' or 'none', got {value!r}") from None
    if not mass > 0:
        raise InputError(f"--max-object-mass must be > 0, got {value!r}")
    return mass


def run(args: argparse.Namespace) -> int:
    """Entry point of ``multicup simulate``: parse, run :func:`multicup.cell.runner.run_benchmark`, print."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from multicup.cell.runner import RUN_FILES, run_benchmark
    from multicup.evaluation.table2 import write_report
    from multicup.outputs import check_output_folder

    for name in ("trials", "workers"):
        if getattr(args, name) < 1:
            raise InputError(f"--{name} must be >= 1, got {getattr(args, name)}")
    if args.seed < 0:
        raise InputError(f"--seed must be >= 0, got {args.seed}")
    if args.objects_dir and not Path(args.objects_dir).is_dir():
        raise InputError(f"--objects-dir not found: {args.objects_dir}")
    configs = cell_configs(args)
    check_output_folder(args.out, RUN_FILES, folders=("frames",))
    console = Console(stderr=True)
    stats = {"attempts": 0, "picked": 0}
    progress = Progress(TextColumn("simulate"), BarColumn(), MofNCompleteColumn(), TextColumn("trials"),
                        TimeElapsedColumn(), TextColumn("{task.fields[status]}"), console=console)
    task = None

    def on_start(n_done: int, n_todo: int) -> None:
        nonlocal task
        if n_done:
            console.print(f"resuming: {n_done} trials already finished, {n_todo} to run", highlight=False)
        progress.start()
        task = progress.add_task("trials", total=n_todo, status="")

    def on_attempt(rec: dict) -> None:
        stats["attempts"] += 1
        stats["picked"] += int(rec["objects_picked"])
        progress.update(task, status=f"{stats['attempts']} attempts, {stats['picked']} objects picked")

    def on_trial(summary: dict) -> None:
        progress.advance(task)
        console.print(
            f"{summary['objects']:>12} {summary['planner']:>11} trial {summary['trial']}: {summary['picked']}/"
            f"{summary['count']} picked in {summary['attempts']} attempts ({summary['successes']} ok), "
            f"{summary['stop_reason']}, sim {summary['sim_time_s']:.0f} s, wall {summary['wall_time_s']:.0f} s",
            highlight=False)

    t0 = time.perf_counter()
    try:
        result = run_benchmark(args.out, configs, planners=args.planner, trials=args.trials, seed=args.seed,
                               workers=args.workers, use_ray=args.ray, on_start=on_start, on_attempt=on_attempt,
                               on_trial=on_trial, report=write_report)
    finally:
        progress.stop()
    console.print(f"wrote {result.report} ({time.perf_counter() - t0:.0f} s)", highlight=False)
    return 0
