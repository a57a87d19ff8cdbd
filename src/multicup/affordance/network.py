"""SG-U-Net++: a small nested U-Net (U-Net++, Zhou et al. 2018) for single-cup suction affordance.

Depth in, two maps out: grasp quality and approachability (sigmoid), affordance = their product; with
``UNetPPConfig.boundary_head`` a third, the probability of lying within 2 px of an object boundary
(:mod:`multicup.affordance.boundaries`). The architecture, its size and how to (re)train it are
described in ``docs/model.md``.

Weight files are written with ``torch.save`` as a dict of plain types and tensors::

    {"format": "multicup.sgunetpp", "version": 1, "config": {...UNetPPConfig...}, "state_dict": {...}}

and read back with ``torch.load(..., map_location="cpu", weights_only=True)``, which refuses to unpickle
arbitrary objects, so a weights file cannot run code.
"""

from __future__ import annotations

import os
import pickle
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from torch import nn

from multicup.affordance.maps import AffordanceMaps
from multicup.errors import InputError, ModelError
from multicup.images import validate_depth
from multicup.outputs import atomic_write_with

__all__ = [
    "UNetPPConfig",
    "UNetPlusPlus",
    "normalise_depth",
    "predict",
    "predict_working",
    "NETWORK_PIXEL_M",
    "save_model",
    "load_model",
    "load_default_model",
    "default_model_path",
    "WEIGHTS_FORMAT",
    "CHECKPOINT_FORMAT",
]

WEIGHTS_FORMAT = "multicup.sgunetpp"
CHECKPOINT_FORMAT = "multicup.sgunetpp.checkpoint"  # training checkpoints (weights + optimiser state)
WEIGHTS_VERSION = 1
IN_CHANNELS = 2  # normalised depth, validity (a third, the pixel scale, with ``UNetPPConfig.scale_channel``)
OUT_CHANNELS = 2  # quality, approachability (logits)
BOUNDARY_CHANNEL = 2  # the boundary logit's channel in the output of a model with ``boundary_head``
BOUNDARY_WIDTH = 8  # channels of the boundary head's full-resolution convolutions
BOUNDARY_PRIOR = 0.1  # the boundary head's initial probability (about the share of band pixels in a scene)


