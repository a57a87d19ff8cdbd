"""Statistics of a depth frame that the sensor model (:mod:`multicup.sim.sensor`) should reproduce, the same
on real and synthetic frames, to fit ``SensorNoiseConfig`` (``docs/scenes.md``, "Sensor model fitted to
real frames"): **plane residuals** per tile of each flat region (robust fit in ``1 / z``, linear in the
pixel coordinates for any plane) against depth, for ``sigma(z) = c + q z^2``; **holes** in the edge band
(near a depth jump) and inside flat regions; **flying pixels** at steps (depth between both sides);
the **quantisation step**; the **far background** (share of valid pixels beyond 1.5 m).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy import ndimage

from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.sim.sensor import SensorNoiseConfig, apply_sensor_model, grazing_angle, sample_sensor_params

#: The statistics of :func:`frame_stats` that are one number per frame (the figure's panels with them).
SCALAR_STATS = ("edge_hole_fraction", "flat_hole_fraction", "flying_pixel_fraction", "quantisation_m",
                "far_fraction")


def _check_depth(depth: np.ndarray) -> np.ndarray:
    """(H, W) depth as float64 metres with 0 for invalid (NaN, inf, <= 0); raises InputError otherwise."""
    z = np.asarray(depth, dtype=np.float64)
    if z.ndim != 2:
        raise InputError(f"depth must be (H, W), got shape {z.shape}")
    return np.where(np.isfinite(z) & (z > 0), z, 0.0)


def local_extremes(depth: np.ndarray, radius_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Nearest and farthest valid depth in the (2 r + 1) square window of each pixel.

    ``depth`` (H, W) float, metres, 0 = invalid -> ``near, far`` (H, W) float64, metres (``inf`` and 0
    where the window holds no valid pixel).
    """
    z = _check_depth(depth)
    size = 2 * int(radius_px) + 1
    near = ndimage.minimum_filter(np.where(z > 0, z, np.inf), size=size, mode="nearest")
    far = ndimage.maximum_filter(z, size=size, mode="nearest")
    return near, far


def erode_labels(labels: np.ndarray, radius_px: int) -> np.ndarray:
    """Keep a label only where its whole (2 r + 1) window holds that label: (H, W) int -> (H, W) int64."""
    lab = np.asarray(labels, dtype=np.int64)
    if radius_px <= 0:
        return lab
    size = 2 * int(radius_px) + 1
    same = (ndimage.minimum_filter(lab, size=size, mode="nearest") == lab) & (
        ndimage.maximum_filter(lab, size=size, mode="nearest") == lab)
    return np.where(same, lab, 0)


def plane_residuals(depth: np.ndarray, regions: np.ndarray, *, tile_px: int = 32, min_fill: float = 0.6,
                    clip: float = 3.0, min_inliers: float = 0.8) -> dict[str, np.ndarray]:
    """Robust plane fits per tile of each flat region and the residual standard deviation of each.

    ``depth`` (H, W) float, metres, 0 = invalid; ``regions`` (H, W) int, 0 = not flat, k = flat region k.
    Tiles are ``tile_px`` square from the image's corner; a tile's part of a region is fitted when it has
    ``min_fill * tile_px**2`` valid pixels; residuals beyond ``clip`` robust standard deviations are
    outliers (three refits); tiles with fewer than ``min_inliers`` inliers are not planar (curved objects)
    and are left out. Returns a dict of (T,) arrays: ``depth_m`` (median depth, metres), ``sigma_m`` (residual std of the inliers,
    metres, quantisation included), ``region`` (int), ``pixels`` (int)
    """
    z = _check_depth(depth)
    lab = np.asarray(regions)
    if lab.shape != z.shape:
        raise InputError(f"regions must be {z.shape} like depth, got {lab.shape}")
    H, W = z.shape
    out: dict[str, list] = {"depth_m": [], "sigma_m": [], "region": [], "pixels": []}
    need = min_fill * tile_px * tile_px
    for v0 in range(0, H - tile_px + 1, tile_px):
        for u0 in range(0, W - tile_px + 1, tile_px):
            zt = z[v0 : v0 + tile_px, u0 : u0 + tile_px]
            lt = lab[v0 : v0 + tile_px, u0 : u0 + tile_px]
            for k in np.unique(lt[(lt > 0) & (zt > 0)]):
                sel = (lt == k) & (zt > 0)
                if sel.sum() < need:
                    continue
                vv, uu = np.nonzero(sel)
                zs = zt[sel]
                A = np.stack([uu, vv, np.ones_like(uu)], axis=1).astype(np.float64)
                inl = np.ones(zs.size, dtype=bool)
                for _ in range(3):
                    coef = np.linalg.lstsq(A[inl], 1.0 / zs[inl], rcond=None)[0]
                    r = zs - 1.0 / (A @ coef)
                    mad = 1.4826 * np.median(np.abs(r[inl] - np.median(r[inl])))
                    scale = mad if mad > 0 else np.std(r[inl])
                    inl = np.abs(r) <= clip * scale + 1e-9
                if inl.mean() < min_inliers:
                    continue
                out["depth_m"].append(float(np.median(zs)))
                out["sigma_m"].append(float(np.std(r[inl])))
                out["region"].append(int(k))
                out["pixels"].append(int(inl.sum()))
    return {k: np.asarray(v, dtype=np.int64 if k in ("region", "pixels") else np.float64) for k, v in out.items()}


