"""Core value types: the observation, the object map, candidates, grasps (with their score terms and check
diagnostics) and the plan (frozen, shape-checked)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.geometry.rotations import quaternion_xyzw_of_rows
from multicup.geometry.surroundings import Surroundings
from multicup.geometry.transforms import default_T_world_camera, validate_transform
from multicup.images import validate_depth


@dataclass(frozen=True)
class Observation:
    """A depth image with its camera.

    Attributes
    ----------
    depth : (H, W) float32, metres, 0 = invalid (NaN is accepted and turned into 0)
    intrinsics : Intrinsics, for an image of (H, W)
    T_world_camera : (4, 4) float64
        Maps camera-frame points into the world frame; default: the camera turned 180 deg about x.
    """

    depth: np.ndarray
    intrinsics: Intrinsics
    T_world_camera: np.ndarray = field(default_factory=default_T_world_camera)

    def __post_init__(self) -> None:
        d = validate_depth(self.depth)
        if d.shape != self.intrinsics.shape:
            raise InputError(f"depth is {d.shape} but the intrinsics are for {self.intrinsics.shape}")
        object.__setattr__(self, "depth", d)
        object.__setattr__(self, "T_world_camera", validate_transform(self.T_world_camera, "T_world_camera"))

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)``."""
        return self.intrinsics.shape


#: Where an :class:`ObjectMap` came from: the planner's clustering or the user's instance labels.
ObjectSource = Literal["clustering", "instances"]


@dataclass(frozen=True, eq=False)
class ObjectMap:
    """Which object each affordable pixel lies on: the paper's ``M_label`` with its per-object statistics
    (``M_dist`` from the centres, ``M_orient`` the axes). Made by the planner
    (:mod:`multicup.planner.object_map`); read by the ranking (Eq. 9-11), ``plan.json`` and the plot.

    Attributes
    ----------
    labels : (H, W) int32, object index ``0 .. L-1`` of each affordable pixel, -1 = no object (not
        affordable, or an affordable pixel that no region / instance claims)
    centres : (L, 3) float64, metres, world frame, mean affordable point of each object
    axes : (L, 3) float64, unit, world frame, long axis of each object's affordable points in the
        plane perpendicular to their mean normal (``M_orient``)
    sizes : (L,) int64, affordable pixels per object
    source : "clustering" (regions of affordable pixels cut at depth jumps, creases and, when given,
        the boundary map) or "instances" (the user's instance label image)
    instance_ids : (L,) int64, the user's label of each object (source "instances"), or None
    """

    labels: np.ndarray
    centres: np.ndarray
    axes: np.ndarray
    sizes: np.ndarray
    source: ObjectSource = "clustering"
    instance_ids: np.ndarray | None = None

    def __post_init__(self) -> None:
        L = self.centres.shape[0]
        if self.labels.ndim != 2 or self.labels.dtype != np.int32:
            raise ValueError(f"ObjectMap.labels must be (H, W) int32, got {self.labels.dtype} {self.labels.shape}")
        if self.centres.shape != (L, 3) or self.axes.shape != (L, 3) or self.sizes.shape != (L,):
            raise ValueError(f"ObjectMap: centres {self.centres.shape}, axes {self.axes.shape} and sizes "
                             f"{self.sizes.shape} must be (L, 3), (L, 3), (L,)")
        if self.instance_ids is not None and self.instance_ids.shape != (L,):
            raise ValueError(f"ObjectMap.instance_ids must be ({L},), got {self.instance_ids.shape}")
        if self.source not in ("clustering", "instances"):
            raise ValueError(f"ObjectMap.source must be 'clustering' or 'instances', got {self.source!r}")

    @property
    def n_objects(self) -> int:
        """``L``, the number of objects."""
        return int(self.centres.shape[0])

    #: The former ``Clusters`` names: ``label_map`` (the paper's ``M_label``) and ``n_clusters``.
    @property
    def label_map(self) -> np.ndarray:
        """``labels`` under the paper's name ``M_label``."""
        return self.labels

    @property
    def n_clusters(self) -> int:
        """``n_objects`` (the former ``Clusters`` name)."""
        return self.n_objects

    def distance_map(self, cloud_world: np.ndarray) -> np.ndarray:
        """``M_dist``: (H, W) float64 metres from each labelled point to its object centre (NaN elsewhere).

        Parameters
        ----------
        cloud_world : (H, W, 3) float, metres, world frame
        """
        out = np.full(self.labels.shape, np.nan)
        m = self.labels >= 0
        out[m] = np.linalg.norm(cloud_world[m] - self.centres[self.labels[m]], axis=1)
        return out

    def summary(self) -> dict:
        """The ``objects`` entry of ``plan.json``: ``source``, ``count`` and, for instances, ``instance_ids``
        (the user's label of each object index that ``contact_labels`` refer to)."""
        out: dict = {"source": self.source, "count": self.n_objects}
        if self.instance_ids is not None:
            out["instance_ids"] = [int(x) for x in self.instance_ids]
        return out


