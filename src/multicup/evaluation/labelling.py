"""Hand-made ground-truth labels of real depth frames, rendered from polygon specs.

A label spec (one YAML file per frame) lists hand-drawn polygons in full-resolution pixel coordinates
``[u, v]`` (u = column, v = row): optional support regions (``container``: the walls and rim of the main
container, class 2; ``support``: the table top or the container's floor, class 1; later entries overwrite
earlier ones) and the objects, drawn in order so that a later object lies on top of an earlier one. An
optional ``refine`` step resets object pixels whose depth lies within ``min_height_m`` of the plane
fitted to the class-1 pixels (support showing through a loosely drawn polygon).

Rendering gives two images of the depth's size:

- instances : (H, W) uint16, 0 = not an object, k = the spec's k-th object (1-based);
- support : (H, W) uint8, 0 = elsewhere, 1 = support surface, 2 = container walls and rim; object
  pixels are 0 (objects win).

A set of frames is described by a manifest ``frames.yaml`` in the labels folder (read with the frames by
:func:`multicup.datasets.frames.read_frames`); :func:`multicup.evaluation.labelset.label_set` renders every
frame of a set, writes its PNGs beside the specs and an overlay picture for checking by eye.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import yaml
from PIL import Image, ImageDraw
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError

from multicup.datasets.frames import RealFrame
from multicup.errors import InputError, settings_error
from multicup.geometry.camera import Intrinsics
from multicup.geometry.planes import robust_plane
from multicup.outputs import atomic_write_with

log = logging.getLogger(__name__)

#: Class values of the support image.
ELSEWHERE, SUPPORT, CONTAINER = 0, 1, 2
#: Fewest valid class-1 pixels a plane is fitted to.
MIN_PLANE_PIXELS = 50


# --- the spec -------------------------------------------------------------------------------------


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


def _check_polygon(polygon: list[list[float]]) -> list[list[float]]:
    for i, vertex in enumerate(polygon):
        if len(vertex) != 2:
            raise ValueError(f"vertex {i} must be [u, v], got {vertex}")
        if not all(np.isfinite(vertex)):
            raise ValueError(f"vertex {i} must be finite, got {vertex}")
    return polygon


#: A polygon: at least 3 vertices [u, v], pixels (u = column, v = row), full resolution.
Polygon = Annotated[list[list[float]], Field(min_length=3), AfterValidator(_check_polygon)]


class Region(_Frozen):
    """A support region: ``kind`` container (class 2) or support (class 1), a polygon of [u, v] pixels."""

    kind: Literal["container", "support"]
    polygon: Polygon


class ObjectLabel(_Frozen):
    """One object: a name for people and a polygon of [u, v] pixels (at least 3 vertices)."""

    name: str = Field(min_length=1)
    polygon: Polygon


class Refine(_Frozen):
    """Depth refinement: object pixels within ``min_height_m`` (metres) of the support plane are reset to 0."""

    min_height_m: float = Field(gt=0, le=0.1)


class LabelSpec(_Frozen):
    """The polygon spec of one frame (see the module docstring)."""

    frame: str = Field(min_length=1)
    support: list[Region] = []
    objects: list[ObjectLabel] = Field(min_length=1)
    refine: Refine | None = None


def _read_yaml(path: Path, what: str) -> object:
    if not path.is_file():
        raise InputError(f"{what} {path} does not exist")
    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(f"cannot read {what} {path}: {first}") from None


def _validated(model: type[BaseModel], data: object, what: str, path: Path | str):
    """``model.model_validate(data)``; a failure becomes a one-line InputError naming the key."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise settings_error(exc, f"{what} {path}" if str(path) else what, InputError, key="key '{}'") from None


