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


# ----------------------------------------------------------------------------- fifth session (issue 27's mutation run)
# Each test below was written for survivors of the run of 18 December 14:55 (b67a669) and checked against its
# mutants in the kept copy.

def _fix_suite(noise="off", **kw):
    return SensorSuite.preset(noise, position_fix="uwb", **kw)


ANCHORS = np.array([[0.0, 0.0, 0.1], [4.0, 0.0, 0.1], [4.0, 3.0, 0.1], [0.0, 3.0, 0.1], [0.0, 0.0, 2.0]])


def test_mission_anchors_are_the_given_ones_or_the_maps_box_corners():
    from types import SimpleNamespace

    from viper_sim.estimation.estimator_source import mission_anchors
    given = SimpleNamespace(position_fix="uwb", uwb_anchors=((1, 2, 3), (4, 5, 6)))
    got = mission_anchors(given, None, 0.1)
    assert got.dtype == float
    np.testing.assert_array_equal(got, [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])  # as given: arena metres, not scaled
    # no anchors given (or none at all): the 8 corners of the map's box, 40 x 30 map metres at 1:10 -> 4 x 3 m,
    # four at 0.1 m, four at 2.0 m
    box = [[0, 0, 0.1], [4, 0, 0.1], [4, 3, 0.1], [0, 3, 0.1], [0, 0, 2.0], [4, 0, 2.0], [4, 3, 2.0], [0, 3, 2.0]]
    occ = SimpleNamespace(size_m=(40, 30))
    for sensors in (SimpleNamespace(position_fix="uwb", uwb_anchors=()), SimpleNamespace(position_fix="uwb")):
        np.testing.assert_allclose(mission_anchors(sensors, occ, 0.1), box, atol=1e-12)
    np.testing.assert_allclose(mission_anchors(SimpleNamespace(position_fix="uwb"), occ, 0.5)[6], [20, 15, 2.0])
    assert mission_anchors(SimpleNamespace(position_fix="none", uwb_anchors=((1, 2, 3),)), occ, 0.1) is None
    assert mission_anchors(SimpleNamespace(), occ, 0.1) is None  # a block without the field: no fix


def test_a_suite_with_the_fix_needs_anchors_in_one_sentence(sim):
    with pytest.raises(ConfigError, match=r"^the sensor suite has position_fix 'uwb': give the UWB anchors "
                                          r"\(world metres\)\.$"):
        EstimatorSource(sim, [0], _fix_suite())
    assert EstimatorSource(sim, [0], SensorSuite.preset("off")).sensors[0].uwb is None  # no fix: no ranger


def test_the_fix_ranges_the_given_anchors_in_turn_from_the_body_origin(sim):
    est = EstimatorSource(sim, [0, 1], _fix_suite(), anchors=ANCHORS)
    s = est.sensors[1]
    np.testing.assert_array_equal(s.uwb.anchors, ANCHORS)
    assert s.uwb.noise.sigma_m == 0.0 and s.uwb.noise.ekf_sigma_m == 0.25  # the off preset: exact, told 0.25 m
    _place(sim, 1, (1.0, 2.0, 1.0))
    for k in range(6):
        u = s.read_uwb()
        a = ANCHORS[k % 5]
        np.testing.assert_array_equal(u.anchor, a)
        assert u.distance == pytest.approx(math.dist((1.0, 2.0, 1.0), a), abs=1e-12)


def test_each_step_fuses_the_due_ranges(sim):
    # 100 readings a second: five 2 ms steps make one 100 Hz prediction, with one range fused after it
    est = EstimatorSource(sim, [0], _fix_suite(), anchors=ANCHORS)
    for _ in range(5):
        sim.step()
        est.step(sim)
    assert est.sensors[0].uwb._next == 1
    assert est.odometry(0).ekf.stats.uwb_accepted == 1


def test_the_ranges_noise_is_a_seeded_stream_of_its_own_per_drone(sim):
    # drone i's ranges draw from SeedSequence([seed, 1]).spawn(n)[i]: sigma_m x its first normal on the first
    # reading; the other sensors' streams are SeedSequence(seed)'s children, untouched by the fix
    suite = _fix_suite("full")
    est = EstimatorSource(sim, [0, 1], suite, seed=4, anchors=ANCHORS)
    _place(sim, 1, (1.0, 2.0, 1.0))
    u = est.sensors[1].read_uwb()
    z = np.random.default_rng(np.random.SeedSequence([4, 1]).spawn(2)[1]).normal(0.0, suite.uwb.sigma_m)
    assert u.distance == pytest.approx(math.dist((1.0, 2.0, 1.0), ANCHORS[0]) + z, abs=1e-12)
    without = EstimatorSource(sim, [0, 1], SensorSuite.preset("full"), seed=4)
    assert without.sensors[1].flow.model.scale_error == est.sensors[1].flow.model.scale_error


def test_the_rangefinder_reads_the_suites_noise_from_the_drones_stream(sim):
    # off: exact, the deck 13 mm below the IMU at 1 m
    off = EstimatorSource(sim, [0], SensorSuite.preset("off"))
    r = off.sensors[0].range.read()
    assert r.valid and r.distance == pytest.approx(1.0 - OFFSET, abs=1e-9)
    # full: each drone and each seed its own draws (same height, so the same true distance and sigma)
    full = SensorSuite.preset("full")
    a, b = EstimatorSource(sim, [0, 1, 2], full, seed=4), EstimatorSource(sim, [0, 1, 2], full, seed=5)
    ra = [a.sensors[i].range.read().distance for i in range(3)]
    rb = [b.sensors[i].range.read().distance for i in range(3)]
    assert len(set(ra)) == 3 and not set(ra) & set(rb)
    assert all(abs(d - (1.0 - OFFSET)) < 0.05 for d in ra + rb)  # 2.6 mm sigma at 1 m


