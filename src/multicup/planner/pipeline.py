"""The whole planner (paper Algorithm 1): affordance + depth -> best grasp and ranked alternatives."""

from __future__ import annotations

import logging
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

from multicup.config import PlannerConfig
from multicup.images import validate_affordance
from multicup.geometry.normals import normals_from_depth, smooth_depth
from multicup.geometry.transforms import apply_rotation, apply_transform
from multicup.geometry.voxels import voxelize
from multicup.gripper import GripperSpec
from multicup.planner.checks import SceneSurface, exact_checks, normal_table, voxel_mean_normals, voxel_normal_check
from multicup.geometry.voxels import occupied_ids, voxel_means
from multicup.planner.clustering import CLUSTER_MARGIN_PX, cluster_affordable, mask_region, voxel_labels
from multicup.planner.convolution import dense_convolution, sparse_convolution
from multicup.planner.decode import (
    CandidateIndex, contact_voxels, expand_candidates, kernel_voxel_ok, group_orientations, kernel_level, materialize, normal_prefilter,
)
from multicup.planner.kernels import build_kernels
from multicup.planner.orientations import sample_orientations
from multicup.planner.refine import refine_grasps
from multicup.planner.ranking import (
    lattice_primary, lattice_scores, normal_alignment, normal_alignment_sums, primary_key, primary_threshold, rank_order,
    score, top_candidates,
)
from multicup.planner.single_cup import plan_single_cup
from multicup.geometry.camera import Intrinsics
from multicup.types import Grasp, Observation, Plan

log = logging.getLogger(__name__)

#: Ranked candidates checked exactly per batch.
_CHECK_BATCH = 256
#: Alternatives kept per set of contact labels, and their minimum TCP separation (in voxels).
_PER_KEY = 3
#: With refinement on, candidates collected per returned grasp before the final re-ranking.
_POOL = 3
_MIN_SEP_VOXELS = 2.0


class _Timer:
    def __init__(self) -> None:
        self.ms: dict[str, float] = {}
        self._t0 = time.perf_counter()

    @contextmanager
    def stage(self, name: str):
        t = time.perf_counter()
        try:
            yield
        finally:
            self.ms[name] = self.ms.get(name, 0.0) + (time.perf_counter() - t) * 1e3

    def total(self) -> dict[str, float]:
        out = dict(self.ms)
        out["total"] = (time.perf_counter() - self._t0) * 1e3
        return out


@dataclass(frozen=True)
class AffordableCloud:
    """The planner's front end (Algorithm 1, lines 1-2): the scene's normals and the affordable points.

    Normals and the smoothed depth are computed only in ``region``, the bounding box of the affordable
    pixels grown by a margin that covers everything the planner reads (the clustering's margin plus the
    reach of the smoothing window and the normal's differences), so inside it they equal the
    whole-image computation. The organised cloud is built on first use (the planner itself reads the
    scene at some pixels only, see :class:`multicup.planner.checks.SceneSurface`).

    Attributes
    ----------
    depth : (H, W) float64, metres, 0 or NaN = invalid
    intrinsics : Intrinsics
    T_world_camera : (4, 4) float64
    region : (r0, r1, c0, c1) or None (no affordable pixel)
    normals_cam : (H, W, 3) float32, unit, camera frame, NaN = invalid or outside ``region``
    mask : (H, W) bool, affordable pixels with a valid point and normal
    depth_smoothed : (H, W) float32, metres, the box-filtered depth the normals come from (NaN invalid
        or outside ``region``)
    points, normals : (P, 3) float64, world frame, the affordable points and their normals
    """

    depth: np.ndarray
    intrinsics: Intrinsics
    T_world_camera: np.ndarray
    region: tuple[int, int, int, int] | None
    normals_cam: np.ndarray
    mask: np.ndarray
    depth_smoothed: np.ndarray
    points: np.ndarray
    normals: np.ndarray

    @cached_property
    def cloud_cam(self) -> np.ndarray:
        """(H, W, 3) float64, metres, camera frame, NaN = invalid (computed on first use)."""
        return self.intrinsics.unproject(self.depth)

    @cached_property
    def cloud_world(self) -> np.ndarray:
        """(H, W, 3) float64, metres, world frame, NaN = invalid (computed on first use)."""
        return apply_transform(self.T_world_camera, self.cloud_cam)

    @cached_property
    def normals_world(self) -> np.ndarray:
        """(H, W, 3) float64, unit, world frame, NaN = invalid or outside ``region`` (on first use)."""
        return apply_rotation(self.T_world_camera, self.normals_cam)