@dataclass(frozen=True)
class Candidates:
    """Multi-cup grasp candidates as a struct of arrays (world frame, metres).

    Attributes
    ----------
    positions : (N, 3) float64, TCP positions ``P``
    rotations : (N, 3, 3) float64, orientations ``O`` (last column = gripper axis ``n_g``)
    cup_centers : (N, K, 3) float64, cup centres ``C``
    active : (N, K) bool, activation ``A``
    contact_voxels : (N, K) int64, id of the occupied voxel each active cup touches (-1 if inactive)
    group : (N,) int64, orientation group (gripper-axis bin x integer kernel) of each candidate
    """

    positions: np.ndarray
    rotations: np.ndarray
    cup_centers: np.ndarray
    active: np.ndarray
    contact_voxels: np.ndarray
    group: np.ndarray

    def __len__(self) -> int:
        return int(self.positions.shape[0])

    def take(self, idx: np.ndarray) -> "Candidates":
        """The candidates at ``idx`` (an index or boolean array)."""
        return Candidates(
            self.positions[idx], self.rotations[idx], self.cup_centers[idx], self.active[idx],
            self.contact_voxels[idx], self.group[idx],
        )


@dataclass(frozen=True)
class ScoreTerms:
    """The terms of ``J`` of a multi-cup grasp (:mod:`multicup.planner.ranking`); dimensionless, higher
    is better, ``J = J_dist + J_var + J_orient (+ J_align)``.

    Attributes
    ----------
    J_dist, J_var, J_orient : float
    J_align : float or None, the contact-normal alignment term (None where ``rank_normal_alignment`` is
        off, as in paper mode)
    """

    J_dist: float
    J_var: float
    J_orient: float
    J_align: float | None = None

    def to_dict(self) -> dict[str, float]:
        """``J_dist``, ``J_var``, ``J_orient`` and, when set, ``J_align``, in that order."""
        out = {"J_dist": float(self.J_dist), "J_var": float(self.J_var), "J_orient": float(self.J_orient)}
        if self.J_align is not None:
            out["J_align"] = float(self.J_align)
        return out


@dataclass(frozen=True)
class SingleCupTerms:
    """What a single-cup grasp was chosen by (:mod:`multicup.planner.single_cup`).

    Attributes
    ----------
    affordance : float in [0, 1], the affordance of the grasped pixel (the grasp's ``score``)
    motion_m : float, metres, distance of the grasp's TCP from the gripper's current TCP
    """

    affordance: float
    motion_m: float

    def to_dict(self) -> dict[str, float]:
        """``affordance``, ``motion_m``."""
        return {"affordance": float(self.affordance), "motion_m": float(self.motion_m)}


@dataclass(frozen=True)
class CheckDiagnostics:
    """How close a returned grasp came to the limits of the exact checks, over its active cups.

    Attributes
    ----------
    max_normal_error_deg : float, degrees, largest angle between a contact normal and the gripper axis
        (Eq. 3 allows ``eps1``)
    max_distance_error_m : float, metres, largest ``|d_cp - d_c0|`` (Eq. 4 allows ``eps2``)
    """

    max_normal_error_deg: float
    max_distance_error_m: float

    def to_dict(self) -> dict[str, float]:
        """``max_normal_error_deg``, ``max_distance_error_m``."""
        return {"max_normal_error_deg": float(self.max_normal_error_deg),
                "max_distance_error_m": float(self.max_distance_error_m)}


