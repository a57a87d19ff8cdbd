"""The per-cup suction model on hand-built cases: seal tests (rays around the rim), holding with a force
limit, load splitting."""

from __future__ import annotations

import math

import numpy as np
import pytest

import multicup
from multicup.cell.hold import cup_loads
from multicup.cell.suction import SuctionConfig, cup_forces_n

pytest.importorskip("pybullet", reason="needs pybullet (pip install multicup[sim])")

from multicup.cell.gripper_body import RAY_MASK, GripperBody  # noqa: E402
from multicup.cell.hold import SuctionHold  # noqa: E402
from multicup.cell.suction import check_seals  # noqa: E402
from multicup.sim.bullet_client import SimClient  # noqa: E402
from multicup.sim.world import BinSpec, build_bin  # noqa: E402

GRIPPER = multicup.load_gripper("two-cup")
CFG = SuctionConfig()
DT = 1.0 / 240.0


@pytest.fixture
def client():
    with SimClient() as c:
        c.p.setGravity(0, 0, -9.81, physicsClientId=c.id)
        c.p.setTimeStep(DT, physicsClientId=c.id)
        build_bin(c, BinSpec((0.6, 0.4, 0.2)), ground=True)
        yield c


def _box(client, half, pos, mass=0.3, euler=(0, 0, 0)) -> int:
    p = client.p
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(half), physicsClientId=client.id)
    q = p.getQuaternionFromEuler(euler)
    body = p.createMultiBody(mass, col, -1, list(pos), q, physicsClientId=client.id)
    p.changeDynamics(body, -1, lateralFriction=0.6, physicsClientId=client.id)
    return body


def _pose(xyz, R=None) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = xyz
    if R is not None:
        T[:3, :3] = R
    return T


def _lift(client, body: GripperBody, hold: SuctionHold, dz: float, seconds: float = 1.0):
    """Raise the gripper by dz along a smooth ramp; returns the hold events."""
    start = body.pose()
    n = int(seconds / DT)
    events = []
    for i in range(1, n + 1):
        s = 0.5 - 0.5 * math.cos(math.pi * i / n)
        T = start.copy()
        T[2, 3] += dz * s
        body.set_target(T)
        client.p.stepSimulation(physicsClientId=client.id)
        events += hold.check(DT)
    for _ in range(60):
        client.p.stepSimulation(physicsClientId=client.id)
        events += hold.check(DT)
    return events


def _seals(client, body: GripperBody, objects, config=CFG):
    pose = body.pose()
    return check_seals(client, body.cup_centers_world(pose), pose[:3, :3], GRIPPER.cup_radius_m, objects, config,
                       ray_mask=RAY_MASK)


# ------------------------------------------------------------------------------------ known answers


def test_force_limit_is_pressure_times_area_and_configurable():
    assert cup_forces_n(GRIPPER, CFG) == pytest.approx(60_000 * math.pi * 0.01**2)
    assert cup_forces_n(GRIPPER, SuctionConfig(force_limit_n=5.0)) == 5.0
    assert cup_forces_n(GRIPPER, SuctionConfig(vacuum_pressure_pa=30_000)) == pytest.approx(30_000 * GRIPPER.cup_area_m2)
    shared = SuctionConfig(shared_vacuum_line=True, leak_pressure_loss=0.5)
    assert cup_forces_n(GRIPPER, shared, n_leaking=1) == pytest.approx(0.5 * cup_forces_n(GRIPPER, CFG))
    assert cup_forces_n(GRIPPER, CFG, n_leaking=1) == cup_forces_n(GRIPPER, CFG)  # separate lines: no effect


def test_cup_loads_split():
    d = np.array([[0.025, 0, 0], [-0.025, 0, 0]])
    # pure pull of 10 N: 5 N each, no bending, no shear
    t, m, s = cup_loads(np.array([0, 0, -10.0]), np.zeros(3), np.eye(3), d)
    np.testing.assert_allclose(t, [5, 5]) and np.testing.assert_allclose(m, 0) and np.testing.assert_allclose(s, 0)
    # a moment about y (across the cup line) is carried by pulling differently: +-M / (2 * 0.025)
    t, m, _ = cup_loads(np.zeros(3), np.array([0, 0.1, 0]), np.eye(3), d)
    np.testing.assert_allclose(np.sort(t), [-2.0, 2.0], atol=1e-9)
    np.testing.assert_allclose(m, 0, atol=1e-12)
    # a moment about x (along the cup line) only the lips carry
    t, m, _ = cup_loads(np.zeros(3), np.array([0.1, 0, 0]), np.eye(3), d)
    np.testing.assert_allclose(t, 0, atol=1e-12)
    np.testing.assert_allclose(m, [0.05, 0.05])
    # one cup carries all bending itself; shear is the in-plane force
    t, m, s = cup_loads(np.array([3.0, 4.0, -1.0]), np.array([0.0, 0.2, 0]), np.eye(3), np.zeros((1, 3)))
    np.testing.assert_allclose([t[0], m[0], s[0]], [1.0, 0.2, 5.0])


