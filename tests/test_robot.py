"""The robot's conventions (multicup.robot): known-answer poses, Euler angles, the flange, the bitmask."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import multicup
from multicup.cli import main
from multicup.datasets.procedural import two_boxes_scene
from multicup.geometry.rotations import euler_zyx_deg, rotation_to_quaternion_xyzw, rpy_matrix
from multicup.gripper import gripper_from_dict, load_gripper
from multicup.io.plan_document import plan_document
from multicup.robot import active_cups_bitmask, flange_pose, robot_fields, tcp_z_approach
from multicup.types import Grasp


def _grasp(R=np.eye(3), p=(0.1, 0.2, 0.3), active=(True, True)) -> Grasp:
    cups = np.array([[0.025, 0, 0], [-0.025, 0, 0]]) @ np.asarray(R).T + np.asarray(p)
    return Grasp("multi", np.asarray(p, float), np.asarray(R, float), cups, np.array(active), 2, (0, 1), 0.0)


def _gripper(**kw):
    return gripper_from_dict(dict(name="t", cups_m=[[0.025, 0, 0], [-0.025, 0, 0]], cup_radius_m=0.01, **kw))


def test_a_top_down_grasp_in_the_robot_convention():
    # the planner's frame: axis z up, out of a level surface; the robot's TCP approaches along +z: down
    g = _grasp()
    Tz = tcp_z_approach(g)
    np.testing.assert_allclose(Tz[:3, :3], np.diag([1.0, -1.0, -1.0]))
    np.testing.assert_allclose(Tz[:3, 3], [0.1, 0.2, 0.3])
    r = robot_fields(g, _gripper())
    e = r["tcp_mm_euler_zyx_deg"]
    np.testing.assert_allclose([e["x"], e["y"], e["z"]], [100.0, 200.0, 300.0])
    np.testing.assert_allclose([e["a"], e["b"], abs(e["c"])], [0.0, 0.0, 180.0], atol=1e-9)
    np.testing.assert_allclose(r["tcp_z_approach"]["quaternion_xyzw"], [1.0, 0.0, 0.0, 0.0], atol=1e-12)
    # without a flange offset the flange is the TCP
    np.testing.assert_allclose(r["flange"]["position"], [0.1, 0.2, 0.3])
    assert r["active_cups_bitmask"] == 3 and "active_channels" not in r


def test_the_flange_sits_back_along_the_approach():
    gr = _gripper(flange={"tcp_xyz_m": [0.0, 0.0, 0.15]}, cup_channels=["DO3", "DO4"])
    g = _grasp(active=(False, True))
    T = flange_pose(g, gr)
    np.testing.assert_allclose(T[:3, 3], [0.1, 0.2, 0.45])  # 150 mm above a top-down TCP
    np.testing.assert_allclose(T[:3, :3], np.diag([1.0, -1.0, -1.0]))
    r = robot_fields(g, gr)
    assert r["active_cups_bitmask"] == 2 and r["active_channels"] == ["DO4"]
    # a TCP turned 90 deg about the flange's z: the flange turns back by as much
    gr90 = _gripper(flange={"tcp_xyz_m": [0.0, 0.0, 0.15], "tcp_rpy_deg": [0.0, 0.0, 90.0]})
    T90 = flange_pose(g, gr90)
    np.testing.assert_allclose(T90[:3, 3], [0.1, 0.2, 0.45], atol=1e-12)
    np.testing.assert_allclose(T90[:3, :3] @ rpy_matrix(0, 0, 90), np.diag([1.0, -1.0, -1.0]), atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(a=st.floats(-179, 179), b=st.floats(-89, 89), c=st.floats(-179, 179))
def test_euler_zyx_round_trip(a, b, c):
    R = rpy_matrix(c, b, a)
    np.testing.assert_allclose(euler_zyx_deg(R), (a, b, c), atol=1e-6)


def test_gimbal_lock_gives_c_zero():
    a, b, c = euler_zyx_deg(rpy_matrix(0.0, 90.0, 30.0))
    assert c == 0.0 and b == pytest.approx(90.0)
    np.testing.assert_allclose(rpy_matrix(c, b, a), rpy_matrix(0.0, 90.0, 30.0), atol=1e-9)


def test_bitmask():
    assert active_cups_bitmask([True, False, True, True]) == 13
    assert active_cups_bitmask([False, False]) == 0


@pytest.mark.parametrize("kw, text", [
    (dict(cup_channels=["a"]), "one per cup"),
    (dict(cup_channels=["a", "a"]), "distinct"),
    (dict(flange={"tcp_xyz_m": [0, 0, 15.0]}), "within 2 m"),
    (dict(flange={"tcp_rpy": [0, 0, 1]}), "tcp_rpy"),
])
def test_bad_flange_or_channels_are_config_errors(kw, text):
    with pytest.raises(multicup.errors.ConfigError, match=text):
        _gripper(**kw)


def test_plan_document_gives_every_grasp_its_robot_pose():
    s = two_boxes_scene()
    gr = load_gripper("two-cup")
    p = multicup.plan(s.observation, s.affordance, gr)
    doc = plan_document(p, gr, {"x": 1})
    assert list(doc)[-2:] == ["x", "objects"]
    for d, g in zip([doc["best"], *doc["alternatives"]], [p.best, *p.alternatives], strict=True):
        z = np.asarray(d["robot"]["tcp_z_approach"]["rotation"])[:, 2]
        np.testing.assert_allclose(z, -g.axis, atol=1e-12)
        assert d["robot"]["active_cups_bitmask"] == active_cups_bitmask(g.active_cups)


def test_the_batched_robot_fields_equal_the_literal_per_grasp_ones():
    # plan_document builds the robot fields of all grasps at once in Python floats; each must equal the
    # literal construction of its grasp (numpy 4x4 products, the vectorised quaternion, Euler of the array)
    s = two_boxes_scene()
    gr = _gripper(flange={"tcp_xyz_m": [0.01, -0.02, 0.15], "tcp_rpy_deg": [3.0, -2.0, 90.0]},
                  cup_channels=["DO3", "DO4"])
    p = multicup.plan(s.observation, s.affordance, gr)
    grasps = [p.best, *p.alternatives]
    assert len(grasps) > 1
    doc = plan_document(p, gr)
    for d, g in zip([doc["best"], *doc["alternatives"]], grasps, strict=True):
        r = d["robot"]
        for key, T in (("tcp_z_approach", tcp_z_approach(g)), ("flange", flange_pose(g, gr))):
            np.testing.assert_allclose(r[key]["position"], T[:3, 3], rtol=0, atol=1e-15)
            np.testing.assert_allclose(r[key]["rotation"], T[:3, :3], rtol=0, atol=1e-15)
            q = rotation_to_quaternion_xyzw(np.repeat(T[None, :3, :3], 20, axis=0))[0]
            np.testing.assert_allclose(r[key]["quaternion_xyzw"], q, rtol=0, atol=1e-15)
        e = r["tcp_mm_euler_zyx_deg"]
        Tz = tcp_z_approach(g)
        np.testing.assert_allclose([e["x"], e["y"], e["z"]], Tz[:3, 3] * 1e3, rtol=0, atol=1e-12)
        np.testing.assert_allclose([e["a"], e["b"], e["c"]], euler_zyx_deg(Tz[:3, :3]), rtol=0, atol=1e-12)
        assert r["active_cups_bitmask"] == sum(1 << k for k in np.flatnonzero(g.active_cups))
        assert r["active_channels"] == [gr.cup_channels[k] for k in np.flatnonzero(g.active_cups)]


def test_cli_plan_writes_the_robot_fields_and_refuses_bad_limits(tmp_path, capsys):
    s = two_boxes_scene()
    np.save(tmp_path / "depth.npy", s.observation.depth)
    np.savetxt(tmp_path / "K.txt", s.observation.intrinsics.matrix)
    np.save(tmp_path / "aff.npy", s.affordance)
    base = ["plan", "--depth", str(tmp_path / "depth.npy"), "--intrinsics", str(tmp_path / "K.txt"),
            "--affordance", str(tmp_path / "aff.npy")]
    assert main([*base, "--out", str(tmp_path / "a"), "--workspace=-1,-1,-1,1,1,1", "--roi", "0,0,639,479"]) == 0
    doc = json.loads((tmp_path / "a" / "plan.json").read_text())
    assert doc["best"]["robot"]["active_cups_bitmask"] == 3
    capsys.readouterr()
    for opt, val, text in [("--workspace", "1,2,3", "--workspace must be 6"), ("--roi", "0,0,a,4", "--roi must be 4"),
                           ("--workspace", "0,0,0,-1,1,1", "each min below its max")]:
        assert main([*base, "--out", str(tmp_path / "b"), opt, val]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and text in err[0], err
        assert not (tmp_path / "b" / "plan.json").exists()
