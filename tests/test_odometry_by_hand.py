"""DroneOdometry, SensorSuite and the drift report by hand (estimation/odometry.py).

The EKF itself is pinned in test_ekf_by_hand.py; here a recording stand-in takes its place where the question
is what the odometry hands it (the firmware's rates, the averaged specific force and its interval, which samples
are fused, with which sigma) and the real filter where the question is what comes back (horizontal_sigma's
three modes, worked out from a covariance set by hand).
"""

from __future__ import annotations

import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from viper_sim.errors import ConfigError
from viper_sim.estimation.attitude_filter import ComplementaryAttitudeFilter
from viper_sim.estimation.ekf import AttitudeIntegrator, EkfConfig
from viper_sim.estimation.flow_sensor import FlowNoise, FlowSample
from viper_sim.estimation.odometry import (
    DroneOdometry,
    OdometryLog,
    SensorSuite,
    drift_report,
    run_kinematic,
    sensor_suite,
)
from viper_sim.sim.imu import ImuNoise
from viper_sim.sim.rangefinder import RangeNoise, RangeSample

G = 9.81


class RecordingEkf:
    """Records what the odometry asks of its filter; answers accept / reject as told."""

    def __init__(self, accept_flow=True, accept_range=True):
        self.predicts, self.flows, self.ranges = [], [], []
        self.accept_flow, self.accept_range = accept_flow, accept_range
        self.velocity = np.zeros(3)

    def predict(self, accel, rot, dt):
        self.predicts.append((np.array(accel, float), np.array(rot, float), float(dt)))
        self.velocity = self.velocity + self.accel_world * dt  # the filter's velocity, as told

    accel_world = np.zeros(3)

    def update_flow(self, flow, rot, sigma):
        self.flows.append((np.array(flow, float), float(sigma)))
        return self.accept_flow

    def update_range(self, d, rot, sigma):
        self.ranges.append((float(d), float(sigma)))
        return self.accept_range


def _suite(**kw):
    """The noise-off suite with some fields replaced."""
    return replace(SensorSuite.preset("off"), **kw)


def _odo(suite=None, flow_sigma=0.1, **kw):
    suite = suite or SensorSuite.preset("off")
    odo = DroneOdometry(np.array([1.0, 2.0, 0.5]), np.eye(3), suite, flow_sigma, **kw)
    return odo


def _flow(valid=True, outlier=False, flow=(0.1, -0.2)):
    return FlowSample(raw=np.array(flow), flow=np.array(flow), valid=valid, quality=1.0, dt=0.01, outlier=outlier)


def _fly(odo, n, dt=0.002, accel=(0.0, 0.0, G), gyro=(0.0, 0.0, 0.0), rot=None, flow=None, rng=None):
    calls = {"flow": [], "range": 0}

    def read_flow(g, dt_flow):
        calls["flow"].append(dt_flow)
        return flow() if callable(flow) else _flow()

    def read_range():
        calls["range"] += 1
        return rng() if callable(rng) else RangeSample(0.5, True, 0.002)

    predicted = 0
    for k in range(n):
        r = np.eye(3) if rot is None else rot(k)
        predicted += odo.tick(dt, np.array(gyro, float), np.array(accel, float), r, read_flow, read_range)
    return predicted, calls


# ---------------------------------------------------------------- SensorSuite presets and the EKF's figures
def test_presets_full_white_off():
    assert SensorSuite.preset("full") == SensorSuite()
    w = SensorSuite.preset("white")
    assert w.imu == ImuNoise.white_only() and w.flow == FlowNoise.white_only() and w.range == RangeNoise()
    off = SensorSuite.preset("off")
    assert off.imu == ImuNoise.off() and off.flow == FlowNoise.off() and off.range == RangeNoise.off()
    assert SensorSuite.preset("white", attitude="gyro", flow_rate=50.0).flow_rate == 50.0
    with pytest.raises(ConfigError, match="noise preset must be one of"):
        SensorSuite.preset("loud")


def test_suite_defaults_are_the_firmware_rates():
    s = SensorSuite()
    assert (s.predict_rate, s.flow_rate, s.range.rate_hz, s.flow_mode, s.attitude) == (
        100.0, 100.0, 40.0, "analytic", "true")
    with pytest.raises(ConfigError, match="predict_rate"):
        SensorSuite(predict_rate=0.0)
    with pytest.raises(ConfigError, match="attitude"):
        SensorSuite(attitude="magnetometer")


