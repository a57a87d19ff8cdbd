"""Synthetic bin scenes on disk (format ``multicup-scene/1``): write, read, list, resume.

Layout of a scene folder ``DIR``::

    DIR/manifest.json          {"format": "multicup-scenes/1", "seed": S, "config": {...}}
    DIR/scene_00000.npz        arrays (below)
    DIR/scene_00000.json       metadata (below)
    DIR/scene_00001.npz
    ...

A scene is complete only when both of its files exist. Both are written atomically (temporary file in
``DIR``, then rename), the ``.npz`` first and the ``.json`` last, so a run killed at any moment leaves
either a complete scene or one that :func:`missing_indices` reports as missing (a stray ``.npz`` is
overwritten on the next run). Temporary files are hidden (``.scene_*.tmp``) and ignored.

``scene_{index:05d}.npz`` (a plain ``np.savez_compressed``-compatible zip, with fixed timestamps so
that the same scene gives byte-identical files)
    ``depth``          (H, W) float32, metres (z-depth in the camera frame), 0 = invalid; with sensor noise
                       and holes.
    ``depth_clean``    (H, W) float32, metres, 0 = nothing rendered; the noise-free render.
    ``segmentation``   (H, W) int32: -1 = background (nothing, or the ground around the bin), 0 = the bin
                       (floor and walls), k >= 1 = object k of the metadata's ``objects``.
    ``intrinsics``     (3, 3) float64 pinhole matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``, pixels.
    ``T_world_camera`` (4, 4) float64, maps camera-frame points (OpenCV optical: x right, y down,
                       z forward) into the world frame (z up, bin floor top at z = 0, bin centred at the
                       origin).

``scene_{index:05d}.json``
    ``{"format": "multicup-scene/1", "seed": S, "index": i, "width": W, "height": H,
    "bin": {"inner_size_m": [x, y, z], "wall_thickness_m": t}, "camera": {"height_m", "tilt_deg", ...},
    "objects": [{"id": k, "family": "box", "name": ..., "size_m": [...], "mass_kg": m,
    "position": [x, y, z], "quaternion_xyzw": [x, y, z, w]}, ...], ...}``; world frame, metres. The
    generator adds ``sensor``, ``settle``, ``render`` and ``config``, and in the scenes of a ``packed``
    or ``mixed`` dataset ``layout`` (``"packed"`` or ``"drop"``; a file without it is a drop scene) and
    ``packing`` (the arrangement, ``null`` for a drop scene); see ``docs/scenes.md``.
"""

from __future__ import annotations

import json
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.geometry.transforms import validate_transform
from multicup.outputs import atomic_write_json, atomic_write_with

FORMAT = "multicup-scene/1"
MANIFEST_FORMAT = "multicup-scenes/1"
MANIFEST_NAME = "manifest.json"
ARRAY_KEYS = ("depth", "depth_clean", "segmentation", "intrinsics", "T_world_camera")
_SCENE_RE = re.compile(r"^scene_(\d{5,})\.npz$")


