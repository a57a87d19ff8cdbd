"""Readers for the files a user hands the CLI: depth, intrinsics, camera pose, affordance, masks.

Every reader validates what it reads and raises :class:`multicup.errors.InputError` with a message that
names the file and the problem.

Formats
-------
depth
    ``.npy``: float array in metres (0 or NaN = invalid), or an integer array with ``depth_scale``.
    ``.png``: 16-bit greyscale; ``depth_scale`` (metres per unit) is required, e.g. ``1e-4`` for the
    Suction FCN data (deci-millimetres) or ``1e-3`` for RealSense / GraspNet (millimetres). 8-bit PNG
    depth is refused: it is not metric.
intrinsics
    ``.txt``: a 3x3 whitespace-separated matrix (the Suction FCN ``camera-intrinsics.txt`` layout);
    ``.npy``: a (3, 3) array; ``.json``: ``{"fx", "fy", "cx", "cy"}`` or ``{"K": 3x3}`` (optional
    ``"width"``, ``"height"``, checked against the depth); ``.intr``: the autolab / Dex-Net
    ``CameraIntrinsics`` JSON (``_fx``, ``_fy``, ``_cx``, ``_cy``, ``_width``, ``_height``; also read from a
    ``.json`` with those keys); ``.mat``: a GraspNet / SuctionNet ``meta.mat`` (``intrinsic_matrix``, and
    ``factor_depth``, stored depth units per metre, which :func:`intrinsics_depth_scale` turns into the
    depth scale).
camera pose
    ``T_world_camera`` (4, 4) as ``.txt``, ``.npy`` or ``.json`` (``{"T_world_camera": 4x4}``).
affordance
    ``.png`` (8- or 16-bit, scaled to [0, 1]), ``.npy`` (float in [0, 1]), or ``.h5``: the Suction FCN
    output layout, dataset ``results`` of shape (1, 3, h, w), channel 1 = suction affordance (a 2-D
    dataset is taken as is). Maps at another resolution are resized to the depth image if both axes
    share one integer scale factor (the Suction FCN output is at 1/8); anything else is an error.
mask
    ``.png`` or ``.npy``; non-zero = inside.
instances
    ``.png`` (8- or 16-bit greyscale or palette, e.g. a GraspNet / SuctionNet ``label/*.png``) or ``.npy``
    (an integer array): the label of each pixel's object, 0 = no object, of the depth's shape.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.geometry.transforms import validate_transform
from multicup.images import validate_affordance, validate_depth


def _existing(path: str | Path, what: str) -> Path:
    p = Path(path)
    if not p.exists():
        raise InputError(f"{what} file not found: {p}")
    if not p.is_file():
        raise InputError(f"{what} path is not a file: {p}")
    return p


def _read_image(p: Path, what: str) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(p) as im:
            if im.width * im.height > MAX_INPUT_PIXELS:
                raise InputError(f"{what} image {p} is {im.width}x{im.height}: more than {MAX_INPUT_PIXELS} pixels")
            im.load()
            mode = im.mode
            arr = np.array(im)
    except InputError:
        raise
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError, EOFError, struct.error, Image.DecompressionBombError,
            MemoryError) as exc:  # PIL reports a damaged PNG chunk as a SyntaxError
        raise InputError(f"cannot read {what} image {p}: {exc}") from None
    if mode in ("I;16", "I;16B", "I;16L"):
        arr = arr.astype(np.uint16)
    return arr


#: Most pixels (elements) an input image or array may have: 50 million, e.g. 8000 x 6000. Larger files,
#: or an .npy header that claims more (a crafted or damaged file), are refused before anything is allocated.
MAX_INPUT_PIXELS = 50_000_000


def _read_npy(p: Path, what: str) -> np.ndarray:
    try:
        # memory-mapped first: the header's shape is checked before anything is read or allocated, and a
        # file too short for that shape (cut off, or a crafted header) fails here
        mapped = np.load(p, mmap_mode="r", allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        why = "the file is shorter than its header says (cut off?)" if "mmap length" in str(exc) else str(exc)
        raise InputError(f"cannot read {what} array {p}: {why}") from None
    if not isinstance(mapped, np.ndarray):
        raise InputError(f"cannot read {what} array {p}: not a single .npy array")
    if mapped.size > MAX_INPUT_PIXELS:
        raise InputError(f"{what} array {p} has shape {mapped.shape}: more than {MAX_INPUT_PIXELS} elements")
    try:
        return np.array(mapped)
    except (ValueError, OSError, MemoryError) as exc:
        raise InputError(f"cannot read {what} array {p}: {exc}") from None


def _read_matrix_text(p: Path, what: str) -> np.ndarray:
    try:
        return np.loadtxt(p, dtype=np.float64, ndmin=2)
    except (ValueError, OSError) as exc:
        raise InputError(f"cannot read {what} matrix {p}: {exc}") from None


def _is_number(v: object) -> bool:
    """A JSON number: int or float, never a bool (``true`` is not 1)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _json_number(data: dict, key: str, what: str, p: Path) -> float:
    v = data[key]
    if not _is_number(v):
        raise InputError(f"{what} {p}: {key!r} must be a number, got {json.dumps(v)}")
    return float(v)


