"""Geometric tracking controller on SE(3) (Lee, Leok, McClamroch, CDC 2010), vectorised.

F = m (-kx e_p - kv e_v - ki int e_p + g e3 + a_d) (world); body z follows F, heading
follows the yaw setpoint; thrust T = F . R e3; torque
M = J (-kR e_R - kOmega e_Omega) + Omega x J Omega with
e_R = vee(R_d^T R - R^T R_d) / 2 and e_Omega = Omega (zero desired body rate).
Gains are normalised by mass (kx, kv, ki) and by inertia (kR, kOmega), so they read
as squared natural frequencies and damping rates. The whole law runs at one rate.
"""

from __future__ import annotations

import numpy as np

from viper_sim.control.attitude import held_yaw, quat_error_matrix, tilt_yaw_quaternion
from viper_sim.control.base import LoopController
from viper_sim.control.gains import LeeGains
from viper_sim.control.mixer import Mixer
from viper_sim.control.types import Setpoint
from viper_sim.sim.airframe import GRAVITY, Airframe
from viper_sim.sim.state import DroneState, body_z


class GeometricController(LoopController):
    """Controller contract: viper_sim/control/base.py. One rate: ``divisors`` are (d, d); the
    outer tick takes the setpoint, the inner tick on the same step runs the whole law."""

    kind = "lee"

    def __init__(self, airframe: Airframe, gains: LeeGains, n_drones: int, dt: float,
                 divisors: tuple[int, int]) -> None:
        super().__init__(n_drones, dt, divisors)
        self.airframe, self.gains = airframe, gains
        self.dt_ctrl = dt * self.inner_div
        self.mixer = Mixer(airframe)
        P, A = gains.position, gains.attitude
        t = lambda v: np.tile(np.asarray(v, dtype=float), (n_drones, 1))  # noqa: E731
        self.kx, self.kv, self.ki, self.i_lim = t(P.kx), t(P.kv), t(P.ki), t(P.i_limit)
        self.tan_tilt = np.tan(np.deg2rad(P.tilt_limit_deg))
        J = airframe.inertia
        self.J = t(J)
        self.kR, self.kW = t(np.asarray(A.kR) * J), t(np.asarray(A.kOmega) * J)
        self.m = airframe.mass
        self.reset()

    def reset(self) -> None:
        self.reset_loop()
        self.i_pos = np.zeros((self.n, 3))
        self._u = np.zeros((self.n, 4))
        self._yaw_hold = None
        self._sp = None

    def outer(self, s: DroneState, sp: Setpoint) -> None:
        self._sp = sp

    def inner(self, s: DroneState) -> np.ndarray:
        return self.control(s, self._sp)

    def control(self, s: DroneState, sp: Setpoint) -> np.ndarray:
        e_p = s.position - sp.position
        self.i_pos += e_p * self.dt_ctrl
        np.maximum(self.i_pos, -self.i_lim, out=self.i_pos)
        np.minimum(self.i_pos, self.i_lim, out=self.i_pos)
        if sp.max_speed is None:
            e_v = s.velocity if sp.velocity is None else s.velocity - sp.velocity
            acc = -self.kx * e_p - self.kv * e_v - self.ki * self.i_pos
        else:
            # same law written as velocity tracking, v_cmd = v_d - (kx / kv) e_p, so that
            # the commanded speed can be capped
            v_cmd = -(self.kx / self.kv) * e_p
            if sp.velocity is not None:
                v_cmd += sp.velocity
            norm = np.sqrt((v_cmd * v_cmd).sum(1))
            v_cmd *= np.minimum(1.0, sp.max_speed / np.maximum(norm, 1e-12))[:, None]
            acc = -self.kv * (s.velocity - v_cmd) - self.ki * self.i_pos
        if sp.acceleration is not None:
            acc += sp.acceleration
        acc[:, 2] += GRAVITY
        acc[:, 2] = np.maximum(acc[:, 2], 0.1 * GRAVITY)
        # tilt limit: shrink the horizontal part
        h = np.hypot(acc[:, 0], acc[:, 1])
        hmax = acc[:, 2] * self.tan_tilt
        if (h > hmax).any():
            acc[:, :2] *= np.minimum(1.0, hmax / np.maximum(h, 1e-12))[:, None]
        F = self.m * acc
        yaw, self._yaw_hold = held_yaw(sp.yaw, self._yaw_hold, s.quaternion)
        # desired attitude: body z along F, heading yaw (the PID's construction; Lee's b1
        # projection differs from it in yaw only, to second order in the tilt)
        q_d = tilt_yaw_quaternion(F, yaw)
        # (w, v) = conj(q) (x) q_d; Lee's e_R = vee(Rd^T R - R^T Rd) / 2 = -2 w v
        qe = np.matmul(quat_error_matrix(q_d), s.quaternion[:, :, None])[:, :, 0]
        e_R = qe[:, 1:] * (-2.0 * qe[:, :1])
        self.thrust = (F * body_z(s.quaternion)).sum(1)  # F . (R e3), R e3 = body z in the world
        w = s.body_rates
        Jw = self.J * w
        gyro = np.empty_like(w)                  # w x J w
        gyro[:, 0] = w[:, 1] * Jw[:, 2] - w[:, 2] * Jw[:, 1]
        gyro[:, 1] = w[:, 2] * Jw[:, 0] - w[:, 0] * Jw[:, 2]
        gyro[:, 2] = w[:, 0] * Jw[:, 1] - w[:, 1] * Jw[:, 0]
        u = self._u
        u[:, 0] = self.thrust
        u[:, 1:] = gyro - self.kR * e_R - self.kW * w
        return self.mixer.mix(u)
