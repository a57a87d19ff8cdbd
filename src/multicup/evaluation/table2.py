"""The paper's Table 2 from the records of a ``multicup simulate`` run folder
(:mod:`multicup.cell.run_folder`): the statistics per object set and planner (:func:`summarise_table2`),
``report.md`` beside the paper's numbers, and ``timing.md``.

``report.md`` (Table 2 layout, ratios, breakdowns, frames) is a function of the records' deterministic
part: the same for the same seed on any machine. What was measured on this machine (compute time per
attempt, PPH with it, wall time) goes to ``timing.md``.
"""

from __future__ import annotations

import json
import logging
import math
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from multicup.cell.config import OBJECT_SETS, PLANNERS
from multicup.cell.run_folder import trial_key
from multicup.outputs import (
    atomic_write_text,
    markdown_table,
    read_jsonl,
)

log = logging.getLogger(__name__)

__all__ = ["PAPER_TABLE2", "PAPER_COUNTS", "paper_decomposition", "ratio_decomposition", "summarise_table2", "write_report",
           "write_timing"]

#: The paper's Table 2: (total attempts, successful attempts, success rate, PPH).
PAPER_TABLE2 = {
    ("boxes", "single"): (59, 50, 0.85, 468),
    ("boxes", "multi"): (36, 36, 1.00, 677),
    ("fruits", "single"): (64, 50, 0.78, 472),
    ("fruits", "multi"): (33, 31, 0.94, 779),
    ("daily", "single"): (56, 51, 0.91, 502),
    ("daily", "multi"): (53, 40, 0.75, 583),
}
_SET_TITLE = {"boxes": "Boxes", "fruits": "Fruits", "daily": "Daily necessities", "packed-boxes": "Packed boxes"}
_NO_PAPER = "–"
_METHOD = {"single": "Single-object grasping", "multi": "Multiple-object grasping",
           "multi-j": "Multiple-object, J ranking (the paper's)"}
#: The paper's row beside each planner's (its multi-object row beside both multi-cup rows); the sets and
#: planners are reported in the order of :data:`multicup.cell.config.OBJECT_SETS` and ``PLANNERS``
#: (``packed-boxes`` is not in the paper: "–" in its columns).
_PAPER_ROW = {"single": "single", "multi": "multi", "multi-j": "multi"}


def _mean_sd(values: Iterable[float]) -> tuple[float, float]:
    v = np.asarray(list(values), dtype=np.float64)
    if v.size == 0:
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


#: Former planner names in stored records, and their names now.
_RENAMED = {"multi-paper": "multi-j"}


def _current_names(records: list[dict]) -> list[dict]:
    return [r | {"planner": _RENAMED[r["planner"]]} if r.get("planner") in _RENAMED else r for r in records]