def _json_matrix(value: object, shape: tuple[int, int], what: str, p: Path) -> np.ndarray:
    """A JSON list of ``shape[0]`` rows of ``shape[1]`` numbers (no bools, strings, nulls or ragged rows)."""
    n, m = shape
    if not isinstance(value, list) or len(value) != n:
        got = f"{len(value)} rows" if isinstance(value, list) else json.dumps(value)[:40]
        raise InputError(f"{what} {p} must be a {n}x{m} list of rows, got {got}")
    for i, row in enumerate(value):
        if not isinstance(row, list) or len(row) != m:
            got = f"{len(row)} values" if isinstance(row, list) else json.dumps(row)[:40]
            raise InputError(f"{what} {p}: row {i} must hold {m} numbers, got {got}")
        for j, v in enumerate(row):
            if not _is_number(v):
                raise InputError(f"{what} {p}: entry [{i}][{j}] must be a number, got {json.dumps(v)[:40]}")
    return np.asarray(value, dtype=np.float64)


def _read_json(p: Path, what: str):
    try:
        return json.loads(p.read_text())
    except (ValueError, OSError) as exc:
        raise InputError(f"cannot read {what} {p}: {exc}") from None


def _numeric_array(arr: np.ndarray, what: str, p: Path) -> np.ndarray:
    """An .npy matrix must hold numbers (not bools, strings or complex values)."""
    if arr.dtype == bool or not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
        raise InputError(f"{what} {p} must hold real numbers, got dtype {arr.dtype}")
    return arr.astype(np.float64)


def read_depth(path: str | Path, depth_scale: float | None = None) -> np.ndarray:
    """Read a depth image as (H, W) float32 metres, 0 = invalid.

    Parameters
    ----------
    path : .png (16-bit) or .npy
    depth_scale : float, metres per stored unit; required for PNG and integer arrays
    """
    p = _existing(path, "depth")
    if depth_scale is not None and not (np.isfinite(depth_scale) and depth_scale > 0):
        raise InputError(f"depth scale must be > 0, got {depth_scale}")
    suffix = p.suffix.lower()
    if suffix == ".npy":
        arr = _read_npy(p, "depth")
        if np.issubdtype(arr.dtype, np.integer):
            if depth_scale is None:
                raise InputError(f"depth {p} holds integers ({arr.dtype}): give the depth scale in metres per unit")
            arr = arr.astype(np.float64) * depth_scale
        elif depth_scale is not None:
            arr = arr * depth_scale
    elif suffix in (".png", ".tif", ".tiff"):
        arr = _read_image(p, "depth")
        if arr.dtype == np.uint8:
            raise InputError(f"depth {p} is an 8-bit image: 8-bit depth is not metric; use 16-bit PNG or .npy in metres")
        if arr.ndim != 2:
            raise InputError(f"depth {p} must be a single-channel image, got shape {arr.shape}")
        if np.issubdtype(arr.dtype, np.integer):
            if depth_scale is None:
                raise InputError(
                    f"depth {p} is a 16-bit image: give the depth scale in metres per unit "
                    "(e.g. 0.0001 for Suction FCN, 0.001 for RealSense/GraspNet)"
                )
            arr = arr.astype(np.float64) * depth_scale
    else:
        raise InputError(f"depth {p}: unsupported file type {suffix!r} (use .png or .npy)")
    return validate_depth(arr.astype(np.float32) if np.issubdtype(arr.dtype, np.floating) else arr, name=f"depth {p.name}")


#: The keys of an autolab / Dex-Net ``.intr`` file (``autolab_core.CameraIntrinsics.save``) that are read.
AUTOLAB_KEYS = ("_fx", "_fy", "_cx", "_cy")