def fit_sigma_model(depth_m: np.ndarray, sigma_m: np.ndarray, *, quantisation_m: float = 0.0,
                    bin_m: float = 0.05, min_tiles: int = 5) -> tuple[float, float]:
    """Fit ``sigma(z) = c + q z^2`` to per-tile residual standard deviations.

    The quantisation's variance (``step^2 / 12``) is taken off each value first; the fit is a non-negative
    least-squares fit to the median of each ``bin_m`` wide depth bin (so no bin of many tiles dominates
    and curved outliers do not count); bins of fewer than ``min_tiles`` tiles are left out.

    ``depth_m, sigma_m`` (T,) float, metres -> ``c`` (metres), ``q`` (metres per square metre).
    """
    from scipy.optimize import nnls

    z = np.asarray(depth_m, dtype=np.float64)
    s2 = np.asarray(sigma_m, dtype=np.float64) ** 2 - quantisation_m**2 / 12.0
    s = np.sqrt(np.clip(s2, 0.0, None))
    if z.size == 0:
        raise InputError("fit_sigma_model needs at least one tile")
    bins = np.floor(z / bin_m).astype(np.int64)
    ids, counts = np.unique(bins, return_counts=True)
    ids = ids[counts >= min(min_tiles, counts.max())]
    zb = np.array([np.median(z[bins == b]) for b in ids])
    sb = np.array([np.median(s[bins == b]) for b in ids])
    if zb.size == 1:
        return float(sb[0]), 0.0
    c, q = nnls(np.stack([np.ones_like(zb), zb * zb], axis=1), sb)[0]
    return float(c), float(q)


def step_pixels(depth: np.ndarray, jump_m: float, *, radius_px: int = 3, tol: float = 0.15,
                flat_m: float = 0.004) -> tuple[np.ndarray, np.ndarray]:
    """Valid pixels at a depth step and those of them that fly between its two sides.

    Along rows and columns, pixel ``p`` is at a step when the pixels ``r`` before and after it differ by
    more than ``jump_m`` and each of them is on a locally flat side (within ``flat_m`` of its outer
    neighbour; slopes are no steps). It flies when its depth is more than ``max(tol * jump, 3 mm)`` from
    both sides.

    ``depth`` (H, W) float, metres, 0 = invalid -> ``at_step, flying`` (H, W) bool.
    """
    z = _check_depth(depth)
    r = int(radius_px)
    at_step = np.zeros(z.shape, dtype=bool)
    flying = np.zeros(z.shape, dtype=bool)
    for zz, st, fl in ((z, at_step, flying), (z.T, at_step.T, flying.T)):
        c = zz[:, r + 1 : -r - 1]
        a, a2 = zz[:, 1 : -2 * r - 1], zz[:, : -2 * r - 2]
        b, b2 = zz[:, 2 * r + 1 : -1], zz[:, 2 * r + 2 :]
        ok = (c > 0) & (a > 0) & (b > 0) & (a2 > 0) & (b2 > 0)
        ok &= (np.abs(a - a2) < flat_m) & (np.abs(b - b2) < flat_m)
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        step = ok & (hi - lo > jump_m)
        t = np.maximum(tol * (hi - lo), 0.003)
        st[:, r + 1 : -r - 1] |= step
        fl[:, r + 1 : -r - 1] |= step & (c - lo > t) & (hi - c > t)
    return at_step, flying