@dataclass(frozen=True, eq=False)
class SyntheticScene:
    """One synthetic scene: images, camera and metadata. Arrays are read-only.

    Parameters
    ----------
    depth : (H, W) float32, metres, 0 = invalid
        Depth with the sensor model applied (equal to ``depth_clean`` when noise is off).
    depth_clean : (H, W) float32, metres, 0 = nothing rendered
    segmentation : (H, W) int32
        -1 = background, 0 = bin (floor and walls), k >= 1 = object with ``"id": k`` in ``metadata["objects"]``.
    intrinsics : (3, 3) float64, pixels
    T_world_camera : (4, 4) float64
        Maps camera-frame points (OpenCV optical frame) into the world frame (z up, floor top at z = 0).
    metadata : dict
        The JSON document (``format``, ``seed``, ``index``, ``width``, ``height``, ``bin``, ``camera``,
        ``objects``, ...). Treat it as read-only.

    Raises
    ------
    InputError
        If a shape, dtype or value does not match the format.
    """

    depth: np.ndarray
    depth_clean: np.ndarray
    segmentation: np.ndarray
    intrinsics: np.ndarray
    T_world_camera: np.ndarray
    metadata: dict[str, Any] = field(repr=False)

    def __post_init__(self) -> None:
        md = self.metadata
        if not isinstance(md, dict):
            raise InputError(f"scene metadata must be a dict, got {type(md).__name__}")
        if md.get("format") != FORMAT:
            raise InputError(f"scene metadata format must be {FORMAT!r}, got {md.get('format')!r}")
        for key in ("width", "height", "objects"):
            if key not in md:
                raise InputError(f"scene metadata lacks {key!r}")
        shape = (int(md["height"]), int(md["width"]))
        arrays = {
            "depth": (self.depth, np.float32, shape),
            "depth_clean": (self.depth_clean, np.float32, shape),
            "segmentation": (self.segmentation, np.int32, shape),
            "intrinsics": (self.intrinsics, np.float64, (3, 3)),
            "T_world_camera": (self.T_world_camera, np.float64, (4, 4)),
        }
        for name, (arr, dtype, want) in arrays.items():
            arr = np.asarray(arr)
            if arr.shape != want:
                raise InputError(f"scene {name} must be {want}, got {arr.shape}")
            if arr.dtype != dtype:
                if not np.can_cast(arr.dtype, dtype, casting="same_kind"):
                    raise InputError(f"scene {name} must be {np.dtype(dtype).name}, got {arr.dtype}")
                arr = arr.astype(dtype)
            arr = np.array(arr, copy=True) if arr.flags.writeable else arr
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        for name in ("depth", "depth_clean"):
            d = getattr(self, name)
            if not np.all(np.isfinite(d)) or np.any(d < 0):
                raise InputError(f"scene {name} must be finite and >= 0 (0 = invalid)")
        validate_transform(self.T_world_camera, "scene T_world_camera")
        Intrinsics.from_matrix(self.intrinsics, shape[1], shape[0])
        ids = {int(o["id"]) for o in md["objects"]}
        seg_ids = set(np.unique(self.segmentation).tolist()) - {-1, 0}
        if not seg_ids <= ids:
            raise InputError(f"segmentation has ids {sorted(seg_ids - ids)} that are not in the objects list")

    @property
    def camera(self) -> Intrinsics:
        """The pinhole intrinsics as an :class:`~multicup.geometry.camera.Intrinsics`."""
        return Intrinsics.from_matrix(self.intrinsics, self.depth.shape[1], self.depth.shape[0])

    @property
    def index(self) -> int:
        """The scene index within its dataset."""
        return int(self.metadata["index"])

    @property
    def seed(self) -> int:
        """The dataset seed."""
        return int(self.metadata["seed"])

    @property
    def objects(self) -> list[dict[str, Any]]:
        """The objects' metadata (``id``, ``family``, ``name``, ``size_m``, ``mass_kg``, pose)."""
        return list(self.metadata["objects"])


def scene_paths(directory: str | Path, index: int) -> tuple[Path, Path]:
    """``(DIR/scene_{index:05d}.npz, DIR/scene_{index:05d}.json)``."""
    if int(index) < 0:
        raise InputError(f"scene index must be >= 0, got {index}")
    stem = Path(directory) / f"scene_{int(index):05d}"
    return stem.with_suffix(".npz"), stem.with_suffix(".json")


def is_complete(directory: str | Path, index: int) -> bool:
    """True when both files of scene ``index`` exist in ``directory``."""
    npz, js = scene_paths(directory, index)
    return npz.is_file() and js.is_file()


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    return obj


def _npz_writer(arrays: dict[str, np.ndarray]):
    """A writer for :func:`multicup.outputs.atomic_write_with`: a compressed npz with fixed timestamps."""

    def write(f) -> None:
        with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for key, arr in arrays.items():
                info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED
                info._compresslevel = 1  # what ZipFile(compresslevel=1) sets; 2x faster than 6, same size here
                info.external_attr = 0o644 << 16
                with zf.open(info, "w", force_zip64=True) as g:
                    np.lib.format.write_array(g, np.ascontiguousarray(arr), allow_pickle=False)

    return write


def write_scene(directory: str | Path, scene: SyntheticScene) -> tuple[Path, Path]:
    """Write ``scene`` as ``scene_{index:05d}.npz`` then ``.json`` (both atomic) into ``directory``.

    Returns
    -------
    (npz_path, json_path)
    """
    npz, js = scene_paths(directory, scene.index)
    arrays = {key: getattr(scene, key) for key in ARRAY_KEYS}
    atomic_write_with(npz, _npz_writer(arrays))
    atomic_write_json(js, _jsonable(scene.metadata))
    return npz, js


def _pair(path: str | Path) -> tuple[Path, Path]:
    p = Path(path)
    stem = p.with_suffix("") if p.suffix in (".npz", ".json") else p
    return stem.with_suffix(".npz"), stem.with_suffix(".json")


