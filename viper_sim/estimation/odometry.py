"""One drone's odometry pipeline: IMU ticks in, EKF estimate out, at the firmware's rates.

``DroneOdometry.tick`` is called at every IMU sample (every physics step in MuJoCo). It
integrates the gyro attitude when asked, averages the specific force, predicts the EKF
at ``predict_rate`` (100 Hz), and asks its callables for a flow sample (100 Hz) and a
range sample (40 Hz) only when one is due, so a rendered camera is only rendered then.

``SensorSuite`` bundles the noise settings of the three sensors with presets:
``full`` (the drift model: scale error, outliers, bias walk, quantisation), ``white``
(Gaussian white noise only: the case a consistent filter models exactly) and ``off``.
``run_kinematic`` flies a ``KinematicTruth`` through the whole sensor + EKF chain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from viper_sim.errors import ConfigError
from viper_sim.estimation.attitude_filter import ComplementaryAttitudeFilter
from viper_sim.estimation.ekf import AttitudeIntegrator, EkfConfig, FlowOdometryEkf
from viper_sim.estimation.flow_sensor import AnalyticFlowSensor, FlowNoise, FlowSample
from viper_sim.estimation.kinematic_truth import KinematicTruth
from viper_sim.estimation.sensor_modes import NOISE_PRESETS, SIGMA_MODES, AttitudeMode, FlowMode, PositionFix
from viper_sim.sim.imu import ImuNoise, ImuNoiseModel
from viper_sim.sim.rangefinder import RangeNoise, RangeNoiseModel, RangeSample
from viper_sim.sim.uwb import UwbNoise, UwbRanger, UwbSample
from viper_sim.typed_config import Checked, bounds

# low-pass time constant of the linear-acceleration estimate the attitude filter subtracts (s): long enough
# to smooth the flow's noise out of the velocity's differences, short next to a move's acceleration phase
ACCEL_TAU_S = 0.1
# beside a position fix, the flow's unmodelled drift (scale and heading errors) is fused as white noise this many
# times its 1-sigma size: the error is a bias, not white, and at 1x the filter stayed overconfident (the 34 m
# path of tests/test_uwb_fix.py, seeds 0-2: 16.3 / 0.6 / 2.3 % of samples beyond 3 sigma; at 3x 0.2 / 3.9 /
# 0.6 %; with the flow's weight near 0, none, but in flown missions the drones then flew away on the fixes'
# noisier velocity)
FLOW_DRIFT_WEIGHT = 3.0


@dataclass(frozen=True)
class SensorSuite(Checked):
    WHAT = "sensor suite"

    imu: ImuNoise = field(default_factory=ImuNoise)
    flow: FlowNoise = field(default_factory=FlowNoise)
    range: RangeNoise = field(default_factory=RangeNoise)
    flow_mode: FlowMode = "analytic"
    attitude: AttitudeMode = "true"
    position_fix: PositionFix = "none"  # uwb: distances to fixed anchors (sim/uwb.py) fused at uwb.rate_hz
    uwb: UwbNoise = field(default_factory=UwbNoise)
    predict_rate: float = field(default=100.0, metadata=bounds(0, lo_open=True))
    flow_rate: float = field(default=100.0, metadata=bounds(0, lo_open=True))

    @classmethod
    def preset(cls, name: str, **kw) -> "SensorSuite":
        if name == "full":
            return cls(**kw)
        if name == "white":
            return cls(imu=ImuNoise.white_only(), flow=FlowNoise.white_only(), range=RangeNoise(), **kw)
        if name == "off":
            kw.setdefault("uwb", UwbNoise(sigma_m=0.0))  # exact ranges
            return cls(imu=ImuNoise.off(), flow=FlowNoise.off(), range=RangeNoise.off(), **kw)
        raise ConfigError(f"noise preset must be one of {NOISE_PRESETS}, got {name!r}.")

    def ekf_config(self, sensor_offset: float = 0.0, **kw) -> EkfConfig:
        """EKF noise figures matched to this suite's IMU."""
        tilt_leak = 0.0
        if self.attitude in ("gyro", "complementary"):
            # a gyro bias tilts the estimated attitude at gyro_bias rad/s, which leaks gravity into the
            # horizontal: the filter sees a body x/y accelerometer bias drifting ~g x that fast. Only x/y: a
            # tilt leaks g (1 - cos tilt), nothing, into z. Given to z as well (as before 2026-12-18), the
            # allowance let the z bias state wander 50 times faster than the IMU's: a range step over a
            # wall top went into the bias, the altitude estimate ran off and the demo's drones flew into
            # walls (attitude_filter, "Found on the demo flights")
            tilt_leak = 9.81 * max(self.imu.gyro_bias_sigma, 1e-4)
        base = EkfConfig(accel_density=max(self.imu.accel_density, 1e-4),
                         accel_bias_walk=max(self.imu.accel_bias_walk, 1e-6),
                         tilt_leak_walk=tilt_leak,
                         accel_bias_sigma0=max(self.imu.accel_bias_sigma, 1e-3),
                         sensor_offset=sensor_offset)
        return replace(base, **kw)


