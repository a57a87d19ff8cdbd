"""The multi-cup stage of the planner (paper Algorithm 1 with Algorithms 2-5): gripper orientations from
the normal-to-orientation map, kernels, the 3D convolution, decoding of the cups to activate, the normal
check, the ranking and the exact checks, on one scene's voxel grid.

The fast paths of ``docs/algorithm.md`` ("Fast paths") live here: the kernel-voxel table that lets the
sparse backend skip cells, the normal prefilter of the kernel hits, and the expansion of the hits tier by
tier of their primary key until enough candidates passed.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from multicup.config import PlannerConfig
from multicup.geometry.voxels import occupied_ids, voxel_means
from multicup.gripper import GripperSpec
from multicup.planner.checks import CheckSettings, normal_table, voxel_mean_normals, voxel_normal_check
from multicup.planner.clustering import voxel_labels
from multicup.planner.convolution import ConvHits, dense_convolution, sparse_convolution
from multicup.planner.decode import (
    CandidateIndex,
    OrientationGroups,
    contact_voxels,
    expand_candidates,
    group_orientations,
    kernel_level,
    kernel_voxel_ok,
    materialize,
    normal_prefilter,
)
from multicup.planner.front_end import PlanScene
from multicup.planner.kernels import KernelSet, build_kernels
from multicup.planner.orientations import sample_orientations
from multicup.planner.ranking import (
    lattice_primary,
    lattice_scores,
    normal_alignment,
    normal_alignment_sums,
    primary_threshold,
    rank_order,
    score,
    top_candidates,
)
from multicup.planner.selection import MIN_SEP_VOXELS, pool_size, select_grasps
from multicup.planner.stages import PlanLog
from multicup.types import Grasp


@dataclass(frozen=True, eq=False)
class VoxelNormals:
    """What the voxel normal check (Eq. 3 on the contact voxels) reads.

    Attributes
    ----------
    normals : (P_occ, 3) float64, unit mean normal of the affordable points of each occupied voxel, world
    axes : (A, 3) float64, unit, the distinct gripper axes of the orientation groups
    axis_slot : (G,) int64, each orientation group's axis in ``axes``
    table : (P_occ + 1, A) bool, :func:`multicup.planner.checks.normal_table` of ``normals`` and ``axes``
    eps1_rad : float, radians
    """

    normals: np.ndarray
    axes: np.ndarray
    axis_slot: np.ndarray
    table: np.ndarray
    eps1_rad: float


def plan_multi(scene: PlanScene, config: PlannerConfig, gripper: GripperSpec, log: PlanLog) -> list[Grasp]:
    """Multi-cup grasps of ``gripper`` on ``scene``, in rank order, every one past the exact checks.

    Returns up to :func:`multicup.planner.selection.pool_size` grasps (none: the caller falls back to a
    single cup). Stage times and candidate counts go to ``log``: ``orientations``, ``unique_kernels``,
    ``orientation_groups``, ``kernel_hits``, ``kernel_hits_normal_ok``, ``clusters``, ``decoded``,
    ``decoded_raw``, ``normal_check``, ``ranked``, ``exact_checked``, ``exact_passed`` (as far as the
    stage got).
    """
    cfg, counts = config, log.counts
    points, normals, grid = scene.cloud.points, scene.cloud.normals, scene.grid
    cups = gripper.cups
    with log.stage("orientations"):
        sym = gripper.symmetry_order(cfg.angle_step_deg) if cfg.exploit_symmetry else 1
        samples = sample_orientations(normals, cfg.angle_step_deg, cfg.eps1_deg, cfg.top_normal_fraction, sym)
    counts["orientations"] = len(samples)
    if len(samples) == 0:
        return []
    with log.stage("kernels"):
        kernels = build_kernels(samples.rotations, cups, cfg.voxel_size_m, cfg.encoding)
    counts["unique_kernels"] = kernels.n_kernels
    eps1 = np.deg2rad(cfg.eps1_deg)
    n_vox = counts["occupied_voxels"]
    with log.stage("decode"):
        groups = group_orientations(samples, kernels)
    counts["orientation_groups"] = len(groups)
    with log.stage("normal_check"):
        point_vid = occupied_ids(grid, points)
        vn = _voxel_normals(point_vid, normals, n_vox, samples, groups, eps1)
        vnorm, axis_slot, table = vn.normals, vn.axis_slot, vn.table
    with log.stage("convolution"):
        voxel_ok = kernel_voxel_ok(kernels.n_kernels, groups, axis_slot, table)
        if cfg.backend == "dense":
            hits = dense_convolution(grid, kernels, device=cfg.device, max_chunk_cells=cfg.dense_chunk_cells)
        else:
            # the sparse backend skips cells whose first two cups sit on voxels that face none of the
            # kernel's axes (they would fail the normal check below anyway)
            hits = sparse_convolution(grid, kernels, voxel_ok)
    with log.stage("decode"):
        if hits.per == "orientation":  # dense: fold to one row per (kernel, cell)
            hits = kernel_level(hits, kernels, grid)
    counts["kernel_hits"] = len(hits)
    with log.stage("normal_check"):
        hits = replace(hits, contacts=contact_voxels(hits, kernels, grid))
        # drop the hits that no orientation group of their kernel accepts before expanding them; an
        # optimisation only (the check per candidate below decides), skipped where nearly every voxel
        # faces every kernel's axes (a scene of level tops), as it would then drop next to nothing
        if voxel_ok.mean() < 0.75:
            hits = hits.take(normal_prefilter(hits, hits.contacts, groups, axis_slot, table))
    counts["kernel_hits_normal_ok"] = len(hits)
    if len(hits) == 0:
        counts["normal_check"] = 0
        return []
    if not scene.objects.ready():  # rather than wait idle: the exact checks' surface (its k-d tree) now
        scene.surface.result()
    with log.stage("clustering_wait"):
        objects = scene.objects.result()
    with log.stage("ranking"):
        vlab = voxel_labels(objects.labels[scene.cloud.mask], point_vid, n_vox)
        vcent = voxel_means(point_vid, points, n_vox)
    counts["clusters"] = objects.n_objects
    if objects.n_objects == 0:  # e.g. instances that label no affordable pixel: nothing to lift
        return []
    with log.stage("decode"):
        hits = hits.sorted()
        contacts = hits.contacts
        prim_all = lattice_primary(contacts, vlab, prefer_more_cups=cfg.prefer_more_cups)
    index = _expand_by_tier(hits, prim_all, kernels, groups, vn, cfg, log)
    if len(index) == 0:
        return []
    scale = float(gripper.cup_distances.max())
    with log.stage("ranking"):
        # J is needed only for the candidates whose primary key can reach the top max_exact_checks
        cut = primary_threshold(prim_all[index.row], cfg.max_exact_checks)
        if cut is not None:
            index = index.take(prim_all[index.row] >= cut)
        prim_cand, J_cand = _candidate_keys(hits, index, vlab, vcent, objects, vn, scale, cfg)
        top = top_candidates(prim_cand, J_cand, cfg.max_exact_checks)
        cands = materialize(index.take(top), hits, contacts, samples, groups, grid, cups)
        align = None
        if cfg.rank_normal_alignment:
            align = normal_alignment(vnorm[np.maximum(cands.contact_voxels, 0)], cands.active, cands.rotations[:, :, 2], eps1)
        scores = score(vlab[np.maximum(cands.contact_voxels, 0)], cands.active, cands.cup_centers,
                       objects.centres, objects.axes, scale, J_align=align)
        order = rank_order(scores, prefer_more_cups=cfg.prefer_more_cups)
    counts["ranked"] = len(order)
    with log.stage("exact_check"):
        sel = select_grasps(cands, scores, order, scene.surface.result(), CheckSettings.from_config(cfg, gripper),
                            want=pool_size(cfg), min_separation_m=MIN_SEP_VOXELS * cfg.voxel_size_m)
    counts["exact_checked"] = sel.checked
    counts["exact_passed"] = sel.passed
    return sel.grasps



def _voxel_normals(point_vid: np.ndarray, normals: np.ndarray, n_vox: int, samples, groups: OrientationGroups,
                   eps1: float) -> VoxelNormals:
    """Each occupied voxel's mean normal, the orientation groups' distinct axes, and the table of which
    voxel faces which axis within ``eps1`` radians (the normal check of Algorithm 4)."""
    vnorm = voxel_mean_normals(point_vid, normals, n_vox)
    axis_ids, axis_slot = np.unique(groups.axis_index, return_inverse=True)
    axis_slot = axis_slot.reshape(-1)
    axis_dirs = np.zeros((len(axis_ids), 3))
    axis_dirs[axis_slot] = samples.rotations[groups.representative, :, 2]
    return VoxelNormals(vnorm, axis_dirs, axis_slot, normal_table(vnorm, axis_dirs, eps1), eps1)


def _candidate_keys(hits: ConvHits, index, vlab: np.ndarray, vcent: np.ndarray, objects, vn: VoxelNormals,
                    scale: float, cfg: PlannerConfig) -> tuple[np.ndarray, np.ndarray]:
    """The primary ranking key and ``J`` (with the normal alignment when ranked by it) of each expanded
    candidate, computed once per distinct hit row."""
    used = np.zeros(len(hits), bool)
    used[index.row] = True
    rows = np.flatnonzero(used)
    contacts = hits.contacts
    prim_rows = np.zeros(len(hits), np.int64)
    J_rows = np.zeros(len(hits))
    prim_rows[rows], J_rows[rows] = lattice_scores(
        contacts[rows], hits.active[rows], vlab, vcent, objects.centres, objects.axes, scale,
        prefer_more_cups=cfg.prefer_more_cups,
    )
    J_cand = J_rows[index.row]
    if cfg.rank_normal_alignment:
        act_rows = hits.active[rows]
        nsum = np.zeros((len(hits), 3))
        nsum[rows] = np.einsum("nk,nkc->nc", act_rows.astype(np.float64), vn.normals[np.maximum(contacts[rows], 0)])
        n_act = hits.active.sum(axis=1)
        J_cand = J_cand + normal_alignment_sums(nsum[index.row], n_act[index.row],
                                                vn.axes[vn.axis_slot[index.group]], vn.eps1_rad)
    return prim_rows[index.row], J_cand

def _expand_by_tier(hits: ConvHits, prim_all: np.ndarray, kernels: KernelSet, groups: OrientationGroups,
                    vn: VoxelNormals, cfg: PlannerConfig, log: PlanLog) -> CandidateIndex:
    """Expand the kernel hits into candidates (one per orientation group of the hit's kernel) and apply
    the voxel normal check (Eq. 3), tier by tier of their primary key (``prim_all`` (M,), maxObj then
    active cups), best first, until ``max_exact_checks`` candidates passed: the ranking takes its top
    ``max_exact_checks`` by primary key first, so candidates of lower tiers could never be ranked (same
    result, less work). Returns the passing candidates in the order of the full expansion and logs
    ``decoded``, ``decoded_raw`` and ``normal_check``.
    """
    contacts = hits.contacts
    parts = []
    n_ok = n_decoded = n_raw = 0
    for tier in np.unique(prim_all)[::-1]:
        tier_rows = np.flatnonzero(prim_all == tier)
        with log.stage("decode"):
            idx, raw = expand_candidates(hits.take(tier_rows), kernels, groups)
            idx = CandidateIndex(idx.group, tier_rows[idx.row])
        n_decoded += len(idx)
        n_raw += raw
        with log.stage("normal_check"):
            ok = voxel_normal_check(contacts[idx.row], vn.axis_slot[idx.group], vn.normals, vn.axes, vn.eps1_rad, vn.table)
        parts.append(idx.take(ok))
        n_ok += int(ok.sum())
        if n_ok >= cfg.max_exact_checks:
            break
    with log.stage("decode"):
        group = np.concatenate([p.group for p in parts])
        row = np.concatenate([p.row for p in parts])
        order = np.argsort(group * len(hits) + row, kind="stable")  # the order of the full expansion
        index = CandidateIndex(group[order], row[order])
    log.counts["decoded"] = n_decoded
    log.counts["decoded_raw"] = n_raw
    log.counts["normal_check"] = len(index)
    return index
