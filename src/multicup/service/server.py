"""The ZeroMQ loop of ``multicup serve``: a REP socket that hands each message to
:meth:`multicup.service.handler.PlanService.handle` and sends its reply.

* One request is served at a time (the planner uses both cores); concurrent clients queue fairly.
* A message is a map and, optionally, arrays in frames of their own after it (:mod:`multicup.service.wire`).
  A frame larger than ``max_message_bytes`` never reaches the service: ZeroMQ drops the connection that
  sent it, and the sender's request times out. A message whose frames together exceed it, or with more
  than ``multicup.service.wire.MAX_FRAMES`` frames after its map, gets an error reply; its frames are read one at
  a time and, past the limit, dropped.
* :func:`serve` returns when ``stop`` is set. :func:`run_service` (what ``multicup serve`` runs) sets it
  on SIGINT and SIGTERM. The socket is polled every ``poll_ms``, so the service stops within that time of
  the signal, or after the request in progress.
"""

from __future__ import annotations

import logging
import signal
import threading
from typing import Callable

from multicup.errors import MulticupError
from multicup.service.handler import PlanService
from multicup.service.wire import MAX_FRAMES, error_reply, pack

#: Largest request accepted by default (bytes): a 4000x3000 float32 depth with an affordance map.
MAX_MESSAGE_BYTES = 256 * 1024 * 1024


def _zmq():
    try:
        import zmq
    except ImportError:
        raise MulticupError("multicup serve needs pyzmq and msgpack: pip install 'multicup[serve]'") from None
    return zmq


def serve(bind: str, service: PlanService, stop: threading.Event, *, log: Callable[[str], None] | None = None,
          poll_ms: int = 100, max_message_bytes: int = MAX_MESSAGE_BYTES,
          ready: threading.Event | None = None) -> int:
    """Serve ``service`` on ``bind`` (e.g. ``tcp://127.0.0.1:5557``) until ``stop`` is set; returns the
    number of requests answered (``log``: where the start and stop lines go, default the module's logger).
    Raises MulticupError when the address cannot be bound."""
    log = log or logging.getLogger(__name__).info
    zmq = _zmq()
    ctx = zmq.Context()
    sock = ctx.socket(zmq.REP)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.MAXMSGSIZE, int(max_message_bytes))
    try:
        sock.bind(bind)
    except zmq.ZMQError as exc:
        sock.close(0)
        ctx.term()
        raise MulticupError(f"cannot listen on {bind!r}: {exc}") from None
    endpoint = sock.getsockopt_string(zmq.LAST_ENDPOINT)
    log(f"listening on {endpoint}")
    if ready is not None:
        ready.set()
    answered = 0
    poller = zmq.Poller()
    poller.register(sock, zmq.POLLIN)
    try:
        while not stop.is_set():
            if not dict(poller.poll(poll_ms)):
                continue
            frames, problem = _receive(sock, zmq, max_message_bytes)
            if problem is not None:
                reply = pack(error_reply("MalformedMessage", problem))
            else:
                reply = service.handle(frames[0].buffer, [f.buffer for f in frames[1:]])
            sock.send(reply)
            del frames  # (after the reply: freeing the request's buffers is not on the client's clock)
            answered += 1
    finally:
        sock.close(0)
        ctx.term()
    log(f"stopped after {answered} requests")
    return answered


def run_service(bind: str, gripper: str = "two-cup", *, weights=None, max_message_bytes: int = MAX_MESSAGE_BYTES,
                log: Callable[[str], None] | None = None) -> int:
    """Run the planning service of ``multicup serve`` in this process until SIGINT or SIGTERM: keep freed
    memory (:mod:`multicup.service.allocator`), load the network once (:class:`PlanService` with the
    default ``gripper`` and ``weights``), then :func:`serve` on ``bind``. Returns the number of requests
    answered. Must run in the main thread (it installs the signal handlers)."""
    from multicup.service.allocator import keep_freed_memory

    keep_freed_memory()  # a service process keeps its arrays' memory between requests (the module says why)
    service = PlanService(gripper, weights=weights)
    stop = threading.Event()

    def on_signal(signum, frame):  # noqa: ARG001
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    return serve(bind, service, stop, log=log, max_message_bytes=max_message_bytes)


def _receive(sock, zmq, max_bytes: int) -> tuple[list, str | None]:
    """The frames of one message (ZeroMQ frames, their buffers not copied), or ``([], problem)`` for a
    message of more than ``MAX_FRAMES`` frames after its map or of more than ``max_bytes`` in all. The
    frames are read one at a time, and past a limit the rest are read and dropped, not kept (ZeroMQ's own
    size limit applies to each frame alone)."""
    frames: list = []
    size, n, problem = 0, 0, None
    while True:
        f = sock.recv(copy=False)
        n += 1
        size += len(f.buffer)
        if problem is None:
            if n > MAX_FRAMES + 1:
                problem = f"a message holds its map and at most {MAX_FRAMES} frames of arrays"
            elif size > max_bytes:
                problem = f"the message holds more than the limit of {int(max_bytes)} bytes"
            else:
                frames.append(f)
        if not sock.getsockopt(zmq.RCVMORE):
            break
    return ([], problem) if problem is not None else (frames, None)