def _json_intrinsics(p: Path, width: int, height: int) -> np.ndarray:
    """K (3, 3) from a ``.json`` or autolab ``.intr`` file; the file's image size, if it gives one, must be
    ``width`` x ``height``."""
    data = _read_json(p, "intrinsics")
    if not isinstance(data, dict):
        raise InputError(f"intrinsics {p} must hold 'K' (3x3) or 'fx', 'fy', 'cx', 'cy' (a JSON object), "
                         f"got a {type(data).__name__}")
    prefix = "_" if all(k in data for k in AUTOLAB_KEYS) else ""
    if prefix == "" and p.suffix.lower() == ".intr":
        missing = [k for k in AUTOLAB_KEYS if k not in data]
        raise InputError(f"intrinsics {p} (an autolab .intr file) has no {', '.join(repr(k) for k in missing)}")
    if not prefix and "K" in data:
        K = _json_matrix(data["K"], (3, 3), "intrinsics", p)
    elif prefix or all(k in data for k in ("fx", "fy", "cx", "cy")):
        fx, fy, cx, cy = (_json_number(data, prefix + k, "intrinsics", p) for k in ("fx", "fy", "cx", "cy"))
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64)
    else:
        raise InputError(f"intrinsics {p} must hold 'K' (3x3), 'fx', 'fy', 'cx', 'cy', or the autolab .intr keys "
                         f"'_fx', '_fy', '_cx', '_cy'")
    size = [prefix + "width", prefix + "height"]
    if all(k in data for k in size):
        w, h = (_json_number(data, k, "intrinsics", p) for k in size)
        if (w, h) != (width, height):
            raise InputError(f"intrinsics {p} are for a {w:g}x{h:g} image ({size[0]!r}, {size[1]!r}), "
                             f"the depth is {width}x{height}")
    return K


def read_graspnet_meta(path: str | Path, what: str = "meta") -> tuple[np.ndarray, float, np.ndarray]:
    """``(K (3, 3) float64, factor_depth, cls_indexes (M,) int64)`` from a GraspNet / SuctionNet ``meta.mat``.

    ``factor_depth`` is the number of stored depth units per metre (1000: millimetres), > 0.

    Raises
    ------
    InputError
        A missing or unreadable file (not a MATLAB file), no ``intrinsic_matrix`` or ``factor_depth``, a
        matrix that is not 3x3 numbers, a ``factor_depth`` that is not one number > 0.
    """
    import scipy.io
    from scipy.io.matlab import MatReadError

    p = _existing(path, what)
    try:
        m = scipy.io.loadmat(p)
    except (MatReadError, ValueError, OSError, NotImplementedError, IndexError, TypeError, EOFError) as exc:
        raise InputError(f"cannot read {what} {p} as a MATLAB .mat file: {exc}") from None
    for key in ("intrinsic_matrix", "factor_depth"):
        if key not in m:
            raise InputError(f"{what} {p} has no '{key}' (a GraspNet / SuctionNet meta.mat holds both)")
    K = np.asarray(m["intrinsic_matrix"])
    if K.shape != (3, 3) or K.dtype.kind not in "fiu":
        raise InputError(f"{what} {p}: 'intrinsic_matrix' must be a 3x3 matrix of numbers, got shape {K.shape}, "
                         f"dtype {K.dtype}")
    factor_arr = np.asarray(m["factor_depth"])
    if factor_arr.size != 1 or factor_arr.dtype.kind not in "fiu":
        raise InputError(f"{what} {p}: 'factor_depth' must be one number, got shape {factor_arr.shape}")
    factor = float(factor_arr.ravel()[0])
    if not (np.isfinite(factor) and factor > 0):
        raise InputError(f"{what} {p}: factor_depth must be > 0, got {factor}")
    try:
        ids = np.asarray(m.get("cls_indexes", np.zeros((1, 0))), dtype=np.int64).ravel()
    except (TypeError, ValueError):
        raise InputError(f"{what} {p}: 'cls_indexes' must hold integers") from None
    return K.astype(np.float64), factor, ids


def intrinsics_depth_scale(path: str | Path) -> float | None:
    """The depth scale (metres per stored unit) an intrinsics file sets, or None.

    Only a GraspNet / SuctionNet ``meta.mat`` sets one: ``1 / factor_depth`` (0.001 for their
    millimetre PNGs). The CLI uses it when ``--depth-scale`` is not given.
    """
    p = Path(path)
    if p.suffix.lower() != ".mat":
        return None
    return 1.0 / read_graspnet_meta(p, "intrinsics")[1]


