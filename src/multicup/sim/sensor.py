"""Depth-sensor model: turn a clean rendered depth image into one that looks like an RGB-D camera's.

Pure numpy; all randomness comes from a passed ``np.random.Generator``. The numbers are set for an
Intel RealSense SR300 / D4xx-class camera looking into a tote from 0.5-0.9 m (see ``docs/scenes.md``):

- **Axial noise** with standard deviation ``sigma(z) = a + b z^2`` (a ~ 0.5 mm, b ~ 2.5 mm/m^2, so about
  1.1 mm at 0.5 m and 2.1 mm at 0.8 m). Part of its variance (``correlated_fraction``) is spatially
  smooth (Gaussian-filtered white noise, correlation length 8-32 px at 640 px wide), the rest per pixel.
- **Projector / stereo shadows**: pixels that the emitter, offset by ``baseline_m`` along the camera's
  x axis, cannot see are holes (exact test for a rectified pair, see :func:`projector_shadow_mask`).
- **Edge holes**: pixels next to a depth jump (> ``edge_jump_m``) are dropped with a probability.
- **Steep surfaces**: the drop probability rises linearly from 0 at ``grazing_start_deg`` to 1 at
  ``grazing_full_deg`` between the viewing ray and the surface normal.
- **Dropout**: random elliptical blobs (a Poisson number per image), isolated speckle pixels, and
  "dark material" objects (with a segmentation) that lose a fraction of their pixels in patches.
- **Flying pixels**: pixels on the far side of a depth jump, within ``flying_pixel_width_px`` of it, read
  a depth between the foreground's and their own with a probability (:func:`far_side_of_step`).
- **Range limits** and **quantisation** (``SensorNoiseConfig``: 1 mm steps, as the D4xx frames the ranges
  were fitted to, see :mod:`multicup.sim.sensor_stats`).

Holes are 0 in the output. The input image is never modified.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, model_validator

from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics

Range = tuple[float, float]


class SensorNoiseConfig(BaseModel):
    """Ranges from which each scene's sensor parameters are drawn (pixel sizes at 640 px wide)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    sigma_const_m_range: Range = (0.0002, 0.0008)
    sigma_quad_per_m_range: Range = (0.0012, 0.0070)
    correlated_fraction_range: Range = (0.2, 0.6)
    correlation_length_px_range: Range = (8.0, 32.0)
    baseline_m_range: Range = (0.02, 0.05)
    edge_jump_m: float = 0.01
    edge_hole_probability_range: Range = (0.0, 0.3)
    grazing_start_deg_range: Range = (65.0, 78.0)
    grazing_full_deg: float = 85.0
    blob_count_mean_range: Range = (0.0, 6.0)
    blob_radius_px_range: Range = (3.0, 20.0)
    speckle_probability_range: Range = (0.0, 0.003)
    dark_object_probability: float = 0.05
    dark_object_dropout_range: Range = (0.3, 0.9)
    flying_pixel_probability_range: Range = (0.1, 0.6)
    flying_pixel_width_px_range: Range = (1.0, 2.0)
    min_range_m: float = 0.2
    max_range_m: float = 3.0
    quantisation_m: float = 1e-3
    reference_width_px: int = 640

    @model_validator(mode="after")
    def _check(self) -> "SensorNoiseConfig":
        for name, value in self:
            if name.endswith("_range") and not (0 <= value[0] <= value[1]):
                raise ValueError(f"{name} must be (low, high) with 0 <= low <= high, got {value}")
        if not 0 < self.min_range_m < self.max_range_m:
            raise ValueError(f"need 0 < min_range_m < max_range_m, got {self.min_range_m}, {self.max_range_m}")
        if self.quantisation_m < 0:
            raise ValueError(f"quantisation_m must be >= 0, got {self.quantisation_m}")
        if not 0 <= self.dark_object_probability <= 1:
            raise ValueError(f"dark_object_probability must be in [0, 1], got {self.dark_object_probability}")
        return self


@dataclass(frozen=True)
class SensorParams:
    """The sensor parameters of one image (pixel sizes already at the image's resolution).

    ``baseline_m`` is signed: > 0 puts the emitter on the camera's +x side (shadows fall to the left of
    foreground objects), < 0 on the -x side, 0 disables shadows.
    """

    sigma_const_m: float = 0.0005
    sigma_quad_per_m: float = 0.0025
    correlated_fraction: float = 0.4
    correlation_length_px: float = 8.0
    baseline_m: float = 0.03
    edge_jump_m: float = 0.01
    edge_hole_probability: float = 0.5
    grazing_start_deg: float = 70.0
    grazing_full_deg: float = 85.0
    blob_count_mean: float = 2.0
    blob_radius_px: tuple[float, float] = (1.5, 10.0)
    speckle_probability: float = 0.001
    dark_object_probability: float = 0.0
    dark_object_dropout: float = 0.6
    flying_pixel_probability: float = 0.0
    flying_pixel_width_px: float = 1.0
    min_range_m: float = 0.2
    max_range_m: float = 1.5
    quantisation_m: float = 1e-4

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        d = asdict(self)
        d["blob_radius_px"] = list(self.blob_radius_px)
        return d


