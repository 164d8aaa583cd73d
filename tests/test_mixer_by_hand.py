"""The mixer (control/mixer.py) against allocations and saturation cases worked out by hand.

The Crazyflie's MJCF (assets/crazyflie2/crazyflie2.xml) puts the rotors at (x, y) = M1 (+a, -a),
M2 (-a, -a), M3 (-a, +a), M4 (+a, +a), a = 0.0325 m, with reaction torque +c, -c, +c, -c per newton,
c = 0.00699 m; up to 0.15 N per motor. A rotor's thrust f along body z at r = (x, y, 0) gives the
torque r x (0, 0, f) = (y f, -x f, 0), so [T, tau_x, tau_y, tau_z] = B f with rows
(1, 1, 1, 1), a (-1, -1, 1, 1), a (-1, 1, 1, -1), c (1, -1, 1, -1). The rows are orthogonal, so
f_i = T / 4 + tau_x y_i / (4 a^2) - tau_y x_i / (4 a^2) + tau_z k_i / (4 c^2).

The saturation cases use a unit airframe (a = c = 1 m, f_max = 1 N: the same signs, round
numbers): the documented priority is roll/pitch kept (scaled down together only if their spread
alone exceeds the motor range), yaw reduced first (to the most that fits), then the collective
shifted until every motor is in range.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from viper_sim.control.mixer import Mixer
from viper_sim.sim.airframe import Airframe, load_airframe

A_CF, C_CF, FMAX_CF, M_CF = 0.0325, 0.00699, 0.15, 0.027
SIGN_Y = np.array([-1.0, -1.0, 1.0, 1.0])      # y_i / a
SIGN_X = np.array([1.0, -1.0, -1.0, 1.0])      # x_i / a
SIGN_K = np.array([1.0, -1.0, 1.0, -1.0])      # yaw coefficient / c


def hand_B(a: float, c: float) -> np.ndarray:
    return np.array([np.ones(4), a * SIGN_Y, -a * SIGN_X, c * SIGN_K])


def hand_inverse(u, a: float, c: float) -> np.ndarray:
    T, tx, ty, tz = u
    return T / 4 + tx * SIGN_Y / (4 * a) - ty * SIGN_X / (4 * a) + tz * SIGN_K / (4 * c)


def unit_mixer(fmax: float = 1.0) -> Mixer:
    af = Airframe("unit", Path("unit.xml"), 1.0, np.ones(3), np.column_stack([SIGN_X, SIGN_Y]), SIGN_K.copy(),
                  fmax, 0.02, 0.01)
    return Mixer(af)


def mix1(m: Mixer, u) -> np.ndarray:
    return m.mix(np.array([u], dtype=float))[0]


def delivered(f, a=1.0, c=1.0) -> np.ndarray:
    return hand_B(a, c) @ f


# ---------------------------------------------------------------- the Crazyflie's allocation


def test_the_crazyflie_allocation_and_its_inverse_from_the_rotor_layout():
    m = Mixer(load_airframe("crazyflie2"))
    assert m.B == pytest.approx(hand_B(A_CF, C_CF), rel=1e-12, abs=1e-15)
    assert m.f_max == FMAX_CF
    u = np.array([0.3, 1e-3, -2e-3, 1e-4])
    assert mix1(m, u) == pytest.approx(hand_inverse(u, A_CF, C_CF), rel=1e-9)


def test_hover_thrust_is_shared_equally():
    m = Mixer(load_airframe("crazyflie2"))
    f = mix1(m, [M_CF * 9.81, 0, 0, 0])
    assert f == pytest.approx(np.full(4, M_CF * 9.81 / 4), rel=1e-12)


@pytest.mark.parametrize("axis, up", [(1, (2, 3)), (2, (1, 2)), (3, (0, 2))])
def test_each_torque_raises_the_motors_that_make_it(axis, up):
    """+tau_x (roll, body x forward): the left motors M3, M4 (y > 0) push harder; +tau_y (pitch):
    the back motors M2, M3 (x < 0); +tau_z: the motors whose reaction torque is +c, M1 and M3."""
    m = Mixer(load_airframe("crazyflie2"))
    hover = M_CF * 9.81
    u = np.array([hover, 0, 0, 0])
    u[axis] = 2e-3 if axis < 3 else 4e-4
    f = mix1(m, u) - hover / 4
    arm = C_CF if axis == 3 else A_CF
    expected = np.full(4, -u[axis] / (4 * arm))
    expected[list(up)] *= -1
    assert f == pytest.approx(expected, rel=1e-9)


def test_x500_spins_the_other_way_round_and_its_mixer_follows():
    """x500: FR and BL (motors 1 and 3) have reaction -0.016 N m per N (its MJCF), so +tau_z raises 2 and 4."""
    af = load_airframe("x500")
    m = Mixer(af)
    a, c = 0.174, 0.016
    B = np.array([np.ones(4), a * SIGN_Y, -a * SIGN_X, -c * SIGN_K])
    assert m.B == pytest.approx(B, rel=1e-12)
    f = mix1(m, [1.3 * 9.81, 0, 0, 0.2])
    assert f - 1.3 * 9.81 / 4 == pytest.approx(0.2 / (4 * c) * -SIGN_K, rel=1e-9)


# ---------------------------------------------------------------- inside the motor range


def test_any_request_that_fits_is_delivered_exactly():
    rng = np.random.default_rng(7)
    m = unit_mixer()
    f_true = rng.uniform(0.0, 1.0, size=(200, 4))
    f_true[0] = [0.0, 1.0, 0.0, 1.0]                                  # both ends of the range fit
    f_true[1] = [1.0, 1.0, 1.0, 1.0]
    f_true[2] = [0.0, 0.0, 0.0, 0.0]
    u = f_true @ hand_B(1, 1).T
    assert m.mix(u) == pytest.approx(f_true, abs=1e-12)


def test_a_row_that_fits_is_untouched_when_another_row_saturates():
    m = unit_mixer()
    fits = np.array([0.2, 0.4, 0.6, 0.8])
    u = np.array([hand_B(1, 1) @ fits, [10.0, 0, 0, 0]])
    f = m.mix(u)
    assert f[0] == pytest.approx(fits, abs=1e-12)
    assert f[1] == pytest.approx(np.ones(4))


# ---------------------------------------------------------------- saturation priority


def test_too_much_or_negative_collective_gives_full_or_no_thrust():
    m = unit_mixer()
    assert mix1(m, [5.0, 0, 0, 0]) == pytest.approx(np.ones(4))
    assert mix1(m, [-1.0, 0, 0, 0]) == pytest.approx(np.zeros(4))


def test_roll_is_kept_and_the_collective_shifted_down():
    """T = 3.6 with roll 0.8: motors 0.9 -/+ 0.2 -> 0.7 and 1.1; the whole set moves down 0.1."""
    m = unit_mixer()
    f = mix1(m, [3.6, 0.8, 0, 0])
    assert f == pytest.approx([0.6, 0.6, 1.0, 1.0], abs=1e-12)
    assert delivered(f) == pytest.approx([3.2, 0.8, 0, 0], abs=1e-12)


def test_pitch_is_kept_and_the_collective_shifted_up():
    """T = 0.4 with pitch 0.8: 0.1 -/+ 0.2 -> -0.1 (front) and 0.3 (back); all move up 0.1."""
    m = unit_mixer()
    f = mix1(m, [0.4, 0, 0.8, 0])
    assert f == pytest.approx([0.0, 0.4, 0.4, 0.0], abs=1e-12)
    assert delivered(f) == pytest.approx([0.8, 0, 0.8, 0], abs=1e-12)


def test_yaw_is_cut_to_the_most_that_fits_next_to_roll():
    """Roll 1.2 -> (-0.3, -0.3, 0.3, 0.3), yaw 1.6 -> s (0.4, -0.4, 0.4, -0.4): the spread
    0.6 + 0.8 s reaches f_max = 1 at s = 1/2. T = 2 fits then: (0.4, 0, 1, 0.6)."""
    m = unit_mixer()
    f = mix1(m, [2.0, 1.2, 0, 1.6])
    assert f == pytest.approx([0.4, 0.0, 1.0, 0.6], abs=1e-12)
    assert delivered(f) == pytest.approx([2.0, 1.2, 0.0, 0.8], abs=1e-12)


def test_yaw_that_does_not_widen_the_spread_is_kept_whole():
    """Roll 1, pitch 1 -> (-0.5, 0, 0.5, 0): the extreme motors M1 and M3 share yaw's sign, so yaw
    0.4 leaves the spread at f_max exactly; all of it is kept and the collective moves down 0.1."""
    m = unit_mixer()
    f = mix1(m, [2.0, 1.0, 1.0, 0.4])
    assert f == pytest.approx([0.0, 0.3, 1.0, 0.3], abs=1e-12)
    assert delivered(f) == pytest.approx([1.6, 1.0, 1.0, 0.4], abs=1e-12)


def test_roll_and_pitch_beyond_the_range_are_scaled_together():
    """Roll 4, pitch 2: (-1.5, -0.5, 1.5, 0.5), spread 3 -> scaled by 1/3 to (-0.5, -1/6, 0.5, 1/6).
    The extremes M1 and M3 share yaw's sign, so yaw 0.4 (0.1 per motor, below 1/6) still fits whole."""
    m = unit_mixer()
    f = mix1(m, [2.0, 4.0, 2.0, 0.0])
    assert f == pytest.approx([0.0, 1 / 3, 1.0, 2 / 3], abs=1e-12)
    assert delivered(f) == pytest.approx([2.0, 4 / 3, 2 / 3, 0.0], abs=1e-12)
    f = mix1(m, [2.0, 4.0, 2.0, 0.4])
    assert f == pytest.approx([0.0, 0.4 / 3, 1.0, 1.4 / 3], abs=1e-12)
    assert delivered(f) == pytest.approx([1.6, 4 / 3, 2 / 3, 0.4], abs=1e-12)


