"""The ``packed-boxes`` object set: its packed bins (pure plans), placing one in the cell (deterministic,
flush, inside the bin), a short trial end to end with its report, and the streams of the older sets
(unchanged by the new set)."""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest

from multicup.config import PlannerConfig
from multicup.errors import InputError

pytest.importorskip("pybullet", reason="needs pybullet (pip install multicup[sim])")

from multicup.cell.config import DEFAULT_COUNTS, OBJECT_SETS, CellConfig  # noqa: E402
from multicup.cell.picking import PickingCell  # noqa: E402
from multicup.cell.run_folder import prepare_resume  # noqa: E402
from multicup.cell.trial import TrialSpec, packed_waves, run_trial, trial_rng  # noqa: E402
from multicup.evaluation.table2 import write_report  # noqa: E402
from multicup.outputs import append_jsonl, read_jsonl  # noqa: E402
from multicup.sim.bullet_client import SimClient  # noqa: E402
from multicup.sim.object_sets import (  # noqa: E402
    PACKED_BOXES_PACKING,
    plan_packed_boxes,
    sample_set_object,
    set_catalog,
)
from multicup.sim.packing import plan_packing, separation  # noqa: E402
from multicup.sim.world import BinSpec  # noqa: E402

#: Small and fast: a 320 x 240 camera (fewer points per voxel, so a lower voxel threshold), no frames.
SMALL = dict(width=320, height=240, planner=PlannerConfig(voxel_point_threshold=2), frames=0)
#: How much settling may open a planned gap, metres: Bullet keeps two convex hulls about 2 mm apart (their
#: collision margins), so a gap planned at 0.5 mm settles at about 1.9 mm.
SETTLE_TOLERANCE_M = 0.0025
#: The packed layout's largest planned gap (``PackingConfig.gap_range_m``) and the overlap or opening that
#: solver jitter may add to it, metres.
PLAN_GAP_MAX_M = 0.003
JITTER_M = 0.0005


def _cell_bin() -> BinSpec:
    cfg = CellConfig(objects="packed-boxes")
    with SimClient() as client:
        return PickingCell(client, cfg, cfg.load_gripper()).bin


def _placed(seed: int, trial: int = 0):
    """Place wave 0 of a packed-boxes trial in a fresh cell; returns (plan, positions (M, 3), quats (M, 4),
    whether each box lies in the bin, the bin)."""
    cfg = CellConfig(objects="packed-boxes", affordance="oracle", **SMALL)
    gripper = cfg.load_gripper()
    with SimClient() as client:
        cell = PickingCell(client, cfg, gripper)
        plan = packed_waves(seed, trial, "packed-boxes", cell.bin, cfg.n_objects,
                            max_mass_kg=cfg.mass_limit_kg(gripper))[0]
        cell.place(plan.specs, range(len(plan.specs)), plan.positions, plan.quaternions_xyzw)
        assert [o.id for o in cell.objects] == list(range(1, len(plan.specs) + 1))
        poses = [client.p.getBasePositionAndOrientation(o.body_id, physicsClientId=client.id) for o in cell.objects]
        inside = [cell.in_bin(cell.position(o.body_id)) for o in cell.objects]
        return plan, np.array([p for p, _ in poses]), np.array([q for _, q in poses]), inside, cell.bin


def _footprint(size_m, xy, quaternion_xyzw) -> np.ndarray:
    """Corners (4, 2) of a box's footprint, world metres, at its yaw."""
    x, y, z, w = quaternion_xyzw
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    hx, hy = size_m[0] / 2, size_m[1] / 2
    c, s = math.cos(yaw), math.sin(yaw)
    corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    return corners @ np.array([[c, s], [-s, c]]) + np.asarray(xy)[:2]


def _gap(a: np.ndarray, b: np.ndarray) -> float:
    """Face-to-face gap of two convex footprints (4, 2) along x or y (whichever side they face), metres;
    negative = overlap; ``inf`` when they face each other along neither axis."""
    gaps = [-separation(a, b, axis) for axis in (0, 1)] + [-separation(b, a, axis) for axis in (0, 1)]
    facing = [g for g in gaps if g < math.inf]
    return max(facing) if facing else math.inf


# ------------------------------------------------------------------------------------------- plans


