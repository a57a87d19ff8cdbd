"""The gripper body of the picking cell comes from the gripper spec's ``body:`` section."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from multicup.errors import ConfigError
from multicup.gripper import GripperBodySpec, bundled_grippers, gripper_from_dict, load_gripper

CUPS = {"name": "x", "cups_m": [[0.025, 0, 0], [-0.025, 0, 0]], "cup_radius_m": 0.01}


def test_every_bundled_gripper_states_its_body_with_the_cell_values():
    assert set(bundled_grippers()) >= {"two-cup", "two-cup-wide", "four-cup"}
    for name in bundled_grippers():
        body = load_gripper(name).body
        assert body == GripperBodySpec()  # the values the cell has always used
        assert (body.cup_length_m, body.plate_thickness_m, body.plate_margin_m) == (0.02, 0.01, 0.012)
        assert (body.wrist_radius_m, body.wrist_length_m, body.mass_kg) == (0.035, 0.12, 1.0)


def test_body_section_is_optional_validated_and_strict():
    assert gripper_from_dict(CUPS).body == GripperBodySpec()
    assert gripper_from_dict(CUPS | {"body": {"wrist_length_m": 0.2}}).body.wrist_length_m == 0.2
    with pytest.raises(ConfigError, match="body.wrist_lenght_m"):
        gripper_from_dict(CUPS | {"body": {"wrist_lenght_m": 0.2}})
    with pytest.raises(ConfigError, match="mass_kg must be > 0"):
        gripper_from_dict(CUPS | {"body": {"mass_kg": 0.0}})
    with pytest.raises(ConfigError, match="plate_margin_m must be >= 0"):
        gripper_from_dict(CUPS | {"body": {"plate_margin_m": -0.01}})
    with pytest.raises(ValidationError):  # frozen
        GripperBodySpec().mass_kg = 2.0


def test_the_cell_builds_its_gripper_from_the_spec():
    pytest.importorskip("pybullet", reason="needs pybullet (pip install multicup[sim])")
    from multicup.cell.gripper_body import ApproachProbe, GripperBody
    from multicup.sim.bullet_client import SimClient

    spec = gripper_from_dict(CUPS | {"body": {"wrist_length_m": 0.30, "mass_kg": 2.5}})
    T = np.eye(4)
    T[2, 3] = 1.0
    with SimClient() as client:
        p, cid = client.p, client.id
        body = GripperBody(client, spec, T, visual=False)
        assert p.getDynamicsInfo(body.id, -1, physicsClientId=cid)[0] == pytest.approx(2.5)
        lo, hi = p.getAABB(body.id, physicsClientId=cid)
        assert hi[2] - lo[2] == pytest.approx(0.02 + 0.01 + 0.30, abs=0.01)  # cups + plate + wrist
        probe = ApproachProbe(client, spec)
        probe_lo, probe_hi = p.getAABB(probe.id, physicsClientId=cid)
        assert probe_hi[2] - probe_lo[2] == pytest.approx(hi[2] - lo[2], abs=1e-6)


@pytest.mark.parametrize("name", ["three-cup-line", "nine-cup-grid"])
def test_the_cell_builds_a_gripper_with_a_cup_at_the_tcp(name):
    pytest.importorskip("pybullet", reason="needs pybullet (pip install multicup[sim])")
    from multicup.cell.gripper_body import GripperBody
    from multicup.sim.bullet_client import SimClient

    spec = load_gripper(name)
    T = np.eye(4)
    T[2, 3] = 1.0
    with SimClient() as client:
        body = GripperBody(client, spec, T, visual=False)
        lo, hi = client.p.getAABB(body.id, physicsClientId=client.id)
        span = spec.cups[:, :2].max(axis=0) - spec.cups[:, :2].min(axis=0) + 2 * spec.cup_radius_m
        assert (np.asarray(hi[:2]) - np.asarray(lo[:2]) >= span - 1e-6).all()  # every cup, the centre one too
        assert lo[2] == pytest.approx(1.0, abs=1e-3)  # the cups' mouths at the TCP plane
