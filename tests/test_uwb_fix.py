"""The UWB position fix (sim/uwb.py, the EKF's anchor-range update, the odometry and mission plumbing).

Expected values come from geometry worked out here (distances to hand-placed anchors, a numeric Jacobian)
and from the filter's own promise: with the fix, the true position lies within 3 sigma of the estimate.
"""

from __future__ import annotations

from types import SimpleNamespace

import mujoco
import numpy as np
import pytest

import viper_sim  # noqa: F401  (headless GL before mujoco)
from viper_sim.errors import ConfigError
from viper_sim.estimation.ekf import FlowOdometryEkf
from viper_sim.estimation.estimator_source import EstimatorSource, mission_anchors
from viper_sim.estimation.kinematic_truth import min_jerk_path
from viper_sim.estimation.odometry import DroneOdometry, SensorSuite, run_kinematic, sensor_suite
from viper_sim.missions.spec import MissionSpec, check_mission
from viper_sim.sim.multirotor import MultiDroneSim
from viper_sim.sim.scene import build_scene
from viper_sim.sim.uwb import UwbNoise, UwbRanger, box_anchors, check_anchors
from viper_sim.typed_config import from_dict

ANCHORS = box_anchors((0.0, 0.0), (10.0, 10.0))


# ----------------------------------------------------------------------------- the sensor
def test_box_anchors_are_the_eight_corners_low_ones_first():
    a = box_anchors((1.0, 2.0), (4.0, 6.0), z_low=0.5, z_high=3.0)
    assert a.shape == (8, 3)
    np.testing.assert_array_equal(a[:4, 2], 0.5)
    np.testing.assert_array_equal(a[4:, 2], 3.0)
    assert {tuple(p[:2]) for p in a} == {(1.0, 2.0), (4.0, 2.0), (4.0, 6.0), (1.0, 6.0)}


def test_readings_take_the_anchors_in_turn_and_are_exact_without_noise():
    r = UwbRanger(ANCHORS, UwbNoise(sigma_m=0.0), rng=0)
    p = np.array([3.0, 4.0, 0.5])
    got = [r.read(p) for _ in range(10)]
    for k, s in enumerate(got):
        a = ANCHORS[k % 8]
        np.testing.assert_array_equal(s.anchor, a)
        assert s.distance == pytest.approx(float(np.sqrt(((p - a) ** 2).sum())), abs=1e-12)
        assert s.sigma == 0.25  # the firmware's std, whatever the simulated error
        assert not s.outlier


def test_noise_has_the_set_spread_and_the_same_seed_gives_the_same_readings():
    p = np.array([5.0, 5.0, 0.5])
    true = np.linalg.norm(p - ANCHORS[0])
    one = UwbRanger(ANCHORS[[0, 1, 2, 4]], UwbNoise(sigma_m=0.1), rng=3)
    d = np.array([one.read(p).distance for _ in range(4000)])[::4]  # anchor 0 only
    assert np.mean(d) == pytest.approx(true, abs=0.01)  # 1000 draws: the mean's std is 3 mm
    assert np.std(d) == pytest.approx(0.1, rel=0.08)
    a, b = UwbRanger(ANCHORS, rng=7), UwbRanger(ANCHORS, rng=7)
    assert [a.read(p).distance for _ in range(5)] == [b.read(p).distance for _ in range(5)]


def test_an_outlier_is_always_longer_by_the_set_amount():
    r = UwbRanger(ANCHORS, UwbNoise(sigma_m=0.0, outlier_prob=1.0, outlier_m=0.7), rng=0)
    p = np.array([2.0, 2.0, 1.0])
    s = r.read(p)
    assert s.outlier
    assert s.distance == pytest.approx(np.linalg.norm(p - ANCHORS[0]) + 0.7)


@pytest.mark.parametrize("anchors, phrase", [
    (ANCHORS[:3], "at least 4 anchors, got 3"),
    (ANCHORS[:4], "all lie in one plane"),  # the four low corners
    (ANCHORS * [1, 1, 600], "within 1000 m of the arena's origin on every axis, got a coordinate of 1200 m"),
    ([[0, 0, 0], [1, 1, 1], [2, 2, 2], [3, 3, 3]], "all lie in one plane"),
    ([[0, 0], [1, 0], [0, 1], [1, 1]], "must be a list of \\[x, y, z\\] points"),
    ([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, float("nan")]], "must be a list of \\[x, y, z\\] points"),
])
def test_bad_anchor_sets_are_refused_in_one_sentence(anchors, phrase):
    with pytest.raises(ConfigError, match=phrase):
        check_anchors(anchors)