def test_packed_waves_are_deterministic_liftable_boxes_that_add_up_to_the_count():
    bin_spec = _cell_bin()
    a = packed_waves(3, 0, "packed-boxes", bin_spec, 50, max_mass_kg=0.96)
    b = packed_waves(3, 0, "packed-boxes", bin_spec, 50, max_mass_kg=0.96)
    assert sum(len(p.specs) for p in a) == 50
    assert len(a) == len(b) and all(np.array_equal(p.positions, q.positions) and p.specs == q.specs
                                    for p, q in zip(a, b, strict=True))
    other = packed_waves(3, 1, "packed-boxes", bin_spec, 50, max_mass_kg=0.96)
    assert not np.array_equal(a[0].positions[:3], other[0].positions[:3])  # trials differ
    for plan in a:
        assert plan.params["kind"] == "boxes" and {s.shape for s in plan.specs} == {"box"}
        assert max(s.mass_kg for s in plan.specs) <= 0.96
        # each wave is the start of the untruncated plan of its stream
    full = plan_packed_boxes(trial_rng(3, 0, "packed-boxes", 2, 0), bin_spec, max_mass_kg=0.96)
    np.testing.assert_array_equal(full.positions[: len(a[0].specs)], a[0].positions)
    # wave_size caps every bin; the last one takes what is left of the count
    capped = packed_waves(3, 0, "packed-boxes", bin_spec, 7, wave_size=3)
    assert [len(p.specs) for p in capped] == [3, 3, 1]


def test_a_plan_with_a_box_over_the_mass_limit_is_drawn_again_whole():
    bin_spec = _cell_bin()
    limit = 0.3  # about one default plan in six has a heavier box
    heavy = lambda plan: max(x.mass_kg for x in plan.specs) > limit  # noqa: E731
    seed = next(s for s in range(200) if heavy(plan_packed_boxes(np.random.default_rng(s), bin_spec)))
    plan = plan_packed_boxes(np.random.default_rng(seed), bin_spec, max_mass_kg=limit)
    assert not heavy(plan)
    # the first plan from the same generator that passes, drawn after the heavy one(s)
    rng = np.random.default_rng(seed)
    again = plan_packing(rng, bin_spec, PACKED_BOXES_PACKING)
    while heavy(again):
        again = plan_packing(rng, bin_spec, PACKED_BOXES_PACKING)
    np.testing.assert_array_equal(plan.positions, again.positions)
    with pytest.raises(InputError, match="max_object_mass_kg"):
        plan_packed_boxes(np.random.default_rng(0), bin_spec, max_mass_kg=0.011, max_draws=3)
    with pytest.raises(InputError, match="max_mass_kg"):
        plan_packed_boxes(np.random.default_rng(0), bin_spec, max_mass_kg=0.0)


def test_packed_set_refuses_per_object_draws_and_model_folders(tmp_path):
    with pytest.raises(InputError, match="plan_packed_boxes"):
        sample_set_object("packed-boxes", np.random.default_rng(0))
    with pytest.raises(InputError, match="objects_dir"):
        set_catalog("packed-boxes", tmp_path)
    with pytest.raises(InputError, match="objects"):
        packed_waves(0, 0, "boxes", BinSpec(), 5)


# ------------------------------------------------------------------------------------------- filling


