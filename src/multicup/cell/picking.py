"""The simulated picking cell in a live client: bin, tote, camera, gripper, suction and the objects.

A bin (default 0.60 x 0.40 x 0.20 m inner) with a tote beside it (+x), a depth camera at the gripper's
home position above the bin looking straight down, and a floating gripper body
(:mod:`multicup.cell.gripper_body`) with the per-cup suction model (:mod:`multicup.cell.suction`,
:mod:`multicup.cell.hold`). The world is built with :mod:`multicup.sim` (physics settings, containers,
object bodies, the in-bin rule, rendering); the cell adds the tote's place, the robot's motions and
one attempt. One PyBullet ``DIRECT`` client per trial (:mod:`multicup.cell.trial`).

One attempt (:meth:`PickingCell.execute`): move to the pre-grasp pose -> approach along ``-n_g`` with a
weak drive -> open the active cups' valves, wait for the vacuum, test each cup's seal -> retreat along
``n_g`` -> lift to the carry height -> carry to the tote -> vent -> return home while what was released
falls. An attempt succeeds when something reaches the tote and nothing dropped on the way. Failure
reasons: :data:`FAILURES`. Objects knocked out of the bin onto the floor are put back in (as an
operator would) and counted as ``returned``.

Frames: world z up, the bin's floor top at z = 0, bin centred at the origin; metres, seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from multicup.cell.config import CellConfig
from multicup.cell.gripper_body import RAY_MASK, ApproachProbe, GripperBody
from multicup.cell.hold import SuctionHold
from multicup.cell.suction import check_seals, cup_forces_n
from multicup.cell.timing import PoseSegment
from multicup.geometry.camera import Intrinsics
from multicup.gripper import GripperSpec
from multicup.planner.single_cup import align_rotation
from multicup.sim.bodies import create_object_body
from multicup.sim.camera import look_at_pose, render_depth
from multicup.sim.drop import plan_drop, settle
from multicup.sim.object_specs import ObjectSpec
from multicup.sim.world import (
    TOTE_RGBA,
    BinSpec,
    PlacedObject,
    build_bin,
    is_inside_bin,
    label_image,
    setup_physics,
)
from multicup.types import Grasp

#: Why an attempt failed (``None`` = success).
FAILURES = ("no_seal", "missed", "collision", "slipped", "dropped_in_transit", "released_outside", "no_grasp")
#: How far (metres) the centre of an object's bounding box may lie below a container's floor top and
#: still count as inside (:func:`multicup.sim.world.is_inside_bin`): solver penetration and thin objects
#: lying flat put it a few millimetres low. The scene generator tests base positions with 0 instead.
FLOOR_TOLERANCE_M = 0.005
#: The tote counts what lies up to this far (metres) above its rim.
TOTE_RIM_ALLOWANCE_M = 0.05
#: Wall thickness of the bin and the tote, metres; the tote's floor is thicker
#: (:class:`multicup.sim.world.BinSpec`).
WALL_THICKNESS_M = 0.01
TOTE_FLOOR_M = 0.05


@dataclass
class AttemptOutcome:
    """What happened to one executed grasp."""

    success: bool
    failure: str | None
    delivered: list[int]
    sealed_cups: list[bool]
    seal_reasons: list[str]
    sim_time_s: float
    returned: int = 0
    events: list[str] = field(default_factory=list)


def _up_rotation(R: np.ndarray) -> np.ndarray:
    """The rotation closest to ``R`` (3, 3) whose gripper axis points up (world +z)."""
    return align_rotation(R, np.array([0.0, 0.0, 1.0]))


class PickingCell:
    """The cell in a live client: bin, tote, camera, gripper, suction and the objects.

    Parameters
    ----------
    client : multicup.sim.bullet_client.SimClient
    config : CellConfig
    gripper : GripperSpec
    visual : bool
        Give the gripper visual shapes (for rendered frames).
    """

    def __init__(self, client, config: CellConfig, gripper: GripperSpec, *, visual: bool = False) -> None:
        self.client = client
        self.config = config
        self.gripper = gripper
        setup_physics(client, time_step_s=config.time_step_s, solver_iterations=config.solver_iterations)
        self.dt = config.time_step_s
        self.bin = BinSpec(tuple(config.bin_inner_m), WALL_THICKNESS_M)
        self.bin_ids, self.ground_id = build_bin(client, self.bin, ground=True)
        t = WALL_THICKNESS_M
        self.tote_center = np.array([config.bin_inner_m[0] / 2 + 2 * t + config.tote_gap_m + config.tote_inner_m[0] / 2,
                                     0.0, 0.0])
        self.tote = BinSpec(tuple(config.tote_inner_m), t, floor_thickness_m=TOTE_FLOOR_M,
                            center_xy_m=(float(self.tote_center[0]), 0.0))
        # PyBullet's default friction on the tote (as it has always been)
        self.tote_ids, _ = build_bin(client, self.tote, ground=False, rgba=TOTE_RGBA, friction=None)
        self.static_ids = tuple(self.bin_ids) + tuple(self.tote_ids) + ((self.ground_id,) if self.ground_id is not None else ())
        cam = np.array([0.0, 0.0, config.camera_height_m])
        self.T_world_camera = look_at_pose(cam, cam - np.array([0, 0, 1.0]))
        fx = config.focal_ref * config.width
        self.intrinsics = Intrinsics(fx, fx, (config.width - 1) / 2, (config.height - 1) / 2, config.width, config.height)
        self.T_home = np.eye(4)
        self.T_home[:3, 3] = cam + np.array([0, 0, 0.005])
        self.body = GripperBody(client, gripper, self.T_home, drive_force_n=config.drive_force_n, visual=visual)
        self.probe = ApproachProbe(client, gripper)
        self.hold = SuctionHold(client, self.body.id, gripper.cups, gripper.cup_radius_m, config.suction)
        #: objects in the cell; label (``id``) = 1 + the object's index in the trial's list
        self.objects: list[PlacedObject] = []
        self.sim_time_s = 0.0
        self.frame_hook: Callable[[str], None] | None = None

    # -- building
    def in_bin(self, pos: np.ndarray) -> bool:
        """Whether a world point (3,) (an object's bounding-box centre) is in the bin."""
        return is_inside_bin(pos, self.bin, floor_tolerance_m=FLOOR_TOLERANCE_M)

    def in_tote(self, pos: np.ndarray) -> bool:
        """Whether a world point (3,) (an object's bounding-box centre) is in the tote."""
        return is_inside_bin(pos, self.tote, floor_tolerance_m=FLOOR_TOLERANCE_M,
                             max_height_m=self.tote.inner_size_m[2] + TOTE_RIM_ALLOWANCE_M)

    def position(self, body: int) -> np.ndarray:
        """Centre of a body's bounding box, world (3,) metres (robust to mesh models whose origin is
        at their base, unlike the base position)."""
        lo, hi = self.client.p.getAABB(body, physicsClientId=self.client.id)
        return (np.asarray(lo) + np.asarray(hi)) / 2.0

    def fill(self, specs: Sequence[ObjectSpec], indices: Sequence[int], rng: np.random.Generator,
             batch: int = 6) -> int:
        """Drop objects into the bin in batches, settling after each; re-drop any that land outside.

        ``indices`` are the objects' indices in the trial's list (their labels are ``index + 1``).
        Returns the number of physics steps taken (not counted as picking time).
        """
        todo = list(zip(indices, specs, strict=True))
        steps = 0
        for _ in range(6):
            if not todo:
                break
            again = []
            for s in range(0, len(todo), batch):
                chunk = todo[s : s + batch]
                pos, quat = plan_drop(rng, [sp for _, sp in chunk], self.bin)
                new = [PlacedObject(i + 1, create_object_body(self.client, sp, x, q), sp)
                       for (i, sp), x, q in zip(chunk, pos, quat, strict=True)]
                n, _, _ = settle(self.client, [o.body_id for o in self.objects + new],
                                 max_steps=self.config.settle_steps)
                steps += n
                for o in new:
                    if self.in_bin(self.position(o.body_id)):
                        self.objects.append(o)
                    else:
                        self.client.p.removeBody(o.body_id, physicsClientId=self.client.id)
                        again.append((o.id - 1, o.spec))
            todo = again
        for i, sp in todo:  # could not be placed after 6 rounds: put them in gently, one by one
            pos, quat = plan_drop(rng, [sp], self.bin)
            pos[0, 2] = min(pos[0, 2], self.bin.inner_size_m[2] + sp.bounding_radius_m + 0.01)
            self.objects.append(PlacedObject(i + 1, create_object_body(self.client, sp, pos[0], quat[0]), sp))
            steps += settle(self.client, [o.body_id for o in self.objects], max_steps=self.config.settle_steps)[0]
        return steps

    def place(self, specs: Sequence[ObjectSpec], indices: Sequence[int], positions_world: np.ndarray,
              quaternions_xyzw: np.ndarray) -> int:
        """Create objects at given poses (a packing plan's, :func:`multicup.sim.packing.plan_packing`) and
        settle them with what is already in the cell; an object that ends outside the bin is put back in
        as in an attempt (:meth:`_tidy`).

        Parameters
        ----------
        specs : sequence of ObjectSpec, length M
        indices : sequence of int, length M
            The objects' indices in the trial's list (their labels are ``index + 1``).
        positions_world : (M, 3) float, world, metres
            Bounding-box centres (for the procedural shapes: the body origins).
        quaternions_xyzw : (M, 4) float

        Returns
        -------
        int
            Physics steps taken (not counted as picking time).
        """
        m = len(specs)
        pos = np.asarray(positions_world, dtype=np.float64)
        quat = np.asarray(quaternions_xyzw, dtype=np.float64)
        if len(indices) != m or pos.shape != (m, 3) or quat.shape != (m, 4):
            raise ValueError(f"place needs M specs and indices, positions_world (M, 3) and quaternions_xyzw (M, 4); "
                             f"got {m} specs, {len(indices)} indices, {pos.shape} and {quat.shape}")
        for i, sp, x, q in zip(indices, specs, pos, quat, strict=True):
            self.objects.append(PlacedObject(int(i) + 1, create_object_body(self.client, sp, x, q), sp))
        steps, _, _ = settle(self.client, [o.body_id for o in self.objects], max_steps=self.config.settle_steps)
        self._tidy()
        return steps

    def add_object(self, spec: ObjectSpec, position, quaternion_xyzw=(0.0, 0.0, 0.0, 1.0),
                   index: int | None = None) -> int:
        """Put one object into the cell at a pose (for hand-built scenes); returns its body id."""
        body = create_object_body(self.client, spec, position, quaternion_xyzw)
        self.objects.append(PlacedObject((len(self.objects) if index is None else int(index)) + 1, body, spec))
        return body

    # -- perception
    def capture(self) -> tuple[np.ndarray, np.ndarray]:
        """Clean depth (H, W) float32 metres and segmentation (H, W) int32 (-1 nothing, 0 bin/tote/ground,
        k >= 1 = 1 + the object's trial index) from the home camera."""
        depth, body_ids = render_depth(self.client, self.intrinsics, self.T_world_camera, near_m=0.1, far_m=3.0)
        labels = {b: 0 for b in self.static_ids} | {o.body_id: o.id for o in self.objects}
        return depth, label_image(body_ids, labels)

    # -- stepping
    def _step(self, n: int, dt: float, phase: str) -> list:
        p, cid = self.client.p, self.client.id
        if dt != self.dt:
            p.setTimeStep(dt, physicsClientId=cid)
            self.dt = dt
        events = []
        for _ in range(n):
            p.stepSimulation(physicsClientId=cid)
            ev = self.hold.check(dt)
            events.extend((phase, e) for e in ev)
        self.sim_time_s += n * dt
        return events

    def move(self, segment: PoseSegment, dt: float, phase: str) -> tuple[float, list]:
        """Drive the gripper along ``segment``; returns (simulated seconds, hold events)."""
        T = segment.duration_s
        n = max(1, int(math.ceil(T / dt - 1e-9)))
        events = []
        for i in range(1, n + 1):
            self.body.set_target(segment.pose_at(i * dt))
            events += self._step(1, dt, phase)
        return n * dt, events

    def dwell(self, seconds: float, dt: float, phase: str) -> tuple[float, list]:
        n = int(math.ceil(seconds / dt - 1e-9))
        return n * dt, (self._step(n, dt, phase) if n else [])

    def segment(self, A: np.ndarray, B: np.ndarray, kind: str) -> PoseSegment:
        t = self.config.timing
        if kind == "approach":
            return PoseSegment(A, B, t.approach_speed_mps, t.approach_accel_mps2, t.w_max_rps, t.alpha_max_rps2)
        return PoseSegment(A, B, t.v_max_mps, t.a_max_mps2, t.w_max_rps, t.alpha_max_rps2)

    # -- feasibility
    def precheck(self, grasp: Grasp) -> str | None:
        """``None`` if the grasp can be tried, else why not (``reach``, ``collision``)."""
        R = grasp.rotation
        a = R[:, 2]
        if math.degrees(math.acos(min(1.0, max(-1.0, float(a[2]))))) > self.config.max_axis_tilt_deg:
            return "reach"
        ix, iy, _ = self.bin.inner_size_m
        if abs(grasp.position[0]) > ix / 2 or abs(grasp.position[1]) > iy / 2:
            return "reach"
        objects = [o.body_id for o in self.objects]
        d = self.config.timing.approach_distance_m
        # the walls must stay clear all the way down to the pressed pose; other objects down to 8 mm
        # above the contact (closer, the cups touch the target, whose surface the noisy depth places
        # only to within a few millimetres)
        for off in (d, 0.5 * d, 0.02, 0.008, 0.0, -self.config.timing.press_m):
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = grasp.position + off * a
            bodies = list(self.static_ids) + (objects if off >= 0.008 else [])
            depth, _ = self.probe.penetration(T, bodies)
            if depth > 0.0005:
                self.probe.park()
                return "collision"
        self.probe.park()
        return None

    # -- one grasp
    def execute(self, grasp: Grasp) -> AttemptOutcome:
        """Run one grasp from home back to home (see the module docstring)."""
        cfg, tm = self.config, self.config.timing
        dt_c, dt_t = cfg.time_step_s, cfg.transport_time_step_s
        t0 = self.sim_time_s
        R = grasp.rotation.copy()
        a = R[:, 2]
        T_grasp = np.eye(4)
        T_grasp[:3, :3] = R
        T_grasp[:3, 3] = grasp.position
        T_pre, T_press = T_grasp.copy(), T_grasp.copy()
        T_pre[:3, 3] = grasp.position + tm.approach_distance_m * a
        T_press[:3, 3] = grasp.position - tm.press_m * a
        z_carry = max(self.pile_top(), self.bin.inner_size_m[2]) + cfg.carry_clearance_m
        T_lift = T_pre.copy()
        T_lift[:3, 3] = [T_pre[0, 3], T_pre[1, 3], max(z_carry, T_pre[2, 3])]
        weight = self.gripper_weight_n

        self.move(self.segment(self.T_home, T_pre, "free"), dt_t, "to_pregrasp")
        self.body.set_drive_force(cfg.approach_force_n + weight)
        self.move(self.segment(T_pre, T_press, "approach"), dt_c, "approach")
        self._frame("contact")
        active = np.flatnonzero(grasp.active_cups)
        # valves open: the vacuum builds while the lip rests on the surface, then the seals are read
        self.dwell(max(tm.vacuum_build_s - 2 * dt_c, 0.0), dt_c, "vacuum")
        # the lip has settled: stop pushing (target = where the gripper is) before the vacuum takes hold
        self.body.set_target(self.body.pose())
        self.dwell(2 * dt_c, dt_c, "vacuum")
        pose = self.body.pose()
        self.body.set_target(pose)
        centers = self.body.cup_centers_world(pose)
        seals = check_seals(self.client, centers[active], pose[:3, :3], self.gripper.cup_radius_m,
                            [o.body_id for o in self.objects], cfg.suction, ray_mask=RAY_MASK)
        seal_map = {int(k): s for k, s in zip(active, seals, strict=True)}
        sealed = [bool(seal_map[k].sealed) if k in seal_map else False for k in range(self.gripper.n_cups)]
        reasons = [seal_map[k].reason if k in seal_map else "disabled" for k in range(self.gripper.n_cups)]
        n_leak = sum(1 for s in seals if not s.sealed)
        held = self.hold.attach(seal_map, cup_forces_n(self.gripper, cfg.suction, n_leak)) if any(sealed) else []
        self.body.set_drive_force(cfg.drive_force_n)
        failure: str | None = None
        if not held:
            short = float(np.dot(pose[:3, 3] - T_press[:3, 3], a))
            on_static = any(b in self.static_ids for b in self.body.touching())
            if short > cfg.stall_tolerance_m or (on_static and short > tm.press_m / 2):
                failure = "collision"
            elif all(s.reason == "no_surface" for s in seals):
                failure = "missed"
            else:
                failure = "no_seal"
            self.move(self.segment(pose, T_pre, "approach"), dt_c, "retreat")
            self.move(self.segment(T_pre, T_lift, "free"), dt_c, "lift")
            self.move(self.segment(T_lift, self.T_home, "free"), dt_t, "return")
            returned = self._tidy()
            return AttemptOutcome(False, failure, [], sealed, reasons, self.sim_time_s - t0, returned)

        # retreat straight up (world z), not back along a tilted axis that may push the load into a wall;
        # carry high enough that the load clears the pile and the walls (the robot sees the pile height)
        hang = self.hang_below(held, pose)
        T_up = pose.copy()
        T_up[2, 3] += tm.approach_distance_m
        T_lift2 = T_up.copy()
        T_lift2[2, 3] = max(max(self.pile_top(held), self.bin.inner_size_m[2]) + hang + cfg.carry_clearance_m, T_up[2, 3])
        T_drop = np.eye(4)
        T_drop[:3, :3] = _up_rotation(R)
        T_drop[:3, 3] = [self.tote_center[0], self.tote_center[1], cfg.tote_inner_m[2] + hang + cfg.carry_clearance_m]
        events = []
        events += self.move(self.segment(pose, T_up, "approach"), dt_c, "retreat")[1]
        events += self.move(self.segment(T_up, T_lift2, "free"), dt_c, "lift")[1]
        self._frame("lift")
        events += self.move(self.segment(T_lift2, T_drop, "free"), dt_t, "carry")[1]
        events += self.dwell(tm.vacuum_release_s, dt_t, "release")[1]
        released = self.hold.release()
        self.move(self.segment(T_drop, self.T_home, "free"), dt_t, "return")
        drops = [(ph, e) for ph, e in events if e.dropped]
        if drops:
            first_phase = drops[0][0]
            failure = "slipped" if first_phase in ("retreat", "lift") else "dropped_in_transit"
        delivered = self._collect_tote()
        if failure is None and not delivered:
            failure = "released_outside" if released else "dropped_in_transit"
        returned = self._tidy()
        self.hold.restore_collisions([o.body_id for o in self.objects])
        return AttemptOutcome(failure is None, failure, delivered, sealed, reasons, self.sim_time_s - t0, returned,
                              [f"{ph}:{e.reason}:cup{e.cup}" for ph, e in events])

    def pile_top(self, exclude=()) -> float:
        """Highest point (world z, metres) of the objects in the bin, ``exclude`` left out."""
        skip = set(exclude)
        p, cid = self.client.p, self.client.id
        tops = [p.getAABB(o.body_id, physicsClientId=cid)[1][2] for o in self.objects if o.body_id not in skip]
        return float(max(tops, default=0.0))

    def hang_below(self, bodies, T_world_tcp: np.ndarray) -> float:
        """How far (metres) the held ``bodies`` reach below the TCP."""
        p, cid = self.client.p, self.client.id
        lows = [p.getAABB(b, physicsClientId=cid)[0][2] for b in bodies]
        return float(max(0.0, T_world_tcp[2, 3] - min(lows, default=T_world_tcp[2, 3])))

    @property
    def gripper_weight_n(self) -> float:
        """Weight of the gripper body (its spec's ``body.mass_kg``), newtons."""
        return self.gripper.body.mass_kg * 9.81

    def _collect_tote(self) -> list[int]:
        """Remove objects that lie in the tote; returns their trial indices."""
        out = []
        for o in list(self.objects):
            if self.in_tote(self.position(o.body_id)):
                self.client.p.removeBody(o.body_id, physicsClientId=self.client.id)
                self.objects.remove(o)
                out.append(o.id - 1)
        return out

    def _tidy(self) -> int:
        """Objects outside the bin and the tote go back into the bin (dropped in from above)."""
        self._collect_tote()
        p, cid = self.client.p, self.client.id
        ix, iy, h = self.bin.inner_size_m
        n = 0
        for k, o in enumerate(self.objects):
            if not self.in_bin(self.position(o.body_id)):
                index = o.id - 1
                x = 0.25 * ix * math.cos(1.3 * (index + k))
                y = 0.25 * iy * math.sin(1.7 * (index + k))
                p.resetBasePositionAndOrientation(o.body_id, [x, y, h + o.spec.bounding_radius_m + 0.02], [0, 0, 0, 1],
                                                  physicsClientId=cid)
                p.resetBaseVelocity(o.body_id, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
                n += 1
        if n:  # the operator's drop: simulated, but not counted as picking time
            p.setTimeStep(self.config.time_step_s, physicsClientId=cid)
            self.dt = self.config.time_step_s
            for _ in range(int(0.5 / self.dt)):
                p.stepSimulation(physicsClientId=cid)
        return n

    def _frame(self, tag: str) -> None:
        if self.frame_hook is not None:
            self.frame_hook(tag)

