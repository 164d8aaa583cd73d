"""What a controller is asked to do: a team setpoint (arrays over drones)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Setpoint:
    position: np.ndarray               # (n, 3) world ENU, m
    velocity: np.ndarray | None = None      # (n, 3) feed-forward, m/s
    acceleration: np.ndarray | None = None  # (n, 3) feed-forward, m/s^2
    yaw: np.ndarray | None = None           # (n,) rad, heading of body x from east
    max_speed: np.ndarray | None = None     # (n,) m/s: the controller's velocity command is kept below it

    @classmethod
    def hold(cls, position, yaw=None) -> "Setpoint":
        p = np.atleast_2d(np.asarray(position, dtype=float))
        return cls(p, np.zeros_like(p), np.zeros_like(p),
                   None if yaw is None else np.broadcast_to(yaw, (len(p),)).astype(float))
