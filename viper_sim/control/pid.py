"""Cascaded PID with the Crazyflie firmware's structure, vectorised over drones.

position (P+I) -> velocity setpoint -> velocity (P+I) -> tilt and collective thrust
(100 Hz); attitude (P+I+D on the quaternion error) -> body-rate setpoint -> rate
(P+I+D) -> torques (500 Hz); then the saturation-aware mixer.

Units follow the gain file's ``units`` block so that firmware gains can be used as
printed in the firmware (see controllers/crazyflie2_pid.yaml): the xy velocity PID
outputs tilt in ``tilt_unit`` (firmware: degrees), the z velocity PID output times
``thrust_per_unit`` is newtons added to the weight (firmware: 1000 PWM per unit), the
attitude and rate PIDs see errors in ``angle_unit`` (firmware: degrees) and the rate
PID output times ``torque_per_unit`` is N m (firmware: PWM of the motor mix).

Differences from the firmware, on purpose: the attitude error is the quaternion error
(2 vec(q^-1 q_d)) instead of Euler-angle differences; the xy velocity PID runs in the
world frame rather than the yaw frame (identical for equal x/y gains apart from how
the integrator rotates); the thrust is divided by cos(tilt).
"""

from __future__ import annotations

import numpy as np

from viper_sim.control.mixer import Mixer
from viper_sim.control.types import Setpoint
from viper_sim.sim.airframe import GRAVITY, Airframe
from viper_sim.sim.state import DroneState, yaw_of

# q_e = conj(q) (x) q_d = M(q_d) @ q; M = Rmul(q_d) @ diag(1, -1, -1, -1)
_RIDX = np.array([[0, 1, 2, 3], [1, 0, 3, 2], [2, 3, 0, 1], [3, 2, 1, 0]])
_RSGN = np.array([[1, -1, -1, -1], [1, 1, 1, -1], [1, -1, 1, 1], [1, 1, -1, 1]], dtype=float) * np.array([1, -1, -1, -1.0])


def quat_error_matrix(q_d: np.ndarray) -> np.ndarray:
    """(n, 4) desired quaternions -> (n, 4, 4) M with conj(q) (x) q_d = M @ q."""
    return q_d[:, _RIDX] * _RSGN


