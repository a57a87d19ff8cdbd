"""The picking benchmark's runner: trials as jobs, in this process, a process pool or Ray, resumable.

A run folder ``DIR`` holds ``run.json`` (the run's settings), ``attempts.jsonl`` (every attempt record,
appended as the attempt ends), ``trials.jsonl`` (every finished trial) and ``report.md`` (written at the
end by the caller's ``report``, :mod:`multicup.evaluation.table2`); frames of trial 0 go to
``DIR/frames``. Running the same settings into the same folder again resumes: finished trials are kept,
unfinished ones start over, and a folder that holds another run is refused
(:func:`multicup.cell.run_folder.prepare_resume`). Every trial
is deterministic in its :class:`~multicup.cell.trial.TrialSpec`, so the records are the same for any
number of workers, with or without Ray (except the measured times).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping, Sequence

from multicup.cell.config import PLANNERS, CellConfig
from multicup.cell.run_folder import RUN_FORMAT, prepare_resume
from multicup.cell.trial import TrialSpec, run_trial
from multicup.errors import InputError
from multicup.outputs import append_jsonl, check_output_folder, run_lock
from multicup.workers import die_with_parent, stop_pool

log = logging.getLogger(__name__)


#: The files of a run folder (checked before any work: none of them may be a folder).
RUN_FILES = ("run.json", "attempts.jsonl", "trials.jsonl", "report.md", "timing.md")


@dataclass
class RunSummary:
    """What a :func:`run_benchmark` call did: ``resumed`` trials were already in the folder."""

    out_dir: Path
    report: Path | None
    resumed: int
    ran: int


def run_settings(configs: Mapping[str, CellConfig]) -> dict:
    """The settings a run folder records (``run.json``): the configs' common settings and the counts."""
    any_cfg = next(iter(configs.values()))
    s = any_cfg.model_dump(mode="json", exclude={"objects", "count", "frames"})
    s["counts"] = {k: c.n_objects for k, c in configs.items()}
    return s


def build_jobs(configs: Mapping[str, CellConfig], planners: Sequence[str], trials: int, seed: int,
               done: set = frozenset()) -> list[TrialSpec]:
    """The trials still to run, in order (object set, trial, planner); ``done`` holds finished
    ``(objects, planner, trial)`` keys."""
    jobs = []
    for objects, cfg in configs.items():
        for t in range(trials):
            for planner in planners:
                if (objects, planner, t) not in done:
                    jobs.append(TrialSpec(planner, t, seed, cfg))
    return jobs


