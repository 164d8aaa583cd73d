"""The tuning reference paths (control/trajectories.py) against positions and timings worked out by hand.

Square of side s centred on each drone's centre, flown counter-clockwise from the corner (-s/2, -s/2):
+x, +y, -x, -y, each side a trapezoid (speed 0.5, accel 1, side 1 m: 2.5 s; see
test_waypoints_by_hand.py), so one lap is 10 s and the path repeats. Figure-eight x = a sin th,
y = a sin(2 th) / 2, a = size / 2: one lap is its arc length / speed (the length is computed here
with scipy's quad), the phase rate ramps from 0 to its cruise value over lead_in = speed / accel,
then th = w (t - lead_in / 2).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad

from viper_sim.control.trajectories import PathReference
from viper_sim.errors import ConfigError


def square(**kw):
    args = dict(path="square", speed=0.5, size=1.0, centres=[[0.0, 0.0, 1.0]])
    args.update(kw)
    return PathReference(**args)


def eight(speed=0.5, size=1.0, accel=1.0):
    return PathReference("figure8", speed, size, [[0.0, 0.0, 1.0]], accel=accel)


def eight_length(size):
    a = size / 2
    return quad(lambda u: a * np.hypot(np.cos(u), np.cos(2 * u)), 0, 2 * np.pi, limit=200, epsabs=1e-13)[0]


# ---------------------------------------------------------------- square


@pytest.mark.parametrize("t, p, v, acc", [
    (0.0, (-0.5, -0.5), (0.0, 0.0), (1.0, 0.0)),
    (0.25, (-0.5 + 0.03125, -0.5), (0.25, 0.0), (1.0, 0.0)),
    (1.25, (0.0, -0.5), (0.5, 0.0), (0.0, 0.0)),
    (2.25, (0.5 - 0.03125, -0.5), (0.25, 0.0), (-1.0, 0.0)),
    (2.5, (0.5, -0.5), (0.0, 0.0), (0.0, 1.0)),
    (3.75, (0.5, 0.0), (0.0, 0.5), (0.0, 0.0)),
    (6.25, (0.0, 0.5), (-0.5, 0.0), (0.0, 0.0)),
    (8.75, (-0.5, 0.0), (0.0, -0.5), (0.0, 0.0)),
    (9.75, (-0.5, -0.5 + 0.03125), (0.0, -0.25), (0.0, 1.0)),
    (11.25, (0.0, -0.5), (0.5, 0.0), (0.0, 0.0)),        # the second lap
    (21.25, (0.0, -0.5), (0.5, 0.0), (0.0, 0.0)),
])
def test_the_square_lap_by_hand(t, p, v, acc):
    r = square()
    assert r.period == pytest.approx(10.0) and r.lead_in == 0.0
    pos, vel, a = r.offset(t)
    assert pos == pytest.approx([*p, 0.0], abs=1e-12)
    assert vel == pytest.approx([*v, 0.0], abs=1e-12)
    assert a == pytest.approx([*acc, 0.0], abs=1e-12)


def test_the_square_is_continuous_through_the_corners_and_the_lap_end():
    r = square()
    for t in (2.5, 5.0, 7.5, 10.0):
        before, after = r.offset(t - 1e-9), r.offset(t + 1e-9)
        assert before[0] == pytest.approx(after[0], abs=1e-8)
        assert np.linalg.norm(before[1]) < 1e-8 and np.linalg.norm(after[1]) < 1e-8   # stops at every corner


def test_the_square_side_time_follows_speed_accel_and_size():
    """Side 3, speed 1, accel 2: 0.5 + 2.5 + 0.5 = 3.5 s; side 0.1 at 0.5 / 1 never cruises: 2 sqrt(0.1) s."""
    assert square(size=3.0, speed=1.0, accel=2.0).period == pytest.approx(4 * 3.5)
    r = square(size=0.1)
    assert r.period == pytest.approx(8 * np.sqrt(0.1))
    assert r.offset(np.sqrt(0.1))[1] == pytest.approx([np.sqrt(0.1), 0.0, 0.0])   # peak speed sqrt(a L) mid-side
    assert square(size=3.0).start_offset() == pytest.approx([-1.5, -1.5, 0.0])


def test_the_setpoint_puts_each_drone_on_its_own_centre_with_the_yaw():
    r = square(centres=[[0.0, 0.0, 1.0], [5.0, -2.0, 1.5]], yaw=0.3)
    sp = r(3.75)
    assert sp.position == pytest.approx(np.array([[0.5, 0.0, 1.0], [5.5, -2.0, 1.5]]), abs=1e-12)
    assert sp.velocity == pytest.approx(np.array([[0.0, 0.5, 0.0]] * 2), abs=1e-12)
    assert sp.acceleration == pytest.approx(np.zeros((2, 3)), abs=1e-12)
    assert sp.yaw == pytest.approx([0.3, 0.3])
    sp = r(0.25)                                   # accelerating along +x: the feed-forward is per drone too
    assert sp.position[1] == pytest.approx([4.53125, -2.5, 1.5])
    assert sp.velocity == pytest.approx(np.array([[0.25, 0.0, 0.0]] * 2), abs=1e-12)
    assert sp.acceleration == pytest.approx(np.array([[1.0, 0.0, 0.0]] * 2), abs=1e-12)


# ---------------------------------------------------------------- figure-eight


@pytest.mark.parametrize("speed, size, accel", [(0.5, 1.0, 1.0), (1.2, 2.5, 3.0)])
def test_the_figure_eight_lap_takes_its_length_over_the_speed(speed, size, accel):
    r = eight(speed, size, accel)
    assert r.lead_in == pytest.approx(speed / accel)
    assert r.period == pytest.approx(eight_length(size) / speed, rel=1e-9)


def test_the_figure_eight_starts_at_rest_at_the_centre_and_ramps_its_phase_rate():
    r = eight()
    w, T, a = 2 * np.pi / r.period, r.lead_in, 0.5
    p, v, acc = r.offset(0.0)
    assert p == pytest.approx([0, 0, 0], abs=1e-15) and v == pytest.approx([0, 0, 0], abs=1e-15)
    assert acc == pytest.approx([a * w / T, a * w / T, 0.0], rel=1e-12)    # th'' = w / T, at th = 0
    th = 0.5 * w * 0.25**2 / T                                             # a quarter second in
    assert r.offset(0.25)[0] == pytest.approx([a * np.sin(th), a * np.sin(2 * th) / 2, 0], rel=1e-12)
    assert r.start_offset() == pytest.approx([0, 0, 0], abs=1e-15)


def test_after_the_lead_in_the_phase_runs_at_the_lap_rate():
    """th = w (t - T / 2): a quarter lap after T / 2 the path is at its far end (a, 0), moving along -y at a w."""
    r = eight()
    w, T, a = 2 * np.pi / r.period, r.lead_in, 0.5
    p, v, acc = r.offset(T / 2 + r.period / 4)
    assert p == pytest.approx([a, 0.0, 0.0], abs=1e-12)
    assert v == pytest.approx([0.0, -a * w, 0.0], abs=1e-12)
    assert acc == pytest.approx([-a * w * w, 0.0, 0.0], abs=1e-12)
    p2 = r.offset(T / 2 + r.period / 4 + 3 * r.period)[0]                  # three laps later: the same place
    assert p2 == pytest.approx(p, abs=1e-9)
    assert r.offset(T / 2 + 3 * r.period / 4)[0] == pytest.approx([-a, 0.0, 0.0], abs=1e-12)


@pytest.mark.parametrize("t", [0.1, 0.3, 0.49, 0.51, 0.8, 2.0, 3.7])
def test_the_figure_eight_feed_forward_is_the_derivative_of_its_position(t):
    r = eight()
    h = 1e-5
    dp = (r.offset(t + h)[0] - r.offset(t - h)[0]) / (2 * h)
    dv = (r.offset(t + h)[1] - r.offset(t - h)[1]) / (2 * h)
    assert r.offset(t)[1] == pytest.approx(dp, abs=1e-8)
    assert r.offset(t)[2] == pytest.approx(dv, abs=1e-6)


def test_the_figure_eight_keeps_the_speed_on_average_after_the_lead_in():
    r = eight(speed=0.7, size=1.6, accel=2.0)
    t = r.lead_in + np.linspace(0.0, r.period, 20001)[:-1]
    speeds = np.array([np.linalg.norm(r.offset(x)[1]) for x in t[::10]])
    assert speeds.mean() == pytest.approx(0.7, rel=1e-6)
    assert speeds.max() > 0.7 > speeds.min() > 0                  # varies along the path, never stops
    z = np.array([r(x).position[0, 2] for x in t[::500]])
    assert z == pytest.approx(np.ones_like(z))


# ---------------------------------------------------------------- refusals


@pytest.mark.parametrize("kw, words", [
    ({"path": "circle"}, "path must be one of ('square', 'figure8'), got 'circle'"),
    ({"speed": 0.0}, "speed and size must be positive"),
    ({"speed": -1.0}, "speed and size must be positive"),
    ({"size": 0.0}, "speed and size must be positive"),
    ({"accel": 0.0}, "path accel must be positive"),
    ({"accel": -2.0}, "path accel must be positive"),
])
def test_bad_paths_are_refused_by_name(kw, words):
    with pytest.raises(ConfigError) as e:
        square(**kw)
    assert words in str(e.value)


# ---------------------------------------------------------------- survivors of the mutation run (fourth session)


def test_the_heading_defaults_to_zero():
    """No ``yaw`` given: every drone holds heading 0 (the signature's default), on both paths."""
    assert square()(3.0).yaw == pytest.approx([0.0], abs=0.0)
    assert PathReference("figure8", 0.5, 1.0, [[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]])(1.0).yaw == pytest.approx(
        [0.0, 0.0], abs=0.0)


def test_the_lead_in_ends_at_exactly_lead_in_and_the_cruise_starts_there():
    """At t = T = lead_in the phase rate has reached w and stays there: the acceleration is the cruise's
    (th'' = 0), as at a corner of the square the next side's value holds (half-open intervals)."""
    r = eight()
    w, T, a = 2 * np.pi / r.period, r.lead_in, 0.5
    th = w * T / 2                                       # 0.5 w T^2 / T = w (T - T / 2)
    p, v, acc = r.offset(T)
    assert p == pytest.approx([a * np.sin(th), a * np.sin(2 * th) / 2, 0.0], rel=1e-12)
    assert v == pytest.approx([a * np.cos(th) * w, a * np.cos(2 * th) * w, 0.0], rel=1e-12)
    assert acc == pytest.approx([-a * np.sin(th) * w**2, -2 * a * np.sin(2 * th) * w**2, 0.0], rel=1e-12)


def test_a_time_just_before_zero_is_the_end_of_the_previous_lap():
    """The square repeats every lap: t = -1e-20 is, to rounding, the lap's end, the start corner at rest
    (t % period gives exactly the period there, so the side index must stay at the last side)."""
    pos, vel, acc = square().offset(-1e-20)
    assert pos == pytest.approx([-0.5, -0.5, 0.0], abs=1e-12)
    assert vel == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)
