"""Sensor models: analytic and rendered optical flow, the shared drift model, IMU, rangefinder, camera."""

from __future__ import annotations

import math

import viper_sim  # noqa: F401  (headless GL before mujoco)

# isort: split
import cv2
import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from viper_sim.errors import ConfigError
from viper_sim.estimation.flow_sensor import (
    AnalyticFlowSensor,
    FlowDeckSpec,
    FlowDriftModel,
    FlowNoise,
    RenderedFlowSensor,
)
from viper_sim.sim.camera import DownwardCamera, relative_rotation
from viper_sim.sim.imu import Imu, ImuNoise, ImuNoiseModel
from viper_sim.sim.rangefinder import Rangefinder, RangeNoise, RangeNoiseModel
from viper_sim.sim.scene import build_scene

DT = 0.01


# ---------------------------------------------------------------- analytic flow, drift model
def test_analytic_flow_noise_off_is_the_deck_model_exactly():
    s = AnalyticFlowSensor(noise=FlowNoise.off(), rng=0)
    v_b, r22, z, w = np.array([0.4, -0.25, 0.1]), math.cos(math.radians(8)), 0.9, np.array([0.3, -0.2, 0.5])
    out = s.measure(v_b, r22, z, w, w, DT)
    spec = FlowDeckSpec()
    # the Crazyflie's predicted pixel flow, converted back to rad/s with dt * Npix / theta_pix
    px = (DT * spec.npix / spec.theta_pix) * np.array([v_b[0] * r22 / z - w[1], v_b[1] * r22 / z + w[0]])
    np.testing.assert_allclose(out.raw, px / (DT * spec.npix / spec.theta_pix), rtol=1e-12)
    np.testing.assert_allclose(out.flow, v_b[:2] * r22 / z, rtol=1e-12)
    assert out.valid and out.reason == ""
    assert spec.theta_pix == pytest.approx(2 * math.sin(math.radians(21)))


def test_pure_rotation_gives_zero_derotated_flow():
    s = AnalyticFlowSensor(noise=FlowNoise.off(), rng=0)
    w = np.array([1.2, -0.7, 0.3])
    out = s.measure(np.zeros(3), 1.0, 1.0, w, w, DT)
    assert np.abs(out.raw).max() > 0.5  # the raw flow sees the rotation
    np.testing.assert_allclose(out.flow, 0.0, atol=1e-12)


def test_drift_model_validity_quantisation_and_scale():
    spec = FlowDeckSpec()
    m = FlowDriftModel(spec, FlowNoise(scale_error=0.04, noise_counts=0.0, outlier_prob=0.0), rng=1)
    s = m.apply(np.array([0.5, -0.3]), np.zeros(2), DT, distance=1.0)
    assert s.valid
    np.testing.assert_allclose(s.counts, np.round(np.array([0.5, -0.3]) * 1.04 * spec.counts_per_rad(DT)))
    assert np.all(s.counts == np.round(s.counts))  # whole counts
    assert not m.apply(np.array([0.5, 0.0]), np.zeros(2), DT, distance=0.05).valid  # below 0.08 m
    fast = m.apply(np.array([7.5, 0.0]), np.zeros(2), DT, distance=1.0)
    assert not fast.valid and "maximum rate" in fast.reason
    assert not m.apply(np.zeros(2), np.zeros(2), DT, distance=1.0, quality=0.2).valid  # low texture


def test_drift_model_is_seeded_and_scale_error_is_a_few_percent():
    a = FlowDriftModel(noise=FlowNoise(), rng=7)
    b = FlowDriftModel(noise=FlowNoise(), rng=7)
    xs = [a.apply(np.array([0.3, 0.1]), np.zeros(2), DT, 1.0).flow for _ in range(50)]
    ys = [b.apply(np.array([0.3, 0.1]), np.zeros(2), DT, 1.0).flow for _ in range(50)]
    np.testing.assert_array_equal(xs, ys)
    scales = [FlowDriftModel(rng=k).scale_error for k in range(200)]
    assert 0.02 < np.std(scales) < 0.04  # "a few percent" per flight
    # white noise: 2 counts at 0.1 px per count
    m = FlowDriftModel(noise=FlowNoise(scale_error=0.0, quantise=False, outlier_prob=0.0), rng=3)
    counts = np.array([m.apply(np.zeros(2), np.zeros(2), DT, 1.0).counts for _ in range(4000)])
    assert counts.std() == pytest.approx(2.0, rel=0.05)


def test_analytic_low_texture_drops_samples():
    s = AnalyticFlowSensor(noise=FlowNoise(), rng=2)
    valid = [s.measure(np.array([0.3, 0, 0]), 1, 1, np.zeros(3), np.zeros(3), DT, texture_quality=q).valid
             for q in (0.5,) * 400]
    assert 0.2 < np.mean(valid) < 0.8  # degraded: some dropped, some kept
    assert not any(s.measure(np.zeros(3), 1, 1, np.zeros(3), np.zeros(3), DT, texture_quality=0.1).valid
                   for _ in range(50))


