"""The report's object-count, boundary and noise-free sections on hand-made records, and the evaluation of
synthetic scenes end to end."""

import json

import numpy as np
import pytest

from multicup.evaluation.object_counts_report import boundary_summary, object_summary
from multicup.evaluation.report import write_report
from multicup.evaluation.table1 import NOISE_FREE, EvalResult


def _objects(claimed, centre, footprint):
    out = {"claimed": claimed}
    for rule, labels in (("centre", centre), ("footprint", footprint)):
        true = len({v for v in labels if v >= 1})
        out |= {f"labels_{rule}": labels, f"true_objects_{rule}": true,
                f"cups_on_nothing_{rule}": sum(v <= 0 for v in labels), f"agree_{rule}": claimed == true}
    return out


def _grasp(frame, rank, claimed, centre, footprint, gripper="two-cup", mode="refined"):
    return {"frame": frame, "gripper": gripper, "mode": mode, "rank": rank, "plan_mode": "multi",
            "n_objects": claimed, "n_active": len(centre), "refined": True, "plan_time_s": 0.1,
            "objects": _objects(claimed, centre, footprint)}


def _records():
    """Two drop scenes and two packed ones, two-cup, refined:

    * a: best on boxes 1 and 2, claimed 2 (agree); alternative on box 1 twice, claimed 2 (disagree)
    * b: best claimed 1, centre on the bin for one cup but its footprint on box 3 (c: agree, f: agree)
    * c (packed): best claimed 1 on boxes 4 and 5 (disagree: a packed tote seen as one object)
    * d (packed): best claimed 2 on boxes 6 and 7 (agree), the centre rule sees one cup on the bin
    """
    grasps = [_grasp("a", 0, 2, [1, 2], [1, 2]), _grasp("a", 1, 2, [1, 1], [1, 1]),
              _grasp("b", 0, 1, [3, 0], [3, 3]),
              _grasp("c", 0, 1, [4, 5], [4, 5]) | {"plan_mode": "single"},
              _grasp("d", 0, 2, [6, 0], [6, 7])]
    boundary = [{"frame": "a", "pred": 10, "pred_matched": 8, "true": 10, "true_matched": 9,
                 "valid": {"pred": 5, "pred_matched": 5, "true": 5, "true_matched": 5}},
                {"frame": "c", "pred": 10, "pred_matched": 10, "true": 30, "true_matched": 15,
                 "valid": {"pred": 5, "pred_matched": 5, "true": 5, "true_matched": 0}}]
    return EvalResult("synthetic", frames=list("abcd"), grasps=grasps,
                      layouts={"a": "drop", "b": "drop", "c": "packed", "d": "packed"}, boundary=boundary)


def test_object_summary_known_answers():
    res = _records()
    drop = object_summary(res, "drop", "two-cup", "refined")
    assert drop["scenes"] == 2 and drop["grasps"] == 3
    assert drop["agree_best_centre"] == 1.0 and drop["agree_best_footprint"] == 1.0  # b: claimed 1, true 1 / 1
    assert drop["agree_top_footprint"] == pytest.approx(2 / 3)  # a's alternative: claimed 2 on one box
    assert drop["on2_best_footprint"] == 0.5 and drop["nothing_best_centre"] == 0.25 and drop["nothing_best_footprint"] == 0
    assert drop["nothing_top_centre"] == pytest.approx(1 / 6)
    packed = object_summary(res, "packed", "two-cup", "refined")
    assert packed["agree_best_centre"] == 0.0 and packed["agree_best_footprint"] == 0.5
    assert packed["on2_best_footprint"] == 1.0 and packed["on2_best_centre"] == 0.5
    assert packed["claimed_best"] == 1.5 and packed["true_best_footprint"] == 2.0 and packed["multi_best"] == 0.5
    everything = object_summary(res, "all", "two-cup", "refined")
    assert everything["scenes"] == 4 and everything["agree_best_footprint"] == 0.75
    assert object_summary(res, "drop", "four-cup", "refined")["grasps"] == 0
    assert np.isnan(object_summary(res, "drop", "four-cup", "refined")["agree_best_centre"])


