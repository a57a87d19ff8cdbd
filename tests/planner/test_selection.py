"""The selection's batched walk keeps exactly what the literal one-candidate-at-a-time walk keeps, and a
candidate's exact checks do not depend on the batch it is checked in (which the batched walk relies on)."""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import multicup
import multicup.planner.multi_cup as multi_cup
import multicup.planner.selection as selection
from multicup.config import PlannerConfig
from multicup.datasets.procedural import bin_scene
from multicup.planner.checks import CheckResult, exact_checks
from multicup.planner.ranking import Scores
from multicup.types import Candidates

SHARED = Path(__file__).resolve().parents[3] / "shared" / "data" / "suction_fcn_demo"


def _same(a, b) -> bool:
    return len(a.grasps) == len(b.grasps) and all(
        np.array_equal(x.position, y.position) and np.array_equal(x.rotation, y.rotation)
        and np.array_equal(x.active_cups, y.active_cups) and x.score == y.score and x.diagnostics == y.diagnostics
        and x.contact_labels == y.contact_labels
        for x, y in zip(a.grasps, b.grasps, strict=True)
    )


def _captured_walks(scenes, grippers=("two-cup", "four-cup")):
    """The arguments of every ``select_grasps`` call that real plans make."""
    calls = []
    real = multi_cup.select_grasps

    def spy(*a, **k):
        calls.append((a, k))
        return real(*a, **k)

    multi_cup.select_grasps = spy
    try:
        for obs, aff in scenes:
            for g in grippers:
                multicup.plan(obs, aff, multicup.load_gripper(g), PlannerConfig())
    finally:
        multi_cup.select_grasps = real
    return calls


def test_batched_walk_equals_the_literal_walk_on_bin_scenes():
    scenes = [(s.observation, s.affordance) for s in (bin_scene(seed=i) for i in (0, 3))]
    calls = _captured_walks(scenes)
    assert len(calls) == 4
    for a, k in calls:
        fast, ref = selection.select_grasps(*a, **k), selection.select_grasps_reference(*a, **k)
        assert fast.grasps and _same(fast, ref)


def test_batched_walk_equals_the_literal_walk_on_the_real_suction_fcn_frame():
    if not (SHARED / "test-image.depth.png").exists():
        pytest.skip(f"the Suction FCN frame is not at {SHARED} (the project's shared data)")
    from multicup.datasets.files import read_affordance, read_depth, read_intrinsics
    from multicup.types import Observation

    depth = read_depth(SHARED / "test-image.depth.png", 1e-4)
    K = read_intrinsics(SHARED / "test-camera-intrinsics.txt", depth.shape[1], depth.shape[0])
    calls = _captured_walks([(Observation(depth, K), read_affordance(SHARED / "test-results.h5", depth.shape))])
    for a, k in calls:
        fast, ref = selection.select_grasps(*a, **k), selection.select_grasps_reference(*a, **k)
        assert fast.grasps and _same(fast, ref)
        assert fast.checked >= ref.checked  # the batches check at least what the walk reaches


def test_a_candidates_checks_do_not_depend_on_its_batch():
    s = bin_scene(seed=1)
    ((a, k),) = _captured_walks([(s.observation, s.affordance)], grippers=("four-cup",))
    cands, _, order, surface, checks = a
    idx = np.asarray(order[:300])
    together = exact_checks(cands.take(idx), surface, checks)
    for n, i in enumerate(idx[::7].tolist()):
        alone = exact_checks(cands.take(np.array([i])), surface, checks)
        j = n * 7
        assert alone.ok[0] == together.ok[j] and alone.collision_ok[0] == together.collision_ok[j]
        assert np.array_equal(alone.angle_error[0], together.angle_error[j], equal_nan=True)


def _fake_world(seed: int, N: int, n_keys: int, pass_rate: float):
    """Candidates on a coarse lattice (many within the separation of each other), random keys, and a
    check that passes each candidate by a fixed coin of its own."""
    rng = np.random.default_rng(seed)
    K = 2
    P = rng.integers(0, 6, (N, 3)) * 0.004
    R = np.repeat(np.eye(3)[None], N, axis=0)
    # ``group`` carries each candidate's own index, so that the fake check knows whom it checks
    cands = Candidates(P, R, P[:, None, :] + np.zeros((N, K, 3)), np.ones((N, K), bool),
                       np.zeros((N, K), np.int64), np.arange(N))
    key = rng.integers(0, n_keys, N) * 7919
    z = np.zeros(N)
    rank = Scores(np.ones(N, np.int64), np.full(N, K), rng.normal(size=N), z, z, z, np.zeros((N, K), np.int64), key)
    passes = rng.random(N) < pass_rate
    err = rng.random((N, K))

    def fake_checks(c, surface, settings):
        ok = passes[c.group]
        return CheckResult(ok, ok, ok, ok, c.cup_centers, err[c.group], err[c.group])

    return cands, rank, rng.permutation(N), fake_checks


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), N=st.integers(1, 3000), n_keys=st.integers(1, 40),
       pass_rate=st.sampled_from([0.0, 0.02, 0.2, 0.6, 1.0]), want=st.integers(0, 80),
       sep=st.sampled_from([0.0, 0.004, 0.004 * 2**0.5, 0.0095, 0.02]), part=st.floats(0.05, 1.0))
def test_batched_walk_equals_the_literal_walk_for_any_keys_and_pass_rates(seed, N, n_keys, pass_rate, want, sep, part):
    cands, rank, order, fake = _fake_world(seed, N, n_keys, pass_rate)
    order = order[: max(1, int(part * N))]  # the ranking may hold a part of the candidates only
    real = selection.exact_checks
    selection.exact_checks = fake
    try:
        fast = selection.select_grasps(cands, rank, order, None, None, want=want, min_separation_m=sep)
        ref = selection.select_grasps_reference(cands, rank, order, None, None, want=want, min_separation_m=sep)
    finally:
        selection.exact_checks = real
    assert _same(fast, ref)
    assert len(fast.grasps) <= want
    assert (ref.checked <= fast.checked <= len(order)) or want == 0