def sensor_suite(sensors) -> SensorSuite:
    """The SensorSuite of a mission's ``sensors`` block (``noise``, ``flow``, ``attitude``, ``drift``, ``position_fix``
    and its ``uwb_*`` figures; drift off: no scale error, no biases); every mover that flies on the estimate
    (mujoco+flow, betaflight+flow) uses it."""
    # a block from before the position fix (or a stand-in without its fields) has none
    fix = getattr(sensors, "position_fix", "none")
    suite = SensorSuite.preset(sensors.noise, flow_mode=sensors.flow, attitude=sensors.attitude, position_fix=fix)
    if fix != "none":
        uwb = replace(suite.uwb, rate_hz=getattr(sensors, "uwb_rate_hz", UwbNoise.rate_hz),
                      ekf_sigma_m=getattr(sensors, "uwb_ekf_sigma_m", UwbNoise.ekf_sigma_m))
        if sensors.noise != "off":  # the "off" preset's ranges are exact
            uwb = replace(uwb, sigma_m=getattr(sensors, "uwb_sigma_m", UwbNoise.sigma_m))
        suite = replace(suite, uwb=uwb)
    if not sensors.drift:
        suite = replace(suite, flow=replace(suite.flow, scale_sigma=0.0, scale_error=0.0),
                        imu=replace(suite.imu, gyro_bias_walk=0.0, gyro_bias_sigma=0.0,
                                    accel_bias_walk=0.0, accel_bias_sigma=0.0))
    return suite


@dataclass
class OdometryLog:
    """Per prediction step (predict_rate): times, truth and estimate in the global frame."""

    t: list = field(default_factory=list)
    true_position: list = field(default_factory=list)
    est_position: list = field(default_factory=list)
    true_velocity: list = field(default_factory=list)
    est_velocity: list = field(default_factory=list)
    pos_var: list = field(default_factory=list)  # diagonal of P for position
    nees_pv: list = field(default_factory=list)  # NEES of (position, velocity), when logged

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.__dict__.items()}