# ------------------------------------------------------------------------------------------- seals


def test_cup_on_flat_box_face_seals_and_lifts(client):
    box = _box(client, (0.08, 0.05, 0.03), (0, 0, 0.03), mass=0.4)
    body = GripperBody(client, GRIPPER, _pose([0, 0, 0.0602]), visual=False)
    seals = _seals(client, body, [box])
    assert [s.reason for s in seals] == ["sealed", "sealed"]
    assert all(s.body_id == box for s in seals)
    assert seals[0].tilt_deg < 1.0 and seals[0].flatness_m < 1e-4
    hold = SuctionHold(client, body.id, GRIPPER.cups, GRIPPER.cup_radius_m, CFG)
    assert hold.attach(dict(enumerate(seals)), cup_forces_n(GRIPPER, CFG)) == [box]
    events = _lift(client, body, hold, 0.15)
    assert events == []
    z = client.p.getBasePositionAndOrientation(box, physicsClientId=client.id)[0][2]
    assert z == pytest.approx(0.03 + 0.15, abs=0.01)
    assert hold.held_bodies == [box]
    assert hold.release() == [box]
    for _ in range(240):
        client.p.stepSimulation(physicsClientId=client.id)
    assert client.p.getBasePositionAndOrientation(box, physicsClientId=client.id)[0][2] < 0.05  # fell back


def test_cup_across_two_boxes_does_not_seal(client):
    a = _box(client, (0.05, 0.05, 0.03), (-0.051, 0, 0.03))
    b = _box(client, (0.05, 0.05, 0.03), (0.051, 0, 0.03))
    # cup 0 (x = +25 mm from the TCP) centred on the seam at x = 0
    body = GripperBody(client, GRIPPER, _pose([-0.025, 0, 0.0602]), visual=False)
    seals = _seals(client, body, [a, b])
    assert seals[0].reason in ("several_bodies", "partial_rim") and not seals[0].sealed
    assert seals[1].sealed and seals[1].body_id == a


def test_cup_over_a_box_edge_does_not_seal(client):
    box = _box(client, (0.05, 0.05, 0.03), (0, 0, 0.03))
    # cup 0 centred on the +x edge: half its rim hangs over the side
    body = GripperBody(client, GRIPPER, _pose([0.025, 0, 0.0602]), visual=False)
    seals = _seals(client, body, [box])
    assert seals[0].reason in ("partial_rim", "static_body") and not seals[0].sealed


def test_cup_on_steep_face_does_not_seal(client):
    box = _box(client, (0.08, 0.08, 0.03), (0, 0, 0.1), mass=0.0, euler=(0, math.radians(35), 0))
    # gripper axis vertical above the centre of the face tilted by 35 deg: reach the surface at the cup
    top = client.p.rayTestBatch([[0.025, 0, 0.5]], [[0.025, 0, 0.0]], physicsClientId=client.id)[0][3][2]
    body = GripperBody(client, GRIPPER, _pose([0, 0, top + 0.002]), visual=False)
    seals = _seals(client, body, [box])
    assert seals[0].reason in ("tilted", "partial_rim") and not seals[0].sealed


def test_tilted_gripper_seals_on_tilted_face(client):
    tilt = math.radians(10)
    box = _box(client, (0.08, 0.08, 0.03), (0, 0, 0.1), mass=0.0, euler=(0, tilt, 0))
    R = np.array([[math.cos(tilt), 0, math.sin(tilt)], [0, 1, 0], [-math.sin(tilt), 0, math.cos(tilt)]])
    n = R[:, 2]
    center = np.array([0, 0, 0.1]) + 0.03 * n  # centre of the top face
    body = GripperBody(client, GRIPPER, _pose(center + 0.0005 * n, R), visual=False)
    seals = _seals(client, body, [box])
    assert [s.reason for s in seals] == ["sealed", "sealed"]


