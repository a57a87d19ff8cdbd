"""``multicup serve``: the planning service on a ZeroMQ REP socket until SIGINT or SIGTERM (exit 0).

The network is loaded once at start, and on glibc the process keeps the memory it frees for the next
request (:mod:`multicup.service.allocator`); each request is one msgpack map (``docs/integration.md``,
:mod:`multicup.service.wire`); the client is :class:`multicup.service.client.Client`. The service is
:mod:`multicup.service`.
"""

from __future__ import annotations

import argparse
import sys


def register(sub) -> None:
    p = sub.add_parser("serve", help="serve plans over ZeroMQ (a long-running planning service)", description=__doc__)
    p.add_argument("--bind", default="tcp://127.0.0.1:5557", help="ZeroMQ address to bind (default: tcp://127.0.0.1:5557)")
    p.add_argument("--gripper", default="two-cup", help="default gripper of plan requests: a bundled preset or a YAML file (default: two-cup)")
    p.add_argument("--weights", default=None, help="network weights (default: the shipped ones)")
    p.add_argument("--max-message-mb", type=float, default=256.0,
                   help="largest request in MB; ZeroMQ drops the connection of a larger one (default: 256)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from multicup.errors import InputError
    from multicup.service.server import run_service

    if not args.max_message_mb > 0:
        raise InputError(f"--max-message-mb must be > 0, got {args.max_message_mb}")
    run_service(args.bind, args.gripper, weights=args.weights, max_message_bytes=int(args.max_message_mb * 1024 * 1024),
                log=lambda line: print(f"multicup serve: {line}", file=sys.stderr, flush=True))
    return 0
