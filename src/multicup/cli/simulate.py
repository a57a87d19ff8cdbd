"""``multicup simulate``: picking trials in the simulated cell (paper Table 2) for both planners.

Every attempt is appended to ``DIR/attempts.jsonl`` as it ends and every finished trial to
``DIR/trials.jsonl``; running the same command again resumes (unfinished trials start over).
``DIR/report.md`` is rewritten at the end. See ``docs/simulation.md``.
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from pathlib import Path

from multicup.errors import ConfigError, InputError

log = logging.getLogger(__name__)


def register(sub) -> None:
    """Add the ``simulate`` parser to ``sub`` (an argparse sub-parsers object)."""
    p = sub.add_parser("simulate", help="picking trials in the simulated cell (Table 2)", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--objects", nargs="+", default=["boxes"], choices=["boxes", "fruits", "daily"],
                   help="object sets (default: boxes)")
    p.add_argument("--planner", nargs="+", default=["single", "multi"], choices=["single", "multi"],
                   help="planners (default: single multi)")
    p.add_argument("--gripper", default="two-cup", help="bundled gripper (two-cup, two-cup-wide, four-cup) or YAML file (default: two-cup)")
    p.add_argument("--count", type=int, default=None, help="objects per trial (default: 50 / 50 / 51)")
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

    from multicup.cell.picking import CellConfig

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
            err = exc.errors()[0]
            raise ConfigError(f"invalid simulate setting {'.'.join(map(str, err['loc']))}: {err['msg']}") from None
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


def _settings(configs: dict) -> dict:
    any_cfg = next(iter(configs.values()))
    s = any_cfg.model_dump(mode="json", exclude={"objects", "count", "frames"})
    s["counts"] = {k: c.n_objects for k, c in configs.items()}
    return s


def build_jobs(args: argparse.Namespace, configs: dict, done: set) -> list:
    """The trials still to run, in order (object set, trial, planner)."""
    from multicup.cell.picking import TrialSpec

    jobs = []
    for objects, cfg in configs.items():
        for t in range(args.trials):
            for planner in args.planner:
                if (objects, planner, t) not in done:
                    jobs.append(TrialSpec(planner, t, args.seed, cfg))
    return jobs


def _run_collect(spec, frames_dir):
    """Run a trial and return (summary, records): the form a Ray task or a pool worker hands back."""
    from multicup.cell.picking import run_trial

    res = run_trial(spec, frames_dir=frames_dir if spec.trial == 0 else None)
    return res.summary(), res.records


def _limit_threads(n: int) -> None:
    """Pool worker initialiser: at most ``n`` torch threads per trial process, so that parallel trials
    do not oversubscribe the cores with the network's (``--affordance model``) intra-op threads."""
    os.environ["OMP_NUM_THREADS"] = str(n)
    try:
        import torch
    except ImportError:
        return
    torch.set_num_threads(n)


def _run_streaming(spec, frames_dir, queue):
    """Pool worker: run a trial, sending each attempt record to ``queue`` as it ends."""
    from multicup.cell.picking import run_trial

    res = run_trial(spec, lambda rec: queue.put(("attempt", rec)), frames_dir=frames_dir if spec.trial == 0 else None)
    return res.summary()


