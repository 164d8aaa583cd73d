"""Flow/range/IMU odometry on filterpy's ``ExtendedKalmanFilter``.

State (9): position p and velocity v in the drone's *odometry frame* (ENU axes, origin at
its take-off point, as the paper's drones did), and the accelerometer bias b (body frame).
The global estimate is p + take-off position.

- Prediction (100 Hz, like the firmware) from the mean specific force f over the interval:
  a = R (f - b) + g. The model is linear in the state for a given attitude R, so filterpy's
  F/B/Q prediction is exact; only the measurements are non-linear.
- Attitude R is an input, not a state: the caller passes the true attitude, the
  gyro-integrated one (``AttitudeIntegrator``) or the complementary filter's
  (``attitude_filter.ComplementaryAttitudeFilter``). The paper's drones got attitude from the
  Crazyflie's onboard estimator, which is accurate in roll/pitch; the drift this module
  studies is the position drift of flow odometry.
- Flow update: derotated flow = R22 (R^T v)_xy / z_s with z_s the sensor's height above
  the floor. Range update: d = z_s / R22. Anchor range update (a UWB position fix, ``sim/uwb.py``):
  d = |p + take-off - anchor|, H = ((p - a) / d, 0, 0), the Crazyflie Kalman estimator's TWR model.
  All pass a chi-square gate on the innovation (Mahalanobis distance with S = H P H^T + R);
  rejected samples are counted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy.stats import chi2

from viper_sim.typed_config import Checked, bounds

GRAVITY = np.array([0.0, 0.0, -9.81])


@dataclass(frozen=True)
class EkfConfig(Checked):
    WHAT = "EKF"

    accel_density: float = field(default=1.72e-3, metadata=bounds(0))  # m/s^2/sqrt(Hz), accel white noise
    accel_extra: float = field(default=0.02, metadata=bounds(0))  # m/s^2 per prediction, unmodelled dynamics
    accel_bias_walk: float = field(default=2.0e-4, metadata=bounds(0))  # m/s^3/sqrt(Hz)
    # extra bias walk on the body x and y axes only (m/s^3/sqrt(Hz)): an estimated attitude's tilt error
    # leaks g x tilt into the horizontal, and only g x tilt^2 / 2 into z (odometry.SensorSuite.ekf_config)
    tilt_leak_walk: float = field(default=0.0, metadata=bounds(0))
    accel_bias_sigma0: float = field(default=0.02, metadata=bounds(0))  # m/s^2, initial bias std
    pos_sigma0: float = field(default=0.005, metadata=bounds(0))  # m, take-off position is the origin: known well
    vel_sigma0: float = field(default=0.01, metadata=bounds(0))  # m/s, starts at rest
    # chi-square gate: samples beyond this quantile are rejected
    gate_prob: float = field(default=0.999, metadata=bounds(0.5, 1, lo_open=True, hi_open=True))
    # more than half of this many last anchor ranges (two rounds of the usual eight anchors) refused and the
    # estimate is taken to be lost: its position covariance is widened so the fixes pull it back
    uwb_reacquire: int = field(default=16, metadata=bounds(1, 10000))
    min_height: float = 0.05  # m, floor on z_s in the flow model (avoids dividing by ~0)
    sensor_offset: float = 0.0  # m, flow and range sensors below the IMU along body -z


@dataclass
class GateStats:
    flow_accepted: int = 0
    flow_rejected: int = 0
    range_accepted: int = 0
    range_rejected: int = 0
    uwb_accepted: int = 0
    uwb_rejected: int = 0
    uwb_reacquired: int = 0  # times most recent fixes were refused and the covariance was widened (EkfConfig)
    nis_flow: list[float] = field(default_factory=list)  # accepted normalised innovations squared


class FlowOdometryEkf:
    """One drone's odometry filter. ``takeoff`` is the global take-off position (m)."""

    def __init__(self, takeoff: np.ndarray, floor_z: float = 0.0, config: EkfConfig | None = None,
                 keep_nis: bool = False):
        self.cfg = config or EkfConfig()
        self.takeoff = np.asarray(takeoff, float).copy()
        self.h0 = float(self.takeoff[2] - floor_z)  # IMU height above the floor at take-off
        kf = ExtendedKalmanFilter(dim_x=9, dim_z=2)
        kf.x = np.zeros(9)
        c = self.cfg
        kf.P = np.diag([c.pos_sigma0 ** 2] * 3 + [c.vel_sigma0 ** 2] * 3 + [c.accel_bias_sigma0 ** 2] * 3)
        self.kf = kf
        self.stats = GateStats()
        self.keep_nis = keep_nis
        self._dt = -1.0
        self._uwb_recent = 0  # bit k: the k-th last anchor range was refused (EkfConfig.uwb_reacquire of them)
        self._gate = {d: float(chi2.ppf(c.gate_prob, d)) for d in (1, 2)}

    # -- state access -------------------------------------------------------------------
    @property
    def position_local(self) -> np.ndarray:
        return self.kf.x[:3].copy()

    @property
    def position(self) -> np.ndarray:
        """Global position estimate: odometry position plus take-off point."""
        return self.kf.x[:3] + self.takeoff

    @property
    def velocity(self) -> np.ndarray:
        return self.kf.x[3:6].copy()

    @property
    def accel_bias(self) -> np.ndarray:
        return self.kf.x[6:9].copy()

    @property
    def covariance(self) -> np.ndarray:
        return self.kf.P.copy()

    def sensor_height(self, x: np.ndarray, r22: float) -> float:
        return float(x[2] + self.h0 - self.cfg.sensor_offset * r22)

    # -- prediction ---------------------------------------------------------------------
    def predict(self, accel_body: np.ndarray, rot: np.ndarray, dt: float) -> None:
        """``accel_body``: mean specific force over dt (m/s^2); ``rot``: world-from-body."""
        kf = self.kf
        if dt != self._dt:
            self._set_dt(dt)
        f = self._F
        f[0:3, 6:9] = (-0.5 * dt * dt) * rot
        f[3:6, 6:9] = -dt * rot
        kf.F = f
        kf.predict(rot @ accel_body + GRAVITY)

    def _set_dt(self, dt: float) -> None:
        """F (rotation blocks filled per step), B and Q for a prediction interval dt."""
        c, kf = self.cfg, self.kf
        eye = np.eye(3)
        self._dt = dt
        self._F = np.eye(9)
        self._F[0:3, 3:6] = dt * eye
        kf.B = np.vstack([0.5 * dt * dt * eye, dt * eye, np.zeros((3, 3))])
        # white accelerometer noise on the mean over dt has std density / sqrt(dt)
        var_a = c.accel_density ** 2 / dt + c.accel_extra ** 2
        g0, g1 = 0.5 * dt * dt, dt
        q = np.zeros((9, 9))
        q[:3, :3] = g0 * g0 * var_a * eye
        q[:3, 3:6] = q[3:6, :3] = g0 * g1 * var_a * eye
        q[3:6, 3:6] = g1 * g1 * var_a * eye
        q[6:, 6:] = c.accel_bias_walk ** 2 * dt * eye
        q[6, 6] += c.tilt_leak_walk ** 2 * dt
        q[7, 7] += c.tilt_leak_walk ** 2 * dt
        kf.Q = q

    # -- updates ------------------------------------------------------------------------
    def _gated_update(self, z, hjac, hx, r, dof: int) -> tuple[bool, float]:
        """filterpy's update, undone when the innovation fails the chi-square gate.

        The gate uses the innovation ``y`` and its inverse covariance ``SI`` that filterpy
        computed for this very update, so nothing is evaluated twice."""
        kf = self.kf
        x0, p0 = kf.x.copy(), kf.P.copy()
        kf.update(z, hjac, hx, R=r)
        y = kf.y
        d2 = float(y @ kf.SI @ y)
        if not math.isfinite(d2) or d2 > self._gate[dof]:
            kf.x, kf.P = x0, p0
            kf.x_post, kf.P_post = x0.copy(), p0.copy()
            return False, d2
        return True, d2

    def update_flow(self, flow: np.ndarray, rot: np.ndarray, sigma: float) -> bool:
        """Fuse one derotated flow sample (rad/s, body x/y); False if the gate rejected it."""
        r22 = float(rot[2, 2])
        rt = rot.T

        def hx(x):
            zs = max(self.sensor_height(x, r22), self.cfg.min_height)
            return r22 * (rt @ x[3:6])[:2] / zs

        def hjac(x):
            zs = max(self.sensor_height(x, r22), self.cfg.min_height)
            vb = (rt @ x[3:6])[:2]
            h = np.zeros((2, 9))
            h[:, 3:6] = r22 / zs * rt[:2, :]
            h[:, 2] = -r22 * vb / zs ** 2
            return h

        ok, d2 = self._gated_update(np.asarray(flow, float), hjac, hx, np.eye(2) * sigma ** 2, 2)
        if ok:
            self.stats.flow_accepted += 1
            if self.keep_nis:
                self.stats.nis_flow.append(d2)
        else:
            self.stats.flow_rejected += 1
        return ok

    def update_range(self, distance: float, rot: np.ndarray, sigma: float) -> bool:
        """Fuse one rangefinder distance (m, along body -z); False if the gate rejected it."""
        r22 = max(float(rot[2, 2]), 0.2)

        def hx(x):
            return np.array([self.sensor_height(x, r22) / r22])

        def hjac(x):
            h = np.zeros((1, 9))
            h[0, 2] = 1.0 / r22
            return h

        ok, _ = self._gated_update(np.array([distance], float), hjac, hx, np.array([[sigma ** 2]]), 1)
        if ok:
            self.stats.range_accepted += 1
        else:
            self.stats.range_rejected += 1
        return ok


    def update_anchor_range(self, distance: float, anchor: np.ndarray, sigma: float) -> bool:
        """Fuse one distance (m) to a fixed anchor (global metres); False if the gate rejected it.

        A non-finite distance (a radio that reports "no range" as NaN) is refused outright: it says nothing
        about the estimate, so it neither counts toward the reacquire rule nor reaches the filter."""
        if not math.isfinite(distance):
            self.stats.uwb_rejected += 1
            return False
        anchor = np.asarray(anchor, float)

        def hx(x):
            return np.array([np.linalg.norm(x[:3] + self.takeoff - anchor)])

        def hjac(x):
            diff = x[:3] + self.takeoff - anchor
            h = np.zeros((1, 9))
            h[0, :3] = diff / max(float(np.linalg.norm(diff)), 1e-6)  # at the anchor itself: no direction
            return h

        z, r = np.array([distance], float), np.array([[sigma ** 2]])
        ok, d2 = self._gated_update(z, hjac, hx, r, 1)
        self._uwb_recent = (self._uwb_recent << 1 | (not ok)) & ((1 << self.cfg.uwb_reacquire) - 1)
        if not ok and self._uwb_recent.bit_count() > self.cfg.uwb_reacquire // 2:
            # most recent fixes refused: the estimate, not the ranges, is wrong (the gate would go on refusing
            # the fixes from the anchors it is off towards while the IMU alone carries it away; those across
            # still pass). Widen the position covariance to the innovation's size and take this fix: the next
            # ones then pull the estimate back.
            innov = float(np.sqrt(d2 * float(self.kf.S[0, 0]))) if math.isfinite(d2) else 1.0
            self.kf.P[:3, :3] += np.eye(3) * innov ** 2
            self.kf.update(z, hjac, hx, R=r)
            self.stats.uwb_reacquired += 1
            self._uwb_recent, ok = 0, True
        if ok:
            self.stats.uwb_accepted += 1
        else:
            self.stats.uwb_rejected += 1
        return ok


def _expm_so3(w: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(w))
    kx = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if th < 1e-9:
        return np.eye(3) + kx
    return np.eye(3) + math.sin(th) / th * kx + (1 - math.cos(th)) / th ** 2 * kx @ kx


class AttitudeIntegrator:
    """World-from-body attitude integrated from the (biased, noisy) gyro: the 'gyro' mode."""

    def __init__(self, rot0: np.ndarray):
        self.rot = np.asarray(rot0, float).copy()

    def step(self, gyro: np.ndarray, dt: float, accel: np.ndarray | None = None) -> np.ndarray:
        """``accel`` is ignored (the gyro alone); it is the complementary filter's other input."""
        self.rot = self.rot @ _expm_so3(np.asarray(gyro, float) * dt)
        # re-orthonormalise so rounding never accumulates into a non-rotation
        u, _, vt = np.linalg.svd(self.rot)
        self.rot = u @ vt
        return self.rot