def quantisation_step(depth: np.ndarray, *, resolution_m: float = 1e-6) -> float:
    """Smallest non-zero difference between the valid depth values (metres, rounded to ``resolution_m``)."""
    z = _check_depth(depth)
    values = np.unique(np.round(z[z > 0] / resolution_m).astype(np.int64))
    d = np.diff(values)
    return float(d.min() * resolution_m) if d.size else 0.0


def frame_stats(depth: np.ndarray, regions: np.ndarray, *, edge_jump_m: float = 0.01, radius_px: int = 3,
                flying_jump_m: float = 0.03, flying_tol: float = 0.15, far_m: float = 1.5,
                tile_px: int = 32) -> dict:
    """All statistics of one depth frame with its flat regions.

    ``depth`` (H, W) float, metres, 0 = invalid; ``regions`` (H, W) int, 0 = not flat, k = flat region k
    (eroded away from label borders). The edge band is where the (2 ``radius_px`` + 1) window holds valid
    depths more than ``edge_jump_m`` apart; flying pixels as :func:`step_pixels` (``flying_jump_m``,
    ``flying_tol``); far pixels beyond ``far_m`` metres. Returns a dict of the :data:`SCALAR_STATS`
    (floats: fractions in [0, 1], metres) and ``tiles`` (:func:`plane_residuals`, arrays as lists).
    """
    z = _check_depth(depth)
    valid = z > 0
    near, far = local_extremes(z, radius_px)
    band = np.isfinite(near) & (far - near > edge_jump_m)
    flat = (np.asarray(regions) > 0) & ~band
    at_step, flying = step_pixels(z, flying_jump_m, radius_px=radius_px, tol=flying_tol)
    tiles = plane_residuals(z, regions, tile_px=tile_px)
    return {
        "edge_hole_fraction": float((~valid[band]).mean()) if band.any() else 0.0,
        "flat_hole_fraction": float((~valid[flat]).mean()) if flat.any() else 0.0,
        "flying_pixel_fraction": float(flying.sum() / max(at_step.sum(), 1)),
        "quantisation_m": quantisation_step(z),
        "far_fraction": float((z[valid] > far_m).mean()) if valid.any() else 0.0,
        "tiles": {k: v.tolist() for k, v in tiles.items()},
    }


def real_frame_regions(frame, *, erode_px: int = 4) -> np.ndarray:
    """Flat regions of a labelled real frame: each object (k) and the support surface (max k + 1).

    ``frame`` is a :class:`multicup.datasets.frames.RealFrame`; container walls are left out, and every
    region is eroded by ``erode_px`` (the hand-drawn labels are a few pixels off). Returns (H, W) int64.
    """
    H, W = frame.depth.shape
    inst = np.zeros((H, W), np.int64) if frame.instances is None else np.asarray(frame.instances, np.int64)
    lab = inst.copy()
    if frame.support is not None:
        lab[(inst == 0) & (frame.support == 1)] = int(inst.max()) + 1
    return erode_labels(lab, erode_px)


def synthetic_frame(rng: np.random.Generator, config: SensorNoiseConfig | None = None, *, width: int = 1280,
                    height: int = 720, camera_height_m: tuple[float, float] = (0.5, 0.95),
                    max_angle_deg: float = 25.0, erode_px: int = 4) -> tuple[np.ndarray, Intrinsics, np.ndarray]:
    """A noisy synthetic bin frame with known flat regions (:func:`multicup.datasets.procedural.bin_scene`).

    The camera height is drawn uniformly from ``camera_height_m``; the sensor parameters from ``config``.
    Flat regions are the box tops and the floor (each object's pixels whose clean normal is within
    ``max_angle_deg`` of the viewing ray, eroded by ``erode_px``).

    Returns
    -------
    depth : (H, W) float32, metres, 0 = invalid
    intrinsics : Intrinsics
    regions : (H, W) int64, 0 = not flat, 1 = floor, i + 2 = object i
    """
    from multicup.datasets.procedural import bin_scene

    config = SensorNoiseConfig() if config is None else config
    scene = bin_scene(int(rng.integers(2**31)), width=width, height=height,
                      camera_height=float(rng.uniform(*camera_height_m)))
    clean = scene.observation.depth
    K = scene.observation.intrinsics
    params = sample_sensor_params(rng, config, width)
    depth = apply_sensor_model(clean, K, params, rng, segmentation=scene.segmentation + 1)
    angle = np.degrees(np.nan_to_num(grazing_angle(clean, K), nan=90.0))
    regions = np.where((angle < max_angle_deg) & (clean > 0), scene.segmentation + 2, 0)
    return depth, K, erode_labels(regions, erode_px)


