"""One picking trial (paper Sec. 6.2, Table 2): fill the bin, then capture, plan and pick until a stop rule.

One PyBullet ``DIRECT`` client per trial (:class:`multicup.cell.picking.PickingCell`); everything random
comes from ``(seed, trial, object set)`` (:func:`trial_rng`), never from the planner, so both planners
face the same bins.

All objects of a trial are dropped into the bin at the start, as in the paper (which cleared 50 boxes,
50 fruits and 51 daily necessities from one bin); with ``wave_size`` they come in waves of at most that
many instead: when the bin is clear the next wave is dropped in; refilling costs no simulated time.

Stop rules: all objects delivered (``cleared``), ``max_attempts`` executed attempts,
``max_consecutive_failures`` failed attempts in a row, or ``max_no_grasp`` captures in a row with no
executable grasp. The last two end only the last wave: an earlier wave that gets stuck keeps what is
left and the next wave is dropped on top (``stuck_waves`` counts it).

``packed-boxes`` (:data:`multicup.sim.object_sets.PACKED_SETS`) is not dropped: a wave is one packed bin,
a plan of :func:`multicup.sim.object_sets.plan_packed_boxes` for the cell's bin (wave ``w`` from stream
``(2, w)``; a plan with a box over the mass limit is drawn again), truncated to what is left of the count
(and to ``wave_size``, if set). Its boxes are created at the planned poses, flush, and settled
(:meth:`multicup.cell.picking.PickingCell.place`); the next bin is placed when this one is empty. So a
trial of 50 boxes is about two bins (a plan holds 3-112 boxes, median 28). Stuck rule: a packed layer
cannot be laid on a pile, so a packed wave that gets stuck ends the trial with the stop reason of the
rule that fired (``consecutive_failures`` or ``no_grasp``, ``cleared`` false); ``stuck_waves`` stays 0.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, TypedDict

import numpy as np

from multicup.affordance.source import AffordanceFn
from multicup.cell.config import OBJECT_SETS, PLANNERS, CellConfig
from multicup.cell.frames import save_frame
from multicup.cell.picking import PickingCell
from multicup.cell.policy import choose_grasp, make_affordance_fns
from multicup.errors import InputError
from multicup.sim.bullet_client import SimClient
from multicup.sim.object_sets import PACKED_SETS, plan_packed_boxes, sample_set_object, set_catalog
from multicup.sim.packing import PackingPlan
from multicup.sim.sensor import SensorNoiseConfig, sample_sensor_params
from multicup.sim.world import BinSpec

_SET_INDEX = {name: i for i, name in enumerate(OBJECT_SETS)}


@dataclass(frozen=True)
class TrialSpec:
    """One trial: an object set, a planner, a trial index and the run seed (plus the cell config)."""

    planner: str
    trial: int
    seed: int
    config: CellConfig

    @property
    def objects(self) -> str:
        """The object set (``config.objects``)."""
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
    records: list[AttemptRecord] = field(default_factory=list, repr=False)

    def summary(self) -> dict:
        """JSON-ready dict without the attempt records."""
        d = dataclasses.asdict(self)
        d.pop("records")
        return d


def trial_rng(seed: int, trial: int, objects: str, *stream: int) -> np.random.Generator:
    """The generator of one random stream of a trial; independent of the planner."""
    return np.random.default_rng([int(seed), int(trial), _SET_INDEX[objects], *stream])


def packed_waves(seed: int, trial: int, objects: str, bin_spec: BinSpec, count: int, *,
                 wave_size: int | None = None, max_mass_kg: float | None = None) -> list[PackingPlan]:
    """The packed bins of a trial of a packed set, in order: ``count`` objects in all.

    Bin ``w`` is :func:`multicup.sim.object_sets.plan_packed_boxes` from :func:`trial_rng` stream
    ``(2, w)``, cut to its first ``min(len(plan), objects left, wave_size)`` boxes (a prefix keeps every
    upper-layer box on its support). Pure: the same arguments give the same plans.

    Parameters
    ----------
    seed, trial : int
    objects : str
        A set of :data:`multicup.sim.object_sets.PACKED_SETS`.
    bin_spec : BinSpec
        The cell's bin (``PickingCell.bin``).
    count : int
        Objects in the trial, >= 1.
    wave_size, max_mass_kg : int or None, float or None, keyword-only
        Most boxes per bin; the mass limit of a box, kilograms.

    Returns
    -------
    list of PackingPlan
        ``positions (M, 3)`` world metres, ``quaternions_xyzw (M, 4)``; the box of trial index ``i`` is
        the ``i``-th over the plans in order.
    """
    if objects not in PACKED_SETS:
        raise InputError(f"objects must be one of {PACKED_SETS}, got {objects!r}")
    if count < 1:
        raise InputError(f"count must be >= 1, got {count}")
    plans: list[PackingPlan] = []
    left = count
    while left > 0:
        plan = plan_packed_boxes(trial_rng(seed, trial, objects, 2, len(plans)), bin_spec, max_mass_kg=max_mass_kg)
        k = min(len(plan.specs), left, wave_size or left)
        plans.append(dataclasses.replace(plan, specs=list(plan.specs[:k]), positions=plan.positions[:k],
                                         quaternions_xyzw=plan.quaternions_xyzw[:k]))
        left -= k
    return plans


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
    if spec.planner not in PLANNERS:
        raise InputError(f"planner must be one of {PLANNERS}, got {spec.planner!r}")
    wall0 = time.perf_counter()
    cfg = spec.config
    gripper = cfg.load_gripper()
    catalog = set_catalog(cfg.objects, cfg.objects_dir)
    n = cfg.n_objects
    limit = cfg.mass_limit_kg(gripper)
    packed = cfg.objects in PACKED_SETS
    plans: list[PackingPlan] = []
    if packed:  # the plans need the cell's bin: drawn below
        specs: list = []
        waves: list[list[int]] = []
    else:
        rng_objects = trial_rng(spec.seed, spec.trial, cfg.objects, 0)
        specs = [sample_set_object(cfg.objects, rng_objects, catalog, max_mass_kg=limit) for _ in range(n)]
        wave = cfg.wave_size or n
        waves = [list(range(s, min(s + wave, n))) for s in range(0, n, wave)]
    sensor = sample_sensor_params(trial_rng(spec.seed, spec.trial, cfg.objects, 1), SensorNoiseConfig(), cfg.width)
    frames = Path(frames_dir) if frames_dir is not None else None
    if frames is not None:
        frames.mkdir(parents=True, exist_ok=True)

    tally = _Tally()
    stop = "cleared"
    with SimClient() as client:
        cell = PickingCell(client, cfg, gripper, visual=frames is not None)
        if packed:
            plans = packed_waves(spec.seed, spec.trial, cfg.objects, cell.bin, n, wave_size=cfg.wave_size,
                                 max_mass_kg=limit)
            for plan in plans:
                waves.append(list(range(len(specs), len(specs) + len(plan.specs))))
                specs += plan.specs
        holder: dict = {}  # the clean render and segmentation of the last capture (the oracle's input)
        aff_fns = [affordance_fn] if affordance_fn is not None else make_affordance_fns(cell, cfg.affordance, holder)
        if frames is not None:
            cell.frame_hook = lambda tag: (
                save_frame(cell, frames / f"{cfg.objects}_{spec.planner}_t{spec.trial}_a{tally.attempts:03d}_{tag}.png")
                if tally.attempts <= cfg.frames else None
            )
        pick = _Picker(spec, cell, aff_fns, holder, sensor if cfg.noise else None, tally, on_attempt)
        for w, idx in enumerate(waves):
            if packed:
                cell.place(plans[w].specs, idx, plans[w].positions, plans[w].quaternions_xyzw)
            else:
                cell.fill([specs[i] for i in idx], idx, trial_rng(spec.seed, spec.trial, cfg.objects, 2, w))
            if frames is not None and w == 0:
                save_frame(cell, frames / f"{cfg.objects}_{spec.planner}_t{spec.trial}_start.png")
            ended = pick.wave(w, more_waves=w + 1 < len(waves) and not packed)
            if ended is not None:
                stop = ended
                break
        cleared = tally.picked >= n and not cell.objects
        if cleared:
            stop = "cleared"
        if frames is not None:
            save_frame(cell, frames / f"{cfg.objects}_{spec.planner}_t{spec.trial}_end.png")
        sim_total = cell.sim_time_s
    return TrialResult(
        objects=cfg.objects, planner=spec.planner, trial=spec.trial, seed=spec.seed, count=n, picked=tally.picked,
        attempts=tally.attempts, successes=tally.successes, no_grasp=tally.no_grasp, cleared=cleared, stop_reason=stop,
        sim_time_s=sim_total, compute_time_s=tally.compute_s, wall_time_s=time.perf_counter() - wall0,
        waves=len(waves), returned=tally.returned, stuck_waves=tally.stuck_waves, records=tally.records,
    )


class AttemptRecord(TypedDict, total=False):
    """One line of ``attempts.jsonl``: a capture, its plan and, with a grasp, its execution (SI units;
    ``*_time_s`` simulated seconds except the measured ``affordance``, ``planning`` and ``compute`` times).
    A capture without an executable grasp has ``executed`` False and ``failure`` ``"no_grasp"``; only an
    executed grasp has ``returned``, ``seal_reasons`` and ``hold_events``."""

    objects: str
    planner: str
    trial: int
    seed: int
    wave: int
    attempt: int
    executed: bool
    success: bool
    objects_picked: int
    active_cups: list[bool]
    sealed_cups: list[bool]
    seal_reasons: list[str]
    mode: str
    planned_objects: int
    failure: str | None
    sim_time_s: float
    returned: int
    hold_events: list
    objects_in_bin: int
    affordance_time_s: float
    planning_time_s: float
    compute_time_s: float
    candidates: int
    candidates_tried: int
    skipped: dict[str, int]
    affordance_level: int
    planned_seal: dict | None
    seal_probe: dict | None
    cumulative_sim_time_s: float
    cumulative_picked: int


@dataclass
class _Tally:
    """A trial's running counts: objects delivered, executed attempts and their successes, captures without
    a grasp, objects that fell back, planning seconds, waves left stuck, and every attempt record."""

    picked: int = 0
    attempts: int = 0
    successes: int = 0
    no_grasp: int = 0
    returned: int = 0
    compute_s: float = 0.0
    stuck_waves: int = 0
    records: list[AttemptRecord] = field(default_factory=list)


class _Picker:
    """The picking loop of one trial: capture, plan, execute, record, until a wave is cleared or a limit
    ends it. The retry memory (failed cup centres to avoid, each until an attempt number) spans waves."""

    def __init__(self, spec: TrialSpec, cell: PickingCell, aff_fns, holder: dict, sensor, tally: _Tally,
                 on_attempt: Callable[[dict], None] | None) -> None:
        self.spec, self.cell, self.aff_fns, self.holder, self.sensor = spec, cell, aff_fns, holder, sensor
        self.tally, self.on_attempt = tally, on_attempt
        self.memory: list[tuple[int, np.ndarray]] = []

    def wave(self, w: int, more_waves: bool) -> str | None:
        """Pick from wave ``w`` until the bin is empty (None), a wave is stuck with ``more_waves`` to drop
        on top (None, counted), or the trial ends: the stop reason."""
        cfg, t = self.spec.config, self.tally
        consecutive = no_grasp_run = 0
        while self.cell.objects:
            if t.attempts >= cfg.attempt_limit:
                return "max_attempts"
            if consecutive >= cfg.max_consecutive_failures or no_grasp_run >= cfg.max_no_grasp:
                if more_waves:  # stuck: leave what is left, drop the next wave on top
                    t.stuck_waves += 1
                    return None
                return "consecutive_failures" if consecutive >= cfg.max_consecutive_failures else "no_grasp"
            rec = self._attempt(w)
            if rec["executed"]:
                no_grasp_run = 0
                consecutive = 0 if rec["success"] else consecutive + 1
            else:
                no_grasp_run += 1
            rec["cumulative_sim_time_s"] = self.cell.sim_time_s
            rec["cumulative_picked"] = t.picked
            t.records.append(rec)
            if self.on_attempt is not None:
                self.on_attempt(rec)
        return None

    def _attempt(self, w: int) -> AttemptRecord:
        """One capture and plan, and the grasp's execution when there is one: its record."""
        spec, cfg, cell, t = self.spec, self.spec.config, self.cell, self.tally
        rng_cap = trial_rng(spec.seed, spec.trial, cfg.objects, 3, t.attempts + t.no_grasp)
        self.memory = [m for m in self.memory if m[0] > t.attempts]
        avoid = np.concatenate([m[1] for m in self.memory]) if self.memory else None
        base, chosen = choose_grasp(cell, spec.planner, self.aff_fns, self.holder, self.sensor, rng_cap,
                                    avoid_world=avoid)
        sim0 = base.pop("_sim0")
        t.compute_s += base["compute_time_s"]
        base = {"objects": cfg.objects, "planner": spec.planner, "trial": spec.trial, "seed": spec.seed,
                "wave": w} | base
        if chosen is None:
            t.no_grasp += 1
            return AttemptRecord(**base, **{
                "attempt": t.attempts + 1, "executed": False, "success": False, "objects_picked": 0,
                "active_cups": [], "sealed_cups": [], "mode": "none", "planned_objects": 0,
                "failure": "no_grasp", "sim_time_s": cell.sim_time_s - sim0,
            })
        t.attempts += 1
        out = cell.execute(chosen)
        t.picked += len(out.delivered)
        t.returned += out.returned
        t.successes += int(out.success)
        if not out.success and cfg.retry_memory > 0 and cfg.retry_exclusion_m > 0:
            self.memory.append((t.attempts + cfg.retry_memory, chosen.cup_centers[chosen.active_cups].copy()))
        return AttemptRecord(**base, **{
            "attempt": t.attempts, "executed": True, "success": out.success,
            "objects_picked": len(out.delivered), "active_cups": [bool(x) for x in chosen.active_cups],
            "sealed_cups": out.sealed_cups, "seal_reasons": out.seal_reasons, "mode": chosen.mode,
            "planned_objects": int(chosen.n_objects), "failure": out.failure,
            "sim_time_s": cell.sim_time_s - sim0, "returned": out.returned, "hold_events": out.events,
        })
