"""Quadrotor-consistent kinematic trajectories: the estimator's test bench without physics.

A path of waypoints is flown segment by segment with a minimum-jerk profile (rest at
every waypoint). The attitude is what a quadrotor needs for that acceleration (thrust
along body z, yaw held), so the IMU sees the same specific force and rates it would in
flight. Used by the tests to check the filter's consistency over many seeded runs in
seconds, where a physics flight would take minutes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from viper_sim.errors import ConfigError

GRAVITY = np.array([0.0, 0.0, -9.81])


@dataclass
class KinematicTruth:
    t: np.ndarray  # (T,)
    position: np.ndarray  # (T, 3) world
    velocity: np.ndarray  # (T, 3) world
    rot: np.ndarray  # (T, 3, 3) world-from-body
    omega: np.ndarray  # (T, 3) body rates
    specific_force: np.ndarray  # (T, 3) body frame (what an ideal accelerometer reads)
    dt: float

    def __len__(self) -> int:
        return len(self.t)


def _vee(m: np.ndarray) -> np.ndarray:
    return np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]]) / 2.0


def min_jerk_path(waypoints: np.ndarray, speed: float, dt: float = 0.002, hover_s: float = 1.0,
                  yaw: float = 0.0) -> KinematicTruth:
    """Fly ``waypoints`` (K, 3) world metres at peak ``speed``, resting ``hover_s`` at both ends."""
    wp = np.asarray(waypoints, float)
    if wp.ndim != 2 or wp.shape[1] != 3 or len(wp) < 1:
        raise ConfigError(f"waypoints must have shape (K, 3), got {wp.shape}.")
    if not speed > 0:
        raise ConfigError(f"speed must be positive, got {speed}.")
    pieces_p, pieces_v, pieces_a = [], [], []

    def hold(p, seconds):
        n = max(int(round(seconds / dt)), 1)
        pieces_p.append(np.repeat(p[None], n, 0))
        pieces_v.append(np.zeros((n, 3)))
        pieces_a.append(np.zeros((n, 3)))

    hold(wp[0], hover_s)
    for a, b in zip(wp[:-1], wp[1:]):
        length = float(np.linalg.norm(b - a))
        if length < 1e-9:
            continue
        dur = 1.875 * length / speed  # peak speed of a min-jerk profile is 1.875 L / T
        n = max(int(round(dur / dt)), 2)
        tau = np.arange(n) / n
        s = 10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5
        sd = (30 * tau ** 2 - 60 * tau ** 3 + 30 * tau ** 4) / (n * dt)
        sdd = (60 * tau - 180 * tau ** 2 + 120 * tau ** 3) / (n * dt) ** 2
        d = b - a
        pieces_p.append(a + s[:, None] * d)
        pieces_v.append(sd[:, None] * d)
        pieces_a.append(sdd[:, None] * d)
    hold(wp[-1], hover_s)
    p, v, acc = (np.concatenate(x) for x in (pieces_p, pieces_v, pieces_a))
    t = np.arange(len(p)) * dt

    # attitude: body z along the required thrust, body x as close to the yaw heading as possible
    thrust = acc - GRAVITY
    b3 = thrust / np.linalg.norm(thrust, axis=1, keepdims=True)
    xc = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    b2 = np.cross(b3, xc)
    b2 /= np.linalg.norm(b2, axis=1, keepdims=True)
    b1 = np.cross(b2, b3)
    rot = np.stack([b1, b2, b3], axis=2)
    omega = np.zeros((len(t), 3))
    for k in range(len(t) - 1):
        omega[k] = _vee(rot[k].T @ rot[k + 1]) / dt
    omega[-1] = omega[-2] if len(t) > 1 else 0.0
    f_body = np.einsum("kji,kj->ki", rot, thrust)  # R^T (a - g)
    return KinematicTruth(t, p, v, rot, omega, f_body, dt)
