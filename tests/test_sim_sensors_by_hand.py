"""The simulator's sensor models by hand: IMU (sim/imu.py), rangefinder (sim/rangefinder.py), camera (sim/camera.py).

Noise statistics are drawn with a seed over many samples and held to exact chi-square / binomial bounds at a
one-in-a-million false-alarm level; figures come from the datasheets the modules cite (BMI088: gyro 0.014
deg/s/sqrt(Hz), accelerometer 175 ug/sqrt(Hz); the Crazyflie zranger2 driver's law std(d) = 2.5 mm (1 + exp(k (d -
2.5))) with std(4 m) = 0.2 m, so exp(k (d_b - d_a)) = 0.2 / 0.0025 = 80). MuJoCo readings come from drones placed
by hand (mj_forward, no stepping) over a floor or a wall of known height.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from scipy import stats
from scipy.spatial.transform import Rotation

import viper_sim  # noqa: F401  (headless GL before mujoco)
from viper_sim.errors import ConfigError
from viper_sim.maps import OccupancyMap
from viper_sim.sim.camera import DownwardCamera, relative_rotation
from viper_sim.sim.imu import Imu, ImuNoise, ImuNoiseModel
from viper_sim.sim.rangefinder import Rangefinder, RangeNoise, RangeNoiseModel
from viper_sim.sim.scene import build_scene

ALPHA = 1e-6
OFFSET = 0.013  # the rangefinder sits 13 mm below the IMU (assets/crazyflie2)


def _wxyz(rot):
    """A scipy rotation as MuJoCo's quaternion (w, x, y, z); scipy gives (x, y, z, w)."""
    return np.roll(rot.as_quat(), 1)


def _chi2_ok(x, sigma):
    x = np.ravel(x)
    s = float(np.sum(x ** 2)) / sigma ** 2
    return stats.chi2.ppf(ALPHA / 2, x.size) <= s <= stats.chi2.isf(ALPHA / 2, x.size)


def _binom_ok(k, n, p):
    return stats.binom.ppf(ALPHA / 2, n, p) <= k <= stats.binom.isf(ALPHA / 2, n, p)


