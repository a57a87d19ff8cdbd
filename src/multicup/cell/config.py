"""Settings of the picking benchmark: the cell, the trial and its stop rules (:class:`CellConfig`).

Everything about the cell and a trial besides the planner, the seed and the trial index; validated
(frozen pydantic, unknown keys are errors). SI units: metres, seconds, newtons, kilograms.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from multicup.cell.suction import SuctionConfig, cup_forces_n
from multicup.cell.timing import MotionTiming
from multicup.config import PlannerConfig
from multicup.gripper import GripperSpec, load_gripper

ObjectSet = Literal["boxes", "fruits", "daily", "packed-boxes"]
PlannerName = Literal["single", "multi", "multi-j"]
AffordanceSource = Literal["oracle", "model", "analytic"]

#: The object sets; a trial's random streams use the set's index here (:func:`multicup.cell.trial.trial_rng`),
#: so a new set goes last and the records of the others stay as they were. ``packed-boxes`` is ours, not
#: the paper's: identical retail boxes flush in the bin (:mod:`multicup.cell.trial`).
OBJECT_SETS: tuple[str, ...] = ("boxes", "fruits", "daily", "packed-boxes")
PLANNERS: tuple[str, ...] = ("single", "multi", "multi-j")
#: Objects per trial in the paper: 50 boxes, 50 fruits, 51 daily necessities (and 50 packed boxes).
DEFAULT_COUNTS = {"boxes": 50, "fruits": 50, "daily": 51, "packed-boxes": 50}


class CellConfig(BaseModel):
    """Everything about the cell and the trial besides the planner, the seed and the trial index.

    Distances in metres, times in seconds, forces in newtons (frozen; unknown keys are errors).

    Attributes
    ----------
    objects : "boxes" | "fruits" | "daily" | "packed-boxes"
        ``packed-boxes``: packed bins of boxes placed flush, one after the other (see
        :mod:`multicup.cell.trial`); procedural only (no ``objects_dir``).
    count : int or None
        Objects per trial (default :data:`DEFAULT_COUNTS`: 50 / 50 / 51 / 50).
    objects_dir : path or None
        A folder of ``*/model.urdf`` (e.g. the shared ``ycb`` folder): use its models instead of the
        procedural shapes. Read at run time, never copied.
    wave_size : int or None
        Most objects in the bin at once; None (default): all of them (see :mod:`multicup.cell.trial`).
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
        See :func:`multicup.cell.policy.make_affordance_fns`.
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
        if self.objects == "packed-boxes" and self.objects_dir is not None:
            # refused here, before any trial runs (the set's boxes are procedural)
            raise ValueError(f"the 'packed-boxes' set is procedural: objects_dir does not apply, got {self.objects_dir}")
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