def load_scene(path: str | Path) -> SyntheticScene:
    """Read one scene from its ``.npz``, its ``.json`` or their common stem.

    Parameters
    ----------
    path : path
        ``DIR/scene_00012.npz``, ``DIR/scene_00012.json`` or ``DIR/scene_00012``.

    Returns
    -------
    SyntheticScene

    Raises
    ------
    InputError
        If either file is missing or corrupt, or the contents do not match the format.
    """
    npz, js = _pair(path)
    for p in (npz, js):
        if not p.is_file():
            raise InputError(f"scene file not found: {p} (a scene needs both its .npz and .json)")
    try:
        metadata = json.loads(js.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"corrupt scene metadata {js}: {exc}") from None
    if not isinstance(metadata, dict):
        raise InputError(f"corrupt scene metadata {js}: expected a JSON object")
    try:
        with np.load(npz, allow_pickle=False) as data:
            missing = [k for k in ARRAY_KEYS if k not in data.files]
            if missing:
                raise InputError(f"scene arrays {npz} lack {', '.join(missing)}")
            arrays = {k: data[k] for k in ARRAY_KEYS}
    except InputError:
        raise
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        raise InputError(f"corrupt scene arrays {npz}: {exc}") from None
    try:
        return SyntheticScene(metadata=metadata, **arrays)
    except InputError as exc:
        raise InputError(f"{npz}: {exc}") from None
    except (TypeError, ValueError, KeyError) as exc:
        raise InputError(f"corrupt scene metadata {js}: {exc}") from None


def list_scenes(directory: str | Path) -> list[Path]:
    """The ``.npz`` paths of the complete scenes in ``directory`` (both files present), by index.

    Raises
    ------
    InputError
        If ``directory`` is not a folder.
    """
    d = Path(directory)
    if not d.is_dir():
        raise InputError(f"scene folder not found: {d}")
    found = []
    for p in d.iterdir():
        m = _SCENE_RE.match(p.name)
        if m and p.with_suffix(".json").is_file():
            found.append((int(m.group(1)), p))
    return [p for _, p in sorted(found)]


def missing_indices(directory: str | Path, n: int) -> list[int]:
    """Indices in ``range(n)`` whose scene is not complete in ``directory`` (all of them if it is absent)."""
    d = Path(directory)
    if not d.is_dir():
        return list(range(n))
    done = {int(_SCENE_RE.match(p.name).group(1)) for p in list_scenes(d)}
    return [i for i in range(n) if i not in done]


def scene_is_intact(directory: str | Path, index: int) -> bool:
    """True when both files of scene ``index`` exist and are whole: the ``.npz`` is a zip with its
    central directory (a file cut off anywhere loses it, since it is written last) holding every array
    of :data:`ARRAY_KEYS`, and the ``.json`` parses as a JSON object. Cheap: no array is decompressed."""
    npz, js = scene_paths(directory, index)
    try:
        with zipfile.ZipFile(npz) as z:
            names = set(z.namelist())
        meta = json.loads(js.read_text(encoding="utf-8"))
    except (OSError, zipfile.BadZipFile, UnicodeDecodeError, json.JSONDecodeError, ValueError):
        return False
    return isinstance(meta, dict) and all(f"{k}.npy" in names for k in ARRAY_KEYS)


def damaged_indices(directory: str | Path, n: int) -> list[int]:
    """Indices in ``range(n)`` whose two files both exist but are not whole (:func:`scene_is_intact`):
    what a truncated copy, a full disk or a crash of the file system leaves. A resumed run regenerates them."""
    d = Path(directory)
    if not d.is_dir():
        return []
    out = []
    for p in list_scenes(d):
        i = int(_SCENE_RE.match(p.name).group(1))
        if i < n and not scene_is_intact(d, i):
            out.append(i)
    return out


def ensure_manifest(directory: str | Path, manifest: dict[str, Any]) -> Path:
    """Write ``DIR/manifest.json`` or check that the one there matches ``manifest``.

    ``manifest`` holds what makes the scenes of a folder belong together (format, seed, generator
    configuration); resuming with other settings would silently mix two datasets.

    Raises
    ------
    InputError
        If a manifest exists with different contents or cannot be read.
    """
    path = Path(directory) / MANIFEST_NAME
    want = json.loads(json.dumps(_jsonable({"format": MANIFEST_FORMAT, **manifest})))
    if path.is_file():
        try:
            have = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(f"corrupt manifest {path}: {exc}") from None
        if have != want:
            keys = sorted(k for k in set(have) | set(want) if have.get(k) != want.get(k))
            if "config" in keys and isinstance(have.get("config"), dict):
                keys.remove("config")
                hc, wc = have["config"], want.get("config", {})
                keys += [f"config.{k}" for k in sorted(set(hc) | set(wc)) if hc.get(k) != wc.get(k)]
            raise InputError(
                f"{path.parent} holds scenes made with other settings (differs in: {', '.join(keys)}); "
                "use the same settings to resume, or another output folder"
            )
        return path
    return atomic_write_json(path, want)