def summarise_table2(trials: list[dict], attempts: list[dict]) -> dict[tuple[str, str], dict[str, Any]]:
    """Per ``(objects, planner)``: totals, rates, PPH and breakdowns over the finished trials.

    PPH of a trial = 3600 x objects delivered / (simulated time + measured compute time);
    ``pph_motion`` leaves the compute time out. Pooled values sum over trials; ``*_trial`` are
    (mean, SD) over trials. Records of runs made before the J-ranked planner was renamed (``multi-paper``)
    count as ``multi-j``.
    """
    trials, attempts = _current_names(trials), _current_names(attempts)
    done = {trial_key(t) for t in trials}
    by_trial: dict[tuple, list[dict]] = defaultdict(list)
    for a in attempts:
        if trial_key(a) in done:
            by_trial[trial_key(a)].append(a)
    groups: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for t in trials:
        groups[(t["objects"], t["planner"])].append(t)
    out: dict[tuple[str, str], dict[str, Any]] = {}
    for (objects, planner), ts in sorted(groups.items()):
        ts = sorted(ts, key=lambda t: t["trial"])
        recs = [a for t in ts for a in by_trial[trial_key(t)]]
        executed = [a for a in recs if a.get("executed", True)]
        n_att = sum(t["attempts"] for t in ts)
        n_succ = sum(t["successes"] for t in ts)
        picked = sum(t["picked"] for t in ts)
        sim = sum(t["sim_time_s"] for t in ts)
        comp = sum(t["compute_time_s"] for t in ts)
        pph = lambda t, c=True: 3600.0 * t["picked"] / max(t["sim_time_s"] + (t["compute_time_s"] if c else 0.0), 1e-9)  # noqa: E731
        succ_recs = [a for a in executed if a["success"]]
        out[(objects, planner)] = {
            "trials": len(ts),
            "cleared": sum(bool(t["cleared"]) for t in ts),
            "count": sum(t["count"] for t in ts),
            "attempts": n_att,
            "successes": n_succ,
            "success_rate": n_succ / n_att if n_att else math.nan,
            "picked": picked,
            "sim_time_s": sim,
            "compute_time_s": comp,
            "pph": 3600.0 * picked / max(sim + comp, 1e-9),
            "pph_motion": 3600.0 * picked / max(sim, 1e-9),
            "objects_per_success": (sum(a["objects_picked"] for a in succ_recs) / len(succ_recs)) if succ_recs else math.nan,
            "objects_per_attempt": picked / n_att if n_att else math.nan,
            "sim_time_per_attempt_s": (sum(a["sim_time_s"] for a in executed) / len(executed)) if executed else math.nan,
            "compute_time_per_attempt_s": (sum(a["compute_time_s"] for a in executed) / len(executed)) if executed else math.nan,
            "attempts_trial": _mean_sd(t["attempts"] for t in ts),
            "successes_trial": _mean_sd(t["successes"] for t in ts),
            "success_rate_trial": _mean_sd(t["successes"] / t["attempts"] for t in ts if t["attempts"]),
            "pph_trial": _mean_sd(pph(t) for t in ts),
            "pph_motion_trial": _mean_sd(pph(t, False) for t in ts),
            "wall_time_trial_s": _mean_sd(t["wall_time_s"] for t in ts),
            "failures": dict(Counter(a["failure"] for a in recs if a["failure"])),
            "modes": dict(Counter(a["mode"] for a in executed)),
            "objects_per_pick": dict(Counter(int(a["objects_picked"]) for a in succ_recs)),
            "planned_multi_object": sum(int(a.get("planned_objects", 1)) >= 2 for a in executed),
            **_promised(executed),
            "no_grasp": sum(t.get("no_grasp", 0) for t in ts),
            "returned": sum(t.get("returned", 0) for t in ts),
            "stuck_waves": sum(t.get("stuck_waves", 0) for t in ts),
            "stop_reasons": dict(Counter(t["stop_reason"] for t in ts)),
        }
    return out


def _promised(executed: list[dict]) -> dict[str, Any]:
    """What the plans promised against what the cell delivered, over executed attempts: the multi-object
    conversion (planned for >= 2 objects -> delivered >= 2), the multi-cup grasps' success, and the mean
    expected (the planner's seal check, ``planned_seal``) and delivered objects per attempt."""
    planned2 = [a for a in executed if int(a.get("planned_objects", 1)) >= 2]
    multi = [a for a in executed if a.get("mode") == "multi"]
    with_e = [a for a in executed if a.get("planned_seal")]
    return {
        "converted_multi_object": sum(int(a["objects_picked"]) >= 2 for a in planned2),
        "multi_mode_attempts": len(multi),
        "multi_mode_successes": sum(bool(a["success"]) for a in multi),
        "expected_per_attempt": (sum(_expected(a) for a in with_e) / len(with_e) if with_e else math.nan),
        "delivered_per_expected_attempt": (sum(int(a["objects_picked"]) for a in with_e) / len(with_e)
                                           if with_e else math.nan),
    }


