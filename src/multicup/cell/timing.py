"""Motion timing of the picking cell: trapezoidal velocity profiles and timed pose segments.

Every motion of the gripper is a straight-line segment between two poses whose position follows a
trapezoidal velocity profile (accelerate at ``a_max``, cruise at ``v_max``, decelerate at ``a_max``; a
triangle when the segment is too short to reach ``v_max``) and whose orientation is slerped with the same
normalised progress. A segment takes the longer of its translation and rotation times, so both finish
together. Dwell times (vacuum build-up and release, camera capture) are constants.

Simulated time is the sum of these durations; the physics is stepped along the same clock, so what a
held object feels (acceleration, swinging) is what the timing says. Nothing here reads a wall clock.

All values in SI units (metres, radians, seconds). :class:`MotionTiming` holds the defaults, chosen for a
UR5e-class arm doing bin picking with a tool speed of 1 m/s (see ``docs/simulation.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from multicup.errors import InputError

__all__ = ["MotionTiming", "PoseSegment", "trapezoid_duration", "trapezoid_progress", "rotation_angle", "slerp"]


class MotionTiming(BaseModel):
    """Speeds, accelerations and delays of the picking motions (frozen; unknown keys are errors).

    Attributes
    ----------
    v_max_mps, a_max_mps2 : float
        Tool (TCP) speed and acceleration of the free motions (home -> pre-grasp, carry, return).
    w_max_rps, alpha_max_rps2 : float
        Tool angular speed (rad/s) and angular acceleration (rad/s^2).
    approach_speed_mps, approach_accel_mps2 : float
        Speed and acceleration of the final approach along the gripper axis and the retreat back out.
    approach_distance_m : float
        Length of the straight approach: the pre-grasp pose is this far out along ``n_g``.
    press_m : float
        How far past the planned contact the approach aims (compresses the cup lip onto the surface).
    vacuum_build_s, vacuum_release_s : float
        Delay between opening the valve and full holding force; between closing it and the object falling.
    capture_s : float
        Camera exposure and transfer at home (simulated; the computation is measured separately).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    v_max_mps: float = Field(1.0, gt=0)
    a_max_mps2: float = Field(2.0, gt=0)
    w_max_rps: float = Field(math.pi, gt=0)
    alpha_max_rps2: float = Field(2 * math.pi, gt=0)
    approach_speed_mps: float = Field(0.15, gt=0)
    approach_accel_mps2: float = Field(1.0, gt=0)
    approach_distance_m: float = Field(0.08, ge=0)
    press_m: float = Field(0.004, ge=0, le=0.05)
    vacuum_build_s: float = Field(0.2, ge=0)
    vacuum_release_s: float = Field(0.2, ge=0)
    capture_s: float = Field(0.1, ge=0)


def trapezoid_duration(distance: float, v_max: float, a_max: float) -> float:
    """Time to travel ``distance`` from rest to rest with speed <= ``v_max`` and acceleration <= ``a_max``.

    Examples
    --------
    >>> trapezoid_duration(1.0, 1.0, 2.0)   # 0.5 s up, 0.5 s cruise, 0.5 s down
    1.5
    >>> round(trapezoid_duration(0.25, 1.0, 2.0), 6)   # triangle: never reaches v_max
    0.707107
    """
    if v_max <= 0 or a_max <= 0:
        raise InputError(f"v_max and a_max must be > 0, got {v_max}, {a_max}")
    d = abs(float(distance))
    if d == 0.0:
        return 0.0
    if d <= v_max * v_max / a_max:  # triangle
        return 2.0 * math.sqrt(d / a_max)
    return d / v_max + v_max / a_max