class UNetPPConfig(BaseModel):
    """Architecture and input normalisation of SG-U-Net++. Frozen; an unknown key fails.

    Attributes
    ----------
    levels : int
        Resolution levels of the nested U-Net (``levels - 1`` poolings by 2).
    base_width : int
        Channels of the nested U-Net's top level; level ``i`` has ``base_width * 2 ** i``.
    stem_stride : int, 1 or 2
        1: the nested U-Net runs at the input resolution. 2: a strided 3x3 convolution halves the
        resolution first, and a light full-resolution branch (two 3x3 convolutions of ``base_width // 2``
        channels, one of them on the upsampled U-Net++ output) restores the detail; the nested part sees
        a quarter of the pixels (chosen to meet the CPU latency targets, see ``docs/model.md``).
    depth_scale : float, metres
        Input normalisation: ``(depth - median of the valid depth) / depth_scale``.
    scale_channel : bool
        A third input channel, the image size of 1 mm at each pixel's depth (``fx / (1000 depth)``,
        pixels per millimetre, 0 where invalid). The centred depth alone does not tell the network how
        many pixels a cup radius spans (camera height and focal length vary); with it, the border a cup
        radius inside each face is a fixed distance in the input. Needs the intrinsics at inference.
    residual_width : int
        0: none. Otherwise a full-resolution residual head of that many channels: three 3x3
        convolutions (dilations 1, 2, 4; BN, ReLU) on the input, the full-resolution features and the
        logits, and a 1x1 convolution whose output is *added* to the logits. Its last convolution
        starts at zero, so a model with the head computes what the same model without it did until
        training moves it (``--init`` from weights without the head, see ``training.widened_state``).
        It sharpens the mask borders, which lie a cup radius (3-8 px) inside each face's edge
        (``docs/model.md``).
    boundary_head : bool
        A second head: one more logit, the probability that a pixel lies within 2 px of a boundary
        between two objects or an object and the bin / background (the labels of
        :func:`multicup.affordance.boundaries.boundary_labels`). Two 3x3 convolutions of
        ``BOUNDARY_WIDTH`` channels (dilations 1 and 2; BN, ReLU) at the input resolution, on the
        input and the full-resolution features (which carry the nested U-Net's context), and a 1x1
        convolution to the logit. It reads the network but feeds nothing back into it, so the
        affordance is the same with or without the head for the same weights.

    Input sizes are padded to a multiple of ``stem_stride * 2 ** (levels - 1)``.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    levels: int = Field(4, ge=2, le=6)
    base_width: int = Field(16, ge=4, le=128)
    stem_stride: Literal[1, 2] = 2
    depth_scale: float = Field(0.1, gt=0.0, le=10.0)
    scale_channel: bool = False
    residual_width: int = Field(0, ge=0, le=64)
    boundary_head: bool = False

    @property
    def out_channels(self) -> int:
        """Output logits: quality, approachability (and the boundary with ``boundary_head``)."""
        return OUT_CHANNELS + int(self.boundary_head)

    @property
    def in_channels(self) -> int:
        """Input channels: normalised depth, validity (and the pixel scale with ``scale_channel``)."""
        return IN_CHANNELS + int(self.scale_channel)

    @property
    def multiple(self) -> int:
        """Input sizes are padded to a multiple of this."""
        return self.stem_stride * 2 ** (self.levels - 1)


def _conv_bn_relu(c_in: int, c_out: int, stride: int = 1) -> list[nn.Module]:
    return [nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True)]


class _ConvBlock(nn.Sequential):
    """Two 3x3 convolutions, each followed by batch norm and ReLU."""

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__(*_conv_bn_relu(c_in, c_out), *_conv_bn_relu(c_out, c_out))


class UNetPlusPlus(nn.Module):
    """Nested U-Net. Node ``X[i][j]`` (level ``i``, ``j`` convolution blocks along the skip pathway):

    * ``X[i][0] = block(pool(X[i-1][0]))``, ``X[0][0] = block(stem(input))`` (the encoder);
    * ``X[i][j] = block(concat(X[i][0], ..., X[i][j-1], up(X[i+1][j-1])))`` for ``j >= 1``
      (the dense skip pathways);
    * output: 2 logits (quality, approachability) from ``X[0][levels-1]``, through the full-resolution
      branch when ``stem_stride == 2``, plus the full-resolution residual head's correction when
      ``residual_width > 0``; with ``boundary_head``, a third logit (object boundary) from the
      full-resolution features.

    ``forward`` takes ``(B, C, H, W)`` (see :func:`normalise_depth`) of any ``H, W``: it pads with zeros
    (= invalid pixels) to a multiple of ``config.multiple`` and crops the logits back to
    ``(B, config.out_channels, H, W)``.
    """

    def __init__(self, config: UNetPPConfig = UNetPPConfig()) -> None:
        super().__init__()
        self.config = config
        L = config.levels
        widths = [config.base_width * 2**i for i in range(L)]
        self.widths = widths
        if config.stem_stride == 2:
            w_full = max(4, config.base_width // 2)
            self.stem = nn.Sequential(*_conv_bn_relu(config.in_channels, widths[0], stride=2))
            self.full = nn.Sequential(*_conv_bn_relu(config.in_channels, w_full))
            self.refine = nn.Sequential(*_conv_bn_relu(widths[0] + w_full, w_full))
            c_top, c_head = widths[0], w_full
        else:
            self.stem = nn.Identity()
            c_top, c_head = config.in_channels, widths[0]
        nodes = {}
        for i in range(L):
            nodes[f"x{i}_0"] = _ConvBlock(c_top if i == 0 else widths[i - 1], widths[i])
        for j in range(1, L):
            for i in range(L - j):
                nodes[f"x{i}_{j}"] = _ConvBlock(j * widths[i] + widths[i + 1], widths[i])
        self.nodes = nn.ModuleDict(nodes)
        self.head = nn.Conv2d(c_head, OUT_CHANNELS, 1)
        if config.residual_width:
            w = config.residual_width
            layers: list[nn.Module] = []
            c = config.in_channels + c_head + OUT_CHANNELS
            for d in (1, 2, 4):
                layers += [nn.Conv2d(c, w, 3, padding=d, dilation=d, bias=False), nn.BatchNorm2d(w), nn.ReLU(inplace=True)]
                c = w
            last = nn.Conv2d(w, OUT_CHANNELS, 1)
            nn.init.zeros_(last.weight)
            nn.init.zeros_(last.bias)
            self.residual = nn.Sequential(*layers, last)
        if config.boundary_head:  # built last, so the other modules draw the same initial weights
            w = BOUNDARY_WIDTH
            last = nn.Conv2d(w, 1, 1)  # torch's default weights (a smaller start measured slower to learn)
            nn.init.constant_(last.bias, float(np.log(BOUNDARY_PRIOR / (1.0 - BOUNDARY_PRIOR))))
            self.boundary = nn.Sequential(
                nn.Conv2d(config.in_channels + c_head, w, 3, padding=1, bias=False), nn.BatchNorm2d(w), nn.ReLU(inplace=True),
                nn.Conv2d(w, w, 3, padding=2, dilation=2, bias=False), nn.BatchNorm2d(w), nn.ReLU(inplace=True),
                last,
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) float (C = ``config.in_channels``) -> (B, O, H, W) logits, O = ``config.out_channels``:
        quality, approachability (and the object boundary, channel ``BOUNDARY_CHANNEL``)."""
        C = self.config.in_channels
        if x.ndim != 4 or x.shape[1] != C:
            raise InputError(f"network input must be (B, {C}, H, W), got {tuple(x.shape)}")
        H, W = x.shape[-2:]
        m = self.config.multiple
        pad_h, pad_w = (-H) % m, (-W) % m
        if pad_h or pad_w:
            x = F.pad(x, (0, pad_w, 0, pad_h))
        L = self.config.levels
        X: dict[tuple[int, int], torch.Tensor] = {}
        for i in range(L):
            X[i, 0] = self.nodes[f"x{i}_0"](self.stem(x) if i == 0 else F.max_pool2d(X[i - 1, 0], 2))
        for j in range(1, L):
            for i in range(L - j):
                up = F.interpolate(X[i + 1, j - 1], scale_factor=2.0, mode="bilinear", align_corners=False)
                X[i, j] = self.nodes[f"x{i}_{j}"](torch.cat([X[i, k] for k in range(j)] + [up], dim=1))
        top = X[0, L - 1]
        if self.config.stem_stride == 2:
            up = F.interpolate(top, scale_factor=2.0, mode="bilinear", align_corners=False)
            top = self.refine(torch.cat([up, self.full(x)], dim=1))
        logits = self.head(top)
        if self.config.residual_width:
            logits = logits + self.residual(torch.cat([x, top, logits], dim=1))
        if self.config.boundary_head:
            logits = torch.cat([logits, self.boundary(torch.cat([x, top], dim=1))], dim=1)
        return logits[..., :H, :W]


