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

from viper_sim.control.attitude import QUAT_ERROR_INDEX, QUAT_ERROR_SIGN, held_yaw, tilt_yaw_quaternion
from viper_sim.control.base import LoopController
from viper_sim.control.gains import PidGains
from viper_sim.control.mixer import Mixer
from viper_sim.control.types import Setpoint
from viper_sim.sim.airframe import GRAVITY, Airframe
from viper_sim.sim.state import DroneState

try:  # the clip ufunc itself: one call instead of np.clip's Python wrapper or maximum + minimum
    from numpy._core.umath import clip as _clip_ufunc
except ImportError:  # numpy < 2
    from numpy.core.umath import clip as _clip_ufunc

_RIDX, _RSGN = QUAT_ERROR_INDEX, QUAT_ERROR_SIGN
_RSGN2 = 2.0 * _RSGN          # 2 M: the factor of the rotation vector 2 vec(q_e), exact in binary


def _clamp(x: np.ndarray, lim: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """In-place clamp to (-lim, lim), both pre-shaped like x (np.clip's wrapper and
    broadcasting cost several times more on these tiny arrays)."""
    return _clip_ufunc(x, lim[0], lim[1], out=x)


class CascadedPID(LoopController):
    """Controller contract: viper_sim/control/base.py; ``divisors``: physics steps per (outer, inner) tick."""

    kind = "pid"

    def __init__(self, airframe: Airframe, gains: PidGains, n_drones: int, dt: float,
                 divisors: tuple[int, int]) -> None:
        super().__init__(n_drones, dt, divisors)
        self.airframe, self.gains = airframe, gains
        self.dt_outer, self.dt_inner = dt * self.outer_div, dt * self.inner_div
        self.mixer = Mixer(airframe)
        u = gains.units
        a = lambda x: np.asarray(x, dtype=float)  # noqa: E731
        tilt_to_rad = np.pi / 180 if u.tilt_unit == "deg" else 1.0
        ang = 180 / np.pi if u.angle_unit == "deg" else 1.0          # gain-file angle unit per rad
        torque_unit = a(u.torque_per_unit)
        P, V, A, R = gains.position, gains.velocity, gains.attitude, gains.rate
        di = self.dt_inner
        # everything below runs in SI (rad, N, N m): firmware units are folded into the gains once
        self.p_kp, self.p_ki, self.p_il, self.v_max = a(P.kp), a(P.ki), a(P.i_limit), a(P.vel_max)
        self.v_kp, self.v_ki, self.v_il = a(V.kp), a(V.ki), a(V.i_limit)
        # xy output -> tilt in rad; z output -> newtons
        self.v_kp_si = self.v_kp * np.array([tilt_to_rad, tilt_to_rad, u.thrust_per_unit])
        self.v_ki_si = self.v_ki * np.array([tilt_to_rad, tilt_to_rad, u.thrust_per_unit])
        self.tilt_max = np.deg2rad(float(V.tilt_limit_deg))
        # attitude: deg -> deg/s is unit-free for kp, ki, kd; only the integrator limit scales
        self.a_kpd = a(A.kp) + a(A.kd) / di          # kp e + kd (e - e_prev)/dt = kpd e - kdd e_prev
        self.a_ki, self.a_kdd, self.a_il = a(A.ki), a(A.kd) / di, a(A.i_limit) / ang
        # rate: per (deg/s) of error -> output units -> N m
        rk = ang * torque_unit
        self.r_kpd = (a(R.kp) + a(R.kd) / di) * rk
        self.r_ki, self.r_kdd, self.r_il = a(R.ki) * rk, a(R.kd) / di * rk, a(R.i_limit) / ang
        self.rate_max = a(R.rate_max) / ang if R.rate_max is not None else None
        self.weight = airframe.mass * GRAVITY
        # pre-shape every gain to (n, 3): numpy broadcasting a (3,) against (n, 3) is ~3x slower
        n = n_drones
        for name in ("p_kp", "p_ki", "v_kp_si", "v_ki_si"):
            setattr(self, name, np.tile(getattr(self, name), (n, 1)))
        lim = lambda v, k=3: (np.tile(-np.asarray(v, float)[:k], (n, 1)), np.tile(np.asarray(v, float)[:k], (n, 1)))  # noqa: E731
        self.p_il, self.v_il, self.v_max = lim(self.p_il), lim(self.v_il), lim(self.v_max)
        self.tilt_lim = lim([self.tilt_max] * 2, 2)
        self.rate_max = None if self.rate_max is None else lim(self.rate_max)
        self._build_inner_matrices()
        self.reset()

    def _build_inner_matrices(self) -> None:
        """The 500 Hz loop as two small matrix products over stacked per-drone buffers (one
        numpy call instead of five element-wise ones, which dominate at n = 1..8):

        attitude buffer (n, 9): [e slot 0 | sum of e | e slot 1] @ Ka -> body-rate setpoint;
        rate buffer (n, 10): [T | e_r slot 0 | sum of e_r | e_r slot 1] @ Kr -> motor thrusts
        (the mixer's inverse allocation folded in). The two error slots alternate between
        "this tick" and "previous tick" (no copy for the derivative), so Ka / Kr come in two
        versions, one per parity. Integrators hold the plain sum of errors: dt is folded
        into the integral gains and limits."""
        di, n = self.dt_inner, self.n
        inv_T = self.mixer._inv_T                                   # f = [T, tau] @ inv_T
        kpd, kdd, rkpd, rkdd = self.a_kpd, self.a_kdd, self.r_kpd, self.r_kdd
        a_ki, r_ki, a_il, r_il = self.a_ki, self.r_ki, self.a_il, self.r_il
        self._Ka, self._Kr, self._Ku = [], [], []
        for par in (0, 1):
            cur, prev = (slice(0, 3), slice(6, 9)) if par == 0 else (slice(6, 9), slice(0, 3))
            Ka = np.zeros((9, 3))
            Ka[cur] = np.diag(kpd)
            Ka[3:6] = np.diag(a_ki * di)
            Ka[prev] = -np.diag(kdd)
            tau = np.zeros((10, 3))                                 # rate buffer -> torques
            tau[1 + cur.start:1 + cur.stop] = np.diag(rkpd)
            tau[4:7] = np.diag(r_ki * di)
            tau[1 + prev.start:1 + prev.stop] = -np.diag(rkdd)
            Ku = np.zeros((10, 4))                                  # rate buffer -> [T, tau]
            Ku[0, 0] = 1.0
            Ku[:, 1:] = tau
            self._Ka.append(Ka)
            self._Ku.append(Ku)
            self._Kr.append(Ku @ inv_T)
        tile = lambda v: (np.tile(-v, (n, 1)), np.tile(v, (n, 1)))  # noqa: E731
        self._a_il_sum, self._r_il_sum = tile(a_il / di), tile(r_il / di)

    def reset(self) -> None:
        n = self.n
        z = lambda: np.zeros((n, 3))  # noqa: E731
        self.reset_loop()
        self.i_pos, self.i_vel = z(), z()
        self.q_d = np.tile([1.0, 0, 0, 0], (n, 1))
        self._M2 = self.q_d[:, _RIDX] * _RSGN2               # 2 (conj(q) (x) q_d) = M2 @ q
        # inner-loop buffers (see _build_inner_matrices); views are made once
        self._za, self._zr = np.zeros((n, 9)), np.zeros((n, 10))
        self._za_i, self._zr_i = self._za[:, 3:6], self._zr[:, 4:7]
        self._slots = [(self._za[:, 0:3], self._za[:, 6:9], self._zr[:, 1:4], self._zr[:, 7:10]),
                       (self._za[:, 6:9], self._za[:, 0:3], self._zr[:, 7:10], self._zr[:, 1:4])]
        self._par = 0
        self._qe = np.zeros((n, 4, 1))
        self._qe_w, self._qe_vec = self._qe[:, 0], self._qe[:, 1:, 0]
        self._sgn = np.zeros((n, 1))
        self._w_sp = np.zeros((n, 3))
        self._dir = np.zeros((n, 3))
        self._dir[:, 2] = GRAVITY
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
        d_norm = np.sqrt((d * d).sum(1))
        cos_tilt = GRAVITY / d_norm
        self.thrust = np.maximum(vert, 0.0) / np.maximum(cos_tilt, 0.5)
        yaw, self._yaw_hold = held_yaw(sp.yaw, self._yaw_hold, s.quaternion)
        self.q_d = tilt_yaw_quaternion(d, yaw, d_norm)
        self._M2 = self.q_d[:, _RIDX] * _RSGN2
        self._zr[:, 0] = self.thrust

    # -------------------------------------------------------------- 500 Hz
    def inner(self, s: DroneState) -> np.ndarray:
        par = self._par
        e, e_prev, e_r, e_r_prev = self._slots[par]
        # rotation vector to the setpoint, body frame, rad: 2 vec(q_e) sign(w_e)
        np.matmul(self._M2, s.quaternion[:, :, None], out=self._qe)
        np.copysign(1.0, self._qe_w, out=self._sgn)
        np.multiply(self._qe_vec, self._sgn, out=e)
        first = self._first_inner
        if first:                                            # no derivative kick on the first tick
            e_prev[...] = e
        self._za_i += e
        _clamp(self._za_i, self._a_il_sum)
        w_sp = np.matmul(self._za, self._Ka[par], out=self._w_sp)
        if self.rate_max is not None:
            _clamp(w_sp, self.rate_max)
        np.subtract(w_sp, s.body_rates, out=e_r)
        if first:
            e_r_prev[...] = e_r
            self._first_inner = False
        self._zr_i += e_r
        _clamp(self._zr_i, self._r_il_sum)
        self._par = 1 - par
        f = self._zr @ self._Kr[par]                         # motor thrusts, before saturation
        flat = f.ravel().tolist()                            # Python min/max beat numpy on 4n numbers
        if min(flat) >= 0.0 and max(flat) <= self.mixer.f_max:
            return f                                         # common case: nothing saturates
        return self.mixer.mix(self._zr @ self._Ku[par])
