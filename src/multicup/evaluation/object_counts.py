"""Object-count accuracy of planned grasps on scenes with a true segmentation.

For every active cup of a grasp, the true object it lands on, by two rules:

* **centre**: the segmentation label at the pixel of the cup centre (the centre projected with the
  scene's intrinsics and ``T_world_camera``, rounded to the nearest pixel; -1 outside the image or
  behind the camera);
* **footprint**: the majority label of the cup's footprint, the pixels whose 3-D point on the
  noise-free surface (``depth_clean``) lies within the cup radius of the cup centre (every label counts,
  the bin 0 and the background -1 included; a tie goes to the smallest label, so a tie between an object
  and the bin counts as the bin; -1 when no point lies within the radius).

A cup whose label is <= 0 lands on no object. Per grasp: ``claimed`` = the planner's ``n_objects``,
``true`` = the number of distinct labels >= 1 under the active cups, ``agree`` = ``claimed == true``
and ``cups_on_nothing`` = active cups with a label <= 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.geometry.transforms import apply_transform
from multicup.types import Grasp

__all__ = ["RULES", "LabelledSurface", "centre_labels", "count_objects", "footprint_labels", "grasp_object_counts",
           "labelled_surface"]

#: The two rules, in the order of the report's columns.
RULES = ("centre", "footprint")


def _check_points(points_world: np.ndarray) -> np.ndarray:
    p = np.asarray(points_world, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"cup centres must be (n, 3), got {p.shape}")
    return p


def centre_labels(points_world: np.ndarray, segmentation: np.ndarray, intrinsics: Intrinsics,
                  T_world_camera: np.ndarray) -> np.ndarray:
    """The segmentation label at the pixel of each point (the centre rule).

    Parameters
    ----------
    points_world : (n, 3) float, metres, world frame (cup centres)
    segmentation : (H, W) int, -1 = background, 0 = bin, k >= 1 = object k
    intrinsics : Intrinsics of the (H, W) image
    T_world_camera : (4, 4) float

    Returns
    -------
    (n,) int64: the label at the nearest pixel, -1 for a point that projects outside the image or lies
    behind the camera.

    Examples
    --------
    >>> import numpy as np
    >>> from multicup.geometry.camera import Intrinsics
    >>> K = Intrinsics(fx=100.0, fy=100.0, cx=1.5, cy=1.5, width=4, height=4)
    >>> seg = np.arange(16).reshape(4, 4)
    >>> centre_labels(np.array([[0.0, 0.0, 1.0]]), seg, K, np.eye(4))  # pixel (1.5, 1.5) rounds to (2, 2)
    array([10])
    """
    p = _check_points(points_world)
    seg = np.asarray(segmentation)
    if seg.ndim != 2:
        raise InputError(f"segmentation must be (H, W), got {seg.shape}")
    out = np.full(len(p), -1, np.int64)
    if not len(p):
        return out
    vu = intrinsics.project(apply_transform(np.linalg.inv(T_world_camera), p))
    ok = np.all(np.isfinite(vu), axis=1)
    rc = np.zeros((len(p), 2), np.int64)
    rc[ok] = np.floor(vu[ok] + 0.5).astype(np.int64)
    H, W = seg.shape
    ok &= (rc[:, 0] >= 0) & (rc[:, 0] < H) & (rc[:, 1] >= 0) & (rc[:, 1] < W)
    out[ok] = seg[rc[ok, 0], rc[ok, 1]]
    return out


@dataclass(frozen=True)
class LabelledSurface:
    """The noise-free surface of a scene as labelled world points, for the footprint rule.

    Attributes
    ----------
    points_world : (P, 3) float64, metres, the valid pixels of ``depth_clean``
    labels : (P,) int64, their segmentation labels
    tree : cKDTree over ``points_world``
    """

    points_world: np.ndarray
    labels: np.ndarray
    tree: cKDTree


def labelled_surface(depth_clean: np.ndarray, segmentation: np.ndarray, intrinsics: Intrinsics,
                     T_world_camera: np.ndarray) -> LabelledSurface:
    """Build the :class:`LabelledSurface` of a scene (once per scene).

    Parameters
    ----------
    depth_clean : (H, W) float, metres, 0 = nothing rendered
    segmentation : (H, W) int
    intrinsics : Intrinsics of the (H, W) image
    T_world_camera : (4, 4) float
    """
    d = np.asarray(depth_clean)
    seg = np.asarray(segmentation)
    if d.ndim != 2 or d.shape != seg.shape:
        raise InputError(f"depth_clean and segmentation must be equal (H, W) images, got {d.shape} and {seg.shape}")
    valid = np.isfinite(d) & (d > 0)
    pts = apply_transform(T_world_camera, intrinsics.unproject(d)[valid])
    return LabelledSurface(pts, seg[valid].astype(np.int64), cKDTree(pts))


def footprint_labels(surface: LabelledSurface, points_world: np.ndarray, radius: float) -> np.ndarray:
    """The majority label of the surface points within ``radius`` of each point (the footprint rule).

    Parameters
    ----------
    surface : LabelledSurface
    points_world : (n, 3) float, metres, world frame (cup centres)
    radius : float, metres, > 0 (the cup radius)

    Returns
    -------
    (n,) int64: the most frequent label (ties: the smallest), -1 where no point lies within ``radius``.
    """
    p = _check_points(points_world)
    if not radius > 0:
        raise InputError(f"radius must be > 0, got {radius!r}")
    out = np.full(len(p), -1, np.int64)
    for i, idx in enumerate(surface.tree.query_ball_point(p, radius) if len(p) else []):
        if idx:
            labels, counts = np.unique(surface.labels[idx], return_counts=True)
            out[i] = labels[np.argmax(counts)]
    return out


def count_objects(labels: np.ndarray) -> tuple[int, int]:
    """``(true objects, cups on nothing)`` of the labels under the active cups of one grasp.

    Examples
    --------
    >>> count_objects([3, 3, 0, 5])
    (2, 1)
    """
    lab = np.asarray(labels, dtype=np.int64)
    return int(np.unique(lab[lab >= 1]).size), int(np.count_nonzero(lab <= 0))


def grasp_object_counts(grasp: Grasp, segmentation: np.ndarray, intrinsics: Intrinsics, T_world_camera: np.ndarray,
                        surface: LabelledSurface, cup_radius: float) -> dict:
    """The object-count record of one grasp, by both rules.

    Parameters
    ----------
    grasp : Grasp (world frame)
    segmentation : (H, W) int, the scene's true segmentation
    intrinsics : Intrinsics
    T_world_camera : (4, 4) float
    surface : LabelledSurface of the scene (:func:`labelled_surface`)
    cup_radius : float, metres

    Returns
    -------
    dict (JSON-ready): ``claimed`` (the grasp's ``n_objects``) and, for each rule ``r`` of :data:`RULES`,
    ``labels_r`` (list of int, per active cup in cup order), ``true_objects_r``, ``cups_on_nothing_r``
    and ``agree_r`` (``claimed == true_objects_r``).
    """
    centres = np.asarray(grasp.cup_centers, dtype=np.float64)[np.asarray(grasp.active_cups, bool)]
    labels = {"centre": centre_labels(centres, segmentation, intrinsics, T_world_camera),
              "footprint": footprint_labels(surface, centres, cup_radius)}
    out: dict = {"claimed": int(grasp.n_objects)}
    for rule in RULES:
        true, nothing = count_objects(labels[rule])
        out |= {f"labels_{rule}": [int(v) for v in labels[rule]], f"true_objects_{rule}": true,
                f"cups_on_nothing_{rule}": nothing, f"agree_{rule}": bool(int(grasp.n_objects) == true)}
    return out
