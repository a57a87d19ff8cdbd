"""The A/B benchmark (multicup.perf, ``multicup bench --against``): its table's shape on two tiny workloads,
the checkouts it accepts and refuses. No timing asserts."""

from __future__ import annotations

import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from multicup.cli import main
from multicup.datasets.procedural import two_boxes_scene
from multicup.errors import InputError
from multicup.perf.ab import Tree, checkout, run_ab, summary, this_tree
from multicup.perf.workloads import Workload, find_workloads

REPO = Path(__file__).resolve().parents[1]


def _tiny() -> list[Workload]:
    s = two_boxes_scene()
    return [Workload("boxes", s.observation, np.asarray(s.affordance, np.float32)),
            Workload("boxes_net", s.observation)]  # no affordance: the network's maps are timed too


def test_ab_table_has_a_row_per_workload_and_tree():
    here = this_tree()
    trees = [Tree("a", here.src), Tree("b", here.src)]
    res = run_ab(trees, _tiny(), rounds=2, repeats=1, grippers=("two-cup",))
    keys = [r["key"] for r in res.rows()]
    assert keys == ["boxes/two-cup", "boxes_net/network", "boxes_net/two-cup"]
    for row in res.rows():
        assert len(row["ms"]) == 2 and all(m > 0 for m in row["ms"]) and math.isfinite(row["ratio"])
        assert all(lo <= hi for lo, hi in row["range"])
        assert row["same_best"] == [None if row["key"].endswith("/network") else True]  # one tree, twice
    assert all(len(v) == 2 for t in res.times.values() for v in t)  # two rounds per tree
    s = summary(res, {"boxes_net"})
    assert math.isfinite(s["network_real"]) and math.isfinite(s["end_to_end_real"]) and math.isfinite(s["plan_other"])
    assert res.to_dict()["trees"] == ["a", "b"] and len(res.peak_mb) == 2


def test_ab_refuses_bad_arguments():
    with pytest.raises(InputError, match="at least one checkout"):
        run_ab([], _tiny())
    with pytest.raises(InputError, match="rounds and repeats"):
        run_ab([this_tree()], _tiny(), rounds=0)
    with pytest.raises(InputError, match="not a checkout folder and not a commit"):
        with checkout("no-such-commit-xyz", REPO):
            pass


def test_checkout_of_a_commit_is_a_removed_worktree():
    if not (REPO / ".git").exists():
        pytest.skip("not a git checkout")
    with checkout("HEAD", REPO) as tree:
        assert (tree.src / "multicup" / "__init__.py").is_file()
        where = tree.src.parent
    assert not where.exists()
    listed = subprocess.run(["git", "-C", str(REPO), "worktree", "list"], capture_output=True, text=True).stdout
    assert str(where) not in listed


def test_checkout_of_a_folder_is_taken_as_it_is():
    with checkout(str(REPO)) as tree:
        assert tree.src == (REPO / "src").resolve()


def test_workloads_skip_missing_data_with_a_reason(tmp_path):
    found = find_workloads(tmp_path, bins=1)
    assert [w.name for w in found.items] == ["bin0"]
    assert len(found.skipped) == 3 and all("not found" in s for s in found.skipped)


def test_bench_against_a_bad_ref_is_one_line(capsys):
    assert main(["bench", "--against", "no-such-commit-xyz", "--bins", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no-such-commit-xyz" in err[0]


def test_stage_profiles_cover_every_stage_and_the_network():
    from multicup.perf.stages import stage_profiles

    rows = stage_profiles(_tiny(), ("two-cup", "four-cup"), repeats=1)
    assert [(r.workload, r.gripper) for r in rows] == [("boxes", "two-cup"), ("boxes", "four-cup"),
                                                      ("boxes_net", "two-cup"), ("boxes_net", "four-cup")]
    for r in rows:
        assert list(r.stages_ms)[-1] == "total" and r.stages_ms["total"] > 0
        assert {"point_cloud", "voxel_grid", "convolution"} <= set(r.stages_ms)
        assert (r.network_ms is None) == (r.workload == "boxes") and r.mode in ("multi", "single", "none")
    with pytest.raises(InputError, match="repeats"):
        stage_profiles(_tiny(), repeats=0)
