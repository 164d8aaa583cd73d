"""Waypoint follower: straight segments between viewpoints, per drone, vectorised.

Each drone flies its own list of waypoints. Along a segment the reference moves with a
trapezoidal speed profile (acceleration ``accel``, cruise ``speed``) from the previous
waypoint to the next one and stops there; the follower moves on to the next segment
once the reference has arrived *and* the drone is within ``acceptance_radius``. The
reference carries velocity and acceleration feed-forward, and the speed limit, which
the controllers apply to their own velocity command (so catching up with a lagging
reference does not break it).

Yaw modes: ``fixed`` (hold the yaw at the start, or ``yaw`` if given), ``heading``
(face along the current segment), ``waypoint`` (each waypoint carries a yaw as a 4th
column, used from the start of the segment that leads to it).
"""

from __future__ import annotations

import numpy as np

from viper_sim.control.types import Setpoint
from viper_sim.errors import ConfigError
from viper_sim.sim.state import DroneState, yaw_of

YAW_MODES = ("fixed", "heading", "waypoint")


def trapezoid_profile(L: np.ndarray, v: float, a: float) -> tuple:
    """The parts of the speed profile that depend on the segment only (computed once per
    segment): peak speed, acceleration time, end of cruise, duration, distance at ta."""
    t_acc = v / a
    d_acc = 0.5 * a * t_acc**2
    tri = L < 2 * d_acc                                   # never reaches cruise speed
    v_peak = np.where(tri, np.sqrt(a * np.maximum(L, 0)), v)
    ta = v_peak / a
    t_cruise = np.where(tri, 0.0, (L - 2 * d_acc) / v)
    T = 2 * ta + t_cruise
    return v_peak, ta, ta + t_cruise, T, 0.5 * a * ta**2


def trapezoid_at(profile: tuple, L: np.ndarray, tau: np.ndarray, a: float):
    """Distance, speed and acceleration at time tau along segments with this profile."""
    v_peak, ta, t_decel, T, s_ta = profile
    tau = np.minimum(np.maximum(tau, 0.0), T)            # np.clip, without its wrapper's cost
    acc, cruise = tau < ta, tau < t_decel
    rem = np.maximum(T - tau, 0)
    s = np.where(acc, 0.5 * a * tau**2, np.where(cruise, s_ta + v_peak * (tau - ta), L - 0.5 * a * rem ** 2))
    sd = np.where(acc, a * tau, np.where(cruise, v_peak, a * rem))
    sdd = np.where(acc, a, np.where(cruise, 0.0, -a))
    sdd = np.where(tau >= T, 0.0, sdd)
    return s, sd, sdd, T


def trapezoid(L: np.ndarray, tau: np.ndarray, v: float, a: float):
    """Distance, speed and acceleration at time tau along segments of length L (arrays)."""
    return trapezoid_at(trapezoid_profile(L, v, a), L, tau, a)


class WaypointFollower:
    def __init__(self, waypoints, *, speed: float = 0.5, accel: float = 1.0, acceptance_radius: float = 0.05,
                 yaw_mode: str = "fixed", yaw: float | None = None) -> None:
        """waypoints: a list (one per drone) of (m_i, 3) arrays, or (m_i, 4) with yaw for ``waypoint`` mode."""
        if yaw_mode not in YAW_MODES:
            raise ConfigError(f"yaw_mode must be one of {YAW_MODES}, got {yaw_mode!r}.")
        for name, v in (("speed", speed), ("accel", accel), ("acceptance_radius", acceptance_radius)):
            if not v > 0:
                raise ConfigError(f"waypoint follower {name} must be positive, got {v}.")
        width = 4 if yaw_mode == "waypoint" else 3
        lists = []
        for i, w in enumerate(waypoints):
            w = np.asarray(w, dtype=float)
            if w.ndim != 2 or w.shape[0] < 1 or w.shape[1] != width:
                raise ConfigError(f"waypoints of drone {i} must be an (m, {width}) array with m >= 1, "
                                  f"got shape {w.shape}.")
            lists.append(w)
        self.n = len(lists)
        m = max(len(w) for w in lists)
        # pad with the last waypoint so all drones share one (n, m, width) array
        self.wp = np.stack([np.concatenate([w, np.repeat(w[-1:], m - len(w), 0)]) for w in lists])
        self.count = np.array([len(w) for w in lists])
        self.speed, self.accel, self.radius = float(speed), float(accel), float(acceptance_radius)
        self.yaw_mode, self.yaw_fixed = yaw_mode, yaw
        self._max_speed = np.full(self.n, self.speed)      # the controller honours the limit too
        self._started = False

    def _start_segment(self, mask: np.ndarray, t: float, from_pos: np.ndarray) -> None:
        self.A[mask] = from_pos[mask]
        self.B[mask] = self.wp[mask, self.idx[mask], :3]
        d = self.B - self.A
        L = np.linalg.norm(d, axis=1)
        self.L[mask] = L[mask]
        unit = d / np.maximum(L, 1e-9)[:, None]
        self.dir[mask] = unit[mask]
        self.t0[mask] = t
        self._profile = trapezoid_profile(self.L, self.speed, self.accel)
        if self.yaw_mode == "heading":
            moving = mask & (np.hypot(d[:, 0], d[:, 1]) > 1e-3)
            self.yaw[moving] = np.arctan2(d[moving, 1], d[moving, 0])
        elif self.yaw_mode == "waypoint":
            self.yaw[mask] = self.wp[mask, self.idx[mask], 3]

    def update(self, t: float, state: DroneState) -> Setpoint:
        n = self.n
        if not self._started:
            self.idx = np.zeros(n, dtype=int)
            self.A, self.B, self.dir = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
            self.L, self.t0 = np.zeros(n), np.zeros(n)
            self.yaw = yaw_of(state.quaternion) if self.yaw_fixed is None else np.full(n, float(self.yaw_fixed))
            self._start_segment(np.ones(n, dtype=bool), t, np.asarray(state.position, dtype=float))
            self._started = True
        tau = t - self.t0
        s, sd, sdd, T = trapezoid_at(self._profile, self.L, tau, self.accel)
        off = state.position - self.B
        arrived = (tau >= T) & (np.sqrt((off * off).sum(1)) < self.radius)
        advance = arrived & (self.idx < self.count - 1)
        if advance.any():
            self.idx[advance] += 1
            self._start_segment(advance, t, self.B.copy())
            s, sd, sdd, T = trapezoid_at(self._profile, self.L, t - self.t0, self.accel)
        self.arrived = arrived & ~advance
        d = self.dir
        return Setpoint(self.A + d * s[:, None], d * sd[:, None], d * sdd[:, None], self.yaw.copy(), self._max_speed)

    @property
    def done(self) -> np.ndarray:
        """(n,) True once a drone has reached its last waypoint."""
        return (getattr(self, "arrived", np.zeros(self.n, dtype=bool))
                & (getattr(self, "idx", np.zeros(self.n)) == self.count - 1))
