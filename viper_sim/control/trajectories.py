"""Reference paths for tuning: a square and a figure-eight flown at constant speed.

Each is a callable t -> Setpoint for n drones (all fly the same path, offset by their
own centre), with velocity and acceleration feed-forward. The square is flown as the
waypoint follower flies it: each side with a trapezoidal speed profile (cruise at
``speed``, ``accel`` up and down), stopping at the corners, since a constant-speed
square turns its velocity by 90 degrees in no time, which no vehicle can follow. The
figure-eight (x = a sin th, y = a sin 2th / 2) is smooth and keeps ``speed`` on
average; it starts from hover with its phase rate ramped up over ``lead_in`` seconds
(speed / accel), so the reference never asks for a jump in velocity.
"""

from __future__ import annotations

import numpy as np

from viper_sim.control.types import Setpoint
from viper_sim.control.waypoints import trapezoid
from viper_sim.errors import ConfigError

PATHS = ("square", "figure8")


class PathReference:
    def __init__(self, path: str, speed: float, size: float, centres: np.ndarray, yaw: float = 0.0,
                 accel: float = 1.0) -> None:
        if path not in PATHS:
            raise ConfigError(f"path must be one of {PATHS}, got {path!r}.")
        if not speed > 0 or not size > 0:
            raise ConfigError(f"path speed and size must be positive, got speed {speed}, size {size}.")
        self.path, self.speed, self.size = path, float(speed), float(size)
        self.centres = np.atleast_2d(np.asarray(centres, dtype=float))
        self.n = len(self.centres)
        self.yaw = np.full(self.n, float(yaw))
        if not accel > 0:
            raise ConfigError(f"path accel must be positive, got {accel}.")
        self.accel = float(accel)
        self.lead_in = 0.0
        if path == "square":
            self._side_T = float(trapezoid(np.array([size]), np.array([0.0]), speed, accel)[3][0])
            self.period = 4 * self._side_T
        else:
            self.lead_in = self.speed / self.accel
            # lemniscate of Gerono x = a sin(2u)/2... use x = a sin(w t), y = a sin(2 w t)/2 with arc-length ~ speed
            self._w = self._figure8_rate()
            self.period = 2 * np.pi / self._w

    def _figure8_rate(self) -> float:
        a = self.size / 2
        u = np.linspace(0, 2 * np.pi, 4001)
        ds = np.hypot(a * np.cos(u), a * np.cos(2 * u))       # |d/du (a sin u, a sin 2u / 2)|
        length = np.trapezoid(ds, u) if hasattr(np, "trapezoid") else np.trapz(ds, u)
        return 2 * np.pi * self.speed / length                 # average speed = requested speed

    def start_offset(self) -> np.ndarray:
        """Where the path starts, relative to its centre."""
        return self.offset(0.0)[0]

    def offset(self, t: float):
        if self.path == "square":
            h, T = self.size / 2, self._side_T
            corners = np.array([[-h, -h], [h, -h], [h, h], [-h, h], [-h, -h]])
            tl = t % self.period
            k = min(int(tl // T), 3)
            s, sd, sdd, _ = trapezoid(np.array([self.size]), np.array([tl - k * T]), self.speed, self.accel)
            d = (corners[k + 1] - corners[k]) / self.size
            p = corners[k] + d * s[0]
            return (np.array([p[0], p[1], 0.0]), np.array([d[0], d[1], 0.0]) * sd[0],
                    np.array([d[0], d[1], 0.0]) * sdd[0])
        a, w, T = self.size / 2, self._w, self.lead_in
        if t < T:                      # phase rate ramps linearly from 0 to w
            th, thd, thdd = 0.5 * w * t * t / T, w * t / T, w / T
        else:
            th, thd, thdd = w * (t - 0.5 * T), w, 0.0
        s1, c1, s2, c2 = np.sin(th), np.cos(th), np.sin(2 * th), np.cos(2 * th)
        p = np.array([a * s1, a * s2 / 2, 0.0])
        vel = np.array([a * c1 * thd, a * c2 * thd, 0.0])
        acc = np.array([-a * s1 * thd**2 + a * c1 * thdd, -2 * a * s2 * thd**2 + a * c2 * thdd, 0.0])
        return p, vel, acc

    def __call__(self, t: float) -> Setpoint:
        p, v, a = self.offset(t)
        n = self.n
        return Setpoint(self.centres + p, np.tile(v, (n, 1)), np.tile(a, (n, 1)), self.yaw)
