"""Time-parameterised setpoints: waypoints joined by rest-to-rest minimum-jerk segments.

The robot server moves every segment between consecutive waypoints along
s(u) = 10 u^3 - 15 u^4 + 6 u^5, u = (t - t_k) / T_k, starting and ending at rest.
The peaks of such a segment are closed forms, so the safety layer checks a
trajectory exactly and the planner times one to fit:

- peak speed        (15 / 8) |dx| / T      at u = 1/2
- peak acceleration (10 / sqrt 3) |dx| / T^2 at u = 1/2 -+ sqrt(3)/6

Joint waypoints are joint vectors (radians); pose waypoints move the position on
the straight line between them and the rotation on the geodesic (slerp), each
with the same profile (metres, radians). Times are seconds from the trajectory's start.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

PEAK_SPEED = 15.0 / 8.0
PEAK_ACCELERATION = 10.0 / math.sqrt(3.0)


def min_jerk(u: float) -> float:
    """The profile s(u) on [0, 1] (clamped outside)."""
    u = min(max(u, 0.0), 1.0)
    return u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)


def min_jerk_rate(u: float) -> float:
    """ds/du = 30 u^2 (1 - u)^2 on [0, 1], 0 outside."""
    if u <= 0.0 or u >= 1.0:
        return 0.0
    return 30.0 * u * u * (1.0 - u) * (1.0 - u)


def segment_duration(distance: float, speed: float, acceleration: float) -> float:
    """Shortest duration (s) of a rest-to-rest segment over ``distance`` under both peaks."""
    d = abs(float(distance))
    if d == 0.0:
        return 0.0
    return max(PEAK_SPEED * d / speed, math.sqrt(PEAK_ACCELERATION * d / acceleration))


def _segment(times: np.ndarray, t: float) -> tuple[int, float, float]:
    """(segment k, u in [0, 1], segment duration) at time t; past the end: the last segment at u = 1."""
    if t >= times[-1]:
        k = len(times) - 2
        return k, 1.0, float(times[k + 1] - times[k])
    k = int(np.searchsorted(times, t, side="right") - 1)
    k = max(k, 0)
    T = float(times[k + 1] - times[k])
    return k, (t - float(times[k])) / T if T > 0 else 1.0, T


@dataclass(frozen=True)
class JointPath:
    """Joint setpoints: ``positions`` (P, n) rad at strictly increasing ``times`` (P,) s, times[0] = 0."""

    times: np.ndarray
    positions: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Setpoint position (n,) rad and velocity (n,) rad/s at ``t`` s."""
        if len(self.times) == 1:
            return self.positions[0].copy(), np.zeros(self.positions.shape[1])
        k, u, T = _segment(self.times, t)
        a, b = self.positions[k], self.positions[k + 1]
        rate = min_jerk_rate(u) / T if T > 0 else 0.0
        return a + min_jerk(u) * (b - a), rate * (b - a)

    def peak_speed(self) -> np.ndarray:
        """Per segment and joint (P-1, n): the largest |velocity|, rad/s."""
        return PEAK_SPEED * np.abs(np.diff(self.positions, axis=0)) / np.diff(self.times)[:, None]

    def peak_acceleration(self) -> np.ndarray:
        """Per segment and joint (P-1, n): the largest |acceleration|, rad/s^2."""
        return PEAK_ACCELERATION * np.abs(np.diff(self.positions, axis=0)) / np.diff(self.times)[:, None] ** 2


@dataclass(frozen=True)
class PosePath:
    """Pose setpoints: ``poses`` (P, 4, 4) at strictly increasing ``times`` (P,) s, times[0] = 0."""

    times: np.ndarray
    poses: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def sample(self, t: float) -> np.ndarray:
        """The setpoint pose (4, 4) at ``t`` s."""
        if len(self.times) == 1:
            return self.poses[0].copy()
        k, u, _ = _segment(self.times, t)
        s = min_jerk(u)
        A, B = self.poses[k], self.poses[k + 1]
        T = np.eye(4)
        T[:3, 3] = A[:3, 3] + s * (B[:3, 3] - A[:3, 3])
        T[:3, :3] = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([A[:3, :3], B[:3, :3]])))(s).as_matrix()
        return T

    def segment_lengths(self) -> tuple[np.ndarray, np.ndarray]:
        """Per segment (P-1,): translation (m) and rotation angle (rad)."""
        d = np.linalg.norm(np.diff(self.poses[:, :3, 3], axis=0), axis=1)
        R = self.poses[:, :3, :3]
        rel = np.einsum("kji,kjl->kil", R[:-1], R[1:])  # R_k^T R_{k+1}
        angle = np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))
        return d, angle

    def peaks(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per segment (P-1,): peak linear speed (m/s), angular speed (rad/s), and their accelerations."""
        d, angle = self.segment_lengths()
        T = np.diff(self.times)
        a = PEAK_ACCELERATION / T**2
        return PEAK_SPEED * d / T, PEAK_SPEED * angle / T, a * d, a * angle
