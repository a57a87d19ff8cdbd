"""Trapezoidal motion timing: known answers, limits respected, pose segments."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from multicup.cell.timing import (
    MotionTiming,
    PoseSegment,
    rotation_angle,
    slerp,
    trapezoid_duration,
    trapezoid_progress,
)
from multicup.errors import InputError


def _rot_z(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1.0]])


@pytest.mark.parametrize(
    "d, v, a, expected",
    [
        (1.0, 1.0, 2.0, 1.5),  # 0.25 m up in 0.5 s, 0.5 m cruise, 0.25 m down
        (0.5, 1.0, 2.0, 1.0),  # exactly reaches v_max: triangle of 2 x 0.5 s
        (0.25, 1.0, 2.0, 2 * math.sqrt(0.25 / 2.0)),  # triangle
        (0.0, 1.0, 2.0, 0.0),
        (-1.0, 1.0, 2.0, 1.5),  # direction does not matter
    ],
)
def test_duration_known_answers(d, v, a, expected):
    assert trapezoid_duration(d, v, a) == pytest.approx(expected)


def test_duration_rejects_bad_limits():
    with pytest.raises(InputError):
        trapezoid_duration(1.0, 0.0, 1.0)
    with pytest.raises(InputError):
        trapezoid_duration(1.0, 1.0, -1.0)


@pytest.mark.parametrize("d", [0.05, 0.5, 2.0])
def test_progress_respects_limits(d):
    v, a = 1.0, 2.0
    T = trapezoid_duration(d, v, a)
    t = np.linspace(0, T, 4001)
    s = trapezoid_progress(t, d, v, a) * d
    assert s[0] == pytest.approx(0.0) and s[-1] == pytest.approx(d)
    assert np.all(np.diff(s) >= -1e-12)
    dt = t[1] - t[0]
    vel = np.diff(s) / dt
    acc = np.diff(vel) / dt
    assert vel.max() <= v * (1 + 1e-3)
    assert np.abs(acc).max() <= a * 1.05
    # clipped outside the segment
    assert trapezoid_progress(-1.0, d, v, a) == 0.0 and trapezoid_progress(T + 1, d, v, a) == 1.0


def test_segment_takes_the_slower_of_translation_and_rotation():
    A = np.eye(4)
    B = np.eye(4)
    B[:3, 3] = [0.1, 0, 0]
    B[:3, :3] = _rot_z(math.pi / 2)
    seg = PoseSegment(A, B, v_max=1.0, a_max=2.0, w_max=1.0, alpha_max=1.0)
    t_rot = trapezoid_duration(math.pi / 2, 1.0, 1.0)
    assert seg.duration_s == pytest.approx(t_rot)
    assert seg.duration_s > trapezoid_duration(0.1, 1.0, 2.0)
    np.testing.assert_allclose(seg.pose_at(0.0), A, atol=1e-12)
    np.testing.assert_allclose(seg.pose_at(seg.duration_s), B, atol=1e-9)
    mid = seg.pose_at(seg.duration_s / 2)
    assert rotation_angle(A[:3, :3], mid[:3, :3]) == pytest.approx(math.pi / 4, abs=1e-6)
    np.testing.assert_allclose(mid[:3, 3], [0.05, 0, 0], atol=1e-9)


def test_slerp_halfway_and_half_turn():
    R = slerp(np.eye(3), _rot_z(1.0), 0.5)
    np.testing.assert_allclose(R, _rot_z(0.5), atol=1e-12)
    flip = np.diag([1.0, -1.0, -1.0])  # a half turn about x
    half = slerp(np.eye(3), flip, 0.5)
    assert rotation_angle(np.eye(3), half) == pytest.approx(math.pi / 2, abs=1e-6)


def test_timing_config_is_frozen_and_strict():
    t = MotionTiming()
    with pytest.raises(ValidationError):
        MotionTiming(v_max_mps=-1)
    with pytest.raises(ValidationError):
        MotionTiming(typo_mps=1.0)
    with pytest.raises(ValidationError):
        t.v_max_mps = 2.0  # type: ignore[misc]