def test_pitch_beyond_the_range_leaves_no_room_for_yaw():
    """Pitch 8: (-2, 2, 2, -2) scaled to (-0.5, 0.5, 0.5, -0.5); yaw y per motor would make the
    spread 1 + 2|y| (one maximum and one minimum motor each way), so all yaw goes."""
    m = unit_mixer()
    for yaw in (0.4, -0.4):
        f = mix1(m, [2.0, 0.0, 8.0, yaw])
        assert f == pytest.approx([0.0, 1.0, 1.0, 0.0], abs=1e-12)


def test_roll_alone_twice_the_range_is_halved():
    m = unit_mixer()
    f = mix1(m, [2.0, 4.0, 0, 0])
    assert f == pytest.approx([0.0, 0.0, 1.0, 1.0], abs=1e-12)


def test_yaw_alone_beyond_the_range_is_cut_to_the_range():
    """Yaw 8 alone: (2, -2, 2, -2) has spread 4; s = 1/4 leaves (0.5, -0.5, ...), T = 2 centres it."""
    m = unit_mixer()
    f = mix1(m, [2.0, 0, 0, 8.0])
    assert f == pytest.approx([1.0, 0.0, 1.0, 0.0], abs=1e-12)


def test_saturation_scales_with_the_motor_range():
    """The same roll case with f_max = 2 and every force doubled: every motor doubles."""
    m = unit_mixer(2.0)
    f = mix1(m, [7.2, 1.6, 0, 0])
    assert f == pytest.approx([1.2, 1.2, 2.0, 2.0], abs=1e-12)
    f = mix1(m, [4.0, 2.4, 0, 3.2])
    assert f == pytest.approx([0.8, 0.0, 2.0, 1.2], abs=1e-12)