def _expected(a: dict) -> float:
    """The expected objects of an attempt's grasp: ``planned_seal``'s ``E`` for a multi-cup grasp; for a
    single-cup grasp its one object is held when the cup seals, ``P_any`` (the check's first version,
    commits 7463c68-5cfc0f1, recorded ``E`` = 0 for single-cup grasps)."""
    seal = a["planned_seal"]
    return float(seal["expected_objects"] if a.get("mode") == "multi" else seal["p_any"])


def _fmt(ms: tuple[float, float], digits: int = 0, pct: bool = False) -> str:
    m, s = ms
    if math.isnan(m):
        return "-"
    if pct:
        return f"{100 * m:.{digits}f}% ({100 * s:.{digits}f})"
    return f"{m:.{digits}f} ({s:.{digits}f})"


def write_report(out_dir: str | Path, title_note: str = "") -> Path:
    """Write ``DIR/report.md`` from the run's records; returns its path.

    The report is a function of the deterministic part of the records only: its picks per hour come from
    simulated time (motion, vacuum, capture), so two runs of the same settings and seed give the same
    ``report.md`` on any machine. What was measured on this machine (perception and planning time, the
    PPH that includes it, wall time) goes to ``DIR/timing.md`` (:func:`write_timing`).
    """
    out = Path(out_dir)
    trials = read_jsonl(out / "trials.jsonl")
    attempts = read_jsonl(out / "attempts.jsonl")
    run = json.loads((out / "run.json").read_text(encoding="utf-8")) if (out / "run.json").exists() else {}
    stats = summarise_table2(trials, attempts)
    # the sets with both planners measured, for the two ratio tables
    pairs = [(o, stats[(o, "single")], stats[(o, "multi")]) for o in OBJECT_SETS
             if stats.get((o, "single")) and stats.get((o, "multi"))]
    L: list[str] = ["# Simulated picking: Table 2 layout", ""]
    if title_note:
        L += [title_note, ""]
    L += _table2_section(run, trials, stats)
    L += _ratio_section(trials, stats, pairs)
    L += _promised_section(stats)
    L += _decomposition_section(pairs)
    L += _details_sections(stats)
    frames = sorted((out / "frames").glob("*.png")) if (out / "frames").is_dir() else []
    if frames:
        L += ["", "## Frames of trial 0", ""]
        for p in frames[:40]:
            L.append(f"![{p.stem}](frames/{p.name})")
    L.append("")
    path = out / "report.md"
    atomic_write_text(path, "\n".join(L))
    write_timing(out, stats, trials)
    return path


def _table2_section(run: dict, trials: list[dict], stats: dict) -> list[str]:
    """The run's settings and the Table 2 rows beside the paper's."""
    s = run.get("settings", {})
    rows = []
    for objects in OBJECT_SETS:
        for planner in PLANNERS:
            st = stats.get((objects, planner))
            pa = PAPER_TABLE2.get((objects, _PAPER_ROW[planner]))
            paper = f"{pa[0]} | {pa[1]} | {100 * pa[2]:.0f}% | {pa[3]}" if pa else " | ".join([_NO_PAPER] * 4)
            if st is None:
                continue
            rows.append([_SET_TITLE[objects], _METHOD[planner], f"{st['trials']} ({st['cleared']})",
                         _fmt(st['attempts_trial'], 1), _fmt(st['successes_trial'], 1),
                         _fmt(st['success_rate_trial'], 0, pct=True), _fmt(st['pph_motion_trial'], 0), paper])
    return [
        f"Run: seed {run.get('seed')}, gripper `{s.get('gripper')}`, affordance `{s.get('affordance')}`, "
        f"planner camera {s.get('width')}x{s.get('height')}, depth noise {s.get('noise')}. "
        f"{len(trials)} finished trials. Means over trials with the SD in brackets; PPH = 3600 x objects "
        "delivered / simulated time (motion, vacuum, capture). The measured perception and planning time, and "
        "the PPH that includes it, are in [timing.md](timing.md): they depend on the machine, this report does not.",
        "",
    ] + markdown_table(["Object set", "Method", "Trials (cleared)", "Total attempts", "Successful attempts",
                        "Success rate", "PPH", "Paper: attempts", "Paper: successful", "Paper: rate", "Paper: PPH"], rows)