def parse_spec(data: object, source: str = "") -> LabelSpec:
    """Validate a label spec given as plain data (the parsed YAML); ``source`` names it in messages.

    Raises
    ------
    InputError
        A missing, unknown or malformed key; the message names it (``objects.2.polygon``).

    Examples
    --------
    >>> spec = parse_spec({"frame": "f", "objects": [{"name": "box", "polygon": [[0, 0], [4, 0], [4, 4]]}]})
    >>> len(spec.objects), spec.refine is None
    (1, True)
    """
    return _validated(LabelSpec, data, "label spec", source)


def load_spec(path: str | Path) -> LabelSpec:
    """Read and validate a label spec YAML file (see :func:`parse_spec`)."""
    p = Path(path)
    return parse_spec(_read_yaml(p, "label spec"), str(p))


# --- rendering ------------------------------------------------------------------------------------


def _fill(image: Image.Image, polygon: list[list[float]], value: int) -> None:
    ImageDraw.Draw(image).polygon([(float(u), float(v)) for u, v in polygon], fill=value, outline=value)


def rasterise(spec: LabelSpec, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Draw a spec's polygons (PIL, vertices at pixel centres, outlines included).

    Parameters
    ----------
    spec : the frame's label spec
    shape : (H, W), pixels

    Returns
    -------
    instances : (H, W) uint16, 0 = none, k = object k (later objects drawn over earlier ones)
    support : (H, W) uint8, the classes of the support regions alone (objects not yet removed)

    Examples
    --------
    >>> spec = parse_spec({"frame": "f", "objects": [{"name": "a", "polygon": [[1, 1], [3, 1], [3, 3], [1, 3]]}]})
    >>> inst, sup = rasterise(spec, (5, 6))
    >>> int((inst == 1).sum()), int(sup.max())
    (9, 0)
    """
    h, w = int(shape[0]), int(shape[1])
    if h <= 0 or w <= 0:
        raise InputError(f"label image shape must be positive (H, W), got {shape}")
    if len(spec.objects) > np.iinfo(np.uint16).max:
        raise InputError(f"label spec {spec.frame}: at most 65535 objects, got {len(spec.objects)}")
    inst = Image.new("I", (w, h), 0)
    for k, obj in enumerate(spec.objects, start=1):
        _fill(inst, obj.polygon, k)
    sup = Image.new("L", (w, h), ELSEWHERE)
    for region in spec.support:
        _fill(sup, region.polygon, SUPPORT if region.kind == "support" else CONTAINER)
    return np.asarray(inst, dtype=np.int32).astype(np.uint16), np.asarray(sup, dtype=np.uint8).copy()


def refine_instances(instances: np.ndarray, support: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics,
                     min_height_m: float) -> tuple[np.ndarray, int]:
    """Reset object pixels whose depth lies within ``min_height_m`` of the support plane.

    The plane is fitted (:func:`multicup.geometry.planes.robust_plane`) to the pixels of class 1 that are no object and have a
    valid depth. Object pixels without a valid depth are kept.

    Parameters
    ----------
    instances : (H, W) uint16, object ids, 0 = none
    support : (H, W) uint8, classes (1 = support surface)
    depth : (H, W) float32, metres, 0 = invalid
    intrinsics : the depth's pinhole intrinsics
    min_height_m : float, metres, > 0

    Returns
    -------
    instances : (H, W) uint16, a refined copy
    removed : int, pixels reset to 0

    Raises
    ------
    InputError
        Fewer than :data:`MIN_PLANE_PIXELS` valid class-1 pixels.
    """
    plane_px = (support == SUPPORT) & (instances == 0) & (depth > 0)
    if plane_px.sum() < MIN_PLANE_PIXELS:
        raise InputError(f"refine needs at least {MIN_PLANE_PIXELS} support (class 1) pixels with depth, "
                         f"got {int(plane_px.sum())}: draw a support region or drop 'refine'")
    vv, uu = np.nonzero(plane_px)
    stride = max(1, len(vv) // 200_000)
    normal, origin = robust_plane(intrinsics.unproject_pixels(depth, vv[::stride], uu[::stride]))
    ov, ou = np.nonzero((instances > 0) & (depth > 0))
    height = (intrinsics.unproject_pixels(depth, ov, ou) - origin) @ normal
    flat = np.abs(height) < min_height_m
    out = instances.copy()
    out[ov[flat], ou[flat]] = 0
    return out, int(flat.sum())


@dataclass(frozen=True)
class Labels:
    """The rendered labels of one frame.

    Attributes
    ----------
    instances : (H, W) uint16, 0 = not an object, k = object k
    support : (H, W) uint8, 0 = elsewhere, 1 = support surface, 2 = container; 0 on object pixels
    refined : int, object pixels the depth refinement reset to 0
    """

    instances: np.ndarray
    support: np.ndarray
    refined: int = 0


def render_labels(spec: LabelSpec, depth: np.ndarray, intrinsics: Intrinsics | None = None) -> Labels:
    """Render a spec into its instance and support images.

    Parameters
    ----------
    spec : the frame's label spec
    depth : (H, W) float32, metres, 0 = invalid; its shape sets the images' shape
    intrinsics : the depth's intrinsics; required when the spec has ``refine``

    Examples
    --------
    >>> depth = np.full((30, 40), 1.0, np.float32)
    >>> spec = parse_spec({"frame": "f", "objects": [{"name": "a", "polygon": [[0, 0], [9, 0], [9, 9], [0, 9]]}],
    ...                    "support": [{"kind": "support", "polygon": [[0, 0], [39, 0], [39, 29], [0, 29]]}]})
    >>> lab = render_labels(spec, depth)
    >>> int((lab.instances > 0).sum()), int((lab.support == 1).sum())
    (100, 1100)
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise InputError(f"depth must be (H, W), got shape {depth.shape}")
    instances, support = rasterise(spec, depth.shape)
    refined = 0
    if spec.refine is not None:
        if intrinsics is None:
            raise InputError(f"label spec {spec.frame}: 'refine' needs the frame's intrinsics")
        instances, refined = refine_instances(instances, support, depth, intrinsics, spec.refine.min_height_m)
    support = np.where(instances > 0, ELSEWHERE, support).astype(np.uint8)
    return Labels(instances=instances, support=support, refined=refined)


# --- files ----------------------------------------------------------------------------------------


def write_png(path: str | Path, image: np.ndarray) -> Path:
    """Write a (H, W) uint8 / uint16 or (H, W, 3) uint8 array as a PNG, atomically."""
    img = Image.fromarray(np.ascontiguousarray(image))
    return atomic_write_with(path, lambda f: img.save(f, format="PNG"))


def read_label_png(path: str | Path) -> np.ndarray:
    """Read a label PNG as its (H, W) integer array (uint16 instances or uint8 classes)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"label image {p} does not exist")
    try:
        with Image.open(p) as im:
            return np.array(im)
    except OSError as exc:
        raise InputError(f"cannot read label image {p}: {exc}") from None


def label_paths(labels_dir: str | Path, name: str) -> tuple[Path, Path, Path]:
    """``(<name>.yaml, <name>.instances.png, <name>.support.png)`` in ``labels_dir``."""
    d = Path(labels_dir)
    return d / f"{name}.yaml", d / f"{name}.instances.png", d / f"{name}.support.png"


def render_frame(frame: RealFrame, labels_dir: str | Path) -> Labels:
    """Render one frame's spec (``<labels_dir>/<name>.yaml``) against its depth (``frame`` from
    :func:`multicup.datasets.frames.read_frames`)."""
    spec_path = label_paths(labels_dir, frame.name)[0]
    spec = load_spec(spec_path)
    if spec.frame != frame.name:
        raise InputError(f"label spec {spec_path}: key 'frame' is {spec.frame!r}, the manifest names {frame.name!r}")
    return render_labels(spec, frame.depth, frame.intrinsics)
