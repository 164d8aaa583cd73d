"""The complementary (Mahony) attitude filter: error bounds from the gyro noise, bias and gains.

Kinematic trajectories (``estimation.kinematic_truth``) feed a seeded IMU model; the
bounds are ``attitude_filter.tilt_error_bound``: bias / Kp + 4 sigma of the gyro noise
through a first-order loop, plus the lean of the measured "up" while accelerating.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from viper_sim.errors import ConfigError
from viper_sim.estimation.attitude_filter import (
    ComplementaryAttitudeFilter,
    ComplementaryGains,
    tilt_error,
    tilt_error_bound,
    yaw_error,
)
from viper_sim.estimation.ekf import AttitudeIntegrator
from viper_sim.estimation.kinematic_truth import min_jerk_path
from viper_sim.estimation.odometry import SensorSuite, drift_report, run_kinematic
from viper_sim.sim.imu import ImuNoise, ImuNoiseModel

NOISE = ImuNoise()  # BMI088 densities, 1e-3 rad/s switch-on gyro bias (sim/imu.py)
SQUARE = np.array([[0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1], [0, 0, 1.0]])


def _fly(truth, seed, rot0=None, noise=NOISE, make=ComplementaryAttitudeFilter):
    """Tilt and yaw error per sample, the gyro bias per sample and the largest x/y accelerometer bias."""
    imu = ImuNoiseModel(noise, np.random.default_rng(seed))
    f = make(truth.rot[0] if rot0 is None else rot0)
    tilt, yaw, biases, accel_biases = [], [], [], []
    for k in range(1, len(truth)):
        g, a = imu.sample(truth.omega[k], truth.specific_force[k], truth.dt)
        r = f.step(g, truth.dt, a)
        tilt.append(tilt_error(r, truth.rot[k]))
        yaw.append(yaw_error(r, truth.rot[k]))
        biases.append(imu.gyro_bias)
        accel_biases.append(imu.accel_bias)
    return np.array(tilt), np.array(yaw), np.array(biases), float(np.abs(np.array(accel_biases)[:, :2]).max())


def _rot_x(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hover_tilt_error_stays_within_bias_over_kp_plus_noise(seed):
    hover = min_jerk_path(SQUARE[:1], 0.5, hover_s=10.0)  # held at both ends: 20 s
    tilt, yaw, biases, accel_bias = _fly(hover, seed)
    b = float(np.abs(biases[:, :2]).max())  # the largest x/y gyro bias the flight had
    bound = tilt_error_bound(b, NOISE.gyro_density, accel_bias=accel_bias)
    assert tilt.max() <= bound
    # a standing error of that order is reached: the bound is not vacuous
    assert tilt[-1000:].mean() > 0.2 * bound
    # no magnetometer: yaw is the integrated z gyro, |b_z| t plus the noise's random walk
    t = hover.t[1:]
    bz = float(np.abs(biases[:, 2]).max())
    assert (np.abs(yaw) <= bz * t + 4 * NOISE.gyro_density * np.sqrt(t) + 1e-6).all()


@pytest.mark.parametrize("seed", [0, 1])
def test_square_tilt_error_stays_within_the_bound_with_the_lean_while_accelerating(seed):
    speed = 0.5
    square = min_jerk_path(SQUARE, speed, hover_s=3.0)
    acc = np.linalg.norm(np.diff(square.velocity[:, :2], axis=0) / square.dt, axis=1)
    # each 1 m side is a min-jerk move of T = 1.875 L / v: it accelerates for T / 2
    accel_s = 1.875 * 1.0 / speed / 2
    tilt, _, biases, accel_bias = _fly(square, seed)
    bound = tilt_error_bound(float(np.abs(biases[:, :2]).max()), NOISE.gyro_density, accel_bias=accel_bias,
                             horizontal_accel=float(acc.max()), accel_duration_s=accel_s)
    assert tilt.max() <= bound
    # and the lean is real: more error than in hover (the accelerometer is not a tilt sensor in flight)
    hover_bound = tilt_error_bound(float(np.abs(biases[:, :2]).max()), NOISE.gyro_density,
                                   accel_bias=accel_bias)
    assert tilt.max() > 0.5 * hover_bound


def test_tilted_start_converges_at_the_gain_rate():
    hover = min_jerk_path(SQUARE[:1], 0.5, hover_s=10.0)  # held at both ends: 20 s
    tilt, _, biases, accel_bias = _fly(hover, seed=3, rot0=_rot_x(0.3))  # believes 0.3 rad of roll it does not have
    kp = ComplementaryGains().kp
    t = hover.t[1:]
    # first order at rate Kp (sin(e) ~ e for 0.3 rad): after one time constant about 0.3 / e
    k1 = int(np.searchsorted(t, 1.0 / kp))
    assert 0.3 * math.exp(-1) * 0.8 < tilt[k1] < 0.3 * math.exp(-1) * 1.2
    k_end = int(np.searchsorted(t, 6.0 / kp))  # six time constants later: the hover bound
    assert tilt[k_end:].max() <= tilt_error_bound(float(np.abs(biases[:, :2]).max()), NOISE.gyro_density,
                                                  accel_bias=accel_bias)


def test_gyro_alone_drifts_where_the_filter_holds():
    biased = ImuNoise(gyro_density=NOISE.gyro_density, gyro_bias_sigma=0.01)  # 10x the bias
    hover = min_jerk_path(SQUARE[:1], 0.5, hover_s=10.0)  # held at both ends: 20 s
    tilt_f, _, biases, _ = _fly(hover, 4, noise=biased)
    tilt_g, _, _, _ = _fly(hover, 4, noise=biased, make=AttitudeIntegrator)
    b = float(np.linalg.norm(biases[-1, :2]))
    assert tilt_g[-1] == pytest.approx(b * 20.0, rel=0.1)  # grows with time, without bound
    assert tilt_f[-1] < 1.2 * b / ComplementaryGains().kp < tilt_g[-1]


def test_free_fall_reading_skips_the_correction():
    f = ComplementaryAttitudeFilter(_rot_x(0.2))
    f.step(np.zeros(3), 0.01, np.zeros(3))
    np.testing.assert_allclose(f.rot, _rot_x(0.2), atol=1e-12)
    assert f.integral == [0.0, 0.0, 0.0]


def test_bad_gains_are_refused():
    with pytest.raises(ConfigError, match="kp"):
        ComplementaryAttitudeFilter(np.eye(3), ComplementaryGains(kp=-1.0))
    with pytest.raises(ConfigError, match="kp > 0"):
        tilt_error_bound(1e-3, 1e-4, ComplementaryGains(kp=0.0))


def test_complementary_mode_feeds_the_ekf_and_drifts_about_as_the_true_attitude():
    square = min_jerk_path(SQUARE, 0.5, hover_s=3.0)
    rms = {}
    for mode in ("true", "complementary"):
        runs = [run_kinematic(square, SensorSuite.preset("full", attitude=mode), s) for s in range(3)]
        rms[mode] = np.mean([drift_report(log)["rms_horizontal_error_m"] for _, log in runs])
        if mode == "complementary":
            odo = runs[0][0]
            assert isinstance(odo.attitude, ComplementaryAttitudeFilter)
            assert odo.rot is odo.attitude.rot or np.allclose(odo.rot, odo.attitude.rot)
            assert 0 < tilt_error(odo.rot, square.rot[-1]) < 0.05  # the EKF used an estimated attitude
    # measured 0.20 (true) and 0.22 m (complementary) over 4 seeds; 0.26 m without the bias allowance
    assert rms["complementary"] < 1.5 * rms["true"]


def test_missions_fly_on_the_complementary_filter_by_default():
    from viper_sim.missions.spec import SensorsSpec

    assert SensorsSpec().attitude == "complementary"
    with pytest.raises(ConfigError, match="attitude"):
        SensorSuite(attitude="magnetometer").validate()


def _hover_over_a_wall_top(suite, ekf_config, seed, height=0.45, wall=0.1):
    """Altitude error (m) of the odometry flying 2 m and hovering, with a wall top ``wall`` high under the drone
    for 5 s of the hover (the range and the flow see it), as the demo's drones did where drift took them."""
    from viper_sim.estimation.flow_sensor import AnalyticFlowSensor
    from viper_sim.estimation.odometry import DroneOdometry
    from viper_sim.sim.rangefinder import RangeNoiseModel

    truth = min_jerk_path(np.array([[0, 0, height], [2.0, 0, height]]), 1.0, hover_s=15.0)
    rng = np.random.default_rng(seed)
    imu, flow, ranger = ImuNoiseModel(suite.imu, rng), AnalyticFlowSensor(noise=suite.flow, rng=rng), \
        RangeNoiseModel(suite.range, rng)
    odo = DroneOdometry(truth.position[0], truth.rot[0], suite, flow.model.flow_sigma(0.01), ekf_config=ekf_config)
    end, errs = truth.t[-1], []
    for k in range(1, len(truth)):
        g, a = imu.sample(truth.omega[k], truth.specific_force[k], truth.dt)
        rot, p, v = truth.rot[k], truth.position[k], truth.velocity[k]
        z = p[2] - (wall if end - 10 < truth.t[k] < end - 5 else 0.0)  # height above what lies below
        odo.tick(truth.dt, g, a, rot,
                 lambda gy, dt, rot=rot, v=v, z=z, k=k: flow.measure(rot.T @ v, rot[2, 2], z, truth.omega[k], gy, dt,
                                                                       1.0),
                 lambda rot=rot, z=z: ranger.apply(z / rot[2, 2]))
        errs.append(abs(odo.ekf.position[2] - p[2]))
    return max(errs)