def test_floor_and_nothing(client):
    body = GripperBody(client, GRIPPER, _pose([0, 0, 0.001]), visual=False)
    seals = _seals(client, body, [])
    assert seals[0].reason == "static_body"
    body2 = GripperBody(client, GRIPPER, _pose([0.0, 0.0, 0.15]), visual=False)
    assert _seals(client, body2, [])[0].reason == "no_surface"


def test_load_over_the_force_limit_drops(client):
    # 3 kg = 29.4 N on two cups that hold 18.85 N each in pure tension: fine when static...
    box = _box(client, (0.08, 0.05, 0.03), (0, 0, 0.03), mass=3.0)
    body = GripperBody(client, GRIPPER, _pose([0, 0, 0.0602]), visual=False)
    seals = _seals(client, body, [box])
    weak = SuctionConfig(force_limit_n=10.0)  # ...but 2 x 10 N < 29.4 N
    hold = SuctionHold(client, body.id, GRIPPER.cups, GRIPPER.cup_radius_m, weak)
    hold.attach(dict(enumerate(seals)), cup_forces_n(GRIPPER, weak))
    events = _lift(client, body, hold, 0.15)
    assert events and events[-1].dropped and events[-1].body_id == box
    assert hold.held_bodies == []
    assert client.p.getBasePositionAndOrientation(box, physicsClientId=client.id)[0][2] < 0.05


def _hold_trial(mass, tcp_x, active, half=(0.12, 0.04, 0.03)):
    """Lift a box held by ``active`` cups with the TCP at ``tcp_x``; returns (events, held, tilt_deg)."""
    with SimClient() as c:
        c.p.setGravity(0, 0, -9.81, physicsClientId=c.id)
        c.p.setTimeStep(DT, physicsClientId=c.id)
        build_bin(c, BinSpec((0.6, 0.4, 0.2)))
        box = _box(c, half, (0, 0, half[2]), mass=mass)
        body = GripperBody(c, GRIPPER, _pose([tcp_x, 0, 2 * half[2] + 0.0002]), visual=False)
        seals = _seals(c, body, [box])
        hold = SuctionHold(c, body.id, GRIPPER.cups, GRIPPER.cup_radius_m, CFG)
        hold.attach({k: seals[k] for k in active}, cup_forces_n(GRIPPER, CFG))
        events = _lift(c, body, hold, 0.12)
        q = c.p.getBasePositionAndOrientation(box, physicsClientId=c.id)[1]
        z_axis = np.asarray(c.p.getMatrixFromQuaternion(q)).reshape(3, 3)[:, 2]
        return events, hold.held_bodies, math.degrees(math.acos(min(1.0, abs(z_axis[2]))))


def test_off_centre_load_swings_on_one_cup_and_stays_level_on_two():
    # 0.9 kg long box gripped 4 cm from its centre: two cups keep it level (differential pull); one cup
    # (6.5 cm from the centre of mass) lets it swing under the cup, like a bellows cup, and still holds it
    ev2, held2, tilt2 = _hold_trial(0.9, 0.04, [0, 1])
    assert held2 and not ev2 and tilt2 < 3.0
    ev1, held1, tilt1 = _hold_trial(0.9, 0.04, [0])
    assert held1 and tilt1 > 20.0


def test_heavy_load_drops_from_one_cup_where_two_cups_hold():
    # 2.2 kg = 21.6 N: more than one 18.85 N cup holds even when gripped above the centre of mass;
    # two cups share it
    ev2, held2, _ = _hold_trial(2.2, 0.0, [0, 1])
    assert held2 and not ev2
    ev1, held1, _ = _hold_trial(2.2, -0.025, [0])
    assert not held1 and ev1[-1].dropped and ev1[-1].reason in ("tension", "drift")


def test_disabled_cups_hold_nothing(client):
    box = _box(client, (0.08, 0.05, 0.03), (0, 0, 0.03), mass=0.2)
    body = GripperBody(client, GRIPPER, _pose([0, 0, 0.0602]), visual=False)
    seals = _seals(client, body, [box])
    hold = SuctionHold(client, body.id, GRIPPER.cups, GRIPPER.cup_radius_m, CFG)
    hold.attach({1: seals[1]}, cup_forces_n(GRIPPER, CFG))
    assert hold.cups_on(box) == [1]
    unsealed = dict(enumerate(seals))
    unsealed[0] = type(seals[0])(False, "not_flat", box, seals[0].contact_world, seals[0].normal_world, 0.0, 0.01, 0.0)
    hold.release()
    hold.attach({0: unsealed[0]}, cup_forces_n(GRIPPER, CFG))
    assert hold.held_bodies == []