def test_the_log_holds_the_true_velocity_and_no_consistency_figures(sim):
    est = EstimatorSource(sim, [0], SensorSuite.preset("off"))
    _place(sim, 0, (0.0, 0.0, 1.0), vel=(0.3, -0.2, 0.0))
    for _ in range(5):
        sim.step()
        est.step(sim)
    log = est.log(0)
    assert len(log.t) == 1
    np.testing.assert_array_equal(log.true_velocity[0], sim.truth().velocity[0])
    np.testing.assert_array_equal(log.true_position[0], sim.truth().position[0])
    assert log.nees_pv == []  # a source logs no NEES (the drift report's consistency figure): it is not a test run


def test_the_default_texture_quality_is_perfect(sim):
    est = EstimatorSource(sim, [0], SensorSuite.preset("off"))
    est.sensors[0]._omega_true = np.zeros(3)
    assert est.sensors[0].read_flow(np.zeros(3), 0.01).quality == 1.0


def test_the_first_step_after_a_restart_is_never_skipped(sim):
    est = EstimatorSource(sim, [0], SensorSuite.preset("off"))
    sim.data.time = 1.0  # whatever the time of the first step after (re)starting
    est.step(sim)
    assert est.odometry(0).t == pytest.approx(sim.dt)
    est.restart(sim)
    est.step(sim)
    assert est.odometry(0).t == pytest.approx(sim.dt)


def test_a_reset_at_the_start_time_keeps_what_was_estimated(sim):
    sim.step(50)
    est = EstimatorSource(sim, [0], SensorSuite.preset("off"))
    est.step(sim)  # a source stepped once at its start time, before the physics moved
    est.reset(sim)
    assert est.odometry(0).t == pytest.approx(sim.dt)


_ONE_DRONE = """<mujoco><worldbody><body pos="0 0 1"><freejoint/><geom size="0.02" mass="0.03"/>
  <site name="{site}" pos="0 0 -0.013" zaxis="0 0 -1"/><site name="imu0"/></body></worldbody>
  <sensor><gyro name="gyro0" site="imu0"/><accelerometer name="accel0" site="imu0"/>
  <rangefinder name="range0" site="{site}"/></sensor></mujoco>"""


def _one_drone(site):
    from types import SimpleNamespace
    m = mujoco.MjModel.from_xml_string(_ONE_DRONE.format(site=site))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    return SimpleNamespace(model=m, data=d, scene=SimpleNamespace(qpos_adr=[0], qvel_adr=[0]))


def test_the_range_site_is_found_by_name_even_as_site_0_and_refused_when_missing():
    from viper_sim.estimation.estimator_source import _DroneSensors
    sim = _one_drone("range_site0")  # the model's first site: id 0
    assert mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_SITE, "range_site0") == 0
    s = _DroneSensors(sim, 0, SensorSuite.preset("off"), np.random.default_rng(0), 64)
    assert s.range_site == 0 and s.sensor_offset() == pytest.approx(0.013, abs=1e-12)
    with pytest.raises(ConfigError, match=r"^the scene has no rangefinder site range_site0\.$"):
        _DroneSensors(_one_drone("deck0"), 0, SensorSuite.preset("off"), np.random.default_rng(0), 64)


# rendered mode: the camera's size and rate and the flow's noise stream, and the distance the flow is scaled by

def test_rendered_mode_takes_the_default_size_the_suites_rate_and_the_drones_stream(scene):
    sim = MultiDroneSim(scene)
    sim.reset()
    est = EstimatorSource(sim, [0], SensorSuite.preset("off", flow_mode="rendered", flow_rate=50.0))
    try:
        cam = est.sensors[0].camera
        assert (cam.width, cam.height, cam.rate_hz) == (64, 64, 50.0)
    finally:
        est.close()
    suite = SensorSuite.preset("full", flow_mode="rendered")
    est = EstimatorSource(sim, [0, 1], suite, seed=4, camera_size=16)
    try:
        rng = np.random.default_rng(np.random.SeedSequence(4).spawn(2)[1])
        from viper_sim.sim.imu import ImuNoiseModel
        ImuNoiseModel(suite.imu, rng)  # the IMU draws first, as in the analytic mode
        assert est.sensors[1].flow.model.scale_error == rng.normal(0.0, suite.flow.scale_sigma)
    finally:
        est.close()


def test_rendered_flow_is_scaled_by_the_distance_along_the_tilted_optical_axis(scene):
    sim = MultiDroneSim(scene)
    sim.reset()
    est = EstimatorSource(sim, [0], SensorSuite.preset("off", flow_mode="rendered"), camera_size=16, floor_z=0.2)
    try:
        s = est.sensors[0]
        tilt = Rotation.from_euler("y", 20, degrees=True)
        _place(sim, 0, (0.0, 0.0, 1.0), quat=_wxyz(tilt))
        frame = np.zeros((16, 16), np.uint8)
        s.camera.render_gray = lambda: frame  # no rendering: only the arguments are checked
        seen = []
        s.flow.measure = lambda img, gyro, dt, distance: seen.append((img, distance))
        s.read_flow(np.zeros(3), 0.01)
        c = math.cos(math.radians(20))
        assert seen[0][0] is frame
        assert seen[0][1] == pytest.approx((1.0 - OFFSET * c - 0.2) / c, abs=1e-9)
    finally:
        est.close()