def fit_report(frames, out_dir: str | Path, *, config: SensorNoiseConfig | None = None, n_synthetic: int = 8,
               seed: int = 0) -> dict:
    """Compare real frames with synthetic ones; write ``sensor_fit.json`` and ``sensor_fit.png`` into ``out_dir``.

    ``frames``: labelled RealFrames (:func:`multicup.datasets.frames.read_frames`); ``n_synthetic``
    1280x720 frames of :func:`synthetic_frame` with ``config`` (default ``SensorNoiseConfig()``), seeded
    by ``seed``. Returns (and writes) a dict: ``real`` and ``synthetic`` (per frame: ``name``, the scalar
    statistics, ``c_m``, ``q_per_m`` of :func:`fit_sigma_model`, ``tiles``) and ``fit`` (all real tiles).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)

    def summary(name: str, st: dict) -> dict:
        t = st["tiles"]
        c, q = fit_sigma_model(t["depth_m"], t["sigma_m"], quantisation_m=st["quantisation_m"]) if t["depth_m"] \
            else (float("nan"), float("nan"))
        return {"name": name, **{k: st[k] for k in SCALAR_STATS}, "c_m": c, "q_per_m": q, "tiles": t}

    real = [summary(f.name, frame_stats(f.depth, real_frame_regions(f))) for f in frames]
    synth = []
    for i in range(n_synthetic):
        depth, _, regions = synthetic_frame(rng, config)
        synth.append(summary(f"synthetic_{i}", frame_stats(depth, regions)))
    rz = np.concatenate([r["tiles"]["depth_m"] for r in real])
    rs = np.concatenate([r["tiles"]["sigma_m"] for r in real])
    c, q = fit_sigma_model(rz, rs, quantisation_m=float(np.median([r["quantisation_m"] for r in real])))
    report = {"real": real, "synthetic": synth, "fit": {"c_m": c, "q_per_m": q}}

    fig, axes = plt.subplots(2, 3, figsize=(10, 5.6), dpi=72)
    ax = axes.flat[0]
    sz = np.concatenate([s["tiles"]["depth_m"] for s in synth])
    ss = np.concatenate([s["tiles"]["sigma_m"] for s in synth])
    ax.scatter(sz, ss * 1e3, s=2, alpha=0.3, c="tab:orange", label="synthetic tiles", rasterized=True)
    ax.scatter(rz, rs * 1e3, s=2, alpha=0.3, c="tab:blue", label="real tiles", rasterized=True)
    zz = np.linspace(0.25, 1.0, 50)
    ax.plot(zz, 1e3 * np.sqrt((c + q * zz**2) ** 2 + 1e-6 / 12), "k-", lw=1, label="fit (+1 mm quantisation)")
    ax.set(xlabel="depth (m)", ylabel="plane residual std (mm)", ylim=(0, 6))
    ax.legend(fontsize=7)
    for ax, key in zip(axes.flat[1:], SCALAR_STATS, strict=True):
        rv = [r[key] for r in real]
        sv = [s[key] for s in synth]
        lo, hi = min(rv + sv), max(rv + sv)
        pad = 0.05 * (hi - lo) if hi > lo else 0.5 * abs(hi) + 1e-9
        edges = np.linspace(lo - pad, hi + pad, 16)
        ax.hist(sv, bins=edges, alpha=0.6, color="tab:orange", label="synthetic")
        ax.hist(rv, bins=edges, alpha=0.6, color="tab:blue", label="real")
        ax.set(xlabel=key, ylabel="frames")
    axes.flat[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "sensor_fit.png")
    plt.close(fig)
    (out / "sensor_fit.json").write_text(json.dumps(report, indent=1), encoding="utf-8")
    return report
