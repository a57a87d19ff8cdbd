"""multicup.perf.benchmarks and ``multicup bench``: the results have the promised shape (no timing asserts)."""

import pytest

from multicup.cli import main
from multicup.errors import InputError
from multicup.perf.benchmarks import RESOLUTIONS, parse_resolution, resolution_timings


def test_parse_resolution():
    assert parse_resolution("1280x720") == (1280, 720)
    assert parse_resolution("2064X1544") == (2064, 1544)
    for bad in ("1280", "axb", "10x10", "1280x720x3"):
        with pytest.raises(InputError, match="resolution"):
            parse_resolution(bad)
    assert RESOLUTIONS[0] == (640, 480)


def test_resolution_timings_report_each_resolution():
    rows = resolution_timings([(160, 120), (640, 480)], grippers=("two-cup",), repeats=1, network=False)
    assert [(r.width, r.height) for r in rows] == [(160, 120), (640, 480)]
    for r in rows:
        assert set(r.plan_ms) == {"two-cup"} and r.plan_ms["two-cup"] > 0
        assert r.network_ms is None and r.peak_mb > 0
    assert rows[1].working_factor == 1


def test_bench_cli_rejects_a_bad_resolution_in_one_line(capsys):
    assert main(["bench", "--resolutions", "big", "--skip-dense", "--cold-start-runs", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "resolution must be WIDTHxHEIGHT" in err[0]


def test_cold_start_reports_a_fresh_process_s_first_plan():
    from multicup.perf.benchmarks import cold_start

    c = cold_start(runs=1)
    assert set(c) == {"cold_ms", "process_s", "warm_ms", "ratio"}
    assert c["cold_ms"] > 0 and c["warm_ms"] > 0 and c["process_s"] > c["cold_ms"] / 1e3
    assert c["ratio"] == pytest.approx(c["cold_ms"] / c["warm_ms"])


def test_service_overhead_runs_the_service_in_its_own_process_and_stops_it():
    pytest.importorskip("zmq")
    import multiprocessing

    from multicup.perf.benchmarks import service_overhead

    o = service_overhead(repeats=2)
    assert set(o) == {"overhead_ms", "round_trip_ms", "plan_ms", "service_ms", "transport_ms"}
    assert o["round_trip_ms"] > o["plan_ms"] > 0
    assert multiprocessing.active_children() == []  # no service process outlives the benchmark