def test_boundary_summary_pools_counts():
    res = _records()
    b = boundary_summary(res, "all")
    assert (b["pred"], b["pred_matched"], b["true"], b["true_matched"]) == (20, 18, 40, 24)
    assert (b["precision"], b["recall"]) == (0.9, 0.6) and b["f1"] == pytest.approx(0.72)
    assert boundary_summary(res, "drop")["f1"] == pytest.approx(2 * 0.8 * 0.9 / 1.7)
    assert b["valid"]["pred"] == 10 and (b["valid"]["precision"], b["valid"]["recall"]) == (1.0, 0.5)
    assert boundary_summary(res, "mixed")["scenes"] == 0 and "valid" not in boundary_summary(res, "mixed")


@pytest.mark.filterwarnings("ignore:No artists with labels")  # the histogram of records without cups
def test_report_sections_and_results_keys(tmp_path):
    write_report(tmp_path, [_records()], ["two-cup"], ["refined"], "test", {})
    report = (tmp_path / "report.md").read_text()
    assert "## Object counts" in report and "## Boundary head" in report and "noise-free depth (SG" not in report
    section = report[report.index("## Object counts"):report.index("## Boundary head")]
    rows = [ln for ln in section.splitlines() if ln.startswith("| synthetic | ")]
    assert len(rows) == 3  # drop, packed, all
    assert rows[0].startswith("| synthetic | drop | two-cup | refined | 2 | 1.00 | 1.00 / 1.00 | 0.67 / 0.67 | 0.50 / 0.50 | - | "
                              "0.25 / 0.00 | 0.17 / 0.00 |")
    assert rows[1].startswith("| synthetic | packed | two-cup | refined | 2 | 0.50 | 0.00 / 0.50 |")
    assert rows[1].endswith("| 1.50 / 2.00 |")
    assert "| synthetic | all | 2 | 0.900 | 0.600 | 0.720 | 1.000 / 0.500 / 0.667 |" in report
    data = json.loads((tmp_path / "results.json").read_text())
    assert [(r["layout"], r["scenes"]) for r in data["object_counts"]] == [("drop", 2), ("packed", 2), ("all", 4)]
    assert [b["layout"] for b in data["boundary_head"]] == ["drop", "packed", "all"]
    assert data["results"][0]["layouts"]["c"] == "packed" and data["results"][0]["boundary"][0]["frame"] == "a"
    # records without object counts (older runs, real datasets): none of the new sections or keys
    old = EvalResult("suction-fcn", frames=["x"], grasps=[{k: v for k, v in _grasp("x", 0, 1, [1], [1]).items()
                                                          if k != "objects"}])
    write_report(tmp_path / "old", [old], ["two-cup"], ["refined"], "test", {})
    assert "Object counts" not in (tmp_path / "old" / "report.md").read_text()
    data = json.loads((tmp_path / "old" / "results.json").read_text())
    assert set(data) == {"command", "results"} and set(data["results"][0]) == {
        "dataset", "frames", "skipped", "notes", "grasps", "cups"}
    assert EvalResult(**data["results"][0]).layouts == {}