def test_ekf_config_matches_the_imu_and_floors_zero_figures():
    imu = ImuNoise(gyro_density=1e-4, gyro_bias_walk=1e-5, gyro_bias_sigma=2e-3, accel_density=3e-3,
                   accel_bias_walk=5e-4, accel_bias_sigma=0.05)
    c = SensorSuite(imu=imu).ekf_config(sensor_offset=0.013)
    assert (c.accel_density, c.accel_bias_walk, c.accel_bias_sigma0, c.sensor_offset) == (3e-3, 5e-4, 0.05, 0.013)
    assert c.tilt_leak_walk == 0.0  # the true attitude: no tilt leak
    assert c.accel_extra == EkfConfig().accel_extra
    for att in ("gyro", "complementary"):
        c = SensorSuite(imu=imu, attitude=att).ekf_config()
        assert c.tilt_leak_walk == pytest.approx(G * 2e-3)  # g x the gyro bias sigma
    # zero noise figures are floored so the filter's covariance stays positive definite
    c = SensorSuite(imu=ImuNoise.off(), attitude="gyro").ekf_config()
    assert (c.accel_density, c.accel_bias_walk, c.accel_bias_sigma0) == (1e-4, 1e-6, 1e-3)
    assert c.tilt_leak_walk == pytest.approx(G * 1e-4)
    assert SensorSuite().ekf_config(accel_extra=0.0, gate_prob=0.99).gate_prob == 0.99


def test_sensor_suite_of_a_mission_sensors_block():
    on = sensor_suite(SimpleNamespace(noise="full", flow="rendered", attitude="complementary", drift=True))
    assert on.flow_mode == "rendered" and on.attitude == "complementary"
    assert on.flow == FlowNoise() and on.imu == ImuNoise()
    off = sensor_suite(SimpleNamespace(noise="full", flow="analytic", attitude="gyro", drift=False))
    assert off.flow.scale_sigma == 0.0 and off.flow.scale_error == 0.0
    assert off.imu.gyro_bias_walk == 0.0 and off.imu.gyro_bias_sigma == 0.0
    assert off.imu.accel_bias_walk == 0.0 and off.imu.accel_bias_sigma == 0.0
    # the white noise and everything else stay
    assert off.imu.gyro_density == ImuNoise().gyro_density and off.imu.accel_density == ImuNoise().accel_density
    assert off.flow.noise_counts == FlowNoise().noise_counts and off.flow.outlier_prob == FlowNoise().outlier_prob
    quiet = sensor_suite(SimpleNamespace(noise="off", flow="analytic", attitude="true", drift=True))
    assert quiet.imu == ImuNoise.off()


# ---------------------------------------------------------------- rates: predict 100 Hz, flow 100 Hz, range 40 Hz
def test_one_second_of_500_hz_imu_gives_100_predictions_100_flow_and_40_range_samples():
    odo = _odo()
    odo.ekf = RecordingEkf()
    predicted, calls = _fly(odo, 500)
    assert predicted == 100 and len(odo.ekf.predicts) == 100
    assert len(calls["flow"]) == 100 and odo.flow_samples == 100
    assert calls["range"] == 40 and len(odo.ekf.ranges) == 40
    assert all(dt == pytest.approx(0.01) for dt in calls["flow"])  # each flow sample spans 1 / flow_rate
    assert all(dt == pytest.approx(0.01) for _, _, dt in odo.ekf.predicts)  # five 2 ms samples each
    assert odo.t == pytest.approx(1.0)


def test_the_first_prediction_comes_on_the_fifth_sample():
    odo = _odo()
    odo.ekf = RecordingEkf()
    got = [_fly(odo, 1)[0] for _ in range(10)]
    assert got == [0, 0, 0, 0, 1, 0, 0, 0, 0, 1]


def test_slower_flow_and_prediction_rates():
    suite = SensorSuite.preset("off", flow_rate=50.0, predict_rate=50.0)
    odo = _odo(suite)
    odo.ekf = RecordingEkf()
    predicted, calls = _fly(odo, 500)
    assert predicted == 50 and len(calls["flow"]) == 50 and calls["range"] == 40
    assert all(dt == pytest.approx(0.02) for dt in calls["flow"])
    assert all(dt == pytest.approx(0.02) for _, _, dt in odo.ekf.predicts)
    for accel, _, _ in odo.ekf.predicts:  # ten 2 ms samples of +g averaged: +g, whatever the interval
        np.testing.assert_allclose(accel, [0.0, 0.0, G])


