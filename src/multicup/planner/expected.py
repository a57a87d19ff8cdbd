"""What the planner does with the per-cup seal check (beyond the paper): switch off the cups that would
leak, and rank the grasps by the objects they are expected to deliver.

**Switching off** (``PlannerConfig.seal_check``). Every active cup of every collected grasp is checked
(:func:`multicup.planner.seal.cup_seals`); a cup that fails is switched off. A multi-cup grasp keeps
its place only while it still meets the multi-cup condition (Algorithm 4: at least two active cups);
its ``contact_labels``, ``n_objects`` and ``J``'s terms ``J_dist``, ``J_var`` and ``J_orient`` are
computed again for the cups left (``J_align`` is kept: it is a mean over the active cups and moves
little). When no multi-cup grasp is left, the planner falls back to the single-cup planner. A
single-cup grasp gets its seal report but keeps its cup and its place (it is the single-cup planner's
choice; the cell tries the next one when the seal fails).

**Expected objects** (``PlannerConfig.rank_expected_objects``). With per-cup probabilities ``p_i`` of a
seal (:meth:`~multicup.planner.seal.SealSettings.probability` of the ring's measurements; 0 for a cup
that failed the check, whose probability was below ``seal_min_probability``), the expected number of objects held is

    E = sum over the grasp's objects o of  1 - prod over its cups i on o of (1 - p_i),

and the probability that the pick holds anything at all is ``P_any = 1 - prod_i (1 - p_i)``. Multi-cup
grasps are ranked by ``E``; grasps within ``expected_tie`` of the best of their run are a near-tie,
ranked by ``P_any`` (the safer grasp first, again with runs within ``expected_tie``), then by ``J``
(with refinement: refined grasps first, ``J`` with the footprint alignment of
:func:`multicup.planner.finish.rerank_by_footprint`). A risky grasp on two objects therefore loses to a
sure one on one object unless it is expected to deliver more; a grasp never wins on its object count
alone.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from multicup.config import PlannerConfig
from multicup.gripper import GripperSpec
from multicup.planner.checks import SceneSurface
from multicup.planner.ranking import score
from multicup.planner.seal import SealSettings, grouped_spread_m, judge, measure_cups
from multicup.types import Grasp, ObjectMap, ScoreTerms, SealReport


def expected_objects(labels: np.ndarray, probabilities: np.ndarray) -> tuple[float, float]:
    """``(E, P_any)`` of one grasp from its active cups' object labels (M,) and seal probabilities (M,).

    Cups with label -1 belong to no object and add nothing to ``E`` (but do to ``P_any``).

    >>> expected_objects(np.array([0, 1]), np.array([0.5, 0.5]))
    (1.0, 0.75)
    >>> expected_objects(np.array([0, 0]), np.array([0.9, 0.9]))
    (0.99, 0.99)
    """
    # plain Python floats (a grasp has a few cups): the same products, in the same order, as numpy's
    labs = np.asarray(labels).reshape(-1).tolist()
    q = [1.0 - p for p in np.asarray(probabilities, np.float64).reshape(-1).tolist()]
    E = 0.0
    for o in sorted({x for x in labs if x >= 0}):
        miss = 1.0
        for x, qi in zip(labs, q, strict=True):
            if x == o:
                miss *= qi
        E += 1.0 - miss
    miss = 1.0
    for qi in q:
        miss *= qi
    return round(E, 12), round(1.0 - miss, 12)


def active_labels(grasp: Grasp) -> np.ndarray:
    """(M,) int64, the object label of each of ``grasp``'s M active cups (its ``contact_labels``; -1 for
    every cup of a grasp without them, such as a single-cup grasp)."""
    m = int(np.count_nonzero(grasp.active_cups))
    return np.asarray(grasp.contact_labels, np.int64) if len(grasp.contact_labels) == m else np.full(m, -1, np.int64)


def seal_grasps(grasps: list[Grasp], surface: SceneSurface, objects: ObjectMap | None, config: PlannerConfig,
                gripper: GripperSpec, *, multi: bool) -> list[Grasp]:
    """:func:`seal_pool` without the indices."""
    return [g for _, g in seal_pool(grasps, surface, objects, config, gripper, multi=multi)]


def seal_pool(grasps: list[Grasp], surface: SceneSurface, objects: ObjectMap | None, config: PlannerConfig,
              gripper: GripperSpec, *, multi: bool) -> list[tuple[int, Grasp]]:
    """The grasps with their seal reports, failing cups switched off (``config.seal_check``, multi-cup
    grasps only), in the same order, each with its index in ``grasps``; multi-cup grasps left with fewer
    than two active cups are dropped. The cups of a grasp without contact labels (a single-cup grasp)
    count as one object in ``E``.

    Parameters
    ----------
    grasps : list of Grasp, in rank order
    surface : SceneSurface
    objects : ObjectMap or None, the map ``contact_labels`` refer to (its labels enable the
        ``several_objects`` test)
    config : PlannerConfig ; gripper : GripperSpec
    multi : bool, the grasps are the multi-cup planner's
    """
    settings = SealSettings.from_config(config, gripper)
    label_image = objects.labels if objects is not None else None
    scale = float(gripper.cup_distances.max()) if gripper.n_cups > 1 else 1.0
    if not grasps:
        return []
    acts = [np.flatnonzero(g.active_cups) for g in grasps]
    labs = [active_labels(g) for g in grasps]
    # every active cup of every grasp in one batch, judged at once (the standoff spread compares the
    # cups of one grasp, so it is taken grasp by grasp)
    measures = measure_cups(surface, np.concatenate([g.cup_centers[a] for g, a in zip(grasps, acts, strict=True)]),
                            np.concatenate([np.repeat(g.axis[None], len(a), axis=0) for g, a in zip(grasps, acts, strict=True)]),
                            settings.rim_radius_m, settings.ring_points, settings.max_deformation_m,
                            contact_labels=np.concatenate(labs), label_image=label_image)
    ends = np.cumsum([len(a) for a in acts])
    spread = grouped_spread_m(measures.standoff_m, ends)
    all_reasons, all_p = judge(measures, settings, spread)
    out = []
    for index, (g, act, labels, stop) in enumerate(zip(grasps, acts, labs, ends, strict=True)):
        a0, a1 = int(stop) - len(act), int(stop)
        reasons = all_reasons[a0:a1]
        passed = np.array([r == "sealed" for r in reasons], bool)
        prob = np.where(passed, all_p[a0:a1], 0.0)
        keep = passed if (config.seal_check and multi) else np.ones(len(act), bool)
        if multi and keep.sum() < 2:
            continue
        K = len(g.active_cups)
        scores_k = np.full(K, np.nan)
        scores_k[act] = measures.scores[a0:a1]
        reasons_k = ["disabled"] * K
        prob_k = np.zeros(K)
        for j, k in enumerate(act):
            reasons_k[k] = reasons[j]
            prob_k[k] = prob[j]
        # a grasp without contact labels (single-cup) holds its one object when any cup seals
        E, p_any = expected_objects(labels[keep] if (labels >= 0).any() else np.zeros(int(keep.sum()), np.int64),
                                    prob[keep])
        off = tuple(int(k) for k in act[~keep])
        report = SealReport(tuple(float(x) for x in scores_k), tuple(reasons_k), tuple(float(x) for x in prob_k),
                            E, p_any, off)
        if off:
            g = _switch_off(g, act[~keep], labels[keep], objects, scale)
        out.append((index, dataclasses.replace(g, seal=report)))
    return out


def rank_by_expected(grasps: list[Grasp], tie: float, j_keys: list | None = None) -> list[Grasp]:
    """Multi-cup grasps (each with a seal report) ranked by expected objects, near-ties to the safer grasp,
    then by ``J``.

    Sorted by ``E`` (descending); a run of grasps whose ``E`` lies within ``tie`` of the run's best is a
    near-tie, ordered by ``P_any`` in the same way (runs within ``tie`` of their best), and those by
    ``j_keys`` (descending; default each grasp's ``score``, ``J``), then by their given order.

    Parameters
    ----------
    grasps : list of Grasp with ``seal`` set
    tie : float, objects (and probability) within which two grasps count as tied
    j_keys : list of (refined, J), optional, one per grasp: the ``J`` order (higher is better; default
        ``(0, score)``)
    """
    j = [(0, g.score) for g in grasps] if j_keys is None else list(j_keys)

    def runs(idx: list[int], value) -> list[list[int]]:
        idx = sorted(idx, key=lambda i: (-value(i), i))
        out: list[list[int]] = []
        for i in idx:
            if out and value(out[-1][0]) - value(i) <= tie:
                out[-1].append(i)
            else:
                out.append([i])
        return out

    order: list[int] = []
    for run_e in runs(list(range(len(grasps))), lambda i: grasps[i].seal.expected_objects):
        for run_p in runs(run_e, lambda i: grasps[i].seal.p_any):
            order.extend(sorted(run_p, key=lambda i: (-j[i][0], -j[i][1], i)))
    return [grasps[i] for i in order]


def _switch_off(g: Grasp, cups: np.ndarray, kept_labels: np.ndarray, objects: ObjectMap | None, scale: float) -> Grasp:
    """``g`` with ``cups`` switched off: labels, ``n_objects`` and ``J``'s terms of the cups left."""
    active = g.active_cups.copy()
    active[cups] = False
    n_obj = int(len(np.unique(kept_labels[kept_labels >= 0])))
    new = dataclasses.replace(g, active_cups=active, contact_labels=tuple(int(x) for x in kept_labels), n_objects=n_obj)
    if objects is None or objects.n_objects == 0 or not isinstance(g.terms, ScoreTerms):
        return new
    lab = np.full(len(active), -1, np.int64)
    lab[active] = kept_labels
    s = score(lab[None], active[None], g.cup_centers[None], objects.centres, objects.axes, scale)
    align = g.terms.J_align
    terms = ScoreTerms(float(s.J_dist[0]), float(s.J_var[0]), float(s.J_orient[0]), align)
    return dataclasses.replace(new, terms=terms, score=float(s.J[0]) + (align or 0.0), n_objects=int(s.max_obj[0]))
