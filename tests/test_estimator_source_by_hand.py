"""EstimatorSource by hand (estimation/estimator_source.py): what each drone's sensors read from MuJoCo, which
drones answer with their estimate, seeding per drone, stepping once per physics step, restart and reset.

Drones are placed by hand (qpos / qvel, then mj_forward) so the right flow and offsets can be worked out:
no flight, few MuJoCo steps.
"""

from __future__ import annotations

import math
from dataclasses import replace

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import viper_sim  # noqa: F401  (headless GL before mujoco)
from viper_sim.errors import ConfigError
from viper_sim.estimation.estimator_source import EstimatorSource
from viper_sim.estimation.flow_sensor import FlowNoise
from viper_sim.estimation.odometry import SensorSuite
from viper_sim.sim.multirotor import MultiDroneSim
from viper_sim.sim.scene import build_scene

OFFSET = 0.013  # the Crazyflie's flow deck and rangefinder, 13 mm below the IMU (assets/crazyflie2)


def _wxyz(rot):
    """A scipy rotation as MuJoCo's quaternion (w, x, y, z); scipy gives (x, y, z, w)."""
    return np.roll(rot.as_quat(), 1)


@pytest.fixture(scope="module")
def scene():
    return build_scene(None, 3, starts=np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [2.0, 0.0, 1.0]]))


@pytest.fixture
def sim(scene):
    s = MultiDroneSim(scene)
    s.reset()
    return s


def _place(sim, i, pos, vel=(0.0, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0), omega=(0.0, 0.0, 0.0)):
    qa, va = int(sim.scene.qpos_adr[i]), int(sim.scene.qvel_adr[i])
    sim.data.qpos[qa:qa + 3] = pos
    sim.data.qpos[qa + 3:qa + 7] = quat
    sim.data.qvel[va:va + 3] = vel
    sim.data.qvel[va + 3:va + 6] = omega
    mujoco.mj_forward(sim.model, sim.data)


def test_drone_indices_outside_the_sim_are_refused(sim):
    with pytest.raises(ConfigError, match=r"drone index 3 is outside 0\.\.2"):
        EstimatorSource(sim, [0, 3])
    with pytest.raises(ConfigError, match=r"drone index -1 is outside 0\.\.2"):
        EstimatorSource(sim, [-1])
    EstimatorSource(sim, [2])  # the last one is in


def test_the_sensor_offset_is_read_from_the_model_and_given_to_the_ekf(sim):
    est = EstimatorSource(sim, [0, 1], SensorSuite.preset("off"))
    assert est.sensors[0].sensor_offset() == pytest.approx(OFFSET, abs=1e-9)
    _place(sim, 1, (1.0, 0.0, 1.0), quat=_wxyz(Rotation.from_euler("x", 30, degrees=True)))
    assert est.sensors[1].sensor_offset() == pytest.approx(OFFSET, abs=1e-9)  # in the body frame: tilt-free
    assert est.odometry(0).ekf.cfg.sensor_offset == pytest.approx(OFFSET, abs=1e-9)


