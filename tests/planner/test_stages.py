"""The planner's bookkeeping (stage log, jobs) and its parameter objects."""

import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from multicup.config import PlannerConfig
from multicup.gripper import load_gripper
from multicup.planner.checks import CheckSettings
from multicup.planner.refine import RefineSettings
from multicup.planner.selection import POOL, pool_size
from multicup.planner.single_cup import SingleCupSettings
from multicup.planner.stages import Job, Lazy, Once, PlanLog


def test_plan_log_accumulates_stages_and_adds_the_total():
    log = PlanLog()
    with log.stage("a"):
        pass
    log.add("a", 0.001)
    log.counts["x"] = 3
    t = log.timing_ms()
    assert list(t) == ["a", "total"] and t["a"] >= 1.0 and t["total"] >= 0.0 and log.counts == {"x": 3}


def test_job_gives_the_same_value_with_or_without_a_pool_and_logs_its_time():
    for pool in (None, ThreadPoolExecutor(1)):
        log = PlanLog()
        job = Job(pool, log, "sum", lambda a, b: a + b, 2, 3)
        assert job.result() == 5 and "sum" in log.ms
        if pool is not None:
            pool.shutdown()


def test_once_runs_once_on_whichever_thread_asks_first():
    # the caller first: the pool is busy, so the caller computes it and the queued call finds it done
    pool = ThreadPoolExecutor(1)
    gate = threading.Event()
    pool.submit(gate.wait)
    calls, log = [], PlanLog()
    once = Once(pool, log, "tree", lambda x: calls.append(threading.get_ident()) or x * 2, 21)
    assert not once.ready()
    assert once.result() == 42 and once.ready() and calls == [threading.get_ident()]
    gate.set()
    pool.shutdown()
    assert calls == [threading.get_ident()] and list(log.ms) == ["tree"]
    # the pool first: the caller waits for its value
    pool = ThreadPoolExecutor(1)
    calls, log = [], PlanLog()
    once = Once(pool, log, "tree", lambda: calls.append(threading.get_ident()) or 7)
    pool.shutdown()  # (waits for the queued call)
    assert once.ready() and once.result() == 7 and len(calls) == 1 and calls[0] != threading.get_ident()
    # without a pool: on first use
    calls = []
    once = Once(None, PlanLog(), "tree", lambda: calls.append(1) or 3)
    assert calls == [] and once.result() == 3 and once.result() == 3 and calls == [1]


def test_once_fails_once_and_every_later_call_raises_the_same_error():
    import pytest

    pool = ThreadPoolExecutor(1)
    gate = threading.Event()
    pool.submit(gate.wait)
    calls, log = [], PlanLog()

    def fail():
        calls.append(1)
        raise ValueError("no tree")

    once = Once(pool, log, "tree", fail)
    with pytest.raises(ValueError, match="no tree"):
        once.result()
    gate.set()
    pool.shutdown()  # the queued call finds it done and computes nothing
    with pytest.raises(ValueError, match="no tree"):
        once.result()
    assert calls == [1] and list(log.ms) == ["tree"]


def test_lazy_builds_once():
    calls = []
    lazy = Lazy(lambda: calls.append(1) or len(calls))
    assert calls == []
    assert lazy.result() == 1 and lazy.result() == 1 and calls == [1]


def test_settings_come_from_the_config_and_the_gripper():
    g = load_gripper("four-cup")
    cfg = PlannerConfig(eps1_deg=10.0, eps2_m=0.005, disabled_cup_check=False, collision_tolerance_m=0.001,
                        refine_search_m=0.002, max_alternatives=4)
    chk = CheckSettings.from_config(cfg, g)
    assert chk.eps1_rad == np.deg2rad(10.0) and chk.eps2_m == 0.005 and not chk.disabled_cup_check
    assert chk.collision_tolerance_m == 0.001 and chk.cup_radius_m == g.cup_radius_m
    assert np.array_equal(chk.cups, g.cups) and np.allclose(chk.cup_distances, g.cup_distances)
    r = RefineSettings.from_config(cfg, g)
    assert r.searches and r.search_m == 0.002 and r.search_steps == cfg.refine_search_steps and r.iterations == 2
    assert not RefineSettings.from_config(PlannerConfig(), g).searches
    assert SingleCupSettings.from_config(cfg, g).max_grasps == 5
    assert pool_size(cfg) == 5 * POOL and pool_size(PlannerConfig.paper(max_alternatives=4)) == 5
