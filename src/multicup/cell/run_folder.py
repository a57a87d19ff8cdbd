"""The run folder of ``multicup simulate``: its layout, ``run.json`` and resuming.

Layout::

    DIR/run.json          settings of the run (a resumed run must match them)
    DIR/attempts.jsonl    one line per attempt, appended as it happens (:class:`multicup.cell.trial.AttemptRecord`)
    DIR/trials.jsonl      one line per finished trial (its summary); a trial without a line is redone
    DIR/report.md         Table 2 layout beside the paper's numbers (:mod:`multicup.evaluation.table2`)
    DIR/timing.md         what was measured: compute time per attempt, PPH with it, wall time
    DIR/frames/*.png      overview renders of trial 0 of each object set and planner

Records are crash-safe: ``run.json`` is written atomically, a record is never glued to a line cut off by
a crash (:func:`multicup.outputs.append_jsonl`), and resuming repairs a torn tail with a warning
(:func:`multicup.outputs.repair_jsonl`) and removes the temporaries of killed writers.

Resuming (:func:`prepare_resume`) keeps the attempts of finished trials, drops those of unfinished ones
(the trial is re-run from its start; it is deterministic, so the totals are those of an uninterrupted
run, except the measured compute and wall times).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

from multicup.errors import InputError
from multicup.outputs import atomic_write_json, atomic_write_text, read_jsonl, remove_stale_temporaries, repair_jsonl

log = logging.getLogger(__name__)

#: The format of ``run.json``.
RUN_FORMAT = "multicup-simulate/1"


def trial_key(rec: dict) -> tuple[str, str, int]:
    """A record's trial: ``(objects, planner, trial)``."""
    return (str(rec["objects"]), str(rec["planner"]), int(rec["trial"]))


def prepare_resume(out_dir: str | Path, run: dict) -> set[tuple[str, str, int]]:
    """Get a run folder ready to (re)start: returns the ``(objects, planner, trial)`` already finished.

    Writes ``run.json`` if the folder is new; if it exists its settings must equal ``run`` (else
    :class:`InputError`). Attempts of trials without a ``trials.jsonl`` line are removed from
    ``attempts.jsonl`` (rewritten atomically).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for p in remove_stale_temporaries(out):
        log.warning("removed %s, left by an interrupted run", p.name)
    run_path = out / "run.json"
    old = _read_run(run_path, out) if run_path.exists() else None
    if old is not None:
        if old.get("settings") != run.get("settings") or old.get("seed") != run.get("seed"):
            raise InputError(f"{out} holds a run with other settings (seed or cell config); use another --out")
    else:
        atomic_write_json(run_path, json.loads(json.dumps(run, sort_keys=True)))
    repair_jsonl(out / "trials.jsonl")
    done = {trial_key(t) for t in read_jsonl(out / "trials.jsonl")}
    attempts = read_jsonl(out / "attempts.jsonl")
    keep = [a for a in attempts if trial_key(a) in done]
    if len(keep) != len(attempts) or (out / "attempts.jsonl").exists():
        atomic_write_text(out / "attempts.jsonl", "".join(json.dumps(a, sort_keys=True) + "\n" for a in keep))
    return done


def _read_run(run_path: Path, out: Path) -> dict | None:
    """The settings in ``run.json``; None for an empty or cut-off one when no trial has finished yet (it
    is written again), an :class:`InputError` when trials are recorded under it."""
    try:
        data = json.loads(run_path.read_text(encoding="utf-8"))
        if isinstance(data, dict):
            return data
        problem = f"holds {type(data).__name__}, not an object"
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        problem = f"is unreadable ({exc})"
    if not read_jsonl(out / "trials.jsonl"):
        log.warning("%s %s and no trial has finished: writing it again", run_path, problem)
        return None
    raise InputError(f"{run_path} {problem}, but trials are recorded in {out}: restore it or use another --out")
