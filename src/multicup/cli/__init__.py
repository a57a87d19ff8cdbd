"""The ``multicup`` command line: parse, call the library, print, exit code.

Each sub-command lives in its own module under :mod:`multicup.cli` and exposes
``register(subparsers)``, which adds its parser and sets ``func`` to a callable ``(args) -> int``.
Errors a user can cause (:class:`multicup.errors.MulticupError`) are printed as one line on stderr
with exit code 2; argparse usage errors also exit with 2.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from multicup.errors import MulticupError
from multicup.workers import Terminated, terminate_like_interrupt

# Sub-command modules, in the order `multicup --help` lists them.
_COMMAND_MODULES = ("demo", "plan", "view", "serve", "bench", "scenes", "affordance", "evaluate", "evaluate_model", "simulate",
                    "calibrate", "label_frames", "export_onnx")


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every sub-command registered."""
    parser = argparse.ArgumentParser(
        prog="multicup",
        description="Grasp planning for multi-suction-cup vacuum grippers (bin picking).",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details to stderr")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in _COMMAND_MODULES:
        importlib.import_module(f"multicup.cli.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        with terminate_like_interrupt():  # SIGTERM stops a command as Ctrl-C does (serve sets its own handlers)
            return int(args.func(args) or 0)
    except MulticupError as exc:
        print(f"multicup {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except Terminated:
        print(f"multicup {args.command}: terminated (SIGTERM); rerun the same command to resume", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f"multicup {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