def affordable_cloud(observation: Observation, affordance: np.ndarray, cfg: PlannerConfig) -> AffordableCloud:
    """Estimate image-space normals around the affordable pixels and select those with valid normals."""
    T = np.asarray(observation.T_world_camera, np.float64)
    depth = np.asarray(observation.depth, np.float64)
    K = observation.intrinsics
    H, W = depth.shape
    # normals are needed wherever the clustering looks (its margin around the affordable pixels), and
    # they are exact there when the box also holds the smoothing window and the difference step
    reach = cfg.normal_window_px // 2 + cfg.normal_step_px + 1
    region = mask_region((affordance > cfg.affordance_threshold) & (depth > 0), CLUSTER_MARGIN_PX + reach)
    depth_s = np.full((H, W), np.nan, np.float32)
    normals_cam = np.full((H, W, 3), np.nan, np.float32)
    mask = np.zeros((H, W), bool)
    if region is not None:
        r0, r1, c0, c1 = region
        crop = (slice(r0, r1), slice(c0, c1))
        K_crop = Intrinsics(K.fx, K.fy, K.cx - c0, K.cy - r0, c1 - c0, r1 - r0)
        depth_s[crop] = smooth_depth(depth[crop], cfg.normal_window_px)
        normals_cam[crop] = normals_from_depth(depth[crop], K_crop, cfg.normal_step_px, cfg.normal_window_px, depth_s[crop])
        mask[crop] = (depth[crop] > 0) & np.isfinite(normals_cam[crop][..., 0]) & (affordance[crop] > cfg.affordance_threshold)
    vv, uu = np.nonzero(mask)
    surface_pts = K.unproject_pixels(depth, vv, uu)
    return AffordableCloud(depth, K, T, region, normals_cam, mask, depth_s,
                           apply_transform(T, surface_pts), apply_rotation(T, normals_cam[vv, uu]))


def default_current_pose(observation: Observation) -> np.ndarray:
    """The gripper's pose before the grasp when none is given: at the camera, axis straight up (+z).

    The paper's camera sits in the centre of the gripper at the robot's home position.
    """
    T = np.eye(4)
    T[:3, 3] = observation.T_world_camera[:3, 3]
    return T