@pytest.mark.filterwarnings("ignore:No artists with labels")
def test_noise_free_section(tmp_path):
    def cups(dataset_err):
        pos, ori = dataset_err
        return [{"grasp": 0, "cup": k, "position_error_m": pos, "orientation_error_deg": ori, "plane_offset_m": 1e-4,
                 "footprint_points": 50, "frame": "a", "gripper": "two-cup", "mode": "refined",
                 "position_error_m_true": pos, "orientation_error_deg_true": ori, "plane_offset_m_true": 1e-4}
                for k in range(2)]

    sensed = EvalResult("synthetic", frames=["a"], grasps=[_grasp("a", 0, 1, [1, 1], [1, 1])], cups=cups((4e-4, 2.5)))
    clean = EvalResult(NOISE_FREE, frames=["a"], grasps=[_grasp("a", 0, 1, [1, 1], [1, 1])], cups=cups((1e-4, 0.5)))
    write_report(tmp_path, [sensed, clean], ["two-cup"], ["refined"], "test", {})
    report = (tmp_path / "report.md").read_text()
    section = report[report.index("noise-free depth (SG"):]
    assert "| synthetic | two-cup | refined | 4.00e-04 (0.00e+00) | 2.50 (0.00) | 1.00e-04 (0.00e+00) | sensed |" in section
    assert f"| {NOISE_FREE} | two-cup | refined | 1.00e-04 (0.00e+00) | 0.50 (0.00) | 1.00e-04 (0.00e+00) | noise-free |" in section
    # the noise-free rows also sit in the mode table, beside the paper's synthetic (noise-free) figures
    assert f"| {NOISE_FREE} | two-cup | 1.00e-04 (0.00e+00) | 0.50 (0.00) | 1.00e-04 (0.00e+00) | 2.88e-03" in report


def test_plan_frame_passes_the_frame_boundary_to_the_planner(monkeypatch):
    from multicup.evaluation import table1

    seen = {}

    def fake_plan(observation, affordance, gripper, config=None, T_world_tcp_current=None, *, boundary=None):
        seen["boundary"] = boundary
        return "plan"

    monkeypatch.setattr(table1, "plan", fake_plan)
    for boundary in (np.ones((2, 2), np.float32), None):
        fr = table1.EvalFrame("f", None, None, None, None, boundary=boundary)
        assert table1.plan_frame(fr, None, None) == "plan"
        assert seen["boundary"] is boundary


def test_synthetic_frames_carry_segmentation_layout_and_the_noise_free_depth(tmp_path):
    from multicup.evaluation.sources import synthetic_frames
    from tests.training.test_training import write_scenes

    paths = write_scenes(tmp_path / "s", n=2)
    meta = json.loads(paths[1].with_suffix(".json").read_text())
    paths[1].with_suffix(".json").write_text(json.dumps(meta | {"layout": "packed"}))
    ones = lambda depth, K, T: np.ones(depth.shape, np.float32)  # noqa: E731
    sensed = synthetic_frames(tmp_path / "s", ones, "test", boundary_fn=lambda depth, K, T: depth * 0 + 0.25)
    clean = synthetic_frames(tmp_path / "s", ones, "test", noise_free=True)
    assert [f.layout for f in sensed] == ["drop", "packed"]  # no "layout" in the metadata: drop
    for p, s, c in zip(paths, sensed, clean, strict=True):
        arrays = np.load(p)
        np.testing.assert_array_equal(s.segmentation, arrays["segmentation"])
        np.testing.assert_array_equal(s.surface_depth, arrays["depth_clean"])
        np.testing.assert_array_equal(s.observation.depth, arrays["depth"])
        np.testing.assert_array_equal(c.observation.depth, arrays["depth_clean"])
        assert (s.boundary == 0.25).all() and c.boundary is None


