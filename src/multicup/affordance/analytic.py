"""Analytic single-cup suction affordance: grasp quality x approachability per pixel.

This is the labelling method of the synthetic training set (SG-U-Net++ is trained to reproduce it
from noisy depth) and a network-free backend that runs on any depth image. Every formula and
threshold is written out, with its reason, in ``docs/affordance.md``.

Preprocessing: small depth holes are filled (``fill_window``), normals come from
:func:`multicup.geometry.normals.estimate_normals`, and the seal and collision tests look at the point
cloud smoothed by a ``smooth_window`` box filter. Then, for each pixel ``p`` (its camera-frame point
``P`` and unit normal ``N``, oriented to the camera):

* **Seal.** ``rim_samples`` points ``Q`` on the circle of radius ``cup_radius`` around ``P`` in the plane
  perpendicular to ``N`` are projected to their nearest pixels. The seal holds when every rim pixel is
  inside the image and lies on the same object as ``p`` (a segmentation id >= 1, or, without
  segmentation, the same region of :func:`segment_from_depth`), and the observed point ``X`` there lies
  within ``flatness_tolerance`` of the tangent plane at ``P`` and within ``cup_radius / 2`` of ``Q``.
  At most ``max_invalid_rim_fraction`` of the rim may fall on pixels without a depth reading.
* **Stability.** ``s = 1 - |P - c| / d_max``, where ``c`` is the centroid of the object's visible points
  and ``d_max`` the largest distance of one of them from ``c``.
  ``quality = seal * (stability_floor + (1 - stability_floor) * s)``, so every sealing pixel has a
  quality of at least ``stability_floor`` and all others have 0.
* **Approachability.** The world-frame normal lies inside the reachable cone around world +z, and no
  sample point of the gripper (the cup, a cylinder of ``cup_radius`` and ``cup_length``, then a body
  cylinder of ``body_radius`` and ``body_length``, both along ``N``) is hidden behind the observed
  surface by more than ``collision_margin``: a point behind the depth image is inside an object or in
  its shadow, so it is not known to be free.
* **Affordance** = quality x approachability. Both maps are 0 where the input depth has no reading.
  With a workspace ``mask`` or an empty-bin ``background`` the quality is 0 outside the mask and on the
  bin itself.

All of it is vectorised over pixels; the only Python loops run over the few dozen rim and gripper
sample points (and chunks of 65536 pixels). ``stride > 1`` evaluates every ``stride``-th pixel and
interpolates bilinearly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy import ndimage

from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.geometry.normals import estimate_normals, smooth_points
from multicup.geometry.transforms import default_T_world_camera, validate_transform
from multicup.images import validate_depth

__all__ = [
    "AnalyticParams",
    "AffordanceMaps",
    "analytic_affordance",
    "segment_from_depth",
    "workspace_keep",
]


class AnalyticParams(BaseModel):
    """Tunables of the analytic method (SI units). Frozen; an unknown key fails.

    Defaults are the values documented, with reasons, in ``docs/affordance.md``.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    # seal
    cup_radius: float = Field(0.010, gt=0.0, le=0.2, description="m, radius of the cup's rim")
    rim_samples: int = Field(48, ge=8, le=360, description="points on the rim circle")
    flatness_tolerance: float = Field(0.003, gt=0.0, le=0.05, description="m, max rim deviation from the tangent plane")
    max_invalid_rim_fraction: float = Field(0.1, ge=0.0, lt=0.5, description="rim share allowed on depth holes")
    stability_floor: float = Field(0.5, ge=0.0, lt=1.0, description="quality of a sealing pixel at the object's rim")
    # approach
    cup_length: float = Field(0.02, gt=0.0, le=0.5, description="m, cup height along the normal")
    body_radius: float = Field(0.035, gt=0.0, le=0.5, description="m, gripper body radius")
    body_length: float = Field(0.10, ge=0.0, le=2.0, description="m, gripper body length checked above the cup")
    body_ring_samples: int = Field(16, ge=4, le=128, description="samples on the body's outer ring")
    body_height_samples: int = Field(3, ge=1, le=32, description="rings along the body")
    collision_margin: float = Field(0.003, ge=0.0, le=0.05, description="m, depth slack before a sample collides")
    cone_half_angle_deg: float = Field(60.0, gt=0.0, le=90.0, description="deg, reachable cone around world +z")
    # preprocessing and normals
    fill_window: int = Field(5, ge=1, le=31, description="px, fill holes with >= half of this window valid (1 = off)")
    smooth_window: int = Field(5, ge=1, le=31, description="px, box filter of the surface seen by the rim (1 = off)")
    normal_step: int = Field(2, ge=1, le=16, description="px, half-distance of the central differences")
    normal_window: int = Field(5, ge=1, le=31, description="px, box filter before the differences")
    # segmentation-free regions
    depth_jump: float = Field(0.005, gt=0.0, le=0.5, description="m, depth step between neighbours = jump edge")
    jump_slope_deg: float = Field(75.0, ge=0.0, lt=90.0, description="deg, steepest face not taken for a jump")
    crease_angle_deg: float = Field(30.0, gt=0.0, lt=180.0, description="deg, normal change = crease edge")
    # workspace
    background_tolerance: float = Field(0.02, ge=0.0, le=0.5, description="m, closer to the empty bin = not affordable")
    # speed
    stride: int = Field(1, ge=1, le=16, description="px, evaluate every stride-th pixel and interpolate")

    @model_validator(mode="after")
    def _check(self) -> "AnalyticParams":
        if self.body_radius < self.cup_radius:
            raise ValueError(f"body_radius ({self.body_radius}) must be >= cup_radius ({self.cup_radius})")
        for name in ("normal_window", "fill_window", "smooth_window"):
            if getattr(self, name) % 2 == 0:
                raise ValueError(f"{name} must be odd, got {getattr(self, name)}")
        return self


