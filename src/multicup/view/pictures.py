"""Pictures: plan overlays like the paper's Fig. 10 (activated cups large, disabled cups small)."""

from __future__ import annotations

import dataclasses
import io
import warnings

import numpy as np

from multicup.geometry.camera import Intrinsics
from multicup.types import Plan


def _project(points_world: np.ndarray, intrinsics: Intrinsics, T_world_camera: np.ndarray) -> np.ndarray:
    T = np.linalg.inv(T_world_camera)
    p = np.asarray(points_world) @ T[:3, :3].T + T[:3, 3]
    return intrinsics.project(p)


#: Largest side of a plan figure (pixels).
MAX_FIGURE_PX = 1280


def plan_figure_png(
    plan: Plan,
    affordance: np.ndarray,
    intrinsics: Intrinsics,
    background: np.ndarray | None = None,
    *,
    title: str | None = None,
    n_alternatives: int = 5,
    show_objects: bool = False,
) -> bytes:
    """Render the plan over the affordance map and return PNG bytes: one figure pixel per image pixel, up
    to ``MAX_FIGURE_PX`` a side (a larger frame is drawn from every f-th row and column).

    Parameters
    ----------
    plan : Plan
    affordance : (H, W) float in [0, 1]
    intrinsics : Intrinsics of the image
    background : (H, W) depth in metres or (H, W, 3) uint8 colour, drawn under the affordance
    show_objects : bool, outline the objects of ``plan.objects`` (where it has any)

    Where the plan holds its detected surroundings, what they leave out is dimmed and drawn without
    affordance (the planner never saw it).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from multicup.geometry.decimate import Decimation

    H, W = affordance.shape
    if max(H, W) > MAX_FIGURE_PX:  # a 12-megapixel frame: the figure keeps every f-th pixel (bounded memory)
        dec = Decimation(-(-max(H, W) // MAX_FIGURE_PX), (H, W))
        affordance = dec.take(affordance, "affordance")
        background = None if background is None else dec.take(background, "background")
        intrinsics = dec.intrinsics(intrinsics)
        if plan.objects is not None:
            plan = dataclasses.replace(plan, objects=dataclasses.replace(plan.objects, labels=dec.take(plan.objects.labels)))
        if plan.surroundings is not None:
            plan = dataclasses.replace(plan, surroundings=dataclasses.replace(
                plan.surroundings, keep=dec.take(plan.surroundings.keep)))
        H, W = affordance.shape
    # one pixel per image pixel; tiny frames (a 1x1 test image) get at least 1 inch so the title fits
    fig, ax = plt.subplots(figsize=(max(W, 100) / 100, max(H, 100) / 100), dpi=100)
    if background is not None:
        bg = np.asarray(background)
        if bg.ndim == 2:
            valid = bg > 0
            lo, hi = (np.percentile(bg[valid], [2, 98]) if valid.any() else (0, 1))
            ax.imshow(np.where(valid, bg, hi), cmap="gray_r", vmin=lo, vmax=hi)
        else:
            ax.imshow(bg)
    keep = plan.surroundings.keep if plan.surroundings is not None and plan.surroundings.keep.shape == (H, W) else None
    if keep is not None:  # what the detected workspace leaves out is dimmed, and none of it is affordable
        ax.imshow(np.ma.masked_where(keep, np.ones((H, W))), cmap="gray", vmin=0, vmax=1, alpha=0.55)
        affordance = np.where(keep, affordance, 0.0)
    ax.imshow(np.ma.masked_less(affordance, 0.05), cmap="viridis", alpha=0.6, vmin=0, vmax=1)
    if show_objects and plan.objects is not None and plan.objects.n_objects:
        edges = object_outlines(plan.objects.labels)
        ax.imshow(np.ma.masked_where(~edges, edges.astype(np.float32)), cmap="autumn", vmin=0, vmax=1,
                  alpha=0.9, interpolation="nearest")
    T = plan.T_world_camera
    for alt in plan.alternatives[:n_alternatives][::-1]:
        vu = _project(alt.cup_centers, intrinsics, T)
        ax.scatter(vu[alt.active_cups, 1], vu[alt.active_cups, 0], s=30, c="orange", alpha=0.6, edgecolors="none")
    if plan.best is not None:
        b = plan.best
        vu = _project(b.cup_centers, intrinsics, T)
        tcp = _project(b.position[None], intrinsics, T)[0]
        for c in vu:
            ax.plot([tcp[1], c[1]], [tcp[0], c[0]], color="white", lw=1.5)
        ax.scatter(vu[b.active_cups, 1], vu[b.active_cups, 0], s=260, c="red", edgecolors="white", linewidths=1.5, label="active cup")
        ax.scatter(vu[~b.active_cups, 1], vu[~b.active_cups, 0], s=40, c="red", edgecolors="white", linewidths=1, label="disabled cup")
        ax.scatter([tcp[1]], [tcp[0]], s=60, marker="+", c="white", label="TCP")
        ax.legend(loc="lower right", fontsize=8, framealpha=0.7)
    label = title or f"{plan.gripper}: {plan.mode}"
    if plan.best is not None:
        label += f", {int(plan.best.active_cups.sum())} active cups, {plan.best.n_objects} object(s)"
    ax.set_title(label, fontsize=10)
    ax.set_xlim(0, W)
    ax.set_ylim(H, 0)
    ax.axis("off")
    with warnings.catch_warnings():  # matplotlib warns when a small frame leaves no room for the margins
        warnings.simplefilter("ignore", UserWarning)
        fig.tight_layout(pad=0.2)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def object_outlines(labels: np.ndarray) -> np.ndarray:
    """Outline pixels of an object map: (H, W) int labels (-1 = none) -> (H, W) bool, the labelled pixels
    with a 4-neighbour of another label (or of none)."""
    lab = np.asarray(labels)
    out = np.zeros(lab.shape, bool)
    for a, b in ((np.s_[:, :-1], np.s_[:, 1:]), (np.s_[:-1], np.s_[1:])):
        diff = lab[a] != lab[b]
        out[a] |= diff & (lab[a] >= 0)
        out[b] |= diff & (lab[b] >= 0)
    return out


def affordance_png(affordance: np.ndarray) -> bytes:
    """16-bit greyscale PNG of an affordance map in [0, 1]."""
    from PIL import Image

    arr = np.clip(np.rint(np.asarray(affordance) * 65535), 0, 65535).astype(np.uint16)
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, format="PNG")
    return buf.getvalue()