def test_bad_flow_noise_is_refused():
    with pytest.raises(ConfigError):
        FlowDriftModel(noise=FlowNoise(outlier_prob=1.5))


# ---------------------------------------------------------------- rendered flow on synthetic images
def _noise_image(seed=0, size=256):
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur((rng.random((size, size)) * 255).astype(np.float32), (0, 0), 1.5)
    return cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)


def _shifted(big, sx, sy):
    m = np.float32([[1, 0, sx], [0, 1, sy]])  # content moves by (+sx right, +sy down)
    return cv2.warpAffine(big, m, big.shape[::-1], flags=cv2.INTER_LINEAR)[96:160, 96:160]


@pytest.mark.parametrize("shift", [(0.4, 0.0), (0.0, -0.7), (1.5, 1.0), (3.0, -2.0)])
def test_rendered_flow_measures_known_image_shifts(shift):
    # camera frame = body frame (x right, y up in the image): content moving right = ground moving +x
    s = RenderedFlowSensor(np.eye(3), fovy_deg=42.0, size=64, noise=FlowNoise.off(), blur_sigma=0.0)
    big = _noise_image()
    raw, derot, quality = s.track(_shifted(big, 0, 0), _shifted(big, *shift), np.zeros(3), DT)
    np.testing.assert_allclose(raw, shift, atol=0.02 + 0.01 * np.abs(shift).max())
    assert quality > 0.9
    sample = s.measure(_shifted(big, 0, 0), np.zeros(3), DT, 1.0)
    assert not sample.valid and sample.reason == "first frame"
    sample = s.measure(_shifted(big, *shift), np.zeros(3), DT, 1.0)
    # deck convention: ground moving +x in the body frame (image right) is negative x flow
    np.testing.assert_allclose(sample.raw, [-shift[0] / s.focal / DT, shift[1] / s.focal / DT], rtol=0.02, atol=0.05)


def test_rendered_flow_rejects_a_blank_image():
    s = RenderedFlowSensor(np.eye(3), noise=FlowNoise.off())
    flat = np.full((64, 64), 128, np.uint8)
    s.measure(flat, np.zeros(3), DT, 1.0)
    out = s.measure(flat, np.zeros(3), DT, 1.0)
    assert not out.valid and out.quality < 0.1


# ---------------------------------------------------------------- rendered flow in MuJoCo
@pytest.fixture(scope="module")
def hover_scene():
    scene = build_scene(None, 1, starts=np.array([[0.0, 0.0, 1.0]]))
    return scene


def _fly_camera(scene, texture_scene=None, speed=0.5, rock_deg=0.0, height=1.0, n=120):
    """Move the drone kinematically (no physics) and run the rendered sensor; per-sample errors."""
    sc = texture_scene or scene
    m, d = sc.model, sc.data
    cam = DownwardCamera.for_drone(m, d, 0)
    fs = RenderedFlowSensor(relative_rotation(m, "imu0", "down_cam0"), cam.fovy_deg, 64, noise=FlowNoise.off())
    qa = int(sc.qpos_adr[0])
    cam_id = cam.cam_id
    amp = math.radians(rock_deg)
    r_prev = None
    est, true, raw, quality = [], [], [], []
    for k in range(n):
        t = k * DT
        eul = [amp * math.sin(2 * math.pi * 1.0 * t), amp * math.sin(2 * math.pi * 0.7 * t + 1.0), 0.0]
        q = np.zeros(4)
        mujoco.mju_euler2Quat(q, np.array(eul), "xyz")
        d.qpos[qa:qa + 3] = [speed * t, 0.2, height]
        d.qpos[qa + 3:qa + 7] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        rot = d.site_xmat[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "imu0")].reshape(3, 3).copy()
        gyro = np.zeros(3) if r_prev is None else Rotation.from_matrix(r_prev.T @ rot).as_rotvec() / DT
        r_prev = rot
        h_cam = d.cam_xpos[cam_id][2]
        s = fs.measure(cam.render_gray(), gyro, DT, h_cam / rot[2, 2])
        quality.append(s.quality)
        if s.valid:
            est.append(s.flow * h_cam / rot[2, 2])  # derotated flow -> body velocity
            true.append((rot.T @ np.array([speed, 0.0, 0.0]))[:2])
            raw.append(s.raw)
    cam.close()
    return np.array(est), np.array(true), np.array(raw), np.array(quality)


def test_rendered_flow_speed_within_5_percent_at_1m_and_half_metre_per_second(hover_scene):
    est, true, _, quality = _fly_camera(hover_scene, speed=0.5)
    assert len(est) >= 110 and quality[1:].mean() > 0.9
    speed = np.linalg.norm(est.mean(0))
    assert speed == pytest.approx(0.5, rel=0.05)
    assert abs(est[:, 1].mean()) < 0.01  # no cross-track flow