@dataclass(frozen=True)
class AffordanceMaps:
    """Per-pixel single-cup affordance of one depth image.

    Attributes
    ----------
    quality : (H, W) float32 in [0, 1]
        Grasp quality (seal x stability); 0 where the cup cannot seal.
    approachability : (H, W) float32 in [0, 1]
        1 where the cup and gripper body can approach along the normal, 0 where not.
    """

    quality: np.ndarray
    approachability: np.ndarray

    def __post_init__(self) -> None:
        if self.quality.ndim != 2 or self.quality.shape != self.approachability.shape:
            raise InputError(
                f"quality and approachability must be equal (H, W) maps, got {self.quality.shape} "
                f"and {self.approachability.shape}"
            )

    @property
    def affordance(self) -> np.ndarray:
        """(H, W) float32 in [0, 1]: quality x approachability."""
        return (self.quality * self.approachability).astype(np.float32, copy=False)

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)``."""
        return self.quality.shape  # type: ignore[return-value]


def workspace_keep(
    depth: np.ndarray,
    *,
    mask: np.ndarray | None = None,
    background: np.ndarray | None = None,
    tolerance: float = 0.02,
) -> np.ndarray:
    """Pixels that may be affordable given a workspace mask and an empty-bin depth image.

    Parameters
    ----------
    depth : (H, W) float, metres, 0 or NaN = invalid
    mask : (H, W) bool, optional
        Workspace (bin region); pixels outside it are dropped. Non-bool arrays count as ``!= 0``.
    background : (H, W) float, metres, optional
        Depth of the empty bin. A pixel within ``tolerance`` of it, where both readings are valid, shows
        the bin itself and is dropped (Suction FCN's post-processing).
    tolerance : float, metres

    Returns
    -------
    keep : (H, W) bool
    """
    depth = validate_depth(depth, strict=False)
    keep = np.ones(depth.shape, dtype=bool)
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != depth.shape:
            raise InputError(f"mask must be {depth.shape} like the depth, got {mask.shape}")
        keep &= mask.astype(bool) if mask.dtype == bool else (mask != 0)
    if background is not None:
        background = validate_depth(background, "background", strict=False)
        if background.shape != depth.shape:
            raise InputError(f"background must be {depth.shape} like the depth, got {background.shape}")
        both = (depth > 0) & (background > 0) & np.isfinite(depth) & np.isfinite(background)
        with np.errstate(invalid="ignore"):
            near = np.abs(depth - background) < tolerance
        keep &= ~(both & near)
    return keep


def _fill_holes(depth: np.ndarray, window: int) -> np.ndarray:
    """Fill invalid pixels that have at least half of a ``window`` box valid with the valid mean.

    (H, W) float32 metres, 0 or NaN = invalid -> (H, W) float32, 0 = still invalid.
    """
    valid = np.isfinite(depth) & (depth > 0)
    out = np.where(valid, depth, np.float32(0.0)).astype(np.float32)
    if window <= 1 or valid.all():
        return out
    weight = ndimage.uniform_filter(valid.astype(np.float32), size=window, mode="constant")
    total = ndimage.uniform_filter(out, size=window, mode="constant")
    fill = ~valid & (weight >= 0.5)
    out[fill] = total[fill] / weight[fill]
    return out


def segment_from_depth(
    points_cam: np.ndarray,
    normals_cam: np.ndarray,
    intrinsics: Intrinsics,
    params: AnalyticParams = AnalyticParams(),
    *,
    keep: np.ndarray | None = None,
) -> np.ndarray:
    """Regions between depth jumps and normal creases (a segmentation without object labels).

    A pixel is an edge when

    * it has no point or no normal, or it is not in ``keep``;
    * its depth differs from a 4-neighbour's by more than
      ``depth_jump + tan(jump_slope_deg) * z / f`` (``z / f`` is the pixel's footprint, so a plane seen
      at less than ``jump_slope_deg`` from face-on never makes a jump; grazing faces do);
    * its normal and the normal ``normal_step`` pixels away differ by more than ``crease_angle_deg``,
      unless a jump edge is within ``normal_window // 2 + normal_step + 1`` pixels (there the normals
      are smeared by the box filter, and the jump separates the regions already).

    The regions are the 4-connected components of the remaining pixels.

    Parameters
    ----------
    points_cam : (H, W, 3) float, metres, camera frame, NaN = invalid
    normals_cam : (H, W, 3) float, unit, NaN = invalid
    intrinsics : Intrinsics
    params : AnalyticParams
    keep : (H, W) bool, optional
        Pixels allowed in a region (workspace, not background).

    Returns
    -------
    labels : (H, W) int32; 0 = edge or invalid, k >= 1 = region k.
    """
    p = np.asarray(points_cam, dtype=np.float32)
    n = np.asarray(normals_cam, dtype=np.float32)
    if p.ndim != 3 or p.shape[-1] != 3 or n.shape != p.shape:
        raise InputError(f"points_cam and normals_cam must be equal (H, W, 3) arrays, got {p.shape} and {n.shape}")
    if p.shape[:2] != intrinsics.shape:
        raise InputError(f"points_cam must be {intrinsics.shape} like the intrinsics, got {p.shape[:2]}")
    z = p[..., 2]
    edge = ~(np.isfinite(p).all(axis=-1) & np.isfinite(n).all(axis=-1))
    slope = math.tan(math.radians(params.jump_slope_deg))
    cos_crease = np.float32(math.cos(math.radians(params.crease_angle_deg)))
    k = params.normal_step
    creases = np.zeros_like(edge)
    with np.errstate(invalid="ignore"):
        for axis, focal in ((0, intrinsics.fy), (1, intrinsics.fx)):
            a = [slice(None)] * 2
            b = [slice(None)] * 2
            a[axis], b[axis] = slice(None, -1), slice(1, None)
            za, zb = z[tuple(a)], z[tuple(b)]
            allowed = np.float32(params.depth_jump) + np.float32(slope / focal) * np.fmin(za, zb)
            jump = ~(np.abs(zb - za) <= allowed)  # NaN counts as an edge
            edge[tuple(a)] |= jump
            edge[tuple(b)] |= jump
            if p.shape[axis] > k:
                a[axis], b[axis] = slice(None, -k), slice(k, None)
                cos = np.einsum("hwc,hwc->hw", n[tuple(a)], n[tuple(b)])
                crease = ~(cos >= cos_crease)
                creases[tuple(a)] |= crease
                creases[tuple(b)] |= crease
    band = params.normal_window // 2 + params.normal_step + 1
    near_jump = ndimage.binary_dilation(edge, iterations=band)
    edge |= creases & ~near_jump
    if keep is not None:
        edge |= ~keep
    labels, _ = ndimage.label(~edge)
    return labels.astype(np.int32, copy=False)


def _tangent_basis(N: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane perpendicular to each normal: (M, 3) -> 2 x (M, 3)."""
    use_x = np.abs(N[:, 0]) < 0.9
    a = np.zeros_like(N)
    a[use_x, 0] = 1.0
    a[~use_x, 1] = 1.0
    t1 = np.cross(N, a)
    t1 /= np.linalg.norm(t1, axis=-1, keepdims=True)
    t2 = np.cross(N, t1)
    return t1.astype(np.float32), t2.astype(np.float32)


