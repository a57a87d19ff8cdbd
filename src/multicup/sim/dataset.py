"""A seeded, resumable synthetic bin-scene dataset: scenes ``0..n-1`` of a seed written to a folder.

Scene ``i`` depends only on ``(seed, i, settings)`` (:func:`multicup.sim.scene.generate_scene`), so an
interrupted run resumes where it stopped (scenes whose ``.npz`` and ``.json`` both exist are skipped) and
any number of worker processes gives the same files. The format is described in
:mod:`multicup.datasets.synthetic` and ``docs/scenes.md``; ``multicup scenes generate`` runs this.
"""

from __future__ import annotations

import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Callable, Sequence

from multicup.datasets.synthetic import ensure_manifest, missing_indices, write_scene
from multicup.errors import InputError
from multicup.outputs import check_output_folder
from multicup.sim.objects import load_ycb_catalog
from multicup.sim.scene import SceneConfig, generate_scene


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
    out.mkdir(parents=True, exist_ok=True)
    ensure_manifest(out, {"seed": seed, "config": config.model_dump(mode="json")})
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
    pool = ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=get_context("spawn"))
    try:
        pending = {pool.submit(_generate_one, out, seed, i, config, catalog) for i in todo}
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                done(*f.result())
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    summary.generated.sort()
    return summary