def test_restart_takes_the_current_positions_as_take_off_points(sim):
    est = EstimatorSource(sim, [0, 2], SensorSuite.preset("off"), floor_z=0.0)
    np.testing.assert_allclose(est.odometry(0).ekf.takeoff, [0.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(est.odometry(2).ekf.takeoff, [2.0, 0.0, 1.0], atol=1e-12)
    _place(sim, 2, (2.5, -1.0, 0.7))
    est.restart(sim)
    np.testing.assert_allclose(est.odometry(2).ekf.takeoff, [2.5, -1.0, 0.7], atol=1e-12)
    # the state answered is the estimate in the global frame: the take-off point plus the local estimate
    np.testing.assert_allclose(est.state(2).position, [2.5, -1.0, 0.7], atol=1e-12)


@pytest.mark.parametrize("yaw_deg, vel, expect_body", [
    (0.0, (0.5, 0.0, 0.0), (0.5, 0.0)),
    (90.0, (0.5, 0.0, 0.0), (0.0, -0.5)),  # yawed left 90 deg: world +x is body -y
    (90.0, (0.0, 0.3, 0.0), (0.3, 0.0)),  # ... and world +y is body +x
    (180.0, (0.2, 0.1, 0.0), (-0.2, -0.1)),
])
def test_analytic_flow_reads_body_velocity_over_the_sensor_height(sim, yaw_deg, vel, expect_body):
    est = EstimatorSource(sim, [1], SensorSuite.preset("off"))
    q = _wxyz(Rotation.from_euler("z", yaw_deg, degrees=True))
    _place(sim, 1, (1.0, 0.0, 0.8), vel=vel, quat=q)
    est.sensors[1]._omega_true = np.zeros(3)
    s = est.sensors[1].read_flow(np.zeros(3), 0.01)
    # the deck is 13 mm below the IMU: 0.787 m above the floor
    assert s.valid
    np.testing.assert_allclose(s.flow, np.array(expect_body) / (0.8 - OFFSET), atol=1e-9)


def test_analytic_flow_of_a_tilted_drone_and_a_raised_floor(scene):
    sim = MultiDroneSim(scene)
    est = EstimatorSource(sim, [0], SensorSuite.preset("off"), floor_z=0.2)
    tilt = Rotation.from_euler("y", 20, degrees=True)  # pitched: R22 = cos 20 deg
    _place(sim, 0, (0.0, 0.0, 1.0), vel=(0.4, 0.0, 0.0), quat=_wxyz(tilt))
    est.sensors[0]._omega_true = np.zeros(3)
    s = est.sensors[0].read_flow(np.zeros(3), 0.01)
    c = math.cos(math.radians(20))
    v_b = tilt.as_matrix().T @ [0.4, 0.0, 0.0]
    height = 1.0 - OFFSET * c - 0.2  # the deck's height above the raised floor
    np.testing.assert_allclose(s.flow, v_b[:2] * c / height, atol=1e-9)


def test_analytic_flow_raw_carries_the_true_rates_and_is_derotated_with_the_gyro(sim):
    est = EstimatorSource(sim, [0], SensorSuite.preset("off"))
    _place(sim, 0, (0.0, 0.0, 1.0))
    est.sensors[0]._omega_true = np.array([0.2, -0.1, 0.0])
    s = est.sensors[0].read_flow(np.array([0.25, -0.1, 0.0]), 0.01)
    np.testing.assert_allclose(s.raw, [0.1, 0.2], atol=1e-12)  # (-q, +p) of the true rates
    np.testing.assert_allclose(s.flow, [0.0, -0.05], atol=1e-12)  # less (-q, +p) of the gyro


def test_texture_quality_reaches_the_analytic_sensor(sim):
    suite = replace(SensorSuite.preset("off"), flow=replace(FlowNoise.off(), min_quality=0.5, good_quality=0.5))
    est = EstimatorSource(sim, [0], suite, texture_quality=0.3)
    est.sensors[0]._omega_true = np.zeros(3)
    s = est.sensors[0].read_flow(np.zeros(3), 0.01)
    assert not s.valid and s.reason == "low texture" and s.quality == 0.3


def test_fly_on_estimate_chooses_who_answers_with_the_estimate(sim):
    est = EstimatorSource(sim, [0, 1, 2], SensorSuite.preset("off"), fly_on_estimate=[1])
    for i in (0, 1, 2):
        est.odometry(i).ekf.kf.x[:3] = [0.1, 0.2, 0.3]  # every estimate off by a known amount
        est.odometry(i).ekf.kf.x[3:6] = [0.4, 0.5, 0.6]
    truth = sim.truth()
    np.testing.assert_allclose(est.state(0).position, truth.position[0])
    np.testing.assert_allclose(est.state(2).velocity, truth.velocity[2])
    s1 = est.state(1)
    np.testing.assert_allclose(s1.position, truth.position[1] + [0.1, 0.2, 0.3], atol=1e-12)
    np.testing.assert_allclose(s1.velocity, [0.4, 0.5, 0.6])
    every = EstimatorSource(sim, [0, 2], SensorSuite.preset("off"))
    assert every.fly_on_estimate == {0, 2}  # the default: every estimated drone
    none = EstimatorSource(sim, [0, 2], SensorSuite.preset("off"), fly_on_estimate=[])
    np.testing.assert_allclose(none.state(0).position, truth.position[0])


def test_state_attitude_true_mode_is_the_simulator_quaternion_and_rates_are_the_gyro(sim):
    est = EstimatorSource(sim, [0], SensorSuite.preset("off"))
    q = _wxyz(Rotation.from_euler("xyz", [5, -3, 40], degrees=True))
    _place(sim, 0, (0.0, 0.0, 1.0), quat=q)
    np.testing.assert_allclose(est.state(0).quaternion, q, atol=1e-12)
    est.odometry(0).gyro = np.array([0.1, -0.2, 0.3])
    np.testing.assert_allclose(est.state(0).body_rates, [0.1, -0.2, 0.3])


def test_state_attitude_estimated_modes_give_the_filter_attitude(sim):
    for mode in ("gyro", "complementary"):
        est = EstimatorSource(sim, [0], SensorSuite.preset("off", attitude=mode))
        r = Rotation.from_euler("z", 30, degrees=True)
        est.odometry(0).rot = r.as_matrix()  # what the estimator believes, not what the simulator says
        q = est.state(0).quaternion
        assert abs(float(np.dot(q, _wxyz(r)))) == pytest.approx(1.0, abs=1e-9)


def test_step_advances_once_per_physics_step_however_often_it_is_called(sim):
    est = EstimatorSource(sim, [0, 1], SensorSuite.preset("off"))
    sim.step()
    est.step(sim)
    est.step(sim)  # registered for two drones: called twice per step
    assert est.odometry(0).t == pytest.approx(sim.dt) and est.odometry(1).t == pytest.approx(sim.dt)
    for _ in range(4):
        sim.step()
        est.step(sim)
    assert est.odometry(0).t == pytest.approx(5 * sim.dt)
    assert len(est.log(0).t) == 1  # five 2 ms steps: one 100 Hz prediction, logged
    assert est.log(0).t[0] == pytest.approx(sim.time)


def test_reset_keeps_a_continuing_flight_and_restarts_after_a_sim_reset(sim):
    est = EstimatorSource(sim, [0], SensorSuite.preset("off"))
    for _ in range(5):
        sim.step()
        est.step(sim)
    odo = est.odometry(0)
    est.reset(sim)  # the flight goes on: the same odometry
    assert est.odometry(0) is odo
    sim.reset()  # back to t = 0: a fresh odometry
    est.reset(sim)
    assert est.odometry(0) is not odo and est.odometry(0).t == 0.0


def test_each_drone_has_its_own_seeded_stream(sim):
    suite = SensorSuite.preset("full")
    alone = EstimatorSource(sim, [1], suite, seed=4)
    pair = EstimatorSource(sim, [0, 1], suite, seed=4)
    other = EstimatorSource(sim, [0, 1], suite, seed=5)
    # adding drone 0 never changes drone 1's noise; the seed does
    assert alone.sensors[1].flow.model.scale_error == pair.sensors[1].flow.model.scale_error
    np.testing.assert_array_equal(alone.sensors[1].imu.noise_model.gyro_bias, pair.sensors[1].imu.noise_model.gyro_bias)
    assert pair.sensors[0].flow.model.scale_error != pair.sensors[1].flow.model.scale_error
    assert other.sensors[1].flow.model.scale_error != pair.sensors[1].flow.model.scale_error
    # the streams are numpy's SeedSequence(seed).spawn children, drone i taking child i
    child = np.random.SeedSequence(4).spawn(2)[1]
    rng = np.random.default_rng(child)
    from viper_sim.sim.imu import ImuNoiseModel
    ImuNoiseModel(suite.imu, rng)  # the IMU draws first, then the rangefinder (no draws), then the flow
    assert pair.sensors[1].flow.model.scale_error == rng.normal(0.0, suite.flow.scale_sigma)


def test_a_source_started_mid_flight_restarts_only_when_the_sim_goes_back(sim):
    sim.step(50)  # 0.1 s in
    est = EstimatorSource(sim, [0], SensorSuite.preset("off"))
    odo = est.odometry(0)
    sim.step()
    est.step(sim)
    est.reset(sim)
    assert est.odometry(0) is odo
    sim.reset()
    sim.step(10)  # earlier than the source's start, though not at t = 0
    est.reset(sim)
    assert est.odometry(0) is not odo


def test_each_step_reads_the_gyro_and_accelerometer_into_the_odometry(sim):
    # drone 0 in free fall from 1 m, spinning at known body rates, noise off: the accelerometer reads 0 (free
    # fall), the gyro the rates; after five 2 ms steps the EKF has predicted once, v_z = -g x 10 ms, and the flow
    # (all rotation) was derotated with the gyro: no horizontal velocity
    est = EstimatorSource(sim, [0], SensorSuite.preset("off"))
    _place(sim, 0, (0.0, 0.0, 1.0), omega=(0.2, -0.1, 0.3))
    for _ in range(5):
        sim.step()
        est.step(sim)
    odo = est.odometry(0)
    np.testing.assert_allclose(odo.gyro, [0.2, -0.1, 0.3], atol=2e-3)
    v = odo.ekf.velocity
    assert v[2] == pytest.approx(-9.81 * 0.01, abs=1e-3)
    np.testing.assert_allclose(v[:2], 0.0, atol=1e-3)
    assert odo.flow_samples == 1 and odo.last_flow.valid
    np.testing.assert_allclose(odo.last_flow.raw, [0.1, 0.2], atol=5e-3)  # (-q, +p)


def test_rendered_mode_renders_the_drone_camera_and_measures_its_motion(scene):
    sim = MultiDroneSim(scene)
    sim.reset()
    est = EstimatorSource(sim, [1], SensorSuite.preset("off", flow_mode="rendered"), camera_size=48)
    try:
        s = est.sensors[1]
        assert s.camera is not None and (s.camera.width, s.camera.height) == (48, 48) and s.camera.rate_hz == 100.0
        assert s.flow.size == 48 and s.flow.focal == pytest.approx(24.0 / math.tan(math.radians(21.0)))
        s._omega_true = np.zeros(3)
        first = s.read_flow(np.zeros(3), 0.01)
        assert not first.valid and first.reason == "first frame"
        # 5 mm along +x and 3 mm along +y in 10 ms: (0.5, 0.3) m/s at 0.987 m above the floor
        _place(sim, 1, (1.005, 0.003, 1.0))
        second = s.read_flow(np.zeros(3), 0.01)
        assert second.valid
        np.testing.assert_allclose(second.flow, np.array([0.5, 0.3]) / (1.0 - OFFSET), rtol=0.05, atol=0.02)
    finally:
        est.close()
