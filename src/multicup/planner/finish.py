"""The planner's last step (beyond the paper where refinement, the seal check or the expected-object
ranking is on): refine the collected grasps, re-rank a multi-cup pool by its footprint fit, check every
cup's seal (switching off those that would leak) and rank by the expected objects, and keep the best
grasp and ``max_alternatives`` alternatives.
"""

from __future__ import annotations

import numpy as np

from multicup.config import PlannerConfig
from multicup.gripper import GripperSpec
from multicup.planner.checks import SceneSurface
from multicup.planner.expected import rank_by_expected, seal_pool
from multicup.planner.ranking import primary_key
from multicup.planner.refine import Refined, RefineSettings, refine_grasps
from multicup.planner.stages import PlanLog
from multicup.types import Grasp, ObjectMap, ScoreTerms


def final_grasps(grasps: list[Grasp], surface: SceneSurface | None, config: PlannerConfig, gripper: GripperSpec,
                 log: PlanLog, *, multi: bool, objects: ObjectMap | None = None) -> list[Grasp]:
    """The returned grasps, best first: at most ``1 + max_alternatives`` of ``grasps``.

    With ``config.refine``, every grasp is refined first (:func:`refine_grasps`; counted as ``refined``
    among the returned number); a multi-cup pool (``multi``) is then re-ranked by
    :func:`rerank_by_footprint`, a single-cup list keeps its order. With ``config.seal_check`` or
    ``config.rank_expected_objects``, every grasp then gets its seal report (failing cups switched off
    with ``seal_check``; a multi-cup grasp left with one cup is dropped, so the list may come back
    empty: the caller falls back to a single cup), and with ``rank_expected_objects`` a multi-cup pool
    is ranked by its expected objects (:mod:`multicup.planner.expected`; counted as ``sealed``, the
    grasps left). ``surface`` may be None only when ``grasps`` is empty; ``objects`` is the map the
    grasps' ``contact_labels`` refer to.
    """
    want = 1 + config.max_alternatives
    j_keys: list[tuple[int, float]] = [(0, g.score) for g in grasps]  # (refined, J), higher is better
    if config.refine and grasps:
        with log.stage("refine"):
            refined = refine_grasps(grasps, surface, RefineSettings.from_config(config, gripper))
            log.counts["refined"] = sum(int(r.refined) for r in refined[:want])
            if multi:
                grasps, j_keys = footprint_order(refined, config)
            else:
                grasps = [r.grasp for r in refined]
    if (config.seal_check or config.rank_expected_objects) and grasps:
        with log.stage("seal_check"):
            pool = seal_pool(grasps, surface, objects, config, gripper, multi=multi)
            # J of a grasp whose cups were switched off moves by the change of its recomputed score
            keys = [_shift(j_keys[i], g.score - grasps[i].score) for i, g in pool]
            grasps = [g for _, g in pool]
            if multi and config.rank_expected_objects:
                grasps = rank_by_expected(grasps, config.expected_tie, keys)
        log.counts["sealed" if multi else "sealed_single"] = len(grasps)
    return grasps[:want]


def _shift(key: tuple[int, float], delta: float) -> tuple[int, float]:
    """A ``(refined, J)`` key with ``J`` moved by ``delta``."""
    return key[0], key[1] + delta


def rerank_by_footprint(refined: list[Refined], config: PlannerConfig) -> list[Grasp]:
    """:func:`footprint_order` without the ``J`` keys."""
    return footprint_order(refined, config)[0]


def footprint_order(refined: list[Refined], config: PlannerConfig) -> tuple[list[Grasp], list[tuple[int, float]]]:
    """Re-rank the refined pool (beyond the paper): ``maxObj`` (then active cups) first as before, then
    grasps whose refinement passed before those kept unrefined, then ``J`` with the lattice alignment term
    replaced by the footprint-plane alignment of the final pose.

    The quality gate works within each ``maxObj``: a grasp whose active cups' footprint normals deviate
    from the final axis by more than ``refine_max_angle_deg`` on average is dropped when another grasp
    with as many objects passes the gate, and kept when none does. A tighter fit therefore never
    outranks a grasp that holds more objects (the paper's ``maxObj``-first order stands, and Eq. 3's
    ``eps1`` stays the feasibility limit), while among grasps of one object count it still beats a
    looser one with more cups.

    Parameters
    ----------
    refined : list of Refined (grasp, refined, mean_angle in radians), in rank order
    config : PlannerConfig (``eps1_deg``, ``refine_max_angle_deg``, ``prefer_more_cups``,
        ``rank_normal_alignment``)

    Returns
    -------
    grasps : list of Grasp, in the new order
    j_keys : list of (refined, J) per grasp: its order within one ``maxObj`` and cup count (higher is
        better; the expected-object ranking breaks its ties with it)
    """
    eps1 = np.deg2rad(config.eps1_deg)
    tight = np.deg2rad(config.refine_max_angle_deg)
    prims = [primary_key(r.grasp.n_objects, int(r.grasp.active_cups.sum()), len(r.grasp.active_cups),
                         prefer_more_cups=config.prefer_more_cups) for r in refined]
    passing = {r.grasp.n_objects for r in refined if r.mean_angle <= tight}
    keys = []
    for i, (r, prim) in enumerate(zip(refined, prims, strict=True)):
        g = r.grasp
        if g.n_objects in passing and r.mean_angle > tight:
            continue  # a grasp with as many objects is within the gate
        base = g.score - _lattice_alignment(g)
        align = -(1.0 - np.cos(r.mean_angle)) / (1.0 - np.cos(eps1)) if config.rank_normal_alignment else 0.0
        keys.append((-prim, -int(r.refined), -(base + align), i))
    keys.sort()
    return [refined[k[-1]].grasp for k in keys], [(-k[1], -k[2]) for k in keys]


def _lattice_alignment(grasp: Grasp) -> float:
    """The ``J_align`` term in ``grasp.score`` (0 where there is none)."""
    terms = grasp.terms
    if isinstance(terms, ScoreTerms) and terms.J_align is not None:
        return terms.J_align
    return 0.0