def read_intrinsics(path: str | Path, width: int, height: int) -> Intrinsics:
    """Read pinhole intrinsics for an image of ``width`` x ``height`` pixels.

    Parameters
    ----------
    path : .txt (3x3), .npy (3, 3), .json, autolab .intr or GraspNet / SuctionNet meta .mat (see the module)
    width, height : int, pixels, the depth image's size (a file that names another size is refused)
    """
    p = _existing(path, "intrinsics")
    suffix = p.suffix.lower()
    if suffix in (".json", ".intr"):
        K = _json_intrinsics(p, width, height)
    elif suffix == ".mat":
        K = read_graspnet_meta(p, "intrinsics")[0]
    elif suffix == ".npy":
        K = _numeric_array(_read_npy(p, "intrinsics"), "intrinsics", p)
    else:
        K = _read_matrix_text(p, "intrinsics")
    if K.shape != (3, 3):
        raise InputError(f"intrinsics {p} must be a 3x3 matrix, got shape {K.shape}")
    try:
        intr = Intrinsics.from_matrix(K, width, height)
    except InputError as exc:
        raise InputError(f"intrinsics {p}: {exc}") from None
    if not (0 <= intr.cx < width and 0 <= intr.cy < height):
        raise InputError(f"intrinsics {p}: principal point ({intr.cx}, {intr.cy}) lies outside the {width}x{height} image")
    return intr


def read_camera_pose(path: str | Path) -> np.ndarray:
    """Read ``T_world_camera`` (4, 4) from .txt, .npy or .json."""
    p = _existing(path, "camera pose")
    suffix = p.suffix.lower()
    if suffix == ".json":
        data = _read_json(p, "camera pose")
        if isinstance(data, dict) and "T_world_camera" not in data:
            raise InputError(f"camera pose {p} must hold 'T_world_camera' (4x4) or be a 4x4 list of rows")
        T = _json_matrix(data["T_world_camera"] if isinstance(data, dict) else data, (4, 4), "camera pose", p)
    elif suffix == ".npy":
        T = _numeric_array(_read_npy(p, "camera pose"), "camera pose", p)
    else:
        T = _read_matrix_text(p, "camera pose")
    return validate_transform(T, name=f"camera pose {p.name}")


def resize_to(arr: np.ndarray, shape: tuple[int, int], name: str) -> np.ndarray:
    """Resize a (h, w) float map to ``shape`` (bilinear) when both axes share one integer factor."""
    h, w = arr.shape
    H, W = shape
    if (h, w) == (H, W):
        return arr
    fy, fx = H / h, W / w
    if abs(fy - fx) > 1e-9:
        raise InputError(f"{name} is {h}x{w} but the depth is {H}x{W}: the aspect ratios differ")
    f = fy if fy >= 1 else 1 / fy
    if abs(f - round(f)) > 1e-9:
        raise InputError(f"{name} is {h}x{w} but the depth is {H}x{W}: the scale factor {fy:.4g} is not an integer ratio")
    from PIL import Image

    return np.asarray(Image.fromarray(arr.astype(np.float32), mode="F").resize((W, H), Image.BILINEAR), dtype=np.float32)


