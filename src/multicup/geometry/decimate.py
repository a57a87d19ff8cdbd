"""Working resolution: a depth image and its maps brought to a pixel pitch near a target.

What a suction gripper can tell apart is set by its cups and the planner's 5 mm voxel pitch, not by the
camera: a 2064x1544 frame of a bin holds 10x the pixels of a 640x480 one, and nothing more to plan on.
So the planner (``PlannerConfig.working_pixel_m``) and the network (:func:`multicup.affordance.source.
maps_fn`, ``working_pixel_m``) first bring their input to a working resolution whose pixel footprint
at the scene's median depth is near a target, and every later stage scales with the scene, not with
the pixel count.

The rule (a choice of ours; the paper works at one resolution):

* the factor ``f`` is the integer nearest to ``target / footprint`` (at least 1), where ``footprint =
  median valid depth / fx`` (metres per pixel); ``f = 1`` leaves everything as it is;
* the working image keeps every ``f``-th row and column, starting at ``c = (f - 1) // 2`` (the pixel
  nearest each ``f x f`` block's centre): every working pixel **is** an input pixel, with its depth,
  its ray and its maps (affordance, boundary, instance label: :meth:`Decimation.take`), so no depth is
  averaged across an object's edge into a flying point and the geometry of every point is exact. The
  cost is that of the working image, not of the input (averaging blocks cost 90 ms at 2064x1544 on
  the project's CPU, more than the whole plan);
* the working camera has ``fx / f``, ``fy / f`` and the principal point ``(cx - c) / f``,
  ``(cy - c) / f`` (working pixel ``u'`` is input pixel ``f u' + c``);
* maps computed at the working resolution go back to the input's with :meth:`Decimation.upsample`
  (input pixel ``u`` takes working pixel ``min(u // f, W' - 1)``, its block's), and
  ``take(upsample(x)) == x`` exactly; :meth:`Decimation.upsample_map` also sets 0 where the input's
  depth is invalid (a per-pixel map of a depth image: the affordance).

Detail smaller than the working pitch (a seam one input pixel wide) can fall between the kept pixels;
the target is chosen so that the working pitch is still finer than a cup's rim needs (1 mm for the
planner, about 10 pixels across a 10 mm cup radius; 2 mm for the network, trained on 1.3-3.4 mm pixels;
the choice and its validation figures: ``docs/algorithm.md``, "Working resolution").

Examples
--------
>>> import numpy as np
>>> from multicup.geometry.camera import Intrinsics
>>> depth = np.full((480, 640), 0.6, np.float32)
>>> K = Intrinsics(1230.0, 1230.0, 319.5, 239.5, 640, 480)
>>> d = Decimation.choose(depth, K, 0.001)   # 0.49 mm pixels, a 1 mm target
>>> d.factor, d.working_shape
(2, (240, 320))
>>> d.intrinsics(K).fx, d.intrinsics(K).cx
(615.0, 159.75)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics

#: Largest factor (a 4000x3000 frame seen at ~0.15 mm per pixel, brought to ~2 mm, needs 13).
MAX_FACTOR = 32


def decimation_factor(depth: np.ndarray, intrinsics: Intrinsics, target_pixel_m: float | None) -> int:
    """The integer factor that brings the pixel footprint at the median valid depth nearest to
    ``target_pixel_m`` (1 for ``None``, an image without valid depth, or a footprint above the target).

    Parameters
    ----------
    depth : (H, W) float, metres, 0 or NaN = invalid
    intrinsics : Intrinsics of ``depth`` (``fx`` in pixels)
    target_pixel_m : float > 0, metres per working pixel, or None (keep the resolution)
    """
    if target_pixel_m is None:
        return 1
    t = float(target_pixel_m)
    if not (np.isfinite(t) and t > 0):
        raise InputError(f"working_pixel_m must be a positive length in metres or None, got {target_pixel_m!r}")
    d = np.asarray(depth)
    # a strided sample is enough for a median (and keeps this cheap on a 12-megapixel frame)
    step = max(1, int(np.sqrt(d.size / 16384)))
    s = d[::step, ::step]
    s = s[np.isfinite(s) & (s > 0)]
    if s.size == 0:
        return 1
    footprint = float(np.median(s)) / float(intrinsics.fx)
    return int(min(MAX_FACTOR, max(1, np.floor(t / footprint + 0.5))))


@dataclass(frozen=True)
class Decimation:
    """Keep every ``factor``-th row and column of an ``(H, W)`` image (module docstring: the rule).

    Attributes
    ----------
    factor : int >= 1
    shape : (H, W) of the input image
    """

    factor: int
    shape: tuple[int, int]

    def __post_init__(self) -> None:
        if isinstance(self.factor, bool) or not isinstance(self.factor, (int, np.integer)) or self.factor < 1:
            raise InputError(f"decimation factor must be an integer >= 1, got {self.factor!r}")
        if len(self.shape) != 2 or min(self.shape) < 1:
            raise InputError(f"decimation shape must be (H, W) with H, W >= 1, got {self.shape!r}")
        object.__setattr__(self, "factor", int(self.factor))
        object.__setattr__(self, "shape", (int(self.shape[0]), int(self.shape[1])))

    @classmethod
    def choose(cls, depth: np.ndarray, intrinsics: Intrinsics, target_pixel_m: float | None) -> Decimation:
        """The decimation of ``depth`` by :func:`decimation_factor`."""
        return cls(decimation_factor(depth, intrinsics, target_pixel_m), np.shape(depth))

    @property
    def offset(self) -> int:
        """``c = (f - 1) // 2``: the first kept row and column (of an image at least ``c + 1`` pixels
        high and wide; a smaller side starts at its last pixel, :attr:`offsets`)."""
        return (self.factor - 1) // 2

    @property
    def offsets(self) -> tuple[int, int]:
        """``(c_row, c_col)``: the first kept row and column, ``min(c, H - 1)`` and ``min(c, W - 1)``."""
        c = self.offset
        return (min(c, self.shape[0] - 1), min(c, self.shape[1] - 1))

    @property
    def working_shape(self) -> tuple[int, int]:
        """``(H', W')``: the kept rows and columns, ``(H - c - 1) // f + 1`` and the same for ``W``."""
        f, (cr, cc) = self.factor, self.offsets
        return ((self.shape[0] - cr - 1) // f + 1, (self.shape[1] - cc - 1) // f + 1)

    def intrinsics(self, K: Intrinsics) -> Intrinsics:
        """The working image's camera: ``fx / f``, ``fy / f``, ``(cx - c) / f``, ``(cy - c) / f``."""
        if K.shape != self.shape:
            raise InputError(f"intrinsics are for {K.shape}, the decimated image is {self.shape}")
        if self.factor == 1:
            return K
        f, (cr, cc) = self.factor, self.offsets
        Hw, Ww = self.working_shape
        return Intrinsics(K.fx / f, K.fy / f, (K.cx - cc) / f, (K.cy - cr) / f, Ww, Hw)

    def take(self, image: np.ndarray, name: str = "map") -> np.ndarray:
        """(H, W[, C]) image -> (H', W'[, C]) contiguous copy of the kept pixels (the image itself for
        ``f = 1``)."""
        a = np.asarray(image)
        if a.shape[:2] != self.shape:
            raise InputError(f"{name} is {a.shape[:2]}, the depth image is {self.shape}")
        if self.factor == 1:
            return a
        f, (cr, cc) = self.factor, self.offsets
        return np.ascontiguousarray(a[cr::f, cc::f])

    def upsample(self, image: np.ndarray) -> np.ndarray:
        """(H', W'[, C]) working map -> (H, W[, C]): each input pixel takes its block's working pixel."""
        a = np.asarray(image)
        if a.shape[:2] != self.working_shape:
            raise InputError(f"map is {a.shape[:2]}, the working image is {self.working_shape}")
        if self.factor == 1:
            return a
        f = self.factor
        H, W = self.shape
        Hw, Ww = a.shape[:2]
        rest = a.shape[2:]
        # one copy: each working pixel broadcast over its f x f block
        out = np.broadcast_to(a.reshape(Hw, 1, Ww, 1, *rest), (Hw, f, Ww, f, *rest)).reshape(Hw * f, Ww * f, *rest)[:H, :W]
        short = (H - out.shape[0], W - out.shape[1])
        if short != (0, 0):  # the last block row / column is shorter than f: its pixels repeat the edge
            out = np.pad(out, ((0, short[0]), (0, short[1])) + ((0, 0),) * (a.ndim - 2), mode="edge")
        # (reshaping a broadcast of a 1x1 image gives a read-only view: always return an array of its own)
        return out if out.flags.writeable else np.array(out)

    def upsample_map(self, image: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """:meth:`upsample` of a per-pixel map of ``depth`` ((H, W), metres), 0 where that depth is invalid
        (NaN, 0 or negative): float (H, W[, C])."""
        d = np.asarray(depth)
        if d.shape != self.shape:
            raise InputError(f"depth is {d.shape}, the decimated image is {self.shape}")
        valid = np.isfinite(d) & (d > 0)
        out = self.upsample(np.asarray(image, dtype=np.result_type(np.asarray(image).dtype, np.float32)))
        if self.factor == 1:
            out = out.copy()
        out *= valid if out.ndim == 2 else valid[..., None]
        return out
