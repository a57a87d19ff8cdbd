"""The frames the A/B benchmark times: the real frames of the shared data folder (when present) and the
bench's synthetic bins.

* ``realsense_totes/``: the five 1280x720 RealSense frames (:func:`multicup.datasets.frames.read_frames`),
  affordance from the network;
* ``suction_fcn_demo/``: the 640x480 Suction FCN frame with the Suction FCN network's own output as the
  affordance (the bench's long-standing real workload);
* ``graspnet_example/``: the 1280x720 GraspNet / SuctionNet RealSense frame, affordance from the network;
* the synthetic 640x480 bins ``bin_scene(0..n-1)`` with their analytic affordance.

What is missing is skipped, with the reason in :attr:`Workloads.skipped`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from multicup.types import Observation


@dataclass(frozen=True)
class Workload:
    """One frame to time.

    Attributes
    ----------
    name : str, unique, usable in a file name
    observation : Observation (depth in metres)
    affordance : (H, W) float32 in [0, 1], or None: the network's maps are computed (and timed)
    """

    name: str
    observation: Observation
    affordance: np.ndarray | None = None


@dataclass
class Workloads:
    """The workloads found and what was skipped (one line each, naming the reason)."""

    items: list[Workload] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)


def find_workloads(data: str | Path | None, bins: int = 1) -> Workloads:
    """The real frames under ``data`` (the shared data folder; None: none) and ``bins`` synthetic bins."""
    from multicup.datasets.procedural import bin_scene

    out = Workloads()
    if data is None:
        out.skipped.append("real frames: no shared data folder given")
    else:
        _real(Path(data), out)
    for s in range(bins):
        sc = bin_scene(seed=s)
        out.items.append(Workload(f"bin{s}", sc.observation, np.asarray(sc.affordance, np.float32)))
    return out


def _real(data: Path, out: Workloads) -> None:
    from multicup.datasets.files import read_affordance, read_depth, read_intrinsics
    from multicup.datasets.frames import read_frames

    totes = data / "realsense_totes"
    if totes.is_dir():
        for fr in read_frames(totes, labels=False):
            out.items.append(Workload(fr.name, Observation(fr.depth, fr.intrinsics, fr.T_world_camera)))
    else:
        out.skipped.append(f"RealSense totes: {totes} not found")
    fcn = data / "suction_fcn_demo"
    if (fcn / "test-image.depth.png").is_file():
        depth = read_depth(fcn / "test-image.depth.png", 1e-4)
        K = read_intrinsics(fcn / "test-camera-intrinsics.txt", depth.shape[1], depth.shape[0])
        out.items.append(Workload("suction_fcn", Observation(depth, K),
                                  read_affordance(fcn / "test-results.h5", depth.shape)))
    else:
        out.skipped.append(f"Suction FCN frame: {fcn / 'test-image.depth.png'} not found")
    gn = data / "graspnet_example"
    if (gn / "depth.png").is_file() and (gn / "meta.mat").is_file():
        depth = read_depth(gn / "depth.png", 1e-3)
        K = read_intrinsics(gn / "meta.mat", depth.shape[1], depth.shape[0])
        out.items.append(Workload("graspnet_example", Observation(depth, K)))
    else:
        out.skipped.append(f"GraspNet frame: {gn / 'depth.png'} or meta.mat not found")


def write_workloads(workloads: list[Workload], folder: str | Path) -> list[Path]:
    """Write each workload as ``NN_NAME.npz`` (``depth``, ``K``, ``T``, optional ``affordance``) for the
    worker processes (:mod:`multicup.perf.ab_worker`)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, w in enumerate(workloads):
        arrays = {"depth": np.asarray(w.observation.depth, np.float32), "K": w.observation.intrinsics.matrix,
                  "T": np.asarray(w.observation.T_world_camera, np.float64)}
        if w.affordance is not None:
            arrays["affordance"] = np.asarray(w.affordance, np.float32)
        p = folder / f"{i:02d}_{w.name}.npz"
        np.savez(p, **arrays)
        paths.append(p)
    return paths