def _ratio_section(trials: list[dict], stats: dict, pairs: list) -> list[str]:
    """The multi / single PPH ratios, pooled and per trial, with the paper-ranked planner's and the paper's."""
    rows = []
    for objects, a, b in pairs:
        paired = _paired_ratios(trials, objects, with_compute=False)
        pr = (f"{PAPER_TABLE2[(objects, 'multi')][3] / PAPER_TABLE2[(objects, 'single')][3]:.2f}"
              if objects in PAPER_COUNTS else _NO_PAPER)
        c = stats.get((objects, "multi-j"))
        theirs = f"{c['pph_motion']:.0f} | {c['pph_motion'] / a['pph_motion']:.2f}" if c else "- | -"
        rows.append([_SET_TITLE[objects], f"{a['pph_motion']:.0f}", f"{b['pph_motion']:.0f}",
                     f"{b['pph_motion'] / a['pph_motion']:.2f}", _fmt(_mean_sd(paired), 2), theirs, pr])
    return ["", "## Multi / single PPH ratio", ""] + markdown_table(
        ["Object set", "PPH single", "PPH multi", "Ratio (pooled)", "Ratio (mean of per-trial ratios)",
         "PPH multi, paper ranking", "Its ratio (pooled)", "Paper ratio"], rows)


def _promised_section(stats: dict) -> list[str]:
    """Planned against delivered objects per planner."""
    rows = []
    for objects in OBJECT_SETS:
        for planner in PLANNERS:
            st = stats.get((objects, planner))
            if st is None:
                continue
            n2, c2 = st["planned_multi_object"], st["converted_multi_object"]
            nm, sm = st["multi_mode_attempts"], st["multi_mode_successes"]
            rows.append([_SET_TITLE[objects], planner, f"{c2} of {n2}", _pct(c2, n2), f"{sm} of {nm} ({_pct(sm, nm)})",
                         _num(st['expected_per_attempt']), _num(st['delivered_per_expected_attempt'])])
    return ["", "## Promised and delivered", "",
            "Over executed attempts. Conversion: attempts planned for >= 2 objects that delivered >= 2. "
            "Multi-cup success: attempts that executed a multi-cup grasp and succeeded (delivered at least one "
            "object and dropped none). "
            "Expected objects: the planner's seal check of the executed grasp (`planned_seal`, the calibrated "
            "per-cup seal probabilities; computed for every planner, so the single-cup row has it too); "
            "delivered objects over the same attempts.", ""] + markdown_table(
        ["Object set", "Method", "Planned >= 2 -> delivered >= 2", "Conversion", "Multi-cup success",
         "Expected objects / attempt", "Delivered / attempt"], rows)


def _decomposition_section(pairs: list) -> list[str]:
    """The PPH ratio as objects per attempt times attempts per second, ours and the paper's."""
    rows = []
    for objects, a, b in pairs:
        theirs = _split_cells(paper_decomposition(objects)) if objects in PAPER_COUNTS else " | ".join([_NO_PAPER] * 5)
        rows.append([_SET_TITLE[objects], _split_cells(ratio_decomposition(a, b, with_compute=False)), theirs])
    return ["", "## Where the ratio comes from", "",
            "PPH = 3600 x (objects delivered / attempt) / (seconds / attempt), so the ratio is the product of "
            "the two columns marked x; the paper's values follow from its Table 2 (it cleared every set: "
            f"objects = {' / '.join(str(PAPER_COUNTS[o]) for o in ('boxes', 'fruits', 'daily'))}, "
            "seconds / attempt = 3600 x objects / (PPH x attempts)). Our seconds / attempt "
            "are the trials' whole simulated time over the executed attempts, captures that found no "
            "grasp included (so a little more than the motion per attempt in the details below).", ""] + markdown_table(
        ["Object set", "Delivered / attempt: single, multi", "x multi / single", "s / attempt: single, multi",
         "x single / multi", "= ratio", "Paper: delivered / attempt", "Paper: x", "Paper: s / attempt", "Paper: x",
         "Paper: ratio"], rows)


