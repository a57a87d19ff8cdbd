"""A seeded, resumable synthetic bin-scene dataset: scenes ``0..n-1`` of a seed written to a folder.

Scene ``i`` depends only on ``(seed, i, settings)`` (:func:`multicup.sim.scene_gen.generate_scene`), so an
interrupted run resumes where it stopped (scenes whose ``.npz`` and ``.json`` both exist and are whole are
skipped; cut-off ones and the temporaries of killed writers are removed first, with a warning) and any
number of worker processes gives the same files. One run at a time writes into a folder (a lock); Ctrl-C
stops the workers at once. The format is described in
:mod:`multicup.datasets.synthetic` and ``docs/scenes.md``; ``multicup scenes generate`` runs this.
"""

from __future__ import annotations

import logging
import os
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Callable, Sequence

from multicup.datasets.synthetic import damaged_indices, ensure_manifest, missing_indices, scene_paths, write_scene
from multicup.errors import InputError
from multicup.outputs import check_output_folder, remove_stale_temporaries, run_lock
from multicup.sim.object_specs import load_ycb_catalog
from multicup.sim.scene_gen import SceneConfig, generate_scene
from multicup.workers import die_with_parent, stop_pool

log = logging.getLogger(__name__)


@dataclass
class GenerateSummary:
    """What a :func:`generate_dataset` run did; ``seconds`` = compute time per generated scene."""

    out_dir: Path
    n: int
    generated: list[int] = field(default_factory=list)
    skipped: int = 0
    seconds: list[float] = field(default_factory=list)

    @property
    def mean_seconds(self) -> float:
        """Mean generate-and-write time per generated scene, seconds (0 if none)."""
        return sum(self.seconds) / len(self.seconds) if self.seconds else 0.0


def _generate_one(out_dir: Path, seed: int, index: int, config: SceneConfig, catalog) -> tuple[int, float]:
    """Generate and write one scene (a pool worker's job); returns (index, seconds)."""
    t0 = time.perf_counter()
    write_scene(out_dir, generate_scene(seed, index, config, catalog=catalog))
    return index, time.perf_counter() - t0


def generate_dataset(
    out_dir: str | Path,
    n: int,
    seed: int,
    config: SceneConfig,
    *,
    workers: int = 1,
    on_scene: Callable[[int, float], None] | None = None,
    on_start: Callable[[int, int], None] | None = None,
) -> GenerateSummary:
    """Generate the missing scenes among ``0..n-1`` into ``out_dir`` (resumable).

    Parameters
    ----------
    out_dir : path
        Created if needed; holds ``manifest.json`` and ``scene_{index:05d}.npz/.json``.
    n : int, >= 1
    seed : int, >= 0
    config : SceneConfig
    workers : int, keyword-only
        Processes; scenes are the same for any number.
    on_scene : callable, optional, keyword-only
        ``on_scene(index, seconds)`` after each scene is written.
    on_start : callable, optional, keyword-only
        ``on_start(n_todo, n_skipped)`` once the missing scenes are known.

    Returns
    -------
    GenerateSummary

    Raises
    ------
    InputError
        For bad ``n``, ``seed`` or ``workers``, an output path that is a file, an unreadable objects
        folder, or a folder that holds scenes made with other settings.
    """
    for name, value, low in (("n", n, 1), ("seed", seed, 0), ("workers", workers, 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise InputError(f"{name} must be an integer >= {low}, got {value!r}")
    out = check_output_folder(out_dir, ("manifest.json",), what="out_dir")
    catalog: Sequence = load_ycb_catalog(config.objects_dir) if "ycb" in config.families else ()
    with run_lock(out, "scenes generate"):
        ensure_manifest(out, {"seed": seed, "config": config.model_dump(mode="json")})
        summary = _generate_locked(out, n, seed, config, catalog, workers, on_scene, on_start)
    summary.generated.sort()
    return summary


def _repair(out: Path, n: int) -> None:
    """Before a resume (under the run lock): remove the temporaries of killed writers and the scenes whose
    files are not whole, so that they are generated again."""
    for p in remove_stale_temporaries(out):
        log.warning("removed %s, left by an interrupted run", p.name)
    for i in damaged_indices(out, n):
        for p in scene_paths(out, i):
            p.unlink(missing_ok=True)
        log.warning("scene %d in %s was damaged (cut-off or unreadable file); generating it again", i, out)


def _generate_locked(out: Path, n: int, seed: int, config: SceneConfig, catalog, workers: int,
                     on_scene, on_start) -> GenerateSummary:
    _repair(out, n)
    todo = missing_indices(out, n)
    summary = GenerateSummary(out_dir=out, n=n, skipped=n - len(todo))
    if on_start is not None:
        on_start(len(todo), summary.skipped)

    def done(index: int, seconds: float) -> None:
        summary.generated.append(index)
        summary.seconds.append(seconds)
        if on_scene is not None:
            on_scene(index, seconds)

    if workers == 1 or len(todo) <= 1:
        for i in todo:
            done(*_generate_one(out, seed, i, config, catalog))
        return summary
    pool = ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=get_context("spawn"),
                               initializer=die_with_parent, initargs=(os.getpid(),))
    try:
        pending = {pool.submit(_generate_one, out, seed, i, config, catalog) for i in todo}
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                done(*f.result())
    except BaseException:
        # Ctrl-C (or an error) in the parent: stop the workers now instead of letting them finish the queue;
        # a worker killed mid-write leaves only a temporary, removed by the next run
        stop_pool(pool)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    summary.generated.sort()
    return summary


