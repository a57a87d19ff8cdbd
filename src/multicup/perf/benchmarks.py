"""Benchmarks behind ``multicup bench``: the planner and the network at several camera resolutions of one
synthetic bin, the cold start of a fresh process's first plan, and the overhead of a request through the
planning service (``multicup serve``).

Times are medians of wall-clock runs after one warm-up; the ratios to 640x480 come from the same
call, so they compare runs that shared the machine's state (the box is noisy: ``docs/benchmarks.md``).
Nothing here asserts a time; the tests check the shapes of the results only.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from multicup.errors import InputError, MulticupError

#: Camera resolutions of ``multicup bench``: VGA, RealSense D4xx, Zivid 2, PhoXi M.
RESOLUTIONS = ((640, 480), (1280, 720), (1920, 1200), (2064, 1544))


def parse_resolution(text: str) -> tuple[int, int]:
    """``"1280x720"`` -> ``(1280, 720)``; an InputError naming the text otherwise."""
    try:
        w, h = (int(x) for x in str(text).lower().split("x"))
    except ValueError:
        raise InputError(f"resolution must be WIDTHxHEIGHT (e.g. 1280x720), got {text!r}") from None
    if not (32 <= w <= 8192 and 32 <= h <= 8192):
        raise InputError(f"resolution must be 32..8192 pixels a side, got {text!r}")
    return w, h


@dataclass(frozen=True)
class ResolutionTiming:
    """One resolution of the synthetic bin.

    Attributes
    ----------
    width, height : int, pixels
    plan_ms : dict, gripper name -> median plan time (affordance given), milliseconds
    network_ms : float or None, median time of the network's maps at its working resolution
        (:data:`multicup.affordance.network.NETWORK_PIXEL_M`), None when not measured
    working_factor : int, the planner's working-resolution factor at this resolution
    peak_mb : float, peak resident memory of the process that planned (and ran the network) at this
        resolution alone, MB
    """

    width: int
    height: int
    plan_ms: dict[str, float]
    network_ms: float | None
    working_factor: int
    peak_mb: float


def _median_ms(fn, repeats: int) -> float:
    fn()  # warm-up
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t) * 1e3)
    return float(np.median(ts))


def resolution_timings(resolutions=RESOLUTIONS, *, grippers=("two-cup", "four-cup"), repeats: int = 7,
                       network: bool = True, seed: int = 0) -> list[ResolutionTiming]:
    """Time the planner (and the network) on ``bin_scene(seed)`` rendered at each resolution (the same
    horizontal field of view: ``fx = 615 * width / 640``).

    Each resolution runs in a fresh process (:func:`resolution_worker`) that reads the rendered frame
    from a file, so that its peak memory is that of planning and inference alone (not of the renderer,
    nor of the resolutions before it). The planner runs at its defaults (``PlannerConfig()``)."""
    from multicup.datasets.procedural import bin_scene

    out = []
    with tempfile.TemporaryDirectory(prefix="multicup-bench-") as tmp:
        for w, h in resolutions:
            s = bin_scene(seed=seed, width=w, height=h)
            path = Path(tmp) / f"bin_{w}x{h}.npz"
            np.savez(path, depth=s.observation.depth, affordance=s.affordance, K=s.observation.intrinsics.matrix,
                     T=s.observation.T_world_camera)
            cmd = [sys.executable, "-c", "import sys; from multicup.perf.benchmarks import resolution_worker; "
                   "resolution_worker(sys.argv[1:])", str(path), str(repeats), "1" if network else "0", *grippers]
            r = subprocess.run(cmd, check=True, capture_output=True, text=True)
            d = json.loads(r.stdout.strip().splitlines()[-1])
            out.append(ResolutionTiming(w, h, d["plan_ms"], d["network_ms"], d["working_factor"], d["peak_mb"]))
    return out


def peak_rss_mb() -> float:
    """This process's peak resident memory, MB: ``VmHWM`` of ``/proc/self/status`` where there is one
    (``getrusage``'s ``ru_maxrss`` survives ``exec``, so a child started by a large parent would report the
    parent's peak), else ``ru_maxrss``."""
    import resource

    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def resolution_worker(argv: list[str]) -> None:
    """The child process of :func:`resolution_timings`: ``FRAME.npz REPEATS NETWORK(0/1) GRIPPER...``;
    prints one JSON line."""
    from multicup.config import PlannerConfig
    from multicup.geometry.camera import Intrinsics
    from multicup.geometry.decimate import decimation_factor
    from multicup.gripper import load_gripper
    from multicup.planner.pipeline import plan
    from multicup.types import Observation

    path, repeats, network, grippers = argv[0], int(argv[1]), argv[2] == "1", argv[3:]
    z = np.load(path)
    depth = z["depth"]
    obs = Observation(depth, Intrinsics.from_matrix(z["K"], depth.shape[1], depth.shape[0]), z["T"])
    aff = z["affordance"]
    times = {}
    for g in grippers:
        gripper = load_gripper(g)
        times[g] = _median_ms(lambda gripper=gripper: plan(obs, aff, gripper), repeats)
    factor = decimation_factor(obs.depth, obs.intrinsics, PlannerConfig().working_pixel_m)
    net_ms = None
    if network:
        from multicup.affordance.source import maps_fn

        fn = maps_fn("model")
        net_ms = _median_ms(lambda: fn(obs.depth, obs.intrinsics, obs.T_world_camera), repeats)
    sys.stdout.write(json.dumps({"plan_ms": times, "network_ms": net_ms, "working_factor": factor, "peak_mb": peak_rss_mb()}) + "\n")


def _first_plan(folder: str, gripper: str, results) -> None:
    """In a fresh process: read the frame ``folder`` holds (``depth.npy``, ``affordance.npy``, ``K.npy``,
    ``pose.npy``), plan it once and put the plan's reported time (ms) on ``results`` (a queue)."""
    from multicup.geometry.camera import Intrinsics
    from multicup.planner.pipeline import plan
    from multicup.types import Observation

    d = Path(folder)
    depth = np.load(d / "depth.npy")
    obs = Observation(depth, Intrinsics.from_matrix(np.load(d / "K.npy"), depth.shape[1], depth.shape[0]),
                      np.load(d / "pose.npy"))
    results.put(float(plan(obs, np.load(d / "affordance.npy"), gripper).timing_ms["total"]))


def _spawn():
    """A multiprocessing context that starts fresh interpreters (nothing inherited from this process)."""
    import multiprocessing

    return multiprocessing.get_context("spawn")


def cold_start(runs: int = 3, gripper: str = "two-cup", seed: int = 0) -> dict[str, float]:
    """The plan time that the first plan of fresh processes reports (``timing_ms.total``) on the 640x480
    synthetic bin with its affordance given, against the same plan warm in this process.

    Each run is a fresh interpreter (multiprocessing's ``spawn``) that imports the planner, reads the
    frame's arrays from files and plans once, as a process started for one frame would.

    Returns
    -------
    dict with ``cold_ms`` (median over ``runs`` processes of the reported plan time), ``process_s``
    (median wall time of the whole process: start, imports, reading, planning), ``warm_ms`` (median
    reported plan time of 7 warm plans here, after one warm-up) and ``ratio`` (cold / warm).
    """
    from multicup.datasets.procedural import bin_scene
    from multicup.gripper import load_gripper
    from multicup.planner.pipeline import plan

    s = bin_scene(seed=seed)
    obs = s.observation
    spec = load_gripper(gripper)
    plan(obs, s.affordance, spec)  # warm-up
    # the same figure on both sides: the plan time the plan reports (timing_ms.total)
    warm = float(np.median([plan(obs, s.affordance, spec).timing_ms["total"] for _ in range(7)]))
    cold, wall = [], []
    ctx = _spawn()
    with tempfile.TemporaryDirectory(prefix="multicup-bench-") as tmp:
        d = Path(tmp)
        np.save(d / "depth.npy", obs.depth.astype(np.float32))
        np.save(d / "affordance.npy", s.affordance.astype(np.float32))
        np.save(d / "K.npy", obs.intrinsics.matrix)
        np.save(d / "pose.npy", obs.T_world_camera)
        for _ in range(runs):
            results = ctx.Queue()
            proc = ctx.Process(target=_first_plan, args=(str(d), gripper, results))
            t = time.perf_counter()
            proc.start()
            try:
                cold.append(_get(results, proc, "the cold-start process"))
                proc.join(60)
            finally:
                _stop(proc)
            wall.append(time.perf_counter() - t)
    c = float(np.median(cold))
    return {"cold_ms": c, "process_s": float(np.median(wall)), "warm_ms": warm, "ratio": c / warm}


def _get(results, proc, what: str, timeout_s: float = 300.0):
    """The next item ``proc`` puts on ``results``; a MulticupError when it ends or times out first."""
    import queue

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            return results.get(timeout=0.2)
        except queue.Empty:
            if not proc.is_alive():
                raise MulticupError(f"{what} ended with exit code {proc.exitcode} before it answered") from None
    raise MulticupError(f"{what} did not answer within {timeout_s:.0f} s")


def _stop(proc) -> None:
    """End ``proc``: SIGTERM, then SIGKILL after 30 s; nothing outlives the benchmark."""
    if proc.is_alive():
        proc.terminate()
        proc.join(30)
    if proc.is_alive():
        proc.kill()
        proc.join()


def _service(address: str, gripper: str, lines) -> None:
    """In a fresh process: ``multicup serve``'s service on ``address``, its log lines put on ``lines``."""
    from multicup.service.server import run_service

    run_service(address, gripper, log=lines.put)


def service_overhead(repeats: int = 21, gripper: str = "two-cup", seed: int = 0) -> dict[str, float]:
    """Round trip through the planning service on loopback minus the plan time the reply reports, for the
    640x480 synthetic bin with its affordance sent along. The service runs as its own process
    (:func:`multicup.service.server.run_service`, as ``multicup serve`` runs it, in a fresh interpreter),
    as in a cell (in a thread of this one it would share the interpreter lock with the client), and is
    stopped by SIGTERM. Returns medians: ``overhead_ms`` (round trip minus plan), ``round_trip_ms``,
    ``plan_ms``, ``service_ms`` (the service's own work: its ``service_ms`` minus the plan) and
    ``transport_ms`` (the round trip minus the reply's ``service_ms``: encoding, ZeroMQ, decoding). Needs
    the serve extra."""
    import socket

    from multicup.datasets.procedural import bin_scene
    from multicup.service.client import Client

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    ctx = _spawn()
    lines = ctx.Queue()
    proc = ctx.Process(target=_service, args=(address, gripper, lines))
    proc.start()
    scene = bin_scene(seed=seed)
    obs = scene.observation
    rt, pl, sv = [], [], []
    try:
        line = _get(lines, proc, "the service")  # "listening on ..." once the model is loaded and the socket bound
        if "listening on" not in line:
            raise MulticupError(f"the service did not start: {line.strip()}")
        with Client(address, timeout_s=60) as c:
            for i in range(repeats + 1):
                t0 = time.perf_counter()
                doc = c.plan(obs.depth, obs.intrinsics, gripper=gripper, affordance=scene.affordance,
                             T_world_camera=obs.T_world_camera)
                if i:  # the first request warms the service
                    rt.append((time.perf_counter() - t0) * 1e3)
                    pl.append(float(doc["timing_ms"]["total"]))
                    sv.append(float(doc["service_ms"]))
    finally:
        _stop(proc)
    over = np.asarray(rt) - np.asarray(pl)
    return {"overhead_ms": float(np.median(over)), "round_trip_ms": float(np.median(rt)), "plan_ms": float(np.median(pl)),
            "service_ms": float(np.median(np.asarray(sv) - np.asarray(pl))),
            "transport_ms": float(np.median(np.asarray(rt) - np.asarray(sv)))}