def run_benchmark(
    out_dir: str | Path,
    configs: Mapping[str, CellConfig],
    *,
    planners: Sequence[str] = PLANNERS,
    trials: int = 1,
    seed: int = 0,
    workers: int = 1,
    use_ray: bool = False,
    on_start: Callable[[int, int], None] | None = None,
    on_attempt: Callable[[dict], None] | None = None,
    on_trial: Callable[[dict], None] | None = None,
    report: Callable[[Path], Path] | None = None,
) -> RunSummary:
    """Run (or resume) the picking trials of every object set and planner into ``out_dir``.

    Parameters
    ----------
    out_dir : path
        The run folder (see the module docstring).
    configs : mapping of object set -> CellConfig
        One config per object set (they differ only in ``objects`` and ``count``).
    planners : sequence of "single" | "multi", keyword-only
    trials : int >= 1, keyword-only
        Trials per object set and planner.
    seed : int >= 0, keyword-only
        The run seed; trial ``t`` of a set draws from ``(seed, t, set)``.
    workers : int >= 1, keyword-only
        Parallel trial processes (or Ray CPUs).
    use_ray : bool, keyword-only
        Run the trials as Ray tasks (needs the ``ray`` extra); their records are written when each trial
        ends instead of as each attempt ends.
    on_start : callable, optional, keyword-only
        ``on_start(n_resumed, n_to_run)`` once the folder is read.
    on_attempt, on_trial : callable, optional, keyword-only
        Called with each attempt record and each trial summary (JSON-ready dicts) after it is written.
    report : callable, optional, keyword-only
        ``report(out_dir) -> path``, run at the end while the folder is locked; ``multicup simulate``
        passes :func:`multicup.evaluation.table2.write_report` (the cell does not import evaluation).

    Returns
    -------
    RunSummary

    Raises
    ------
    InputError
        Bad arguments, or a folder that holds another run.
    ConfigError, ModelError
        A bad gripper, or a missing network when an object set uses the ``model`` affordance.
    """
    if not configs:
        raise InputError("configs must hold at least one object set")
    for name, value, low in (("trials", trials, 1), ("workers", workers, 1), ("seed", seed, 0)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise InputError(f"{name} must be an integer >= {low}, got {value!r}")
    bad = [p for p in planners if p not in PLANNERS]
    if bad or not planners:
        raise InputError(f"planners must be some of {PLANNERS}, got {list(planners)}")
    out = check_output_folder(out_dir, RUN_FILES, what="out_dir", folders=("frames",))
    first = next(iter(configs.values()))
    first.load_gripper()  # fail early on a bad gripper
    if any(c.affordance == "model" for c in configs.values()):
        from multicup.affordance.source import affordance_fn

        affordance_fn("model")  # fail early if the network or its weights are missing
    with run_lock(out, "simulate run"):
        done = prepare_resume(out, {"format": RUN_FORMAT, "seed": seed, "settings": run_settings(configs)})
        jobs = build_jobs(configs, planners, trials, seed, done)
        if on_start is not None:
            on_start(len(done), len(jobs))
        attempts_path, trials_path = out / "attempts.jsonl", out / "trials.jsonl"

        def attempt_done(rec: dict) -> None:
            append_jsonl(attempts_path, rec)
            if on_attempt is not None:
                on_attempt(rec)

        def trial_done(summary: dict) -> None:
            append_jsonl(trials_path, summary)
            if on_trial is not None:
                on_trial(summary)

        if use_ray:
            _run_ray(jobs, out, workers, attempt_done, trial_done)
        elif workers == 1 or len(jobs) <= 1:
            for spec in jobs:
                res = run_trial(spec, attempt_done, frames_dir=_frames_dir(spec, out))
                trial_done(res.summary())
        else:
            _run_pool(jobs, out, workers, attempt_done, trial_done)
        return RunSummary(out, report(out) if report is not None else None, len(done), len(jobs))


def _frames_dir(spec: TrialSpec, out: Path) -> str | None:
    """Frames are rendered of trial 0 only (and not at all with ``frames = 0``)."""
    return str(out / "frames") if spec.trial == 0 and spec.config.frames > 0 else None


def _run_collect(spec: TrialSpec, out: Path):
    """Run a trial and return (summary, records): the form a Ray task hands back."""
    res = run_trial(spec, frames_dir=_frames_dir(spec, out))
    return res.summary(), res.records


def _limit_threads(n: int) -> None:
    """Pool worker initialiser: at most ``n`` torch threads per trial process, so that parallel trials
    do not oversubscribe the cores with the network's (``affordance = model``) intra-op threads."""
    os.environ["OMP_NUM_THREADS"] = str(n)
    try:
        import torch
    except ImportError:
        return
    torch.set_num_threads(n)


def _run_streaming(spec: TrialSpec, out: Path, queue):
    """Pool worker: run a trial, sending each attempt record to ``queue`` as it ends."""
    res = run_trial(spec, lambda rec: queue.put(("attempt", rec)), frames_dir=_frames_dir(spec, out))
    return res.summary()


def _run_pool(jobs, out, workers, on_attempt, on_trial) -> None:
    import multiprocessing as mp
    import queue as queue_mod
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from multiprocessing.managers import SyncManager

    ctx = mp.get_context("spawn")
    manager = SyncManager(ctx=ctx)
    manager.start(die_with_parent, (os.getpid(),))  # (its server process must not outlive us either)
    with manager:
        q = manager.Queue()
        threads = max(1, (os.cpu_count() or 1) // workers)
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=die_with_parent,
                                 initargs=(os.getpid(), _limit_threads, threads)) as pool:
            pending = {pool.submit(_run_streaming, spec, out, q) for spec in jobs}
            try:
                while pending:
                    finished, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                    _drain(q, on_attempt, queue_mod)
                    for f in finished:
                        _drain(q, on_attempt, queue_mod)
                        on_trial(f.result())
                _drain(q, on_attempt, queue_mod)
            except BaseException:
                # Ctrl-C (or an error) in the parent: stop the trial processes now; their unfinished
                # trials have no trials.jsonl line and run again on resume
                stop_pool(pool)
                raise


def _drain(q, on_attempt, queue_mod) -> None:
    while True:
        try:
            _, rec = q.get_nowait()
        except queue_mod.Empty:
            return
        on_attempt(rec)


def _run_ray(jobs, out, workers, on_attempt, on_trial) -> None:
    """Ray tasks: each returns its records at the end of its trial (written then, not streamed)."""
    try:
        import ray
    except ImportError:
        raise InputError("running trials on Ray needs Ray: pip install multicup[ray]") from None
    if not ray.is_initialized():
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    task = ray.remote(_run_collect)
    pending = [task.remote(spec, out) for spec in jobs]
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        summary, records = ray.get(ready[0])
        for rec in records:
            on_attempt(rec)
        on_trial(summary)