def test_four_anchors_off_one_plane_are_enough():
    assert check_anchors(ANCHORS[[0, 1, 2, 4]]).shape == (4, 3)


# ----------------------------------------------------------------------------- the EKF update
def test_the_anchor_range_jacobian_matches_a_numeric_one():
    ekf = FlowOdometryEkf(np.array([1.0, 2.0, 0.3]))
    ekf.kf.x[:3] = [0.4, -0.2, 0.1]
    anchor = np.array([7.0, 1.0, 2.0])
    captured = {}

    def spy(z, hjac, hx, r, dof):  # the update's own model, caught before it is applied
        captured.update(h=hjac(ekf.kf.x), hx=hx)
        return True, 0.0
    ekf._gated_update = spy
    ekf.update_anchor_range(5.0, anchor, 0.25)
    x0 = ekf.kf.x.copy()
    numeric = np.zeros(9)
    for j in range(9):
        dx = np.zeros(9)
        dx[j] = 1e-6
        numeric[j] = (captured["hx"](x0 + dx)[0] - captured["hx"](x0 - dx)[0]) / 2e-6
    np.testing.assert_allclose(captured["h"][0], numeric, atol=1e-8)
    # the predicted distance is from the *global* position (odometry position + take-off) to the anchor
    assert captured["hx"](x0)[0] == pytest.approx(np.linalg.norm(x0[:3] + [1.0, 2.0, 0.3] - anchor))


def test_exact_ranges_pull_a_wrong_estimate_onto_the_truth_and_shrink_the_covariance():
    takeoff = np.array([5.0, 5.0, 0.5])
    ekf = FlowOdometryEkf(takeoff)
    ekf.kf.P[:3, :3] = np.eye(3) * 0.3 ** 2
    ekf.kf.x[:3] = [0.3, -0.2, 0.0]  # believes it is 0.36 m off its take-off point; it is on it
    p0 = ekf.covariance[:2, :2].copy()
    for _ in range(20):
        for a in ANCHORS:
            ekf.update_anchor_range(float(np.linalg.norm(takeoff - a)), a, 0.05)
    assert np.linalg.norm(ekf.position - takeoff) < 0.01
    assert np.trace(ekf.covariance[:2, :2]) < 0.05 * np.trace(p0)
    assert ekf.stats.uwb_accepted == 160 and ekf.stats.uwb_rejected == 0


def test_a_range_far_outside_the_gate_is_rejected_and_changes_nothing():
    ekf = FlowOdometryEkf(np.array([5.0, 5.0, 0.5]))
    x0, p0 = ekf.kf.x.copy(), ekf.covariance
    assert not ekf.update_anchor_range(50.0, ANCHORS[0], 0.25)  # the true distance is about 7.1 m
    np.testing.assert_array_equal(ekf.kf.x, x0)
    np.testing.assert_array_equal(ekf.covariance, p0)
    assert ekf.stats.uwb_rejected == 1


# ----------------------------------------------------------------------------- the odometry
WAYPOINTS = np.array([[1, 1, 0.4], [8, 1, 0.4], [8, 8, 0.4], [1, 8, 0.4], [1, 1, 0.4], [5, 5, 0.4]], float)


@pytest.fixture(scope="module")
def square():
    return min_jerk_path(WAYPOINTS, speed=1.0)


def _errors(log):
    a = log.arrays()
    err = np.linalg.norm((a["est_position"] - a["true_position"])[:, :2], axis=1)
    sigma = np.sqrt(np.asarray(a["pos_var"])[:, :2].max(axis=1))
    return err, sigma


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_with_the_fix_the_error_stays_small_and_mostly_within_three_sigma(square, seed):
    """The full drift model and the complementary attitude, flying a 7 m square and half a diagonal (34 m):
    flow alone ends 0.15-0.22 m off (the drift), with the fix the error stays under 0.15 m (measured at most
    0.096 m), and beyond 3 sigma at no more than 5 % of the samples (measured 0.2 / 3.9 / 0.6 % for seeds 0-2;
    a 2D Gaussian with this sigma on its worst axis: at most 1.1 %; the flow's drift is a bias, which no
    white-noise weight makes exact)."""
    fixed = SensorSuite.preset("full", attitude="complementary", position_fix="uwb")
    odo, log = run_kinematic(square, fixed, seed, anchors=ANCHORS)
    err, sigma = _errors(log)
    assert err.max() < 0.15
    assert np.mean(err > 3 * sigma) <= 0.05
    assert odo.ekf.stats.uwb_accepted > 0.9 * 100 * square.t[-1]  # 100 readings a second, nearly all in the gate
    assert odo.ekf.stats.flow_accepted > 0.9 * odo.flow_samples  # the flow is still fused
    flow_only, log2 = run_kinematic(square, SensorSuite.preset("full", attitude="complementary"), seed)
    err2, _ = _errors(log2)
    assert err2[-1] > 2 * err[-1]