# ---------------------------------------------------------------- IMU noise figures
def test_imu_defaults_are_the_bmi088_densities():
    n = ImuNoise()
    assert n.gyro_density == pytest.approx(math.radians(0.014), rel=0.01)  # 0.014 deg/s/sqrt(Hz)
    assert n.accel_density == pytest.approx(175e-6 * 9.81, rel=0.01)  # 175 ug/sqrt(Hz)
    assert (n.gyro_bias_walk, n.gyro_bias_sigma, n.accel_bias_walk, n.accel_bias_sigma) == (2e-5, 1e-3, 2e-4, 0.02)
    assert ImuNoise.off() == ImuNoise(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    w = ImuNoise.white_only()
    assert (w.gyro_density, w.accel_density) == (n.gyro_density, n.accel_density)
    assert (w.gyro_bias_walk, w.gyro_bias_sigma, w.accel_bias_walk, w.accel_bias_sigma) == (0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ConfigError, match="gyro_density"):
        ImuNoise(gyro_density=-1e-4)


def test_imu_noise_off_returns_the_truth_exactly():
    m = ImuNoiseModel(ImuNoise.off(), rng=0)
    g, a = np.array([0.1, -0.2, 0.3]), np.array([0.5, 0.0, 9.81])
    for _ in range(1100):  # across a 1024-sample block
        gm, am = m.sample(g, a, 0.002)
        np.testing.assert_array_equal(gm, g)
        np.testing.assert_array_equal(am, a)


def test_imu_white_noise_std_is_density_over_root_dt_per_axis_and_sensor():
    dt = 0.004
    m = ImuNoiseModel(ImuNoise.white_only(), rng=1)
    s = np.array([np.concatenate(m.sample(np.zeros(3), np.zeros(3), dt)) for _ in range(3000)])
    n = ImuNoise()
    sg, sa = n.gyro_density / math.sqrt(dt), n.accel_density / math.sqrt(dt)
    assert m.white_sigma(dt) == pytest.approx((sg, sa))
    for axis in range(3):
        assert _chi2_ok(s[:, axis], sg), axis
        assert _chi2_ok(s[:, 3 + axis], sa), axis
    c = np.corrcoef(s.T)
    assert np.abs(c - np.eye(6)).max() < 5 / math.sqrt(3000)  # six independent channels


def test_only_the_gyro_noise_reaches_the_gyro():
    m = ImuNoiseModel(ImuNoise(0.01, 0.0, 0.0, 0.0, 0.0, 0.0), rng=2)
    for _ in range(50):
        g, a = m.sample(np.zeros(3), np.array([0.0, 0.0, 9.81]), 0.002)
        np.testing.assert_array_equal(a, [0.0, 0.0, 9.81])
        assert np.abs(g).max() > 0
    m = ImuNoiseModel(ImuNoise(0.0, 0.0, 0.0, 0.01, 0.0, 0.0), rng=2)
    g, a = m.sample(np.zeros(3), np.zeros(3), 0.002)
    np.testing.assert_array_equal(g, 0.0)
    assert np.abs(a).max() > 0


def test_switch_on_biases_are_constant_offsets_drawn_per_flight():
    noise = ImuNoise(0.0, 0.0, 2e-3, 0.0, 0.0, 0.05)
    gb, ab = [], []
    for seed in range(200):
        m = ImuNoiseModel(noise, rng=seed)
        g0, a0 = m.sample(np.zeros(3), np.zeros(3), 0.002)
        for _ in range(3):
            g, a = m.sample(np.zeros(3), np.zeros(3), 0.002)  # no walk: the same offset every sample
            np.testing.assert_array_equal(g, g0)
            np.testing.assert_array_equal(a, a0)
        np.testing.assert_array_equal(m.gyro_bias, g0)
        gb.append(g0)
        ab.append(a0)
    assert _chi2_ok(np.array(gb), 2e-3) and _chi2_ok(np.array(ab), 0.05)


def test_bias_walk_increments_have_variance_walk_squared_dt_and_continue_across_blocks():
    dt = 0.002
    m = ImuNoiseModel(ImuNoise(0.0, 1e-3, 0.0, 0.0, 5e-3, 0.0), rng=3)
    gb, ab = [], []
    for _ in range(3000):  # three 1024-sample blocks
        m.sample(np.zeros(3), np.zeros(3), dt)
        gb.append(m.gyro_bias)
        ab.append(m.accel_bias)
    dg, da = np.diff(gb, axis=0), np.diff(ab, axis=0)
    assert _chi2_ok(dg, 1e-3 * math.sqrt(dt)) and _chi2_ok(da, 5e-3 * math.sqrt(dt))
    for axis in range(3):  # the gyro's and the accelerometer's walks are independent draws
        assert abs(np.corrcoef(dg[:, axis], da[:, axis])[0, 1]) < 5 / math.sqrt(len(dg))
    # the block boundaries (samples 1024 and 2048) are ordinary increments: no jump back to the start
    step = 1e-3 * math.sqrt(dt)
    for k in (1023, 2047):
        assert np.abs(dg[k]).max() < 6 * step
    # the bias before any sample is the switch-on one; the reading is truth + bias with no white noise
    fresh = ImuNoiseModel(ImuNoise(0.0, 1e-3, 0.0, 0.0, 5e-3, 0.0), rng=3)
    np.testing.assert_array_equal(fresh.gyro_bias, 0.0)
    g, _ = fresh.sample(np.array([1.0, 2.0, 3.0]), np.zeros(3), dt)
    np.testing.assert_allclose(g, np.array([1.0, 2.0, 3.0]) + fresh.gyro_bias, atol=1e-15)


def test_a_new_sample_period_continues_from_the_bias_reached():
    m = ImuNoiseModel(ImuNoise(0.0, 1e-2, 0.0, 0.0, 0.0, 0.0), rng=4)
    for _ in range(500):
        m.sample(np.zeros(3), np.zeros(3), 0.002)
    before = m.gyro_bias
    assert np.abs(before).max() > 5 * 1e-2 * math.sqrt(0.002)  # it has wandered off zero
    g, _ = m.sample(np.zeros(3), np.zeros(3), 0.01)  # the period changes: a fresh block from the bias reached
    assert np.abs(m.gyro_bias - before).max() < 6 * 1e-2 * math.sqrt(0.01)
    np.testing.assert_allclose(g, m.gyro_bias)


def test_the_same_seed_replays():
    a = ImuNoiseModel(ImuNoise(), rng=9)
    b = ImuNoiseModel(ImuNoise(), rng=np.random.default_rng(9))
    for _ in range(1100):
        ga, aa = a.sample(np.zeros(3), np.zeros(3), 0.002)
        gb, ab = b.sample(np.zeros(3), np.zeros(3), 0.002)
        np.testing.assert_array_equal(ga, gb)
        np.testing.assert_array_equal(aa, ab)


# ---------------------------------------------------------------- IMU in MuJoCo
@pytest.fixture(scope="module")
def scene():
    return build_scene(None, 2, starts=np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]]))


