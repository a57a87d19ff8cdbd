"""The ranking's shortcuts equal the plain computation they replace."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from multicup.planner.ranking import (
    lattice_primary,
    lattice_scores,
    normal_alignment,
    normal_alignment_sums,
    primary_threshold,
    score,
    top_candidates,
)


def _random_hits(rng, M, K, n_vox, n_lab):
    contacts = np.where(rng.random((M, K)) < 0.7, rng.integers(0, n_vox, (M, K)), -1)
    contacts[:, :2] = rng.integers(0, n_vox, (M, 2))  # at least two active cups, like every hit
    contacts = contacts[rng.integers(0, M, M)]  # many repeated contact tuples, like real hits
    vlab = rng.integers(-1, n_lab, n_vox)
    vcent = rng.normal(size=(n_vox, 3)) * 0.05
    centres = rng.normal(size=(n_lab, 3)) * 0.05
    axes = rng.normal(size=(n_lab, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return contacts, vlab, vcent, centres, axes


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), K=st.sampled_from([2, 3, 4, 6]), prefer=st.booleans())
def test_lattice_primary_and_deduplicated_scores_equal_the_plain_score(seed, K, prefer):
    rng = np.random.default_rng(seed)
    contacts, vlab, vcent, centres, axes = _random_hits(rng, 300, K, 40, 5)
    active = contacts >= 0
    ids = np.maximum(contacts, 0)
    plain = score(vlab[ids], active, vcent[ids], centres, axes, 0.05)
    assert np.array_equal(lattice_primary(contacts, vlab, prefer_more_cups=prefer), plain.primary(prefer_more_cups=prefer))
    prim, J = lattice_scores(contacts, active, vlab, vcent, centres, axes, 0.05, prefer_more_cups=prefer)
    assert np.array_equal(prim, plain.primary(prefer_more_cups=prefer)) and np.array_equal(J, plain.J)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 400), n_top=st.integers(1, 300))
def test_primary_threshold_cut_keeps_the_top_candidates(seed, n, n_top):
    rng = np.random.default_rng(seed)
    prim = rng.integers(0, 4, n)
    J = np.round(rng.normal(size=n), 1)  # many ties
    full = top_candidates(prim, J, n_top)
    cut = primary_threshold(prim, n_top)
    keep = np.arange(n) if cut is None else np.flatnonzero(prim >= cut)
    assert np.array_equal(keep[top_candidates(prim[keep], J[keep], n_top)], full)
    # best first, ties by index
    order = np.lexsort((np.arange(n), -J, -prim))[:n_top]
    assert np.array_equal(full, order)


def test_normal_alignment_from_sums_equals_the_per_cup_form():
    rng = np.random.default_rng(3)
    n = rng.normal(size=(50, 4, 3)) + [0, 0, 4]
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    act = rng.random((50, 4)) < 0.7
    axis = rng.normal(size=(50, 3)) + [0, 0, 5]
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    eps1 = np.deg2rad(11.5)
    sums = np.einsum("nk,nkc->nc", act.astype(float), n)
    np.testing.assert_allclose(normal_alignment_sums(sums, act.sum(axis=1), axis, eps1),
                               normal_alignment(n, act, axis, eps1), atol=1e-12)


def test_refined_quality_gate_works_within_each_object_count():
    """The gate drops a loose fit only where a tighter grasp with as many objects exists; it never lets
    a one-object grasp outrank a two-object one (the paper's maxObj-first order), but a tight one-object
    grasp with fewer cups still beats a loose one with more."""
    from multicup.config import PlannerConfig
    from multicup.planner.finish import rerank_by_footprint
    from multicup.planner.refine import Refined
    from multicup.types import Grasp, ScoreTerms

    names = {}

    def g(n_obj, score, tag, active=(True, True, False)):
        act = np.array(active)
        grasp = Grasp("multi", np.zeros(3), np.eye(3), np.zeros((3, 3)), act, n_obj,
                      tuple(range(1, n_obj + 1)) + (n_obj,) * (int(act.sum()) - n_obj), score, ScoreTerms(score, 0.0, 0.0))
        names[id(grasp)] = tag
        return grasp

    cfg = PlannerConfig()  # gate 5 deg
    deg = np.deg2rad
    pool = [
        Refined(g(1, 0.9, "one-tight"), True, deg(1.0)),
        Refined(g(1, 0.99, "one-loose"), True, deg(8.0)),  # better J, but a one-object grasp is within the gate
        Refined(g(1, 0.99, "one-loose-3", (True, True, True)), True, deg(8.0)),  # more cups, still dropped
        Refined(g(2, 0.1, "two-loose"), True, deg(8.0)),  # no two-object grasp is within the gate: kept, first
    ]
    tags = [names[id(x)] for x in rerank_by_footprint(pool, cfg)]
    assert tags == ["two-loose", "one-tight"]
    # with a tight two-object grasp in the pool, the loose one goes
    pool.append(Refined(g(2, 0.05, "two-tight"), True, deg(2.0)))
    tags = [names[id(x)] for x in rerank_by_footprint(pool, cfg)]
    assert tags == ["two-tight", "one-tight"]
