"""The one place that maps an affordance source to a function of ``(depth, intrinsics, T_world_camera)``.

Sources: ``model`` (the shipped SG-U-Net++, or other weights), ``analytic`` (the network-free backend)
and an affordance map that the caller has already loaded (:func:`loaded_affordance_fn`). Files are not
read here (``affordance`` sits below ``datasets`` and ``io``): :func:`multicup.io.frame_source.frame_maps` reads a
map file with :func:`multicup.datasets.files.read_affordance` and hands the array over. The picking
cell adds its simulator-side oracle (:mod:`multicup.cell.oracle`) beside these.

Every function returned here maps a depth image ``(H, W) float32, metres, 0 = invalid``, its
:class:`~multicup.geometry.camera.Intrinsics` and ``T_world_camera`` ((4, 4) or None: the default
frame) to an ``(H, W) float32`` affordance in [0, 1] (:func:`affordance_fn`), or to
:class:`SourceMaps`, the affordance with the object-boundary map of a network that has the boundary head
(:func:`maps_fn`; the planner cuts its object regions there: ``multicup.plan(..., boundary=)``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from multicup.errors import ConfigError, InputError
from multicup.geometry.camera import Intrinsics
from multicup.geometry.decimate import Decimation

#: Names that select a computed backend rather than a file.
BACKENDS = ("model", "analytic")

#: The analytic backend's working pixel footprint (:mod:`multicup.geometry.decimate`): 1 mm, the
#: planner's, so a 640x480 bin frame keeps every pixel and a 12-megapixel frame costs what a VGA one does.
ANALYTIC_PIXEL_M = 0.001

#: ``fn(depth, intrinsics, T_world_camera) -> (H, W) float32 in [0, 1]``.
AffordanceFn = Callable[[np.ndarray, Intrinsics, "np.ndarray | None"], np.ndarray]


@dataclass(frozen=True, eq=False)
class SourceMaps:
    """What an affordance source gives for one depth image.

    Attributes
    ----------
    affordance : (H, W) float32 in [0, 1], zero outside the workspace
    boundary : (H, W) float32 in [0, 1] or None
        Probability of an object boundary within 2 px (the network's boundary head); None for sources
        without one (the analytic backend, a map file, a network without the head).
    """

    affordance: np.ndarray
    boundary: np.ndarray | None = None


#: ``fn(depth, intrinsics, T_world_camera) -> SourceMaps``.
MapsFn = Callable[[np.ndarray, Intrinsics, "np.ndarray | None"], SourceMaps]


def affordance_fn(
    source: str,
    *,
    mask: np.ndarray | None = None,
    background: np.ndarray | None = None,
    weights: str | Path | None = None,
) -> AffordanceFn:
    """The affordance function of a computed backend: :func:`maps_fn` without the boundary map."""
    fn = maps_fn(source, mask=mask, background=background, weights=weights)

    def affordance(depth, intrinsics, T_world_camera=None):
        return fn(depth, intrinsics, T_world_camera).affordance

    return affordance


def maps_fn(
    source: str,
    *,
    mask: np.ndarray | None = None,
    background: np.ndarray | None = None,
    weights: str | Path | None = None,
    working_pixel_m: float | None | str = "default",
) -> MapsFn:
    """The maps function of a computed backend; a network is loaded once, here.

    Parameters
    ----------
    source : "model" or "analytic"
    mask : (H, W) bool, optional, keyword-only
        Workspace (bin) region; pixels outside it are not affordable.
    background : (H, W) float32, metres, optional, keyword-only
        Depth of the empty bin: pixels within 2 cm of it are not affordable.
    weights : path, optional, keyword-only
        Network weights for ``model`` (default: the shipped ones, run by torch); a ``.onnx`` graph runs by
        onnxruntime (:func:`multicup.affordance.onnx_model.load_network`).
    working_pixel_m : float, None or "default", metres, keyword-only
        The network's working pixel footprint (:func:`multicup.affordance.network.predict`); "default":
        ``NETWORK_PIXEL_M`` (2 mm); None: the input's resolution. The maps come back at the input's.

    Raises
    ------
    InputError
        For an unknown ``source``.
    ConfigError
        If the backend's module cannot be imported.
    ModelError
        If the network's weights cannot be loaded.
    """
    if isinstance(working_pixel_m, str) and working_pixel_m != "default":
        raise InputError(f"working_pixel_m must be a length in metres, None or 'default', got {working_pixel_m!r}")
    if source == "analytic":  # (weights are ignored)
        try:
            from multicup.affordance.analytic import analytic_affordance
        except ImportError as exc:
            raise ConfigError(f"affordance 'analytic' needs multicup.affordance.analytic ({exc})") from None

        def analytic(depth, intrinsics, T_world_camera=None):
            dec = Decimation.choose(depth, intrinsics, ANALYTIC_PIXEL_M) if isinstance(intrinsics, Intrinsics) else None
            if dec is None or dec.factor == 1:
                maps = analytic_affordance(depth, intrinsics, T_world_camera=T_world_camera, mask=mask, background=background)
                return SourceMaps(maps.affordance.astype(np.float32))
            maps = analytic_affordance(dec.take(depth, "depth"), dec.intrinsics(intrinsics), T_world_camera=T_world_camera,
                                       mask=None if mask is None else dec.take(mask, "mask"),
                                       background=None if background is None else dec.take(background, "background"))
            return SourceMaps(dec.upsample_map(maps.affordance, depth).astype(np.float32, copy=False))

        return analytic
    if source == "model":
        try:
            from multicup.affordance.network import NETWORK_PIXEL_M, predict, predict_working
            from multicup.affordance.onnx_model import load_network
        except ImportError as exc:
            raise ConfigError(f"affordance 'model' needs multicup.affordance.network ({exc})") from None
        net = load_network(weights or None)  # onnxruntime for a .onnx graph, else torch

        def model(depth, intrinsics, T_world_camera=None):
            pixel = NETWORK_PIXEL_M if working_pixel_m == "default" else working_pixel_m
            if pixel is None or not isinstance(intrinsics, Intrinsics):
                maps = predict(net, depth, intrinsics)
                aff, boundary = maps.affordance, getattr(maps, "boundary", None)
            else:  # only the two maps a source gives are brought back to the input's resolution
                low, dec = predict_working(net, depth, intrinsics, pixel)
                aff, boundary = low.affordance, low.boundary
                if dec.factor > 1:
                    aff = dec.upsample_map(aff, depth)
                    boundary = None if boundary is None else dec.upsample(boundary)
            return SourceMaps(_in_workspace(np.asarray(aff, np.float32), depth, mask, background),
                              None if boundary is None else np.asarray(boundary, np.float32))

        return model
    raise InputError(f"affordance source must be one of {', '.join(BACKENDS)}, got {source!r}")


def loaded_affordance_fn(
    affordance: np.ndarray, *, mask: np.ndarray | None = None, background: np.ndarray | None = None
) -> AffordanceFn:
    """An already loaded affordance map as an affordance function (limited to the workspace).

    Parameters
    ----------
    affordance : (H, W) float in [0, 1]
        For example read with :func:`multicup.datasets.files.read_affordance`.
    mask, background : keyword-only
        As in :func:`affordance_fn`.

    Raises
    ------
    InputError
        When called with a depth image of another shape than ``affordance``.
    """
    aff = np.asarray(affordance)

    def loaded(depth, intrinsics, T_world_camera=None):
        if aff.shape != np.shape(depth):
            raise InputError(f"affordance map {aff.shape} does not match the depth image {np.shape(depth)}")
        return _in_workspace(aff, depth, mask, background)

    return loaded


def describe(source: str, weights: str | Path | None = None) -> str:
    """A short description of a computed backend (for outputs and summaries)."""
    if source == "analytic":
        return "analytic backend"
    return f"network {Path(weights).name}" if weights else "shipped SG-U-Net++ network"


def compute_maps(
    source: str,
    depth: np.ndarray,
    intrinsics: Intrinsics,
    T_world_camera: np.ndarray | None = None,
    *,
    mask: np.ndarray | None = None,
    background: np.ndarray | None = None,
    weights: str | Path | None = None,
) -> tuple[SourceMaps, str]:
    """Single-cup affordance (and boundary map) of one depth image from a computed backend (:func:`maps_fn`).

    A map file as the source: :func:`multicup.io.frame_source.frame_maps`.

    Parameters
    ----------
    source : "model" (the shipped SG-U-Net++, or ``weights``) or "analytic"
    depth : (H, W) float32, metres, 0 = invalid
    intrinsics : Intrinsics
    T_world_camera : (4, 4) float, optional
    mask : (H, W) bool, optional workspace (bin) region
    background : (H, W) float32, metres, optional depth of the empty bin (pixels within 2 cm of it
        are not affordable)
    weights : path, optional, network weights for ``model``

    Returns
    -------
    maps : SourceMaps, the (H, W) float32 affordance in [0, 1] and the boundary map or None
    description : str, what produced it
    """
    fn = maps_fn(source, mask=mask, background=background, weights=weights)
    return fn(depth, intrinsics, T_world_camera), describe(source, weights)


def compute_affordance(source: str, depth: np.ndarray, intrinsics: Intrinsics, *args, **kwargs) -> tuple[np.ndarray, str]:
    """:func:`compute_maps` without the boundary map: ``(affordance (H, W) float32, description)``."""
    maps, desc = compute_maps(source, depth, intrinsics, *args, **kwargs)
    return maps.affordance, desc


def _in_workspace(aff: np.ndarray, depth: np.ndarray, mask: np.ndarray | None,
                  background: np.ndarray | None) -> np.ndarray:
    """``aff`` as float32, zero outside the workspace (when a mask or a background is given)."""
    if mask is not None or background is not None:
        from multicup.affordance.workspace import workspace_keep

        aff = aff * workspace_keep(depth, mask=mask, background=background)
    return np.asarray(aff, np.float32)