def normalise_depth(depth: np.ndarray, depth_scale: float = 0.1, fx: float | None = None) -> np.ndarray:
    """Network input of one depth image.

    Parameters
    ----------
    depth : (H, W) float, metres, 0 or NaN = invalid
    depth_scale : float, metres
    fx : float, pixels, optional
        Focal length of the image; given, a third channel holds the pixel scale.

    Returns
    -------
    (2, H, W) or, with ``fx``, (3, H, W) float32
        Channel 0: ``(depth - median of the valid depth) / depth_scale``, 0 where invalid. Channel 1: 1
        where the depth is valid, else 0. (Per-image centring makes the input independent of the camera
        height; the fixed scale keeps heights comparable between images.) Channel 2 (with ``fx``):
        ``fx / (1000 depth)``, the pixels per millimetre at that depth, 0 where invalid.
    """
    depth = validate_depth(depth, strict=False)
    if fx is not None and not (np.isfinite(fx) and fx > 0):
        raise InputError(f"fx must be a positive focal length in pixels, got {fx!r}")
    valid = np.isfinite(depth) & (depth > 0)
    out = np.zeros((2 if fx is None else 3,) + depth.shape, dtype=np.float32)
    if valid.any():
        median = np.median(depth[valid])
        out[0][valid] = (depth[valid] - median) / np.float32(depth_scale)
        if fx is not None:
            out[2][valid] = np.float32(fx) / (np.float32(1000.0) * depth[valid])
    out[1] = valid
    return out


#: The network's working pixel footprint in the library's sources (:func:`multicup.affordance.source.
#: maps_fn`, ``multicup plan``, ``multicup affordance``, the picking cell): 2 mm, a 640x480 bin frame at
#: half resolution (41.7 ms there on the 2-core CPU: ``docs/benchmarks.md``). Chosen on validation scenes
#: (``docs/algorithm.md``, "Working resolution"); the network was trained on 1.3-3.4 mm pixels.
NETWORK_PIXEL_M = 0.002


