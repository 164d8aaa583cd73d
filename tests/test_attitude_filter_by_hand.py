"""The complementary (Mahony) attitude filter by hand (estimation/attitude_filter.py), noise-free.

Expected values come from the filter's equations as the module docstring states them (sensfusion6.c):
v = R^T e_z, e = (a / |a|) x v, i += Ki e dt, w = gyro + Kp e + i, R <- R exp([w dt]x). A believed roll phi
of a level drone gives e = (-sin phi, 0, 0), so with Ki = 0 the roll obeys phi' = -Kp sin phi, solved exactly
by tan(phi / 2) = tan(phi0 / 2) exp(-Kp t); with a gyro bias b the small-angle system phi' = b - Kp phi + I,
I' = -Ki phi is solved with a matrix exponential. Gains: Kp 0.4 /s, Ki 0.001 /s^2 (firmware TWO_KP_DEF / 2,
TWO_KI_DEF / 2).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from viper_sim.errors import ConfigError
from viper_sim.estimation.attitude_filter import (
    ComplementaryAttitudeFilter,
    ComplementaryGains,
    G,
    tilt_error,
    tilt_error_bound,
    yaw_error,
)

UP = np.array([0.0, 0.0, G])  # a level drone at rest reads +g along body z


def _rot(axis, angle):
    return Rotation.from_euler(axis, angle).as_matrix()


def _run(f, seconds, dt=0.002, gyro=(0.0, 0.0, 0.0), accel=UP):
    for _ in range(int(round(seconds / dt))):
        f.step(np.array(gyro, float), dt, None if accel is None else np.array(accel, float))
    return f.rot


def _roll(r):
    return math.atan2(r[2, 1], r[2, 2])


def _pitch(r):
    return math.asin(-r[2, 0])


def test_gains_are_the_firmware_figures_and_bounded():
    g = ComplementaryGains()
    assert (g.kp, g.ki) == (0.4, 0.001)
    assert ComplementaryAttitudeFilter(np.eye(3)).gains == g
    ComplementaryGains(kp=1e3, ki=0.0)  # the closed ends
    with pytest.raises(ConfigError, match="kp"):
        ComplementaryGains(kp=1000.1)
    with pytest.raises(ConfigError, match="ki"):
        ComplementaryGains(ki=-1e-6)


def test_the_start_attitude_and_quaternion_convention():
    r0 = _rot("z", math.pi / 2)
    f = ComplementaryAttitudeFilter(r0)
    np.testing.assert_allclose(f.rot, r0, atol=1e-12)
    np.testing.assert_allclose(f.quaternion, [math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)], atol=1e-12)


@pytest.mark.parametrize("axis, rate", [("x", 0.7), ("y", -0.4), ("z", 1.3)])
def test_gyro_alone_integrates_a_constant_rate_exactly(axis, rate):
    f = ComplementaryAttitudeFilter(np.eye(3))
    gyro = {"x": (rate, 0, 0), "y": (0, rate, 0), "z": (0, 0, rate)}[axis]
    _run(f, 1.0, dt=0.01, gyro=gyro, accel=None)  # no accelerometer: no correction
    np.testing.assert_allclose(f.rot, _rot(axis, rate * 1.0), atol=1e-12)
    assert f.integral == [0.0, 0.0, 0.0]


def test_rates_are_body_rates_the_rotation_composes_on_the_right():
    # yawed 90 deg, then a roll rate about body x: R0 Rx(a), not Rx(a) R0 (body x is world y here)
    r0 = _rot("z", math.pi / 2)
    f = ComplementaryAttitudeFilter(r0)
    _run(f, 0.5, dt=0.01, gyro=(0.6, 0.0, 0.0), accel=None)
    np.testing.assert_allclose(f.rot, r0 @ _rot("x", 0.3), atol=1e-12)
    assert not np.allclose(f.rot, _rot("x", 0.3) @ r0, atol=1e-3)


def test_a_tiny_rate_step_is_first_order_and_stays_a_rotation():
    f = ComplementaryAttitudeFilter(np.eye(3))
    f.step(np.array([1e-13, 0.0, 0.0]), 0.01, None)
    np.testing.assert_allclose(f.rot, np.eye(3), atol=1e-14)
    _run(f, 2.0, dt=0.01, gyro=(0.3, -0.2, 0.9), accel=None)
    np.testing.assert_allclose(f.rot @ f.rot.T, np.eye(3), atol=1e-12)
    assert np.linalg.norm(f.quaternion) == pytest.approx(1.0, abs=1e-14)


@pytest.mark.parametrize("phi0", [0.3, -0.5, 1.0])
def test_a_believed_roll_decays_as_tan_half_angle_times_exp_minus_kp_t(phi0):
    f = ComplementaryAttitudeFilter(_rot("x", phi0), ComplementaryGains(kp=0.4, ki=0.0))
    t = 2.5
    _run(f, t, dt=0.001)
    expect = 2 * math.atan(math.tan(phi0 / 2) * math.exp(-0.4 * t))
    assert _roll(f.rot) == pytest.approx(expect, rel=2e-3)
    assert abs(_pitch(f.rot)) < 1e-9 and abs(yaw_error(f.rot, np.eye(3))) < 1e-9  # the other axes untouched


def test_a_believed_pitch_decays_too_and_the_rate_is_kp():
    for kp in (0.4, 2.0):
        f = ComplementaryAttitudeFilter(_rot("y", 0.2), ComplementaryGains(kp=kp, ki=0.0))
        _run(f, 1.0, dt=0.001)
        assert _pitch(f.rot) == pytest.approx(2 * math.atan(math.tan(0.1) * math.exp(-kp)), rel=2e-3)


def test_the_correction_is_about_the_true_up_in_a_yawed_frame():
    # yawed 60 deg and believing 0.2 rad of roll about its own x: the tilt shrinks, the heading is kept
    r0 = _rot("z", math.pi / 3) @ _rot("x", 0.2)
    f = ComplementaryAttitudeFilter(r0, ComplementaryGains(kp=0.4, ki=0.0))
    _run(f, 2.5, dt=0.001)
    truth = _rot("z", math.pi / 3)
    assert tilt_error(f.rot, truth) == pytest.approx(2 * math.atan(math.tan(0.1) * math.exp(-1.0)), rel=2e-3)
    assert abs(yaw_error(f.rot, truth)) < 1e-3


def test_the_accelerometer_is_normalised_its_magnitude_does_not_matter():
    a = ComplementaryAttitudeFilter(_rot("x", 0.3))
    b = ComplementaryAttitudeFilter(_rot("x", 0.3))
    _run(a, 1.0, accel=UP)
    _run(b, 1.0, accel=UP * 7.0)
    np.testing.assert_allclose(a.rot, b.rot, atol=1e-12)
    c = ComplementaryAttitudeFilter(_rot("x", 0.3))
    _run(c, 1.0, accel=(0.0, 0.0, 0.002))  # just above the free-fall threshold of 1e-3 m/s^2: still corrects
    np.testing.assert_allclose(c.rot, a.rot, atol=1e-9)
    d = ComplementaryAttitudeFilter(_rot("x", 0.3))
    _run(d, 1.0, accel=(0.0, 0.0, 0.0009))  # below it: free fall, the gyro alone
    np.testing.assert_allclose(d.rot, _rot("x", 0.3), atol=1e-12)


def test_a_tilted_accelerometer_reading_is_followed():
    # the filter believes level; the accelerometer says up is tilted by 0.2 rad of roll (a = R^T g)
    truth = _rot("x", 0.2)
    f = ComplementaryAttitudeFilter(np.eye(3), ComplementaryGains(kp=0.4, ki=0.0))
    _run(f, 2.5, dt=0.001, accel=truth.T @ UP)
    # the error angle, 0.2 rad at the start, decays as tan(err / 2) = tan(0.1) exp(-Kp t)
    assert _roll(f.rot) == pytest.approx(0.2 - 2 * math.atan(math.tan(0.1) * math.exp(-1.0)), rel=3e-3)


def _bias_response(b, kp, ki, t):
    """Small-angle roll and integral of phi' = b - Kp phi + I, I' = -Ki phi from rest: (phi(t), I(t))."""
    a = np.array([[-kp, 1.0, b], [-ki, 0.0, 0.0], [0.0, 0.0, 0.0]])
    x = expm(a * t) @ np.array([0.0, 0.0, 1.0])
    return x[0], x[1]


@pytest.mark.parametrize("t", [2.5, 20.0, 300.0])
def test_a_known_gyro_bias_is_held_to_b_over_kp_and_the_integral_slowly_takes_it(t):
    b = 0.01  # rad/s on x: the gyro reads +0.01 while the drone is level and still
    f = ComplementaryAttitudeFilter(np.eye(3))
    _run(f, t, dt=0.01, gyro=(b, 0.0, 0.0))
    phi, integral = _bias_response(b, 0.4, 0.001, t)
    assert _roll(f.rot) == pytest.approx(phi, rel=0.01)  # positive: the bias rolls the belief its way
    assert f.integral[0] == pytest.approx(integral, rel=0.01)  # negative: it cancels the bias
    assert f.integral[1] == 0.0 and abs(f.integral[2]) < 1e-9
    if t == 20.0:
        assert 0.9 * b / 0.4 < _roll(f.rot) < b / 0.4  # the standing error b / Kp, eaten into by Ki
    if t == 300.0:
        assert _roll(f.rot) < 0.6 * b / 0.4 and f.integral[0] < -0.4 * b


def test_without_ki_the_bias_error_stands_at_asin_b_over_kp():
    b = 0.02
    f = ComplementaryAttitudeFilter(np.eye(3), ComplementaryGains(kp=0.4, ki=0.0))
    _run(f, 30.0, dt=0.01, gyro=(0.0, b, 0.0))  # on y: a pitch
    assert _pitch(f.rot) == pytest.approx(math.asin(b / 0.4), rel=1e-3)
    assert f.integral == [0.0, 0.0, 0.0]


def test_a_z_gyro_bias_turns_the_heading_unchecked_no_magnetometer():
    f = ComplementaryAttitudeFilter(np.eye(3))
    _run(f, 10.0, dt=0.01, gyro=(0.0, 0.0, 0.003))
    assert yaw_error(f.rot, np.eye(3)) == pytest.approx(0.03, rel=1e-9)
    assert tilt_error(f.rot, np.eye(3)) < 1e-12


def test_tilt_error_and_yaw_error_by_hand():
    assert tilt_error(_rot("x", 0.2), np.eye(3)) == pytest.approx(0.2)
    assert tilt_error(_rot("y", -0.3), np.eye(3)) == pytest.approx(0.3)
    assert tilt_error(_rot("z", 1.0), np.eye(3)) == pytest.approx(0.0, abs=1e-12)  # yaw ignored
    assert tilt_error(np.diag([1.0, -1.0, -1.0]), np.eye(3)) == pytest.approx(math.pi)  # upside down
    assert yaw_error(_rot("z", 0.5), _rot("z", 0.2)) == pytest.approx(0.3)  # estimate minus truth
    assert yaw_error(_rot("z", 0.2), _rot("z", 0.5)) == pytest.approx(-0.3)
    assert yaw_error(_rot("z", 3.0), _rot("z", -3.0)) == pytest.approx(6.0 - 2 * math.pi)  # wrapped
    assert yaw_error(_rot("z", -3.0), _rot("z", 3.0)) == pytest.approx(2 * math.pi - 6.0)


def test_tilt_error_bound_by_hand():
    # per axis: b / Kp + b_a / g + 4 n / sqrt(2 Kp) = 0.01 + 0.01 + 4 x 2e-4 / sqrt(0.8); sqrt(2) x that
    per_axis = 0.004 / 0.4 + 0.0981 / 9.81 + 4 * 2e-4 / math.sqrt(0.8)
    assert tilt_error_bound(0.004, 2e-4, accel_bias=0.0981) == pytest.approx(math.sqrt(2) * per_axis)
    # the lean: min(Kp T, 1) x |a_h| / g: 0.4 x 1 s x 0.1 = 0.04 rad; a long move saturates at 0.1
    assert tilt_error_bound(0.0, 0.0, horizontal_accel=0.981, accel_duration_s=1.0) == pytest.approx(0.04)
    assert tilt_error_bound(0.0, 0.0, horizontal_accel=0.981, accel_duration_s=5.0) == pytest.approx(0.1)
    assert tilt_error_bound(0.0, 1e-3, sigmas=2.0) == pytest.approx(math.sqrt(2) * 2e-3 / math.sqrt(0.8))
    g = ComplementaryGains(kp=1.0, ki=0.0)
    assert tilt_error_bound(0.01, 0.0, g) == pytest.approx(math.sqrt(2) * 0.01)
    with pytest.raises(ConfigError, match="kp > 0"):
        tilt_error_bound(0.01, 0.0, ComplementaryGains(kp=0.0))


def _reference_mahony(r0, gyros, accels, dt, kp, ki):
    """The docstring's equations with matrices: v = R^T e_z, e = a_hat x v, i += Ki e dt, R <- R expm([w dt]x)."""
    r, i = np.array(r0, float), np.zeros(3)
    for gyro, a in zip(gyros, accels):
        v = r.T @ np.array([0.0, 0.0, 1.0])
        e = np.cross(a / np.linalg.norm(a), v)
        i = i + ki * e * dt
        w = (gyro + kp * e + i) * dt
        r = r @ expm(np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]))
    return r, i


def test_large_errors_on_every_axis_match_the_equations_written_with_matrices():
    # believes 0.5 rad of roll while the accelerometer says 0.5 rad of pitch, turning and biased: every term of
    # e, including its z part (a_x v_y - a_y v_x), and every axis of the integral acts
    rng = np.random.default_rng(3)
    n, dt, kp, ki = 300, 0.01, 0.8, 0.05
    gyros = 0.3 * rng.standard_normal((n, 3)) + [0.05, -0.02, 0.1]
    accels = np.array([_rot("y", 0.5).T @ UP + 0.5 * rng.standard_normal(3) for _ in range(n)])
    f = ComplementaryAttitudeFilter(_rot("x", 0.5), ComplementaryGains(kp=kp, ki=ki))
    for gyro, a in zip(gyros, accels):
        f.step(gyro, dt, a)
    r, i = _reference_mahony(_rot("x", 0.5), gyros, accels, dt, kp, ki)
    np.testing.assert_allclose(f.rot, r, atol=1e-9)
    np.testing.assert_allclose(f.integral, i, atol=1e-12)
