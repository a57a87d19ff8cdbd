"""Real, labelled frames for the frames benchmark (:mod:`multicup.evaluation.frames`).

A *frames folder* holds the sensor's files (depth, colour, intrinsics); a *labels folder* (the same
folder by default) holds the labels and, optionally, the manifest ``frames.yaml``.

Manifest (``<labels>/frames.yaml``; paths relative to the frames folder)::

    frames:
      - name: tote_packed_cartons
        depth: tote_packed_cartons.depth.png
        depth_scale: 0.001          # metres per unit (default: the meta.mat's, else 0.001)
        max_depth_m: 5.0            # readings beyond are missing (default 5.0; null = no limit)
        intrinsics: intrinsics.json # anything read_intrinsics reads (default intrinsics.json)
        color: tote_packed_cartons.color.png   # optional
        camera_pose: null           # optional T_world_camera file (read_camera_pose)

Without a manifest every ``<stem>.depth.png`` of the frames folder is a frame, with ``intrinsics.json``,
depth scale 0.001, at most 5 m and ``<stem>.color.png`` where present.

Labels (in the labels folder, both optional, each the depth's size):

``<name>.instances.png``
    uint16 (or 8-bit): 0 = not an object, k = object k.
``<name>.support.png``
    uint8: 0 = elsewhere, 1 = support surface (table top, container floor), 2 = container walls and rim.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.geometry.transforms import default_T_world_camera, validate_transform

#: The manifest's file name (in the labels folder).
MANIFEST_NAME = "frames.yaml"
#: Depth scale (metres per unit) when neither the manifest nor the intrinsics give one (RealSense mm).
DEFAULT_DEPTH_SCALE = 0.001
#: Depth readings beyond this (metres) are missing unless the manifest says otherwise.
DEFAULT_MAX_DEPTH_M = 5.0
#: The keys of one manifest entry.
FRAME_KEYS = ("name", "depth", "depth_scale", "max_depth_m", "intrinsics", "color", "camera_pose")
#: Support label values: elsewhere, support surface, container walls and rim.
SUPPORT_NONE, SUPPORT_SURFACE, SUPPORT_CONTAINER = 0, 1, 2


@dataclass(frozen=True, eq=False)
class RealFrame:
    """One real frame with its labels.

    Attributes
    ----------
    name : str, unique within a set, usable as a file name
    depth : (H, W) float32, metres, 0 = invalid
    intrinsics : Intrinsics of an (H, W) image
    T_world_camera : (4, 4) float64
    color : (H, W, 3) uint8 or None
    instances : (H, W) int64, 0 = no object, k = object k; or None (not labelled)
    support : (H, W) uint8 in {0, 1, 2} (:data:`SUPPORT_SURFACE`, :data:`SUPPORT_CONTAINER`); or None
    """

    name: str
    depth: np.ndarray
    intrinsics: Intrinsics
    T_world_camera: np.ndarray
    color: np.ndarray | None = None
    instances: np.ndarray | None = None
    support: np.ndarray | None = None

    def __post_init__(self) -> None:
        shape = self.intrinsics.shape
        for key, arr in (("depth", self.depth), ("color", self.color), ("instances", self.instances),
                         ("support", self.support)):
            if arr is not None and tuple(arr.shape[:2]) != shape:
                raise InputError(f"frame {self.name}: {key} is {arr.shape[:2]}, the intrinsics are for {shape}")

    @property
    def labelled(self) -> bool:
        """The frame has instance labels."""
        return self.instances is not None


def read_support(path: str | Path, shape: tuple[int, int]) -> np.ndarray:
    """Read a support label image: (H, W) uint8 in {0, 1, 2}.

    Raises
    ------
    InputError
        A missing or unreadable file, another shape than ``shape``, values other than 0, 1, 2.
    """
    from multicup.datasets.files import read_instances

    arr = read_instances(path, shape)  # (the same single-channel integer checks)
    bad = arr > SUPPORT_CONTAINER
    if bad.any():
        raise InputError(f"support {path} holds {int(arr[bad].max())}: only 0 (elsewhere), 1 (support), "
                         "2 (container) are allowed")
    return arr.astype(np.uint8)


def read_frames(frames_dir: str | Path, labels_dir: str | Path | None = None, *, labels: bool = True) -> list[RealFrame]:
    """Read every frame of a frames folder with its labels.

    Parameters
    ----------
    frames_dir : folder of the depth / colour / intrinsics files
    labels_dir : folder of the labels and the optional ``frames.yaml`` (default: ``frames_dir``)
    labels : read the label images (False: the sensor's files only, e.g. to make the labels)

    Returns
    -------
    list of RealFrame, in the manifest's order (sorted by name without a manifest)

    Raises
    ------
    InputError
        A missing folder, no frame, a bad manifest (the message names the entry and key), an unreadable
        or mis-sized file.
    """
    fdir = Path(frames_dir)
    ldir = fdir if labels_dir is None else Path(labels_dir)
    if not fdir.is_dir():
        raise InputError(f"frames folder not found: {fdir}")
    if not ldir.is_dir():
        raise InputError(f"labels folder not found: {ldir}")
    manifest = ldir / MANIFEST_NAME
    entries = read_manifest(manifest) if manifest.is_file() else _folder_entries(fdir)
    frames = [_read_entry(fdir, ldir, i, e, manifest.name if manifest.is_file() else None, labels)
              for i, e in enumerate(entries)]
    names = [f.name for f in frames]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"{manifest}: frame names must be unique, {', '.join(dup)} repeats")
    return frames


def read_manifest(path: str | Path) -> list[dict]:
    """The entries of a ``frames.yaml`` (a file, or the folder holding it), checked for their keys (the
    files they name are read by :func:`read_frames`)."""
    import yaml

    path = Path(path)
    if path.is_dir():
        path = path / MANIFEST_NAME

    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise InputError(f"cannot read {path}: {str(exc).splitlines()[0]}") from None
    if not isinstance(data, dict) or "frames" not in data:
        raise InputError(f"{path} must be a mapping with a 'frames' list")
    extra = sorted(set(data) - {"frames"})
    if extra:
        raise InputError(f"{path}: unknown top-level key {extra[0]!r} (only 'frames')")
    frames = data["frames"]
    if not isinstance(frames, list) or not frames:
        raise InputError(f"{path}: key 'frames' must be a non-empty list")
    for i, e in enumerate(frames):
        if not isinstance(e, dict):
            raise InputError(f"{path}: frames[{i}] must be a mapping, got {type(e).__name__}")
        unknown = sorted(set(e) - set(FRAME_KEYS))
        if unknown:
            raise InputError(f"{path}: frames[{i}].{unknown[0]} is not a key (keys: {', '.join(FRAME_KEYS)})")
        for key in ("name", "depth"):
            if key not in e:
                raise InputError(f"{path}: frames[{i}] has no '{key}'")
    return frames


def _folder_entries(fdir: Path) -> list[dict]:
    depths = sorted(fdir.glob("*.depth.png"))
    if not depths:
        raise InputError(f"no {MANIFEST_NAME} and no *.depth.png in the frames folder {fdir}")
    out = []
    for p in depths:
        stem = p.name[: -len(".depth.png")]
        color = fdir / f"{stem}.color.png"
        out.append({"name": stem, "depth": p.name, "color": color.name if color.is_file() else None})
    return out


def _read_entry(fdir: Path, ldir: Path, i: int, e: dict, manifest: str | None, labels: bool = True) -> RealFrame:
    from multicup.datasets.files import (
        intrinsics_depth_scale,
        read_camera_pose,
        read_color,
        read_depth,
        read_instances,
        read_intrinsics,
    )

    where = f"{ldir / manifest}: frames[{i}]" if manifest else f"frame {e['name']}"

    def fail(key: str, why: str) -> InputError:
        return InputError(f"{where}.{key}: {why}")

    name = e["name"]
    if not isinstance(name, str) or not name.strip() or "/" in name or "\\" in name or name.startswith("."):
        raise fail("name", f"must be a file-name-safe string, got {name!r}")
    paths = {}
    for key in ("depth", "intrinsics", "color", "camera_pose"):
        v = e.get(key, "intrinsics.json" if key == "intrinsics" else None)
        if v is None and key in ("color", "camera_pose"):
            continue
        if not isinstance(v, str) or not v.strip():
            raise fail(key, f"must be a path relative to {fdir}, got {v!r}")
        paths[key] = fdir / v
        if not paths[key].is_file():
            raise fail(key, f"file not found: {paths[key]}")
    scale = e.get("depth_scale")
    if scale is None:
        try:
            scale = intrinsics_depth_scale(paths["intrinsics"]) or DEFAULT_DEPTH_SCALE
        except InputError as exc:
            raise fail("intrinsics", str(exc)) from None
    if not _positive_number(scale):
        raise fail("depth_scale", f"must be a number > 0 (metres per unit), got {scale!r}")
    max_depth = e.get("max_depth_m", DEFAULT_MAX_DEPTH_M)
    if max_depth is not None and not _positive_number(max_depth):
        raise fail("max_depth_m", f"must be a number > 0 (metres) or null, got {max_depth!r}")
    try:
        depth = read_depth(paths["depth"], float(scale))
    except InputError as exc:
        raise fail("depth", str(exc)) from None
    if max_depth is not None:
        depth = np.where(depth > float(max_depth), np.float32(0), depth).astype(np.float32)
        if not (depth > 0).any():
            raise fail("max_depth_m", f"no depth reading of {paths['depth'].name} lies within {max_depth} m")
    H, W = depth.shape
    try:
        intr = read_intrinsics(paths["intrinsics"], W, H)
    except InputError as exc:
        raise fail("intrinsics", str(exc)) from None
    T = default_T_world_camera()
    if "camera_pose" in paths:
        try:
            T = validate_transform(read_camera_pose(paths["camera_pose"]), name="camera_pose")
        except InputError as exc:
            raise fail("camera_pose", str(exc)) from None
    color = None
    if "color" in paths:
        try:
            color = read_color(paths["color"], (H, W))
        except InputError as exc:
            raise fail("color", str(exc)) from None
    inst_p, sup_p = ldir / f"{name}.instances.png", ldir / f"{name}.support.png"
    instances = read_instances(inst_p, (H, W)) if labels and inst_p.is_file() else None
    support = read_support(sup_p, (H, W)) if labels and sup_p.is_file() else None
    return RealFrame(name, depth, intr, T, color, instances, support)


def _positive_number(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and bool(np.isfinite(v)) and v > 0