def predict(model: UNetPlusPlus, depth: np.ndarray, intrinsics=None, *,
            working_pixel_m: float | None = None) -> AffordanceMaps:
    """Infer quality and approachability of one depth image.

    Parameters
    ----------
    model : UNetPlusPlus, put in eval mode (and channels-last memory format) by this call; or an
        :class:`multicup.affordance.onnx_model.OnnxNetwork` (the same logits within 1e-4)
    depth : (H, W) float32 or float64, metres, 0 or NaN = invalid
    intrinsics : Intrinsics (or anything with ``fx``), optional
        The camera's; needed by models with ``config.scale_channel``, ignored by the others.
    working_pixel_m : float or None, metres, keyword-only
        Run the network at this pixel footprint (:mod:`multicup.geometry.decimate`: every f-th row and
        column, ``f`` the integer nearest ``working_pixel_m / (median depth / fx)``) and bring the maps
        back to the input's resolution (each working pixel over its block). None (default): at the
        input's resolution. Needs an :class:`~multicup.geometry.camera.Intrinsics`.

    Returns
    -------
    AffordanceMaps
        (H, W) float32 maps in [0, 1]; quality and approachability are 0 where the depth is invalid.
        ``boundary``: the object-boundary probability for a model with ``config.boundary_head``, else
        None. It is defined where the depth is invalid too (trained there: a hole along an object's
        edge is a boundary, one across a face is not).

    Raises
    ------
    InputError
        If ``depth`` is not a 2-D floating-point array, or the model needs intrinsics and none came.
    """
    depth = validate_depth(depth, strict=False)
    if working_pixel_m is not None:
        maps, dec = predict_working(model, depth, intrinsics, working_pixel_m)
        if dec.factor > 1:
            return AffordanceMaps(quality=dec.upsample_map(maps.quality, depth),
                                  approachability=dec.upsample_map(maps.approachability, depth),
                                  boundary=None if maps.boundary is None else dec.upsample(maps.boundary))
        return maps
    fx = None
    if model.config.scale_channel:
        if intrinsics is None:
            raise InputError("this SG-U-Net++ model reads the pixel scale: pass the camera intrinsics")
        size = (getattr(intrinsics, "width", None), getattr(intrinsics, "height", None))
        if None not in size and tuple(size) != (depth.shape[1], depth.shape[0]):
            raise InputError(f"intrinsics are for a {size[0]}x{size[1]} image, the depth is "
                             f"{depth.shape[1]}x{depth.shape[0]}: scale them to the depth image")
        fx = float(intrinsics.fx)
    x = normalise_depth(depth, model.config.depth_scale, fx)
    with torch.inference_mode():
        if isinstance(model, nn.Module):
            model.eval()
            cl = torch.channels_last
            if not model.head.weight.is_contiguous(memory_format=cl):
                model.to(memory_format=cl)  # measured faster with oneDNN on CPU (docs/model.md)
            inp = torch.from_numpy(x)[None].to(next(model.parameters()).device).contiguous(memory_format=cl)
            logits = model(inp).float()
        else:  # an exported graph (multicup.affordance.onnx_model.OnnxNetwork): numpy in, numpy out
            logits = torch.from_numpy(model(x[None]))
        boundary = None
        if model.config.boundary_head:
            boundary = torch.sigmoid(logits[0, BOUNDARY_CHANNEL]).cpu().numpy()
            logits = _as_without_head(logits[:, :OUT_CHANNELS], model.config.multiple)
        prob = torch.sigmoid(logits)[0].cpu().numpy()
    valid = x[1]
    return AffordanceMaps(quality=prob[0] * valid, approachability=prob[1] * valid, boundary=boundary)


def predict_working(model: UNetPlusPlus, depth: np.ndarray, intrinsics, working_pixel_m: float):
    """The network at its working resolution, the maps left there: ``(AffordanceMaps at (H', W'),
    Decimation)`` (:mod:`multicup.geometry.decimate`; ``Decimation.upsample`` brings a map back, and
    :func:`predict` with ``working_pixel_m`` does it for every map). For callers that need fewer maps
    back at the input's resolution (:func:`multicup.affordance.source.maps_fn`: the affordance and the
    boundary). ``intrinsics`` must be an :class:`~multicup.geometry.camera.Intrinsics`."""
    from multicup.geometry.camera import Intrinsics
    from multicup.geometry.decimate import Decimation

    depth = validate_depth(depth, strict=False)
    if not isinstance(intrinsics, Intrinsics):
        raise InputError(f"predict(working_pixel_m=...) needs Intrinsics, got {type(intrinsics).__name__}")
    dec = Decimation.choose(depth, intrinsics, working_pixel_m)
    if dec.factor == 1:
        return predict(model, depth, intrinsics), dec
    return predict(model, dec.take(depth, "depth"), dec.intrinsics(intrinsics)), dec


