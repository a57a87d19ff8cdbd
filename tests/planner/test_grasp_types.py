"""Grasp's typed score fields and the plan.json "scores" layout they write."""

import dataclasses

import numpy as np
import pytest

import multicup
from multicup.types import CheckDiagnostics, Grasp, ScoreTerms, SingleCupTerms


def _grasp(terms=None, diagnostics=None, refined=False, mode="multi"):
    act = np.array([True, True])
    return Grasp(mode, np.zeros(3), np.eye(3), np.zeros((2, 3)), act, 2, (1, 2), 0.5, terms, diagnostics, refined)


def test_multi_cup_scores_keep_the_former_key_order():
    g = _grasp(ScoreTerms(-0.1, -0.01, 0.5, -0.2), CheckDiagnostics(3.0, 0.001))
    assert list(g.to_dict()["scores"].items()) == [
        ("J_dist", -0.1), ("J_var", -0.01), ("J_orient", 0.5), ("J_align", -0.2),
        ("max_normal_error_deg", 3.0), ("max_distance_error_m", 0.001)]
    refined = dataclasses.replace(g, diagnostics=CheckDiagnostics(1.0, 0.0005), refined=True)
    assert list(refined.scores_dict()) == ["J_dist", "J_var", "J_orient", "J_align", "max_normal_error_deg",
                                           "max_distance_error_m", "refined"]
    assert refined.scores_dict()["refined"] == 1.0 and refined.scores_dict()["max_normal_error_deg"] == 1.0


def test_paper_mode_terms_have_no_alignment_key():
    assert list(ScoreTerms(-0.1, 0.0, 0.0).to_dict()) == ["J_dist", "J_var", "J_orient"]


def test_single_cup_scores_layout():
    g = _grasp(SingleCupTerms(0.9, 0.3), mode="single")
    assert g.scores_dict() == {"affordance": 0.9, "motion_m": 0.3}
    r = dataclasses.replace(g, diagnostics=CheckDiagnostics(2.0, 0.0), refined=True)
    assert list(r.scores_dict()) == ["affordance", "motion_m", "max_normal_error_deg", "max_distance_error_m", "refined"]


def test_a_hand_made_grasp_has_empty_scores_and_a_dict_is_refused():
    assert _grasp().to_dict()["scores"] == {}
    with pytest.raises(TypeError, match="terms"):
        _grasp({"J_dist": 0.0})


def test_replace_moves_a_grasp_and_keeps_its_scores():
    g = _grasp(ScoreTerms(-0.1, 0.0, 0.2), CheckDiagnostics(3.0, 0.001))
    moved = dataclasses.replace(g, position=np.ones(3), rotation=np.eye(3), cup_centers=np.ones((2, 3)))
    assert moved.terms == g.terms and moved.diagnostics == g.diagnostics and not moved.refined
    assert np.array_equal(moved.position, np.ones(3))


def test_planned_grasps_carry_typed_fields():
    from multicup.datasets.procedural import small_object_scene, two_boxes_scene

    s = two_boxes_scene()
    p = multicup.plan(s.observation, s.affordance, multicup.load_gripper("two-cup"))
    assert p.mode == "multi" and isinstance(p.best.terms, ScoreTerms) and p.best.terms.J_align is not None
    assert p.best.diagnostics.max_normal_error_deg < 11.5 and p.best.refined == (p.counts["refined"] > 0)
    t = p.best.terms
    assert p.best.score == pytest.approx(t.J_dist + t.J_var + t.J_orient + t.J_align)  # before the re-rank J is kept
    paper = multicup.plan(s.observation, s.affordance, multicup.load_gripper("two-cup"), multicup.PlannerConfig.paper())
    assert paper.best.terms.J_align is None and not paper.best.refined
    s = small_object_scene()
    p = multicup.plan(s.observation, s.affordance, multicup.load_gripper("two-cup"))
    assert p.mode == "single" and isinstance(p.best.terms, SingleCupTerms)
    assert p.best.score == p.best.terms.affordance