def _place(scene, i, pos, quat=(1.0, 0.0, 0.0, 0.0)):
    qa = int(scene.qpos_adr[i])
    scene.data.qpos[qa:qa + 3] = pos
    scene.data.qpos[qa + 3:qa + 7] = quat
    scene.data.qvel[:] = 0.0
    mujoco.mj_forward(scene.model, scene.data)


def test_imu_names_and_bad_sensors(scene):
    m, d = scene.model, scene.data
    imu = Imu.for_drone(m, d, 1, ImuNoise.off())
    assert imu.site_id == mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "imu1")
    with pytest.raises(ConfigError, match="no sensor named 'gyro7'"):
        Imu.for_drone(m, d, 7)
    with pytest.raises(ConfigError, match="dimension 1, expected 3"):
        Imu(m, d, "range0", "accel0", "imu0")
    with pytest.raises(ConfigError, match="no IMU site named 'nowhere'"):
        Imu(m, d, "gyro0", "accel0", "nowhere")


def test_imu_rotation_is_the_site_attitude(scene):
    r = Rotation.from_euler("xyz", [10, -5, 70], degrees=True)
    _place(scene, 0, (0.0, 0.0, 1.0), _wxyz(r))
    imu = Imu.for_drone(scene.model, scene.data, 0, ImuNoise.off())
    np.testing.assert_allclose(imu.rotation(), r.as_matrix(), atol=1e-9)
    g, a = imu.read(0.002)
    np.testing.assert_array_equal(g, scene.data.sensordata[scene.sensor_adr("gyro", 0)])
    np.testing.assert_array_equal(a, scene.data.sensordata[scene.sensor_adr("accel", 0)])


# ---------------------------------------------------------------- rangefinder law and limits
def test_range_noise_law_by_hand():
    law = RangeNoise()
    assert (law.max_range, law.std_a, law.d_a, law.std_b, law.d_b, law.rate_hz) == (4.0, 0.0025, 2.5, 0.2, 4.0, 40.0)
    assert law.sigma(2.5) == pytest.approx(0.005)  # 2.5 mm x (1 + 1)
    assert law.sigma(4.0) == pytest.approx(0.0025 * (1 + 80))  # 0.2025 m
    assert law.sigma(1.0) == pytest.approx(0.0025 * (1 + 1 / 80))  # exp(k (1 - 2.5)) = 80^-1
    assert law.sigma(3.25) == pytest.approx(0.0025 * (1 + math.sqrt(80)))  # half way: 80^(1/2)
    other = RangeNoise(std_a=0.01, d_a=1.0, std_b=0.04, d_b=3.0)
    assert other.sigma(2.0) == pytest.approx(0.01 * (1 + 2.0))  # 4^(1/2)


def test_range_noise_configuration_rules():
    with pytest.raises(ConfigError, match="d_a and d_b must differ"):
        RangeNoise(d_a=2.0, d_b=2.0)
    with pytest.raises(ConfigError, match="std_a"):
        RangeNoise(std_a=0.0)
    with pytest.raises(ConfigError, match="outlier_prob"):
        RangeNoise(outlier_prob=1.5)
    off = RangeNoise.off()
    assert not off.enabled and off.max_range == 4.0


@pytest.mark.parametrize("d, valid", [
    (0.0, True), (1.0, True), (3.99, True), (4.0 - 2e-9, True),
    (4.0, False), (4.0 - 5e-10, False), (4.5, False), (-0.01, False), (float("inf"), False), (float("nan"), False)])
def test_range_validity_limits(d, valid):
    s = RangeNoiseModel(RangeNoise.off(), rng=0).apply(d)
    assert s.valid is valid
    if valid:
        assert s.distance == d and s.sigma == pytest.approx(RangeNoise().sigma(d))
    else:
        assert math.isnan(s.distance) and s.sigma == math.inf


def test_range_noise_is_gaussian_with_the_law_sigma():
    m = RangeNoiseModel(RangeNoise(), rng=5)
    for d in (1.0, 3.0):
        x = np.array([m.apply(d).distance for _ in range(3000)]) - d
        assert _chi2_ok(x, RangeNoise().sigma(d)), d
        assert abs(x.mean()) < 5 * RangeNoise().sigma(d) / math.sqrt(3000)
    s = m.apply(1.0)
    assert s.valid and s.sigma == pytest.approx(RangeNoise().sigma(1.0)) and not s.outlier