class DroneOdometry:
    """Sensors-in, estimate-out for one drone; see the module docstring for the rates."""

    def __init__(self, takeoff: np.ndarray, rot0: np.ndarray, suite: SensorSuite, flow_sigma: float,
                 floor_z: float = 0.0, ekf_config: EkfConfig | None = None, keep_nis: bool = False):
        self.suite = suite
        self.ekf = FlowOdometryEkf(takeoff, floor_z, ekf_config or suite.ekf_config(), keep_nis=keep_nis)
        self.attitude = (AttitudeIntegrator(rot0) if suite.attitude == "gyro"
                         else ComplementaryAttitudeFilter(rot0) if suite.attitude == "complementary" else None)
        self.rot = np.asarray(rot0, float).copy()  # the attitude the filter uses
        gyro_sigma = suite.imu.gyro_density * math.sqrt(suite.flow_rate)
        self.flow_sigma = max(math.hypot(flow_sigma, gyro_sigma), 1e-3)
        self.gyro = np.zeros(3)
        self.t = 0.0
        self._acc_sum = np.zeros(3)
        self._acc_time = 0.0
        self._next = {"predict": 1.0 / suite.predict_rate, "flow": 1.0 / suite.flow_rate,
                      "range": 1.0 / suite.range.rate_hz, "uwb": 1.0 / suite.uwb.rate_hz}
        self.flow_samples = 0
        self.flow_invalid = 0
        self.flow_outliers = 0  # valid samples the drift model made outliers
        self.flow_outliers_rejected = 0  # ... of which the gate rejected
        self.last_flow: FlowSample | None = None
        self._v_prev = np.zeros(3)  # the EKF starts at rest
        self._accel_world = np.zeros(3)

    def _due(self, what: str, rate: float) -> bool:
        if self.t + 1e-9 >= self._next[what]:
            self._next[what] += 1.0 / rate
            return True
        return False

    def tick(self, dt: float, gyro: np.ndarray, accel: np.ndarray, rot_true: np.ndarray,
             read_flow: Callable[[np.ndarray, float], FlowSample],
             read_range: Callable[[], RangeSample], read_uwb: Callable[[], UwbSample] | None = None) -> bool:
        """One IMU sample after ``dt``; returns True when the EKF predicted on this tick. ``read_uwb`` is asked
        for a UWB reading when one is due, if the suite has ``position_fix: uwb`` (required then)."""
        self.t += dt
        self.gyro = gyro
        if self.attitude is not None:
            # the accelerometer less the linear acceleration the EKF's flow-corrected velocity shows: what is
            # left points up (attitude_filter: a quadrotor's accelerometer alone reads its thrust axis)
            self.rot = self.attitude.step(gyro, dt, accel - self.rot.T @ self._accel_world)
        else:
            self.rot = rot_true
        self._acc_sum += (self.rot @ accel) * dt  # world-frame, averaged over the interval
        self._acc_time += dt
        if not self._due("predict", self.suite.predict_rate):
            return False
        self.rot = self.rot.copy()  # kept by the filter's update below and by state()
        accel_mean = self.rot.T @ (self._acc_sum / self._acc_time)
        self.ekf.predict(accel_mean, self.rot, self._acc_time)
        self._acc_sum[:] = 0.0
        self._acc_time = 0.0
        if self._due("flow", self.suite.flow_rate):
            s = read_flow(self.gyro, 1.0 / self.suite.flow_rate)
            self.last_flow = s
            self.flow_samples += 1
            if not s.valid:
                self.flow_invalid += 1
            else:
                accepted = self.ekf.update_flow(s.flow, self.rot, self._flow_update_sigma(s.flow))
                if s.outlier:
                    self.flow_outliers += 1
                    self.flow_outliers_rejected += int(not accepted)
        if self._due("range", self.suite.range.rate_hz):
            r = read_range()
            if r.valid:
                self.ekf.update_range(r.distance, self.rot, max(r.sigma, 1e-3))
        if self.suite.position_fix == "uwb":
            # several readings may fall due in one prediction interval at a high ranging rate
            while self._due("uwb", self.suite.uwb.rate_hz):
                if read_uwb is None:
                    raise ConfigError("the sensor suite has position_fix 'uwb' but no UWB reading was given.")
                u = read_uwb()
                self.ekf.update_anchor_range(u.distance, u.anchor, u.sigma)
        # world-frame linear acceleration from the estimate's velocity, low-passed (ACCEL_TAU_S)
        v = self.ekf.velocity
        dt_p = 1.0 / self.suite.predict_rate
        self._accel_world += (dt_p / (ACCEL_TAU_S + dt_p)) * ((v - self._v_prev) / dt_p - self._accel_world)
        self._v_prev = v
        return True

    def drift_rate_sigma(self) -> float:
        """1-sigma relative error of the flow's velocity that the EKF has no state for (dimensionless): the
        per-flight scale error and, with an estimated attitude, the heading error (see ``horizontal_sigma``)."""
        return math.sqrt(self.suite.flow.scale_sigma ** 2 + self._heading_var())

    def _heading_var(self) -> float:
        """Variance (rad^2) of an estimated attitude's heading error after ``t``: the z gyro bias integrates, its
        switch-on sigma b times t plus its random walk w, b^2 t^2 + w^2 t^3 / 3; 0 with the true attitude."""
        if self.attitude is None:
            return 0.0
        imu, t = self.suite.imu, self.t
        return (imu.gyro_bias_sigma * t) ** 2 + imu.gyro_bias_walk ** 2 * t ** 3 / 3.0

    def _flow_update_sigma(self, flow: np.ndarray) -> float:
        """A flow sample's std in the update. Flow alone: its white noise (the drifts are added to the sigma
        afterwards, ``horizontal_sigma``). Beside a position fix the filter must carry them itself, or it trusts
        the flow's velocity, and so its fixed position, more than it should: FLOW_DRIFT_WEIGHT x drift_rate_sigma
        x |flow| is added as if it were white noise."""
        if self.suite.position_fix == "none":
            return self.flow_sigma
        return math.hypot(self.flow_sigma, FLOW_DRIFT_WEIGHT * self.drift_rate_sigma() * float(np.linalg.norm(flow)))

    def horizontal_sigma(self, mode: str = "ekf+drift") -> float:
        """1-sigma horizontal position uncertainty (m) along the worst axis, for ``sensing.sigma``.

        ``ekf``: the EKF's covariance alone. The EKF has no state for two drifts that move the
        estimate in proportion to the displacement D from take-off (both body-frame sensors rotated
        into the world by the same attitude): the flow's per-flight scale error s (the sensor model's
        ``FlowNoise.scale_sigma``, drawn once per flight) moves it by s D, ``ekf+scale`` adds that; an
        estimated attitude's heading error psi (no magnetometer: the z gyro bias integrates, its
        switch-on sigma b times t plus its random walk w, psi_sigma^2 = b^2 t^2 + w^2 t^3 / 3) turns it
        by psi D, ``ekf+drift`` adds both. Measured on the demo mission (seed 0, 40 steps, 120
        agent-steps, the complementary filter): the true error lay within 1 sigma at 12 / 27 / 47 % of
        agent-steps and beyond 3 sigma at 16.7 / 10.0 / 0.0 % for ekf / ekf+scale / ekf+drift (a 2D
        Gaussian with this sigma on its worst axis: at least 39 % and at most 1.1 %).
        """
        if mode not in SIGMA_MODES:
            raise ConfigError(f"sigma mode must be one of {SIGMA_MODES}, got {mode!r}.")
        var = float(np.linalg.eigvalsh(self.ekf.kf.P[:2, :2]).max())
        if mode == "ekf" or self.suite.position_fix != "none":
            # with a position fix the two drifts no longer grow with the distance from take-off: every fix
            # pulls the estimate back, so the filter's covariance is the whole sigma (measured, not argued:
            # the campaigns count the k-sigma bound's failures)
            return math.sqrt(max(var, 0.0))
        moved = float(np.linalg.norm(self.ekf.position[:2] - self.ekf.takeoff[:2]))
        var += (self.suite.flow.scale_sigma * moved) ** 2
        if mode == "ekf+drift":
            var += self._heading_var() * moved ** 2
        return math.sqrt(max(var, 0.0))


