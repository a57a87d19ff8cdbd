"""The world of a live client: the in-bin rule, labels, containers (bin and tote) and physics settings."""

from __future__ import annotations

import numpy as np
import pytest

from multicup.sim.world import BinSpec, is_inside_bin, label_image

# ------------------------------------------------------------------------------------------ in-bin rule


def test_in_bin_rule_walls_floor_and_tolerance():
    b = BinSpec((0.40, 0.30, 0.13), 0.01)
    assert is_inside_bin(np.array([0.0, 0.0, 0.05]), b)
    assert is_inside_bin(np.array([0.20, -0.15, 0.0]), b)  # on the inner walls' planes and the floor: inside
    assert not is_inside_bin(np.array([0.2001, 0.0, 0.05]), b)
    assert not is_inside_bin(np.array([0.0, -0.1501, 0.05]), b)
    assert not is_inside_bin(np.array([0.0, 0.0, -0.001]), b)  # below the floor top: out (the scene rule)
    # the picking cell's rule: a bounding-box centre up to 5 mm low still counts
    assert is_inside_bin(np.array([0.0, 0.0, -0.005]), b, floor_tolerance_m=0.005)
    assert not is_inside_bin(np.array([0.0, 0.0, -0.0051]), b, floor_tolerance_m=0.005)
    # above the rim counts unless a height limit is given
    assert is_inside_bin(np.array([0.0, 0.0, 1.0]), b)
    assert not is_inside_bin(np.array([0.0, 0.0, 0.19]), b, max_height_m=0.18)


def test_in_bin_rule_follows_the_container_centre():
    tote = BinSpec((0.40, 0.30, 0.15), 0.01, floor_thickness_m=0.05, center_xy_m=(0.62, 0.0))
    assert is_inside_bin(np.array([0.62, 0.0, 0.02]), tote)
    assert is_inside_bin(np.array([0.42, 0.15, 0.02]), tote)
    assert not is_inside_bin(np.array([0.0, 0.0, 0.02]), tote)
    assert tote.floor_m == 0.05 and BinSpec().floor_m == BinSpec().wall_thickness_m
    assert tote.to_dict()["center_xy_m"] == [0.62, 0.0] and tote.to_dict()["floor_thickness_m"] == 0.05
    assert set(BinSpec().to_dict()) == {"inner_size_m", "wall_thickness_m"}  # scene files are unchanged
    with pytest.raises(ValueError, match="floor_thickness_m"):
        BinSpec(floor_thickness_m=0.0)


# --------------------------------------------------------------------------------------------- labels


def test_label_image_maps_known_bodies_and_leaves_the_rest_at_minus_one():
    ids = np.array([[-1, 0, 1], [2, 9, 4]], np.int32)
    out = label_image(ids, {0: 0, 1: 0, 4: 3})
    assert out.dtype == np.int32
    assert out.tolist() == [[-1, 0, 0], [-1, -1, 3]]
    assert label_image(np.full((2, 2), -1), {}).tolist() == [[-1, -1], [-1, -1]]
    assert label_image(np.array([[1]]), {7: 2}).tolist() == [[-1]]  # a mapping beyond the image's ids


# ------------------------------------------------------------------------------------------ containers


def test_tote_is_an_offset_bin_with_a_thick_floor_and_default_friction():
    pytest.importorskip("pybullet", reason="needs pybullet (pip install multicup[sim])")
    from multicup.sim.bullet_client import SimClient
    from multicup.sim.world import TOTE_RGBA, build_bin, setup_physics

    tote = BinSpec((0.40, 0.30, 0.15), 0.01, floor_thickness_m=0.05, center_xy_m=(0.62, 0.0))
    with SimClient() as client:
        p, cid = client.p, client.id
        setup_physics(client, time_step_s=1 / 240, solver_iterations=30)
        assert p.getPhysicsEngineParameters(physicsClientId=cid)["fixedTimeStep"] == pytest.approx(1 / 240)
        ids, ground = build_bin(client, tote, ground=False, rgba=TOTE_RGBA, friction=None)
        assert ground is None and len(ids) == 5
        lo, hi = p.getAABB(ids[0], physicsClientId=cid)  # the floor: 5 cm thick, top at z = 0
        assert hi[2] == pytest.approx(0.0, abs=1e-3) and lo[2] == pytest.approx(-0.05, abs=1e-3)
        assert (lo[0] + hi[0]) / 2 == pytest.approx(0.62, abs=1e-6)
        assert p.getDynamicsInfo(ids[0], -1, physicsClientId=cid)[1] == pytest.approx(0.5)  # PyBullet's default
        bin_ids, ground = build_bin(client, BinSpec((0.60, 0.40, 0.20), 0.01))
        assert ground is not None
        assert p.getDynamicsInfo(bin_ids[1], -1, physicsClientId=cid)[1] == pytest.approx(0.6)
        walls_x = sorted((p.getAABB(b, physicsClientId=cid)[0][0] + p.getAABB(b, physicsClientId=cid)[1][0]) / 2
                         for b in ids[1:3])
        assert walls_x == pytest.approx([0.62 - 0.205, 0.62 + 0.205], abs=1e-6)
