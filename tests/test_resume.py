"""Crash-safe records (issue 16, category 6): torn JSONL tails, run.json, stale temporaries, damaged
scenes, the run lock, and a scene run killed at a random point that resumes to the same files."""

from __future__ import annotations

import json
import logging
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from multicup.cell.run_folder import prepare_resume
from multicup.errors import InputError, OutputError
from multicup.outputs import LOCK_NAME, append_jsonl, read_jsonl, remove_stale_temporaries, repair_jsonl, run_lock

RUN = {"format": "multicup-simulate/1", "seed": 0, "settings": {"gripper": "two-cup"}}


def _trial(t: int) -> dict:
    return {"objects": "boxes", "planner": "multi", "trial": t, "picked": 3}


def test_a_record_is_never_glued_to_a_torn_line(tmp_path):
    p = tmp_path / "trials.jsonl"
    append_jsonl(p, _trial(0))
    with open(p, "a") as f:
        f.write('{"objects": "boxes", "planner": "multi", "tri')  # a crash mid-append
    append_jsonl(p, _trial(1))
    assert [r["trial"] for r in read_jsonl(p)] == [0, 1]  # trial 1 is not lost with the torn line


def test_repair_drops_the_torn_tail_with_a_warning(tmp_path, caplog):
    p = tmp_path / "trials.jsonl"
    append_jsonl(p, _trial(0))
    with open(p, "a") as f:
        f.write('{"objects": "boxes", "pla')
    with caplog.at_level(logging.WARNING):
        assert repair_jsonl(p) == 1
    assert "cut-off" in caplog.text
    assert p.read_text() == json.dumps(_trial(0), sort_keys=True) + "\n"
    assert repair_jsonl(p) == 0


def test_repair_drops_garbage_lines_and_non_objects(tmp_path):
    p = tmp_path / "a.jsonl"
    p.write_text('{"trial": 0}\n\x00\x00garbage\n[1, 2]\n{"trial": 1}\n')
    assert repair_jsonl(p) == 2
    assert [r["trial"] for r in read_jsonl(p)] == [0, 1]


def test_resume_reruns_the_trial_of_a_torn_line(tmp_path):
    prepare_resume(tmp_path, RUN)
    append_jsonl(tmp_path / "trials.jsonl", _trial(0))
    with open(tmp_path / "trials.jsonl", "a") as f:
        f.write(json.dumps(_trial(1))[:20])
    append_jsonl(tmp_path / "attempts.jsonl", _trial(0) | {"attempt": 0})
    append_jsonl(tmp_path / "attempts.jsonl", _trial(1) | {"attempt": 0})
    done = prepare_resume(tmp_path, RUN)
    assert done == {("boxes", "multi", 0)}
    assert [a["trial"] for a in read_jsonl(tmp_path / "attempts.jsonl")] == [0]  # trial 1 starts over
    assert (tmp_path / "trials.jsonl").read_bytes().endswith(b"\n")


@pytest.mark.parametrize("content", ["", "{", "[]", "\x00\x00"])
def test_a_damaged_run_json_without_trials_is_written_again(tmp_path, content):
    (tmp_path / "run.json").write_text(content)
    assert prepare_resume(tmp_path, RUN) == set()
    assert json.loads((tmp_path / "run.json").read_text()) == RUN


def test_a_damaged_run_json_with_trials_is_refused_in_one_line(tmp_path):
    (tmp_path / "run.json").write_text("")
    append_jsonl(tmp_path / "trials.jsonl", _trial(0))
    with pytest.raises(InputError, match="run.json is unreadable.*trials are recorded"):
        prepare_resume(tmp_path, RUN)


def test_run_json_is_written_atomically_and_matches_the_old_layout(tmp_path):
    prepare_resume(tmp_path, RUN)
    assert (tmp_path / "run.json").read_text() == json.dumps(RUN, indent=2, sort_keys=True) + "\n"
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []


def test_stale_temporaries_are_removed_on_resume(tmp_path, caplog):
    (tmp_path / ".trials.jsonl.abc123.tmp").write_text("half")
    (tmp_path / "attempts.jsonl.tmp").write_text("half")
    (tmp_path / "keep.txt").write_text("mine")
    with caplog.at_level(logging.WARNING):
        prepare_resume(tmp_path, RUN)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt", "run.json"]
    assert "interrupted run" in caplog.text
    assert remove_stale_temporaries(tmp_path / "missing") == []


def test_a_second_run_into_a_locked_folder_is_refused(tmp_path):
    with run_lock(tmp_path, "simulate run"):
        with pytest.raises(OutputError, match="another simulate run is writing into"):
            with run_lock(tmp_path, "simulate run"):
                pass
    with run_lock(tmp_path):  # released at the end of the block
        assert (tmp_path / LOCK_NAME).exists()