def test_beside_the_fix_the_flow_carries_its_drift_in_its_noise():
    odo = DroneOdometry(np.zeros(3), np.eye(3), SensorSuite(position_fix="uwb", attitude="complementary"), 0.05)
    plain = DroneOdometry(np.zeros(3), np.eye(3), SensorSuite(attitude="complementary"), 0.05)
    flow = np.array([3.0, 4.0])  # |flow| = 5 rad/s
    odo.t = plain.t = 100.0
    imu = odo.suite.imu
    kappa = np.sqrt(odo.suite.flow.scale_sigma ** 2 + (imu.gyro_bias_sigma * 100.0) ** 2
                    + imu.gyro_bias_walk ** 2 * 100.0 ** 3 / 3.0)
    assert odo.drift_rate_sigma() == pytest.approx(kappa)
    assert odo._flow_update_sigma(flow) == pytest.approx(np.hypot(odo.flow_sigma, 3.0 * kappa * 5.0))
    assert plain._flow_update_sigma(flow) == plain.flow_sigma  # flow alone: white noise only


def test_with_the_fix_the_sigma_is_the_filters_in_every_mode(square):
    suite = SensorSuite.preset("full", attitude="complementary", position_fix="uwb")
    odo, _ = run_kinematic(square, suite, 0, anchors=ANCHORS)
    ekf_sigma = float(np.sqrt(np.linalg.eigvalsh(odo.ekf.kf.P[:2, :2]).max()))
    for mode in ("ekf", "ekf+scale", "ekf+drift"):
        assert odo.horizontal_sigma(mode) == pytest.approx(ekf_sigma)
    plain, _ = run_kinematic(square, SensorSuite.preset("full", attitude="complementary"), 0)
    assert plain.horizontal_sigma("ekf+drift") > plain.horizontal_sigma("ekf")  # the drift terms, without a fix


def test_a_suite_with_the_fix_needs_readings():
    odo = DroneOdometry(np.zeros(3), np.eye(3), SensorSuite(position_fix="uwb"), 0.05)
    with pytest.raises(ConfigError, match="position_fix 'uwb' but no UWB reading"):
        for _ in range(20):
            odo.tick(0.002, np.zeros(3), np.array([0.0, 0.0, 9.81]), np.eye(3),
                     lambda g, dt: SimpleNamespace(valid=False), lambda: SimpleNamespace(valid=False))


def test_the_mission_block_sets_the_suite():
    block = SimpleNamespace(noise="full", flow="analytic", attitude="complementary", drift=True,
                            position_fix="uwb", uwb_sigma_m=0.2, uwb_rate_hz=50.0)
    suite = sensor_suite(block)
    assert suite.position_fix == "uwb" and suite.uwb.sigma_m == 0.2 and suite.uwb.rate_hz == 50.0
    off = sensor_suite(SimpleNamespace(**{**block.__dict__, "noise": "off"}))
    assert off.uwb.sigma_m == 0.0  # no noise means exact ranges
    old = SimpleNamespace(noise="full", flow="analytic", attitude="true", drift=True)
    assert sensor_suite(old).position_fix == "none"


# ----------------------------------------------------------------------------- mission and MuJoCo
def _mission(**sensors):
    return from_dict(MissionSpec, {"map": {"seed": 0, "tiles": 8}, "team": {"size": 2},
                                   "flight": {"fidelity": "mujoco+flow", "arena_scale": 0.1},
                                   "sensors": {"position_fix": "uwb", **sensors}})


