"""``multicup label-frames``: render hand-made polygon label specs into label PNGs and overlays."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub) -> None:
    """Add the ``label-frames`` sub-command to ``sub`` (an argparse subparsers action)."""
    p = sub.add_parser(
        "label-frames",
        help="render the hand-made label specs of a set of real frames into label PNGs",
        description=(
            "Render every <name>.yaml spec of a labels folder's frames.yaml into <name>.instances.png (uint16 object "
            "ids) and <name>.support.png (uint8: 1 support surface, 2 container), written beside the specs, and an "
            "overlay picture per frame for checking by eye."
        ),
    )
    p.add_argument("--labels", required=True, metavar="DIR", help="labels folder, e.g. data/labels/realsense_totes")
    p.add_argument("--path", required=True, metavar="DIR", help="frames folder the manifest's paths are relative to")
    p.add_argument("--overlays", default=None, metavar="DIR",
                   help="folder of the overlay pictures (default: runs/labels/<labels folder name>/)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from multicup.errors import InputError
    from multicup.evaluation.labelset import label_set

    labels = Path(args.labels)
    if not labels.is_dir():
        raise InputError(f"--labels {labels} is not a folder")
    if not Path(args.path).is_dir():
        raise InputError(f"--path {args.path} is not a folder")
    overlays = Path(args.overlays) if args.overlays else Path("runs") / "labels" / labels.resolve().name
    for res in label_set(labels, args.path, overlays):
        sizes = ", ".join(str(int(n)) for n in res.object_pixels)
        print(f"{res.name}: {len(res.object_pixels)} objects (pixels {sizes}), {res.labels.refined} pixels refined, "
              f"overlay {res.overlay}")
    return 0