def test_range_readings_are_clamped_at_zero():
    m = RangeNoiseModel(RangeNoise(std_a=0.05, d_a=0.0, std_b=0.1, d_b=4.0), rng=6)
    x = np.array([m.apply(0.0).distance for _ in range(2000)])
    assert x.min() == 0.0
    assert _binom_ok(int((x == 0.0).sum()), 2000, 0.5)  # half the draws fall below 0


def test_range_outliers_rate_and_spread():
    m = RangeNoiseModel(RangeNoise(outlier_prob=0.2), rng=7)
    out = [m.apply(1.0) for _ in range(4000)]
    flagged = [s for s in out if s.outlier]
    assert _binom_ok(len(flagged), 4000, 0.2)
    d = np.array([s.distance for s in flagged])
    assert d.min() >= 0.0 and d.max() < 4.0
    assert stats.kstest(d, stats.uniform(0.0, 4.0).cdf).pvalue > ALPHA  # uniform over the range
    assert all(abs(s.distance - 1.0) < 0.02 for s in out if not s.outlier)
    assert not any(RangeNoiseModel(RangeNoise(), rng=7).apply(1.0).outlier for _ in range(500))


# ---------------------------------------------------------------- rangefinder in MuJoCo
def test_rangefinder_names(scene):
    with pytest.raises(ConfigError, match="no rangefinder sensor named 'gyro0'"):
        Rangefinder(scene.model, scene.data, "gyro0")
    with pytest.raises(ConfigError, match="range5"):
        Rangefinder.for_drone(scene.model, scene.data, 5)
    assert Rangefinder.for_drone(scene.model, scene.data, 1).rate_hz == 40.0


@pytest.mark.parametrize("axis, deg", [("x", 0.0), ("x", 20.0), ("y", -30.0)])
def test_rangefinder_reads_along_the_tilted_body_axis(scene, axis, deg):
    q = _wxyz(Rotation.from_euler(axis, deg, degrees=True))
    _place(scene, 0, (0.0, 0.0, 1.2), q)
    rf = Rangefinder.for_drone(scene.model, scene.data, 0, RangeNoise.off())
    c = math.cos(math.radians(deg))
    # the sensor 13 mm below the IMU along body -z, looking along body -z at the floor z = 0
    assert rf.read().distance == pytest.approx((1.2 - OFFSET * c) / c, abs=1e-6)


def test_rangefinder_sees_a_wall_top_and_nothing_above_its_cutoff():
    free = np.ones((10, 10), bool)
    free[4:7, 4:7] = False  # a 1.2 m block in the middle
    occ = OccupancyMap.from_free(free, cell_size=0.4, origin=(0.2, 0.2))
    sc = build_scene(occ, 1, starts=[[0.6, 0.6, 1.0]], wall_height=0.35)
    _place(sc, 0, (2.2, 2.2, 1.0))  # over the block's centre
    rf = Rangefinder.for_drone(sc.model, sc.data, 0, RangeNoise.off())
    assert rf.read().distance == pytest.approx(1.0 - OFFSET - 0.35, abs=1e-6)
    _place(sc, 0, (0.6, 0.6, 1.0))  # over the floor
    assert rf.read().distance == pytest.approx(1.0 - OFFSET, abs=1e-6)
    _place(sc, 0, (0.6, 0.6, 6.0))  # beyond the 4 m cutoff: invalid
    s = rf.read()
    assert not s.valid and rf.true_distance() == pytest.approx(4.0)  # MuJoCo clamps at the cutoff


# ---------------------------------------------------------------- camera
def test_camera_frame_limits_and_names(scene):
    m, d = scene.model, scene.data
    with pytest.raises(ConfigError, match="at least 16 x 16"):
        DownwardCamera(m, d, "down_cam0", width=15, height=64)
    with pytest.raises(ConfigError, match="at least 16 x 16"):
        DownwardCamera(m, d, "down_cam0", width=64, height=8)
    with pytest.raises(ConfigError, match="exceeds the model's offscreen buffer 640 x 480"):
        DownwardCamera(m, d, "down_cam0", width=641, height=64)
    with pytest.raises(ConfigError, match="no camera named 'up_cam0'"):
        DownwardCamera(m, d, "up_cam0")
    with pytest.raises(ConfigError, match="site 'imu0' and camera 'nope'"):
        relative_rotation(m, "imu0", "nope")


