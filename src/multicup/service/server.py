"""The ZeroMQ loop of ``multicup serve``: a ROUTER socket whose plan requests queue for one planning
thread, while ``health`` and ``metadata`` are answered at once.

* Plans run one at a time, in arrival order (the planner uses both cores). ``health`` and ``metadata`` never
  wait behind them, so a watchdog can tell busy (``health.planning_s``, ``health.queued``) from hung.
* A plan request may carry ``deadline_ms`` (its planning must start within that many milliseconds of its
  arrival) and ``sent_unix_s`` with ``max_age_ms`` (it must start within ``max_age_ms`` of the sender's
  clock time ``sent_unix_s``: for clocks in sync). A request past either gets an ``Expired`` error reply
  instead of a plan. :class:`multicup.service.client.Client` sends ``deadline_ms`` = its timeout, so a
  request whose client gave up and reconnected costs the next client at most the plan in progress.
* A message is a map and, optionally, arrays in frames of their own after it (:mod:`multicup.service.wire`).
  A frame larger than ``max_message_bytes`` never reaches the service: ZeroMQ drops the connection that
  sent it, and the sender's request times out. A message whose frames together exceed it, or with more
  than ``multicup.service.wire.MAX_FRAMES`` frames after its map, gets an error reply; its frames are read one at
  a time and, past the limit, dropped.
* On an ``ipc://`` address one server holds a lock beside the socket file; a second is refused, and the
  socket file and the lock are removed at exit.
* :func:`serve` returns when ``stop`` is set (after the plan in progress). :func:`run_service` (what
  ``multicup serve`` runs) sets it on SIGINT and SIGTERM.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import signal
import threading
import time
from pathlib import Path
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
    Raises MulticupError when the address cannot be bound, or another server holds an ``ipc://`` path."""
    log = log or logging.getLogger(__name__).info
    zmq = _zmq()
    with _ipc_lock(bind):
        ctx = zmq.Context()
        sock = ctx.socket(zmq.ROUTER)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.MAXMSGSIZE, int(max_message_bytes))
        try:
            sock.bind(bind)
        except zmq.ZMQError as exc:
            sock.close(0)
            ctx.term()
            raise MulticupError(f"cannot listen on {bind!r}: {exc}") from None
        log(f"listening on {sock.getsockopt_string(zmq.LAST_ENDPOINT)}")
        if ready is not None:
            ready.set()
        # the planning thread wakes this one when a reply is ready (a socket pair: no polling delay)
        wake_rx, wake_tx = ctx.socket(zmq.PAIR), ctx.socket(zmq.PAIR)
        wake_addr = f"inproc://multicup-wake-{id(wake_rx)}"
        wake_rx.bind(wake_addr)
        wake_tx.connect(wake_addr)
        planner = _Planner(service, wake_tx)
        answered = 0
        poller = zmq.Poller()
        poller.register(sock, zmq.POLLIN)
        poller.register(wake_rx, zmq.POLLIN)
        try:
            while not stop.is_set():
                events = dict(poller.poll(poll_ms))
                if events.get(sock):
                    answered += _take(sock, zmq, service, planner, max_message_bytes)
                if events.get(wake_rx):
                    while wake_rx.poll(0):
                        wake_rx.recv()
                answered += planner.send_done(sock)
        finally:
            planner.stop()
            answered += planner.send_done(sock)
            for s in (sock, wake_rx, wake_tx):
                s.close(0)
            ctx.term()
    log(f"stopped after {answered} requests")
    return answered


def _take(sock, zmq, service: PlanService, planner: _Planner, max_bytes: int) -> int:
    """Receive one message: answer it now (health, metadata, a malformed one), or queue its plan.
    Returns the number of replies sent."""
    received = time.monotonic()
    envelope, frames, problem = _receive(sock, zmq, max_bytes)
    if problem is not None:
        sock.send_multipart([*envelope, pack(error_reply("MalformedMessage", problem))])
        return 1
    verb, deadline, req = service.peek(frames[0].buffer, received)
    if verb != "plan":  # (health and metadata are quick; a bad map gets its error reply from handle)
        sock.send_multipart([*envelope, service.handle(frames[0].buffer, [f.buffer for f in frames[1:]], unpacked=req)])
        return 1
    planner.submit(envelope, frames, req, received, deadline)
    return 0


