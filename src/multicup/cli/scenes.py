"""``multicup scenes generate``: a seeded, resumable synthetic bin-scene dataset (PyBullet).

Example::

    multicup scenes generate --n 2000 --out data/scenes --seed 0 --width 320 --height 240 \\
        --objects-dir /path/to/ycb --families box,sphere,ellipsoid,cylinder,ycb
    multicup scenes generate --n 2000 --out data/mixed --seed 0 --layout mixed   # half packed totes
    multicup scenes generate --n 500 --out data/table --seed 0 --layout table    # table tops, no tote
    multicup scenes generate --n 500 --out data/sur --seed 0 --surroundings      # neighbouring totes, far floor

Scene ``i`` depends only on ``(seed, i, settings)``, so an interrupted run resumes where it stopped
(scenes whose ``.npz`` and ``.json`` both exist are skipped) and ``--workers`` gives the same files.
The generator is :func:`multicup.sim.dataset.generate_dataset`; the format is described in
:mod:`multicup.datasets.synthetic` and ``docs/scenes.md``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from multicup.errors import InputError, settings_error
from multicup.sim.object_specs import ALL_FAMILIES, PRIMITIVE_FAMILIES


def register(subparsers) -> None:
    """Add the ``scenes`` command (with its ``generate`` action) to the top-level sub-parsers."""
    parser = subparsers.add_parser(
        "scenes", help="synthetic bin scenes (PyBullet)", description="Synthetic bin scenes rendered with PyBullet."
    )
    actions = parser.add_subparsers(dest="scenes_action", required=True, metavar="ACTION")
    g = actions.add_parser(
        "generate",
        help="generate (or resume) a seeded scene dataset",
        description="Generate scenes 0..N-1 into OUT; scenes already complete there are skipped.",
    )
    g.add_argument("--n", type=int, required=True, help="number of scenes (indices 0..N-1)")
    g.add_argument("--out", required=True, help="output folder")
    g.add_argument("--seed", type=int, default=0, help="dataset seed (>= 0), default 0")
    g.add_argument("--width", type=int, default=320, help="image width in pixels (default 320)")
    g.add_argument("--height", type=int, default=240, help="image height in pixels (default 240)")
    g.add_argument("--objects-dir", type=Path, default=None, help="folder of */model.urdf (e.g. the YCB data)")
    g.add_argument(
        "--families", default=None,
        help=f"comma-separated object families from {','.join(ALL_FAMILIES)} "
        "(default: the four primitives, plus ycb when --objects-dir is given)",
    )
    g.add_argument("--min-objects", type=int, default=5, help="fewest objects dropped per scene (default 5)")
    g.add_argument("--max-objects", type=int, default=15, help="most objects dropped per scene (default 15)")
    g.add_argument("--wall-height", type=_range, default=None, metavar="LO,HI",
                   help="bin wall height range in metres (default 0.12,0.15)")
    g.add_argument("--wall-slant", type=_range, default=None, metavar="LO,HI",
                   help="bin wall draft angle range in degrees, leaning outwards like a tapered tote (default 0,0)")
    g.add_argument("--camera-tilt", type=_range, default=None, metavar="LO,HI",
                   help="camera tilt from straight down, degrees (default 0,25)")
    g.add_argument("--camera-height", type=_range, default=None, metavar="LO,HI",
                   help="camera height above the bin floor, metres (default 0.5,0.9)")
    g.add_argument("--layout", default="drop", metavar="LAYOUT",
                   help="drop (random drops, default), packed (box SKUs in flush grids or touching fruit layers), "
                   "mixed (packed with probability --packed-probability per scene, else drop) or table (objects "
                   "on a table top, no tote; boxes packed with probability --packed-probability, else dropped)")
    g.add_argument("--packed-probability", type=float, default=0.5, metavar="P",
                   help="share of packed scenes with --layout mixed or table (default 0.5)")
    g.add_argument("--surroundings", action="store_true",
                   help="tote layouts: add neighbouring totes (their contents too), sometimes a table around the "
                   "totes and a floor 0.6-1.6 m below them with clutter (docs/scenes.md)")
    g.add_argument("--neighbour-contents", choices=("object", "background"), default="object",
                   help="with --surroundings: label the neighbouring totes' objects as objects (default) or as "
                   "background (-1)")
    g.add_argument("--focal-ref", type=float, default=None, metavar="F",
                   help="fx = F x width, times a draw in 0.95-1.05 (default 0.96: RealSense 640x480; "
                   "0.72 for a 1280x720 RealSense colour stream, e.g. with --width 320 --height 180)")
    g.add_argument("--no-noise", action="store_true", help="store the clean render as depth too")
    g.add_argument(
        "--renderer", choices=("tiny", "egl"), default="tiny",
        help="tiny (CPU TinyRenderer, default) or egl (EGL plugin, falls back to tiny if it fails to load)",
    )
    g.add_argument("--workers", type=int, default=1, help="parallel processes (default 1)")
    g.set_defaults(func=run_generate)


def _range(text: str) -> tuple[float, float]:
    """``"0.1,0.2"`` -> ``(0.1, 0.2)`` for the range options (argparse turns the error into a usage line)."""
    parts = [t.strip() for t in text.split(",")]
    try:
        lo, hi = (float(t) for t in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LO,HI (two numbers), got {text!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
        raise argparse.ArgumentTypeError(f"expected finite LO,HI with LO <= HI, got {text!r}")
    return lo, hi


def parse_families(text: str | None, objects_dir: Path | None) -> tuple[str, ...]:
    """``"box, ycb"`` -> ``("box", "ycb")``; ``None`` -> the primitives (plus ``ycb`` with an objects dir)."""
    if text is None:
        return PRIMITIVE_FAMILIES + (("ycb",) if objects_dir is not None else ())
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    if not names:
        raise InputError(f"--families must name at least one family, got {text!r}")
    return names


def config_from_args(args: argparse.Namespace):
    """Build the :class:`multicup.sim.scene_gen.SceneConfig` of a ``generate`` command line.

    Raises
    ------
    InputError
        For a missing objects folder or any setting the configuration refuses.
    """
    from pydantic import ValidationError

    from multicup.sim.scene_gen import SCENE_LAYOUTS, SceneConfig

    layout = getattr(args, "layout", "drop")
    if layout not in SCENE_LAYOUTS:
        raise InputError(f"--layout must be one of {', '.join(SCENE_LAYOUTS)}, got {layout!r}")
    packed_p = getattr(args, "packed_probability", 0.5)
    if not (math.isfinite(packed_p) and 0.0 <= packed_p <= 1.0):
        raise InputError(f"--packed-probability must lie in [0, 1], got {packed_p}")
    layout_keys = {} if layout == "drop" else {"layout": layout, "packed_probability": packed_p}
    if getattr(args, "surroundings", False):
        from multicup.sim.surroundings import SurroundingsConfig

        layout_keys["surroundings"] = SurroundingsConfig(contents_label=getattr(args, "neighbour_contents", "object"))
    elif getattr(args, "neighbour_contents", "object") != "object":
        raise InputError("--neighbour-contents needs --surroundings")
    focal_ref = getattr(args, "focal_ref", None)
    if focal_ref is not None:
        if not (math.isfinite(focal_ref) and focal_ref > 0):
            raise InputError(f"--focal-ref must be a number > 0, got {focal_ref}")
        layout_keys["focal_ref"] = focal_ref
    objects_dir = args.objects_dir
    if objects_dir is not None:
        objects_dir = Path(objects_dir).expanduser()
        if not objects_dir.is_dir():
            raise InputError(f"--objects-dir not found: {objects_dir}")
        objects_dir = objects_dir.resolve()
    families = parse_families(args.families, objects_dir)
    ranges = {
        "bin_wall_height_range_m": getattr(args, "wall_height", None),
        "bin_wall_slant_range_deg": getattr(args, "wall_slant", None),
        "camera_tilt_range_deg": getattr(args, "camera_tilt", None),
        "camera_height_range_m": getattr(args, "camera_height", None),
    }
    try:
        return SceneConfig(
            **{k: v for k, v in ranges.items() if v is not None},
            **layout_keys,
            width=args.width,
            height=args.height,
            families=families,
            objects_dir=objects_dir,
            n_objects=(args.min_objects, args.max_objects),
            noise=not args.no_noise,
            renderer=args.renderer,
        )
    except ValidationError as exc:
        raise settings_error(exc, "invalid scene setting", InputError) from None


def run_generate(args: argparse.Namespace) -> int:
    """The ``scenes generate`` action: parse, generate with a progress bar, print a summary."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from multicup.outputs import check_output_folder
    from multicup.sim.dataset import generate_dataset

    for name in ("n", "workers"):
        if getattr(args, name) < 1:
            raise InputError(f"--{name} must be >= 1, got {getattr(args, name)}")
    if args.seed < 0:
        raise InputError(f"--seed must be >= 0, got {args.seed}")
    config = config_from_args(args)
    check_output_folder(args.out, ("manifest.json",))
    console = Console(stderr=True)
    # Refreshed by hand between scenes: PyBullet's output is silenced at file-descriptor level while it
    # runs, and a background refresh during that time would be lost.
    progress = Progress(
        TextColumn("scenes"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[rate]}"),
        TimeElapsedColumn(), TextColumn("eta"), TimeRemainingColumn(), console=console, auto_refresh=False,
    )
    task = None
    total_s = [0.0, 0]

    def on_start(n_todo: int, n_skipped: int) -> None:
        nonlocal task
        if n_skipped:
            console.print(f"resuming: {n_skipped} of {args.n} scenes already complete in {args.out}")
        task = progress.add_task("scenes", total=n_todo, rate="")
        progress.refresh()

    def on_scene(index: int, seconds: float) -> None:
        total_s[0] += seconds
        total_s[1] += 1
        progress.update(task, advance=1, rate=f"{total_s[0] / total_s[1]:.2f} s/scene", refresh=True)

    with progress:
        summary = generate_dataset(
            args.out, args.n, args.seed, config, workers=args.workers, on_scene=on_scene, on_start=on_start
        )
    Console().print(
        f"{len(summary.generated)} scenes generated, {summary.skipped} already complete, "
        f"{summary.mean_seconds:.3f} s/scene ({config.width}x{config.height}) -> {summary.out_dir}"
    )
    return 0