def plan(
    observation: Observation,
    affordance: np.ndarray,
    gripper: GripperSpec,
    config: PlannerConfig | None = None,
    T_world_tcp_current: np.ndarray | None = None,
) -> Plan:
    """Plan a multi-cup grasp (single-cup fallback) on one depth image.

    Parameters
    ----------
    observation : Observation (depth in metres, intrinsics, T_world_camera)
    affordance : (H, W) float in [0, 1], single-cup affordance at the depth's resolution
    gripper : GripperSpec
    config : PlannerConfig, defaults to the paper's values
    T_world_tcp_current : (4, 4) float, optional; the gripper's pose before the grasp
        (default: at the camera, axis up), used to choose the cup of a single-cup grasp

    Returns
    -------
    Plan with mode "multi", "single" or "none"

    Examples
    --------
    >>> import multicup
    >>> from multicup.datasets.procedural import two_boxes_scene
    >>> scene = two_boxes_scene()
    >>> p = multicup.plan(scene.observation, scene.affordance, multicup.load_gripper("two-cup"))
    >>> p.mode, p.best.n_objects
    ('multi', 2)
    """
    cfg = config or PlannerConfig()
    aff = validate_affordance(affordance, observation.shape)
    T = observation.T_world_camera
    timer = _Timer()
    counts: dict[str, int] = {}
    cups = gripper.cups
    K = gripper.n_cups
    current = default_current_pose(observation) if T_world_tcp_current is None else np.asarray(T_world_tcp_current, float)

    with timer.stage("point_cloud"):
        front = affordable_cloud(observation, aff, cfg)
        mask, depth_s = front.mask, front.depth_smoothed
        points, normals = front.points, front.normals
    counts["affordable_points"] = int(mask.sum())

    want = 1 + cfg.max_alternatives

    def finish(mode: str, grasps: list[Grasp]) -> Plan:
        if cfg.refine and grasps:
            with timer.stage("refine"):
                refined = refine_grasps(grasps, surface, cups, gripper.cup_radius_m, np.deg2rad(cfg.eps1_deg), cfg.eps2_m,
                                        cfg.disabled_cup_check, cfg.collision_tolerance_m,
                                        search_m=cfg.refine_search_m, search_steps=cfg.refine_search_steps,
                                        search_yaw_deg=cfg.refine_search_yaw_deg)
                counts["refined"] = sum(int(r) for _, r, _ in refined[:want])
                if mode == "multi":
                    grasps = _rerank_by_footprint(refined, cfg)
                else:
                    grasps = [g for g, _, _ in refined]
        grasps = grasps[:want]
        counts["returned"] = len(grasps)
        best = grasps[0] if grasps else None
        return Plan(mode if best else "none", best, grasps[1:], counts, timer.total(), gripper.name, T.copy())

    if counts["affordable_points"] == 0:
        return finish("none", [])

    with ExitStack() as stack:
        # Jobs that only need the front end run on a second thread while the main thread convolves.
        pool = stack.enter_context(ThreadPoolExecutor(1)) if cfg.workers > 1 else None
        multi = not cfg.single_cup_only
        clusters_job = _Job(pool, timer, "clustering", _clusters, mask, depth_s, front.normals_cam, observation) if multi else None
        tree_job = _Job(pool, timer, "kd_tree", cKDTree, points)
        with timer.stage("voxel_grid"):
            grid = voxelize(points, cfg.voxel_size_m, cfg.voxel_point_threshold)
        counts["occupied_voxels"] = int(grid.occupancy.sum())
        surface_job = _Lazy(lambda: SceneSurface(points, normals, tree_job.result(), front.depth,
                                                 observation.intrinsics, np.asarray(T, np.float64)))
        grasps: list[Grasp] = []
        if counts["occupied_voxels"] >= 2 and multi:
            grasps = _plan_multi(cfg, gripper, grid, points, normals, clusters_job, surface_job, timer, counts, mask)
        surface = surface_job.result()
    if grasps:
        return finish("multi", grasps)
    with timer.stage("single_cup"):
        single = plan_single_cup(
            aff, mask, front.cloud_world, front.normals_world, cups, gripper.cup_radius_m,
            surface if cfg.disabled_cup_check else None, current, max_grasps=1 + cfg.max_alternatives,
            collision_tolerance=cfg.collision_tolerance_m,
        )
    return finish("single", single)


class _Job:
    """A function run on ``pool`` (or at once without one); its run time is recorded under ``stage``."""

    def __init__(self, pool, timer: _Timer, stage: str, fn, *args) -> None:
        def run():
            t = time.perf_counter()
            try:
                return fn(*args)
            finally:
                timer.ms[stage] = timer.ms.get(stage, 0.0) + (time.perf_counter() - t) * 1e3

        self._future = pool.submit(run) if pool is not None else None
        self._value = run() if pool is None else None

    def result(self):
        return self._future.result() if self._future is not None else self._value


class _Lazy:
    """A value built on first use."""

    def __init__(self, fn) -> None:
        self._fn, self._done, self._value = fn, False, None

    def result(self):
        if not self._done:
            self._value, self._done = self._fn(), True
        return self._value


