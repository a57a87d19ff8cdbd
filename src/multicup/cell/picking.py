"""The simulated picking cell and one picking trial (paper Sec. 6.2, Table 2).

A bin (default 0.60 x 0.40 x 0.20 m inner) with a tote beside it (+x), a depth camera at the gripper's
home position above the bin looking straight down, and a floating gripper body
(:mod:`multicup.cell.gripper_body`) with the per-cup suction model (:mod:`multicup.cell.suction`).
One PyBullet ``DIRECT`` client per trial; everything random comes from ``(seed, trial, object set)``,
never from the planner, so both planners face the same bins.

One attempt: capture depth at home -> affordance -> plan -> try the ranked grasps in order until one
passes the pre-checks (reach, collision of the gripper along the approach) -> move to the pre-grasp
pose -> approach along ``-n_g`` with a weak drive -> open the active cups' valves, wait for the vacuum,
test each cup's seal -> retreat along ``n_g`` -> lift to the carry height -> carry to the tote -> vent ->
return home while what was released falls. An attempt succeeds when something reaches the tote and
nothing dropped on the way. Failure reasons: :data:`FAILURES`.

All objects of a trial are dropped into the bin at the start, as in the paper (which cleared 50 boxes,
50 fruits and 51 daily necessities from one bin); with ``wave_size`` they come in waves of at most that
many instead: when the bin is clear the next wave is dropped in; refilling costs no simulated time.
Objects knocked out of the bin onto the floor are put back in (as an operator would) and counted as
``returned``.

Stop rules: all objects delivered (``cleared``), ``max_attempts`` executed attempts,
``max_consecutive_failures`` failed attempts in a row, or ``max_no_grasp`` captures in a row with no
executable grasp. The last two end only the last wave: an earlier wave that gets stuck keeps what is
left and the next wave is dropped on top (``stuck_waves`` counts it).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal, Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy import ndimage

from multicup.config import PlannerConfig
from multicup.errors import ConfigError, InputError
from multicup.geometry.camera import Intrinsics
from multicup.gripper import GripperSpec, load_gripper
from multicup.types import Grasp, Observation

from multicup.cell.object_sets import create_set_body, sample_set_object, set_catalog
from multicup.cell.gripper_body import RAY_MASK, ApproachProbe, GripperBody, GripperGeometry
from multicup.cell.suction import SuctionConfig, SuctionHold, check_seals, cup_forces_n
from multicup.cell.timing import MotionTiming, PoseSegment

log = logging.getLogger(__name__)

ObjectSet = Literal["boxes", "fruits", "daily"]
PlannerName = Literal["single", "multi"]
AffordanceSource = Literal["oracle", "model", "analytic"]

OBJECT_SETS: tuple[str, ...] = ("boxes", "fruits", "daily")
PLANNERS: tuple[str, ...] = ("single", "multi")
#: Objects per trial in the paper: 50 boxes, 50 fruits, 51 daily necessities.
DEFAULT_COUNTS = {"boxes": 50, "fruits": 50, "daily": 51}
#: Why an attempt failed (``None`` = success).
FAILURES = ("no_seal", "missed", "collision", "slipped", "dropped_in_transit", "released_outside", "no_grasp")
_SET_INDEX = {name: i for i, name in enumerate(OBJECT_SETS)}

# ------------------------------------------------------------------------------------------- config


class CellConfig(BaseModel):
    """Everything about the cell and the trial besides the planner, the seed and the trial index.

    Distances in metres, times in seconds, forces in newtons (frozen; unknown keys are errors).

    Attributes
    ----------
    objects : "boxes" | "fruits" | "daily"
    count : int or None
        Objects per trial (default :data:`DEFAULT_COUNTS`: 50 / 50 / 51).
    objects_dir : path or None
        A folder of ``*/model.urdf`` (e.g. the shared ``ycb`` folder): use its models instead of the
        procedural shapes. Read at run time, never copied.
    wave_size : int or None
        Most objects in the bin at once; None (default): all of them (see the module docstring).
    max_object_mass_kg : float, "auto" or None
        Objects heavier than this are drawn again (None: no limit). ``auto`` = what one cup holds with
        a safety factor of 2 (``F / (2 g)``, 0.96 kg for the bundled grippers): the paper's
        single-cup baseline cleared every set, so its objects were all liftable by one cup.
    gripper : str
        Bundled preset name or a YAML path.
    bin_inner_m, tote_inner_m : (3,) float
        Inner length, width and wall height.
    tote_gap_m : float
        Gap between the bin's +x wall and the tote's -x wall.
    camera_height_m : float
        Camera above the bin floor at the home pose (the TCP is 5 mm above the camera).
    width, height : int
        Planner camera resolution (640 x 480 keeps >= 10 points per 5 mm voxel at the floor).
    focal_ref : float
        ``fx = focal_ref x width`` (about 58 deg horizontal field of view).
    noise : bool
        Apply the depth sensor model of :mod:`multicup.sim.sensor` to the planner's image.
    affordance : "model" (default: the shipped SG-U-Net++) | "oracle" | "analytic"
    oracle_max_tilt_deg : float
        Steepest surface (degrees from horizontal) the oracle affordance marks.
    oracle_relax_tilts_deg : tuple of float
        When no grasp is found, the oracle is asked again with these steeper limits in turn (a cell
        policy: with nothing flat left, try what is reachable).
    oracle_margin_m : float
        The oracle erodes silhouettes and faces by the cup radius plus this.
    planner : PlannerConfig
    timing : MotionTiming
    suction : SuctionConfig
    time_step_s, transport_time_step_s : float
        Physics step near the bin (approach, grasp, lift) and during free motions (carry, return).
    solver_iterations : int
    drive_force_n, approach_force_n : float
        Drive force limit in free motion; push limit during the approach (on top of the gripper's weight).
    stall_tolerance_m : float
        An approach that stops farther than this short of its target counts as a collision (as does one
        that stops short against the bin or the tote).
    max_axis_tilt_deg : float
        Reach limit: largest angle of the gripper axis from vertical.
    approach_tilt_deg : float
        Cell policy, off by default: a single-cup grasp whose gripper collides (next to a wall, say) is
        tried turned about its cup's axis and then tilted by this much about its contact point (the seal
        test judges the tilted cup against the surface). Measured with 10 deg (docs/simulation.md): no
        more objects cleared, and the single-cup baseline's success on boxes fell from 93 to 86 %.
    carry_clearance_m : float
        Gap kept under a carried load: it is lifted until its lowest point is this far above the
        higher of the bin rim and the pile, and dropped from this far above the tote's rim.
    settle_steps : int
        Most physics steps to settle each drop batch when filling.
    max_attempts, max_consecutive_failures, max_no_grasp : int or None
        Stop rules (``max_attempts`` default: 3 x count).
    retry_exclusion_m, retry_memory : float, int
        Cell policy after a failed attempt: for the next ``retry_memory`` attempts the affordable regions
        (connected in the image) within ``retry_exclusion_m`` of where its active cups were are 0
        (0 turns it off).
    frames : int
        Attempts of which rendered frames are saved (when a frames folder is given).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    objects: ObjectSet = "boxes"
    count: int | None = Field(None, ge=1, le=500)
    objects_dir: Path | None = None
    wave_size: int | None = Field(None, ge=1, le=500)
    max_object_mass_kg: float | Literal["auto"] | None = "auto"
    gripper: str = "two-cup"
    bin_inner_m: tuple[float, float, float] = (0.60, 0.40, 0.20)
    tote_inner_m: tuple[float, float, float] = (0.40, 0.30, 0.15)
    tote_gap_m: float = Field(0.10, ge=0)
    camera_height_m: float = Field(0.75, gt=0)
    width: int = Field(640, ge=32, le=2048)
    height: int = Field(480, ge=32, le=2048)
    focal_ref: float = Field(0.96, gt=0)
    noise: bool = True
    affordance: AffordanceSource = "model"
    oracle_max_tilt_deg: float = Field(30.0, gt=0, lt=90)
    oracle_relax_tilts_deg: tuple[float, ...] = (45.0, 60.0)
    oracle_margin_m: float = Field(0.001, ge=0)
    planner: PlannerConfig = PlannerConfig()
    timing: MotionTiming = MotionTiming()
    suction: SuctionConfig = SuctionConfig()
    time_step_s: float = Field(1.0 / 240.0, gt=0, le=0.02)
    transport_time_step_s: float = Field(1.0 / 120.0, gt=0, le=0.02)
    solver_iterations: int = Field(30, ge=1, le=500)
    drive_force_n: float = Field(300.0, gt=0)
    approach_force_n: float = Field(5.0, gt=0)
    stall_tolerance_m: float = Field(0.01, gt=0)
    max_axis_tilt_deg: float = Field(60.0, gt=0, le=90)
    approach_tilt_deg: float = Field(0.0, ge=0, le=30)
    carry_clearance_m: float = Field(0.05, gt=0)
    settle_steps: int = Field(480, ge=10)
    max_attempts: int | None = Field(None, ge=1)
    max_consecutive_failures: int = Field(10, ge=1)
    max_no_grasp: int = Field(3, ge=1)
    retry_exclusion_m: float = Field(0.02, ge=0)
    retry_memory: int = Field(3, ge=0)
    frames: int = Field(2, ge=0)

    @model_validator(mode="after")
    def _check(self) -> "CellConfig":
        if min(self.bin_inner_m) <= 0 or min(self.tote_inner_m) <= 0:
            raise ValueError("bin_inner_m and tote_inner_m must be > 0")
        if self.camera_height_m < self.bin_inner_m[2] + 0.15:
            raise ValueError(f"camera_height_m must be >= the wall height + 0.15, got {self.camera_height_m}")
        return self

    @property
    def n_objects(self) -> int:
        """Objects per trial."""
        return int(self.count if self.count is not None else DEFAULT_COUNTS[self.objects])

    @property
    def attempt_limit(self) -> int:
        """Executed attempts after which a trial stops."""
        return int(self.max_attempts if self.max_attempts is not None else 3 * self.n_objects)

    def load_gripper(self) -> GripperSpec:
        """The gripper spec named by ``gripper``."""
        return load_gripper(self.gripper)

    def mass_limit_kg(self, gripper: GripperSpec) -> float | None:
        """The object mass limit in kilograms (``max_object_mass_kg`` resolved), or None."""
        if self.max_object_mass_kg == "auto":
            return cup_forces_n(gripper, self.suction) / (2.0 * 9.81)
        return None if self.max_object_mass_kg is None else float(self.max_object_mass_kg)