def run_kinematic(truth: KinematicTruth, suite: SensorSuite, seed: int, takeoff: np.ndarray | None = None,
                  floor_z: float = 0.0, texture_quality: float = 1.0, ekf_config: EkfConfig | None = None,
                  log_nees: bool = False, draw_initial_error: bool = False,
                  anchors: np.ndarray | None = None) -> tuple[DroneOdometry, OdometryLog]:
    """Fly a kinematic trajectory through IMU, analytic flow, range and the EKF (seeded); with
    ``suite.position_fix == "uwb"``, also UWB ranges to ``anchors`` ((n, 3) world metres).

    ``draw_initial_error``: start the filter off the truth by a draw from its own prior
    covariance, as a consistency (NEES) check requires.
    """
    rng = np.random.default_rng(seed)
    imu = ImuNoiseModel(suite.imu, rng)
    flow = AnalyticFlowSensor(noise=suite.flow, rng=rng)
    rng_range = RangeNoiseModel(suite.range, rng)
    takeoff = truth.position[0] if takeoff is None else np.asarray(takeoff, float)
    odo = DroneOdometry(takeoff, truth.rot[0], suite, flow.model.flow_sigma(1.0 / suite.flow_rate),
                        floor_z, ekf_config, keep_nis=log_nees)
    if draw_initial_error:
        odo.ekf.kf.x = rng.multivariate_normal(odo.ekf.kf.x, odo.ekf.kf.P)
    log = OdometryLog()
    k_now = 0

    def read_flow(gyro, dt):
        k = k_now
        rot = truth.rot[k]
        return flow.measure(rot.T @ truth.velocity[k], rot[2, 2], truth.position[k, 2] - floor_z,
                            truth.omega[k], gyro, dt, texture_quality)

    def read_range():
        rot = truth.rot[k_now]
        return rng_range.apply((truth.position[k_now, 2] - floor_z) / max(rot[2, 2], 1e-6))

    read_uwb = None
    if suite.position_fix == "uwb":
        if anchors is None:
            raise ConfigError("run_kinematic: the suite has position_fix 'uwb'; give the anchors.")
        ranger = UwbRanger(anchors, suite.uwb, np.random.default_rng([seed, 1]))

        def read_uwb():
            return ranger.read(truth.position[k_now])

    for k in range(1, len(truth)):
        k_now = k
        g, a = imu.sample(truth.omega[k], truth.specific_force[k], truth.dt)
        if odo.tick(truth.dt, g, a, truth.rot[k], read_flow, read_range, read_uwb):
            _log(log, odo, truth.t[k], truth.position[k], truth.velocity[k], log_nees)
    return odo, log