def sample_sensor_params(rng: np.random.Generator, config: SensorNoiseConfig, width: int) -> SensorParams:
    """Draw one image's sensor parameters from ``config``; pixel sizes scaled to ``width``."""
    px = width / config.reference_width_px
    u = lambda r: float(rng.uniform(*r))  # noqa: E731
    baseline = u(config.baseline_m_range) * (1.0 if rng.random() < 0.5 else -1.0)
    return SensorParams(
        sigma_const_m=u(config.sigma_const_m_range),
        sigma_quad_per_m=u(config.sigma_quad_per_m_range),
        correlated_fraction=u(config.correlated_fraction_range),
        correlation_length_px=u(config.correlation_length_px_range) * px,
        baseline_m=baseline,
        edge_jump_m=config.edge_jump_m,
        edge_hole_probability=u(config.edge_hole_probability_range),
        grazing_start_deg=u(config.grazing_start_deg_range),
        grazing_full_deg=max(config.grazing_full_deg, config.grazing_start_deg_range[1] + 1e-3),
        blob_count_mean=u(config.blob_count_mean_range),
        blob_radius_px=(config.blob_radius_px_range[0] * px, config.blob_radius_px_range[1] * px),
        speckle_probability=u(config.speckle_probability_range),
        dark_object_probability=config.dark_object_probability,
        dark_object_dropout=u(config.dark_object_dropout_range),
        **_flying_params(rng, config, px),
        min_range_m=config.min_range_m,
        max_range_m=config.max_range_m,
        quantisation_m=config.quantisation_m,
    )


def _flying_params(rng: np.random.Generator, config: SensorNoiseConfig, px: float) -> dict:
    """The flying-pixel parameters; no random draw when the term is off (so older scenes keep their draws)."""
    if config.flying_pixel_probability_range[1] <= 0:
        return {}
    return {
        "flying_pixel_probability": float(rng.uniform(*config.flying_pixel_probability_range)),
        "flying_pixel_width_px": float(rng.uniform(*config.flying_pixel_width_px_range)) * px,
    }


def depth_sigma(depth: np.ndarray, params: SensorParams) -> np.ndarray:
    """Standard deviation of the axial noise, ``a + b z^2``: (H, W) metres -> (H, W) metres."""
    z = np.asarray(depth, dtype=np.float64)
    return params.sigma_const_m + params.sigma_quad_per_m * z * z


def smooth_noise(rng: np.random.Generator, shape: tuple[int, int], length_px: float) -> np.ndarray:
    """Unit-variance Gaussian random field with correlation length ``length_px`` (periodic, via FFT).

    Returns
    -------
    (H, W) float64, zero mean, unit standard deviation
    """
    h, w = shape
    white = rng.standard_normal((h, w))
    if length_px <= 0.5:
        return white
    fy = np.fft.fftfreq(h)[:, None]
    fx = np.fft.rfftfreq(w)[None, :]
    kernel = np.exp(-2.0 * (math.pi * length_px) ** 2 * (fx * fx + fy * fy))
    field = np.fft.irfft2(np.fft.rfft2(white) * kernel, s=(h, w))
    std = field.std()
    return field / std if std > 0 else field


def discontinuity_mask(depth: np.ndarray, jump_m: float) -> np.ndarray:
    """Pixels next to a depth jump larger than ``jump_m`` or next to an invalid pixel.

    Parameters
    ----------
    depth : (H, W) float, metres, 0 = invalid

    Returns
    -------
    (H, W) bool; invalid pixels themselves are False.
    """
    z = np.asarray(depth, dtype=np.float64)
    valid = z > 0
    mask = np.zeros(z.shape, dtype=bool)
    for axis in (0, 1):
        a = [slice(None)] * 2
        b = [slice(None)] * 2
        a[axis] = slice(1, None)
        b[axis] = slice(None, -1)
        a, b = tuple(a), tuple(b)
        jump = (valid[a] != valid[b]) | (valid[a] & valid[b] & (np.abs(z[a] - z[b]) > jump_m))
        mask[a] |= jump
        mask[b] |= jump
    return mask & valid