def test_specific_force_is_averaged_over_the_interval():
    odo = _odo()
    odo.ekf = RecordingEkf()
    accels = [np.array([k, -2.0 * k, G + k]) for k in range(1, 6)]
    for a in accels:
        odo.tick(0.002, np.zeros(3), a, np.eye(3), lambda g, dt: _flow(), lambda: RangeSample(0.5, True, 0.002))
    (accel, rot, dt), = odo.ekf.predicts
    np.testing.assert_allclose(accel, np.mean(accels, axis=0))  # (3, -6, G + 3)
    assert dt == pytest.approx(0.01)
    # the next interval starts afresh
    for _ in range(5):
        odo.tick(0.002, np.zeros(3), np.array([0.0, 0.0, G]), np.eye(3), lambda g, dt: _flow(),
                 lambda: RangeSample(0.5, True, 0.002))
    np.testing.assert_allclose(odo.ekf.predicts[1][0], [0.0, 0.0, G])


def test_the_average_is_taken_in_the_world_frame_and_handed_back_in_the_last_body_frame():
    odo = _odo()
    odo.ekf = RecordingEkf()
    # a 90 deg yaw between samples 2 and 3: body x points along world y from then on
    yaw = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    rots = [np.eye(3), np.eye(3), yaw, yaw, yaw]
    for r in rots:
        odo.tick(0.002, np.zeros(3), np.array([1.0, 0.0, 0.0]), r, lambda g, dt: _flow(),
                 lambda: RangeSample(0.5, True, 0.002))
    (accel, rot, _), = odo.ekf.predicts
    # world: 2 x (1, 0, 0) + 3 x (0, 1, 0), over 5 -> (0.4, 0.6, 0); in the last body frame (yawed): (0.6, -0.4, 0)
    np.testing.assert_allclose(accel, [0.6, -0.4, 0.0], atol=1e-12)
    np.testing.assert_allclose(rot, yaw)


def test_valid_flow_is_fused_with_the_combined_sigma_invalid_is_counted():
    suite = _suite(imu=ImuNoise.white_only())
    odo = _odo(suite, flow_sigma=0.3)
    # flow sigma and the gyro's white noise over one flow sample, in quadrature
    gyro = ImuNoise().gyro_density * math.sqrt(100.0)
    assert odo.flow_sigma == pytest.approx(math.hypot(0.3, gyro))
    odo.ekf = RecordingEkf()
    samples = iter([_flow(True), _flow(False), _flow(True, flow=(0.5, 0.25)), _flow(False)])
    _fly(odo, 20, flow=lambda: next(samples))
    assert odo.flow_samples == 4 and odo.flow_invalid == 2
    assert len(odo.ekf.flows) == 2
    np.testing.assert_allclose(odo.ekf.flows[1][0], [0.5, 0.25])
    assert odo.ekf.flows[0][1] == pytest.approx(math.hypot(0.3, gyro))
    assert odo.last_flow is not None and not odo.last_flow.valid


def test_flow_sigma_has_a_floor_of_a_milliradian_per_second():
    assert _odo(flow_sigma=0.0).flow_sigma == 1e-3
    assert _odo(flow_sigma=0.002).flow_sigma == pytest.approx(0.002)


def test_outliers_fused_and_rejected_are_counted():
    odo = _odo()
    odo.ekf = RecordingEkf(accept_flow=False)
    samples = iter([_flow(True, outlier=True), _flow(True, outlier=False), _flow(True, outlier=True),
                    _flow(False, outlier=True)])
    _fly(odo, 20, flow=lambda: next(samples))
    assert odo.flow_outliers == 2 and odo.flow_outliers_rejected == 2
    odo = _odo()
    odo.ekf = RecordingEkf(accept_flow=True)
    samples = iter([_flow(True, outlier=True), _flow(True)])
    _fly(odo, 10, flow=lambda: next(samples))
    assert odo.flow_outliers == 1 and odo.flow_outliers_rejected == 0