# ------------------------------------------------------------------------------------ affordance


def oracle_affordance(
    depth: np.ndarray,
    segmentation: np.ndarray,
    intrinsics: Intrinsics,
    T_world_camera: np.ndarray,
    cup_radius_m: float,
    *,
    max_tilt_deg: float = 30.0,
    crease_deg: float = 20.0,
    margin_m: float = 0.0,
) -> np.ndarray:
    """Simulator-side affordance from a clean render and its segmentation.

    A pixel is affordable when it shows an object (label >= 1, never the bin), its surface normal
    (estimated from ``depth``) is within ``max_tilt_deg`` of world +z, and it lies at least one cup
    radius (in pixels at its depth) inside the object's visible silhouette and away from its creases
    (pixels where the normal turns by more than ``crease_deg`` within 2 pixels), so that a rim does not
    straddle a box's edge onto a side face while a ball's cap keeps its full width. Affordable pixels get
    ``0.6 + 0.4 x c`` with ``c`` in (0, 1] the distance to the silhouette's edge over the largest such
    distance on that object (centres first, like the stability term of the learned affordance); all
    others 0.

    Parameters
    ----------
    depth : (H, W) float, metres, 0 = nothing
    segmentation : (H, W) int, -1 nothing, 0 bin, k >= 1 object k
    intrinsics : Intrinsics
    T_world_camera : (4, 4) float
    cup_radius_m : float, metres
    max_tilt_deg, crease_deg : float, keyword-only, degrees
    margin_m : float, keyword-only, metres
        Extra erosion beyond the cup radius (pixel rounding, normal smoothing and depth noise move the
        planner's contact by a few millimetres).

    Returns
    -------
    (H, W) float32 in [0, 1]
    """
    from multicup.geometry.normals import normals_from_depth

    depth = np.asarray(depth, dtype=np.float64)
    seg = np.asarray(segmentation)
    if depth.shape != intrinsics.shape or seg.shape != depth.shape:
        raise InputError(f"depth {depth.shape} and segmentation {seg.shape} must both be {intrinsics.shape}")
    lab = np.where(depth > 0, seg, -1).astype(np.int64)
    normals_cam = normals_from_depth(depth.astype(np.float32), intrinsics)
    nz_world = normals_cam @ np.asarray(T_world_camera, dtype=np.float64)[:3, :3].T
    nz = np.nan_to_num(nz_world[..., 2], nan=-1.0)
    up = nz >= math.cos(math.radians(max_tilt_deg))
    with np.errstate(divide="ignore", invalid="ignore"):
        r_px = np.where(depth > 0, (cup_radius_m + margin_m) * intrinsics.fx / np.where(depth > 0, depth, 1.0), np.inf)
    # erode the silhouettes and the faces: a cup next to a box's edge would straddle it even though the
    # side face belongs to the same silhouette
    dist = _edge_distance(lab)
    # creases away from the silhouette's rim (where the smoothed normals bend anyway) split the faces
    fine = normals_from_depth(depth.astype(np.float32), intrinsics, 1, 3) @ np.asarray(T_world_camera, dtype=np.float64)[:3, :3].T
    creases = _creases(fine, crease_deg, step=1) & (dist > 2.0)
    dist = np.minimum(dist, _edge_distance(np.where(creases, -1, lab)))
    ok = (lab >= 1) & (dist >= r_px) & up
    out = np.zeros(depth.shape, np.float32)
    if not ok.any():
        return out
    ids = np.unique(lab[ok])
    maxd = np.zeros(int(ids.max()) + 1)
    maxd[ids] = ndimage.maximum(np.where(ok, dist, 0.0), labels=np.where(ok, lab, 0), index=ids)
    out[ok] = (0.6 + 0.4 * dist[ok] / np.maximum(maxd[lab[ok]], 1e-9)).astype(np.float32)
    return out


