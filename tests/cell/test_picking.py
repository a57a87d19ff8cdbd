"""The picking cell: oracle affordance, object sets, a hand-built two-box pick, grasp variants, a small
trial end to end with its report, retry suppression and the report's ratio split (the runner and the
``simulate`` command: ``test_runner.py``)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from multicup.config import PlannerConfig
from multicup.errors import InputError
from multicup.geometry.camera import Intrinsics
from multicup.sim.object_specs import ObjectSpec

pytest.importorskip("pybullet", reason="needs pybullet (pip install multicup[sim])")

from multicup.cell.config import CellConfig  # noqa: E402
from multicup.cell.oracle import oracle_affordance  # noqa: E402
from multicup.cell.picking import PickingCell  # noqa: E402
from multicup.cell.policy import choose_grasp, make_affordance_fns  # noqa: E402
from multicup.cell.run_folder import prepare_resume  # noqa: E402
from multicup.cell.trial import TrialSpec, run_trial, trial_rng  # noqa: E402
from multicup.cell.variants import single_cup_variants, tilt_variants, yaw_variants  # noqa: E402
from multicup.evaluation.table2 import PAPER_TABLE2, summarise_table2, write_report  # noqa: E402
from multicup.outputs import read_jsonl  # noqa: E402
from multicup.sim.bullet_client import SimClient  # noqa: E402
from multicup.sim.object_sets import sample_set_object  # noqa: E402

ATTEMPT_KEYS = {"objects", "planner", "trial", "seed", "attempt", "success", "objects_picked", "active_cups", "mode",
                "failure", "sim_time_s", "compute_time_s"}
#: Small and fast: a 320 x 240 camera (fewer points per voxel, so a lower voxel threshold), few objects.
SMALL = dict(width=320, height=240, planner=PlannerConfig(voxel_point_threshold=2), frames=0)
TIMING_KEYS = ("compute_time_s", "wall_time_s", "affordance_time_s", "planning_time_s")


def _box_spec(size, mass=0.2) -> ObjectSpec:
    return ObjectSpec("box", "box", "box", tuple(size), mass, float(np.linalg.norm(size) / 2), 0.6, (0.8, 0.3, 0.2, 1.0))


# -------------------------------------------------------------------------------------------- oracle


def test_oracle_marks_the_inside_of_an_upward_face_only():
    K = Intrinsics(300.0, 300.0, 79.5, 59.5, 160, 120)
    T = np.diag([1.0, -1.0, -1.0, 1.0])
    T[2, 3] = 0.6  # camera 0.6 m above the floor, looking down
    depth = np.full((120, 160), 0.6, np.float32)
    seg = np.zeros((120, 160), np.int32)  # the bin floor
    depth[30:90, 40:120] = 0.5  # a box top 10 cm high: 60 x 80 px = 10 x 13.3 cm
    seg[30:90, 40:120] = 1
    aff = oracle_affordance(depth, seg, K, T, 0.01)
    r_px = 0.01 * 300 / 0.5  # 6 px
    assert aff.dtype == np.float32 and aff.shape == depth.shape
    assert np.all(aff[seg == 0] == 0)  # never the bin
    assert aff[60, 80] == pytest.approx(1.0, abs=0.05)  # the centre is the best
    assert aff[60, 40 + int(r_px) + 2] >= 0.6  # inside by more than a cup radius: affordable
    assert aff[60, 41] == 0 and aff[31, 80] == 0  # within a cup radius of the edge: not
    # a steep surface is not affordable
    tilted = depth.copy()
    tilted[30:90, 40:120] = 0.5 + np.linspace(0, 0.1, 80)[None, :]  # 50 deg slope
    assert oracle_affordance(tilted, seg, K, T, 0.01).max() == 0
    assert oracle_affordance(tilted, seg, K, T, 0.01, max_tilt_deg=60).max() > 0


def test_object_sets_and_mass_limit():
    rng = np.random.default_rng(0)
    fruits = [sample_set_object("fruits", rng) for _ in range(20)]
    assert {f.shape for f in fruits} <= {"sphere", "ellipsoid"}
    daily = [sample_set_object("daily", rng) for _ in range(60)]
    assert {"cylinder", "box", "mug", "bowl"} <= {d.shape for d in daily}
    light = [sample_set_object("boxes", rng, max_mass_kg=0.3) for _ in range(30)]
    assert max(b.mass_kg for b in light) <= 0.3
    # boxes and fruits come from the product catalogues, each edge within +-3 % (fruits +-8 %)
    from multicup.sim.object_sets import FRUITS, RETAIL_BOXES

    items = {b.name: b for b in RETAIL_BOXES}
    for b in light:
        ratio = np.asarray(b.size_m) / np.asarray(items[b.name].size_m)
        assert np.all((ratio >= 0.97 - 1e-9) & (ratio <= 1.03 + 1e-9))
    kinds = {k.name: k for k in FRUITS}
    for f in fruits:
        k = kinds[f.name]
        if k.shape == "sphere":
            assert k.diameter_m[0] <= f.size_m[0] <= k.diameter_m[1] and len(set(f.size_m)) == 1
        else:
            assert np.allclose(np.asarray(f.size_m) / np.asarray(k.axes_m), f.size_m[0] / k.axes_m[0])
        assert f.mass_kg == pytest.approx(math.pi / 6 * np.prod(f.size_m) * k.density)
    # 50 cartons fit in the bin at once (as in the paper): their volumes sum to under half the bin's
    boxes = [sample_set_object("boxes", rng) for _ in range(50)]
    assert sum(np.prod(b.size_m) for b in boxes) < 0.5 * 0.6 * 0.4 * 0.2
    with pytest.raises(InputError):
        sample_set_object("cars", rng)
    cfg = CellConfig()
    assert cfg.n_objects == 50 and CellConfig(objects="daily").n_objects == 51
    assert cfg.mass_limit_kg(cfg.load_gripper()) == pytest.approx(60_000 * math.pi * 1e-4 / (2 * 9.81))
    with pytest.raises(ValidationError):
        CellConfig(objectz="boxes")  # typo in a key


# ------------------------------------------------------------------------------------- hand-built


def test_two_boxes_are_picked_in_one_multi_cup_attempt():
    cfg = CellConfig(objects="boxes", count=2, noise=False, frames=0)
    with SimClient() as client:
        cell = PickingCell(client, cfg, cfg.load_gripper())
        spec = _box_spec((0.06, 0.06, 0.05))
        cell.add_object(spec, (0.0, -0.031, 0.025), index=0)
        cell.add_object(spec, (0.0, 0.031, 0.025), index=1)
        for _ in range(60):
            client.p.stepSimulation(physicsClientId=client.id)
        holder: dict = {}
        rec, grasp = choose_grasp(cell, "multi", make_affordance_fns(cell, "oracle", holder), holder)
        assert grasp is not None and grasp.mode == "multi" and grasp.n_objects == 2
        assert rec["compute_time_s"] > 0 and rec["candidates"] >= 1
        t0 = cell.sim_time_s
        out = cell.execute(grasp)
        assert out.success and out.failure is None
        assert sorted(out.delivered) == [0, 1]
        assert out.sealed_cups == [True, True]
        assert cell.objects == []
        assert out.sim_time_s == pytest.approx(cell.sim_time_s - t0)
        assert 3.0 < out.sim_time_s < 10.0


def test_yaw_variants_keep_the_active_cup_in_place():
    import multicup
    from multicup.types import Grasp

    g = multicup.load_gripper("two-cup")
    R = np.eye(3)
    tcp = np.array([0.1, 0.0, 0.05])
    grasp = Grasp("single", tcp, R, tcp + g.cups @ R.T, np.array([True, False]), 1, (), 1.0)
    variants = yaw_variants(grasp, g.cups)
    assert len(variants) == 11  # +-30 ... +-150, 180
    for v in variants:
        np.testing.assert_allclose(v.cup_centers[0], grasp.cup_centers[0], atol=1e-12)
        np.testing.assert_allclose(v.rotation[:, 2], R[:, 2], atol=1e-12)
    assert max(np.linalg.norm(v.position - tcp) for v in variants) == pytest.approx(0.05)


def test_tilt_variants_keep_the_active_cup_and_tilt_the_axis_by_the_angle():
    import multicup
    from multicup.types import Grasp

    g = multicup.load_gripper("two-cup")
    R = np.eye(3)
    tcp = np.array([0.1, 0.0, 0.05])
    grasp = Grasp("single", tcp, R, tcp + g.cups @ R.T, np.array([False, True]), 1, (), 1.0)
    tilted = tilt_variants(grasp, g.cups, 10.0)
    assert len(tilted) == 8
    for v in tilted:
        np.testing.assert_allclose(v.cup_centers[1], grasp.cup_centers[1], atol=1e-12)
        np.testing.assert_allclose(v.rotation.T @ v.rotation, np.eye(3), atol=1e-12)
        assert math.degrees(math.acos(v.rotation[2, 2])) == pytest.approx(10.0)
        np.testing.assert_allclose(v.cup_centers, v.position + g.cups @ v.rotation.T, atol=1e-12)
    # the tilts point all round: their axes' horizontal parts span 8 directions
    az = sorted(round(math.degrees(math.atan2(v.rotation[1, 2], v.rotation[0, 2]))) % 360 for v in tilted)
    assert az == [0, 45, 90, 135, 180, 225, 270, 315]
    assert len(single_cup_variants(grasp, g.cups, 10.0)) == 11 + 8 * 12
    assert len(single_cup_variants(grasp, g.cups, 0.0)) == 11


# ------------------------------------------------------------------------------------- end to end


@pytest.mark.slow
def test_small_trial_end_to_end_writes_a_valid_report(tmp_path):
    from multicup.outputs import append_jsonl

    cfg = CellConfig(objects="boxes", count=3, **SMALL)
    out = tmp_path / "run"
    prepare_resume(out, {"format": "test", "seed": 0, "settings": {"gripper": cfg.gripper}})
    for planner in ("single", "multi"):
        res = run_trial(TrialSpec(planner, 0, 0, cfg), lambda r: append_jsonl(out / "attempts.jsonl", r),
                        frames_dir=out / "frames")
        append_jsonl(out / "trials.jsonl", res.summary())
        assert res.attempts >= 1 and res.picked >= 1 and res.sim_time_s > 0
    attempts = read_jsonl(out / "attempts.jsonl")
    assert attempts and all(ATTEMPT_KEYS <= set(a) for a in attempts)
    assert all(a["failure"] is None or isinstance(a["failure"], str) for a in attempts)
    path = write_report(out)
    text = path.read_text()
    assert "| Boxes | Single-object grasping |" in text and "| Boxes | Multiple-object grasping |" in text
    assert "| 59 | 50 | 85% | 468 |" in text  # the paper's numbers beside ours
    assert "Multi / single PPH ratio" in text and "## Failures" in text
    assert "## Where the ratio comes from" in text
    assert "| 0.85, 1.39 | 1.64 | 6.52, 7.39 | 0.88 | 1.45 |" in text  # the paper's boxes row of the split
    assert list((out / "frames").glob("*.png"))
    stats = summarise_table2(read_jsonl(out / "trials.jsonl"), attempts)
    for planner in ("single", "multi"):
        st = stats[("boxes", planner)]
        assert st["attempts"] == sum(a["executed"] for a in attempts if a["planner"] == planner)
        assert 0 <= st["success_rate"] <= 1 and st["pph"] > 0
    assert set(PAPER_TABLE2) == {(o, p) for o in ("boxes", "fruits", "daily") for p in ("single", "multi")}


def test_trial_streams_do_not_depend_on_the_planner():
    a = trial_rng(0, 1, "boxes", 0).random(3)
    b = trial_rng(0, 1, "boxes", 0).random(3)
    c = trial_rng(0, 2, "boxes", 0).random(3)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_retry_suppression_blanks_only_the_failed_region_of_a_smooth_map():
    """A network's map is small but positive everywhere: the region blanked after a failure is the
    affordable (> threshold) region near the failed cups, not everything above 0."""
    import multicup.datasets.procedural as P
    from multicup.cell.policy import _suppress_near

    s = P.two_boxes_scene()
    obs = s.observation
    aff = np.where(s.affordance > 0.5, 0.9, 0.01).astype(np.float32)  # a network-like floor of 0.01
    cloud = obs.intrinsics.unproject(obs.depth)
    world = cloud @ obs.T_world_camera[:3, :3].T + obs.T_world_camera[:3, 3]
    boxes = [m for m in (s.segmentation == k for k in np.unique(s.segmentation)) if (aff[m] > 0.5).any()]
    assert len(boxes) == 2
    failed = world[boxes[0] & (aff > 0.5)].mean(axis=0)[None]
    out = _suppress_near(aff, obs, failed, 0.02, threshold=0.5)
    assert out[boxes[0] & (aff > 0.5)].max() == 0.0  # the failed box's region is blanked
    assert np.array_equal(out[boxes[1]], aff[boxes[1]])  # the other box keeps its affordance
    assert (_suppress_near(aff, obs, failed, 0.02, threshold=0.0) > 0.5).sum() == 0  # (the old > 0 rule blanked it all)


def test_ratio_decomposition_is_exact_and_reads_the_paper_table():
    from multicup.evaluation.table2 import paper_decomposition, ratio_decomposition

    single = {"picked": 50, "attempts": 60, "sim_time_s": 330.0, "compute_time_s": 30.0}
    multi = {"picked": 50, "attempts": 40, "sim_time_s": 260.0, "compute_time_s": 20.0}
    d = ratio_decomposition(single, multi)
    pph = lambda st: 3600.0 * st["picked"] / (st["sim_time_s"] + st["compute_time_s"])  # noqa: E731
    assert d["ratio"] == pytest.approx(pph(multi) / pph(single))
    assert d["objects_factor"] == pytest.approx(60 / 40) and d["time_factor"] == pytest.approx(6.0 / 7.0)
    # the paper's fruits: 50 fruits in 64 / 33 attempts at 472 / 779 PPH
    pf = paper_decomposition("fruits")
    assert pf["per_attempt"] == pytest.approx((50 / 64, 50 / 33))
    assert pf["ratio"] == pytest.approx(779 / 472)
    assert pf["seconds"][0] == pytest.approx(3600 * 50 / (472 * 64))
    assert paper_decomposition("boxes")["objects_factor"] == pytest.approx(59 / 36)  # 50/36 over 50/59
    assert paper_decomposition("daily")["per_attempt"] == pytest.approx((51 / 56, 51 / 53))
    # a planner without attempts (three empty captures) gives NaN, not a crash
    empty = ratio_decomposition(single, dict(multi, attempts=0, picked=0))
    assert math.isnan(empty["ratio"])
    from multicup.evaluation.table2 import _split_cells

    assert _split_cells(empty) == "- | - | - | - | -"  # and the report shows dashes
