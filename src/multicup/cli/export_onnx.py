"""``multicup export-onnx``: export the network's weights to an ONNX graph for onnxruntime."""

from __future__ import annotations

import argparse


def register(sub) -> None:
    """Add the ``export-onnx`` sub-command to ``sub`` (an argparse subparsers action)."""
    p = sub.add_parser(
        "export-onnx",
        help="export the SG-U-Net++ weights to an ONNX graph (for onnxruntime)",
        description=(
            "Export torch weights (default: the bundled ones) to an ONNX graph, check it, and compare its logits "
            "with torch's on a synthetic frame. Give the .onnx file as --weights of `multicup plan`, `serve` or "
            "`affordance` to run it with onnxruntime (torch runs by default: it was not slower here). Needs the "
            "onnx package (pip install 'multicup[onnx]')."
        ),
    )
    p.add_argument("--out", required=True, metavar="FILE", help="the .onnx file to write")
    p.add_argument("--weights", default=None, metavar="FILE", help="torch weights (default: the bundled ones)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from multicup.affordance.onnx_model import export_checked
    from multicup.errors import InputError

    if not str(args.out).lower().endswith(".onnx"):
        raise InputError(f"--out must name a .onnx file, got {args.out!r}")
    res = export_checked(args.weights, args.out)
    print(f"wrote {res.path} ({res.size_bytes / 1e6:.2f} MB) from {res.weights}; logits equal torch's within "
          f"{res.max_abs_diff:.2e} on a {res.test_shape[1]}x{res.test_shape[0]} synthetic frame")
    return 0