def _creases(normals: np.ndarray, crease_deg: float, step: int = 2) -> np.ndarray:
    """(H, W) bool: pixels whose unit normal differs by more than ``crease_deg`` from the one ``step``
    pixels to the right or below (NaN normals count as creases)."""
    cos_t = math.cos(math.radians(crease_deg))
    n = np.nan_to_num(normals, nan=0.0)
    out = ~np.isfinite(normals[..., 0])
    right = np.sum(n[:, :-step] * n[:, step:], axis=-1) < cos_t
    down = np.sum(n[:-step] * n[step:], axis=-1) < cos_t
    out[:, :-step] |= right
    out[:, step:] |= right
    out[:-step] |= down
    out[step:] |= down
    return out


def _edge_distance(labels: np.ndarray) -> np.ndarray:
    """Distance (pixels) of each pixel to the nearest pixel whose 4-neighbour has another label."""
    pad = np.pad(labels, 1, constant_values=-2)
    c = pad[1:-1, 1:-1]
    edge = (c != pad[:-2, 1:-1]) | (c != pad[2:, 1:-1]) | (c != pad[1:-1, :-2]) | (c != pad[1:-1, 2:])
    return ndimage.distance_transform_edt(~edge)


AffordanceFn = Callable[[np.ndarray, Intrinsics, np.ndarray], np.ndarray]


def learned_affordance_fn() -> AffordanceFn:
    """The bundled SG-U-Net++ (``multicup.affordance.network``) as an ``affordance_fn``."""
    try:
        from multicup.affordance.network import load_default_model, predict
    except ImportError as exc:
        raise ConfigError(f"affordance 'model' needs multicup.affordance.network, which is not available ({exc})") from None
    model = load_default_model()

    def fn(depth, intrinsics, T_world_camera):
        return predict(model, depth, intrinsics).affordance

    return fn


def analytic_affordance_fn(background: np.ndarray | None = None) -> AffordanceFn:
    """The analytic backend (``multicup.affordance.analytic``), segmentation-free, with an empty-bin
    ``background`` depth so that the bin itself is never affordable."""
    try:
        from multicup.affordance.analytic import analytic_affordance
    except ImportError as exc:
        raise ConfigError(f"affordance 'analytic' needs multicup.affordance.analytic, which is not available ({exc})") from None

    def fn(depth, intrinsics, T_world_camera):
        return analytic_affordance(depth, intrinsics, T_world_camera=T_world_camera, background=background).affordance

    return fn


# ------------------------------------------------------------------------------------------ planners


def plan_single(observation: Observation, affordance: np.ndarray, gripper: GripperSpec, config: PlannerConfig,
                T_world_tcp_current: np.ndarray) -> list[Grasp]:
    """The paper's single-object baseline (its ref. [39]): the planner's own single-cup fallback.

    Ranked grasps, best first: the highest-affordance points, each with the cup that reaches it by the
    least motion, after the planner's refinement. Until the planner has a single-cup option this calls
    :func:`multicup.plan` with a voxel threshold no voxel can reach, so the multi-cup search finds
    nothing and the pipeline takes its single-cup path (same normals, checks and refinement).
    """
    from multicup.planner.pipeline import plan

    single_only = config.model_copy(update={"single_cup_only": True})
    result = plan(observation, affordance, gripper, single_only, T_world_tcp_current)
    return ([result.best] if result.best is not None else []) + list(result.alternatives)