def _clamp(x: np.ndarray, lim: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """In-place clamp to (-lim, lim), both pre-shaped like x (np.clip and broadcasting
    cost several times more on these tiny arrays)."""
    np.maximum(x, lim[0], out=x)
    return np.minimum(x, lim[1], out=x)


def tilt_yaw_quaternion(d: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Quaternions (n, 4) whose body z points along d (n, 3, any length, d_z > 0), heading yaw.

    q = q_tilt (x) q_yaw: q_tilt is the shortest rotation taking world z onto d, q_yaw a
    rotation about body z. Its heading equals ``yaw`` exactly when level; tilted, it
    differs from the Lee construction by a second-order amount.
    """
    L = np.sqrt((d * d).sum(1))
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


class CascadedPID:
    kind = "pid"

    def __init__(self, airframe: Airframe, gains: dict, n_drones: int, dt: float) -> None:
        from viper_sim.control.config import loop_divisors

        self.airframe, self.gains, self.n, self.dt = airframe, gains, n_drones, dt
        self.outer_div, self.inner_div = loop_divisors(gains, dt)
        self.dt_outer, self.dt_inner = dt * self.outer_div, dt * self.inner_div
        self.mixer = Mixer(airframe)
        u = gains["units"]
        a = lambda x: np.asarray(x, dtype=float)  # noqa: E731
        tilt_to_rad = np.pi / 180 if u["tilt_unit"] == "deg" else 1.0
        ang = 180 / np.pi if u["angle_unit"] == "deg" else 1.0          # gain-file angle unit per rad
        torque_unit = a(u["torque_per_unit"])
        P, V, A, R = gains["position"], gains["velocity"], gains["attitude"], gains["rate"]
        di = self.dt_inner
        # everything below runs in SI (rad, N, N m): firmware units are folded into the gains once
        self.p_kp, self.p_ki, self.p_il, self.v_max = a(P["kp"]), a(P["ki"]), a(P["i_limit"]), a(P["vel_max"])
        self.v_kp, self.v_ki, self.v_il = a(V["kp"]), a(V["ki"]), a(V["i_limit"])
        # xy output -> tilt in rad; z output -> newtons
        self.v_kp_si = self.v_kp * np.array([tilt_to_rad, tilt_to_rad, u["thrust_per_unit"]])
        self.v_ki_si = self.v_ki * np.array([tilt_to_rad, tilt_to_rad, u["thrust_per_unit"]])
        self.tilt_max = np.deg2rad(float(V["tilt_limit_deg"]))
        # attitude: deg -> deg/s is unit-free for kp, ki, kd; only the integrator limit scales
        self.a_kpd = a(A["kp"]) + a(A["kd"]) / di          # kp e + kd (e - e_prev)/dt = kpd e - kdd e_prev
        self.a_ki, self.a_kdd, self.a_il = a(A["ki"]), a(A["kd"]) / di, a(A["i_limit"]) / ang
        # rate: per (deg/s) of error -> output units -> N m
        rk = ang * torque_unit
        self.r_kpd = (a(R["kp"]) + a(R["kd"]) / di) * rk
        self.r_ki, self.r_kdd, self.r_il = a(R["ki"]) * rk, a(R["kd"]) / di * rk, a(R["i_limit"]) / ang
        self.rate_max = a(R["rate_max"]) / ang if "rate_max" in R else None
        self.weight = airframe.mass * GRAVITY
        # pre-shape every gain to (n, 3): numpy broadcasting a (3,) against (n, 3) is ~3x slower
        n = n_drones
        for name in ("p_kp", "p_ki", "v_kp_si", "v_ki_si", "a_kpd", "a_ki", "a_kdd", "r_kpd", "r_ki", "r_kdd"):
            setattr(self, name, np.tile(getattr(self, name), (n, 1)))
        lim = lambda v, k=3: (np.tile(-np.asarray(v, float)[:k], (n, 1)), np.tile(np.asarray(v, float)[:k], (n, 1)))  # noqa: E731
        self.p_il, self.v_il, self.v_max = lim(self.p_il), lim(self.v_il), lim(self.v_max)
        self.a_il, self.r_il = lim(self.a_il), lim(self.r_il)
        self.tilt_lim = lim([self.tilt_max] * 2, 2)
        self.rate_max = None if self.rate_max is None else lim(self.rate_max)
        self.reset()

    def reset(self) -> None:
        n = self.n
        z = lambda: np.zeros((n, 3))  # noqa: E731
        self.i_pos, self.i_vel, self.i_att, self.i_rate = z(), z(), z(), z()
        self.e_att_prev, self.e_rate_prev = z(), z()
        self.thrust = np.zeros(n)
        self.q_d = np.tile([1.0, 0, 0, 0], (n, 1))
        self._M = quat_error_matrix(self.q_d)
        self._u = np.zeros((n, 4))
        self._dir = np.zeros((n, 3))
        self._dir[:, 2] = GRAVITY
        self.motors = np.zeros((n, 4))
        self._k = 0
        self._yaw_hold = None
        self._first_inner = True

    # -------------------------------------------------------------- 100 Hz
    def outer(self, s: DroneState, sp: Setpoint) -> None:
        dt = self.dt_outer
        e_p = sp.position - s.position
        self.i_pos += e_p * dt
        _clamp(self.i_pos, self.p_il)
        v_sp = e_p * self.p_kp
        v_sp += self.i_pos * self.p_ki
        if sp.velocity is not None:
            v_sp += sp.velocity
        _clamp(v_sp, self.v_max)
        if sp.max_speed is not None:
            norm = np.sqrt((v_sp * v_sp).sum(1))
            v_sp *= np.minimum(1.0, sp.max_speed / np.maximum(norm, 1e-12))[:, None]
        e_v = v_sp - s.velocity
        self.i_vel += e_v * dt
        _clamp(self.i_vel, self.v_il)
        out = e_v * self.v_kp_si
        out += self.i_vel * self.v_ki_si
        # xy: tilt (firmware: roll/pitch, box-limited) -> horizontal acceleration g tan(tilt)
        tilt = _clamp(out[:, :2].copy(), self.tilt_lim)
        d = self._dir
        d[:, :2] = np.tan(tilt) * GRAVITY
        if sp.acceleration is not None:
            d[:, :2] += sp.acceleration[:, :2]
        # z: weight plus the velocity PID output (firmware: thrustBase + out * thrustScale), / cos(tilt)
        vert = out[:, 2] + self.weight
        if sp.acceleration is not None:
            vert += self.airframe.mass * sp.acceleration[:, 2]
        cos_tilt = GRAVITY / np.sqrt((d * d).sum(1))
        self.thrust = np.maximum(vert, 0.0) / np.maximum(cos_tilt, 0.5)
        if sp.yaw is not None:
            yaw = sp.yaw
        else:
            if self._yaw_hold is None:
                self._yaw_hold = yaw_of(s.quaternion)
            yaw = self._yaw_hold
        self.q_d = tilt_yaw_quaternion(d, yaw)
        self._M = quat_error_matrix(self.q_d)

    # -------------------------------------------------------------- 500 Hz
    def inner(self, s: DroneState) -> np.ndarray:
        dt = self.dt_inner
        qe = np.matmul(self._M, s.quaternion[:, :, None])
        e = qe[:, 1:, 0] * np.copysign(2.0, qe[:, 0])      # rotation vector to the setpoint, body frame, rad
        if self._first_inner:                                # no derivative kick on the first tick
            self.e_att_prev = e
        self.i_att += e * dt
        _clamp(self.i_att, self.a_il)
        w_sp = e * self.a_kpd
        w_sp += self.i_att * self.a_ki
        w_sp -= self.e_att_prev * self.a_kdd
        self.e_att_prev = e
        if self.rate_max is not None:
            _clamp(w_sp, self.rate_max)
        e_r = w_sp - s.body_rates
        if self._first_inner:
            self.e_rate_prev = e_r
            self._first_inner = False
        self.i_rate += e_r * dt
        _clamp(self.i_rate, self.r_il)
        tau = e_r * self.r_kpd
        tau += self.i_rate * self.r_ki
        tau -= self.e_rate_prev * self.r_kdd
        self.e_rate_prev = e_r
        u = self._u
        u[:, 0] = self.thrust
        u[:, 1:] = tau
        return self.mixer.mix(u)

    @property
    def steps_done(self) -> int:
        """Physics steps this controller has been stepped through since reset."""
        return self._k

    def update(self, s: DroneState, sp: Setpoint, n_steps: int = 1) -> np.ndarray:
        """Call before every physics step (or before a block of ``n_steps`` steps that stays
        within one inner-loop tick); returns motor thrusts (n, 4), held between ticks."""
        k = self._k
        if k % self.outer_div == 0:
            self.outer(s, sp)
        if k % self.inner_div == 0:
            self.motors = self.inner(s)
        self._k = k + n_steps
        return self.motors
