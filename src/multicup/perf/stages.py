"""Where a plan's time goes: the median time of every planner stage on each workload (``multicup bench``).

The stage times are the planner's own (``Plan.timing_ms``; the clustering and the k-d tree run on a
second thread beside the convolution, so the stages add up to more than ``total``). A workload without
an affordance gets the shipped network's maps first (:func:`multicup.affordance.source.maps_fn`, with
its boundary map), and the network's median time is reported beside the plan's.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from statistics import median

from multicup.config import PlannerConfig
from multicup.errors import InputError
from multicup.gripper import load_gripper
from multicup.perf.workloads import Workload
from multicup.planner.pipeline import plan


@dataclass(frozen=True)
class StageProfile:
    """One workload planned with one gripper.

    Attributes
    ----------
    workload, gripper : str
    stages_ms : dict, stage -> median milliseconds over the runs (``total`` last)
    network_ms : float or None, median milliseconds of the network's maps (None: affordance given)
    mode : str, the plan's mode
    counts : dict, the candidate counts of the last run
    """

    workload: str
    gripper: str
    stages_ms: dict[str, float]
    network_ms: float | None
    mode: str
    counts: dict[str, int] = field(default_factory=dict)


def stage_profiles(workloads: list[Workload], grippers: tuple[str, ...] = ("two-cup", "four-cup"), repeats: int = 5,
                   config: PlannerConfig | None = None) -> list[StageProfile]:
    """Plan every workload ``repeats`` times with each gripper, after one warm-up run, in this process.

    Raises
    ------
    InputError
        For ``repeats`` below 1.
    """
    if repeats < 1:
        raise InputError(f"repeats must be >= 1, got {repeats}")
    cfg = PlannerConfig() if config is None else config
    net = None
    out = []
    for w in workloads:
        obs, aff, bnd, net_ms = w.observation, w.affordance, None, None
        if aff is None:
            if net is None:
                from multicup.affordance.source import maps_fn

                net = maps_fn("model")
            ts = []
            for i in range(repeats + 1):
                t = time.perf_counter()
                maps = net(obs.depth, obs.intrinsics, obs.T_world_camera)
                if i:
                    ts.append((time.perf_counter() - t) * 1e3)
            aff, bnd, net_ms = maps.affordance, maps.boundary, median(ts)
        for g in grippers:
            spec = load_gripper(g)
            runs = [plan(obs, aff, spec, cfg, boundary=bnd) for _ in range(repeats + 1)][1:]
            names = list(dict.fromkeys(k for r in runs for k in r.timing_ms if k != "total")) + ["total"]
            ms = {k: median(r.timing_ms.get(k, 0.0) for r in runs) for k in names}
            out.append(StageProfile(w.name, g, ms, net_ms, runs[-1].mode, dict(runs[-1].counts)))
    return out
