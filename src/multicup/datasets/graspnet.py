"""Reader for GraspNet-1Billion / SuctionNet-1Billion frames.

Layout (one frame; the dataset nests these as ``scene_XXXX/<camera>/{depth,rgb,meta,...}/NNNN.*``)::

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

from multicup.datasets.files import _existing, read_color, read_depth, read_mask, validate_affordance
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
    """``(K (3, 3), factor_depth, cls_indexes)`` from a GraspNet ``meta.mat``."""
    import scipy.io

    p = _existing(path, "meta")
    try:
        m = scipy.io.loadmat(p)
    except (ValueError, OSError, NotImplementedError) as exc:
        raise InputError(f"cannot read meta {p}: {exc}") from None
    for key in ("intrinsic_matrix", "factor_depth"):
        if key not in m:
            raise InputError(f"meta {p} has no '{key}'")
    K = np.asarray(m["intrinsic_matrix"], dtype=np.float64)
    factor = float(np.asarray(m["factor_depth"]).ravel()[0])
    if not factor > 0:
        raise InputError(f"meta {p}: factor_depth must be > 0, got {factor}")
    ids = np.asarray(m.get("cls_indexes", np.zeros((1, 0))), dtype=np.int64).ravel()
    return K, factor, ids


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