def _log(log: OdometryLog, odo: DroneOdometry, t: float, p_true: np.ndarray, v_true: np.ndarray,
         nees: bool) -> None:
    ekf = odo.ekf
    log.t.append(t)
    log.true_position.append(np.array(p_true, float))
    log.est_position.append(ekf.position)
    log.true_velocity.append(np.array(v_true, float))
    log.est_velocity.append(ekf.velocity)
    log.pos_var.append(np.diag(ekf.kf.P)[:3].copy())
    if nees:
        e = np.concatenate([ekf.position - p_true, ekf.velocity - v_true])
        log.nees_pv.append(float(e @ np.linalg.solve(ekf.kf.P[:6, :6], e)))


def drift_report(log: OdometryLog) -> dict:
    """Final and RMS error, distance flown and final error as a percentage of it."""
    a = log.arrays()
    true = np.asarray(a["true_position"], float).reshape(-1, 3)  # an empty log has no rows, not a 1-D array
    err = np.asarray(a["est_position"], float).reshape(-1, 3) - true
    err_h = np.linalg.norm(err[:, :2], axis=1)
    steps = np.diff(true, axis=0)
    dist = float(np.linalg.norm(steps, axis=1).sum()) if len(steps) else 0.0
    dist_h = float(np.linalg.norm(steps[:, :2], axis=1).sum()) if len(steps) else 0.0
    final_h = float(err_h[-1]) if len(err_h) else float("nan")
    return {
        "duration_s": float(a["t"][-1] - a["t"][0]) if len(a["t"]) else 0.0,
        "distance_flown_m": dist,
        "horizontal_distance_m": dist_h,
        "final_error_m": float(np.linalg.norm(err[-1])) if len(err) else float("nan"),
        "final_horizontal_error_m": final_h,
        "rms_horizontal_error_m": float(np.sqrt(np.mean(err_h ** 2))) if len(err_h) else float("nan"),
        "max_horizontal_error_m": float(err_h.max()) if len(err_h) else float("nan"),
        "final_height_error_m": float(err[-1, 2]) if len(err) else float("nan"),
        "rms_height_error_m": float(np.sqrt(np.mean(err[:, 2] ** 2))) if len(err) else float("nan"),
        "error_pct_of_distance": 100.0 * final_h / dist_h if dist_h > 0 else float("nan"),
    }