def _clusters(mask: np.ndarray, depth_s: np.ndarray, normals_cam: np.ndarray, observation: Observation):
    """Regions of affordable pixels (the paper's clustering), cut at jumps of the smoothed surface so that
    sensor noise does not read as depth jumps; the cloud is built only where the clustering looks."""
    region = mask_region(mask)
    cloud_s = observation.intrinsics.unproject(np.nan_to_num(depth_s), region)
    return cluster_affordable(mask, cloud_s, normals_cam, T_world_frame=observation.T_world_camera)


def _plan_multi(cfg, gripper, grid, points, normals, clusters_job, surface_job, timer, counts, mask) -> list[Grasp]:
    cups = gripper.cups
    with timer.stage("orientations"):
        sym = gripper.symmetry_order(cfg.angle_step_deg) if cfg.exploit_symmetry else 1
        samples = sample_orientations(normals, cfg.angle_step_deg, cfg.eps1_deg, cfg.top_normal_fraction, sym)
    counts["orientations"] = len(samples)
    if len(samples) == 0:
        return []
    with timer.stage("kernels"):
        kernels = build_kernels(samples.rotations, cups, cfg.voxel_size_m, cfg.encoding)
    counts["unique_kernels"] = kernels.n_kernels
    eps1 = np.deg2rad(cfg.eps1_deg)
    n_vox = counts["occupied_voxels"]
    with timer.stage("decode"):
        groups = group_orientations(samples, kernels)
    counts["orientation_groups"] = len(groups)
    with timer.stage("normal_check"):
        point_vid = occupied_ids(grid, points)
        vnorm = voxel_mean_normals(point_vid, normals, n_vox)
        axis_ids, axis_slot = np.unique(groups.axis_index, return_inverse=True)
        axis_slot = axis_slot.reshape(-1)
        axis_dirs = np.zeros((len(axis_ids), 3))
        axis_dirs[axis_slot] = samples.rotations[groups.representative, :, 2]
        table = normal_table(vnorm, axis_dirs, eps1)
    with timer.stage("convolution"):
        voxel_ok = kernel_voxel_ok(kernels.n_kernels, groups, axis_slot, table)
        if cfg.backend == "dense":
            hits = dense_convolution(grid, kernels, device=cfg.device, max_chunk_cells=cfg.dense_chunk_cells)
        else:
            # the sparse backend skips cells whose first two cups sit on voxels that face none of the
            # kernel's axes (they would fail the normal check below anyway)
            hits = sparse_convolution(grid, kernels, voxel_ok)
    with timer.stage("decode"):
        if hits.per == "orientation":  # dense: fold to one row per (kernel, cell)
            hits = kernel_level(hits, kernels, grid)
    counts["kernel_hits"] = len(hits)
    with timer.stage("normal_check"):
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
    with timer.stage("clustering_wait"):
        clusters = clusters_job.result()
    with timer.stage("ranking"):
        vlab = voxel_labels(clusters.label_map[mask], point_vid, n_vox)
        vcent = voxel_means(point_vid, points, n_vox)
    counts["clusters"] = clusters.n_clusters
    with timer.stage("decode"):
        hits = hits.sorted()
        contacts = hits.contacts
        prim_all = lattice_primary(contacts, vlab, cfg.prefer_more_cups)
    # Expand and check the hits tier by tier of their primary key (maxObj, then active cups), best
    # first, until max_exact_checks candidates passed: the ranking takes its top max_exact_checks by
    # primary key first, so candidates of lower tiers could never be ranked (same result, less work).
    parts = []
    n_ok = n_decoded = n_raw = 0
    for tier in np.unique(prim_all)[::-1]:
        tier_rows = np.flatnonzero(prim_all == tier)
        with timer.stage("decode"):
            idx, raw = expand_candidates(hits.take(tier_rows), kernels, groups)
            idx = CandidateIndex(idx.group, tier_rows[idx.row])
        n_decoded += len(idx)
        n_raw += raw
        with timer.stage("normal_check"):
            ok = voxel_normal_check(contacts[idx.row], axis_slot[idx.group], vnorm, axis_dirs, eps1, table)
        parts.append(idx.take(ok))
        n_ok += int(ok.sum())
        if n_ok >= cfg.max_exact_checks:
            break
    with timer.stage("decode"):
        group = np.concatenate([p.group for p in parts])
        row = np.concatenate([p.row for p in parts])
        order = np.argsort(group * len(hits) + row, kind="stable")  # the order of the full expansion
        index = CandidateIndex(group[order], row[order])
    counts["decoded"] = n_decoded
    counts["decoded_raw"] = n_raw
    counts["normal_check"] = len(index)
    if len(index) == 0:
        return []
    scale = float(gripper.cup_distances.max())
    with timer.stage("ranking"):
        # J is needed only for the candidates whose primary key can reach the top max_exact_checks
        cut = primary_threshold(prim_all[index.row], cfg.max_exact_checks)
        if cut is not None:
            index = index.take(prim_all[index.row] >= cut)
        used = np.zeros(len(hits), bool)
        used[index.row] = True
        rows = np.flatnonzero(used)
        prim_rows = np.zeros(len(hits), np.int64)
        J_rows = np.zeros(len(hits))
        prim_rows[rows], J_rows[rows] = lattice_scores(
            contacts[rows], hits.active[rows], vlab, vcent, clusters.centres, clusters.axes, scale, cfg.prefer_more_cups
        )
        J_cand = J_rows[index.row]
        if cfg.rank_normal_alignment:
            act_rows = hits.active[rows]
            nsum = np.zeros((len(hits), 3))
            nsum[rows] = np.einsum("nk,nkc->nc", act_rows.astype(np.float64), vnorm[np.maximum(contacts[rows], 0)])
            n_act = hits.active.sum(axis=1)
            J_cand = J_cand + normal_alignment_sums(nsum[index.row], n_act[index.row], axis_dirs[axis_slot[index.group]], eps1)
        top = top_candidates(prim_rows[index.row], J_cand, cfg.max_exact_checks)
        cands = materialize(index.take(top), hits, contacts, samples, groups, grid, cups)
        align = None
        if cfg.rank_normal_alignment:
            align = normal_alignment(vnorm[np.maximum(cands.contact_voxels, 0)], cands.active, cands.rotations[:, :, 2], eps1)
        scores = score(vlab[np.maximum(cands.contact_voxels, 0)], cands.active, cands.cup_centers,
                       clusters.centres, clusters.axes, scale, align)
        order = rank_order(scores, cfg.prefer_more_cups)
    counts["ranked"] = len(order)
    with timer.stage("exact_check"):
        grasps = _validate_in_rank_order(cfg, gripper, cands, scores, order, surface_job.result(), counts)
    return grasps