def test_rendered_flow_derotation_while_rocking_5_degrees(hover_scene):
    est, true, raw, _ = _fly_camera(hover_scene, speed=0.5, rock_deg=5.0)
    err = np.linalg.norm(est - true, axis=1)
    assert err.max() < 0.05
    # the rotation is large in the raw flow: derotation did real work
    raw_err = np.linalg.norm(raw * 0.987 - true, axis=1)
    assert raw_err.max() > 0.2


def test_rendered_flow_pure_rotation_is_removed(hover_scene):
    est, true, raw, _ = _fly_camera(hover_scene, speed=0.0, rock_deg=5.0, n=80)
    assert np.abs(raw).max() > 0.3
    assert np.linalg.norm(est, axis=1).max() < 0.05


def test_low_texture_floor_rejects_rendered_samples(hover_scene):
    low = build_scene(None, 1, starts=np.array([[0.0, 0.0, 1.0]]), floor_texture="low")
    est, _, _, quality = _fly_camera(hover_scene, texture_scene=low, speed=0.5, n=40)
    good, _, _, q_good = _fly_camera(hover_scene, speed=0.5, n=40)
    assert len(est) <= 0.2 * len(good)
    assert quality[1:].mean() < 0.5 * q_good[1:].mean()


def test_camera_renders_64x64_grey(hover_scene):
    m, d = hover_scene.model, hover_scene.data
    cam = DownwardCamera.for_drone(m, d, 0)
    img = cam.render_gray()
    cam.close()
    assert img.shape == (64, 64) and img.dtype == np.uint8 and img.std() > 10  # textured floor in view
    np.testing.assert_allclose(relative_rotation(m, "imu0", "down_cam0"), np.eye(3), atol=1e-9)
    with pytest.raises(ConfigError):
        DownwardCamera(m, d, "no_such_camera")


# ---------------------------------------------------------------- IMU and rangefinder
def test_imu_noise_off_reads_mujoco_and_rest_is_plus_g():
    scene = build_scene(None, 1)
    m, d = scene.model, scene.data
    for _ in range(200):
        mujoco.mj_step(m, d)  # settle on the floor
    imu = Imu.for_drone(m, d, 0, ImuNoise.off())
    g, a = imu.read(0.002)
    np.testing.assert_allclose(a, [0, 0, 9.81], atol=0.05)
    np.testing.assert_allclose(g, 0.0, atol=1e-3)
    np.testing.assert_array_equal(a, d.sensordata[scene.sensor_adr("accel", 0)])


def test_imu_white_noise_and_bias_random_walk_statistics():
    n = ImuNoise()
    dt = 0.002
    model = ImuNoiseModel(ImuNoise.white_only(), rng=0)
    g = np.array([model.sample(np.zeros(3), np.zeros(3), dt)[0] for _ in range(8000)])
    assert g.std() == pytest.approx(n.gyro_density / math.sqrt(dt), rel=0.05)
    assert np.abs(g.mean()) < 5 * g.std() / math.sqrt(len(g))
    # bias random walk: variance of the bias grows linearly, walk^2 * t
    walk = ImuNoise(gyro_density=0, accel_density=0, gyro_bias_sigma=0, accel_bias_sigma=0)
    ends = []
    for k in range(120):
        model = ImuNoiseModel(walk, rng=100 + k)
        for _ in range(250):  # 0.5 s
            model.sample(np.zeros(3), np.zeros(3), dt)
        ends.append(model.accel_bias)  # bias at the latest sample
    assert np.std(ends) == pytest.approx(walk.accel_bias_walk * math.sqrt(0.5), rel=0.15)


def test_rangefinder_noise_law_and_limits():
    law = RangeNoise()
    assert law.sigma(1.0) == pytest.approx(0.0025, rel=0.05)
    assert law.sigma(4.0) == pytest.approx(0.2025, rel=0.01)
    assert law.sigma(3.0) > 4 * law.sigma(2.0)  # steep past 2.5 m
    m = RangeNoiseModel(law, rng=0)
    d = np.array([m.apply(1.0).distance for _ in range(3000)])
    assert d.std() == pytest.approx(0.0025, rel=0.08) and d.mean() == pytest.approx(1.0, abs=2e-4)
    assert not m.apply(4.5).valid and not m.apply(float("inf")).valid


def test_rangefinder_reads_height_in_mujoco():
    scene = build_scene(None, 1, starts=np.array([[0.0, 0.0, 1.0]]))
    rf = Rangefinder.for_drone(scene.model, scene.data, 0, RangeNoise.off())
    s = rf.read()
    assert s.valid and s.distance == pytest.approx(1.0 - 0.013, abs=1e-6)  # sensor 13 mm below the IMU
    high = build_scene(None, 1, starts=np.array([[0.0, 0.0, 4.5]]))
    assert not Rangefinder.for_drone(high.model, high.data, 0).read().valid