def read_affordance(path: str | Path, shape: tuple[int, int]) -> np.ndarray:
    """Read a single-cup affordance map, resized to ``shape`` = (H, W): (H, W) float32 in [0, 1]."""
    p = _existing(path, "affordance")
    suffix = p.suffix.lower()
    if suffix in (".h5", ".hdf5"):
        import h5py

        try:
            with h5py.File(p, "r") as f:
                if "results" not in f or not isinstance(f["results"], h5py.Dataset):
                    raise InputError(f"affordance {p} has no dataset 'results' (the Suction FCN layout)")
                ds = f["results"]
                if ds.size > MAX_INPUT_PIXELS:
                    raise InputError(f"affordance {p}: dataset 'results' has shape {ds.shape}: more than "
                                     f"{MAX_INPUT_PIXELS} elements")
                if ds.dtype.kind not in "fiub":
                    raise InputError(f"affordance {p}: dataset 'results' must hold numbers, got dtype {ds.dtype}")
                data = np.asarray(ds)
        except InputError:
            raise
        except (OSError, RuntimeError, KeyError, ValueError, TypeError) as exc:  # h5py's errors for damaged files
            raise InputError(f"cannot read affordance {p}: {exc}") from None
        if data.ndim == 4 and data.shape[0] == 1 and data.shape[1] >= 2:
            arr = data[0, 1]
        elif data.ndim == 2:
            arr = data
        else:
            raise InputError(f"affordance {p}: dataset 'results' must be (1, C>=2, h, w) or (h, w), got {data.shape}")
        arr = arr.astype(np.float32)
    elif suffix == ".npy":
        arr = _read_npy(p, "affordance")
        if arr.ndim != 2:
            raise InputError(f"affordance {p} must be 2-D (h, w), got shape {arr.shape}")
        if not np.issubdtype(arr.dtype, np.floating):
            raise InputError(f"affordance {p} must be a float array in [0, 1], got dtype {arr.dtype}")
        arr = arr.astype(np.float32)
    elif suffix == ".png":
        img = _read_image(p, "affordance")
        if img.ndim != 2:
            raise InputError(f"affordance {p} must be a greyscale image, got shape {img.shape}")
        scale = 255.0 if img.dtype == np.uint8 else 65535.0
        arr = img.astype(np.float32) / scale
    else:
        raise InputError(f"affordance {p}: unsupported file type {suffix!r} (use .png, .npy or .h5)")
    return validate_affordance(resize_to(arr, shape, f"affordance {p.name}"), name=f"affordance {p.name}")


def read_color(path: str | Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Read a colour image as (H, W, 3) uint8 (greyscale is expanded), checked against ``shape``."""
    img = _read_image(_existing(path, "colour"), "colour")
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    img = img[..., :3]
    if shape is not None and img.shape[:2] != tuple(shape):
        raise InputError(f"colour image {path} is {img.shape[:2]}, the depth is {tuple(shape)}")
    return img


def read_mask(path: str | Path, shape: tuple[int, int]) -> np.ndarray:
    """Read a workspace mask of ``shape``: (H, W) bool, True = inside."""
    p = _existing(path, "mask")
    arr = _read_npy(p, "mask") if p.suffix.lower() == ".npy" else _read_image(p, "mask")
    if arr.ndim == 3:
        arr = arr[..., 0]
    if arr.shape != tuple(shape):
        raise InputError(f"mask {p} is {arr.shape}, the depth is {tuple(shape)}")
    return arr.astype(bool)


def read_workspace(
    mask_path: str | Path | None, background_path: str | Path | None, shape: tuple[int, int], depth_scale: float | None
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The optional workspace inputs of a bin-picking cell: a mask of the bin region and the depth of
    the empty bin (same format and scale as the depth). Returns ``(mask, background)``, each None if
    its path is None."""
    mask = read_mask(mask_path, shape) if mask_path else None
    background = None
    if background_path:
        background = read_depth(background_path, depth_scale)
        if background.shape != tuple(shape):
            raise InputError(f"background {background_path} is {background.shape}, the depth is {tuple(shape)}")
    return mask, background


def read_instances(path: str | Path, shape: tuple[int, int]) -> np.ndarray:
    """Read an instance label image of ``shape`` = (H, W): (H, W) int64, 0 = no object, k >= 1 = object k.

    Parameters
    ----------
    path : .png (8- or 16-bit single channel, or a palette image: the palette indices) or .npy (integer)
    shape : (H, W), the depth's; a label image is never resized

    Raises
    ------
    InputError
        Missing or unreadable file, an unsupported type, a colour image, a float or bool array, a shape
        other than ``shape``, or negative labels.
    """
    p = _existing(path, "instances")
    suffix = p.suffix.lower()
    if suffix == ".npy":
        arr = _read_npy(p, "instances")
    elif suffix == ".png":
        arr = _read_image(p, "instances")
    else:
        raise InputError(f"instances {p}: unsupported file type {suffix!r} (use .png or .npy)")
    if arr.ndim != 2:
        raise InputError(f"instances {p} must be a single-channel label image, got shape {arr.shape}")
    if arr.dtype == bool or not np.issubdtype(arr.dtype, np.integer):
        raise InputError(f"instances {p} must hold integer labels (0 = no object), got dtype {arr.dtype}")
    if arr.shape != tuple(shape):
        raise InputError(f"instances {p} is {arr.shape[0]}x{arr.shape[1]}, the depth is {shape[0]}x{shape[1]}")
    if arr.size and int(arr.min()) < 0:
        raise InputError(f"instances {p} has negative labels (min {int(arr.min())}); 0 = no object")
    return arr.astype(np.int64)
