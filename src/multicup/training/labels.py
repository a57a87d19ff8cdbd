"""The training labels: the analytic maps of a synthetic scene, cached beside it.

:func:`multicup.affordance.analytic.analytic_affordance` on the scene's ``depth_clean`` and
``segmentation``, computed once and cached as ``scene_XXXXX.labels.npz`` (written atomically;
recomputed when the scene's arrays, the analytic parameters or :data:`LABEL_VERSION` change).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import zipfile
from pathlib import Path

import numpy as np

from multicup.affordance.analytic import analytic_affordance
from multicup.affordance.params import AnalyticParams
from multicup.datasets.synthetic import load_scene
from multicup.outputs import atomic_write_with

__all__ = ["LABEL_VERSION", "labels_path", "scene_labels"]

log = logging.getLogger(__name__)

LABEL_VERSION = 1  # bump when the analytic method changes its output for the same parameters


def labels_path(scene_path: str | os.PathLike) -> Path:
    """``DIR/scene_XXXXX.labels.npz`` beside ``DIR/scene_XXXXX.npz``."""
    p = Path(scene_path)
    stem = p.name[: -len(".npz")] if p.name.endswith(".npz") else p.name
    return p.with_name(f"{stem}.labels.npz")


def _labels_key(scene, params: AnalyticParams) -> str:
    """What the labels depend on: the label version, the parameters and a hash of the scene's arrays."""
    h = hashlib.sha256()
    for arr in (scene.depth_clean, scene.segmentation, scene.intrinsics, scene.T_world_camera):
        h.update(np.ascontiguousarray(arr).tobytes())
    return json.dumps({"label_version": LABEL_VERSION, "params": params.model_dump(), "scene_sha256": h.hexdigest()}, sort_keys=True)


def scene_labels(scene_path: str | os.PathLike, params: AnalyticParams = AnalyticParams(), *, scene=None) -> tuple[np.ndarray, np.ndarray]:
    """Analytic quality and approachability of a synthetic scene, from its cache when up to date.

    Parameters
    ----------
    scene_path : path of ``scene_XXXXX.npz``
    params : AnalyticParams
    scene : SyntheticScene, optional
        The loaded scene (saves reading it again).

    Returns
    -------
    quality, approachability : (H, W) float32 in [0, 1]
        From ``depth_clean`` and ``segmentation``; cached in :func:`labels_path` (atomic write).
    """
    scene = load_scene(scene_path) if scene is None else scene
    key = _labels_key(scene, params)
    cache = labels_path(scene_path)
    shape = scene.depth_clean.shape
    if cache.is_file():
        try:
            with np.load(cache, allow_pickle=False) as z:
                if str(z["key"]) == key and z["quality"].shape == shape and z["approachability"].shape == shape:
                    return z["quality"].astype(np.float32), z["approachability"].astype(np.float32)
            log.info("labels of %s are out of date; recomputing", scene_path)
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            log.warning("unreadable label cache %s (%s); recomputing", cache, exc)
    maps = analytic_affordance(
        scene.depth_clean,
        scene.camera,
        segmentation=scene.segmentation,
        T_world_camera=scene.T_world_camera,
        params=params,
    )
    q, a = maps.quality, maps.approachability
    atomic_write_with(cache, lambda f: np.savez_compressed(f, quality=q, approachability=a, key=np.array(key)))
    return q, a