def test_any_request_keeps_motors_in_range_and_the_priority_order():
    """Random requests, many saturated: motors in [0, f_max]; roll/pitch delivered times
    k = min(1, f_max / their spread) (both by the same k); yaw a fraction in [0, 1] of the request;
    the collective the nearest to the request that the attitude leaves room for."""
    rng = np.random.default_rng(11)
    m = unit_mixer()
    u = rng.normal(0, 1.5, size=(400, 4))
    u[:, 0] = rng.uniform(-1, 5, size=400)
    f = m.mix(u)
    assert f.min() >= 0.0 and f.max() <= 1.0
    got = f @ hand_B(1, 1).T
    f_rp = u[:, 1:2] * SIGN_Y / 4 - u[:, 2:3] * SIGN_X / 4
    spread_rp = f_rp.max(1) - f_rp.min(1)
    k = np.minimum(1.0, 1.0 / spread_rp)
    assert got[:, 1] == pytest.approx(k * u[:, 1], abs=1e-9)
    assert got[:, 2] == pytest.approx(k * u[:, 2], abs=1e-9)
    frac = got[:, 3] / u[:, 3]
    assert frac.min() >= -1e-9 and frac.max() <= 1 + 1e-9
    # with the attitude part fixed, the collective T ranges over [-4 min(f_att), 4 (1 - max(f_att))]
    f_att = f - f.mean(1, keepdims=True)
    lo, hi = -4 * f_att.min(1), 4 * (1 - f_att.max(1))
    assert got[:, 0] == pytest.approx(np.clip(u[:, 0], lo, hi), abs=1e-9)
    assert (frac < 1 - 1e-9).sum() > 20 and (k < 1).sum() > 20      # the cases were exercised


def test_yaw_that_leaves_the_spread_at_the_full_range_is_kept_whole_on_the_crazyflie():
    """Roll and pitch beyond the range (tau_x > tau_y > 0: M1 lowest, M3 highest, both +c): scaled
    to a spread of exactly f_max, then yaw y per motor with y < (f_max / 2) r / (1 + r), r = tau_y / tau_x,
    moves M1 and M3 alike and they stay the extremes, so the spread stays f_max: every bit of yaw fits,
    whatever the last bit of the float arithmetic says."""
    rng = np.random.default_rng(5)
    m = Mixer(load_airframe("crazyflie2"))
    n = 300
    r = rng.uniform(0.1, 0.9, n)
    tx = rng.uniform(1.2, 3.0, n) * 2 * A_CF * FMAX_CF / (1 + r)      # M3 - M1 = (tau_x + tau_y) / 2a: 1.2-3 f_max
    y = rng.uniform(0.0, 0.5, n) * FMAX_CF / 2 * r / (1 + r)
    for T in (0.3, 0.2):                     # the collective shifted down (top motor at f_max) or up (bottom at 0)
        u = np.column_stack([np.full(n, T), tx, r * tx, 4 * C_CF * y])
        f = m.mix(u)
        got = f @ hand_B(A_CF, C_CF).T
        assert got[:, 3] == pytest.approx(u[:, 3], rel=1e-9, abs=1e-15)
        assert f.max(1) - f.min(1) == pytest.approx(np.full(n, FMAX_CF), rel=1e-12)
        assert f.min() >= 0.0 and f.max() <= FMAX_CF          # exactly: the motor range is a hard limit