def test_camera_figures_and_fast_settings(scene):
    m, d = scene.model, scene.data
    m.vis.quality.offsamples = 4
    cam = DownwardCamera.for_drone(m, d, 1, width=32, height=16, rate_hz=50.0)
    try:
        assert cam.fovy_deg == 42.0 and cam.name == "down_cam1" and (cam.width, cam.height, cam.rate_hz) == (
            32, 16, 50.0)
        assert m.vis.quality.offsamples == 0 and m.vis.quality.shadowsize == 0  # multisampling and shadows off
        assert cam.render_rgb().shape == (16, 32, 3) and cam.render_gray().shape == (16, 32)
    finally:
        cam.close()


def test_grey_is_integer_itu_601_luma(scene):
    cam = DownwardCamera.for_drone(scene.model, scene.data, 0, width=16, height=16)
    try:
        rgb = np.zeros((16, 16, 3), np.uint8)
        rgb[0, 0] = (255, 0, 0)
        rgb[0, 1] = (0, 255, 0)
        rgb[0, 2] = (0, 0, 255)
        rgb[0, 3] = (255, 255, 255)
        rgb[0, 4] = (100, 50, 200)
        cam.render_rgb = lambda: rgb
        g = cam.render_gray()
        # (77 R + 150 G + 29 B) / 256, rounded down: weights 0.301, 0.586, 0.113 (ITU-R 601: 0.299, 0.587, 0.114)
        assert g.dtype == np.uint8
        assert list(g[0, :5]) == [255 * 77 // 256, 255 * 150 // 256, 255 * 29 // 256, 255,
                                  (100 * 77 + 50 * 150 + 200 * 29) // 256]
    finally:
        cam.close()


def test_relative_rotation_of_a_turned_camera():
    # the camera relative to the IMU site: identity on the Crazyflie; turned 90 deg about body z it is Rz(90)
    sc = build_scene(None, 1, starts=[[0.0, 0.0, 1.0]])
    m = sc.model
    cid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "down_cam0")
    np.testing.assert_allclose(relative_rotation(m, "imu0", "down_cam0"), np.eye(3), atol=1e-9)
    m.cam_quat[cid] = _wxyz(Rotation.from_euler("z", 90, degrees=True))
    np.testing.assert_allclose(relative_rotation(m, "imu0", "down_cam0"),
                               Rotation.from_euler("z", 90, degrees=True).as_matrix(), atol=1e-9)


def test_each_drone_camera_renders_its_own_view():
    sc = build_scene(None, 2, starts=np.array([[0.0, 0.0, 1.0], [1.3, 0.7, 0.6]]))
    ref = mujoco.Renderer(sc.model, 32, 32)
    try:
        ref.update_scene(sc.data, camera="down_cam1")
        want = ref.render()
        ref.update_scene(sc.data, camera="down_cam0")
        other = ref.render()
    finally:
        ref.close()
    cam = DownwardCamera.for_drone(sc.model, sc.data, 1, width=32, height=32)
    try:
        got = cam.render_rgb()
    finally:
        cam.close()
    assert np.abs(want.astype(int) - other.astype(int)).mean() > 5  # the two views differ
    np.testing.assert_array_equal(got, want)


# ---------------------------------------------------------------- survivors of the mutation run (fourth session)
_ONE_CAMERA = """<mujoco><worldbody><body name="b" pos="0 0 1">
  <site name="s"/><camera name="c" euler="0 0 90"/>
</body></worldbody></mujoco>"""


def test_relative_rotation_with_the_site_and_camera_first_in_the_model():
    """Id 0 is a valid MuJoCo id (only -1 means "no such name"): a model whose only site and camera both
    have id 0, the camera turned 90 deg about the body's z, gives Rz(90)."""
    m = mujoco.MjModel.from_xml_string(_ONE_CAMERA)
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "s") == 0
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "c") == 0
    np.testing.assert_allclose(relative_rotation(m, "s", "c"), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)


@pytest.mark.parametrize("width, height", [(640, 16), (16, 480)])
def test_a_frame_exactly_the_offscreen_buffer_size_is_accepted(scene, width, height):
    """The scene's offscreen buffer is 640 x 480: a frame of exactly that width or height fits."""
    cam = DownwardCamera(scene.model, scene.data, "down_cam0", width=width, height=height)
    try:
        assert cam.render_gray().shape == (height, width)
    finally:
        cam.close()
    with pytest.raises(ConfigError, match="exceeds the model's offscreen buffer 640 x 480"):
        DownwardCamera(scene.model, scene.data, "down_cam0", width=16, height=481)


