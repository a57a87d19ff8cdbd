"""The child process of the A/B benchmark, run as a script with another checkout's ``src`` first on the path.

It imports only what every checkout of the library has had (``multicup.plan``, ``load_gripper``,
``PlannerConfig``, ``Observation``, ``Intrinsics``, ``maps_fn``), so that an older commit runs it too:

    python ab_worker.py FOLDER REPEATS GRIPPER...

``FOLDER`` holds ``*.npz`` workloads (:func:`multicup.perf.workloads.write_workloads`: ``depth``, ``K``
(3, 3), ``T`` (4, 4), optional ``affordance``). For each: the network's maps (median ms of ``REPEATS`` after
one warm-up) when no affordance is given, then each gripper's plan (the same). One JSON object on the last
line of stdout: ``{"times": {"NAME/network": ms, "NAME/GRIPPER": ms, ...}, "best": {"NAME/GRIPPER": {...}},
"peak_mb": MB, "multicup": path}``.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path


def _median_ms(fn, repeats: int) -> float:
    fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t) * 1e3)
    ts.sort()
    n = len(ts)
    return ts[n // 2] if n % 2 else 0.5 * (ts[n // 2 - 1] + ts[n // 2])


def _peak_mb() -> float:
    """As :func:`multicup.perf.benchmarks.peak_rss_mb`, copied: this worker runs inside older checkouts,
    which have no such function, so it imports nothing of multicup's that they lack."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _best(p) -> dict | None:
    g = p.best
    if g is None:
        return None
    return {"mode": p.mode, "n_objects": int(g.n_objects), "active": [bool(a) for a in g.active_cups],
            "position_mm": [round(float(x) * 1e3, 1) for x in g.position], "score": round(float(g.score), 4),
            "returned": 1 + len(p.alternatives)}


def main(argv: list[str]) -> None:
    import numpy as np

    import multicup
    from multicup.affordance.source import maps_fn
    from multicup.config import PlannerConfig
    from multicup.geometry.camera import Intrinsics
    from multicup.types import Observation

    folder, repeats, grippers = Path(argv[0]), int(argv[1]), argv[2:]
    net = None
    times: dict[str, float] = {}
    best: dict[str, dict | None] = {}
    for path in sorted(folder.glob("*.npz")):
        name = path.stem.split("_", 1)[1]
        z = np.load(path)
        depth, K = z["depth"], z["K"]
        obs = Observation(depth, Intrinsics(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]),
                                            depth.shape[1], depth.shape[0]), z["T"])
        aff, bnd = (z["affordance"], None) if "affordance" in z.files else (None, None)
        if aff is None:
            net = net or maps_fn("model")
            times[f"{name}/network"] = _median_ms(lambda net=net, obs=obs: net(obs.depth, obs.intrinsics, obs.T_world_camera),
                                                  repeats)
            maps = net(obs.depth, obs.intrinsics, obs.T_world_camera)
            aff, bnd = maps.affordance, maps.boundary
        for g in grippers:
            spec = multicup.load_gripper(g)

            def run(spec=spec, aff=aff, bnd=bnd, obs=obs):
                return multicup.plan(obs, aff, spec, PlannerConfig(), boundary=bnd)

            times[f"{name}/{g}"] = _median_ms(run, repeats)
            best[f"{name}/{g}"] = _best(run())
    sys.stdout.write(json.dumps({"times": times, "best": best, "peak_mb": _peak_mb(), "multicup": str(Path(multicup.__file__).parent)}) + "\n")


if __name__ == "__main__":
    main(sys.argv[1:])
