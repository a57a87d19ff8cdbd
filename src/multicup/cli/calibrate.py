"""``multicup calibrate-seals``: calibrate the planner's seal check on the cell's outcomes.

Reads the attempt records of one or more ``multicup simulate`` runs (validation seeds, never the seeds
a report uses; ``--planner multi-j``, whose cups are never switched off), fits the probability
that a cup seals from its ring's measurements at each probed ring radius, keeps the radius that fits
best, and writes ``calibration.json``, ``calibration_data.csv``, ``calibration.md`` and
``calibration.png`` into ``--out``. The printed values are the ones to put into ``PlannerConfig``
(``seal_rim_fraction`` and ``seal_logit_*``). See ``docs/sealing.md``; the library function is
:func:`multicup.cell.calibration.write_calibration`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from multicup.errors import InputError


def register(sub) -> None:
    """Add the ``calibrate-seals`` parser to ``sub`` (an argparse sub-parsers object)."""
    p = sub.add_parser("calibrate-seals", help="calibrate the seal score on simulated picking runs",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run folders of multicup simulate (with attempts.jsonl)")
    p.add_argument("--out", required=True, help="folder for calibration.json, .md and .png")
    p.set_defaults(func=run)


def run(args) -> int:
    """Parse, call :func:`multicup.cell.calibration.write_calibration`, print the fit."""
    from multicup.cell.calibration import write_calibration
    from multicup.outputs import check_output_folder

    for d in args.runs:
        if not Path(d).is_dir():
            raise InputError(f"run folder not found: {d}")
    check_output_folder(args.out, ("calibration.json", "calibration_data.csv", "calibration.md", "calibration.png"))
    c = write_calibration(args.runs, args.out)
    from multicup.cell.calibration import CONFIG_KEYS

    keys = ("seal_rim_fraction", *CONFIG_KEYS)
    print(" ".join(f"{k}={c[k]:.4g}" for k in keys) + f" ({c['cups']} cups; wrote {args.out})")
    return 0