def test_range_samples_invalid_skipped_sigma_floored():
    odo = _odo()
    odo.ekf = RecordingEkf()
    ranges = iter([RangeSample(0.7, True, 0.0), RangeSample(float("nan"), False, float("inf")),
                   RangeSample(1.2, True, 0.05)])
    # 0.08 s: range due at 25, 50 and 75 ms, read at the predictions of 30, 50 and 80 ms
    _fly(odo, 40, rng=lambda: next(ranges))
    assert odo.ekf.ranges == [(0.7, 1e-3), (1.2, 0.05)]


# ---------------------------------------------------------------- attitude modes
def test_attitude_modes_true_gyro_complementary():
    tilt = Rotation.from_euler("x", 10, degrees=True).as_matrix()
    true = _odo(SensorSuite.preset("off", attitude="true"))
    assert true.attitude is None
    true.ekf = RecordingEkf()
    _fly(true, 5, rot=lambda k: tilt)
    np.testing.assert_allclose(true.rot, tilt)  # the simulator's attitude, as given
    assert isinstance(_odo(SensorSuite.preset("off", attitude="gyro")).attitude, AttitudeIntegrator)
    assert isinstance(_odo(SensorSuite.preset("off", attitude="complementary")).attitude,
                      ComplementaryAttitudeFilter)
    # gyro mode integrates the gyro, whatever the true attitude says: 0.5 rad/s about z for 1 s
    gyro = _odo(SensorSuite.preset("off", attitude="gyro"))
    gyro.ekf = RecordingEkf()
    _fly(gyro, 500, gyro=(0.0, 0.0, 0.5), rot=lambda k: np.eye(3))
    np.testing.assert_allclose(gyro.rot, Rotation.from_euler("z", 0.5).as_matrix(), atol=1e-9)
    np.testing.assert_allclose(gyro.ekf.predicts[-1][1], gyro.rot)


def test_complementary_mode_pulls_a_wrong_start_towards_the_accelerometer_up():
    odo = DroneOdometry(np.zeros(3), Rotation.from_euler("x", 0.1).as_matrix(),
                        SensorSuite.preset("off", attitude="complementary"), 0.1)
    odo.ekf = RecordingEkf()
    _fly(odo, 1000)  # 2 s level, accelerometer reading +g up
    tilt = math.acos(odo.rot[2, 2])
    # Kp = 0.4 /s: 0.1 exp(-0.4 x 2) = 0.0449 rad
    assert tilt == pytest.approx(0.1 * math.exp(-0.8), rel=0.03)


def test_the_filter_gets_the_accelerometer_less_the_ekf_acceleration_so_it_does_not_lean():
    # level, accelerating at 1 m/s^2 along x for 2 s: the accelerometer reads (1, 0, g) in the body frame. Alone,
    # the filter would lean towards that "up" by Kp t: 0.102 rad x (1 - exp(-0.8)) = 0.056 rad. The odometry hands
    # it the accelerometer less the EKF velocity's low-passed acceleration (tau 0.1 s), which leaves a lag only.
    def lean(subtract):
        odo = _odo(_suite(attitude="complementary"))
        odo.ekf = RecordingEkf()
        odo.ekf.accel_world = np.array([1.0, 0.0, 0.0]) if subtract else np.zeros(3)
        _fly(odo, 1000, accel=(1.0, 0.0, G))
        return math.acos(min(1.0, odo.rot[2, 2]))

    assert lean(False) == pytest.approx(math.atan(1.0 / G) * (1 - math.exp(-0.8)), rel=0.05)
    assert lean(True) < 0.01


def test_the_ekf_acceleration_estimate_is_a_first_order_low_pass_of_its_velocity():
    odo = _odo(_suite(attitude="complementary"))
    odo.ekf = RecordingEkf()
    odo.ekf.accel_world = np.array([0.0, 2.0, 0.0])
    _fly(odo, 5)
    # one prediction of 10 ms: the velocity moved 0.02 m/s (2 m/s^2); the low pass takes dt / (tau + dt) of it
    np.testing.assert_allclose(odo._accel_world, [0.0, 2.0 * 0.01 / 0.11, 0.0], atol=1e-12)
    _fly(odo, 5)
    np.testing.assert_allclose(odo._accel_world[1], 2.0 * (1 - (0.1 / 0.11) ** 2), atol=1e-12)


