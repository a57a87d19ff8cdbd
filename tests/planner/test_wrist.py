"""The wrist's yaw range: every grasp turned by the gripper's symmetry into the equivalent pose inside it,
with the same physical cups switched on."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import multicup
from multicup.datasets.procedural import bin_scene
from multicup.errors import ConfigError
from multicup.gripper import GripperSpec, load_gripper, with_yaw_range
from multicup.io.plan_document import plan_document
from multicup.planner.wrist import into_yaw_range, tcp_yaw_deg, turn_grasp
from multicup.types import Grasp, SealReport

RING6 = GripperSpec(name="ring6", cup_radius_m=0.01,
                    cups_m=[(0.04 * math.cos(k * math.pi / 3), 0.04 * math.sin(k * math.pi / 3), 0.0) for k in range(6)])


def _rot(yaw_deg: float, tilt_deg: float = 0.0) -> np.ndarray:
    """A gripper frame whose axis is world +z tilted about x by ``tilt_deg``, turned by ``yaw_deg``."""
    a, t = math.radians(yaw_deg), math.radians(tilt_deg)
    Rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1.0]])
    Rx = np.array([[1.0, 0, 0], [0, math.cos(t), -math.sin(t)], [0, math.sin(t), math.cos(t)]])
    return Rx @ Rz


def _grasp(gripper: GripperSpec, R: np.ndarray, active: np.ndarray, seal: bool = False) -> Grasp:
    P = np.array([0.1, -0.05, 0.02])
    K = gripper.n_cups
    labels = tuple(int(k) for k in np.flatnonzero(active))  # (the cup's own index as its object: traceable)
    rep = SealReport(tuple(float(k) / 10 for k in range(K)), tuple(f"r{k}" for k in range(K)),
                     tuple(float(k) / 20 for k in range(K)), 1.5, 0.9, (K - 1,)) if seal else None
    return Grasp("multi", P, R, P + gripper.cups @ R.T, active, len(set(labels)), labels, 1.0, seal=rep)


@pytest.mark.parametrize("gripper", [load_gripper("two-cup"), load_gripper("four-cup"), RING6], ids=lambda g: g.name)
def test_every_yaw_turns_into_the_range_with_the_same_cups(gripper):
    rng = np.random.default_rng(0)
    g90 = with_yaw_range(gripper, (-90, 90))
    assert g90.yaw_range_deg == (-90.0, 90.0)
    for _ in range(60):
        R = _rot(rng.uniform(-180, 180), rng.uniform(0, 20))
        active = rng.random(gripper.n_cups) < 0.6
        active[rng.integers(gripper.n_cups)] = True
        g = _grasp(gripper, R, active)
        t = into_yaw_range(g, g90)
        assert t.yaw_in_range and -90 - 1e-9 <= tcp_yaw_deg(t.rotation) <= 90 + 1e-9
        assert np.allclose(t.position, g.position) and np.allclose(t.rotation[:, 2], g.rotation[:, 2])
        # the cups of the turned pose are where the gripper's cups are, and the same places are switched on
        assert np.allclose(t.cup_centers, t.position + gripper.cups @ t.rotation.T)
        on = lambda x: sorted(map(tuple, np.round(x.cup_centers[x.active_cups], 9)))  # noqa: E731
        assert on(t) == on(g)
        assert sorted(t.contact_labels) == sorted(g.contact_labels)
        src = {tuple(np.round(c, 9)): k for k, c in enumerate(g.cup_centers)}
        assert list(t.contact_labels) == [src[tuple(np.round(c, 9))] for c in t.cup_centers[t.active_cups]]
        if tcp_yaw_deg(g.rotation) < 89 and tcp_yaw_deg(g.rotation) > -89:
            assert t.yaw_turn_deg == 0.0 and t.rotation is g.rotation  # a pose inside stays as planned


def test_the_known_answers_of_the_two_cup_gripper():
    two = load_gripper("two-cup")
    assert [(round(math.degrees(a)), p.tolist()) for a, p in two.cup_permutations()] == [(0, [0, 1]), (180, [1, 0])]
    four = load_gripper("four-cup")
    assert [round(math.degrees(a)) for a, _ in four.cup_permutations()] == [0, 90, 180, 270]
    assert [round(math.degrees(a)) for a, _ in RING6.cup_permutations()] == [0, 60, 120, 180, 240, 300]
    g = _grasp(two, _rot(150.0), np.array([True, False]))
    yaw0 = tcp_yaw_deg(g.rotation)
    t = into_yaw_range(g, with_yaw_range(two, (-90, 90)))
    assert t.yaw_turn_deg == 180.0 and t.active_cups.tolist() == [False, True]
    assert abs(((tcp_yaw_deg(t.rotation) - yaw0 + 180) % 360) - 180) == pytest.approx(180.0)
    doc = multicup.Plan("multi", t, [], {}, {"total": 1.0}, "two-cup", np.eye(4)).to_dict()
    assert doc["best"]["active_cups"] == [False, True]


def test_a_range_no_equivalent_fits_keeps_the_nearest_and_says_so():
    two = with_yaw_range(load_gripper("two-cup"), (-20, 20))  # 40 deg: a two-cup gripper has poses 180 apart
    outside = 0
    for yaw in range(-180, 180, 15):
        t = into_yaw_range(_grasp(two, _rot(float(yaw)), np.array([True, True])), two)
        a = tcp_yaw_deg(t.rotation)
        assert t.yaw_in_range == (-20 <= a <= 20)
        outside += not t.yaw_in_range
    assert outside > 0


def test_the_seal_check_follows_its_cups():
    four = load_gripper("four-cup")
    g = _grasp(four, _rot(170.0), np.array([True, True, False, True]), seal=True)
    t = turn_grasp(g, math.pi / 2, four.cup_permutations()[1][1])
    perm = four.cup_permutations()[1][1]
    assert t.seal.scores == tuple(g.seal.scores[p] for p in perm)
    assert t.seal.reasons == tuple(g.seal.reasons[p] for p in perm)
    old_off = g.seal.switched_off[0]
    assert t.seal.switched_off == (int(np.flatnonzero(perm == old_off)[0]),)


def test_plans_of_a_bin_keep_every_grasp_in_the_range(tmp_path):
    s = bin_scene(seed=0)
    for name in ("two-cup", "four-cup"):
        plain = multicup.plan(s.observation, s.affordance, name)
        ranged = multicup.plan(s.observation, s.affordance, with_yaw_range(load_gripper(name), (-90, 90)))
        a, b = [plain.best, *plain.alternatives], [ranged.best, *ranged.alternatives]
        assert len(a) == len(b) > 1
        for x, y in zip(a, b, strict=True):
            assert y.yaw_in_range and -90 - 1e-9 <= tcp_yaw_deg(y.rotation) <= 90 + 1e-9
            assert np.allclose(x.position, y.position)
            assert sorted(map(tuple, np.round(x.cup_centers[x.active_cups], 9))) == \
                sorted(map(tuple, np.round(y.cup_centers[y.active_cups], 9)))
        doc = plan_document(ranged, with_yaw_range(load_gripper(name), (-90, 90)))
        assert all(-90 - 1e-6 <= g["robot"]["tcp_mm_euler_zyx_deg"]["a"] <= 90 + 1e-6 and g["robot"]["yaw_in_range"]
                   for g in [doc["best"], *doc["alternatives"]])
        json.dumps(doc)


@pytest.mark.parametrize("bad", [(90, -90), (-200, 10), ("a", 1), (1,)])
def test_a_bad_range_is_one_line(bad):
    with pytest.raises(ConfigError, match="yaw"):
        with_yaw_range(load_gripper("two-cup"), bad)


def test_the_cli_takes_a_yaw_range(tmp_path, capsys):
    from multicup.cli import main
    from tests.conftest import write_frame_files

    d = write_frame_files(tmp_path)
    base = ["plan", "--depth", str(d / "depth.npy"), "--intrinsics", str(d / "K.txt"), "--affordance", str(d / "aff.npy")]
    assert main([*base, "--out", str(tmp_path / "a"), "--yaw-range=-30,30"]) == 0
    doc = json.loads((tmp_path / "a" / "plan.json").read_text())
    for g in [doc["best"], *doc["alternatives"]]:
        assert g["robot"]["yaw_in_range"] == (-30 - 1e-6 <= g["robot"]["tcp_mm_euler_zyx_deg"]["a"] <= 30 + 1e-6)
    capsys.readouterr()
    assert main([*base, "--out", str(tmp_path / "b"), "--yaw-range", "40,-40"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "yaw_range_deg" in err and not (tmp_path / "b").exists()