def test_evaluate_synthetic_end_to_end(tmp_path):
    """Generated scenes through ``multicup evaluate --dataset synthetic --noise-free``: per-grasp object
    counts, layouts, the new sections and keys; the Table 1 sections as before."""
    from multicup.cli import main

    assert main(["scenes", "generate", "--n", "3", "--seed", "5", "--out", str(tmp_path / "s")]) == 0
    out = tmp_path / "ev"
    assert main(["evaluate", "--dataset", "synthetic", "--path", str(tmp_path / "s"), "--gripper", "two-cup",
                 "--noise-free", "--out", str(out)]) == 0
    data = json.loads((out / "results.json").read_text())
    assert [r["dataset"] for r in data["results"]] == ["synthetic", NOISE_FREE]
    for r in data["results"]:
        assert set(r["layouts"].values()) == {"drop"} and len(r["layouts"]) == 3
        grasps = [g for g in r["grasps"] if g["rank"] >= 0]
        assert grasps and all("objects" in g for g in grasps)
        for g in grasps:
            o = g["objects"]
            assert o["claimed"] == g["n_objects"] and len(o["labels_centre"]) == g["n_active"]
            assert o["agree_footprint"] == (o["true_objects_footprint"] == g["n_objects"])
    assert {(c["dataset"], c["layout"], c["mode"]) for c in data["object_counts"]} == {
        (d, "drop", m) for d in ("synthetic", NOISE_FREE) for m in ("paper", "refined")}
    report = (out / "report.md").read_text()
    assert "## Against the issue's figures" not in report and "reached" not in report  # (targets live in docs)
    for title in ("## paper-faithful", "## ours (default planner, refined)",
                  "## Against the noise-free surface", "## The paper's condition: noise-free depth", "## Object counts"):
        assert title in report
    clean_cups = [c for c in data["results"][1]["cups"]]
    assert clean_cups and all(c["position_error_m_true"] == pytest.approx(c["position_error_m"]) for c in clean_cups)


def test_evaluate_scores_a_boundary_map_against_the_segmentation(tmp_path):
    """A boundary map equal to the segmentation's labels scores precision = recall = 1; frames get per-grasp
    object counts; without ``boundary_matches`` no boundary is scored."""
    from multicup.affordance.boundaries import boundary_labels
    from multicup.affordance.metrics import boundary_matches
    from multicup.evaluation.sources import synthetic_frames
    from multicup.evaluation.table1 import evaluate
    from multicup.gripper import load_gripper
    from tests.training.test_training import write_scenes

    paths = write_scenes(tmp_path / "s", n=2)
    segs = {p.stem: np.load(p)["segmentation"] for p in paths}
    exact = {"i": 0}

    def boundary_fn(depth, K, T):
        seg = segs[paths[exact["i"]].stem]
        exact["i"] += 1
        return boundary_labels(seg)

    frames = synthetic_frames(tmp_path / "s", lambda depth, K, T: np.ones(depth.shape, np.float32), "test",
                              boundary_fn=boundary_fn)
    g = load_gripper("two-cup")
    res = evaluate("synthetic", frames, [g], ["paper"], boundary_matches=boundary_matches)
    assert [b["frame"] for b in res.boundary] == [p.stem for p in paths]
    for b, fr in zip(res.boundary, frames, strict=True):
        label = boundary_labels(fr.segmentation) > 0.5
        assert b["pred"] == b["pred_matched"] == b["true"] == b["true_matched"] == int(label.sum())
        v = b["valid"]
        assert v["pred"] == v["pred_matched"] == v["true"] == v["true_matched"] == int(label[fr.observation.depth > 0].sum())
        assert 0 < v["true"] < b["true"]  # the scenes have holes
    assert all("objects" in r for r in res.grasps if r["rank"] >= 0)
    assert not evaluate("synthetic", frames, [g], ["paper"]).boundary


def test_evaluate_refuses_options_without_their_dataset(tmp_path, capsys):
    from multicup.cli import main

    assert main(["evaluate", "--dataset", "suctionnet", "--path", str(tmp_path), "--noise-free", "--out", str(tmp_path)]) == 2
    assert "--noise-free is for synthetic scenes" in capsys.readouterr().err
    assert main(["evaluate", "--dataset", "synthetic", "--path", str(tmp_path), "--synthetic-affordance", "analytic",
                 "--weights", "m.pt", "--out", str(tmp_path)]) == 2
    assert "--weights is for --synthetic-affordance model" in capsys.readouterr().err