# ---------------------------------------------------------------- horizontal_sigma: ekf / ekf+scale / ekf+drift
def _sigma_case(attitude="complementary", moved=(3.0, 4.0), t=10.0):
    imu = ImuNoise(gyro_bias_sigma=2e-3, gyro_bias_walk=1e-4)
    suite = _suite(imu=imu, attitude=attitude, flow=FlowNoise(scale_sigma=0.04))
    odo = DroneOdometry(np.array([1.0, 2.0, 0.5]), np.eye(3), suite, 0.1)
    odo.ekf.kf.P[:2, :2] = [[0.0008, 0.0006], [0.0006, 0.0017]]  # eigenvalues 0.0005 and 0.0020
    odo.ekf.kf.P[2, 2] = 0.01  # the height's variance, larger, is not horizontal
    odo.ekf.kf.x[:2] = moved  # 5 m from take-off (the local origin)
    odo.t = t
    return odo


def test_horizontal_sigma_ekf_is_the_worst_axis_of_the_covariance():
    odo = _sigma_case()
    assert odo.horizontal_sigma("ekf") == pytest.approx(math.sqrt(0.002))


def test_horizontal_sigma_scale_adds_scale_sigma_times_displacement():
    odo = _sigma_case()
    assert odo.horizontal_sigma("ekf+scale") == pytest.approx(math.sqrt(0.002 + (0.04 * 5.0) ** 2))


def test_horizontal_sigma_drift_adds_the_heading_error_times_displacement():
    odo = _sigma_case()
    # psi^2 = b^2 t^2 + w^2 t^3 / 3 = (2e-3 x 10)^2 + (1e-4)^2 x 1000 / 3
    psi2 = (2e-3 * 10.0) ** 2 + 1e-8 * 1000.0 / 3.0
    expect = math.sqrt(0.002 + (0.04 * 5.0) ** 2 + psi2 * 25.0)
    assert odo.horizontal_sigma("ekf+drift") == pytest.approx(expect)
    assert odo.horizontal_sigma() == pytest.approx(expect)  # the default mode


def test_horizontal_sigma_drift_without_an_estimated_attitude_has_no_heading_term():
    odo = _sigma_case(attitude="true")
    assert odo.horizontal_sigma("ekf+drift") == pytest.approx(odo.horizontal_sigma("ekf+scale"))


def test_horizontal_sigma_at_take_off_is_the_ekf_alone_and_bad_modes_are_refused():
    odo = _sigma_case(moved=(0.0, 0.0))
    for mode in ("ekf", "ekf+scale", "ekf+drift"):
        assert odo.horizontal_sigma(mode) == pytest.approx(math.sqrt(0.002))
    with pytest.raises(ConfigError, match="sigma mode must be one of"):
        odo.horizontal_sigma("ekf+wind")


def test_horizontal_sigma_uses_only_horizontal_displacement():
    odo = _sigma_case(moved=(0.0, 0.0))
    odo.ekf.kf.x[2] = 7.0  # climbing moves nothing sideways
    assert odo.horizontal_sigma("ekf+scale") == pytest.approx(math.sqrt(0.002))


# ---------------------------------------------------------------- drift_report by hand
def test_drift_report_on_a_hand_made_log():
    log = OdometryLog()
    truth = [(0.0, 0.0, 1.0), (3.0, 0.0, 1.0), (3.0, 4.0, 1.0), (3.0, 4.0, 2.0)]
    est = [(0.0, 0.0, 1.0), (3.0, 0.3, 1.0), (3.4, 4.0, 1.1), (3.0, 4.6, 1.8)]
    for k, (p, e) in enumerate(zip(truth, est)):
        log.t.append(0.5 + k)
        log.true_position.append(np.array(p))
        log.est_position.append(np.array(e))
    r = drift_report(log)
    assert r["duration_s"] == pytest.approx(3.0)
    assert r["distance_flown_m"] == pytest.approx(3 + 4 + 1)
    assert r["horizontal_distance_m"] == pytest.approx(7.0)
    assert r["final_horizontal_error_m"] == pytest.approx(0.6)
    assert r["final_error_m"] == pytest.approx(math.hypot(0.6, 0.2))
    assert r["max_horizontal_error_m"] == pytest.approx(0.6)
    assert r["rms_horizontal_error_m"] == pytest.approx(math.sqrt((0 + 0.09 + 0.16 + 0.36) / 4))
    assert r["final_height_error_m"] == pytest.approx(-0.2)  # estimate minus truth
    assert r["rms_height_error_m"] == pytest.approx(math.sqrt((0 + 0 + 0.01 + 0.04) / 4))
    assert r["error_pct_of_distance"] == pytest.approx(100 * 0.6 / 7.0)


