"""The report's promised-vs-delivered columns and the seal calibration, on hand-made records."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from multicup.cell.calibration import (
    CONFIG_KEYS,
    calibrate,
    fit_logistic,
    fit_seal_model,
    probed_cups,
    read_calibration_data,
    write_calibration,
)
from multicup.config import PlannerConfig
from multicup.errors import InputError
from multicup.evaluation.table2 import summarise_table2, write_report


def _attempt(planner: str, attempt: int, planned: int, picked: int, *, mode: str = "multi", E: float = 1.5,
             sealed=(True, True), score=(0.8, 0.8), tilt=(1.0, 1.0)) -> dict:
    return {"objects": "boxes", "planner": planner, "trial": 0, "seed": 0, "attempt": attempt, "executed": True,
            "success": picked > 0, "objects_picked": picked, "active_cups": [True, True], "sealed_cups": list(sealed),
            "seal_reasons": ["sealed" if s else "tilted" for s in sealed], "mode": mode, "planned_objects": planned,
            "failure": None if picked else "no_seal", "sim_time_s": 6.0, "compute_time_s": 0.3,
            "planned_seal": {"scores": list(score), "reasons": ["sealed", "sealed"], "probabilities": [0.9, 0.9],
                             "expected_objects": E, "p_any": 0.99, "switched_off": []},
            "seal_probe": {f: {"score": list(score), "complete": [True, True], "other_object": [False, False],
                               "max_offset_m": [0.001, 0.001], "tilt_deg": list(tilt)} for f in ("0.9", "1")}}


def _trial(planner: str, attempts: list[dict]) -> dict:
    picked = sum(a["objects_picked"] for a in attempts)
    return {"objects": "boxes", "planner": planner, "trial": 0, "seed": 0, "count": picked, "picked": picked,
            "attempts": len(attempts), "successes": sum(a["success"] for a in attempts), "no_grasp": 0,
            "cleared": True, "stop_reason": "cleared", "sim_time_s": 6.0 * len(attempts),
            "compute_time_s": 0.3 * len(attempts), "wall_time_s": 10.0, "returned": 0, "stuck_waves": 0}


def test_conversion_and_expected_against_delivered():
    # multi: 3 attempts planned for 2 objects, 2 of them delivered 2; one planned single object delivered 1
    multi = [_attempt("multi", 1, 2, 2, E=1.8), _attempt("multi", 2, 2, 2, E=1.8), _attempt("multi", 3, 2, 1, E=1.2),
             _attempt("multi", 4, 1, 1, E=1.0)]
    paper = [_attempt("multi-j", 1, 2, 0, E=0.4, sealed=(False, False)), _attempt("multi-j", 2, 2, 1, E=1.0)]
    single = [_attempt("single", 1, 1, 1, mode="single", E=0.9), _attempt("single", 2, 1, 1, mode="single", E=0.9)]
    stats = summarise_table2([_trial("multi", multi), _trial("multi-j", paper), _trial("single", single)],
                      multi + paper + single)
    m = stats[("boxes", "multi")]
    assert (m["planned_multi_object"], m["converted_multi_object"]) == (3, 2)
    assert (m["multi_mode_attempts"], m["multi_mode_successes"]) == (4, 4)
    assert m["expected_per_attempt"] == pytest.approx((1.8 + 1.8 + 1.2 + 1.0) / 4)
    assert m["delivered_per_expected_attempt"] == pytest.approx(6 / 4)
    p = stats[("boxes", "multi-j")]
    assert (p["planned_multi_object"], p["converted_multi_object"], p["multi_mode_successes"]) == (2, 0, 1)
    assert stats[("boxes", "single")]["multi_mode_attempts"] == 0
    # a single-cup grasp's expected objects are its P_any (its one object is held when the cup seals)
    assert stats[("boxes", "single")]["expected_per_attempt"] == pytest.approx(0.99)


def test_report_has_the_paper_ranking_row_and_the_promised_table(tmp_path):
    multi = [_attempt("multi", 1, 2, 2), _attempt("multi", 2, 2, 1)]
    paper = [_attempt("multi-j", 1, 2, 1)]
    single = [_attempt("single", 1, 1, 1, mode="single")]
    recs = multi + paper + single
    (tmp_path / "attempts.jsonl").write_text("".join(json.dumps(a) + "\n" for a in recs))
    (tmp_path / "trials.jsonl").write_text("".join(json.dumps(_trial(p, [a for a in recs if a["planner"] == p])) + "\n"
                                                   for p in ("single", "multi", "multi-j")))
    text = write_report(tmp_path).read_text()
    assert "| Boxes | Multiple-object, J ranking (the paper's) |" in text
    assert "## Promised and delivered" in text
    assert "| Boxes | multi | 1 of 2 | 50% | 2 of 2 (100%) | 1.50 | 1.50 |" in text
    assert "| Boxes | multi-j | 0 of 1 | 0% |" in text


def test_logistic_fit_recovers_a_known_curve():
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, 4000)
    p = 1 / (1 + np.exp(-(-2.0 + 5.0 * x)))
    y = rng.random(4000) < p
    a, b = fit_logistic(x, y)
    assert a == pytest.approx(-2.0, abs=0.3) and b == pytest.approx(5.0, abs=0.5)


def test_seal_model_keeps_the_physical_signs():
    # outcomes that fall with the tilt, with a seal score that (by chance) runs the wrong way
    rng = np.random.default_rng(1)
    n = 3000
    X = np.zeros((n, 6))
    X[:, 1] = rng.uniform(0, 20, n)
    y = rng.random(n) < 1 / (1 + np.exp(-(4.0 - 0.4 * X[:, 1])))
    X[:, 0] = np.where(y, 0.2, 0.8) + rng.normal(0, 0.05, n)  # sealed cups have the lower scores
    a, coef = fit_seal_model(X, y)
    assert coef[0] == 0.0  # the score may never lower the probability: dropped
    assert coef[1] == pytest.approx(-0.4, abs=0.08) and a == pytest.approx(4.0, abs=0.5)
    assert all(c <= 0 for c in coef[1:])


def test_calibration_keeps_the_radius_that_explains_the_outcomes():
    # cups tilted by more than 8 deg at the 1.0 radius leaked; at 0.9 the tilt carries no information
    rng = np.random.default_rng(2)
    recs = []
    for i in range(120):
        t = float(rng.uniform(0, 16))
        rec = _attempt("multi-j", i, 2, 1, tilt=(t, 1.0), sealed=(t <= 8.0, True))
        rec["seal_probe"]["0.9"]["tilt_deg"] = [float(rng.uniform(0, 16)), 1.0]
        recs.append(rec)
    c = calibrate(probed_cups(recs))
    assert c["seal_rim_fraction"] == 1.0 and c["seal_logit_tilt"] < -0.5
    assert c["decision"]["leaking_failed"] > 0.8 and c["decision"]["sealed_passed"] > 0.8


def test_write_calibration_writes_the_set(tmp_path):
    recs = [_attempt("multi-j", i, 2, 1, score=(float(s), 0.9), sealed=(bool(s > 0.5), True))
            for i, s in enumerate(np.linspace(0.1, 0.9, 12))]
    run = tmp_path / "run"
    run.mkdir()
    (run / "attempts.jsonl").write_text("".join(json.dumps(a) + "\n" for a in recs))
    c = write_calibration([run], tmp_path / "out")
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [
        "calibration.json", "calibration.md", "calibration.png", "calibration_data.csv"]
    saved = json.loads((tmp_path / "out" / "calibration.json").read_text())
    assert saved["seal_logit_score"] == c["seal_logit_score"] > 0  # the score separates these cups
    X, sealed, rim = read_calibration_data(tmp_path / "out" / "calibration_data.csv")
    assert X.shape == (24, 6) and sealed.sum() == 6 + 12 and rim in (0.9, 1.0)


def test_records_of_mixed_versions_are_refused_in_one_line_or_stood_in():
    old = _attempt("multi-j", 1, 2, 1)
    for m in old["seal_probe"].values():
        m.pop("spread_m", None)
    new = _attempt("multi-j", 2, 2, 1)
    for m in new["seal_probe"].values():
        m["spread_m"] = [0.0, 0.01]
    cups = probed_cups([old, new])  # an old record without spread_m passes the standoff gate
    assert cups.measures["0.9"]["spread_m"].tolist() == [0.0, 0.0, 0.0, 0.01]
    other = _attempt("multi-j", 3, 2, 1)
    other["seal_probe"] = {"1.25": other["seal_probe"]["1"]}
    with pytest.raises(InputError, match="different ring radii"):
        probed_cups([old, other])


def test_the_shipped_seal_settings_are_the_fit_of_the_shipped_calibration_data():
    # docs/sealing/: the validation run's cups at the chosen ring radius; the defaults must be their fit
    docs = Path(__file__).resolve().parents[2] / "docs" / "sealing"
    X, sealed, rim = read_calibration_data(docs / "calibration_data.csv")
    cfg = PlannerConfig()
    assert rim == cfg.seal_rim_fraction
    a, coef = fit_seal_model(X, sealed)
    shipped = [getattr(cfg, k) for k in CONFIG_KEYS]
    assert [a, *coef] == pytest.approx(shipped, abs=2e-3)
    saved = json.loads((docs / "calibration.json").read_text())
    assert saved["seal_rim_fraction"] == rim and saved["cups"] == len(sealed)




def test_records_of_the_former_planner_name_count_as_multi_j():
    old = [_attempt("multi-paper", 1, 2, 1)]
    stats = summarise_table2([_trial("multi-paper", old)], old)
    assert list(stats) == [("boxes", "multi-j")] and stats[("boxes", "multi-j")]["attempts"] == 1