def test_the_mission_refuses_bad_anchors_naming_the_field():
    with pytest.raises(ConfigError, match=r"sensors\.uwb_anchors: a position fix needs at least 4 anchors"):
        check_mission(_mission(uwb_anchors=[[0, 0, 0], [1, 0, 0], [0, 1, 0]]))
    with pytest.raises(ConfigError, match=r"sensors\.uwb_anchors all lie in one plane"):
        check_mission(_mission(uwb_anchors=[[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]))
    with pytest.raises(ConfigError, match="sensors.position_fix"):
        from_dict(MissionSpec, {"sensors": {"position_fix": "gps"}})
    check_mission(_mission(uwb_anchors=[[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 2]]))
    # anchors without the fix that uses them are refused, not ignored
    with pytest.raises(ConfigError, match=r"sensors\.uwb_anchors are given but sensors\.position_fix is 'none'"):
        check_mission(_mission(position_fix="none", uwb_anchors=[[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 2]]))


def test_the_estimator_ranges_the_maps_box_corners_in_mujoco():
    scene = build_scene(None, 2, starts=np.array([[1.0, 1.0], [2.0, 1.0]]))  # resting on the floor: no flight
    sim = MultiDroneSim(scene)
    sim.reset()
    mujoco.mj_forward(sim.model, sim.data)
    sensors = SimpleNamespace(noise="off", flow="analytic", attitude="true", drift=False, position_fix="uwb",
                              uwb_sigma_m=0.1, uwb_rate_hz=100.0, uwb_anchors=())
    anchors = mission_anchors(sensors, SimpleNamespace(size_m=(40.0, 30.0)), arena_scale=0.1)
    np.testing.assert_array_equal(anchors, box_anchors((0.0, 0.0), (4.0, 3.0)))
    est = EstimatorSource(sim, [0, 1], sensor_suite(sensors), seed=0, anchors=anchors)
    # at rest on their take-off points: the ranges agree with the estimates and keep them there
    for _ in range(200):
        mujoco.mj_step(sim.model, sim.data)
        est.step(sim)
    for i in range(2):
        odo = est.odometry(i)
        assert odo.ekf.stats.uwb_accepted >= 35  # 0.4 s at 100 readings a second
        assert np.linalg.norm(est.state(i).position - sim.truth().position[i]) < 0.02
    own = SimpleNamespace(**{**sensors.__dict__, "uwb_anchors": ANCHORS.tolist()})
    np.testing.assert_array_equal(mission_anchors(own, None, 0.1), ANCHORS)
    assert mission_anchors(SimpleNamespace(**{**sensors.__dict__, "position_fix": "none"}), None, 0.1) is None
    with pytest.raises(ConfigError, match="give the UWB anchors"):
        EstimatorSource(sim, [0], sensor_suite(sensors), seed=0)


def test_a_lost_estimate_is_reacquired_once_most_recent_fixes_are_refused():
    """Believing it is 1 m from where it is, with a 1 cm covariance, every range fails the gate: the 9th refusal
    of the last 16 (more than half) widens the covariance and takes the fix, and the fixes then pull it back."""
    takeoff = np.array([5.0, 5.0, 0.5])
    ekf = FlowOdometryEkf(takeoff)
    ekf.kf.P[:3, :3] = np.eye(3) * 0.01 ** 2
    ekf.kf.x[:3] = [1.0, 0.0, 0.0]
    ranges = [(float(np.linalg.norm(takeoff - a)), a) for a in ANCHORS]
    for k in range(8):
        assert not ekf.update_anchor_range(*ranges[k % 8], 0.05)
    assert ekf.stats.uwb_reacquired == 0
    assert ekf.update_anchor_range(*ranges[0], 0.05)  # the 9th refusal: reacquired and taken
    assert ekf.stats.uwb_reacquired == 1 and ekf.stats.uwb_rejected == 8
    for _ in range(10):
        for d, a in ranges:
            ekf.update_anchor_range(d, a, 0.05)
    assert np.linalg.norm(ekf.position - takeoff) < 0.02


def test_a_flown_mission_fuses_the_fix_from_its_sensors_block(tmp_path):
    """The whole plumbing: the mission's sensors block -> the flying mover -> each drone's EKF ranging the map's
    box corners (a 32 m map at 1:10: the anchors at the corners of 3.2 m x 3.2 m)."""
    from viper_sim.missions.mission import Mission
    m = Mission.from_dict({"map": {"seed": 0, "tiles": 8}, "team": {"size": 2}, "limits": {"max_steps": 3},
                           "flight": {"fidelity": "mujoco+flow", "arena_scale": 0.1, "wall_height_m": 0.1},
                           "sensors": {"position_fix": "uwb"}, "outputs": {"dir": str(tmp_path / "out")}})
    with m:
        m.reset(tmp_path / "out")
        m.step()
        est = m.mover.estimator
        w, h = (v * 0.1 for v in m.mover.occ.size_m)
        for i in range(2):
            np.testing.assert_allclose(est.sensors[i].uwb.anchors, box_anchors((0.0, 0.0), (w, h)))
            assert est.odometry(i).ekf.stats.uwb_accepted > 0