def trapezoid_progress(t: np.ndarray | float, distance: float, v_max: float, a_max: float) -> np.ndarray:
    """Distance travelled at time ``t`` along a trapezoidal profile, divided by ``distance`` (in [0, 1]).

    Parameters
    ----------
    t : float or (T,) float, seconds since the start (clipped to the segment)
    distance, v_max, a_max : float

    Returns
    -------
    float64 array shaped like ``t``, 0 at the start, 1 at the end (1 everywhere for a zero distance).
    """
    t = np.asarray(t, dtype=np.float64)
    d = abs(float(distance))
    if d == 0.0:
        return np.ones_like(t)
    T = trapezoid_duration(d, v_max, a_max)
    t = np.clip(t, 0.0, T)
    if d <= v_max * v_max / a_max:
        v_peak = math.sqrt(d * a_max)
        t_a = v_peak / a_max
    else:
        v_peak = v_max
        t_a = v_max / a_max
    s = np.where(
        t < t_a,
        0.5 * a_max * t * t,
        np.where(t <= T - t_a, 0.5 * a_max * t_a * t_a + v_peak * (t - t_a), d - 0.5 * a_max * (T - t) ** 2),
    )
    return np.clip(s / d, 0.0, 1.0)


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle (radians, in [0, pi]) of the rotation that takes ``R_a`` to ``R_b`` ((3, 3) each)."""
    c = (np.trace(R_a.T @ R_b) - 1.0) / 2.0
    return float(math.acos(min(1.0, max(-1.0, c))))


def _log_so3(R: np.ndarray) -> np.ndarray:
    angle = rotation_angle(np.eye(3), R)
    if angle < 1e-9:
        return np.zeros(3)
    if angle > math.pi - 1e-6:
        # axis from the symmetric part: R = 2 a a^T - I
        M = (R + np.eye(3)) / 2.0
        i = int(np.argmax(np.diag(M)))
        a = M[:, i] / math.sqrt(max(M[i, i], 1e-12))
        return a / np.linalg.norm(a) * angle
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / (2.0 * math.sin(angle))
    return w * angle


def _exp_so3(w: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return np.eye(3)
    k = w / angle
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def slerp(R_a: np.ndarray, R_b: np.ndarray, s: float) -> np.ndarray:
    """Rotation a fraction ``s`` of the way from ``R_a`` to ``R_b`` along the shortest arc: (3, 3)."""
    return R_a @ _exp_so3(_log_so3(R_a.T @ R_b) * float(s))


@dataclass(frozen=True)
class PoseSegment:
    """A timed straight-line move of the TCP between two poses (world frame).

    Attributes
    ----------
    start, end : (4, 4) float64
        ``T_world_tcp`` at the start and the end.
    v_max, a_max, w_max, alpha_max : float
        Limits used for this segment (m/s, m/s^2, rad/s, rad/s^2).
    """

    start: np.ndarray
    end: np.ndarray
    v_max: float
    a_max: float
    w_max: float
    alpha_max: float

    @property
    def distance_m(self) -> float:
        """Straight-line length of the TCP path, metres."""
        return float(np.linalg.norm(self.end[:3, 3] - self.start[:3, 3]))

    @property
    def angle_rad(self) -> float:
        """Rotation between the start and end orientations, radians."""
        return rotation_angle(self.start[:3, :3], self.end[:3, :3])

    @property
    def duration_s(self) -> float:
        """The longer of the translation and rotation times, seconds."""
        return max(
            trapezoid_duration(self.distance_m, self.v_max, self.a_max),
            trapezoid_duration(self.angle_rad, self.w_max, self.alpha_max),
        )

    def pose_at(self, t: float) -> np.ndarray:
        """``T_world_tcp`` (4, 4) at time ``t`` seconds after the start (clipped to the segment).

        Position and orientation share one normalised progress: the profile of whichever of the two
        takes longer, so the slower one sets the pace and the other is stretched to match.
        """
        T = self.duration_s
        if T <= 0.0:
            return self.end.copy()
        t_lin = trapezoid_duration(self.distance_m, self.v_max, self.a_max)
        if t_lin >= trapezoid_duration(self.angle_rad, self.w_max, self.alpha_max):
            s = float(trapezoid_progress(t, self.distance_m, self.v_max, self.a_max))
        else:
            s = float(trapezoid_progress(t, self.angle_rad, self.w_max, self.alpha_max))
        out = np.eye(4)
        out[:3, 3] = self.start[:3, 3] + s * (self.end[:3, 3] - self.start[:3, 3])
        out[:3, :3] = slerp(self.start[:3, :3], self.end[:3, :3], s)
        return out
