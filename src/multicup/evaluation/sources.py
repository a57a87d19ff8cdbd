"""Frames for the Table 1 evaluation, one loader per dataset format."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Callable

import numpy as np

from multicup.errors import InputError
from multicup.evaluation.table1 import SCENE_LAYOUT_WHEN_UNRECORDED, EvalFrame
from multicup.geometry.planes import dominant_plane
from multicup.geometry.transforms import apply_transform

log = logging.getLogger(__name__)


def suction_fcn_frames(path: str | Path, skipped: list[dict]) -> list[EvalFrame]:
    """Every frame in a Suction FCN folder that has an affordance (network output or labels).

    Frames whose depth is not metric (the demo's 8-bit ``*.ourdata.*``) are refused and listed in
    ``skipped`` with the reason.
    """
    from multicup.datasets import suction_fcn

    d = Path(path)
    if not d.is_dir():
        raise InputError(f"Suction FCN folder not found: {d}")
    frames = []
    for depth_file in sorted(d.glob("*.depth*.png")):
        stem = depth_file.name.split(".depth")[0]
        variant = depth_file.name[len(stem) + len(".depth"):-len(".png")]  # "" or ".ourdata"
        has_aff = (d / "label" / f"{stem}.png").exists() or any(
            (d / c).exists() for c in (f"{stem}-results.h5", "results.h5", "test-results.h5"))
        if "background" in stem or not has_aff:
            continue
        aff_file = None
        if variant:
            cand = d / f"results{variant.replace('.', '-')}.h5"
            aff_file = cand if cand.exists() else None
        try:
            fr = suction_fcn.load_frame(d, stem, affordance=aff_file, depth_file=depth_file)
        except InputError as exc:
            skipped.append({"frame": depth_file.name, "reason": str(exc)})
            continue
        obs = fr.observation
        region = obs.depth > 0
        aff = fr.affordance
        if fr.background_depth is not None:
            # the Suction FCN post-processing: only pixels that differ from the empty bin by > 2 cm
            both = (obs.depth > 0) & (fr.background_depth > 0)
            aff = np.where(~both | (np.abs(obs.depth - fr.background_depth) > 0.02), aff, 0.0).astype(np.float32)
        frames.append(EvalFrame(f"{stem}{variant}", obs, aff, fr.color if fr.color is not None else obs.depth, region,
                                note=f"Suction FCN: affordance from the {fr.affordance_source}"
                                + (", background-subtracted (> 2 cm)" if fr.background_depth is not None else "")))
    return frames


def suctionnet_frames(path: str | Path, skipped: list[dict], *, limit_per_scene: int | None = None,
                      cameras: tuple[str, ...] | None = None) -> list[EvalFrame]:
    """GraspNet/SuctionNet frames: flat frame folders or the dataset's nested layout
    (``scenes/scene_XXXX/<camera>/{depth,meta}/NNNN.*``, :func:`multicup.datasets.graspnet.find_frames`; at most
    ``limit_per_scene`` frames per scene and camera, only ``cameras`` when given). The affordance is the
    SuctionNet score map when present (``score.npz`` or ``suction_score.npz`` beside a flat frame,
    ``<camera>/score/NNNN.npz`` in the nested layout), otherwise our SuctionNet-style seal annotation on the
    objects (the table plane removed by RANSAC)."""
    from multicup.affordance.seal import seal_score_map
    from multicup.datasets import graspnet

    d = Path(path)
    if not d.is_dir():
        raise InputError(f"SuctionNet folder not found: {d}")
    frames = []
    for ref in graspnet.find_frames(d, cameras, limit_per_scene):
        try:
            fr = graspnet.load_frame(ref.folder, ref.index, score_map=ref.score_map)
        except InputError as exc:
            skipped.append({"frame": ref.name if ref.index else str(ref.folder), "reason": str(exc)})
            continue
        obs = fr.observation
        region = (obs.depth > 0) & (fr.workspace_mask if fr.workspace_mask is not None else True)
        if fr.score_map is not None:
            aff, note = fr.score_map, "SuctionNet: the dataset's score map"
        else:
            seal = seal_score_map(obs.depth, obs.intrinsics, region, cup_radius=0.01)
            cloud = apply_transform(obs.T_world_camera, obs.intrinsics.unproject(obs.depth))
            n, off = dominant_plane(cloud[region])
            height = np.abs(cloud @ n - off)
            objects = region & (height > 0.008)
            aff = np.where(objects, seal, 0.0).astype(np.float32)
            note = ("SuctionNet: no labels in the frame; annotated with our SuctionNet-style seal score "
                    "(72-point ring, plane-fit deformation) on points > 8 mm above the RANSAC table plane")
        frames.append(EvalFrame(ref.name, obs, aff, fr.color if fr.color is not None else obs.depth, region, note))
    return frames


def synthetic_frames(path: str | Path, affordance_fn: Callable, note: str, limit: int | None = None, *,
                     noise_free: bool = False, boundary_fn: Callable | None = None) -> list[EvalFrame]:
    """Scenes of our generator (``multicup scenes generate``) with an affordance from ``affordance_fn``
    ``(depth, intrinsics, T_world_camera) -> (H, W)``, restricted to the bin and its contents (the
    scene's segmentation >= 0; the ground around the bin is outside the workspace).

    Every frame carries the scene's segmentation, its noise-free depth (for the object counts of
    :mod:`multicup.evaluation.object_counts`) and its layout (the metadata's ``"layout"``, ``"drop"`` when
    absent). With ``noise_free`` (the paper's SG-U-Net++ condition) the observation is the noise-free
    ``depth_clean`` instead of the sensed ``depth``: the affordance, the plan and the metric cloud all
    come from it. ``boundary_fn`` ``(depth, intrinsics, T_world_camera) -> (H, W) or None`` gives the
    affordance source's object-boundary map (None: the source has none).
    """
    from multicup.datasets.synthetic import list_scenes, load_scene
    from multicup.geometry.camera import Intrinsics
    from multicup.types import Observation

    paths = list_scenes(path)[:limit] if limit else list_scenes(path)
    frames = []
    for p in paths:
        sc = load_scene(p)
        H, W = sc.depth.shape
        intr = Intrinsics.from_matrix(sc.intrinsics, W, H)
        obs = Observation(sc.depth_clean if noise_free else sc.depth, intr, sc.T_world_camera)
        # the workspace: the bin and what is in it (segmentation >= 0), not the ground around it, as a
        # cell's --mask would be (the real frames get the same from background subtraction / the table plane)
        workspace = sc.segmentation >= 0
        aff = np.where(workspace, affordance_fn(obs.depth, intr, obs.T_world_camera), 0.0).astype(np.float32)
        boundary = boundary_fn(obs.depth, intr, obs.T_world_camera) if boundary_fn is not None else None
        frames.append(EvalFrame(Path(p).stem, obs, aff, obs.depth, (obs.depth > 0) & workspace, note,
                                truth_depth=np.where(workspace, sc.depth_clean, 0.0).astype(np.float32),
                                segmentation=np.asarray(sc.segmentation), surface_depth=np.asarray(sc.depth_clean),
                                layout=str(sc.metadata.get("layout", SCENE_LAYOUT_WHEN_UNRECORDED)),
                                boundary=None if boundary is None else np.asarray(boundary, np.float32)))
    return frames
