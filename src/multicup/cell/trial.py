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
from typing import Callable

import numpy as np

from multicup.affordance.source import AffordanceFn
from multicup.cell.config import OBJECT_SETS, PLANNERS, CellConfig
from multicup.cell.frames import save_frame
from multicup.cell.picking import PickingCell
from multicup.cell.policy import choose_grasp, make_affordance_fns
from multicup.errors import InputError
from multicup.sim.client import SimClient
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
    records: list[dict] = field(default_factory=list, repr=False)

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

    records: list[dict] = []
    picked = attempts = successes = no_grasp_total = returned = 0
    compute_total = 0.0
    stop = "cleared"
    with SimClient() as client:
        cell = PickingCell(client, cfg, gripper, visual=frames is not None)
        if packed:
            plans = packed_waves(spec.seed, spec.trial, cfg.objects, cell.bin, n, wave_size=cfg.wave_size,
                                 max_mass_kg=limit)
            for plan in plans:
                waves.append(list(range(len(specs), len(specs) + len(plan.specs))))
                specs += plan.specs
        holder: dict = {}
        aff_fns = [affordance_fn] if affordance_fn is not None else make_affordance_fns(cell, cfg.affordance, holder)
        state = {"attempt": 0}
        if frames is not None:
            cell.frame_hook = lambda tag: (
                save_frame(cell, frames / f"{cfg.objects}_{spec.planner}_t{spec.trial}_a{state['attempt']:03d}_{tag}.png")
                if state["attempt"] <= cfg.frames else None
            )
        stuck_waves = 0
        memory: list[tuple[int, np.ndarray]] = []  # (attempt number it expires after, failed cup centres)
        for w, idx in enumerate(waves):
            if packed:
                cell.place(plans[w].specs, idx, plans[w].positions, plans[w].quaternions_xyzw)
            else:
                cell.fill([specs[i] for i in idx], idx, trial_rng(spec.seed, spec.trial, cfg.objects, 2, w))
            if frames is not None and w == 0:
                save_frame(cell, frames / f"{cfg.objects}_{spec.planner}_t{spec.trial}_start.png")
            consecutive = no_grasp_run = 0
            ended = None
            while cell.objects:
                if attempts >= cfg.attempt_limit:
                    ended = "max_attempts"
                    break
                if consecutive >= cfg.max_consecutive_failures or no_grasp_run >= cfg.max_no_grasp:
                    if w + 1 < len(waves) and not packed:  # stuck: leave what is left, drop the next wave on top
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
            save_frame(cell, frames / f"{cfg.objects}_{spec.planner}_t{spec.trial}_end.png")
        sim_total = cell.sim_time_s
    return TrialResult(
        objects=cfg.objects, planner=spec.planner, trial=spec.trial, seed=spec.seed, count=n, picked=picked,
        attempts=attempts, successes=successes, no_grasp=no_grasp_total, cleared=cleared, stop_reason=stop,
        sim_time_s=sim_total, compute_time_s=compute_total, wall_time_s=time.perf_counter() - wall0,
        waves=len(waves), returned=returned, stuck_waves=stuck_waves, records=records,
    )