def _gripper_samples(params: AnalyticParams) -> np.ndarray:
    """Sample points of the cup and body: (S, 3) as (height along N, radius, angle in rad)."""
    rows = []
    cup_angles = np.linspace(0.0, 2.0 * np.pi, 8, endpoint=False)
    for h in (0.5 * params.cup_length, params.cup_length):
        rows += [(h, params.cup_radius, a) for a in cup_angles]
    if params.body_length > 0:
        heights = np.linspace(params.cup_length, params.cup_length + params.body_length, params.body_height_samples)
    else:
        heights = np.array([params.cup_length])
    outer = np.linspace(0.0, 2.0 * np.pi, params.body_ring_samples, endpoint=False)
    n_inner = max(4, params.body_ring_samples // 2)
    inner = np.linspace(0.0, 2.0 * np.pi, n_inner, endpoint=False) + np.pi / n_inner
    body = []
    for h in heights:
        body.append((h, 0.0, 0.0))
        body += [(h, params.body_radius, a) for a in outer]
        body += [(h, 0.5 * params.body_radius, a) for a in inner]
    # the body's outer rings first (they collide most often), so later samples see fewer centres
    body.sort(key=lambda row: (-row[1], row[0]))
    return np.asarray(body + rows, dtype=np.float64)


class _Frame:
    """Contiguous per-component arrays of the centres and the lookup images, for the sample loops."""

    def __init__(
        self,
        P: np.ndarray,
        N: np.ndarray,
        T1: np.ndarray,
        T2: np.ndarray,
        depth_flat: np.ndarray,
        labels_flat: np.ndarray,
        K: Intrinsics,
    ) -> None:
        self.comps = {
            name: [np.ascontiguousarray(arr[:, c]) for c in range(3)]
            for name, arr in (("P", P), ("N", N), ("T1", T1), ("T2", T2))
        }
        self.depth_flat = depth_flat
        self.labels_flat = labels_flat
        self.fx, self.fy, self.cx, self.cy = (np.float32(v) for v in (K.fx, K.fy, K.cx, K.cy))
        self.H, self.W = K.shape
        self.M = P.shape[0]

    def subset(self, idx: np.ndarray) -> dict[str, list[np.ndarray]]:
        """Components of the centres ``idx``: P, N, T1, T2 as lists of three (m,) float32 arrays."""
        return {k: [a[idx] for a in comps] for k, comps in self.comps.items()}

    def project(self, qx: np.ndarray, qy: np.ndarray, qz: np.ndarray):
        """Nearest pixel of camera-frame points: flat index, inside-image flag, column and row (float32).

        Outside the image the column and row are clamped (``fmin``/``fmax`` also map NaN inside).
        """
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.float32(1.0) / qz
            u = qx * inv
            u *= self.fx
            u += self.cx
            np.rint(u, out=u)
            v = qy * inv
            v *= self.fy
            v += self.cy
            np.rint(v, out=v)
        inside = (qz > 0) & (u >= 0) & (u <= self.W - 1) & (v >= 0) & (v <= self.H - 1)
        np.fmin(np.fmax(u, np.float32(0.0), out=u), np.float32(self.W - 1), out=u)
        np.fmin(np.fmax(v, np.float32(0.0), out=v), np.float32(self.H - 1), out=v)
        flat = (v * np.float32(self.W) + u).astype(np.intp)  # exact: H * W < 2 ** 24
        return flat, inside, u, v


def _spread_order(n: int) -> np.ndarray:
    """0..n-1 in an order that spreads early samples around the circle (so failures show up early)."""
    step = max(1, int(round(n * 0.618)))
    while math.gcd(step, n) != 1:
        step += 1
    return (np.arange(n) * step) % n


_COMPACT_EVERY = 6  # samples between two compactions of the still-passing centres
_CHUNK = 65536  # centres per work item: the fastest of 4k-10M measured at 640x480


def _combine(base: list[np.ndarray], a: float, A: list[np.ndarray], b: float, B: list[np.ndarray]) -> list[np.ndarray]:
    """``base + a * A + b * B`` per component, float32."""
    out = []
    for i in range(3):
        x = A[i] * np.float32(a)
        x += base[i]
        if b:
            x += B[i] * np.float32(b)
        out.append(x)
    return out


def _seal_chunk(f: _Frame, idx: np.ndarray, Lc: np.ndarray, segmented: bool, params: AnalyticParams) -> np.ndarray:
    """Seal test of the centres ``idx`` (see the module docstring); returns the passing subset of ``idx``."""
    c = f.subset(idx)
    lab = Lc[idx]
    P, N = c["P"], c["N"]
    PN = P[0] * N[0] + P[1] * N[1] + P[2] * N[2]
    n_invalid = np.zeros(idx.size, dtype=np.int32)
    good = np.ones(idx.size, dtype=bool)
    r = params.cup_radius
    tol = np.float32(params.flatness_tolerance)
    slack2 = np.float32((0.5 * params.cup_radius) ** 2)
    max_invalid = params.max_invalid_rim_fraction * params.rim_samples
    angles = 2.0 * np.pi * _spread_order(params.rim_samples) / params.rim_samples
    for k, phi in enumerate(angles):
        if k and k % _COMPACT_EVERY == 0:
            keep = good & (n_invalid <= max_invalid)
            idx, lab, PN, n_invalid = idx[keep], lab[keep], PN[keep], n_invalid[keep]
            c = {key: [a[keep] for a in comps] for key, comps in c.items()}
            good = np.ones(idx.size, dtype=bool)
            if idx.size == 0:
                break
        P, N = c["P"], c["N"]
        q = _combine(P, r * math.cos(phi), c["T1"], r * math.sin(phi), c["T2"])
        flat, inside, u, v = f.project(*q)
        z = f.depth_flat[flat]
        has_z = np.isfinite(z)
        rx = (u - f.cx) / f.fx
        ry = (v - f.cy) / f.fy
        with np.errstate(invalid="ignore"):
            # plane offset of the observed point z * (rx, ry, 1): z * (ray . N) - P . N
            off_plane = np.abs(z * (rx * N[0] + ry * N[1] + N[2]) - PN) > tol
            # the observed point must also sit where the rim point is: a wrong normal (at an edge)
            # shrinks the rim's image to a few pixels around p, which the plane test alone misses
            misplaced = (z * rx - q[0]) ** 2 + (z * ry - q[1]) ** 2 + (z - q[2]) ** 2 > slack2
        other = f.labels_flat[flat] != lab
        if not segmented:
            other &= has_z  # depth holes carry no region label; they are counted instead
        good &= inside & ~other & ~(has_z & (off_plane | misplaced))
        n_invalid += inside & ~has_z
    if idx.size == 0:
        return idx
    return idx[good & (n_invalid <= max_invalid)]


def _clear_chunk(f: _Frame, idx: np.ndarray, params: AnalyticParams) -> np.ndarray:
    """Collision test of the gripper at the centres ``idx``; returns the collision-free subset of ``idx``.

    A gripper sample point collides when the depth image shows a surface more than ``collision_margin``
    in front of it along its pixel's ray (the point is inside an object or in its shadow).
    """
    c = f.subset(idx)
    clear = np.ones(idx.size, dtype=bool)
    margin = np.float32(params.collision_margin)
    base: list[np.ndarray] = []
    base_h = None
    for k, (h, rho, phi) in enumerate(_gripper_samples(params)):
        if k and k % _COMPACT_EVERY == 0:
            idx = idx[clear]
            c = {key: [a[clear] for a in comps] for key, comps in c.items()}
            base = [a[clear] for a in base]
            clear = np.ones(idx.size, dtype=bool)
            if idx.size == 0:
                break
        if h != base_h:
            base = _combine(c["P"], h, c["N"], 0.0, c["N"])
            base_h = h
        if rho > 0:
            sp = _combine(base, rho * math.cos(phi), c["T1"], rho * math.sin(phi), c["T2"])
        else:
            sp = base
        flat, inside, _, _ = f.project(*sp)
        with np.errstate(invalid="ignore"):
            clear &= ~(inside & (f.depth_flat[flat] < sp[2] - margin))
    return idx[clear] if idx.size else idx


def _run_chunks(fn, alive: np.ndarray, M: int) -> np.ndarray:
    """Apply ``fn(idx) -> passing idx`` to cache-sized chunks of the alive centres; (M,) bool.

    (Threads over the chunks were measured slower than one thread on the 2-core target machine.)
    """
    idx = np.flatnonzero(alive)
    out = np.zeros(M, dtype=bool)
    for i in range(0, idx.size, _CHUNK):
        out[fn(idx[i : i + _CHUNK])] = True
    return out


def analytic_affordance(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    *,
    segmentation: np.ndarray | None = None,
    T_world_camera: np.ndarray | None = None,
    mask: np.ndarray | None = None,
    background: np.ndarray | None = None,
    params: AnalyticParams = AnalyticParams(),
) -> AffordanceMaps:
    """Analytic grasp quality and approachability of a single suction cup at every pixel.

    Parameters
    ----------
    depth : (H, W) float, metres, 0 or NaN = invalid
        Use the clean depth for training labels; any depth image works.
    intrinsics : Intrinsics
        Pinhole model of the depth camera, for an image of size (H, W).
    segmentation : (H, W) int, optional
        -1 = nothing, 0 = the bin (floor and walls, never affordable), k >= 1 = object k. Without it the
        method is segmentation-free: objects are the regions of :func:`segment_from_depth`.
    T_world_camera : (4, 4) float, optional
        Camera pose in a world frame with z up; default :func:`default_T_world_camera` (camera looking
        down). The reachable cone is around world +z.
    mask : (H, W) bool, optional
        Workspace; quality is 0 outside it.
    background : (H, W) float, metres, optional
        Empty-bin depth; quality is 0 within ``params.background_tolerance`` of it.
    params : AnalyticParams

    Returns
    -------
    AffordanceMaps
        ``quality`` and ``approachability`` (H, W) float32 in [0, 1]; ``affordance`` is their product.

    Examples
    --------
    >>> import numpy as np
    >>> from multicup.geometry.camera import Intrinsics
    >>> K = Intrinsics(300.0, 300.0, 31.5, 31.5, 64, 64)
    >>> maps = analytic_affordance(np.full((64, 64), 0.5, np.float32), K)
    >>> bool(maps.affordance[32, 32] > 0.9)
    True
    """
    depth = validate_depth(depth, strict=False)
    if not isinstance(intrinsics, Intrinsics):
        raise InputError(f"intrinsics must be an Intrinsics, got {type(intrinsics).__name__}")
    if depth.shape != intrinsics.shape:
        raise InputError(f"depth must be {intrinsics.shape} to match the intrinsics, got {depth.shape}")
    H, W = depth.shape
    T = default_T_world_camera() if T_world_camera is None else validate_transform(T_world_camera, "T_world_camera")

    raw = intrinsics.unproject(_fill_holes(depth, params.fill_window))  # (H, W, 3) float64, NaN invalid
    normals = estimate_normals(raw, step=params.normal_step, window=params.normal_window).astype(np.float32)
    # the seal and collision tests look at a lightly smoothed surface (sensor noise is not roughness)
    points = (smooth_points(raw, params.smooth_window) if params.smooth_window > 1 else raw).astype(np.float32)
    raw = raw.astype(np.float32)
    valid = np.isfinite(raw[..., 2])

    if segmentation is not None:
        seg = np.asarray(segmentation)
        if seg.shape != depth.shape:
            raise InputError(f"segmentation must be {depth.shape} like the depth, got {seg.shape}")
        if not np.issubdtype(seg.dtype, np.integer):
            raise InputError(f"segmentation must be an integer array, got dtype {seg.dtype}")
    keep = None
    if mask is not None or background is not None:
        keep = workspace_keep(depth, mask=mask, background=background, tolerance=params.background_tolerance)
    if segmentation is not None:
        objects = seg >= 1 if keep is None else (seg >= 1) & keep
        labels = np.where(objects, seg, 0).astype(np.int32)
    else:
        labels = segment_from_depth(raw, normals, intrinsics, params, keep=keep)
    segmented = segmentation is not None

    # centres on the stride grid, flattened to M = Hs * Ws
    s = params.stride
    rows = np.arange(0, H, s)
    cols = np.arange(0, W, s)
    P = points[::s, ::s].reshape(-1, 3)
    N = normals[::s, ::s].reshape(-1, 3)
    Lc = labels[::s, ::s].reshape(-1)
    ok = np.isfinite(P).all(axis=1) & np.isfinite(N).all(axis=1)
    P = np.where(ok[:, None], P, np.float32(1.0))  # placeholders keep the arithmetic finite
    N = np.where(ok[:, None], N, np.float32([0.0, 0.0, -1.0]))
    T1, T2 = _tangent_basis(N)
    depth_flat = np.where(valid, points[..., 2], np.nan).astype(np.float32).reshape(-1)
    frame = _Frame(P, N, T1, T2, depth_flat, labels.reshape(-1), intrinsics)
    M = P.shape[0]

    # --- seal: rim on one object and one plane -------------------------------------------------
    seal = _run_chunks(lambda ix: _seal_chunk(frame, ix, Lc, segmented, params), ok & (Lc >= 1), M)

    # --- stability: closeness to the object's visible centroid ---------------------------------
    n_labels = int(labels.max()) + 1
    obj = valid & (labels >= 1)
    lab_obj = labels[obj]
    pts_obj = points[obj].astype(np.float64)
    counts = np.bincount(lab_obj, minlength=n_labels).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        centroid = np.stack([np.bincount(lab_obj, pts_obj[:, c], n_labels) for c in range(3)], axis=1) / counts[:, None]
    dist_obj = np.linalg.norm(pts_obj - centroid[lab_obj], axis=1)
    d_max = np.zeros(n_labels)
    np.maximum.at(d_max, lab_obj, dist_obj)
    Lc_safe = np.where(seal, Lc, 0)
    d_c = np.linalg.norm(P.astype(np.float64) - centroid[Lc_safe], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        stab = np.clip(1.0 - d_c / d_max[Lc_safe], 0.0, 1.0)
    stab = np.where(np.isfinite(stab), stab, 1.0)  # a one-point object: d_max = 0
    floor = params.stability_floor
    quality = np.where(seal, floor + (1.0 - floor) * stab, 0.0).astype(np.float32)

    # --- approachability: reachable cone and a collision-free gripper --------------------------
    R = np.asarray(T, dtype=np.float32)[:3, :3]
    n_world_z = N @ R[2]
    in_cone = ok & (n_world_z >= np.float32(math.cos(math.radians(params.cone_half_angle_deg))))
    approach = _run_chunks(lambda ix: _clear_chunk(frame, ix, params), in_cone, M).astype(np.float32)

    quality = quality.reshape(len(rows), len(cols))
    approach = approach.reshape(len(rows), len(cols))
    if s > 1:
        vv, uu = np.mgrid[0:H, 0:W].astype(np.float32) / np.float32(s)
        quality = ndimage.map_coordinates(quality, [vv, uu], order=1, mode="nearest").astype(np.float32)
        approach = ndimage.map_coordinates(approach, [vv, uu], order=1, mode="nearest").astype(np.float32)
        quality *= obj
        approach *= valid

    # pixels without a depth reading get nothing (holes were filled only to help their neighbours)
    measured = np.isfinite(depth) & (depth > 0)
    quality *= measured if keep is None else measured & keep
    approach *= measured
    return AffordanceMaps(quality=quality, approachability=approach)
