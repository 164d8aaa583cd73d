"""Attitude helpers shared by the controllers: quaternion error, tilt-then-yaw setpoints, held yaw.

Quaternions are MuJoCo's (w, x, y, z), body-to-world, stacked over drones as (n, 4).
"""

from __future__ import annotations

import numpy as np

from viper_sim.sim.state import yaw_of

# q_e = conj(q) (x) q_d = M(q_d) @ q; M = Rmul(q_d) @ diag(1, -1, -1, -1)
QUAT_ERROR_INDEX = np.array([[0, 1, 2, 3], [1, 0, 3, 2], [2, 3, 0, 1], [3, 2, 1, 0]])
QUAT_ERROR_SIGN = (np.array([[1, -1, -1, -1], [1, 1, 1, -1], [1, -1, 1, 1], [1, 1, -1, 1]], dtype=float)
                   * np.array([1, -1, -1, -1.0]))


def quat_error_matrix(q_d: np.ndarray) -> np.ndarray:
    """(n, 4) desired quaternions -> (n, 4, 4) M with conj(q) (x) q_d = M @ q."""
    return q_d[:, QUAT_ERROR_INDEX] * QUAT_ERROR_SIGN


def held_yaw(setpoint_yaw, held, quaternion: np.ndarray):
    """-> (yaw to fly, yaw held): the setpoint's yaw, or without one the heading captured on
    the first such step and kept until a setpoint names a yaw again."""
    if setpoint_yaw is not None:
        return setpoint_yaw, held
    if held is None:
        held = yaw_of(quaternion)
    return held, held


def tilt_yaw_quaternion(d: np.ndarray, yaw: np.ndarray, norm: np.ndarray | None = None) -> np.ndarray:
    """Quaternions (n, 4) whose body z points along d (n, 3, any length, d_z > 0), heading yaw.

    q = q_tilt (x) q_yaw: q_tilt is the shortest rotation taking world z onto d, q_yaw a
    rotation about body z. Its heading equals ``yaw`` exactly when level; tilted, it
    differs from the Lee construction by a second-order amount. ``norm``: |d| per row
    when the caller has it already.
    """
    L = np.sqrt((d * d).sum(1)) if norm is None else norm
    w1 = L + d[:, 2]                       # unnormalised shortest-arc quaternion (L + d_z, -d_y, d_x, 0)
    k = 1.0 / np.sqrt(2.0 * L * w1)        # |(L + d_z, -d_y, d_x)| = sqrt(2 L (L + d_z))
    w1 = w1 * k
    x1 = -d[:, 1] * k
    y1 = d[:, 0] * k
    half = 0.5 * yaw
    c2, s2 = np.cos(half), np.sin(half)
    q = np.empty((d.shape[0], 4))
    q[:, 0] = w1 * c2
    q[:, 1] = x1 * c2 + y1 * s2
    q[:, 2] = y1 * c2 - x1 * s2
    q[:, 3] = w1 * s2
    return q