class _Planner:
    """The planning thread: plan requests in arrival order, each dropped with an ``Expired`` reply when it
    is past its deadline when its turn comes; replies handed back to the socket's thread."""

    def __init__(self, service: PlanService, wake) -> None:
        self.service, self._wake = service, wake  # (the wake socket is used by the planning thread only)
        self._jobs: queue.Queue = queue.Queue()
        self._done: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._run, name="multicup-planner", daemon=True)
        service.queued = lambda: self._jobs.qsize()
        self._thread.start()

    def submit(self, envelope, frames, req: dict, received: float, deadline: float | None) -> None:
        """Queue a plan request: its envelope, frames and decoded map (:meth:`PlanService.peek`)."""
        self._jobs.put((envelope, frames, req, received, deadline))

    def _run(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            envelope, frames, req, received, deadline = job
            now = time.monotonic()
            if deadline is not None and now > deadline:
                self.service.errors += 1
                waited = (now - received) * 1e3
                reply = pack(error_reply("Expired", f"the request waited {waited:.0f} ms in the queue, past its "
                                                    "deadline: dropped without planning"))
            else:
                reply = self.service.handle(frames[0].buffer, [f.buffer for f in frames[1:]], unpacked=req)
            del job, frames, req  # (the request's buffers go before the next plan)
            self._done.put((envelope, reply))
            self._wake.send(b"")

    def send_done(self, sock) -> int:
        """Send the replies that are ready (on the socket's own thread); returns how many."""
        n = 0
        while True:
            try:
                envelope, reply = self._done.get_nowait()
            except queue.Empty:
                return n
            sock.send_multipart([*envelope, reply])
            n += 1

    def stop(self) -> None:
        """Let the plan in progress finish, drop the queued ones (their clients time out), end the thread."""
        while True:
            try:
                self._jobs.get_nowait()
            except queue.Empty:
                break
        self._jobs.put(None)
        self._thread.join()


@contextlib.contextmanager
def _ipc_lock(bind: str):
    """For ``ipc://PATH``: hold ``PATH.lock`` (one server per path) and remove the socket file and the lock
    at exit; a socket file that no server holds (left by a killed one) is removed first. Other
    transports: nothing."""
    if not bind.startswith("ipc://"):
        yield
        return
    import fcntl

    path = Path(bind[len("ipc://"):])
    lock_path = path.with_name(path.name + ".lock")
    fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise MulticupError(f"another multicup serve is listening on {bind!r} (it holds {lock_path})") from None
    try:
        if path.exists():
            path.unlink()  # (a socket file no living server holds)
        yield
    finally:
        for p in (path, lock_path):
            with contextlib.suppress(OSError):
                p.unlink()
        os.close(fd)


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


def _receive(sock, zmq, max_bytes: int) -> tuple[list, list, str | None]:
    """One message from a REQ client through the ROUTER socket: its envelope (the client's identity and
    the empty delimiter, sent back with the reply), its frames (ZeroMQ frames, their buffers not copied),
    or ``problem`` for a message of more than ``MAX_FRAMES`` frames after its map or of more than
    ``max_bytes`` in all. The frames are read one at a time, and past a limit the rest are read and
    dropped, not kept (ZeroMQ's own size limit applies to each frame alone)."""
    envelope: list = []
    while True:  # the routing frames, up to and with the empty delimiter
        f = sock.recv()
        envelope.append(f)
        if not f or not sock.getsockopt(zmq.RCVMORE):
            break
    frames: list = []
    size, n, problem = 0, 0, None
    while sock.getsockopt(zmq.RCVMORE):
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
    if problem is None and not frames:
        problem = "the message has no map"
    return envelope, ([] if problem is not None else frames), problem