def _rerank_by_footprint(refined: list, cfg: PlannerConfig) -> list[Grasp]:
    """Re-rank the refined pool (beyond the paper): ``maxObj`` (then active cups) first as before, then
    grasps whose refinement passed before those kept unrefined, then ``J`` with the lattice alignment term
    replaced by the footprint-plane alignment of the final pose.

    The quality gate works within each ``maxObj``: a grasp whose active cups' footprint normals deviate
    from the final axis by more than ``refine_max_angle_deg`` on average is dropped when another grasp
    with as many objects passes the gate, and kept when none does. A tighter fit therefore never
    outranks a grasp that holds more objects (the paper's ``maxObj``-first order stands, and Eq. 3's
    ``eps1`` stays the feasibility limit), while among grasps of one object count it still beats a
    looser one with more cups."""
    eps1 = np.deg2rad(cfg.eps1_deg)
    tight = np.deg2rad(cfg.refine_max_angle_deg)
    prims = [primary_key(g.n_objects, int(g.active_cups.sum()), len(g.active_cups), cfg.prefer_more_cups)
             for g, _, _ in refined]
    passing = {g.n_objects for g, _, mean_angle in refined if mean_angle <= tight}
    keys = []
    for i, ((g, ok, mean_angle), prim) in enumerate(zip(refined, prims)):
        if g.n_objects in passing and mean_angle > tight:
            continue  # a grasp with as many objects is within the gate
        base = g.score - g.scores.get("J_align", 0.0)
        align = -(1.0 - np.cos(mean_angle)) / (1.0 - np.cos(eps1)) if cfg.rank_normal_alignment else 0.0
        keys.append((-prim, -int(ok), -(base + align), i))
    return [refined[k[-1]][0] for k in sorted(keys)]


