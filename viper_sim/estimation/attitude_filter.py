"""Attitude from gyro and accelerometer: the Crazyflie firmware's complementary (Mahony) filter.

The Crazyflie's complementary estimator (``src/modules/src/estimator/estimator_complementary.c``
calling ``sensfusion6.c``, ``MAHONY_QUATERNION_IMU``) integrates the gyro and pulls the
estimated "up" direction towards the measured specific force, which points up whenever
the drone is not accelerating:

    v = R^T e_z                  estimated up, body frame (third row of R)
    e = (a / |a|) x v            tilt error: measured cross estimated
    i <- i + Ki e dt             integral feedback (a slow gyro-bias estimate)
    w = gyro + Kp e + i          corrected rate
    R <- R exp([w dt]x)

Gains from the firmware: ``TWO_KP_DEF = 2 * 0.4`` and ``TWO_KI_DEF = 2 * 0.001`` act on
half the error (``halfex``), so Kp = 0.4 rad/s per rad of tilt (time constant 2.5 s)
and Ki = 0.001 /s^2. The firmware runs it at 250 Hz; here it runs at every IMU sample
with the same continuous-time gains. No magnetometer: yaw is the integrated gyro and
drifts with the z gyro bias, as on the Crazyflie.

A quadrotor's accelerometer reads its thrust axis, not gravity: while the drone tilts to
accelerate, "up" measured is body z, and the filter alone leans towards level (the third
term below; 0.04 rad on a 1 m/s square, and on the demo flights 3-4 times the position
error of the true attitude). ``odometry.DroneOdometry`` therefore hands the filter the
accelerometer less the linear acceleration the EKF's flow-corrected velocity shows
(low-passed, ``ACCEL_TAU_S``), as ArduPilot's DCM does with GPS velocity (Premerlani and
Bizard, "Direction Cosine Matrix IMU: Theory", 2009); what is left is the lag of that
estimate (0.011 rad on the same square). The firmware's complementary estimator has no
such term; with the flow deck the Crazyflie runs its Kalman estimator instead, whose
attitude error states the flow corrects.

Found on the demo flights (issue 25, 2026-12-18): with this filter the demo mission's
drones hit a wall in 10 of 10 seeds. Not a loop through the filter: on seed 0 the tilt
error stayed under 0.09 rad up to the crash (the EKF's acceleration fed back into the
filter can only lower its gain, by the share of a tilt leak the flow lets into the EKF's
velocity), and the gains are the firmware's. The yaw error grew
exactly as the z gyro bias (-3.5e-3 rad/s measured against a drawn -3.49e-3: no
magnetometer, yaw is unobservable from gyro, accelerometer, flow and range alike, as on a
Crazyflie 2.1), so the estimate turned about the take-off point and the drones drifted
over the mock-up walls; that much is physics. The crash came next: the EKF's allowance
for the filter's tilt leak (``SensorSuite.ekf_config``, g x the gyro bias sigma as an
accelerometer-bias walk) was given to all three body axes, the z bias state among them,
50 times the IMU's own walk. Hovering over a wall top, the range reads 0.1 m short; the
gate first rejects it, then the z bias absorbs the step and the altitude estimate runs
off (0.5 m on seed 0, true height 0.1-1.0 m, then into a wall). A tilt leaks g x tilt
into the horizontal and g (1 - cos tilt) into z, so the allowance now goes to body x and
y only (``EkfConfig.tilt_leak_walk``): over a 0.1 m wall top in hover the altitude error
is 0.017-0.024 m with the filter, 0.019-0.027 m with the true attitude (3 seeds), and
0.11-0.37 m with the old allowance (tests/test_attitude_filter.py). The yaw drift stays:
a 1e-3 rad/s bias (1 sigma, sim/imu.py) turns the estimate by about 0.1 rad per 100 s of
flight, an error of that fraction of the distance from take-off, on top of the flow's
scale error.

Error budget (small angles; :func:`tilt_error_bound`), per tilt axis:

- a gyro bias b is held off by a standing error b / Kp (the integral term, with its
  time constant Kp / Ki = 400 s, removes it only over minutes);
- an accelerometer bias b_a (horizontal, body frame) tilts the measured "up" by b_a / g,
  and the filter follows it;
- gyro white noise of density n gives a first-order error of std n / sqrt(2 Kp);
- while the drone accelerates horizontally at |a_h|, the accelerometer's "up" leans by
  about |a_h| / g, and the estimate follows at rate Kp: a move of duration T adds at most
  Kp T |a_h| / g (the deceleration then takes it back).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

import mujoco
import numpy as np

from viper_sim.errors import ConfigError
from viper_sim.typed_config import Checked, bounds

G = 9.81


@dataclass(frozen=True)
class ComplementaryGains(Checked):
    WHAT: ClassVar[str] = "complementary filter gain"

    kp: float = field(default=0.4, metadata=bounds(0, 1e3))  # rad/s per rad of tilt (sensfusion6.c TWO_KP_DEF / 2)
    ki: float = field(default=0.001, metadata=bounds(0, 1e3))  # 1/s^2 (sensfusion6.c TWO_KI_DEF / 2)


class ComplementaryAttitudeFilter:
    """World-from-body attitude from the noisy gyro and accelerometer (the ``complementary`` mode)."""

    def __init__(self, rot0: np.ndarray, gains: ComplementaryGains | None = None):
        self.gains = gains or ComplementaryGains()  # checked when built (typed_config bounds)
        q = np.empty(4)
        _mat_to_quat(np.asarray(rot0, float), q)
        self.q = [float(x) for x in q]  # w, x, y, z as Python floats: cheaper than arrays per sample
        self.integral = [0.0, 0.0, 0.0]
        self.rot = self._matrix()

    def step(self, gyro: np.ndarray, dt: float, accel: np.ndarray | None = None) -> np.ndarray:
        """One IMU sample: gyro rad/s and specific force m/s^2, both body frame; returns R."""
        gx, gy, gz = float(gyro[0]), float(gyro[1]), float(gyro[2])
        w, x, y, z = self.q
        if accel is not None:
            ax, ay, az = float(accel[0]), float(accel[1]), float(accel[2])
            norm = math.sqrt(ax * ax + ay * ay + az * az)
            if norm > 1e-3:  # free fall reads zero: no "up" to correct towards (the firmware's check)
                ax, ay, az = ax / norm, ay / norm, az / norm
                vx, vy, vz = 2.0 * (x * z - w * y), 2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)
                ex, ey, ez = ay * vz - az * vy, az * vx - ax * vz, ax * vy - ay * vx
                kp, ki = self.gains.kp, self.gains.ki
                if ki > 0.0:
                    i = self.integral
                    i[0] += ki * ex * dt
                    i[1] += ki * ey * dt
                    i[2] += ki * ez * dt
                    gx, gy, gz = gx + i[0], gy + i[1], gz + i[2]
                gx, gy, gz = gx + kp * ex, gy + kp * ey, gz + kp * ez
        # q <- q (x) exp(w dt / 2): exact for a constant rate over the sample
        angle = math.sqrt(gx * gx + gy * gy + gz * gz) * dt
        if angle > 1e-12:
            s = math.sin(0.5 * angle) / (angle / dt)
            c = math.cos(0.5 * angle)
            dx, dy, dz = gx * s, gy * s, gz * s
        else:
            c, dx, dy, dz = 1.0, 0.5 * gx * dt, 0.5 * gy * dt, 0.5 * gz * dt
        w, x, y, z = (w * c - x * dx - y * dy - z * dz, w * dx + x * c + y * dz - z * dy,
                      w * dy - x * dz + y * c + z * dx, w * dz + x * dy - y * dx + z * c)
        n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)  # rounding never drifts off the unit sphere
        self.q = [w * n, x * n, y * n, z * n]
        self.rot = self._matrix()
        return self.rot

    def _matrix(self) -> np.ndarray:
        w, x, y, z = self.q
        return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                         [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                         [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])

    @property
    def quaternion(self) -> np.ndarray:
        """(w, x, y, z), body to world."""
        return np.array(self.q)


def _mat_to_quat(rot: np.ndarray, out: np.ndarray) -> None:
    mujoco.mju_mat2Quat(out, np.ascontiguousarray(rot, dtype=float).ravel())


def tilt_error(rot_est: np.ndarray, rot_true: np.ndarray) -> float:
    """Angle (rad) between the estimated and the true body z axes: roll/pitch error, yaw ignored."""
    c = float(np.dot(rot_est[:, 2], rot_true[:, 2]))
    return math.acos(max(-1.0, min(1.0, c)))


def yaw_error(rot_est: np.ndarray, rot_true: np.ndarray) -> float:
    """Heading error (rad, wrapped to [-pi, pi]) of the body x axes projected on the ground."""
    a = math.atan2(rot_est[1, 0], rot_est[0, 0]) - math.atan2(rot_true[1, 0], rot_true[0, 0])
    return (a + math.pi) % (2 * math.pi) - math.pi


def tilt_error_bound(gyro_bias: float, gyro_density: float, gains: ComplementaryGains | None = None,
                     accel_bias: float = 0.0, horizontal_accel: float = 0.0, accel_duration_s: float = 0.0,
                     sigmas: float = 4.0) -> float:
    """Upper bound (rad) on the steady tilt error, from the module docstring's four terms.

    ``gyro_bias``: the largest bias per axis (rad/s), e.g. 3 sigma of the switch-on bias;
    ``gyro_density``: white noise (rad/s/sqrt(Hz)); ``accel_bias``: the largest horizontal
    accelerometer bias per axis (m/s^2); ``horizontal_accel`` (m/s^2) held for
    ``accel_duration_s`` adds the lean of the measured "up" direction. Bias and noise act
    on two tilt axes, so the norm of the two axes' errors is bounded by sqrt(2) x each.
    """
    g = gains or ComplementaryGains()
    if g.kp <= 0:
        raise ConfigError("a tilt error bound needs kp > 0 (without it the tilt drifts like the gyro alone).")
    per_axis = gyro_bias / g.kp + accel_bias / G + sigmas * gyro_density / math.sqrt(2.0 * g.kp)
    lean = min(g.kp * accel_duration_s, 1.0) * horizontal_accel / G
    return math.sqrt(2.0) * per_axis + lean