# ------------------------------------------------------------------------------------------ the cell


@dataclass
class _Obj:
    body: int
    spec: Any
    index: int  # 0..count-1 in the trial's object list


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
    from multicup.planner.single_cup import align_rotation

    return align_rotation(R, np.array([0.0, 0.0, 1.0]))


class PickingCell:
    """The cell in a live client: bin, tote, camera, gripper, suction and the objects.

    Parameters
    ----------
    client : multicup.sim.scene.SimClient
    config : CellConfig
    gripper : GripperSpec
    visual : bool
        Give the gripper visual shapes (for rendered frames).
    """

    def __init__(self, client, config: CellConfig, gripper: GripperSpec, *, visual: bool = False) -> None:
        from multicup.sim.camera import look_at_pose
        from multicup.sim.world import BinSpec, build_bin

        self.client = client
        self.config = config
        self.gripper = gripper
        p, cid = client.p, client.id
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setTimeStep(config.time_step_s, physicsClientId=cid)
        p.setPhysicsEngineParameter(deterministicOverlappingPairs=1, numSolverIterations=config.solver_iterations,
                                    physicsClientId=cid)
        self.dt = config.time_step_s
        self.bin = BinSpec(tuple(config.bin_inner_m), 0.01)
        self.bin_ids, self.ground_id = build_bin(client, self.bin, ground=True)
        self.tote_center = np.array([config.bin_inner_m[0] / 2 + 0.02 + config.tote_gap_m + config.tote_inner_m[0] / 2, 0.0, 0.0])
        self.tote_ids = self._build_tote()
        self.static_ids = tuple(self.bin_ids) + tuple(self.tote_ids) + ((self.ground_id,) if self.ground_id is not None else ())
        cam = np.array([0.0, 0.0, config.camera_height_m])
        self.T_world_camera = look_at_pose(cam, cam - np.array([0, 0, 1.0]))
        fx = config.focal_ref * config.width
        self.intrinsics = Intrinsics(fx, fx, (config.width - 1) / 2, (config.height - 1) / 2, config.width, config.height)
        self.T_home = np.eye(4)
        self.T_home[:3, 3] = cam + np.array([0, 0, 0.005])
        self.body = GripperBody(client, gripper, self.T_home, geometry=GripperGeometry(),
                                drive_force_n=config.drive_force_n, visual=visual)
        self.probe = ApproachProbe(client, gripper)
        self.hold = SuctionHold(client, self.body.id, gripper.cups, gripper.cup_radius_m, config.suction)
        self.objects: list[_Obj] = []
        self.sim_time_s = 0.0
        self.frame_hook: Callable[[str], None] | None = None

    # -- building
    def _build_tote(self) -> tuple[int, ...]:
        p, cid = self.client.p, self.client.id
        ix, iy, h = self.config.tote_inner_m
        t = 0.01
        cx = float(self.tote_center[0])
        # a 5 cm floor (top at z = 0): dropped objects reach ~2 m/s, 1.7 cm per step at 120 Hz, and
        # would tunnel through a 1 cm one
        boxes = [((ix / 2 + t, iy / 2 + t, 0.025), (cx, 0, -0.025))]
        for sx in (1, -1):
            boxes.append(((t / 2, iy / 2 + t, h / 2), (cx + sx * (ix / 2 + t / 2), 0, h / 2)))
        for sy in (1, -1):
            boxes.append(((ix / 2, t / 2, h / 2), (cx, sy * (iy / 2 + t / 2), h / 2)))
        ids = []
        for half, pos in boxes:
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(half), physicsClientId=cid)
            vis = p.createVisualShape(p.GEOM_BOX, halfExtents=list(half), rgbaColor=[0.55, 0.35, 0.25, 1.0], physicsClientId=cid)
            ids.append(p.createMultiBody(0.0, col, vis, list(pos), physicsClientId=cid))
        return tuple(ids)

    def in_bin(self, pos: np.ndarray) -> bool:
        ix, iy, _ = self.bin.inner_size_m
        return abs(pos[0]) <= ix / 2 and abs(pos[1]) <= iy / 2 and pos[2] >= -0.005

    def in_tote(self, pos: np.ndarray) -> bool:
        ix, iy, h = self.config.tote_inner_m
        d = pos - self.tote_center
        return abs(d[0]) <= ix / 2 and abs(d[1]) <= iy / 2 and -0.005 <= pos[2] <= h + 0.05

    def position(self, body: int) -> np.ndarray:
        """Centre of a body's bounding box, world (3,) metres (robust to mesh models whose origin is
        at their base, unlike the base position)."""
        lo, hi = self.client.p.getAABB(body, physicsClientId=self.client.id)
        return (np.asarray(lo) + np.asarray(hi)) / 2.0

    def fill(self, specs: Sequence, indices: Sequence[int], rng: np.random.Generator, batch: int = 6) -> int:
        """Drop objects into the bin in batches, settling after each; re-drop any that land outside.

        Returns the number of physics steps taken (not counted as picking time).
        """
        from multicup.sim.drop import plan_drop, settle

        todo = list(zip(indices, specs))
        steps = 0
        for _ in range(6):
            if not todo:
                break
            again = []
            for s in range(0, len(todo), batch):
                chunk = todo[s : s + batch]
                pos, quat = plan_drop(rng, [sp for _, sp in chunk], self.bin)
                new = [(_Obj(create_set_body(self.client, sp, x, q), sp, i)) for (i, sp), x, q in zip(chunk, pos, quat)]
                n, _, _ = settle(self.client, [o.body for o in self.objects + new], max_steps=self.config.settle_steps)
                steps += n
                for o in new:
                    if self.in_bin(self.position(o.body)):
                        self.objects.append(o)
                    else:
                        self.client.p.removeBody(o.body, physicsClientId=self.client.id)
                        again.append((o.index, o.spec))
            todo = again
        for i, sp in todo:  # could not be placed after 6 rounds: put them in gently, one by one
            pos, quat = plan_drop(rng, [sp], self.bin)
            pos[0, 2] = min(pos[0, 2], self.bin.inner_size_m[2] + sp.bounding_radius_m + 0.01)
            self.objects.append(_Obj(create_set_body(self.client, sp, pos[0], quat[0]), sp, i))
            steps += settle(self.client, [o.body for o in self.objects], max_steps=self.config.settle_steps)[0]
        return steps

    def add_object(self, spec, position, quaternion_xyzw=(0.0, 0.0, 0.0, 1.0), index: int | None = None) -> int:
        """Put one object into the cell at a pose (for hand-built scenes); returns its body id."""
        body = create_set_body(self.client, spec, position, quaternion_xyzw)
        self.objects.append(_Obj(body, spec, len(self.objects) if index is None else int(index)))
        return body

    # -- perception
    def capture(self) -> tuple[np.ndarray, np.ndarray]:
        """Clean depth (H, W) float32 metres and segmentation (H, W) int32 (-1 nothing, 0 bin/tote/ground,
        k >= 1 = 1 + the object's trial index) from the home camera."""
        from multicup.sim.camera import render_depth

        depth, body_ids = render_depth(self.client, self.intrinsics, self.T_world_camera, near_m=0.1, far_m=3.0)
        top = max([int(body_ids.max(initial=-1))] + [o.body for o in self.objects] + list(self.static_ids))
        lut = np.full(top + 2, -1, np.int32)
        lut[np.asarray(self.static_ids) + 1] = 0
        for o in self.objects:
            lut[o.body + 1] = o.index + 1
        return depth, lut[np.clip(body_ids, -1, None) + 1]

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
        objects = [o.body for o in self.objects]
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
                            [o.body for o in self.objects], cfg.suction, ray_mask=RAY_MASK)
        seal_map = {int(k): s for k, s in zip(active, seals)}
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
        self.hold.restore_collisions([o.body for o in self.objects])
        return AttemptOutcome(failure is None, failure, delivered, sealed, reasons, self.sim_time_s - t0, returned,
                              [f"{ph}:{e.reason}:cup{e.cup}" for ph, e in events])

    def pile_top(self, exclude=()) -> float:
        """Highest point (world z, metres) of the objects in the bin, ``exclude`` left out."""
        skip = set(exclude)
        p, cid = self.client.p, self.client.id
        tops = [p.getAABB(o.body, physicsClientId=cid)[1][2] for o in self.objects if o.body not in skip]
        return float(max(tops, default=0.0))

    def hang_below(self, bodies, T_world_tcp: np.ndarray) -> float:
        """How far (metres) the held ``bodies`` reach below the TCP."""
        p, cid = self.client.p, self.client.id
        lows = [p.getAABB(b, physicsClientId=cid)[0][2] for b in bodies]
        return float(max(0.0, T_world_tcp[2, 3] - min(lows, default=T_world_tcp[2, 3])))

    @property
    def gripper_weight_n(self) -> float:
        return self.body.geometry.mass_kg * 9.81

    def _collect_tote(self) -> list[int]:
        """Remove objects that lie in the tote; returns their trial indices."""
        out = []
        for o in list(self.objects):
            if self.in_tote(self.position(o.body)):
                self.client.p.removeBody(o.body, physicsClientId=self.client.id)
                self.objects.remove(o)
                out.append(o.index)
        return out

    def _tidy(self) -> int:
        """Objects outside the bin and the tote go back into the bin (dropped in from above)."""
        self._collect_tote()
        p, cid = self.client.p, self.client.id
        ix, iy, h = self.bin.inner_size_m
        n = 0
        for k, o in enumerate(self.objects):
            if not self.in_bin(self.position(o.body)):
                x = 0.25 * ix * math.cos(1.3 * (o.index + k))
                y = 0.25 * iy * math.sin(1.7 * (o.index + k))
                p.resetBasePositionAndOrientation(o.body, [x, y, h + o.spec.bounding_radius_m + 0.02], [0, 0, 0, 1], physicsClientId=cid)
                p.resetBaseVelocity(o.body, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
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


# --------------------------------------------------------------------------------------------- trial


@dataclass(frozen=True)
class TrialSpec:
    """One trial: an object set, a planner, a trial index and the run seed (plus the cell config)."""

    planner: str
    trial: int
    seed: int
    config: CellConfig

    @property
    def objects(self) -> str:
        return self.config.objects

    @property
    def key(self) -> tuple[str, str, int]:
        """``(objects, planner, trial)``, unique within a run."""
        return (self.config.objects, self.planner, self.trial)


@dataclass
class TrialResult:
    """Summary of one trial (one line of ``trials.jsonl``); ``attempts`` are the attempt records."""

    objects: str
    planner: str
    trial: int
    seed: int
    count: int
    picked: int
    attempts: int
    successes: int
    no_grasp: int
    cleared: bool
    stop_reason: str
    sim_time_s: float
    compute_time_s: float
    wall_time_s: float
    waves: int
    returned: int
    stuck_waves: int = 0
    records: list[dict] = field(default_factory=list, repr=False)

    def summary(self) -> dict:
        """JSON-ready dict without the attempt records."""
        d = dataclasses.asdict(self)
        d.pop("records")
        return d


def trial_rng(seed: int, trial: int, objects: str, *stream: int) -> np.random.Generator:
    """The generator of one random stream of a trial; independent of the planner."""
    return np.random.default_rng([int(seed), int(trial), _SET_INDEX[objects], *stream])


def make_affordance_fns(cell: PickingCell, source: str, holder: dict) -> list[AffordanceFn]:
    """The affordance functions of a source, in the order :func:`choose_grasp` tries them.

    ``oracle``: one per tilt limit (``oracle_max_tilt_deg``, then ``oracle_relax_tilts_deg``), reading
    the clean render and segmentation that :func:`choose_grasp` leaves in ``holder``. ``model`` and
    ``analytic``: one each (the analytic one with the empty bin's depth as background, so call this
    before the bin is filled).
    """
    if source == "oracle":
        radius = cell.gripper.cup_radius_m
        margin = cell.config.oracle_margin_m

        def make(tilt: float) -> AffordanceFn:
            def fn(depth, intrinsics, T_world_camera):
                return oracle_affordance(holder["clean"], holder["seg"], intrinsics, T_world_camera, radius,
                                         max_tilt_deg=tilt, margin_m=margin)

            fn.tilt_deg = tilt  # type: ignore[attr-defined]
            return fn

        return [make(t) for t in (cell.config.oracle_max_tilt_deg, *cell.config.oracle_relax_tilts_deg)]
    if source == "model":
        return [learned_affordance_fn()]
    background, _ = cell.capture()
    return [analytic_affordance_fn(background)]


def run_trial(
    spec: TrialSpec,
    on_attempt: Callable[[dict], None] | None = None,
    *,
    frames_dir: str | Path | None = None,
    affordance_fn: AffordanceFn | None = None,
) -> TrialResult:
    """Run one picking trial in its own PyBullet client.

    Parameters
    ----------
    spec : TrialSpec
    on_attempt : callable, optional
        Called with each attempt record (a JSON-ready dict) as soon as the attempt ends.
    frames_dir : path, optional, keyword-only
        Save overview frames (PNG) of the first ``config.frames`` attempts and of the end here.
    affordance_fn : callable, optional, keyword-only
        ``(depth, intrinsics, T_world_camera) -> (H, W) float32 in [0, 1]``; overrides ``config.affordance``.

    Returns
    -------
    TrialResult (deterministic in ``spec`` except the measured ``compute_time_s`` and ``wall_time_s``)
    """
    from multicup.sim.client import SimClient
    from multicup.sim.sensor import SensorNoiseConfig, sample_sensor_params

    if spec.planner not in PLANNERS:
        raise InputError(f"planner must be one of {PLANNERS}, got {spec.planner!r}")
    wall0 = time.perf_counter()
    cfg = spec.config
    gripper = cfg.load_gripper()
    catalog = set_catalog(cfg.objects, cfg.objects_dir)
    n = cfg.n_objects
    rng_objects = trial_rng(spec.seed, spec.trial, cfg.objects, 0)
    limit = cfg.mass_limit_kg(gripper)
    specs = [sample_set_object(cfg.objects, rng_objects, catalog, max_mass_kg=limit) for _ in range(n)]
    sensor = sample_sensor_params(trial_rng(spec.seed, spec.trial, cfg.objects, 1), SensorNoiseConfig(), cfg.width)
    wave = cfg.wave_size or n
    waves = [list(range(s, min(s + wave, n))) for s in range(0, n, wave)]
    frames = Path(frames_dir) if frames_dir is not None else None
    if frames is not None:
        frames.mkdir(parents=True, exist_ok=True)

    records: list[dict] = []
    picked = attempts = successes = no_grasp_total = returned = 0
    compute_total = 0.0
    stop = "cleared"
    with SimClient() as client:
        cell = PickingCell(client, cfg, gripper, visual=frames is not None)
        holder: dict = {}
        aff_fns = [affordance_fn] if affordance_fn is not None else make_affordance_fns(cell, cfg.affordance, holder)
        state = {"attempt": 0}
        if frames is not None:
            cell.frame_hook = lambda tag: (
                _save_frame(cell, frames / f"{cfg.objects}_{spec.planner}_t{spec.trial}_a{state['attempt']:03d}_{tag}.png")
                if state["attempt"] <= cfg.frames else None
            )
        stuck_waves = 0
        memory: list[tuple[int, np.ndarray]] = []  # (attempt number it expires after, failed cup centres)
        for w, idx in enumerate(waves):
            cell.fill([specs[i] for i in idx], idx, trial_rng(spec.seed, spec.trial, cfg.objects, 2, w))
            if frames is not None and w == 0:
                _save_frame(cell, frames / f"{cfg.objects}_{spec.planner}_t{spec.trial}_start.png")
            consecutive = no_grasp_run = 0
            ended = None
            while cell.objects:
                if attempts >= cfg.attempt_limit:
                    ended = "max_attempts"
                    break
                if consecutive >= cfg.max_consecutive_failures or no_grasp_run >= cfg.max_no_grasp:
                    if w + 1 < len(waves):  # stuck: leave what is left and drop the next wave on top
                        stuck_waves += 1
                    else:
                        ended = "consecutive_failures" if consecutive >= cfg.max_consecutive_failures else "no_grasp"
                    break
                rng_cap = trial_rng(spec.seed, spec.trial, cfg.objects, 3, attempts + no_grasp_total)
                memory = [m for m in memory if m[0] > attempts]
                avoid = np.concatenate([m[1] for m in memory]) if memory else None
                base, chosen = choose_grasp(cell, spec.planner, aff_fns, holder, sensor if cfg.noise else None, rng_cap,
                                            avoid_world=avoid)
                sim0 = base.pop("_sim0")
                compute_total += base["compute_time_s"]
                base = {"objects": cfg.objects, "planner": spec.planner, "trial": spec.trial, "seed": spec.seed,
                        "wave": w} | base
                if chosen is None:
                    no_grasp_total += 1
                    no_grasp_run += 1
                    rec = base | {
                        "attempt": attempts + 1, "executed": False, "success": False, "objects_picked": 0,
                        "active_cups": [], "sealed_cups": [], "mode": "none", "planned_objects": 0,
                        "failure": "no_grasp", "sim_time_s": cell.sim_time_s - sim0,
                    }
                else:
                    no_grasp_run = 0
                    attempts += 1
                    state["attempt"] = attempts
                    out = cell.execute(chosen)
                    picked += len(out.delivered)
                    returned += out.returned
                    successes += int(out.success)
                    consecutive = 0 if out.success else consecutive + 1
                    if not out.success and cfg.retry_memory > 0 and cfg.retry_exclusion_m > 0:
                        memory.append((attempts + cfg.retry_memory, chosen.cup_centers[chosen.active_cups].copy()))
                    rec = base | {
                        "attempt": attempts, "executed": True, "success": out.success,
                        "objects_picked": len(out.delivered), "active_cups": [bool(x) for x in chosen.active_cups],
                        "sealed_cups": out.sealed_cups, "seal_reasons": out.seal_reasons, "mode": chosen.mode,
                        "planned_objects": int(chosen.n_objects), "failure": out.failure,
                        "sim_time_s": cell.sim_time_s - sim0, "returned": out.returned, "hold_events": out.events,
                    }
                rec["cumulative_sim_time_s"] = cell.sim_time_s
                rec["cumulative_picked"] = picked
                records.append(rec)
                if on_attempt is not None:
                    on_attempt(rec)
            if ended is not None:
                stop = ended
                break
        cleared = picked >= n and not cell.objects
        if cleared:
            stop = "cleared"
        if frames is not None:
            _save_frame(cell, frames / f"{cfg.objects}_{spec.planner}_t{spec.trial}_end.png")
        sim_total = cell.sim_time_s
    return TrialResult(
        objects=cfg.objects, planner=spec.planner, trial=spec.trial, seed=spec.seed, count=n, picked=picked,
        attempts=attempts, successes=successes, no_grasp=no_grasp_total, cleared=cleared, stop_reason=stop,
        sim_time_s=sim_total, compute_time_s=compute_total, wall_time_s=time.perf_counter() - wall0,
        waves=len(waves), returned=returned, stuck_waves=stuck_waves, records=records,
    )


def choose_grasp(cell: PickingCell, planner: str, affordance_fns: AffordanceFn | Sequence[AffordanceFn], holder: dict,
                 sensor=None, rng: np.random.Generator | None = None,
                 avoid_world: np.ndarray | None = None) -> tuple[dict, Grasp | None]:
    """Capture at home, compute the affordance, plan, and take the first ranked grasp that passes the
    pre-checks (trying yaw variants of single-cup grasps, and for ``multi`` the single-cup fallback
    once the multi-cup grasps are used up).

    Parameters
    ----------
    cell : PickingCell, with the gripper at home
    planner : "single" | "multi"
    affordance_fns : callable ``(depth, intrinsics, T_world_camera) -> (H, W)``, or a list of them
        tried in turn until one gives an executable grasp (:func:`make_affordance_fns`)
    holder : dict
        Receives the clean render (``clean``) and segmentation (``seg``) for the oracle.
    sensor : SensorParams or None
        Depth noise of the planner's image (None: the clean render).
    rng : np.random.Generator, optional
        Noise of this capture.
    avoid_world : (P, 3) float, optional, metres
        Points where recent attempts failed: every affordable region within ``config.retry_exclusion_m``
        of them is set to 0 (so that the same failing grasp is not tried again and again).

    Returns
    -------
    record : dict
        Timing and candidate counts of this capture (``affordance_time_s``, ``planning_time_s``,
        ``compute_time_s``, ``candidates``, ``candidates_tried``, ``skipped``, ``objects_in_bin``) and
        ``_sim0``, the simulated time before the capture.
    grasp : Grasp or None
    """
    from multicup.sim.sensor import apply_sensor_model

    cfg = cell.config
    gripper = cell.gripper
    sim0 = cell.sim_time_s
    cell.dwell(cfg.timing.capture_s, cfg.time_step_s, "capture")
    clean, seg = cell.capture()
    depth = clean
    if sensor is not None:
        depth = apply_sensor_model(clean, cell.intrinsics, sensor, rng or np.random.default_rng(0), segmentation=seg)
    holder["clean"], holder["seg"] = clean, seg
    obs = Observation(depth, cell.intrinsics, cell.T_world_camera)
    fns = [affordance_fns] if callable(affordance_fns) else list(affordance_fns)
    t_aff = t_plan = 0.0
    chosen, tried, skipped, n_cand, level = None, 0, {}, 0, 0
    for level, fn in enumerate(fns):
        c0 = time.perf_counter()
        affordance = np.asarray(fn(depth, cell.intrinsics, cell.T_world_camera), dtype=np.float32)
        if avoid_world is not None and len(avoid_world):
            affordance = _suppress_near(affordance, obs, np.asarray(avoid_world, np.float64), cfg.retry_exclusion_m,
                                        threshold=cfg.planner.affordance_threshold)
        c1 = time.perf_counter()
        chosen, n, t, sk = _first_executable(cell, planner, obs, affordance)
        t_aff += c1 - c0
        t_plan += time.perf_counter() - c1
        n_cand, tried = n_cand + n, tried + t
        for key, v in sk.items():
            skipped[key] = skipped.get(key, 0) + v
        if chosen is not None:
            break
    record = {
        "objects_in_bin": len(cell.objects), "affordance_time_s": t_aff, "planning_time_s": t_plan,
        "compute_time_s": t_aff + t_plan, "candidates": n_cand, "candidates_tried": tried, "skipped": skipped,
        "affordance_level": level, "_sim0": sim0,
    }
    return record, chosen


def _suppress_near(affordance: np.ndarray, obs: Observation, points_world: np.ndarray, radius_m: float, *,
                   threshold: float) -> np.ndarray:
    """Zero the affordance of every connected affordable region (affordance > ``threshold``, the
    planner's ``affordance_threshold``) that comes within ``radius_m`` of any of ``points_world`` (P, 3):
    the surface where a recent attempt failed, not only the spot.

    The regions are those the planner sees as affordable: a network's map is small but positive almost
    everywhere, and its ``> 0`` region is the whole image (with ``> 0`` one failure would blank the map)."""
    from scipy.spatial import cKDTree

    from multicup.geometry.transforms import apply_transform

    cloud = apply_transform(obs.T_world_camera, obs.intrinsics.unproject(obs.depth))
    live = (affordance > threshold) & np.isfinite(cloud[..., 2])
    if not live.any():
        return affordance
    d, _ = cKDTree(points_world).query(cloud[live], k=1)
    near = np.zeros(affordance.shape, bool)
    near[live] = d < radius_m
    regions, _ = ndimage.label(live)
    hit = np.unique(regions[near])
    out = affordance.copy()
    out[np.isin(regions, hit[hit > 0])] = 0.0
    return out


def _first_executable(cell: PickingCell, planner: str, obs: Observation, affordance: np.ndarray):
    """Plan and walk the ranking; returns (grasp or None, candidates, tried, skipped counts)."""
    gripper, cfg = cell.gripper, cell.config
    candidates, plan_mode = _plan(planner, obs, affordance, gripper, cfg.planner, cell.T_home)
    chosen, tried, skipped = None, 0, {}
    fallback_done = plan_mode != "multi"
    k = 0
    while chosen is None:
        if k >= len(candidates):
            if fallback_done:
                break
            candidates = candidates + plan_single(obs, affordance, gripper, cfg.planner, cell.T_home)
            fallback_done = True
            continue
        g = candidates[k]
        k += 1
        tried += 1
        why = cell.precheck(g)
        if why is None:
            chosen = g
            break
        skipped[why] = skipped.get(why, 0) + 1
        if g.mode == "single" and why == "collision":
            # a single cup may turn about its own axis, then also tilt about its contact point: swing
            # the rest of the gripper clear (of a wall, say)
            chosen = next((v for v in single_cup_variants(g, gripper.cups, cfg.approach_tilt_deg)
                           if cell.precheck(v) is None), None)
    return chosen, len(candidates), tried, skipped


def single_cup_variants(grasp: Grasp, cups: np.ndarray, tilt_deg: float) -> list[Grasp]:
    """The poses tried for a single-cup grasp whose gripper collides, in order: turned about the cup's
    axis (:func:`yaw_variants`), then tilted by ``tilt_deg`` about the cup's contact point in 8
    directions (:func:`tilt_variants`), each of those also turned. The active cup stays on its point."""
    out = yaw_variants(grasp, cups)
    if tilt_deg > 0:
        for t in tilt_variants(grasp, cups, tilt_deg):
            out.append(t)
            out.extend(yaw_variants(t, cups))
    return out


def tilt_variants(grasp: Grasp, cups: np.ndarray, tilt_deg: float, directions: int = 8) -> list[Grasp]:
    """A single-cup grasp with its axis tilted by ``tilt_deg`` about its active cup's centre, towards
    ``directions`` azimuths in the gripper's x-y plane; the cup stays on its point and its axis stays
    within ``tilt_deg`` of the planned one (the seal test then judges the tilt against the surface)."""
    from multicup.planner.single_cup import align_rotation

    k = int(np.flatnonzero(grasp.active_cups)[0])
    c = grasp.cup_centers[k]
    R0 = grasp.rotation
    a = math.radians(tilt_deg)
    out = []
    for j in range(directions):
        phi = 2.0 * math.pi * j / directions
        # tipped towards x sin(phi) - y cos(phi): the rotation by tilt_deg about x cos(phi) + y sin(phi)
        towards = R0[:, 0] * math.sin(phi) - R0[:, 1] * math.cos(phi)
        R = align_rotation(R0, R0[:, 2] * math.cos(a) + towards * math.sin(a))
        tcp = c - R @ cups[k]
        out.append(dataclasses.replace(grasp, position=tcp, rotation=R, cup_centers=tcp + cups @ R.T))
    return out


def yaw_variants(grasp: Grasp, cups: np.ndarray, step_deg: float = 30.0) -> list[Grasp]:
    """A single-cup grasp turned about its active cup's axis (the cup stays on its point), in steps of
    ``step_deg`` alternating sides (+30, -30, +60, ...); the rest of the gripper swings around it."""
    k = int(np.flatnonzero(grasp.active_cups)[0])
    c = grasp.cup_centers[k]
    out = []
    for i in range(1, int(round(180.0 / step_deg)) + 1):
        for sign in ((1,) if i * step_deg >= 180.0 - 1e-9 else (1, -1)):
            a = math.radians(sign * i * step_deg)
            Rz = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
            R = grasp.rotation @ Rz
            # keep the active cup where it was: rotate about the axis through it
            tcp = c - R @ cups[k]
            out.append(dataclasses.replace(grasp, position=tcp, rotation=R, cup_centers=tcp + cups @ R.T))
    return out


def _plan(planner: str, obs: Observation, affordance: np.ndarray, gripper: GripperSpec, config: PlannerConfig,
          T_home: np.ndarray) -> tuple[list[Grasp], str]:
    if planner == "single":
        return plan_single(obs, affordance, gripper, config, T_home), "single"
    from multicup.planner.pipeline import plan

    result = plan(obs, affordance, gripper, config, T_home)
    grasps = ([result.best] if result.best is not None else []) + list(result.alternatives)
    return grasps, result.mode


def _save_frame(cell: PickingCell, path: Path, size: tuple[int, int] = (480, 360)) -> None:
    """An overview RGB render of the cell (bin, tote, gripper) as a PNG."""
    from PIL import Image

    p, cid = cell.client.p, cell.client.id
    target = [cell.tote_center[0] / 2, 0.0, 0.1]
    view = p.computeViewMatrix([target[0] - 0.15, -1.05, 0.95], target, [0, 0, 1], physicsClientId=cid)
    proj = p.computeProjectionMatrixFOV(50.0, size[0] / size[1], 0.1, 5.0, physicsClientId=cid)
    with cell.client.silenced():
        _, _, rgb, _, _ = p.getCameraImage(size[0], size[1], view, proj, shadow=0, renderer=cell.client.render_flag,
                                           physicsClientId=cid)
    img = np.asarray(rgb, dtype=np.uint8).reshape(size[1], size[0], 4)[..., :3]
    Image.fromarray(img).save(path)