def _validate_in_rank_order(cfg, gripper, cands, rank, order, surface, counts) -> list[Grasp]:
    """Walk the ranking and keep the first candidates that pass the exact checks, diversified: at most
    ``_PER_KEY`` per set of contact labels, at least ``_MIN_SEP_VOXELS`` voxels apart within a set.
    Candidates the diversity rule would drop anyway are not checked. With refinement on, a pool of
    ``_POOL`` times the returned number is collected, refined and re-ranked (see ``_rerank_by_footprint``)."""
    want = (1 + cfg.max_alternatives) * (_POOL if cfg.refine else 1)
    eps1 = np.deg2rad(cfg.eps1_deg)
    out: list[Grasp] = []
    kept: dict[int, list[np.ndarray]] = {}
    checked = passed = 0
    min_sep = _MIN_SEP_VOXELS * cfg.voxel_size_m

    keys = rank.key.tolist()
    P = cands.positions
    min_sep2 = min_sep * min_sep

    def admissible(i: int) -> bool:  # plain Python: it runs for every candidate walked, most of them refused
        prev = kept.get(keys[i])
        if prev is None:
            return True
        if len(prev) >= _PER_KEY:
            return False
        x, y, z = P[i].tolist()
        return all((x - a) ** 2 + (y - b) ** 2 + (z - c) ** 2 >= min_sep2 for a, b, c in prev)

    order_l = order.tolist()
    n_order = len(order_l)
    pos = 0
    while pos < n_order and len(out) < want:
        batch = []
        while pos < n_order and len(batch) < _CHECK_BATCH:
            i = order_l[pos]
            pos += 1
            if admissible(i):
                batch.append(i)
        if not batch:
            break
        idx = np.asarray(batch)
        res = exact_checks(
            cands.take(idx), surface, gripper.cup_distances, gripper.cup_radius_m, eps1, cfg.eps2_m,
            cfg.disabled_cup_check, cfg.collision_tolerance_m,
        )
        checked += len(idx)
        passed += int(res.ok.sum())
        for j in np.flatnonzero(res.ok):
            i = int(idx[j])
            if not admissible(i):
                continue
            kept.setdefault(keys[i], []).append(P[i].tolist())
            act = cands.active[i]
            out.append(
                Grasp(
                    mode="multi", position=cands.positions[i].copy(), rotation=cands.rotations[i].copy(),
                    cup_centers=cands.cup_centers[i].copy(), active_cups=act.copy(),
                    n_objects=int(rank.max_obj[i]), contact_labels=tuple(int(x) for x in rank.labels[i][act]),
                    score=float(rank.J[i]),
                    scores={
                        "J_dist": float(rank.J_dist[i]), "J_var": float(rank.J_var[i]), "J_orient": float(rank.J_orient[i]),
                        **({"J_align": float(rank.J_align[i])} if rank.J_align is not None else {}),
                        "max_normal_error_deg": float(np.degrees(np.nanmax(res.angle_error[j]))),
                        "max_distance_error_m": float(np.nanmax(res.distance_error[j])),
                    },
                )
            )
            if len(out) >= want:
                break
    counts["exact_checked"] = checked
    counts["exact_passed"] = passed
    return out
