"""The picking benchmark's runner (jobs, process pool, Ray, resume) and the ``simulate`` command that
calls it."""

from __future__ import annotations

import argparse
import json

import pytest

from multicup.config import PlannerConfig
from multicup.errors import InputError

pytest.importorskip("pybullet", reason="needs pybullet (pip install multicup[sim])")

from multicup.cell.config import CellConfig  # noqa: E402
from multicup.cell.runner import build_jobs, run_benchmark, run_settings  # noqa: E402
from multicup.evaluation.table2 import summarise_table2, write_report  # noqa: E402
from multicup.outputs import read_jsonl  # noqa: E402

#: Small and fast: a 320 x 240 camera (fewer points per voxel, so a lower voxel threshold), few objects.
SMALL = dict(width=320, height=240, planner=PlannerConfig(voxel_point_threshold=2), frames=0)
TIMING_KEYS = ("compute_time_s", "wall_time_s", "affordance_time_s", "planning_time_s")


def test_jobs_run_in_set_trial_planner_order_and_skip_finished_ones():
    configs = {o: CellConfig(objects=o, count=2, **SMALL) for o in ("boxes", "fruits")}
    jobs = build_jobs(configs, ("single", "multi"), 2, 7, {("boxes", "multi", 0)})
    assert [(j.objects, j.trial, j.planner) for j in jobs] == [
        ("boxes", 0, "single"), ("boxes", 1, "single"), ("boxes", 1, "multi"),
        ("fruits", 0, "single"), ("fruits", 0, "multi"), ("fruits", 1, "single"), ("fruits", 1, "multi")]
    assert all(j.seed == 7 for j in jobs)
    settings = run_settings(configs)
    assert settings["counts"] == {"boxes": 2, "fruits": 2} and "objects" not in settings and "frames" not in settings


def test_runner_refuses_bad_arguments(tmp_path):
    configs = {"boxes": CellConfig(objects="boxes", count=2, affordance="oracle", **SMALL)}
    for kw in ({"trials": 0}, {"workers": 0}, {"seed": -1}, {"planners": ("best",)}, {"planners": ()}):
        with pytest.raises(InputError):
            run_benchmark(tmp_path / "x", configs, **kw)
    with pytest.raises(InputError):
        run_benchmark(tmp_path / "x", {})
    assert not (tmp_path / "x").exists()


def _parser():
    from multicup.cli import simulate

    p = argparse.ArgumentParser(prog="multicup")
    simulate.register(p.add_subparsers(dest="command", required=True))
    return p


def _small_args(out, *extra):
    return _parser().parse_args([
        "simulate", "--objects", "fruits", "--planner", "single", "multi", "--count", "2", "--trials", "1",
        "--width", "320", "--height", "240", "--frames", "0", "--out", str(out), *extra,
    ])


def test_simulate_parser_and_bad_input(tmp_path):
    args = _small_args(tmp_path / "x")
    assert args.objects == ["fruits"] and args.planner == ["single", "multi"] and callable(args.func)
    assert args.gripper == "two-cup" and args.affordance == "model" and not args.ray
    with pytest.raises(SystemExit):
        _parser().parse_args(["simulate", "--objects", "cars", "--out", "x"])
    bad = _small_args(tmp_path / "y", "--trials", "0")
    with pytest.raises(InputError):
        bad.func(bad)
    bad = _small_args(tmp_path / "z", "--max-object-mass", "heavy")
    with pytest.raises(InputError):
        bad.func(bad)