def test_drift_report_of_an_empty_log():
    # no prediction yet (a flight under 10 ms): every figure guarded, none raising (an IndexError before the fix)
    r = drift_report(OdometryLog())
    assert r["duration_s"] == 0.0 and r["distance_flown_m"] == 0.0 and r["horizontal_distance_m"] == 0.0
    for key in ("final_error_m", "final_horizontal_error_m", "rms_horizontal_error_m", "max_horizontal_error_m",
                "final_height_error_m", "rms_height_error_m", "error_pct_of_distance"):
        assert math.isnan(r[key]), key


def test_drift_report_of_a_hover_has_no_percentage():
    log = OdometryLog()
    for k in range(3):
        log.t.append(k * 0.01)
        log.true_position.append(np.array([1.0, 1.0, 1.0]))
        log.est_position.append(np.array([1.0, 1.1, 1.0]))
    r = drift_report(log)
    assert r["horizontal_distance_m"] == 0.0 and math.isnan(r["error_pct_of_distance"])
    assert r["final_horizontal_error_m"] == pytest.approx(0.1)


def test_run_kinematic_noise_off_hover_logs_at_the_prediction_rate_and_fuses_every_sample():
    from viper_sim.estimation.kinematic_truth import KinematicTruth

    # a hand-made hover at (1, 2, 1) m for 1 s, level, the accelerometer reading +g
    n, dt = 501, 0.002
    t = np.arange(n) * dt
    pos = np.tile([1.0, 2.0, 1.0], (n, 1))
    truth = KinematicTruth(t, pos, np.zeros((n, 3)), np.tile(np.eye(3), (n, 1, 1)), np.zeros((n, 3)),
                           np.tile([0.0, 0.0, G], (n, 1)), dt)
    odo, log = run_kinematic(truth, SensorSuite.preset("off"), seed=0)
    a = log.arrays()
    assert len(a["t"]) == 100  # 1 s at 100 Hz
    np.testing.assert_allclose(np.diff(a["t"]), 0.01)
    np.testing.assert_allclose(a["true_position"], pos[5::5])
    np.testing.assert_allclose(a["est_position"], pos[5::5], atol=1e-9)  # the take-off point is the origin
    assert odo.flow_samples == 100 and odo.flow_invalid == 0
    assert odo.ekf.stats.flow_accepted == 100 and odo.ekf.stats.range_accepted == 40
    # the last row is the filter's state now: the position variances (not the velocity's), both velocities
    np.testing.assert_array_equal(a["pos_var"][-1], np.diag(odo.ekf.kf.P)[:3])
    np.testing.assert_array_equal(a["est_velocity"][-1], odo.ekf.velocity)
    np.testing.assert_array_equal(a["true_velocity"], np.zeros((100, 3)))
    assert a["nees_pv"].size == 0  # not asked for


def test_run_kinematic_can_start_the_filter_off_by_a_draw_from_its_prior():
    from viper_sim.estimation.kinematic_truth import KinematicTruth

    n, dt = 6, 0.002
    t = np.arange(n) * dt
    truth = KinematicTruth(t, np.tile([0.0, 0.0, 1.0], (n, 1)), np.zeros((n, 3)), np.tile(np.eye(3), (n, 1, 1)),
                           np.zeros((n, 3)), np.tile([0.0, 0.0, G], (n, 1)), dt)
    odo, log = run_kinematic(truth, SensorSuite.preset("off"), seed=1)
    np.testing.assert_allclose(log.est_position[0], [0.0, 0.0, 1.0], atol=1e-9)
    odo, log = run_kinematic(truth, SensorSuite.preset("off"), seed=1, draw_initial_error=True, log_nees=True)
    # 5 mm of position sigma at take-off (EkfConfig.pos_sigma0): off by millimetres, not by nothing
    off = np.abs(log.est_position[0] - [0.0, 0.0, 1.0])
    assert 1e-5 < off.max() < 0.03
    assert len(log.nees_pv) == 1 and log.nees_pv[0] > 0


