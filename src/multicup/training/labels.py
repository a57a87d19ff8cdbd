"""The training labels: the analytic maps of a synthetic scene and its object boundaries, cached beside it.

:func:`multicup.affordance.analytic.analytic_affordance` on the scene's ``depth_clean`` and
``segmentation``, computed once and cached as ``scene_XXXXX.labels.npz`` (written atomically;
recomputed when the scene's arrays, the analytic parameters or :data:`LABEL_VERSION` change).

The same file holds the boundary labels (:func:`multicup.affordance.boundaries.boundary_labels` of the
segmentation, ``boundary`` uint8, with their own key ``boundary_key``: :data:`BOUNDARY_LABEL_VERSION`
and the band). They are keyed apart from the analytic maps so that a cache written before the boundary
labels existed keeps its analytic maps (which are slow to compute and unchanged): :func:`scene_boundary`
adds the boundary to it and rewrites the file with the analytic arrays as they were.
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
from multicup.affordance.boundaries import BOUNDARY_BAND_PX, boundary_labels
from multicup.affordance.params import AnalyticParams
from multicup.datasets.synthetic import load_scene
from multicup.outputs import atomic_write_with

__all__ = ["BOUNDARY_LABEL_VERSION", "LABEL_VERSION", "labels_path", "scene_boundary", "scene_labels"]

log = logging.getLogger(__name__)

LABEL_VERSION = 1  # bump when the analytic method changes its output for the same parameters
BOUNDARY_LABEL_VERSION = 1  # bump when boundary_labels changes its output for the same band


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


def _boundary_key(band_px: float) -> str:
    """What the boundary labels depend on besides the scene (whose hash is in the analytic key)."""
    return json.dumps({"boundary_label_version": BOUNDARY_LABEL_VERSION, "band_px": float(band_px)}, sort_keys=True)


def _read_cache(cache: Path, key: str, shape: tuple[int, int]) -> dict[str, np.ndarray] | None:
    """The cache's arrays if its analytic key is ``key`` and its maps are ``shape``; None otherwise."""
    if not cache.is_file():
        return None
    try:
        with np.load(cache, allow_pickle=False) as z:
            if str(z["key"]) == key and z["quality"].shape == shape and z["approachability"].shape == shape:
                return {k: z[k] for k in z.files}
        log.info("labels of %s are out of date; recomputing", cache)
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        log.warning("unreadable label cache %s (%s); recomputing", cache, exc)
    return None


def _write_cache(cache: Path, arrays: dict[str, np.ndarray]) -> None:
    atomic_write_with(cache, lambda f: np.savez_compressed(f, **arrays))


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
    cached = _read_cache(cache, key, scene.depth_clean.shape)
    if cached is not None:
        return cached["quality"].astype(np.float32), cached["approachability"].astype(np.float32)
    maps = analytic_affordance(
        scene.depth_clean,
        scene.camera,
        segmentation=scene.segmentation,
        T_world_camera=scene.T_world_camera,
        params=params,
    )
    q, a = maps.quality, maps.approachability
    boundary = boundary_labels(scene.segmentation, band_px=BOUNDARY_BAND_PX).astype(np.uint8)
    _write_cache(cache, {"quality": q, "approachability": a, "key": np.array(key), "boundary": boundary,
                         "boundary_key": np.array(_boundary_key(BOUNDARY_BAND_PX))})
    return q, a


def scene_boundary(
    scene_path: str | os.PathLike,
    params: AnalyticParams = AnalyticParams(),
    *,
    scene=None,
    band_px: float = BOUNDARY_BAND_PX,
) -> np.ndarray:
    """The boundary labels of a synthetic scene's segmentation, from its label cache when up to date.

    Parameters
    ----------
    scene_path : path of ``scene_XXXXX.npz``
    params : AnalyticParams of the analytic labels stored in the same cache file
    scene : SyntheticScene, optional
        The loaded scene (saves reading it again).
    band_px : float, pixels, the band of :func:`multicup.affordance.boundaries.boundary_labels`

    Returns
    -------
    (H, W) float32 in {0, 1}
        :func:`~multicup.affordance.boundaries.boundary_labels` of ``segmentation``. A cache with
        up-to-date analytic maps but no (or other) boundary labels gets them added, its analytic
        arrays rewritten unchanged; without such a cache, :func:`scene_labels` computes both first.
    """
    scene = load_scene(scene_path) if scene is None else scene
    cache = labels_path(scene_path)
    key = _labels_key(scene, params)
    cached = _read_cache(cache, key, scene.depth_clean.shape)
    if cached is None:
        scene_labels(scene_path, params, scene=scene)
        cached = _read_cache(cache, key, scene.depth_clean.shape)
        if cached is None:  # the file could not be read back: the labels themselves are still right
            return boundary_labels(scene.segmentation, band_px=band_px)
    bkey = _boundary_key(band_px)
    if "boundary" in cached and str(cached.get("boundary_key", "")) == bkey and cached["boundary"].shape == scene.segmentation.shape:
        return cached["boundary"].astype(np.float32)
    boundary = boundary_labels(scene.segmentation, band_px=band_px)
    _write_cache(cache, {**cached, "boundary": boundary.astype(np.uint8), "boundary_key": np.array(bkey)})
    return boundary