def _as_without_head(logits: torch.Tensor, multiple: int) -> torch.Tensor:
    """(1, 2, H, W) affordance logits copied into the memory layout that a model without the boundary head
    returns (a crop of a padded channels-last tensor), so that the vectorised sigmoid rounds every
    element as it does there: the same weights give bit-identical maps with and without the head."""
    H, W = logits.shape[-2:]
    shape = (1, OUT_CHANNELS, H + (-H) % multiple, W + (-W) % multiple)
    padded = torch.empty(shape, dtype=logits.dtype, device=logits.device, memory_format=torch.channels_last)
    out = padded[..., :H, :W]
    out.copy_(logits)
    return out


def save_model(model: UNetPlusPlus, path: str | os.PathLike, extra: dict[str, Any] | None = None) -> Path:
    """Write the weights and architecture config to ``path`` atomically (safe to load, see the module docs).

    ``extra`` may hold more plain values (str, int, float, bool, lists/dicts of them) to store with them.
    """
    obj: dict[str, Any] = {
        "format": WEIGHTS_FORMAT,
        "version": WEIGHTS_VERSION,
        "config": model.config.model_dump(),
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
    }
    if extra:
        obj["extra"] = extra
    return atomic_write_with(path, lambda f: torch.save(obj, f))


def _read_weights_file(path: Path) -> dict[str, Any]:
    """``torch.load`` with ``weights_only=True``; every failure becomes a :class:`ModelError`."""
    if not path.is_file():
        raise ModelError(f"weights file {str(path)!r} does not exist")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # corrupt zip, truncated file, a pickle with arbitrary objects, ...
        if isinstance(exc, pickle.UnpicklingError):
            # (not torch's advice to load with weights_only=False: that would run whatever the file holds)
            reason = "not a weights file, or one that holds objects other than tensors, which are never loaded"
        else:
            reason = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
        raise ModelError(f"cannot read weights file {str(path)!r} ({reason})") from exc
    if not isinstance(obj, dict) or obj.get("format") not in (WEIGHTS_FORMAT, CHECKPOINT_FORMAT):
        raise ModelError(f"{str(path)!r} is not a multicup SG-U-Net++ weights file (no format {WEIGHTS_FORMAT!r})")
    if obj.get("version") != WEIGHTS_VERSION:
        raise ModelError(f"{str(path)!r} has weights format version {obj.get('version')!r}, expected {WEIGHTS_VERSION}")
    return obj


def load_model(path: str | os.PathLike) -> UNetPlusPlus:
    """Rebuild the model stored at ``path`` by :func:`save_model` (or a training checkpoint); eval mode.

    Raises
    ------
    ModelError
        If the file is missing, unreadable, not a multicup weights file, or its tensors do not fit the
        stored architecture.
    """
    path = Path(path)
    obj = _read_weights_file(path)
    try:
        config = UNetPPConfig(**obj.get("config", {}))
    except (ValidationError, TypeError) as exc:
        raise ModelError(f"{str(path)!r} has an invalid architecture config: {exc}") from exc
    model = UNetPlusPlus(config)
    state = obj.get("state_dict")
    if not isinstance(state, dict):
        raise ModelError(f"{str(path)!r} holds no state_dict")
    try:
        model.load_state_dict(state, strict=True)
    except (RuntimeError, TypeError) as exc:
        raise ModelError(f"weights in {str(path)!r} do not fit the architecture {config.model_dump()}: {exc}") from exc
    model.eval()
    return model


def _default_model_resource():
    """The bundled model as an importlib.resources Traversable (it may not exist)."""
    return resources.files("multicup").joinpath("data", "models", "sgunetpp.pt")


def default_model_path() -> Path:
    """Where the bundled model lives: ``multicup/data/models/sgunetpp.pt`` (package data)."""
    return Path(str(_default_model_resource()))


def load_default_model() -> UNetPlusPlus:
    """Load the bundled SG-U-Net++ weights (``multicup/data/models/sgunetpp.pt``).

    Raises
    ------
    ModelError
        If no model is bundled yet (train one with ``multicup train``, or use the analytic backend).
    """
    res = _default_model_resource()
    if not res.is_file():
        raise ModelError(
            f"no bundled SG-U-Net++ model at {str(res)!r}; train one with `multicup train --data DIR --out FILE` "
            "and pass --weights FILE, or use the analytic backend (--affordance analytic / --backend analytic)"
        )
    with resources.as_file(res) as path:
        return load_model(path)
