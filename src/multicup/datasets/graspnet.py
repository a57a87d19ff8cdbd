"""Reader for GraspNet-1Billion / SuctionNet-1Billion frames.

Layout of one frame in a flat folder (the dataset nests these as ``scene_XXXX/<camera>/{depth,rgb,meta,...}/NNNN.*``,
which :func:`find_frames` walks)::

    depth.png            16-bit depth, divided by ``factor_depth`` (1000: millimetres) -> metres
    color.png            RGB
    meta.mat             ``intrinsic_matrix`` (3x3), ``factor_depth`` (1x1), ``cls_indexes``, ``poses``
    workspace_mask.png   optional, True = table workspace
    NNNN.npz             optional SuctionNet score map, key ``arr_0``, float32 (H, W)

Licence: GraspNet data is for non-commercial research only; it is read from the user's path, never
shipped.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from multicup.datasets.files import (
    _existing,
    read_color,
    read_depth,
    read_graspnet_meta,
    read_mask,
    validate_affordance,
)
from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.types import Observation


@dataclass(frozen=True)
class GraspNetFrame:
    """One GraspNet / SuctionNet frame.

    Attributes
    ----------
    observation : Observation (depth in metres; default world frame)
    color : (H, W, 3) uint8 or None
    workspace_mask : (H, W) bool or None
    score_map : (H, W) float32 in [0, 1] or None (SuctionNet labels, when present)
    factor_depth : float, stored depth units per metre
    object_ids : (M,) int64, GraspNet object ids (1-based)
    """

    observation: Observation
    color: np.ndarray | None
    workspace_mask: np.ndarray | None
    score_map: np.ndarray | None
    factor_depth: float
    object_ids: np.ndarray


def read_meta(path: str | Path) -> tuple[np.ndarray, float, np.ndarray]:
    """``(K (3, 3), factor_depth, cls_indexes)`` from a GraspNet ``meta.mat``
    (:func:`multicup.datasets.files.read_graspnet_meta`)."""
    return read_graspnet_meta(path, "meta")


def load_frame(folder: str | Path, index: str | None = None, score_map: str | Path | None = None) -> GraspNetFrame:
    """Load a frame from a flat folder (``depth.png``, ``meta.mat``, ...), or, with ``index`` (``"0000"``),
    from the dataset's nested layout (``depth/0000.png``, ``meta/0000.mat``, ``rgb/0000.png``)."""
    d = Path(folder)
    if not d.is_dir():
        raise InputError(f"GraspNet folder not found: {d}")
    if index is None:
        depth_p, meta_p, rgb_p, mask_p = d / "depth.png", d / "meta.mat", d / "color.png", d / "workspace_mask.png"
    else:
        depth_p, meta_p, rgb_p = d / "depth" / f"{index}.png", d / "meta" / f"{index}.mat", d / "rgb" / f"{index}.png"
        mask_p = d / "workspace_mask" / f"{index}.png"
    K, factor, ids = read_meta(meta_p)
    depth = read_depth(depth_p, 1.0 / factor)
    H, W = depth.shape
    intr = Intrinsics.from_matrix(K, W, H)
    color = read_color(rgb_p, (H, W)) if rgb_p.exists() else None
    mask = read_mask(mask_p, (H, W)) if mask_p.exists() else None
    scores = None
    if score_map is not None:
        p = _existing(score_map, "score map")
        try:
            with np.load(p, allow_pickle=False) as z:
                arr = z["arr_0"] if "arr_0" in z else z[list(z.keys())[0]]
        except (ValueError, OSError, KeyError) as exc:
            raise InputError(f"cannot read score map {p}: {exc}") from None
        scores = validate_affordance(np.clip(arr.astype(np.float32), 0, 1), (H, W), name=f"score map {p.name}")
    return GraspNetFrame(Observation(depth, intr), color, mask, scores, factor, ids)


#: The cameras of GraspNet-1Billion / SuctionNet-1Billion (one folder each under a scene).
CAMERAS = ("realsense", "kinect")

#: Score-map folders (nested layout, ``<camera>/<folder>/NNNN.npz``) and files (flat layout) looked for, in order.
SCORE_FOLDERS = ("score", "suction_score")
SCORE_FILES = ("score.npz", "suction_score.npz")


@dataclass(frozen=True)
class FrameRef:
    """Where one GraspNet / SuctionNet frame lies: what :func:`load_frame` takes.

    Attributes
    ----------
    folder : the camera folder (nested layout, e.g. ``scenes/scene_0000/realsense``) or the flat frame folder
    index : ``"0000"`` in the nested layout, None in a flat folder
    name : ``scene_0000_realsense_0000`` (nested) or the flat folder's name; safe as a file name
    score_map : the frame's SuctionNet score map (.npz) or None
    """

    folder: Path
    index: str | None
    name: str
    score_map: Path | None


def _camera_folders(root: Path) -> list[Path]:
    """Folders with ``depth/`` and ``meta/`` at most three levels below ``root`` (root itself included):
    a camera folder, a scene, the ``scenes`` folder or the dataset root."""
    levels = [[root]]
    for _ in range(3):
        levels.append(sorted(c for p in levels[-1] for c in p.iterdir() if c.is_dir()))
    return [p for lvl in levels for p in lvl if (p / "depth").is_dir() and (p / "meta").is_dir()]


def find_frames(root: str | Path, cameras: tuple[str, ...] | None = None,
                limit_per_scene: int | None = None) -> list[FrameRef]:
    """Every GraspNet / SuctionNet frame under ``root``, in scene, camera, frame order.

    Parameters
    ----------
    root : a flat frame folder (``meta.mat`` ...), a camera folder (``scene_0000/realsense``, with
        ``depth/0000.png`` and ``meta/0000.mat``), a scene, the ``scenes`` folder or the dataset root
        above it; flat frame folders anywhere below ``root`` are found too
    cameras : camera folder names to keep (None: all, e.g. :data:`CAMERAS`)
    limit_per_scene : at most this many frames (the first by index) per scene and camera; None: all

    Returns
    -------
    list of :class:`FrameRef`; a frame's score map is ``<camera>/score/NNNN.npz`` or
    ``<camera>/suction_score/NNNN.npz`` (flat: ``score.npz`` or ``suction_score.npz``) when present.

    Raises
    ------
    InputError
        ``root`` is not a folder, or ``limit_per_scene`` < 1.
    """
    d = Path(root)
    if not d.is_dir():
        raise InputError(f"GraspNet / SuctionNet folder not found: {d}")
    if limit_per_scene is not None and limit_per_scene < 1:
        raise InputError(f"the frame limit per scene must be >= 1, got {limit_per_scene}")
    if (d / "meta.mat").exists():
        flat = [d]
    else:
        flat = sorted(p.parent for p in d.rglob("meta.mat"))
    refs = [FrameRef(f, None, f.name, next((f / n for n in SCORE_FILES if (f / n).exists()), None)) for f in flat]
    for cam in _camera_folders(d):
        if cameras is not None and cam.name not in cameras:
            continue
        scene = cam.parent.name
        indices = sorted(m.stem for m in (cam / "meta").glob("*.mat") if (cam / "depth" / f"{m.stem}.png").exists())
        for index in indices[:limit_per_scene]:
            score = next((cam / s / f"{index}.npz" for s in SCORE_FOLDERS if (cam / s / f"{index}.npz").exists()), None)
            refs.append(FrameRef(cam, index, f"{scene}_{cam.name}_{index}", score))
    return refs