def dilate(mask: np.ndarray, radius: int = 1) -> np.ndarray:
    """Binary dilation with a (2 radius + 1) square: (H, W) bool -> (H, W) bool."""
    out = mask.copy()
    h, w = mask.shape
    for dv in range(-radius, radius + 1):
        for du in range(-radius, radius + 1):
            if dv == 0 and du == 0:
                continue
            src = mask[max(0, -dv) : h - max(0, dv), max(0, -du) : w - max(0, du)]
            out[max(0, dv) : h - max(0, -dv), max(0, du) : w - max(0, -du)] |= src
    return out


def projector_shadow_mask(depth: np.ndarray, fx: float, baseline_m: float, *, tol_px: float = 0.25) -> np.ndarray:
    """Pixels the emitter cannot see, for an emitter rectified with the camera and offset along x.

    A point at column ``u`` and depth ``z`` appears at emitter column ``u - fx * baseline_m / z``. It is in
    shadow when a pixel further on the emitter's side maps to a smaller (baseline > 0) emitter column:
    something nearer blocks the emitter's ray.

    Parameters
    ----------
    depth : (H, W) float, metres, 0 = invalid (never casts a shadow)
    fx : float, pixels
    baseline_m : float, metres, signed (> 0: emitter on the camera's +x side)

    Returns
    -------
    (H, W) bool
    """
    z = np.asarray(depth, dtype=np.float64)
    valid = z > 0
    if baseline_m == 0:
        return np.zeros(z.shape, dtype=bool)
    u = np.arange(z.shape[1], dtype=np.float64)[None, :]
    disparity = np.where(valid, fx * abs(baseline_m) / np.where(valid, z, 1.0), 0.0)
    if baseline_m > 0:
        up = np.where(valid, u - disparity, np.inf)
        seen = np.minimum.accumulate(up[:, ::-1], axis=1)[:, ::-1]
        return valid & (up > seen + tol_px)
    up = np.where(valid, u + disparity, -np.inf)
    seen = np.maximum.accumulate(up, axis=1)
    return valid & (up < seen - tol_px)