@dataclass(frozen=True)
class SealReport:
    """The per-cup seal check of a grasp (:mod:`multicup.planner.seal`, :mod:`multicup.planner.expected`).

    Attributes
    ----------
    scores : tuple of K float in [0, 1], the seal score of each cup the planner had active (NaN for the
        cups it never activated)
    reasons : tuple of K str, one of :data:`multicup.planner.seal.SEAL_REASONS` per checked cup,
        ``disabled`` for the others
    probabilities : tuple of K float, calibrated probability that each cup seals (0 for a cup that
        failed the check or was never active)
    expected_objects : float, ``E``, the expected number of objects held (over the cups left active)
    p_any : float, the probability that at least one cup left active seals
    switched_off : tuple of int, the cups the check switched off (indices into the gripper's cups)
    """

    scores: tuple[float, ...]
    reasons: tuple[str, ...]
    probabilities: tuple[float, ...]
    expected_objects: float
    p_any: float
    switched_off: tuple[int, ...] = ()

    def to_dict(self) -> dict:
        """The ``seal`` object of ``plan.json`` (NaN scores as null)."""
        return {"scores": [None if x != x else float(x) for x in self.scores], "reasons": list(self.reasons),
                "probabilities": [float(x) for x in self.probabilities],
                "expected_objects": float(self.expected_objects), "p_any": float(self.p_any),
                "switched_off": [int(x) for x in self.switched_off]}


@dataclass(frozen=True)
class Grasp:
    """One planned grasp (world frame, metres).

    Attributes
    ----------
    mode : "multi" | "single"
    position : (3,) float64, TCP
    rotation : (3, 3) float64
    cup_centers : (K, 3) float64
    active_cups : (K,) bool
    n_objects : int, distinct contact labels of the active cups
    contact_labels : tuple of int, object index (:class:`ObjectMap`) under each active cup (in cup order)
    score : float, ``J`` of a multi-cup grasp, the affordance of a single-cup one (higher is better)
    terms : ScoreTerms (multi-cup), SingleCupTerms (single-cup) or None (a grasp made by hand)
    diagnostics : CheckDiagnostics or None, the exact checks' errors of the returned pose (None for an
        unrefined single-cup grasp, which the exact checks do not see)
    refined : bool, the pose is the sub-voxel refinement's (:mod:`multicup.planner.refine`)
    seal : SealReport or None, the per-cup seal check (None where it did not run, e.g. paper mode)
    yaw_turn_deg : float or None, degrees the gripper was turned about its axis to bring the wrist's yaw
        into ``GripperSpec.yaw_range_deg`` (:mod:`multicup.planner.wrist`); None without a range
    yaw_in_range : bool or None, the yaw lies in that range (False: no equivalent pose does); None without one

    ``dataclasses.replace(grasp, position=..., rotation=..., cup_centers=...)`` moves a grasp and keeps
    its scores.
    """

    mode: str
    position: np.ndarray
    rotation: np.ndarray
    cup_centers: np.ndarray
    active_cups: np.ndarray
    n_objects: int
    contact_labels: tuple[int, ...]
    score: float
    terms: ScoreTerms | SingleCupTerms | None = None
    diagnostics: CheckDiagnostics | None = None
    refined: bool = False
    seal: SealReport | None = None
    yaw_turn_deg: float | None = None
    yaw_in_range: bool | None = None

    def __post_init__(self) -> None:
        if self.terms is not None and not isinstance(self.terms, (ScoreTerms, SingleCupTerms)):
            raise TypeError(f"Grasp.terms must be ScoreTerms, SingleCupTerms or None, got {type(self.terms).__name__} "
                            "(the former scores dict is now terms, diagnostics and refined)")

    @property
    def axis(self) -> np.ndarray:
        """(3,) gripper axis ``n_g`` (the approach is along ``-n_g``)."""
        return self.rotation[:, 2]

    def scores_dict(self) -> dict[str, float]:
        """The ``scores`` object of ``plan.json``: the terms (``J_dist``, ``J_var``, ``J_orient`` and, when
        set, ``J_align``; or ``affordance``, ``motion_m``), then the diagnostics (``max_normal_error_deg``,
        ``max_distance_error_m``) where there are any, then ``"refined": 1.0`` for a refined grasp (the
        key is absent otherwise). All values float."""
        out = self.terms.to_dict() if self.terms is not None else {}
        if self.diagnostics is not None:
            out.update(self.diagnostics.to_dict())
        if self.refined:
            out["refined"] = 1.0
        return out

    def to_dict(self) -> dict:
        """JSON-ready dict (SI units, lists); ``scores`` as :meth:`scores_dict`."""
        f64 = np.float64
        R = np.asarray(self.rotation, f64).tolist()  # (tolist: the same Python floats as float(x), faster)
        active = np.asarray(self.active_cups, bool).tolist()
        return {
            "mode": self.mode,
            "position": np.asarray(self.position, f64).tolist(),
            "rotation": R,
            "quaternion_xyzw": quaternion_xyzw_of_rows(R),
            "axis": [R[0][2], R[1][2], R[2][2]],
            "cup_centers": np.asarray(self.cup_centers, f64).tolist(),
            "active_cups": active,
            "n_active": sum(active),
            "n_objects": int(self.n_objects),
            "contact_labels": [int(x) for x in self.contact_labels],
            "score": float(self.score),
            "scores": self.scores_dict(),
        } | ({"seal": self.seal.to_dict()} if self.seal is not None else {})