def test_a_killed_holder_leaves_no_stale_lock(tmp_path):
    code = ("import time, sys; from multicup.outputs import run_lock\n"
            f"with run_lock({str(tmp_path)!r}):\n    print('locked', flush=True); time.sleep(60)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "locked"
        with pytest.raises(OutputError):
            with run_lock(tmp_path):
                pass
    finally:
        proc.kill()
        proc.wait()
    with run_lock(tmp_path):
        pass


# --- scene datasets ---------------------------------------------------------------------------------------

pybullet = pytest.importorskip("pybullet", reason="needs pybullet (pip install multicup[sim])")


def _small_config():
    from multicup.sim.scene_gen import SceneConfig

    return SceneConfig(width=96, height=72, n_objects=(2, 4))


def test_a_truncated_scene_is_generated_again(tmp_path, caplog):
    from multicup.datasets.synthetic import scene_is_intact, scene_paths
    from multicup.sim.dataset import generate_dataset

    cfg = _small_config()
    generate_dataset(tmp_path, 3, 4, cfg)
    good = {p.name: p.read_bytes() for p in tmp_path.glob("scene_*")}
    npz, js = scene_paths(tmp_path, 1)
    npz.write_bytes(npz.read_bytes()[: npz.stat().st_size // 2])  # a cut-off copy
    scene_paths(tmp_path, 2)[1].write_text('{"format": ')  # a cut-off metadata file
    (tmp_path / ".scene_00000.npz.x1y2.tmp").write_bytes(b"half")  # a SIGKILL mid-write
    assert not scene_is_intact(tmp_path, 1) and not scene_is_intact(tmp_path, 2) and scene_is_intact(tmp_path, 0)
    with caplog.at_level(logging.WARNING):
        again = generate_dataset(tmp_path, 3, 4, cfg)
    assert again.generated == [1, 2]
    assert "damaged" in caplog.text
    assert {p.name: p.read_bytes() for p in tmp_path.glob("scene_*")} == good
    assert not list(tmp_path.glob("*.tmp"))


def test_scenes_killed_at_a_random_point_resume_to_the_same_files(tmp_path):
    """SIGKILL the generator at a random moment, resume, and compare with an uninterrupted run."""
    args = ["scenes", "generate", "--n", "4", "--seed", "3", "--width", "96", "--height", "72",
            "--min-objects", "2", "--max-objects", "3"]

    def cli(out, *extra):
        return [sys.executable, "-m", "multicup.cli", *args, "--out", str(out), *extra]

    subprocess.run(cli(tmp_path / "ref"), check=True, capture_output=True)
    rng = random.Random(os.getpid())
    proc = subprocess.Popen(cli(tmp_path / "cut"), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(rng.uniform(1.0, 4.0))  # start-up takes about 1-2 s, a scene a fraction of a second
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    r = subprocess.run(cli(tmp_path / "cut"), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    ref = {p.name: p.read_bytes() for p in (tmp_path / "ref").iterdir()}
    cut = {p.name: p.read_bytes() for p in (tmp_path / "cut").iterdir()}
    assert cut == ref


def interrupt_when(cmd: list[str], ready, ready_s: float, wait_s: float) -> tuple[int, str, float]:
    """Start ``cmd`` in its own session, send SIGINT to its parent process alone (the workers get no signal)
    once ``ready()`` is true (or after ``ready_s``), and wait up to ``wait_s`` for it to exit (then kill the
    whole session). Returns (exit code, stderr, seconds from the signal to the exit)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.time() + ready_s
    while time.time() < deadline and not ready():
        time.sleep(0.2)
    os.kill(proc.pid, signal.SIGINT)
    t0 = time.time()
    try:
        rc = proc.wait(timeout=wait_s)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    return rc, proc.stderr.read(), time.time() - t0


def test_sigint_stops_the_workers(tmp_path):
    """With --workers 2, SIGINT to the parent alone ends the run soon, without finishing every scene."""
    out = tmp_path / "s"
    cmd = [sys.executable, "-m", "multicup.cli", "scenes", "generate", "--n", "200", "--workers", "2",
           "--width", "96", "--height", "72", "--out", str(out)]
    rc, err, _ = interrupt_when(cmd, lambda: len(list(out.glob("scene_*.json"))) >= 2, ready_s=60, wait_s=30)
    assert rc == 130, err
    n_after = len(list(out.glob("scene_*.json")))
    time.sleep(2)
    assert len(list(out.glob("scene_*.json"))) == n_after < 200  # no worker goes on writing


# --- category 7: the report is a function of the records' deterministic part -----------------------------


def _records(dir_: Path, compute: float, wall: float) -> None:
    prepare_resume(dir_, RUN)
    for planner, picked, sim in (("single", 8, 100.0), ("multi", 10, 90.0)):
        for a in range(4):
            append_jsonl(dir_ / "attempts.jsonl", {
                "objects": "boxes", "planner": planner, "trial": 0, "attempt": a + 1, "executed": True,
                "success": a < 3, "objects_picked": 2 if a < 3 else 0, "failure": None if a < 3 else "no_seal",
                "mode": planner, "planned_objects": 2, "sim_time_s": sim / 4, "compute_time_s": compute * (a + 1)})
        append_jsonl(dir_ / "trials.jsonl", {
            "objects": "boxes", "planner": planner, "trial": 0, "count": 10, "picked": picked, "attempts": 4,
            "successes": 3, "cleared": picked == 10, "stop_reason": "cleared", "sim_time_s": sim,
            "compute_time_s": compute * 10, "wall_time_s": wall, "no_grasp": 0})


def test_report_is_the_same_for_records_that_differ_in_measured_times(tmp_path):
    from multicup.evaluation.table2 import write_report

    _records(tmp_path / "a", compute=0.11, wall=312.0)
    _records(tmp_path / "b", compute=0.47, wall=1045.0)
    ra = write_report(tmp_path / "a").read_text()
    rb = write_report(tmp_path / "b").read_text()
    assert ra == rb
    assert "Wall" not in ra and "Compute s" not in ra and "| 288 |" in ra  # 3600 x 8 / 100 s simulated
    ta, tb = ((tmp_path / d / "timing.md").read_text() for d in ("a", "b"))
    assert ta != tb and "Wall s / trial" in ta and "312" in ta


def _measured(key: str) -> bool:
    """The records' measured times (compute, affordance, planning, wall): every ``*_time_s`` but the simulated."""
    return key.endswith("_time_s") and "sim_time" not in key


def _deterministic(path: Path) -> list[dict]:
    recs = [{k: v for k, v in r.items() if not _measured(k)} for r in read_jsonl(path)]
    return sorted(recs, key=lambda r: json.dumps(r, sort_keys=True))


def test_simulate_killed_at_a_random_point_loses_no_record(tmp_path):
    """SIGKILL `multicup simulate` at a random moment, resume: the records (less the measured times) and
    report.md equal those of an uninterrupted run."""
    args = ["simulate", "--objects", "boxes", "--count", "3", "--planner", "single", "multi", "--trials", "2",
            "--affordance", "oracle", "--width", "320", "--height", "240", "--frames", "0"]

    def cli(out):
        return [sys.executable, "-m", "multicup.cli", *args, "--out", str(out)]

    t0 = time.time()
    subprocess.run(cli(tmp_path / "ref"), check=True, capture_output=True)
    full = time.time() - t0
    proc = subprocess.Popen(cli(tmp_path / "cut"), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(random.Random(os.getpid()).uniform(0.3, 0.9) * full)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    r = subprocess.run(cli(tmp_path / "cut"), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    for name in ("trials.jsonl", "attempts.jsonl"):
        assert _deterministic(tmp_path / "cut" / name) == _deterministic(tmp_path / "ref" / name), name
    assert (tmp_path / "cut" / "report.md").read_text() == (tmp_path / "ref" / "report.md").read_text()
    assert not list((tmp_path / "cut").glob("*.tmp"))


def test_sigint_stops_the_trial_workers(tmp_path):
    """multicup simulate --workers 2: SIGINT to the parent alone ends the run; no worker goes on recording."""
    out = tmp_path / "sim"
    cmd = [sys.executable, "-m", "multicup.cli", "simulate", "--objects", "boxes", "--count", "3", "--planner", "single",
           "multi", "--trials", "20", "--workers", "2", "--affordance", "oracle", "--width", "320", "--height", "240",
           "--frames", "0", "--out", str(out)]
    rc, err, stop_s = interrupt_when(cmd, lambda: len(read_jsonl(out / "trials.jsonl")) >= 1, ready_s=120, wait_s=60)
    assert rc == 130, err
    # the 40 trials take about 30 s on two workers: a pool left to finish its queue would keep the parent
    assert stop_s < 10
    n_trials, size = len(read_jsonl(out / "trials.jsonl")), (out / "attempts.jsonl").stat().st_size
    time.sleep(3)
    assert len(read_jsonl(out / "trials.jsonl")) == n_trials < 40
    assert (out / "attempts.jsonl").stat().st_size == size


@pytest.mark.parametrize("argv", [["scenes", "generate", "--n", "1", "--width", "96", "--height", "72"],
                                  ["simulate", "--affordance", "oracle", "--count", "2", "--frames", "0"]])
def test_a_second_command_into_a_busy_folder_exits_2_in_one_line(tmp_path, capsys, argv):
    from multicup.cli import main

    out = tmp_path / "busy"
    with run_lock(out):
        before = sorted(p.name for p in out.iterdir())
        rc = main([*argv, "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "is writing into" in err[0], err
    assert sorted(p.name for p in out.iterdir()) == before  # nothing written
