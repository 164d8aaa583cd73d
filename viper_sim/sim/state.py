"""Drone state as the controller sees it, and where that state comes from.

A ``DroneState`` holds one drone's state (arrays of shape (3,) / (4,)) or a team's
(shapes (n, 3) / (n, 4)). Quaternions are MuJoCo's (w, x, y, z), body-to-world.
Velocity is in the world frame (ENU), body rates in the body frame (FLU), rad/s.

A state source is any object with ``state(drone_index) -> DroneState`` (one drone).
``TruthSource`` reads the MuJoCo truth. An estimator per drone (the sensing layer's
EKF) is plugged in through ``viper_sim.control.flight.Flight(..., sources={i: est})``;
drones without a source fly on the truth, read for all of them at once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass
class DroneState:
    position: np.ndarray     # world ENU, m
    velocity: np.ndarray     # world ENU, m/s
    quaternion: np.ndarray   # (w, x, y, z), body -> world
    body_rates: np.ndarray   # body FLU, rad/s

    def row(self, i: int) -> "DroneState":
        return DroneState(self.position[i], self.velocity[i], self.quaternion[i], self.body_rates[i])


@runtime_checkable
class StateSource(Protocol):
    def state(self, drone_index: int) -> DroneState: ...


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions (w, x, y, z) -> (..., 3, 3) rotation matrices (body -> world)."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., :, 2] = body_z(q)  # the third column: body z in the world
    return R


def body_z(q: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions -> (..., 3) body z axis in the world (the third column of the rotation matrix)."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=-1)


def yaw_of(q: np.ndarray) -> np.ndarray:
    """Heading (rad, from east, counter-clockwise) of the body x axis, from (..., 4) quaternions."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


class TruthSource:
    """The MuJoCo truth of a ``MultiDroneSim`` as a state source."""

    def __init__(self, sim) -> None:
        self.sim = sim

    def state(self, drone_index: int) -> DroneState:
        return self.sim.truth().row(drone_index)