def run(args: argparse.Namespace) -> int:
    """Entry point of ``multicup simulate``."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from multicup.cell.report import RUN_FORMAT, append_jsonl, prepare_resume, write_report

    for name in ("trials", "workers"):
        if getattr(args, name) < 1:
            raise InputError(f"--{name} must be >= 1, got {getattr(args, name)}")
    if args.seed < 0:
        raise InputError(f"--seed must be >= 0, got {args.seed}")
    if args.objects_dir and not Path(args.objects_dir).is_dir():
        raise InputError(f"--objects-dir not found: {args.objects_dir}")
    configs = cell_configs(args)
    next(iter(configs.values())).load_gripper()  # fail early on a bad gripper
    if args.affordance == "model":
        from multicup.cell.picking import learned_affordance_fn

        learned_affordance_fn()  # fail early if the network or its weights are missing
    out = Path(args.out)
    done = prepare_resume(out, {"format": RUN_FORMAT, "seed": args.seed, "settings": _settings(configs)})
    jobs = build_jobs(args, configs, done)
    frames_dir = str(out / "frames") if args.frames > 0 else None
    console = Console(stderr=True)
    if done:
        console.print(f"resuming: {len(done)} trials already finished, {len(jobs)} to run", highlight=False)
    attempts_path, trials_path = out / "attempts.jsonl", out / "trials.jsonl"
    stats = {"attempts": 0, "picked": 0}

    def on_attempt(rec: dict) -> None:
        append_jsonl(attempts_path, rec)
        stats["attempts"] += 1
        stats["picked"] += int(rec["objects_picked"])
        progress.update(task, status=f"{stats['attempts']} attempts, {stats['picked']} objects picked")

    def on_trial(summary: dict) -> None:
        append_jsonl(trials_path, summary)
        progress.advance(task)
        console.print(
            f"{summary['objects']:>6} {summary['planner']:>6} trial {summary['trial']}: {summary['picked']}/"
            f"{summary['count']} picked in {summary['attempts']} attempts ({summary['successes']} ok), "
            f"{summary['stop_reason']}, sim {summary['sim_time_s']:.0f} s, wall {summary['wall_time_s']:.0f} s",
            highlight=False)

    t0 = time.perf_counter()
    with Progress(TextColumn("simulate"), BarColumn(), MofNCompleteColumn(), TextColumn("trials"),
                  TimeElapsedColumn(), TextColumn("{task.fields[status]}"), console=console) as progress:
        task = progress.add_task("trials", total=len(jobs), status="")
        if args.ray:
            _run_ray(jobs, frames_dir, args.workers, on_attempt, on_trial)
        elif args.workers == 1 or len(jobs) <= 1:
            from multicup.cell.picking import run_trial

            for spec in jobs:
                res = run_trial(spec, on_attempt, frames_dir=frames_dir if spec.trial == 0 else None)
                on_trial(res.summary())
        else:
            _run_pool(jobs, frames_dir, args.workers, on_attempt, on_trial)
    path = write_report(out)
    console.print(f"wrote {path} ({time.perf_counter() - t0:.0f} s)", highlight=False)
    return 0


def _run_pool(jobs, frames_dir, workers, on_attempt, on_trial) -> None:
    import multiprocessing as mp
    import queue as queue_mod
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    ctx = mp.get_context("spawn")
    with ctx.Manager() as manager:
        q = manager.Queue()
        threads = max(1, (os.cpu_count() or 1) // workers)
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_limit_threads, initargs=(threads,)) as pool:
            pending = {pool.submit(_run_streaming, spec, frames_dir, q) for spec in jobs}
            while pending:
                finished, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                _drain(q, on_attempt, queue_mod)
                for f in finished:
                    _drain(q, on_attempt, queue_mod)
                    on_trial(f.result())
            _drain(q, on_attempt, queue_mod)


def _drain(q, on_attempt, queue_mod) -> None:
    while True:
        try:
            kind, rec = q.get_nowait()
        except queue_mod.Empty:
            return
        on_attempt(rec)


def _run_ray(jobs, frames_dir, workers, on_attempt, on_trial) -> None:
    """Ray tasks: each returns its records at the end of its trial (written then, not streamed)."""
    try:
        import ray
    except ImportError:
        raise InputError("--ray needs Ray: pip install multicup[ray]") from None
    if not ray.is_initialized():
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    task = ray.remote(_run_collect)
    pending = [task.remote(spec, frames_dir) for spec in jobs]
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        summary, records = ray.get(ready[0])
        for rec in records:
            on_attempt(rec)
        on_trial(summary)