def test_a_wall_top_under_the_drone_does_not_run_the_altitude_off_with_the_filter():
    """The demo's crashes (attitude_filter, "Found on the demo flights"): the EKF's allowance for the filter's
    tilt leak once went to the z accelerometer bias too; a range step over a wall top then went into that bias
    and the altitude estimate ran off. The allowance is horizontal only: the filter's altitude error over a
    wall top is the true attitude's (measured 0.017-0.024 against 0.019-0.027 m), the old allowance's 0.11-0.37 m."""
    from dataclasses import replace

    true_suite = SensorSuite.preset("full", attitude="true")
    suite = SensorSuite.preset("full", attitude="complementary")
    cfg = suite.ekf_config()
    assert cfg.tilt_leak_walk > 10 * cfg.accel_bias_walk  # the allowance is there, on x and y
    old = replace(cfg, accel_bias_walk=math.hypot(cfg.accel_bias_walk, cfg.tilt_leak_walk), tilt_leak_walk=0.0)
    for seed in range(3):
        with_true = _hover_over_a_wall_top(true_suite, true_suite.ekf_config(), seed)
        with_filter = _hover_over_a_wall_top(suite, cfg, seed)
        assert with_true < 0.04
        # the wall's 0.1 m step never reaches the estimate: the gate rejects it while the covariance is small
        assert with_filter < 0.04 and with_filter < 1.5 * with_true
        if seed < 2:  # seed 2 ran off 0.109 m: past the wall's height, but close to it
            assert _hover_over_a_wall_top(suite, old, seed) > 0.2


