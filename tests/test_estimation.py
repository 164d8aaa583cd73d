"""The filterpy EKF on kinematic flights: exactness, consistency (NEES), drift, the gate, height."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from viper_sim.errors import ConfigError
from viper_sim.estimation.ekf import AttitudeIntegrator, EkfConfig, FlowOdometryEkf
from viper_sim.estimation.flow_sensor import FlowNoise
from viper_sim.estimation.kinematic_truth import min_jerk_path
from viper_sim.estimation.odometry import SensorSuite, drift_report, run_kinematic


def _square(side, h, speed, origin=(0.0, 0.0), imu_dt=0.002):
    x0, y0 = origin
    wp = np.array([[0, 0], [side, 0], [side, side], [0, side], [0, 0]], float) + [x0, y0]
    return min_jerk_path(np.c_[wp, np.full(5, h)], speed, imu_dt, 0.5)


def test_noise_off_estimate_is_exact_and_in_the_global_frame():
    tr = _square(1.0, 1.0, 0.8, origin=(3.0, -2.0))
    odo, log = run_kinematic(tr, SensorSuite.preset("off"), seed=0)
    a = log.arrays()
    assert np.abs(a["est_position"] - a["true_position"]).max() < 1e-3
    assert np.abs(a["est_velocity"] - a["true_velocity"]).max() < 1e-3
    # odometry frame: origin at the take-off point, global = local + take-off
    np.testing.assert_allclose(odo.ekf.takeoff, [3.0, -2.0, 1.0])
    np.testing.assert_allclose(odo.ekf.position, odo.ekf.position_local + odo.ekf.takeoff)
    p = odo.ekf.covariance
    assert p.shape == (9, 9) and np.allclose(p, p.T) and np.all(np.linalg.eigvalsh(p) > 0)


def test_white_noise_filter_is_consistent_nees_in_chi2_band():
    # a 200 Hz IMU keeps 20 runs quick; the EKF still predicts at 100 Hz
    tr = min_jerk_path(np.array([[0, 0, 1.0], [1.5, 0, 1.0], [1.5, 1.0, 1.0]]), 0.5, 0.005, 1.0)
    suite = SensorSuite.preset("white")
    cfg = suite.ekf_config(accel_extra=0.0)  # white noise only: the filter's model is exact
    runs = 20
    nees = []
    for seed in range(runs):
        _, log = run_kinematic(tr, suite, seed, ekf_config=cfg, log_nees=True, draw_initial_error=True)
        nees.append(log.arrays()["nees_pv"])
    nees = np.array(nees)  # (runs, T), 6 dof: position and velocity
    lo, hi = chi2.ppf([0.025, 0.975], runs * 6) / runs
    mean_t = nees.mean(0)
    assert lo < nees.mean() < hi
    # the run-averaged NEES stays in the 95 % band nearly all the time (ideal 95 %; time-correlated)
    assert np.mean((mean_t > lo) & (mean_t < hi)) > 0.75


def test_full_drift_grows_with_distance_on_a_line_and_cancels_on_a_loop():
    h, scale = 0.5, 0.05
    suite = SensorSuite(flow=FlowNoise(scale_error=scale))  # full drift model, this flight's scale error fixed
    # a 200 Hz IMU keeps 10 flights quick; the EKF still predicts at 100 Hz
    line = min_jerk_path(np.array([[0, 0, h], [8, 0, h]]), 1.0, 0.005, 0.5)
    loop = _square(2.0, h, 1.0, imu_dt=0.005)
    along, line_final, loop_final = [], [], []
    for seed in range(5):
        _, log = run_kinematic(line, suite, seed)
        a = log.arrays()
        x = a["true_position"][:, 0]
        err = a["est_position"] - a["true_position"]
        along.append([err[np.argmin(np.abs(x - d)), 0] for d in (2, 4, 6, 8)])
        line_final.append(np.linalg.norm(err[-1, :2]))
        _, log = run_kinematic(loop, suite, seed)
        loop_final.append(drift_report(log)["final_horizontal_error_m"])
    along = np.mean(along, 0)
    assert np.all(np.diff(along) > 0)  # grows with distance ...
    np.testing.assert_allclose(along, scale * np.array([2, 4, 6, 8]), rtol=0.3)  # ... as |scale| x distance
    length = 8.0
    assert np.mean(loop_final) < 0.5 * length * scale  # the closed loop cancels the scale error
    assert np.mean(loop_final) < 0.5 * np.mean(line_final)


def test_gate_rejects_about_as_many_samples_as_were_made_outliers():
    tr = _square(1.0, 1.0, 0.5)
    suite = SensorSuite(flow=FlowNoise(outlier_prob=0.05))
    odo, _ = run_kinematic(tr, suite, seed=4)
    made, rejected = odo.flow_outliers, odo.ekf.stats.flow_rejected
    assert made > 50
    assert abs(rejected - made) <= 0.1 * made + 5
    assert odo.flow_outliers_rejected >= 0.9 * made  # and it is the outliers it rejects


def test_height_error_under_3cm_at_1m_with_full_noise():
    tr = _square(1.0, 1.0, 0.5)
    for seed in range(3):
        _, log = run_kinematic(tr, SensorSuite.preset("full"), seed)
        r = drift_report(log)
        assert abs(r["final_height_error_m"]) < 0.03 and r["rms_height_error_m"] < 0.03


def test_low_texture_starves_the_filter_and_its_covariance_grows():
    tr = _square(1.0, 1.0, 0.5)
    good, log_good = run_kinematic(tr, SensorSuite.preset("full"), 1)
    bad, log_bad = run_kinematic(tr, SensorSuite.preset("full"), 1, texture_quality=0.2)
    assert bad.flow_invalid == bad.flow_samples and good.flow_invalid < 0.05 * good.flow_samples
    assert log_bad.arrays()["pos_var"][-1, 0] > 10 * log_good.arrays()["pos_var"][-1, 0]


def test_gyro_integrated_attitude_mode_tracks():
    tr = _square(1.0, 1.0, 0.5)
    odo, log = run_kinematic(tr, SensorSuite.preset("full", attitude="gyro"), 2)
    r = drift_report(log)
    assert r["rms_horizontal_error_m"] < 0.3 and abs(r["final_height_error_m"]) < 0.03
    tilt_err = np.degrees(np.arccos(np.clip(np.trace(odo.rot.T @ tr.rot[-1]) / 2 - 0.5, -1, 1)))
    assert tilt_err < 2.0


def test_attitude_integrator_follows_a_constant_rate():
    a = AttitudeIntegrator(np.eye(3))
    for _ in range(500):
        a.step(np.array([0.0, 0.0, np.pi]), 0.002)  # half a turn per second, 1 s
    np.testing.assert_allclose(a.rot, np.diag([-1.0, -1.0, 1.0]), atol=1e-9)


def test_bad_ekf_config_is_refused():
    with pytest.raises(ConfigError):
        FlowOdometryEkf(np.zeros(3), config=EkfConfig(gate_prob=1.5))
    with pytest.raises(ConfigError):
        SensorSuite(flow_mode="sonar").validate()