def _details_sections(stats: dict) -> list[str]:
    """Per set and planner: what was delivered and why trials stopped, objects per pick, the failures."""
    details, per_pick, failures = [], [], []
    reasons = ("no_seal", "missed", "collision", "slipped", "dropped_in_transit", "released_outside", "no_grasp")
    for (objects, planner), st in stats.items():
        stops = ", ".join(f"{k} {v}" for k, v in sorted(st["stop_reasons"].items()))
        details.append([_SET_TITLE[objects], planner, f"{st['picked']} / {st['count']}", f"{st['objects_per_attempt']:.2f}",
                        f"{st['sim_time_per_attempt_s']:.2f}", st['no_grasp'], st['returned'], st['stuck_waves'], stops])
        c = st["objects_per_pick"]
        four = sum(v for k, v in c.items() if k >= 4)
        per_pick.append([_SET_TITLE[objects], planner, c.get(1, 0), c.get(2, 0), c.get(3, 0), four,
                         f"{st['objects_per_success']:.2f}", f"{st['planned_multi_object']} of {st['attempts']}"])
        modes = ", ".join(f"{k} {v}" for k, v in sorted(st["modes"].items()))
        failures.append([_SET_TITLE[objects], planner, *(st["failures"].get(r, 0) for r in reasons), modes])
    return (["", "## Details per object set and method", ""]
            + markdown_table(["Object set", "Method", "Delivered / objects", "Delivered / attempt", "Motion s / attempt",
                              "No grasp", "Returned to bin", "Stuck waves", "Stop reasons"], details)
            + ["", "## Objects per successful attempt", ""]
            + markdown_table(["Object set", "Method", "1", "2", "3", "4+", "mean", "attempts planned for >= 2 objects"],
                             per_pick)
            + ["", "## Failures", ""]
            + markdown_table(["Object set", "Method", *reasons, "grasp modes executed"], failures))


def write_timing(out_dir: str | Path, stats: dict | None = None, trials: list[dict] | None = None) -> Path:
    """Write ``DIR/timing.md``: what the run measured on this machine (perception and planning time per
    attempt, PPH with that time added to the simulated time, as the paper counts it, and wall time per
    trial). It differs between runs of the same seed; ``report.md`` does not."""
    out = Path(out_dir)
    if trials is None:
        trials = read_jsonl(out / "trials.jsonl")
    if stats is None:
        stats = summarise_table2(trials, read_jsonl(out / "attempts.jsonl"))
    L = ["# Simulated picking: measured times", "",
         "Measured on the machine that ran the trials (not reproducible: `report.md` is). PPH here = 3600 x "
         "objects delivered / (simulated time + measured perception and planning time), the paper's count.", "",
         *markdown_table(["Object set", "Method", "Compute s / attempt", "PPH", "Wall s / trial"], [])]
    for (objects, planner), st in stats.items():
        L.append(f"| {_SET_TITLE[objects]} | {planner} | {st['compute_time_per_attempt_s']:.3f} | "
                 f"{_fmt(st['pph_trial'], 0)} | {_fmt(st['wall_time_trial_s'], 0)} |")
    L += ["", *markdown_table(["Object set", "PPH single", "PPH multi", "Ratio (pooled)",
                               "Ratio (mean of per-trial ratios)"], [])]
    for o in OBJECT_SETS:
        a, b = stats.get((o, "single")), stats.get((o, "multi"))
        if a and b:
            L.append(f"| {_SET_TITLE[o]} | {a['pph']:.0f} | {b['pph']:.0f} | {b['pph'] / a['pph']:.2f} | "
                     f"{_fmt(_mean_sd(_paired_ratios(trials, o)), 2)} |")
    L.append("")
    path = out / "timing.md"
    atomic_write_text(path, "\n".join(L))
    return path


