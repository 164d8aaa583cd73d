"""The waypoint follower and its trapezoid (control/waypoints.py) against profiles worked out by hand.

Trapezoid, cruise v, acceleration a: accelerating for v / a s over v^2 / 2a m, cruising, braking the
same. v = 0.5 m/s, a = 1 m/s^2: 0.5 s and 0.125 m each way, so a 1 m segment takes
0.5 + 0.75 / 0.5 + 0.5 = 2.5 s. A segment shorter than v^2 / a never cruises: peak speed sqrt(a L),
duration 2 sqrt(L / a) (0.16 m: peak 0.4 m/s, 0.8 s). The follower starts a segment at the drone's
position on its first update, moves on once the reference has arrived (tau >= T) and the drone is
strictly within the acceptance radius (a 3D distance), and starts the next segment from the
waypoint itself at that time.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from viper_sim.control.waypoints import WaypointFollower, trapezoid
from viper_sim.errors import ConfigError
from viper_sim.sim.state import DroneState


def states(*positions, yaw=0.0):
    p = np.array(positions, dtype=float)
    n = len(p)
    x, y, z, w = Rotation.from_euler("z", yaw).as_quat()
    return DroneState(p, np.zeros((n, 3)), np.tile([w, x, y, z], (n, 1)), np.zeros((n, 3)))


# ---------------------------------------------------------------- the trapezoid


@pytest.mark.parametrize("tau, s, sd, sdd", [
    (0.25, 0.5 * 0.25**2, 0.25, 1.0),            # accelerating
    (1.25, 0.125 + 0.5 * 0.75, 0.5, 0.0),        # cruising, half way
    (2.25, 1 - 0.5 * 0.25**2, 0.25, -1.0),       # braking
    (2.5, 1.0, 0.0, 0.0),                        # arrived
    (7.0, 1.0, 0.0, 0.0),                        # stays there
    (-1.0, 0.0, 0.0, 1.0),                       # before the start: at the start, about to accelerate
])
def test_trapezoid_over_a_cruising_segment(tau, s, sd, sdd):
    got = trapezoid(np.array([1.0]), np.array([tau]), 0.5, 1.0)
    assert [float(g[0]) for g in got] == pytest.approx([s, sd, sdd, 2.5], abs=1e-12)


@pytest.mark.parametrize("tau, s, sd, sdd", [
    (0.2, 0.02, 0.2, 1.0), (0.4, 0.08, 0.4, -1.0), (0.6, 0.16 - 0.02, 0.2, -1.0), (0.8, 0.16, 0.0, 0.0)])
def test_trapezoid_over_a_segment_too_short_to_cruise(tau, s, sd, sdd):
    got = trapezoid(np.array([0.16]), np.array([tau]), 0.5, 1.0)
    assert [float(g[0]) for g in got] == pytest.approx([s, sd, sdd, 0.8], abs=1e-12)


def test_trapezoid_durations_for_other_speeds_and_accelerations():
    """v = 1, a = 2: 0.5 s / 0.25 m each way; 3 m -> 0.5 + 2.5 + 0.5 = 3.5 s; 0.5 m exactly
    reaches v (1 s), 0.18 m peaks at 0.6 m/s (0.6 s). Zero length: zero time."""
    _, _, _, T = trapezoid(np.array([3.0, 0.5, 0.18, 0.0]), np.zeros(4), 1.0, 2.0)
    assert T == pytest.approx([3.5, 1.0, 0.6, 0.0], abs=1e-12)
    s, sd, _, _ = trapezoid(np.array([3.0, 0.18]), np.array([1.0, 0.3]), 1.0, 2.0)
    assert s == pytest.approx([0.25 + 0.5, 0.09], abs=1e-12) and sd == pytest.approx([1.0, 0.6], abs=1e-12)


# ---------------------------------------------------------------- one segment


def test_the_reference_runs_from_where_the_drone_is_when_the_follower_starts():
    """Start (1, 2, 1) at t = 10 s, waypoint 1 m away along (0.36, 0.48, 0.8)."""
    d = np.array([0.36, 0.48, 0.8])
    start = np.array([1.0, 2.0, 1.0])
    f = WaypointFollower([[start + d]])
    s = states(start)
    for t, dist, speed, acc in [(10.0, 0.0, 0.0, 1.0), (10.25, 0.03125, 0.25, 1.0), (11.25, 0.5, 0.5, 0.0),
                                (12.25, 0.96875, 0.25, -1.0), (12.5, 1.0, 0.0, 0.0)]:
        sp = f.update(t, s)
        assert sp.position[0] == pytest.approx(start + dist * d, abs=1e-12)
        assert sp.velocity[0] == pytest.approx(speed * d, abs=1e-12)
        assert sp.acceleration[0] == pytest.approx(acc * d, abs=1e-12)
        assert sp.max_speed == pytest.approx([0.5])
    assert not f.done[0]                             # the drone never moved: not within 5 cm


def test_the_defaults_are_half_a_metre_per_second_one_m_s2_and_five_centimetres():
    f = WaypointFollower([[[1.0, 0.0, 1.0]]])
    assert (f.speed, f.accel, f.radius) == (0.5, 1.0, 0.05)
    f.update(0.0, states([0.0, 0.0, 1.0]))
    f.update(2.5, states([1.051, 0.0, 1.0]))
    assert not f.done[0]
    f.update(2.6, states([1.049, 0.0, 1.0]))
    assert f.done[0]


def test_speed_and_accel_shape_the_profile_and_the_limit():
    f = WaypointFollower([[[3.0, 0.0, 1.0]]], speed=1.0, accel=2.0)
    s = states([0.0, 0.0, 1.0])
    sp = f.update(0.0, s)
    assert sp.max_speed == pytest.approx([1.0]) and sp.acceleration[0] == pytest.approx([2.0, 0, 0])
    assert f.update(1.0, s).position[0] == pytest.approx([0.75, 0.0, 1.0])
    assert f.update(3.5, s).position[0] == pytest.approx([3.0, 0.0, 1.0])
    assert f.update(3.25, s).velocity[0] == pytest.approx([0.5, 0.0, 0.0])


# ---------------------------------------------------------------- acceptance


def _at_end_of_first(offset, radius=0.25, t=2.5):
    f = WaypointFollower([[[1.0, 0.0, 1.0], [1.0, 1.0, 1.0]]], acceptance_radius=radius)
    f.update(0.0, states([0.0, 0.0, 1.0]))
    return f, f.update(t, states(np.array([1.0, 0.0, 1.0]) + offset))


@pytest.mark.parametrize("offset, moves_on", [
    ((0.0, 0.0, 0.0), True),
    ((0.0, 0.0, 0.2499), True),
    ((0.0, 0.0, 0.25), False),                   # on the radius: not within it
    ((-0.25, 0.0, 0.0), False),
    ((0.15, 0.0, 0.15), True),                   # 0.21 m away
    ((0.2, 0.2, 0.2), False),                    # each axis within 0.25, the distance 0.35 m is not
])
def test_the_acceptance_radius_is_a_strict_3d_distance(offset, moves_on):
    f, sp = _at_end_of_first(offset)
    assert f.idx[0] == (1 if moves_on else 0)
    # either way the reference is at the waypoint, at rest: moving on, the next segment starts there
    # (not at the drone) at this time
    assert sp.position[0] == pytest.approx([1.0, 0.0, 1.0], abs=1e-12)
    assert sp.velocity[0] == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)
    if moves_on:
        assert sp.acceleration[0] == pytest.approx([0.0, 1.0, 0.0])    # setting off towards (1, 1, 1)


def test_no_moving_on_before_the_reference_has_arrived():
    f, sp = _at_end_of_first((0.0, 0.0, 0.0), t=2.49)
    assert f.idx[0] == 0 and sp.position[0][0] < 1.0


def test_the_second_segment_is_timed_from_the_moment_of_moving_on():
    f, _ = _at_end_of_first((0.0, 0.0, 0.0), t=3.0)
    sp = f.update(3.25, states([1.0, 0.0, 1.0]))
    assert sp.position[0] == pytest.approx([1.0, 0.03125, 1.0], abs=1e-12)
    assert sp.velocity[0] == pytest.approx([0.0, 0.25, 0.0], abs=1e-12)


def test_waypoints_are_flown_in_order_and_done_only_at_the_last():
    wps = [[1.0, 0.0, 1.0], [1.0, 0.16, 1.0], [0.0, 0.16, 1.0]]
    f = WaypointFollower([wps])
    assert not f.done[0]                             # before the first update
    t, visited = 0.0, []
    pos = np.array([0.0, 0.0, 1.0])
    for _ in range(40):
        sp = f.update(t, states(pos))
        pos = sp.position[0]                         # a drone that flies the reference exactly
        visited.append(int(f.idx[0]))
        if f.done[0]:
            break
        t += 0.25
    assert sorted(set(visited)) == [0, 1, 2] and visited == sorted(visited)
    assert f.done[0] and pos == pytest.approx(wps[-1], abs=1e-12)
    # 2.5 s + 0.8 s + 2.5 s of reference, each seen at the next update that lands on or after its end
    assert t == pytest.approx(2.5 + 1.0 + 2.5)
    sp = f.update(t + 5.0, states(pos))              # done: holds the last waypoint
    assert f.done[0] and sp.position[0] == pytest.approx(wps[-1], abs=1e-12)


def test_a_team_pads_short_lists_and_moves_each_drone_on_its_own():
    f = WaypointFollower([[[1.0, 0.0, 1.0]], [[0.0, 1.0, 1.0], [0.0, 2.0, 1.0]], [[2.0, 0.0, 1.0]]])
    f.update(0.0, states([0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [1.0, 0.0, 1.0]))
    # at 2.5 s drones 0 and 1 are at their waypoints, drone 2 lags 0.3 m
    sp = f.update(2.5, states([1.0, 0.0, 1.0], [0.0, 1.0, 1.0], [1.7, 0.0, 1.0]))
    assert list(f.done) == [True, False, False]
    assert list(f.idx) == [0, 1, 0]
    assert sp.position == pytest.approx(np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0], [2.0, 0.0, 1.0]]), abs=1e-12)
    sp = f.update(3.0, states([1.0, 0.0, 1.0], [0.0, 1.0, 1.0], [2.0, 0.0, 1.0]))
    assert list(f.done) == [True, False, True]
    assert sp.position[1] == pytest.approx([0.0, 1.125, 1.0], abs=1e-12)   # 0.5 s into its second segment


def test_a_waypoint_where_the_drone_already_is_is_passed_at_once():
    f = WaypointFollower([[[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]]])
    sp = f.update(4.0, states([0.0, 0.0, 1.0]))
    assert f.idx[0] == 1 and not f.done[0]
    assert sp.position[0] == pytest.approx([0.0, 0.0, 1.0]) and sp.acceleration[0] == pytest.approx([1.0, 0, 0])


# ---------------------------------------------------------------- yaw


def test_fixed_yaw_is_the_start_heading_or_the_given_one():
    f = WaypointFollower([[[1.0, 1.0, 1.0]]])
    assert f.update(0.0, states([0.0, 0.0, 1.0], yaw=0.4)).yaw == pytest.approx([0.4])
    assert f.update(0.5, states([0.0, 0.0, 1.0], yaw=-1.0)).yaw == pytest.approx([0.4])   # held
    f = WaypointFollower([[[1.0, 1.0, 1.0]]], yaw=-0.3)
    assert f.update(0.0, states([0.0, 0.0, 1.0], yaw=0.4)).yaw == pytest.approx([-0.3])


def test_heading_yaw_faces_each_segment_and_keeps_it_on_a_climb():
    wps = [[0.0, 1.0, 1.0], [0.0, 1.0, 2.0], [-1.0, 1.0, 2.0], [-1.0, 0.0, 2.0]]
    f = WaypointFollower([wps], yaw_mode="heading", acceptance_radius=0.01)
    got = [float(f.update(0.0, states([0.0, 0.0, 1.0], yaw=0.2)).yaw[0])]
    for k, t in enumerate([3.0, 6.0, 9.0]):
        got.append(float(f.update(t, states(wps[k])).yaw[0]))
    assert got == pytest.approx([np.pi / 2, np.pi / 2, np.pi, -np.pi / 2])


def test_waypoint_yaw_is_taken_from_the_segment_start():
    wps = np.array([[1.0, 0.0, 1.0, 0.5], [1.0, 1.0, 1.0, -2.0]])
    f = WaypointFollower([wps], yaw_mode="waypoint")
    assert f.update(0.0, states([0.0, 0.0, 1.0], yaw=1.0)).yaw == pytest.approx([0.5])
    assert f.update(1.0, states([0.3, 0.0, 1.0])).yaw == pytest.approx([0.5])
    assert f.update(3.0, states([1.0, 0.0, 1.0])).yaw == pytest.approx([-2.0])


# ---------------------------------------------------------------- refusals


@pytest.mark.parametrize("kwargs, words", [
    ({"yaw_mode": "north"}, "yaw_mode must be one of"),
    ({"speed": 0.0}, "speed must be positive"),
    ({"speed": -1.0}, "speed must be positive"),
    ({"accel": 0.0}, "accel must be positive"),
    ({"acceptance_radius": 0.0}, "acceptance_radius must be positive"),
    ({"yaw_mode": "waypoint"}, "(m, 4)"),
])
def test_bad_settings_are_refused_by_name(kwargs, words):
    with pytest.raises(ConfigError) as e:
        WaypointFollower([[[1.0, 0.0, 1.0]]], **kwargs)
    assert words in str(e.value)


@pytest.mark.parametrize("wps", [np.zeros((0, 3)), np.zeros((2, 2)), np.zeros(3), np.zeros((2, 4))])
def test_bad_waypoint_arrays_are_refused_naming_the_drone(wps):
    with pytest.raises(ConfigError, match=r"waypoints of drone 1 must be an \(m, 3\) array with m >= 1"):
        WaypointFollower([[[1.0, 0.0, 1.0]], wps])


# ---------------------------------------------------------------- survivors of the mutation run (fourth session)


def test_a_segment_just_long_enough_to_cruise_cruises_at_the_speed_limit():
    """v = 0.5, a = 1: 0.125 m to reach v and as much to stop. A 0.3 m side (between 2 and 3 times that)
    cruises 0.05 m at 0.5 m/s: 0.5 + 0.1 + 0.5 = 1.1 s, never faster than 0.5 m/s."""
    taus = np.array([0.25, 0.5, 0.55, 0.6, 0.85, 1.1])
    s, sd, sdd, T = trapezoid(np.full(6, 0.3), taus, 0.5, 1.0)
    assert T == pytest.approx([1.1] * 6, abs=1e-12)
    assert sd == pytest.approx([0.25, 0.5, 0.5, 0.5, 0.25, 0.0], abs=1e-12)
    assert s == pytest.approx([0.03125, 0.125, 0.15, 0.175, 0.3 - 0.03125, 0.3], abs=1e-12)


def test_the_acceleration_phase_scales_with_the_acceleration():
    """a = 2, v = 1 on 3 m: after 0.1 s the reference is 0.5 a t^2 = 0.01 m along at a t = 0.2 m/s."""
    s, sd, sdd, _ = trapezoid(np.array([3.0]), np.array([0.1]), 1.0, 2.0)
    assert (float(s[0]), float(sd[0]), float(sdd[0])) == pytest.approx((0.01, 0.2, 2.0), abs=1e-12)


def test_a_team_pads_a_list_of_two_with_its_last_waypoint():
    f = WaypointFollower([[[1.0, 0.0, 1.0], [2.0, 0.0, 1.0], [3.0, 0.0, 1.0]], [[0.0, 1.0, 1.0], [0.0, 2.0, 1.0]]])
    assert list(f.count) == [3, 2]
    f.update(0.0, states([0.0, 0.0, 1.0], [0.0, 0.0, 1.0]))
    f.update(2.5, states([1.0, 0.0, 1.0], [0.0, 1.0, 1.0]))             # both at their first waypoint
    sp = f.update(5.0, states([2.0, 0.0, 1.0], [0.0, 2.0, 1.0]))         # and at their second
    assert list(f.idx) == [2, 1] and list(f.done) == [False, True]
    assert sp.position[1] == pytest.approx([0.0, 2.0, 1.0], abs=1e-12)