def test_the_odometry_subtracts_the_ekf_acceleration_so_the_lean_is_gone():
    """A quadrotor's accelerometer reads its thrust axis: on its own the filter leans towards level while
    the drone accelerates. DroneOdometry hands it the accelerometer less the EKF's (flow-corrected)
    acceleration; what is left lags by the low-pass (ACCEL_TAU_S = 0.1 s x the move's jerk)."""
    from viper_sim.estimation.flow_sensor import AnalyticFlowSensor
    from viper_sim.estimation.odometry import DroneOdometry
    from viper_sim.sim.rangefinder import RangeNoiseModel

    square = min_jerk_path(SQUARE, 1.0, hover_s=3.0)
    suite = SensorSuite.preset("full", attitude="complementary")
    rng = np.random.default_rng(0)
    imu, flow, ranger = ImuNoiseModel(suite.imu, rng), AnalyticFlowSensor(noise=suite.flow, rng=rng), \
        RangeNoiseModel(suite.range, rng)
    odo = DroneOdometry(square.position[0], square.rot[0], suite, flow.model.flow_sigma(0.01))
    plain = ComplementaryAttitudeFilter(square.rot[0])
    tilt_odo, tilt_plain, gyro_b, accel_b = [], [], [], []
    for k in range(1, len(square)):
        g, a = imu.sample(square.omega[k], square.specific_force[k], square.dt)
        rot, p, v = square.rot[k], square.position[k], square.velocity[k]
        odo.tick(square.dt, g, a, rot,
                 lambda gy, dt, rot=rot, v=v, p=p, k=k: flow.measure(rot.T @ v, rot[2, 2], p[2], square.omega[k],
                                                                       gy, dt, 1.0),
                 lambda rot=rot, p=p: ranger.apply(p[2] / rot[2, 2]))
        tilt_odo.append(tilt_error(odo.rot, rot))
        tilt_plain.append(tilt_error(plain.step(g, square.dt, a), rot))
        gyro_b.append(np.abs(imu.gyro_bias[:2]).max())
        accel_b.append(np.abs(imu.accel_bias[:2]).max())
    hover = tilt_error_bound(max(gyro_b), NOISE.gyro_density, accel_bias=max(accel_b))
    assert hover < max(tilt_plain)  # the plain filter leans past the hover bound (0.039 rad)
    assert max(tilt_odo) < 0.4 * max(tilt_plain)  # measured 0.011 rad: the lag of the acceleration estimate
    assert max(tilt_odo[-500:]) <= hover  # and back within the hover bound once it stops