def test_camera_defaults_are_64_x_64_at_100_hz(scene):
    """The module's docstring: 64 x 64 at 100 Hz by default."""
    cam = DownwardCamera(scene.model, scene.data, "down_cam0")
    try:
        assert (cam.width, cam.height, cam.rate_hz) == (64, 64, 100.0)
        assert cam.render_gray().shape == (64, 64)
    finally:
        cam.close()


def test_no_offscreen_context_is_refused_with_the_remedy(scene, monkeypatch):
    def no_context(*args, **kwargs):
        raise mujoco.FatalError("gladLoadGL error")

    monkeypatch.setattr(mujoco, "Renderer", no_context)
    with pytest.raises(ConfigError) as e:
        DownwardCamera(scene.model, scene.data, "down_cam1")
    assert str(e.value) == ("cannot open an offscreen OpenGL context for camera 'down_cam1' (gladLoadGL error); "
                            "without a display set MUJOCO_GL=egl (or import viper_sim before mujoco).")
    assert isinstance(e.value.__cause__, mujoco.FatalError)


# ---------------------------------------------------------------- IMU survivors of the mutation run (fourth session)
_ONE_IMU = """<mujoco><worldbody><body name="b" pos="0 0 1"><geom size="0.05"/>
  <site name="s"/></body></worldbody>
  <sensor><gyro name="g" site="s"/><accelerometer name="a" site="s"/></sensor></mujoco>"""


def test_each_axis_draws_its_own_switch_on_bias():
    """Biases at switch-on are drawn per axis: three independent normals are all equal with probability 0."""
    for seed in range(3):
        m = ImuNoiseModel(ImuNoise(0.0, 0.0, 0.01, 0.0, 0.0, 0.05), rng=seed)
        g, a = m.sample(np.zeros(3), np.zeros(3), 0.001)
        assert g.shape == a.shape == (3,)
        assert len(set(g.tolist())) == 3 and len(set(a.tolist())) == 3


def test_the_reading_carries_the_bias_it_reports_and_continues_it_when_dt_changes():
    """Without white noise a reading is the true value plus the model's bias, with its sign; a change of the
    sample period continues the walk from the bias reached (a first period of exactly 1 s included)."""
    m = ImuNoiseModel(ImuNoise(0.0, 1.0, 0.0, 0.0, 1.0, 0.3), rng=4)
    g, a = m.sample(np.array([0.1, 0.2, 0.3]), np.array([0.0, 0.0, 9.81]), 1.0)
    assert g == pytest.approx(np.array([0.1, 0.2, 0.3]) + m.gyro_bias, abs=1e-12)
    assert a == pytest.approx(np.array([0.0, 0.0, 9.81]) + m.accel_bias, abs=1e-12)
    g1, a1 = m.gyro_bias, m.accel_bias
    assert np.abs(g1).min() > 1e-3                             # one 1 s step of a 1 rad/s^2/sqrt(Hz) walk
    g2, a2 = m.sample(np.zeros(3), np.zeros(3), 1e-16)         # a walk step of 1e-8 from where it was
    assert g2 == pytest.approx(g1, abs=1e-6) and a2 == pytest.approx(a1, abs=1e-6)


def test_the_imu_noise_follows_the_seed_it_is_given():
    sc = build_scene(None, 1, starts=[[0.0, 0.0, 1.0]])
    m, d = sc.model, sc.data
    mujoco.mj_forward(m, d)
    read = [Imu.for_drone(m, d, 0, ImuNoise(), rng=seed).read(0.001) for seed in (5, 5, 6)]
    np.testing.assert_array_equal(read[0][0], read[1][0])
    assert not np.allclose(read[0][0], read[2][0])
    direct = [Imu(m, d, "gyro0", "accel0", "imu0", ImuNoise(), rng=seed).read(0.001) for seed in (5, 6)]
    np.testing.assert_array_equal(direct[0][1], read[0][1])
    assert not np.allclose(direct[0][1], direct[1][1])


def test_an_imu_on_the_models_first_site():
    """Site id 0 is a site: an IMU on a model whose only site is its IMU site, on a body held still (reads +g)."""
    m = mujoco.MjModel.from_xml_string(_ONE_IMU)
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "s") == 0
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    imu = Imu(m, d, "g", "a", "s", ImuNoise.off())
    g, a = imu.read(0.001)
    assert g == pytest.approx([0.0, 0.0, 0.0], abs=1e-9) and a == pytest.approx([0.0, 0.0, 9.81], abs=1e-6)