@pytest.mark.slow
def test_resume_after_an_interrupted_run_gives_the_same_totals(tmp_path, monkeypatch):
    import multicup.cli.simulate as sim

    # the CLI's configs with a low voxel threshold for the small camera
    orig = sim.cell_configs
    monkeypatch.setattr(sim, "cell_configs", lambda a: {k: c.model_copy(update={"planner": SMALL["planner"]})
                                                         for k, c in orig(a).items()})
    full, cut = tmp_path / "full", tmp_path / "cut"
    args = _small_args(full)
    assert args.func(args) == 0
    trials_full = read_jsonl(full / "trials.jsonl")
    attempts_full = read_jsonl(full / "attempts.jsonl")
    assert len(trials_full) == 2

    # an interrupted run: the first trial finished, the second one stopped after its first attempt
    cut.mkdir()
    (cut / "run.json").write_text((full / "run.json").read_text())
    first = trials_full[0]
    key = lambda r: (r["objects"], r["planner"], r["trial"])  # noqa: E731
    with open(cut / "trials.jsonl", "w") as f:
        f.write(json.dumps(first) + "\n")
    with open(cut / "attempts.jsonl", "w") as f:
        for a in attempts_full:
            if key(a) == key(first):
                f.write(json.dumps(a) + "\n")
        partial = [a for a in attempts_full if key(a) != key(first)][:1]
        for a in partial:
            f.write(json.dumps(a) + "\n")
        f.write('{"objects": "fruits", "planner": "mul')  # a line cut off mid-write
    # resumed through the library runner, with the configs the command line gives
    res = run_benchmark(cut, sim.cell_configs(_small_args(cut)), planners=("single", "multi"), trials=1, seed=0,
                        report=write_report)
    assert res.resumed == 1 and res.ran == 1 and res.report == cut / "report.md"

    def strip(rows):
        return sorted(({k: v for k, v in r.items() if k not in TIMING_KEYS} for r in rows), key=lambda r: json.dumps(r, sort_keys=True))

    assert strip(read_jsonl(cut / "trials.jsonl")) == strip(trials_full)
    assert strip(read_jsonl(cut / "attempts.jsonl")) == strip(attempts_full)
    # and the report's totals agree
    a = summarise_table2(read_jsonl(full / "trials.jsonl"), read_jsonl(full / "attempts.jsonl"))
    b = summarise_table2(read_jsonl(cut / "trials.jsonl"), read_jsonl(cut / "attempts.jsonl"))
    for k in a:
        for field in ("attempts", "successes", "picked", "sim_time_s", "failures", "objects_per_pick"):
            assert a[k][field] == b[k][field]
    # a run folder with other settings is refused (by the command and by the runner)
    other = _small_args(full, "--seed", "3")
    with pytest.raises(InputError):
        other.func(other)
    with pytest.raises(InputError):
        run_benchmark(full, sim.cell_configs(other), planners=("single", "multi"), trials=1, seed=3)


@pytest.mark.slow
def test_ray_runs_the_same_trial_function_with_the_same_outcome(tmp_path, monkeypatch):
    """``--ray`` on a local Ray instance: the same trials, the same records as the process pool."""
    pytest.importorskip("ray", reason="needs Ray (pip install multicup[ray])")
    import ray

    import multicup.cli.simulate as sim

    orig = sim.cell_configs
    monkeypatch.setattr(sim, "cell_configs", lambda a: {k: c.model_copy(update={"planner": SMALL["planner"]})
                                                         for k, c in orig(a).items()})
    pool, on_ray = tmp_path / "pool", tmp_path / "ray"
    args = _small_args(pool, "--workers", "2")
    assert args.func(args) == 0
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        configs = sim.cell_configs(_small_args(on_ray))
        run_benchmark(on_ray, configs, planners=("single", "multi"), trials=1, seed=0, workers=2, use_ray=True,
                      report=write_report)
    finally:
        ray.shutdown()

    def strip(rows):
        return sorted(({k: v for k, v in r.items() if k not in TIMING_KEYS} for r in rows),
                      key=lambda r: json.dumps(r, sort_keys=True))

    trials = read_jsonl(on_ray / "trials.jsonl")
    assert len(trials) == 2 and {t["planner"] for t in trials} == {"single", "multi"}
    assert strip(trials) == strip(read_jsonl(pool / "trials.jsonl"))
    assert strip(read_jsonl(on_ray / "attempts.jsonl")) == strip(read_jsonl(pool / "attempts.jsonl"))
    assert (on_ray / "report.md").is_file()