def _pct(k: int, n: int) -> str:
    return f"{100 * k / n:.0f}%" if n else "-"


def _num(x: float) -> str:
    return "-" if math.isnan(x) else f"{x:.2f}"


def _split_cells(d: dict[str, Any]) -> str:
    """The five table cells of a decomposition (delivered / attempt, factor, s / attempt, factor, ratio);
    "-" where it is undefined."""
    if math.isnan(d["ratio"]):
        return " | ".join("-" for _ in range(5))
    return (f"{d['per_attempt'][0]:.2f}, {d['per_attempt'][1]:.2f} | {d['objects_factor']:.2f} | "
            f"{d['seconds'][0]:.2f}, {d['seconds'][1]:.2f} | {d['time_factor']:.2f} | {d['ratio']:.2f}")


def _decomposition(per_attempt: tuple[float, float], seconds: tuple[float, float]) -> dict[str, Any]:
    objects_factor = per_attempt[1] / per_attempt[0]
    time_factor = seconds[0] / seconds[1]
    return {"per_attempt": per_attempt, "seconds": seconds, "objects_factor": objects_factor,
            "time_factor": time_factor, "ratio": objects_factor * time_factor}


def ratio_decomposition(single: dict[str, Any], multi: dict[str, Any], *, with_compute: bool = True) -> dict[str, Any]:
    """The pooled multi / single PPH ratio of two :func:`summarise_table2` entries as a product of two factors.

    PPH = 3600 x picked / (sim + compute) = 3600 x (picked / attempts) / ((sim + compute) / attempts), so
    ``ratio = objects_factor x time_factor`` exactly, with ``objects_factor`` = multi / single objects
    delivered per attempt and ``time_factor`` = single / multi seconds (simulated + compute) per attempt.
    With ``with_compute=False`` the seconds are simulated only (the PPH of ``report.md``).
    """
    if single["attempts"] <= 0 or multi["attempts"] <= 0 or single["picked"] <= 0:
        return _decomposition((math.nan, math.nan), (math.nan, math.nan))
    per = (single["picked"] / single["attempts"], multi["picked"] / multi["attempts"])
    sec = tuple((st["sim_time_s"] + (st["compute_time_s"] if with_compute else 0.0)) / st["attempts"]
                for st in (single, multi))
    return _decomposition(per, sec)  # type: ignore[arg-type]


#: Objects per set in the paper's experiment (it cleared each set).
PAPER_COUNTS = {"boxes": 50, "fruits": 50, "daily": 51}


def paper_decomposition(objects: str) -> dict[str, Any]:
    """:func:`ratio_decomposition` of the paper's Table 2 rows (objects = :data:`PAPER_COUNTS`)."""
    n = PAPER_COUNTS[objects]
    rows = [PAPER_TABLE2[(objects, p)] for p in ("single", "multi")]
    per = tuple(n / r[0] for r in rows)
    sec = tuple(3600.0 * n / (r[3] * r[0]) for r in rows)
    return _decomposition(per, sec)  # type: ignore[arg-type]


def _paired_ratios(trials: list[dict], objects: str, *, with_compute: bool = True) -> list[float]:
    """multi/single PPH of the same trial index (same seed, same bins) for one object set."""
    pph = {}
    for t in trials:
        if t["objects"] == objects:
            secs = t["sim_time_s"] + (t["compute_time_s"] if with_compute else 0.0)
            pph[(t["planner"], t["trial"])] = 3600.0 * t["picked"] / max(secs, 1e-9)
    return [pph[("multi", k)] / pph[("single", k)] for (pl, k) in pph if pl == "single" and ("multi", k) in pph and pph[("single", k)] > 0]