def test_the_filter_is_built_at_the_take_off_point_above_the_floor_given():
    cfg = EkfConfig(accel_extra=0.0, sensor_offset=0.013)
    odo = DroneOdometry(np.array([1.0, 2.0, 1.0]), np.eye(3), _suite(), 0.1, floor_z=0.3, ekf_config=cfg,
                        keep_nis=True)
    assert odo.ekf.h0 == pytest.approx(0.7)  # IMU height above the floor at take-off
    np.testing.assert_array_equal(odo.ekf.takeoff, [1.0, 2.0, 1.0])
    assert odo.ekf.cfg is cfg and odo.ekf.keep_nis
    default = DroneOdometry(np.zeros(3), np.eye(3), _suite(attitude="gyro"), 0.1)
    assert default.ekf.cfg == _suite(attitude="gyro").ekf_config()  # the suite's own figures by default
    assert default.ekf.h0 == 0.0 and not default.ekf.keep_nis
    np.testing.assert_array_equal(default.rot, np.eye(3))
    assert (default.flow_samples, default.flow_invalid, default.flow_outliers, default.last_flow) == (0, 0, 0, None)


# ---------------------------------------------------------------- fifth session: the UWB position fix's plumbing
# Written for survivors of the mutation run of 18 December 14:59 (3dd7757), each checked against its mutant in
# the kept copy: the position fix's path (sensor_suite's uwb_* fields, the readings' timing, the flow's sigma
# beside a fix, run_kinematic's ranger) was exercised only by test_uwb_fix.py, not one of odometry's own files.

class RangingEkf(RecordingEkf):
    def __init__(self):
        super().__init__()
        self.anchor_ranges = []
        self.stats = SimpleNamespace(uwb_accepted=0)

    def update_anchor_range(self, distance, anchor, sigma):
        self.anchor_ranges.append((float(distance), np.array(anchor, float), float(sigma)))
        return True


def _block(**kw):
    return SimpleNamespace(**{"noise": "full", "flow": "analytic", "attitude": "true", "drift": True, **kw})


def test_sensor_suite_takes_the_fix_and_its_uwb_figures_from_the_block():
    from viper_sim.sim.uwb import UwbNoise
    s = sensor_suite(_block(position_fix="uwb", uwb_rate_hz=50.0, uwb_ekf_sigma_m=0.3, uwb_sigma_m=0.2))
    assert s.position_fix == "uwb"
    assert s.uwb == UwbNoise(sigma_m=0.2, ekf_sigma_m=0.3, rate_hz=50.0)
    # a block without the uwb_* figures: UwbNoise's own (0.10 m, told 0.25 m, 100 Hz)
    bare = sensor_suite(_block(position_fix="uwb"))
    assert bare.position_fix == "uwb" and bare.uwb == UwbNoise(sigma_m=0.1, ekf_sigma_m=0.25, rate_hz=100.0)
    # the off preset keeps its exact ranges whatever sigma the block names; the rest of the figures still apply
    off = sensor_suite(_block(noise="off", position_fix="uwb", uwb_rate_hz=50.0, uwb_ekf_sigma_m=0.3,
                              uwb_sigma_m=0.2))
    assert off.uwb == UwbNoise(sigma_m=0.0, ekf_sigma_m=0.3, rate_hz=50.0)
    assert sensor_suite(_block()).position_fix == "none"  # a block from before the fix


def test_the_body_rates_are_zero_before_the_first_sample():
    np.testing.assert_array_equal(_odo().gyro, np.zeros(3))


def _ranging(rate_hz, n=500, read_uwb="ok"):
    from viper_sim.sim.uwb import UwbNoise, UwbSample
    odo = _odo(_suite(position_fix="uwb", uwb=UwbNoise(sigma_m=0.0, rate_hz=rate_hz)))
    odo.ekf = RangingEkf()
    anchor = np.array([1.0, 2.0, 3.0])
    reads = []

    def read():
        reads.append(odo.t)
        return UwbSample(anchor, 4.5, 0.25)

    for _ in range(n):
        odo.tick(0.002, np.zeros(3), np.array([0.0, 0.0, G]), np.eye(3), lambda g, dt: _flow(),
                 lambda: RangeSample(0.5, True, 0.002), read if read_uwb == "ok" else None)
    return odo, reads