@dataclass(frozen=True)
class Plan:
    """The planner's answer.

    Attributes
    ----------
    mode : "multi" | "single" | "none"
        ``none`` when no pixel is affordable (not an error).
    best : Grasp or None
    alternatives : list of Grasp, ranked, the next goals a motion planner would try
    counts : dict of int, candidates left after each stage
    timing_ms : dict of float, milliseconds per stage and ``total`` (the whole :func:`multicup.plan` call)
    gripper : str
    T_world_camera : (4, 4) float64
    frame : str, the frame positions are given in ("world")
    objects : ObjectMap or None, the object map the multi-cup grasps were ranked with (None when none
        was made: no affordable pixel, or ``single_cup_only``); ``contact_labels`` index its objects
    surroundings : Surroundings or None, the support and container the planner detected
        (``PlannerConfig.auto_workspace``; :mod:`multicup.geometry.surroundings`), ``keep`` at the input's
        resolution; None where detection did not run
    warnings : tuple of str, what is not an error but explains a plan (e.g. a workspace box, ROI or
        instance map that leaves no affordable pixel); empty for most plans
    """

    mode: str
    best: Grasp | None
    alternatives: list[Grasp]
    counts: dict
    timing_ms: dict
    gripper: str
    T_world_camera: np.ndarray
    frame: str = "world"
    objects: ObjectMap | None = None
    surroundings: Surroundings | None = None
    warnings: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        """The ``plan.json`` layout (``warnings`` only when there are some)."""
        out = {
            "mode": self.mode,
            "frame": self.frame,
            "T_world_camera": [[float(x) for x in row] for row in self.T_world_camera],
            "gripper": self.gripper,
            "best": self.best.to_dict() if self.best is not None else None,
            "alternatives": [g.to_dict() for g in self.alternatives],
            "counts": {k: int(v) for k, v in self.counts.items()},
            "timing_ms": {k: float(v) for k, v in self.timing_ms.items()},
            "surroundings": (self.surroundings.summary(self.T_world_camera)
                             if self.surroundings is not None else None),
        }
        if self.warnings:
            out["warnings"] = list(self.warnings)
        out["objects"] = self.objects.summary() if self.objects is not None else None
        return out