@pytest.mark.parametrize("seed", [1, 3])  # two layers and a 2.4 mm gap; one layer and a 0.5 mm gap
def test_a_placed_packed_bin_is_deterministic_flush_and_inside_the_bin(seed):
    plan, pos, quat, inside, bin_spec = _placed(seed)
    plan2, pos2, quat2, _, _ = _placed(seed)
    np.testing.assert_array_equal(pos, pos2)  # same seed: the same settled poses, bit for bit
    np.testing.assert_array_equal(quat, quat2)
    assert all(inside)
    m = len(plan.specs)
    assert m >= 3
    # the boxes stay where they were placed: no toppling, no sliding
    assert np.abs(pos[:, :2] - plan.positions[:, :2]).max() < 0.005
    assert np.abs(pos[:, 2] - plan.positions[:, 2]).max() < 0.005
    ix, iy, _ = bin_spec.inner_size_m
    gap = plan.params["gap_m"]
    assert 0.0 <= gap <= 0.003
    nearest = []
    for i in range(m):
        fi = _footprint(plan.specs[i].size_m, pos[i], quat[i])
        assert np.all(np.abs(fi[:, 0]) <= ix / 2) and np.all(np.abs(fi[:, 1]) <= iy / 2)  # inside the walls
        same_layer = [j for j in range(m) if j != i and abs(pos[j, 2] - pos[i, 2]) < 0.5 * plan.specs[i].size_m[2]]
        gaps = [_gap(fi, _footprint(plan.specs[j].size_m, pos[j], quat[j])) for j in same_layer]
        assert min(gaps, default=math.inf) > -JITTER_M  # no two boxes overlap
        nearest.append(min(gaps, default=math.inf))
    # every box of a layer with others has a neighbour flush against it: the plan's gap, plus settling
    finite = [g for g in nearest if g < math.inf]
    assert finite and max(finite) <= min(gap + SETTLE_TOLERANCE_M, PLAN_GAP_MAX_M + JITTER_M)


# ------------------------------------------------------------------------------------------- a trial


@pytest.mark.slow
def test_short_packed_trial_refills_the_bin_and_reports_the_set(tmp_path):
    cfg = CellConfig(objects="packed-boxes", count=4, wave_size=2, affordance="oracle", noise=False, **SMALL)
    out = tmp_path / "run"
    prepare_resume(out, {"format": "test", "seed": 5, "settings": {"gripper": cfg.gripper}})
    cleared = 0
    for planner in ("single", "multi"):
        res = run_trial(TrialSpec(planner, 0, 5, cfg), lambda r: append_jsonl(out / "attempts.jsonl", r))
        append_jsonl(out / "trials.jsonl", res.summary())
        cleared += int(res.cleared)
        assert res.objects == "packed-boxes" and res.count == 4 and res.waves == 2 and res.stuck_waves == 0
        assert res.attempts >= 1 and 1 <= res.picked <= 4 and res.sim_time_s > 0
        assert res.stop_reason in ("cleared", "consecutive_failures", "no_grasp", "max_attempts")
        if res.cleared:  # the second bin was placed once the first was empty
            assert res.picked == 4 and {r["wave"] for r in res.records} == {0, 1}
    assert cleared >= 1  # the refill ran at least once (both planners clear these four boxes)
    text = write_report(out).read_text()
    assert "| Packed boxes | Single-object grasping |" in text
    assert "| – | – | – | – |" in text  # no paper numbers beside the new set
    assert "| Packed boxes | single | " in text
    assert len(read_jsonl(out / "trials.jsonl")) == 2


# ------------------------------------------------------------------------------------------- old sets


def test_the_older_sets_keep_their_streams_and_counts():
    # the new set went last, so each older set keeps its index in the trial streams (boxes 0, fruits 1,
    # daily 2) and the first objects of its trials are the ones the code drew before the set existed
    assert OBJECT_SETS[:3] == ("boxes", "fruits", "daily") and OBJECT_SETS[-1] == "packed-boxes"
    assert DEFAULT_COUNTS == {"boxes": 50, "fruits": 50, "daily": 51, "packed-boxes": 50}
    for index, objects in enumerate(("boxes", "fruits", "daily")):
        for seed, trial in ((0, 0), (100, 3)):
            before = np.random.default_rng([seed, trial, index, 0])
            now = trial_rng(seed, trial, objects, 0)
            assert [sample_set_object(objects, before, max_mass_kg=0.96) for _ in range(5)] == [
                sample_set_object(objects, now, max_mass_kg=0.96) for _ in range(5)]
            np.testing.assert_array_equal(np.random.default_rng([seed, trial, index, 2, 0]).random(4),
                                          trial_rng(seed, trial, objects, 2, 0).random(4))


def test_simulate_command_offers_the_packed_set():
    from multicup.cli import simulate

    p = argparse.ArgumentParser(prog="multicup")
    simulate.register(p.add_subparsers(dest="command", required=True))
    args = p.parse_args(["simulate", "--objects", "boxes", "packed-boxes", "--out", "x"])
    configs = simulate.cell_configs(args)
    assert list(configs) == ["boxes", "packed-boxes"] and configs["packed-boxes"].n_objects == 50