def test_uwb_readings_fall_due_at_their_rate_after_each_prediction():
    odo, reads = _ranging(100.0)  # 1 s of 500 Hz IMU: 100 readings, one after each prediction
    assert len(reads) == 100 and reads[0] == pytest.approx(0.01)
    d, anchor, sigma = odo.ekf.anchor_ranges[0]
    assert (d, sigma) == (4.5, 0.25)
    np.testing.assert_array_equal(anchor, [1.0, 2.0, 3.0])
    odo, reads = _ranging(250.0)  # faster than the 100 Hz prediction: due at 4, 8 ms -> two at the first
    assert len(reads) == 250 and reads[:2] == [pytest.approx(0.01)] * 2
    odo, reads = _ranging(40.0)  # slower: due at 25 ms, read at the 30 ms prediction
    assert len(reads) == 40 and reads[0] == pytest.approx(0.03)


def test_a_due_reading_without_a_reader_is_refused_in_one_sentence():
    with pytest.raises(ConfigError, match=r"^the sensor suite has position_fix 'uwb' but no UWB reading was "
                                          r"given\.$"):
        _ranging(100.0, n=5, read_uwb=None)


def test_beside_a_fix_the_flow_sigma_carries_the_scale_drift():
    # true attitude: drift_rate_sigma is the flow's scale sigma alone; |flow| = 0.5 rad/s
    suite = _suite(position_fix="uwb", flow=replace(FlowNoise.off(), scale_sigma=0.05))
    odo = _odo(suite, flow_sigma=0.3)
    from viper_sim.estimation.odometry import FLOW_DRIFT_WEIGHT
    assert FLOW_DRIFT_WEIGHT == 3.0
    assert odo._flow_update_sigma(np.array([0.3, 0.4])) == pytest.approx(math.hypot(0.3, 3.0 * 0.05 * 0.5))
    alone = _odo(replace(suite, position_fix="none"), flow_sigma=0.3)
    assert alone._flow_update_sigma(np.array([0.3, 0.4])) == pytest.approx(0.3)


def _moving_truth(n=101, dt=0.002, speed=0.5):
    from viper_sim.estimation.kinematic_truth import KinematicTruth
    t = np.arange(n) * dt
    pos = np.column_stack([1.0 + speed * t, np.full(n, 2.0), np.full(n, 1.0)])  # along x at 1 m
    return KinematicTruth(t, pos, np.tile([speed, 0.0, 0.0], (n, 1)), np.tile(np.eye(3), (n, 1, 1)),
                          np.zeros((n, 3)), np.tile([0.0, 0.0, G], (n, 1)), dt)


def test_run_kinematic_starts_at_the_first_sample_and_steps_every_later_one():
    truth = _moving_truth()
    odo, log = run_kinematic(truth, SensorSuite.preset("off"), seed=0)
    np.testing.assert_array_equal(odo.ekf.takeoff, truth.position[0])
    assert odo.t == pytest.approx(100 * 0.002)  # 100 steps after the first sample
    assert log.t[0] == pytest.approx(truth.t[5]) and len(log.t) == 20
    odo, _ = run_kinematic(truth, SensorSuite.preset("off"), seed=0, log_nees=True)
    assert odo.ekf.keep_nis


def test_run_kinematic_with_the_fix_needs_anchors_and_ranges_them_with_the_suites_noise():
    from viper_sim.sim.uwb import box_anchors
    anchors = box_anchors((0.0, 0.0), (4.0, 4.0))
    truth = _moving_truth(speed=0.0)  # a hover at (1, 2, 1): the filter starts at rest, as the truth does
    with pytest.raises(ConfigError, match=r"^run_kinematic: the suite has position_fix 'uwb'; give the anchors\.$"):
        run_kinematic(truth, SensorSuite.preset("off", position_fix="uwb"), seed=0)
    # the off preset's exact ranges agree with the exact flow and range: the estimate stays on the truth
    odo, log = run_kinematic(truth, SensorSuite.preset("off", position_fix="uwb"), seed=0, anchors=anchors)
    assert odo.ekf.stats.uwb_accepted == 20
    np.testing.assert_allclose(log.est_position, log.true_position, atol=1e-6)
    # noisy ranges: the same seed replays exactly
    full = SensorSuite.preset("full", position_fix="uwb")
    a = run_kinematic(truth, full, seed=3, anchors=anchors)[1].est_position
    b = run_kinematic(truth, full, seed=3, anchors=anchors)[1].est_position
    np.testing.assert_array_equal(a, b)