def grazing_angle(depth: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Angle between each pixel's viewing ray and the surface normal estimated from ``depth``.

    Parameters
    ----------
    depth : (H, W) float, metres, 0 = invalid
    intrinsics : Intrinsics

    Returns
    -------
    (H, W) float64, radians in [0, pi/2]; NaN where the normal is undefined.
    """
    points_cam = intrinsics.unproject(depth)
    d_u = np.gradient(points_cam, axis=1)
    d_v = np.gradient(points_cam, axis=0)
    normal = np.cross(d_u, d_v)
    num = np.abs(np.sum(normal * points_cam, axis=-1))
    den = np.linalg.norm(normal, axis=-1) * np.linalg.norm(points_cam, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.clip(num / den, 0.0, 1.0)
    return np.arccos(cos)


def blob_mask(
    rng: np.random.Generator, shape: tuple[int, int], count_mean: float, radius_px: tuple[float, float]
) -> np.ndarray:
    """A Poisson(``count_mean``) number of random ellipses (semi-axes in ``radius_px``): (H, W) bool."""
    h, w = shape
    mask = np.zeros(shape, dtype=bool)
    n = int(rng.poisson(count_mean))
    for _ in range(n):
        cv, cu = rng.uniform(0, h), rng.uniform(0, w)
        ra, rb = rng.uniform(radius_px[0], radius_px[1], size=2)
        ang = rng.uniform(0, math.pi)
        r = int(math.ceil(max(ra, rb)))
        v0, v1 = max(0, int(cv) - r), min(h, int(cv) + r + 1)
        u0, u1 = max(0, int(cu) - r), min(w, int(cu) + r + 1)
        if v0 >= v1 or u0 >= u1:
            continue
        vv, uu = np.mgrid[v0:v1, u0:u1]
        dv, du = vv - cv, uu - cu
        a = du * math.cos(ang) + dv * math.sin(ang)
        b = -du * math.sin(ang) + dv * math.cos(ang)
        mask[v0:v1, u0:u1] |= (a / ra) ** 2 + (b / rb) ** 2 <= 1.0
    return mask


def far_side_of_step(depth: np.ndarray, jump_m: float, width_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Pixels on the far side of a depth step, within ``width_px`` of it, and the near side's depth there.

    Along rows and columns, a valid pixel whose neighbour ``d <= width_px`` pixels away is valid and more
    than ``jump_m`` nearer is on a step's far side; the nearest such neighbour (smallest ``d``, then the
    nearest depth) gives the foreground depth.

    Parameters
    ----------
    depth : (H, W) float, metres, 0 = invalid

    Returns
    -------
    far_side : (H, W) bool
    foreground : (H, W) float64, metres; 0 where ``far_side`` is False
    """
    z = np.asarray(depth, dtype=np.float64)
    h, w = z.shape
    fg = np.zeros_like(z)
    for d in range(1, max(int(math.floor(width_px)), 1) + 1):
        best = np.full_like(z, np.inf)
        for dv, du in ((d, 0), (-d, 0), (0, d), (0, -d)):
            nb = np.zeros_like(z)
            nb[max(0, dv) : h + min(0, dv), max(0, du) : w + min(0, du)] = z[
                max(0, -dv) : h + min(0, -dv), max(0, -du) : w + min(0, -du)]
            step = (nb > 0) & (z - nb > jump_m)
            best = np.where(step & (nb < best), nb, best)
        fg = np.where((fg == 0) & np.isfinite(best), best, fg)
    return (fg > 0) & (z > 0), fg


def apply_sensor_model(
    depth_clean: np.ndarray,
    intrinsics: Intrinsics,
    params: SensorParams,
    rng: np.random.Generator,
    *,
    segmentation: np.ndarray | None = None,
) -> np.ndarray:
    """Make a clean depth render look like a real sensor's depth image.

    Parameters
    ----------
    depth_clean : (H, W) float, metres, 0 = invalid
        Not modified.
    intrinsics : Intrinsics
        Of the image (for normals and the emitter shadow).
    params : SensorParams
    rng : np.random.Generator
    segmentation : (H, W) int, optional, keyword-only
        Object ids (k >= 1 = object k); enables the "dark material" dropout of whole objects.

    Returns
    -------
    depth : (H, W) float32, metres, 0 = invalid (hole)

    Examples
    --------
    >>> K = Intrinsics(300.0, 300.0, 159.5, 119.5, 320, 240)
    >>> noisy = apply_sensor_model(np.full((240, 320), 0.7), K, SensorParams(), np.random.default_rng(0))
    >>> noisy.shape, noisy.dtype
    ((240, 320), dtype('float32'))
    """
    z = np.asarray(depth_clean, dtype=np.float64)
    if z.ndim != 2 or z.shape != intrinsics.shape:
        raise InputError(f"depth_clean must be {intrinsics.shape} to match the intrinsics, got {z.shape}")
    if segmentation is not None and np.shape(segmentation) != z.shape:
        raise InputError(f"segmentation must be {z.shape}, got {np.shape(segmentation)}")
    z = np.where(np.isfinite(z) & (z > 0), z, 0.0)
    valid = z > 0
    shape = z.shape

    # Holes, all decided on the clean image.
    holes = projector_shadow_mask(z, intrinsics.fx, params.baseline_m)
    edges = dilate(discontinuity_mask(z, params.edge_jump_m), 1)
    holes |= edges & (rng.random(shape) < params.edge_hole_probability)
    angle_deg = np.degrees(grazing_angle(z, intrinsics))
    span = max(params.grazing_full_deg - params.grazing_start_deg, 1e-6)
    p_steep = np.clip((np.nan_to_num(angle_deg, nan=0.0) - params.grazing_start_deg) / span, 0.0, 1.0)
    holes |= rng.random(shape) < p_steep
    holes |= blob_mask(rng, shape, params.blob_count_mean, params.blob_radius_px)
    holes |= rng.random(shape) < params.speckle_probability
    if segmentation is not None and params.dark_object_probability > 0:
        seg = np.asarray(segmentation)
        ids = np.unique(seg[seg >= 1])
        dark = ids[rng.random(ids.size) < params.dark_object_probability]
        if dark.size:
            patches = smooth_noise(rng, shape, max(params.correlation_length_px / 2.0, 1.0))
            for k in dark:
                obj = seg == k
                cut = np.quantile(patches[obj], 1.0 - params.dark_object_dropout)
                holes |= obj & (patches >= cut)

    # Axial noise: white plus spatially correlated, scaled by sigma(z).
    c = params.correlated_fraction
    noise = math.sqrt(1.0 - c) * rng.standard_normal(shape)
    noise += math.sqrt(c) * smooth_noise(rng, shape, params.correlation_length_px)
    out = z + depth_sigma(z, params) * noise
    if params.flying_pixel_probability > 0:
        # Flying pixels: far-side pixels at a step read a depth between the two sides (mixed returns or
        # matching windows that straddle the edge). Drawn last, so the other effects keep their draws.
        far_side, fg = far_side_of_step(z, params.edge_jump_m, params.flying_pixel_width_px)
        fly = far_side & (rng.random(shape) < params.flying_pixel_probability)
        t = rng.uniform(0.1, 0.9, size=shape)
        out = np.where(fly, fg + t * (z - fg), out)
    if params.quantisation_m > 0:
        out = np.round(out / params.quantisation_m) * params.quantisation_m
    keep = valid & ~holes & (out >= params.min_range_m) & (out <= params.max_range_m)
    return np.where(keep, out, 0.0).astype(np.float32)