@pytest.mark.slow
def test_the_demo_mission_flies_on_the_filter_without_crashing(tmp_path):
    """The flight that found the bug: the demo mission, seed 0, on the complementary filter (the default). With the
    z-axis allowance its drone 1 believed itself 0.5 m off in height and hit a wall at step 28 (75.8 s); now the
    30 steps fly. Bounds: the rangefinder reads the floor to millimetres, so believing a wall's height (0.1 m)
    off means a wall top's reading was taken for the floor; horizontally the drift model's own terms at 3 sigma,
    the flow's scale error x the displacement from take-off and the yaw error (z gyro bias x time, unobservable
    without a magnetometer) x the distance flown, plus the EKF's few centimetres."""
    import csv
    from pathlib import Path

    from viper_sim.missions.mission import Mission
    from viper_sim.missions.spec import SensorsSpec
    from viper_sim.sim.imu import ImuNoise

    demo = Path(__file__).resolve().parents[1] / "missions" / "demo.yaml"
    mission = Mission.from_file(demo, {"seed": 0, "limits.max_steps": 30, "outputs.gif_2d": False,
                                       "outputs.video_3d": False, "outputs.plots": False})
    assert mission.spec.sensors.attitude == SensorsSpec().attitude == "complementary"
    summary = mission.run(out=tmp_path / "demo", progress=False).summary
    assert summary["crashes"] == [] and summary["end"] != "crash"
    assert summary["steps"] >= 30 or summary["end"] in ("success", "length")
    with open(tmp_path / "demo" / "trajectories.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    scale = mission.spec.flight.arena_scale
    drift = summary["drift"]
    flight_s = summary["flight_time_s"]
    scale_sigma, bias_sigma = 0.03, ImuNoise().gyro_bias_sigma  # flow_sensor.FlowNoise, sim/imu.py
    for agent in range(summary["team_size"]):
        mine = [r for r in rows if int(r["agent"]) == agent]
        dz = max(abs(float(r["believed_z"]) - float(r["true_z"])) for r in mine)
        assert dz < 0.1, (agent, dz)
        xy = np.array([[float(r["true_x"]), float(r["true_y"])] for r in mine]) * scale  # arena metres
        displacement = float(np.linalg.norm(xy - xy[0], axis=1).max())
        flown = drift["distance_flown_m_per_agent"][agent]
        bound = 3 * scale_sigma * displacement + 3 * bias_sigma * flight_s * flown + 0.05
        assert drift["final_error_m"][agent] < bound, (agent, drift["final_error_m"][agent], bound)
