"""The flow-deck model by hand (estimation/flow_sensor.py): units, axes, derotation, noise, validity boundaries.

Every expected value is worked out here from the PMW3901 figures and the Crazyflie convention the module's
docstring states (raw_x = v_bx R22 / z - omega_y, raw_y = v_by R22 / z + omega_x; one count = 0.1 px;
counts per rad/s = dt Npix / theta_pix / 0.1 with theta_pix = 2 sin(aperture / 2)), not read off the code.
Statistical checks draw many seeded samples and hold them to exact binomial / chi-square bounds at a
one-in-a-million false-alarm level, so they can fail only when the law is wrong.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from scipy import stats
from scipy.spatial.transform import Rotation

from viper_sim.errors import ConfigError
from viper_sim.estimation.flow_sensor import (
    AnalyticFlowSensor,
    FlowDeckSpec,
    FlowDriftModel,
    FlowNoise,
    RenderedFlowSensor,
    _rodrigues,
    rotation_flow,
)

DT = 0.01
ALPHA = 1e-6  # false-alarm level of every statistical bound below


def _cpr(dt=DT, npix=35, aperture_deg=42.0, px_per_count=0.1):
    """Counts per rad/s in one sample: (dt s) x (rad/s) = rad, / (theta_pix rad per Npix px) -> px, / 0.1 px."""
    return dt * rad_to_px(npix, aperture_deg) / px_per_count


def rad_to_px(npix, aperture_deg):
    return npix / (2.0 * math.sin(math.radians(aperture_deg) / 2.0))


def _binom_ok(k, n, p):
    lo, hi = stats.binom.ppf(ALPHA / 2, n, p), stats.binom.isf(ALPHA / 2, n, p)
    return lo <= k <= hi


def _chi2_var_ok(x, sigma):
    """Sample variance of x (mean known to be 0) against sigma^2: sum x^2 / sigma^2 ~ chi2(n)."""
    n = x.size
    s = float(np.sum(x ** 2)) / sigma ** 2
    return stats.chi2.ppf(ALPHA / 2, n) <= s <= stats.chi2.isf(ALPHA / 2, n)


# ---------------------------------------------------------------- the deck's figures and their units
def test_deck_defaults_are_the_pmw3901_figures():
    s = FlowDeckSpec()
    assert (s.npix, s.aperture_deg, s.rate_hz, s.min_height, s.max_rate, s.px_per_count) == (
        35, 42.0, 100.0, 0.08, 7.0, 0.1)
    # theta_pix = 2 sin(21 deg) = 0.71674 (chord of the 42 deg aperture), not the arc 0.733 nor sin(42 deg)
    assert s.theta_pix == pytest.approx(0.7167358990906005, rel=1e-12)
    # 10 ms, 35 px over 0.7167 rad, 0.1 px per count: 0.01 * 35 / 0.71674 / 0.1 = 4.8832 counts per rad/s
    assert s.counts_per_rad(0.01) == pytest.approx(4.883249191844338, rel=1e-12)
    assert s.counts_per_rad(0.02) == pytest.approx(2 * s.counts_per_rad(0.01), rel=1e-12)  # linear in dt
    wide = FlowDeckSpec(npix=30, aperture_deg=60.0, px_per_count=0.5)
    assert wide.theta_pix == pytest.approx(1.0, rel=1e-12)  # 2 sin(30 deg)
    assert wide.counts_per_rad(0.1) == pytest.approx(0.1 * 30 / 1.0 / 0.5, rel=1e-12)  # = 6


@pytest.mark.parametrize("kw, word", [
    (dict(npix=0), "npix"), (dict(aperture_deg=0.0), "aperture_deg"), (dict(aperture_deg=180.0), "aperture_deg"),
    (dict(rate_hz=0.0), "rate_hz"), (dict(min_height=-0.01), "min_height"), (dict(max_rate=0.0), "max_rate"),
    (dict(px_per_count=0.0), "px_per_count"),
])
def test_deck_figures_out_of_range_are_refused(kw, word):
    with pytest.raises(ConfigError, match=word):
        FlowDeckSpec(**kw)


def test_deck_figures_at_the_closed_ends_are_accepted():
    FlowDeckSpec(npix=1, aperture_deg=179.9, min_height=0.0)
    FlowDeckSpec(aperture_deg=0.1)


def test_noise_defaults_and_presets():
    n = FlowNoise()
    assert (n.scale_sigma, n.scale_error, n.noise_counts, n.quantise, n.outlier_prob, n.outlier_counts,
            n.min_quality, n.good_quality) == (0.03, None, 2.0, True, 0.005, (10.0, 25.0), 0.35, 0.7)
    off = FlowNoise.off()
    assert (off.scale_sigma, off.scale_error, off.noise_counts, off.quantise, off.outlier_prob,
            off.min_quality, off.good_quality) == (0.0, 0.0, 0.0, False, 0.0, 0.0, 0.0)
    w = FlowNoise.white_only()
    assert w.noise_counts == 2.0 and w == FlowNoise(scale_sigma=0.0, scale_error=0.0, noise_counts=2.0,
                                                    quantise=False, outlier_prob=0.0, min_quality=0.0,
                                                    good_quality=0.0)
    assert FlowNoise.white_only(3.5).noise_counts == 3.5


def test_noise_quality_thresholds_cross_rule():
    FlowNoise(min_quality=0.5, good_quality=0.5)  # equal is allowed
    with pytest.raises(ConfigError, match="good_quality"):
        FlowNoise(min_quality=0.5, good_quality=0.49)
    with pytest.raises(ConfigError, match="outlier_prob"):
        FlowNoise(outlier_prob=-0.01)
    FlowNoise(outlier_prob=1.0)
    with pytest.raises(ConfigError, match="noise_counts"):
        FlowNoise(noise_counts=-1.0)


# ---------------------------------------------------------------- the analytic deck model: axes, signs, units
def test_rotation_flow_is_minus_q_plus_p():
    np.testing.assert_array_equal(rotation_flow(np.array([0.3, -0.7, 5.0])), [0.7, 0.3])
    np.testing.assert_array_equal(rotation_flow(np.array([0.0, 0.0, 2.0])), [0.0, 0.0])  # yaw: no flow at centre


@pytest.mark.parametrize("v, r22, z, w, expect", [
    # forward 1 m/s at 2 m, level: 0.5 rad/s on x only
    ((1.0, 0.0, 0.0), 1.0, 2.0, (0.0, 0.0, 0.0), (0.5, 0.0)),
    # sideways (body +y) 0.3 m/s at 0.5 m: +0.6 rad/s on y only
    ((0.0, 0.3, -0.2), 1.0, 0.5, (0.0, 0.0, 0.0), (0.0, 0.6)),
    # tilted: R22 = 0.8 shrinks it (the floor point under the lens is further away)
    ((1.0, -1.0, 0.0), 0.8, 1.0, (0.0, 0.0, 0.0), (0.8, -0.8)),
    # pitch rate q = +0.4 adds -0.4 to x; roll rate p = -0.25 adds -0.25 to y; yaw rate nothing
    ((0.0, 0.0, 0.0), 1.0, 1.0, (-0.25, 0.4, 3.0), (-0.4, -0.25)),
    ((0.2, 0.1, 0.0), 1.0, 0.4, (0.1, 0.2, 0.0), (0.5 - 0.2, 0.25 + 0.1)),
])
def test_ideal_raw_flow_by_hand(v, r22, z, w, expect):
    raw = AnalyticFlowSensor.ideal_raw(np.array(v), r22, z, np.array(w))
    np.testing.assert_allclose(raw, expect, rtol=1e-12, atol=1e-15)


def test_analytic_measure_noise_off_returns_raw_and_velocity_flow():
    s = AnalyticFlowSensor(noise=FlowNoise.off(), rng=0)
    out = s.measure(np.array([0.6, -0.3, 0.0]), 1.0, 1.5, np.array([0.2, 0.1, 0.0]),
                    np.array([0.2, 0.1, 0.0]), DT, texture_quality=0.9)
    np.testing.assert_allclose(out.raw, [0.4 - 0.1, -0.2 + 0.2], atol=1e-12)
    np.testing.assert_allclose(out.flow, [0.4, -0.2], atol=1e-12)
    assert out.valid and out.reason == "" and not out.outlier
    assert out.quality == 0.9 and out.dt == DT
    np.testing.assert_allclose(out.counts, np.array([0.3, 0.0]) * _cpr(), atol=1e-12)


def test_derotation_uses_the_measured_gyro_so_its_bias_shows_in_flow():
    s = AnalyticFlowSensor(noise=FlowNoise.off(), rng=0)
    w_true = np.array([0.5, -0.2, 0.1])
    bias = np.array([0.03, -0.05, 0.2])
    out = s.measure(np.zeros(3), 1.0, 1.0, w_true, w_true + bias, DT)
    # flow = rot(w_true) - rot(w_true + b) = -rot(b) = (b_y, -b_x)
    np.testing.assert_allclose(out.flow, [-0.05, -0.03], atol=1e-12)


def test_validity_distance_is_height_over_r22():
    s = AnalyticFlowSensor(noise=FlowNoise.off(), rng=0)
    # 7 cm above the floor, tilted to R22 = 0.8: the lens looks along 0.07 / 0.8 = 8.75 cm >= 8 cm
    assert s.measure(np.zeros(3), 0.8, 0.07, np.zeros(3), np.zeros(3), DT).valid
    low = s.measure(np.zeros(3), 1.0, 0.079, np.zeros(3), np.zeros(3), DT)
    assert not low.valid and low.reason == "below minimum height"
    # tilted to R22 = 0.9 at 7.3 cm: 8.11 cm, valid; at 7.1 cm: 7.89 cm, not
    assert s.measure(np.zeros(3), 0.9, 0.073, np.zeros(3), np.zeros(3), DT).valid
    assert not s.measure(np.zeros(3), 0.9, 0.071, np.zeros(3), np.zeros(3), DT).valid


# ---------------------------------------------------------------- the drift model: scale, counts, boundaries
def test_scale_error_multiplies_counts_and_raw_but_not_the_rotation():
    m = FlowDriftModel(noise=FlowNoise(scale_error=-0.1, noise_counts=0.0, quantise=False, outlier_prob=0.0), rng=0)
    assert m.scale_error == -0.1
    s = m.apply(np.array([1.0, -2.0]), np.array([0.3, 0.4]), DT, distance=1.0)
    np.testing.assert_allclose(s.counts, np.array([0.9, -1.8]) * _cpr(), rtol=1e-12)
    np.testing.assert_allclose(s.raw, [0.9, -1.8], rtol=1e-12)
    np.testing.assert_allclose(s.flow, [0.9 - 0.3, -1.8 - 0.4], rtol=1e-12)


def test_scale_error_is_drawn_from_the_given_generator_when_not_fixed():
    # drawn once per flight: N(0, scale_sigma) from the generator given (a Generator or a seed)
    for seed in (0, 11):
        expect = np.random.default_rng(seed).normal(0.0, 0.05)
        assert FlowDriftModel(noise=FlowNoise(scale_sigma=0.05), rng=seed).scale_error == pytest.approx(expect)
        gen = np.random.default_rng(seed)
        assert FlowDriftModel(noise=FlowNoise(scale_sigma=0.05), rng=gen).scale_error == pytest.approx(expect)
    assert FlowDriftModel(noise=FlowNoise(scale_sigma=0.05, scale_error=0.02), rng=1).scale_error == 0.02
    # over many flights: std 0.05, mean 0 (chi-square bound on the variance)
    draws = np.array([FlowDriftModel(noise=FlowNoise(scale_sigma=0.05), rng=k).scale_error for k in range(600)])
    assert _chi2_var_ok(draws, 0.05)
    assert abs(draws.mean()) < 5 * 0.05 / math.sqrt(600)


@pytest.mark.parametrize("x, expect", [(2.4, 2.0), (2.6, 3.0), (-2.6, -3.0), (-2.4, -2.0), (0.49, 0.0)])
def test_quantisation_rounds_to_the_nearest_count(x, expect):
    m = FlowDriftModel(noise=FlowNoise(scale_error=0.0, noise_counts=0.0, outlier_prob=0.0), rng=0)
    s = m.apply(np.array([x, -x]) / _cpr(), np.zeros(2), DT, 1.0)
    np.testing.assert_allclose(s.counts, [expect, -expect], atol=1e-12)
    np.testing.assert_allclose(s.raw, np.array([expect, -expect]) / _cpr(), atol=1e-12)


def _exact_spec():
    """A deck whose maximum rate is exactly 7 counts in a 10 ms sample (the same float as counts / cpr)."""
    spec = FlowDeckSpec()
    return FlowDeckSpec(max_rate=7.0 / spec.counts_per_rad(DT))


@pytest.mark.parametrize("counts, valid", [
    ((7.0, 0.0), True), ((0.0, 7.0), True), ((-7.0, -7.0), True),  # exactly the maximum: still tracked
    ((8.0, 0.0), False), ((0.0, -8.0), False), ((-8.0, 3.0), False),  # either axis, either sign
])
def test_maximum_rate_boundary_on_either_axis(counts, valid):
    spec = _exact_spec()
    m = FlowDriftModel(spec, FlowNoise(scale_error=0.0, noise_counts=0.0, outlier_prob=0.0), rng=0)
    s = m.apply(np.array(counts) / spec.counts_per_rad(DT), np.zeros(2), DT, 1.0)
    np.testing.assert_allclose(s.counts, counts)
    assert s.valid is valid
    assert s.reason == ("" if valid else "flow above maximum rate")


def test_the_rate_limit_is_on_raw_flow_not_on_derotated_flow():
    m = FlowDriftModel(noise=FlowNoise.off(), rng=0)
    # a fast roll: raw 7.5 rad/s, all of it rotation: the sensor has lost track even though flow is 0
    s = m.apply(np.array([7.5, 0.0]), np.array([7.5, 0.0]), DT, 1.0)
    assert not s.valid and s.reason == "flow above maximum rate"
    # 6.9 rad/s raw, derotated to 13.8 (rotation -6.9): still valid
    s = m.apply(np.array([6.9, 0.0]), np.array([-6.9, 0.0]), DT, 1.0)
    assert s.valid and s.flow[0] == pytest.approx(13.8)


@pytest.mark.parametrize("distance, valid", [
    (0.08, True), (0.0799, False), (0.0, False), (float("nan"), False), (float("inf"), False), (3.9, True)])
def test_minimum_height_boundary_and_non_finite_distances(distance, valid):
    m = FlowDriftModel(noise=FlowNoise.off(), rng=0)
    s = m.apply(np.array([0.1, 0.1]), np.zeros(2), DT, distance)
    assert s.valid is valid
    assert s.reason == ("" if valid else "below minimum height")


def test_reasons_come_in_order_height_rate_texture():
    m = FlowDriftModel(noise=FlowNoise(scale_error=0.0, noise_counts=0.0, outlier_prob=0.0, quantise=False), rng=0)
    assert m.apply(np.array([9.0, 0.0]), np.zeros(2), DT, 0.01, quality=0.0).reason == "below minimum height"
    assert m.apply(np.array([9.0, 0.0]), np.zeros(2), DT, 1.0, quality=0.0).reason == "flow above maximum rate"
    assert m.apply(np.array([1.0, 0.0]), np.zeros(2), DT, 1.0, quality=0.34).reason == "low texture"


def test_texture_dropout_is_linear_between_min_and_good_quality():
    nz = FlowNoise(scale_error=0.0, noise_counts=0.0, outlier_prob=0.0, min_quality=0.2, good_quality=0.6)
    n = 4000
    for q, p_drop in ((0.3, 0.75), (0.5, 0.25)):
        m = FlowDriftModel(noise=nz, rng=5)
        out = [m.apply(np.array([0.1, 0.0]), np.zeros(2), DT, 1.0, quality=q) for _ in range(n)]
        dropped = sum(not s.valid for s in out)
        assert _binom_ok(dropped, n, p_drop), (q, dropped)
        assert {s.reason for s in out if not s.valid} == {"low texture dropout"}
    m = FlowDriftModel(noise=nz, rng=5)
    assert all(m.apply(np.zeros(2), np.zeros(2), DT, 1.0, quality=0.6).valid for _ in range(500))  # at good: kept
    # at min_quality itself: p_drop = 1, every sample dropped (as a dropout, not as "low texture")
    assert {m.apply(np.zeros(2), np.zeros(2), DT, 1.0, quality=0.2).reason for _ in range(300)} == {
        "low texture dropout"}
    assert m.apply(np.zeros(2), np.zeros(2), DT, 1.0, quality=0.1999).reason == "low texture"


def test_min_equal_to_good_quality_is_a_hard_threshold():
    m = FlowDriftModel(noise=FlowNoise(scale_error=0.0, noise_counts=0.0, outlier_prob=0.0,
                                       min_quality=0.4, good_quality=0.4), rng=0)
    assert all(m.apply(np.zeros(2), np.zeros(2), DT, 1.0, quality=0.4).valid for _ in range(200))
    assert not m.apply(np.zeros(2), np.zeros(2), DT, 1.0, quality=0.39).valid


def test_white_noise_std_in_counts_per_axis_and_zero_mean():
    n = 6000
    m = FlowDriftModel(noise=FlowNoise.white_only(3.0), rng=21)
    c = np.array([m.apply(np.array([0.2, -0.1]), np.zeros(2), DT, 1.0).counts for _ in range(n)])
    e = c - np.array([0.2, -0.1]) * _cpr()
    for axis in (0, 1):
        assert _chi2_var_ok(e[:, axis], 3.0), axis
        assert abs(e[:, axis].mean()) < 5 * 3.0 / math.sqrt(n)
    assert abs(np.corrcoef(e[:, 0], e[:, 1])[0, 1]) < 5 / math.sqrt(n)  # the axes are independent


def test_flow_sigma_for_the_ekf_is_noise_and_quantisation_in_rad_per_s():
    m = FlowDriftModel(noise=FlowNoise(noise_counts=2.0, quantise=True), rng=0)
    # sqrt(2^2 + 1/12) counts (uniform rounding error has variance 1/12), / 4.8832 counts per rad/s
    assert m.flow_sigma(DT) == pytest.approx(math.sqrt(4.0 + 1.0 / 12.0) / _cpr(), rel=1e-12)
    assert m.flow_sigma(DT) == pytest.approx(0.413806, rel=1e-5)
    m = FlowDriftModel(noise=FlowNoise(noise_counts=2.0, quantise=False), rng=0)
    assert m.flow_sigma(0.02) == pytest.approx(2.0 / _cpr(0.02), rel=1e-12)
    m = FlowDriftModel(noise=FlowNoise(noise_counts=0.0, quantise=True), rng=0)
    assert m.flow_sigma(DT) == pytest.approx(math.sqrt(1.0 / 12.0) / _cpr(), rel=1e-12)


def test_flow_sigma_matches_the_spread_of_quantised_noisy_samples():
    m = FlowDriftModel(noise=FlowNoise(scale_error=0.0, noise_counts=1.0, outlier_prob=0.0), rng=4)
    # an input off the count grid (0.37 count), so the rounding error is spread over a count
    x = np.array([0.37, 0.0]) / _cpr()
    f = np.array([m.apply(x, np.zeros(2), DT, 1.0).flow for _ in range(5000)])
    assert _chi2_var_ok(f[:, 0] - x[0], m.flow_sigma(DT))


def test_outliers_rate_size_and_direction():
    nz = FlowNoise(scale_error=0.0, noise_counts=0.0, quantise=False, outlier_prob=0.1, outlier_counts=(10.0, 25.0),
                   min_quality=0.0, good_quality=0.0)
    m = FlowDriftModel(noise=nz, rng=8)
    n = 5000
    out = [m.apply(np.zeros(2), np.zeros(2), DT, 1.0) for _ in range(n)]
    k = sum(s.outlier for s in out)
    assert _binom_ok(k, n, 0.1)
    assert m.n_outliers == k
    mags = np.array([np.linalg.norm(s.counts) for s in out if s.outlier])
    assert mags.min() >= 10.0 - 1e-9 and mags.max() <= 25.0 + 1e-9
    assert mags.min() < 10.5 and mags.max() > 24.5  # the whole range, uniformly: mean 17.5
    assert abs(mags.mean() - 17.5) < 5 * (15 / math.sqrt(12)) / math.sqrt(k)
    ang = np.array([math.atan2(s.counts[1], s.counts[0]) for s in out if s.outlier])
    hist = np.histogram(ang, bins=4, range=(-math.pi, math.pi))[0]  # every quadrant, about equally
    assert stats.chisquare(hist).pvalue > ALPHA
    assert all(np.all(s.counts == 0) for s in out if not s.outlier)


def test_outlier_prob_zero_and_one():
    nz = FlowNoise(scale_error=0.0, noise_counts=0.0, quantise=False, outlier_prob=1.0, outlier_counts=(4.0, 4.0))
    m = FlowDriftModel(noise=nz, rng=2)
    for _ in range(100):
        s = m.apply(np.zeros(2), np.zeros(2), DT, 1.0)
        assert s.outlier and np.linalg.norm(s.counts) == pytest.approx(4.0)
    assert m.n_outliers == 100
    m = FlowDriftModel(noise=FlowNoise(outlier_prob=0.0), rng=2)
    assert not any(m.apply(np.zeros(2), np.zeros(2), DT, 1.0).outlier for _ in range(2000))
    assert m.n_outliers == 0


def test_an_outlier_in_an_invalid_sample_is_not_counted():
    nz = FlowNoise(scale_error=0.0, noise_counts=0.0, quantise=False, outlier_prob=1.0, outlier_counts=(4.0, 4.0))
    m = FlowDriftModel(noise=nz, rng=2)
    s = m.apply(np.zeros(2), np.zeros(2), DT, distance=0.01)
    assert not s.valid and not s.outlier and m.n_outliers == 0
    s = m.apply(np.zeros(2), np.zeros(2), DT, distance=1.0)
    assert s.valid and s.outlier and m.n_outliers == 1


def test_the_same_seed_replays_and_another_differs():
    def run(seed):
        m = FlowDriftModel(noise=FlowNoise(outlier_prob=0.2), rng=seed)
        return np.array([m.apply(np.array([0.3, 0.1]), np.zeros(2), DT, 1.0, quality=0.5).counts
                         for _ in range(1500)])  # over a block of 1024 draws
    a, b = run(3), run(3)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, run(4))
    # consecutive samples are independent draws, also across the 1024-sample block boundary
    assert len({tuple(r) for r in a[1020:1030]}) > 3


# ---------------------------------------------------------------- the rendered sensor's camera geometry
def test_rendered_sensor_refuses_tiny_frames_and_grids():
    with pytest.raises(ConfigError, match="size=15"):
        RenderedFlowSensor(np.eye(3), size=15)
    with pytest.raises(ConfigError, match="grid=1"):
        RenderedFlowSensor(np.eye(3), grid=1)
    RenderedFlowSensor(np.eye(3), size=16, grid=2)  # the smallest accepted


def test_rendered_sensor_focal_length_centre_and_grid():
    s = RenderedFlowSensor(np.eye(3), fovy_deg=90.0, size=64, grid=8)
    assert s.focal == pytest.approx(32.0)  # half the frame over tan(45 deg)
    assert s.centre == 31.5
    assert s.points.shape == (64, 2)
    ticks = np.linspace(8, 55, 8)  # an 8-pixel margin (max(8, 64 // 8)) keeps the 11x11 window inside
    np.testing.assert_allclose(np.unique(s.points[:, 0]), ticks, atol=1e-5)
    np.testing.assert_allclose(np.unique(s.points[:, 1]), ticks, atol=1e-5)
    big = RenderedFlowSensor(np.eye(3), fovy_deg=60.0, size=128, grid=3)
    assert big.focal == pytest.approx(64.0 / math.tan(math.radians(30.0)))
    np.testing.assert_allclose(np.unique(big.points[:, 0]), [16.0, 63.5, 111.0], atol=1e-5)  # margin 128 // 8


def test_rays_point_down_the_camera_minus_z_with_image_y_up():
    s = RenderedFlowSensor(np.eye(3), fovy_deg=90.0, size=64, grid=2)
    for (u, v), ray in zip(s.points, s._rays):
        assert ray[2] == -1.0
        assert ray[0] == pytest.approx((u - 31.5) / 32.0)  # image right = camera +x
        assert ray[1] == pytest.approx(-(v - 31.5) / 32.0)  # image down = camera -y
    np.testing.assert_allclose(s._project(s._rays * 3.0), s.points, atol=1e-4)  # any point along the ray


def test_rodrigues_is_the_rotation_of_the_rotation_vector():
    for v in ([0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, -0.3, 0.2], [1.0, 2.0, -0.5], [0.0, 0.0, math.pi / 2]):
        np.testing.assert_allclose(_rodrigues(np.array(v)), Rotation.from_rotvec(v).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(_rodrigues(np.array([0.0, 0.0, math.pi / 2])) @ [1, 0, 0], [0, 1, 0], atol=1e-12)


@pytest.mark.parametrize("cam_to_body, disp, expect", [
    # camera = body: image right (+x) motion -> -x flow; image down (+v) -> +y flow
    (np.eye(3), (2.0, 0.0), (-2.0, 0.0)), (np.eye(3), (0.0, 3.0), (0.0, 3.0)),
    # camera x along body y, camera y along body -x (90 deg about z): image right -> -y flow
    (Rotation.from_euler("z", 90, degrees=True).as_matrix(), (2.0, 0.0), (0.0, -2.0)),
    (Rotation.from_euler("z", 90, degrees=True).as_matrix(), (0.0, 3.0), (-3.0, 0.0)),
])
def test_pixel_displacement_to_body_flow(cam_to_body, disp, expect):
    s = RenderedFlowSensor(cam_to_body, fovy_deg=90.0, size=64)
    # du px / focal px = angle (rad) over dt: 2 px / 32 px / 0.01 s = 6.25 rad/s per 2 px
    out = s._disp_to_flow(np.array(disp), DT)
    np.testing.assert_allclose(out, np.array(expect) / 32.0 / DT, atol=1e-12)


def _texture(seed=1, size=64):
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur((rng.random((size, size)) * 255).astype(np.float32), (0, 0), 1.5)
    return cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)


def _rotated_view(img, r_delta, focal, centre):
    """The frame a camera sees after turning by r_delta (camera frame), by hand: pixel p' shows the ray R d'."""
    n = img.shape[0]
    u, v = np.meshgrid(np.arange(n, dtype=np.float64), np.arange(n, dtype=np.float64))
    d = np.stack([(u - centre) / focal, -(v - centre) / focal, -np.ones_like(u)], -1)
    src = d @ r_delta.T  # the same world ray in the old camera frame
    z = -src[..., 2]
    mu = (centre + focal * src[..., 0] / z).astype(np.float32)
    mv = (centre - focal * src[..., 1] / z).astype(np.float32)
    return cv2.remap(img, mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


@pytest.mark.parametrize("gyro", [(0.6, 0.0, 0.0), (0.0, -0.8, 0.0), (0.4, 0.5, 0.0)])
def test_rendered_derotation_removes_a_pure_camera_rotation(gyro):
    s = RenderedFlowSensor(np.eye(3), fovy_deg=42.0, size=64, noise=FlowNoise.off(), blur_sigma=0.0)
    img = _texture()
    r = Rotation.from_rotvec(np.array(gyro) * DT).as_matrix()
    cur = _rotated_view(img, r, s.focal, s.centre)
    raw, derot, quality = s.track(img, cur, np.array(gyro), DT)
    assert quality > 0.9
    # a roll p about camera x moves the image down (+v) by focal * p dt px; a pitch q moves it right (+u)
    expect_raw = s.focal * DT * np.array([-gyro[1], gyro[0]]) * np.array([-1.0, 1.0])
    np.testing.assert_allclose(raw, expect_raw, atol=0.05)
    np.testing.assert_allclose(derot, 0.0, atol=0.05)
    s.measure(img, np.array(gyro), DT, 1.0)
    out = s.measure(cur, np.array(gyro), DT, 1.0)
    assert out.valid
    # the raw flow is the rotation's deck flow (-q, +p); the derotated flow is about zero
    np.testing.assert_allclose(out.raw, rotation_flow(np.array(gyro)), atol=0.05 / s.focal / DT + 0.02)
    np.testing.assert_allclose(out.flow, 0.0, atol=0.05 / s.focal / DT)


def test_rendered_first_frame_rgb_and_reset():
    s = RenderedFlowSensor(np.eye(3), noise=FlowNoise.off())
    rgb = np.repeat(_texture()[..., None], 3, axis=2)
    first = s.measure(rgb, np.zeros(3), DT, 1.0)
    assert not first.valid and first.reason == "first frame" and first.quality == 0.0
    again = s.measure(rgb, np.zeros(3), DT, 1.0)  # an RGB frame is turned grey; no motion: zero flow
    assert again.valid and np.all(np.abs(again.raw) < 0.05)
    s.reset()
    assert s.measure(rgb, np.zeros(3), DT, 1.0).reason == "first frame"


def test_rendered_sample_goes_through_the_drift_model():
    spec = FlowDeckSpec()
    s = RenderedFlowSensor(np.eye(3), noise=FlowNoise.off(), blur_sigma=0.0)
    img = _texture()
    s.measure(img, np.zeros(3), DT, 1.0)
    low = s.measure(img, np.zeros(3), DT, 0.05)  # the drift model's minimum height applies
    assert not low.valid and low.reason == "below minimum height"
    assert spec.min_height == 0.08


def test_the_draws_follow_the_documented_stream():
    # one Generator per flight: the scale error first (when not fixed), then blocks of 1024 samples drawn as
    # standard_normal((1024, 2)) (noise x, y) and random((1024, 4)) (outlier?, size, angle, dropout?)
    nz = FlowNoise(scale_sigma=0.05, noise_counts=1.5, quantise=False, outlier_prob=0.3, outlier_counts=(10.0, 20.0),
                   min_quality=0.0, good_quality=0.0)
    m = FlowDriftModel(noise=nz, rng=12)
    ref = np.random.default_rng(12)
    assert m.scale_error == ref.normal(0.0, 0.05)
    got = np.array([m.apply(np.zeros(2), np.zeros(2), DT, 1.0).counts for _ in range(1030)])

    def block():
        normals, u = ref.standard_normal((1024, 2)), ref.random((1024, 4))
        out = u[:, 0] < 0.3
        mag, ang = 10.0 + 10.0 * u[:, 1], 2 * math.pi * u[:, 2]
        counts = 1.5 * normals + (out * mag)[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)
        return counts, out

    first, out1 = block()
    second, out2 = block()
    np.testing.assert_allclose(got, np.vstack([first, second[:6]]), atol=1e-12)
    assert m.n_outliers == int(out1.sum() + out2[:6].sum())


def test_ideal_raw_at_zero_height_is_finite():
    # the height is floored at 1 um: a drone on the floor gives a huge, finite flow (then invalid, below 8 cm)
    np.testing.assert_allclose(AnalyticFlowSensor.ideal_raw(np.array([1e-6, 0.0, 0.0]), 1.0, 0.0, np.zeros(3)),
                               [1.0, 0.0])
    s = AnalyticFlowSensor(noise=FlowNoise.off(), rng=0).measure(np.array([0.1, 0, 0]), 1.0, 0.0, np.zeros(3),
                                                                 np.zeros(3), DT)
    assert not s.valid and s.reason == "below minimum height" and np.all(np.isfinite(s.raw))


def test_rendered_sensor_defaults():
    s = RenderedFlowSensor(np.eye(3))
    assert s.size == 64 and len(s.points) == 64  # 64 px frames, an 8 x 8 grid
    assert s.focal == pytest.approx(32.0 / math.tan(math.radians(21.0)))  # 42 deg vertical field of view
    assert s.fb_threshold == 0.5 and s.blur_sigma == 1.0
    assert s.spec == FlowDeckSpec() and s.model.noise == FlowNoise()


def test_rendered_blank_and_unrelated_frames_are_rejected():
    s = RenderedFlowSensor(np.eye(3), noise=FlowNoise.off(), blur_sigma=0.0)
    flat = np.full((64, 64), 128, np.uint8)
    s.measure(flat, np.zeros(3), DT, 1.0)
    out = s.measure(flat, np.zeros(3), DT, 1.0)
    assert not out.valid and out.reason == "low texture" and out.quality < 0.1
    np.testing.assert_array_equal(out.flow, 0.0)
    # two unrelated noise frames: LK finds something, the forward-backward check throws most of it out
    _, _, q = s.track(_texture(1), _texture(2), np.zeros(3), DT)
    _, _, q_same = s.track(_texture(1), _texture(1), np.zeros(3), DT)
    assert q < 0.5 and q_same == 1.0


# --------------------------------------------------------------------------- fifth session (issue 27's mutation run)
# Written for survivors of the run of 18 December 15:40 (d103116), each checked against its mutant in the kept copy.

def test_the_analytic_sensor_draws_its_scale_error_from_the_generator_given():
    for seed in (0, 11):
        expect = np.random.default_rng(seed).normal(0.0, 0.05)
        s = AnalyticFlowSensor(noise=FlowNoise(scale_sigma=0.05), rng=np.random.default_rng(seed))
        assert s.model.scale_error == pytest.approx(expect)


def test_rendered_samples_keep_their_dt_and_quality_and_rgb_frames_are_grey():
    s = RenderedFlowSensor(np.eye(3), fovy_deg=42.0, size=64, noise=FlowNoise.off(), blur_sigma=0.0)
    assert s.measure(np.full((64, 64), 128, np.uint8), np.zeros(3), DT, 1.0).dt == DT  # the first frame
    blank = s.measure(np.full((64, 64), 128, np.uint8), np.zeros(3), DT, 1.0)  # nothing to track
    assert not blank.valid and blank.reason == "low texture" and blank.dt == DT
    gyro = np.array([0.0, 0.5, 0.0])
    img = _texture().copy()
    img[:, :40] = 128  # a floor half without texture: part of the grid finds nothing to track
    cur = _rotated_view(img, Rotation.from_rotvec(gyro * DT).as_matrix(), s.focal, s.centre)
    quality = s.track(img, cur, gyro, DT)[2]
    s.reset()
    s.measure(img, gyro, DT, 1.0)
    grey = s.measure(cur, gyro, DT, 1.0)
    assert grey.valid and grey.quality == pytest.approx(quality) and quality < 1.0
    # an RGB frame is read as OpenCV's grey of it: channels that differ, compared with the grey frames themselves
    import cv2

    def colour(x):
        return np.dstack([x, x[::-1], np.full_like(x, 40)])

    s.reset()
    s.measure(cv2.cvtColor(colour(img), cv2.COLOR_RGB2GRAY), gyro, DT, 1.0)
    want = s.measure(cv2.cvtColor(colour(cur), cv2.COLOR_RGB2GRAY), gyro, DT, 1.0)
    s.reset()
    s.measure(colour(img), gyro, DT, 1.0)
    rgb = s.measure(colour(cur), gyro, DT, 1.0)
    np.testing.assert_array_equal(rgb.raw, want.raw)
    assert rgb.quality == want.quality
