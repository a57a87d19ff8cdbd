"""Benchmarks behind ``multicup bench`` (issues 17 and 18): the planner and the network at several camera
resolutions of one synthetic bin, the cold start of a fresh ``multicup plan`` process, and the overhead
of a request through ``multicup serve``.

Times are medians of wall-clock runs after one warm-up; the ratios to 640x480 come from the same
call, so they compare runs that shared the machine's state (the box is noisy: ``docs/benchmarks.md``).
Nothing here asserts a time; the tests check the shapes of the results only.
"""

from __future__ import annotations

import json
import os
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


def resolution_timings(resolutions=RESOLUTIONS, grippers=("two-cup", "four-cup"), repeats: int = 7,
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
            cmd = [sys.executable, "-c", "import sys; from multicup.benchmarks import resolution_worker; "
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


def cold_start(runs: int = 3, gripper: str = "two-cup", seed: int = 0) -> dict[str, float]:
    """The plan time that fresh ``multicup plan`` processes report (``plan.json`` ``timing_ms.total``)
    on the 640x480 synthetic bin with its affordance given, against the same plan warm in this process.

    Returns
    -------
    dict with ``cold_ms`` (median over ``runs`` processes of the reported plan time), ``process_s``
    (median wall time of the whole process: imports, reading, planning, writing), ``warm_ms`` (median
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
    with tempfile.TemporaryDirectory(prefix="multicup-bench-") as tmp:
        d = Path(tmp)
        np.save(d / "depth.npy", obs.depth.astype(np.float32))
        np.save(d / "affordance.npy", s.affordance.astype(np.float32))
        np.save(d / "K.npy", obs.intrinsics.matrix)
        np.save(d / "pose.npy", obs.T_world_camera)
        for i in range(runs):
            out = d / f"out{i}"
            cmd = [sys.executable, "-m", "multicup.cli", "plan", "--depth", str(d / "depth.npy"), "--intrinsics",
                   str(d / "K.npy"), "--camera-pose", str(d / "pose.npy"), "--affordance", str(d / "affordance.npy"),
                   "--gripper", gripper, "--out", str(out)]
            t = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True, env=os.environ | {"MPLBACKEND": "Agg"})
            wall.append(time.perf_counter() - t)
            cold.append(float(json.loads((out / "plan.json").read_text())["timing_ms"]["total"]))
    c = float(np.median(cold))
    return {"cold_ms": c, "process_s": float(np.median(wall)), "warm_ms": warm, "ratio": c / warm}


def service_overhead(repeats: int = 21, gripper: str = "two-cup", seed: int = 0) -> dict[str, float]:
    """Round trip through ``multicup serve`` on loopback minus the plan time the reply reports, for the
    640x480 synthetic bin with its affordance sent along. The service runs as its own process, as in a
    cell (in a thread of this one it would share the interpreter lock with the client), and is stopped
    by SIGTERM. Returns medians: ``overhead_ms`` (round trip minus plan), ``round_trip_ms``, ``plan_ms``,
    ``service_ms`` (the service's own work: its ``service_ms`` minus the plan) and ``transport_ms`` (the
    round trip minus the reply's ``service_ms``: encoding, ZeroMQ, decoding). Needs the serve extra."""
    import signal
    import socket

    from multicup.client import Client
    from multicup.datasets.procedural import bin_scene

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    proc = subprocess.Popen([sys.executable, "-m", "multicup.cli", "serve", "--bind", address, "--gripper", gripper],
                            stderr=subprocess.PIPE, text=True)
    scene = bin_scene(seed=seed)
    obs = scene.observation
    rt, pl, sv = [], [], []
    try:
        line = proc.stderr.readline()  # "listening on ..." once the model is loaded and the socket bound
        if "listening on" not in line:
            raise MulticupError(f"multicup serve did not start: {line.strip()}")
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
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    over = np.asarray(rt) - np.asarray(pl)
    return {"overhead_ms": float(np.median(over)), "round_trip_ms": float(np.median(rt)), "plan_ms": float(np.median(pl)),
            "service_ms": float(np.median(np.asarray(sv) - np.asarray(pl))),
            "transport_ms": float(np.median(np.asarray(rt) - np.asarray(sv)))}
