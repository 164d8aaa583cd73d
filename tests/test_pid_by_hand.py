"""The cascaded PID's 100 Hz outer loop (control/pid.py) against numbers worked out by hand.

The firmware's structure and the gain file controllers/crazyflie2_pid.yaml, read here as numbers:
position kp 2 (z ki 0.5), velocity kp 25, ki (1, 1, 15), vel_max 1 m/s, tilt limit 20 deg; the xy
velocity PID outputs tilt in degrees, the z one thrust units of 0.0091554 N added to the weight, and
the thrust is divided by cos(tilt). One outer tick is dt = 0.01 s (integrators: sum of error x dt).
The inner (attitude and rate) loop is pinned in test_control_pid_inner.py.
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from viper_sim.control.config import gains_path, make_controller
from viper_sim.control.types import Setpoint
from viper_sim.sim.state import DroneState

G = 9.81
DT = 0.01
THRUST_PER_UNIT = 0.0091554


def controller(**changes):
    """The Crazyflie PID, with some gain-file entries changed (``section.key`` = value)."""
    raw = yaml.safe_load(gains_path("crazyflie2", "pid").read_text())
    for dotted, value in changes.items():
        section, key = dotted.split("__")
        raw[section][key] = value
    return make_controller("crazyflie2", "pid", 1, 0.002, gains=raw)


def state(p=(0.0, 0.0, 1.0), v=(0.0, 0.0, 0.0), yaw=0.0):
    q = Rotation.from_euler("z", yaw).as_quat()       # x, y, z, w
    return DroneState(np.array([p], float), np.array([v], float), np.array([[q[3], q[0], q[1], q[2]]]),
                      np.zeros((1, 3)))


def body_z(q_wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = q_wxyz
    return Rotation.from_quat([x, y, z, w]).as_matrix()[:, 2]


def expected_command(tilt_deg_xy, thrust_units, acc=(0.0, 0.0, 0.0), mass=None):
    """(collective thrust N, body z axis) for a tilt command (deg) and z output (thrust units)."""
    d = np.array([G * np.tan(np.radians(tilt_deg_xy[0])) + acc[0], G * np.tan(np.radians(tilt_deg_xy[1])) + acc[1],
                  G])
    cos_tilt = G / np.linalg.norm(d)
    vert = mass * G + thrust_units * THRUST_PER_UNIT + mass * acc[2]
    return max(vert, 0.0) / cos_tilt, d / np.linalg.norm(d)


def test_one_outer_tick_for_a_known_position_and_velocity_error():
    c = controller()
    assert c.dt_outer == pytest.approx(DT)
    mass = c.airframe.mass
    e_p = np.array([0.1, -0.2, 0.05])
    v = np.array([0.05, 0.0, -0.1])
    c.outer(state(p=np.array([1.0, 2.0, 1.0]) - e_p, v=v), Setpoint.hold([[1.0, 2.0, 1.0]]))
    i_pos = e_p * DT                                               # (0.001, -0.002, 0.0005)
    v_sp = 2.0 * e_p + np.array([0.0, 0.0, 0.5]) * i_pos           # (0.2, -0.4, 0.10025)
    e_v = v_sp - v                                                 # (0.15, -0.4, 0.20025)
    out = 25.0 * e_v + np.array([1.0, 1.0, 15.0]) * e_v * DT       # deg, deg, thrust units
    assert out == pytest.approx([3.7515, -10.004, 5.0362875])
    np.testing.assert_allclose(c.i_pos[0], i_pos, rtol=1e-12)
    np.testing.assert_allclose(c.i_vel[0], e_v * DT, rtol=1e-12)
    thrust, z_axis = expected_command(out[:2], out[2], mass=mass)
    assert c.thrust[0] == pytest.approx(thrust, rel=1e-9)
    np.testing.assert_allclose(body_z(c.q_d[0]), z_axis, atol=1e-12)
    # a second tick at the same errors: the integrators double
    c.outer(state(p=np.array([1.0, 2.0, 1.0]) - e_p, v=v), Setpoint.hold([[1.0, 2.0, 1.0]]))
    np.testing.assert_allclose(c.i_pos[0], 2 * i_pos, rtol=1e-12)


def test_hover_at_the_setpoint_asks_for_the_weight_and_level_attitude():
    c = controller()
    c.outer(state(), Setpoint.hold([[0.0, 0.0, 1.0]]))
    assert c.thrust[0] == pytest.approx(c.airframe.mass * G, rel=1e-12)
    np.testing.assert_allclose(body_z(c.q_d[0]), [0.0, 0.0, 1.0], atol=1e-12)


def test_the_velocity_limit_the_tilt_limit_and_max_speed():
    c = controller()
    mass = c.airframe.mass
    # 5 m east and 3 m up: the position P asks for 10 and 6 m/s, vel_max keeps each axis to 1 m/s
    c.outer(state(p=(0.0, 0.0, 1.0)), Setpoint.hold([[5.0, 0.0, 4.0]]))
    e_v = np.array([1.0, 0.0, 1.0])                                # clamped, drone at rest
    out = 25.0 * e_v + np.array([1.0, 1.0, 15.0]) * e_v * DT       # x: 25.01 deg, over the 20 deg limit
    thrust, z_axis = expected_command([20.0, 0.0], out[2], mass=mass)
    assert c.thrust[0] == pytest.approx(thrust, rel=1e-9)
    np.testing.assert_allclose(body_z(c.q_d[0]), z_axis, atol=1e-12)
    # the integrator still integrates the (unclamped) position error, and the clamped velocity error
    np.testing.assert_allclose(c.i_pos[0], [0.05, 0.0, 0.03], rtol=1e-12)
    np.testing.assert_allclose(c.i_vel[0], e_v * DT, rtol=1e-12)
    # max_speed 0.5 m/s scales the whole velocity command (1, 0, 1) down to norm 0.5
    c = controller()
    sp = Setpoint.hold([[5.0, 0.0, 4.0]])
    sp.max_speed = np.array([0.5])
    c.outer(state(p=(0.0, 0.0, 1.0)), sp)
    v_sp = np.array([1.0, 0.0, 1.0]) * 0.5 / np.sqrt(2.0)
    np.testing.assert_allclose(c.i_vel[0], v_sp * DT, rtol=1e-12)
    out = 25.0 * v_sp + np.array([1.0, 1.0, 15.0]) * v_sp * DT
    thrust, z_axis = expected_command(out[:2], out[2], mass=mass)
    assert c.thrust[0] == pytest.approx(thrust, rel=1e-9)


def test_integrators_stop_at_their_limits():
    c = controller(position__i_limit=[0.004, 0.004, 0.004], velocity__i_limit=[0.01, 0.01, 0.01])
    mass = c.airframe.mass
    e_p = np.array([0.1, 0.0, 0.1])
    for tick in range(1, 11):
        c.outer(state(p=(0.0, 0.0, 1.0) - e_p), Setpoint.hold([[0.0, 0.0, 1.0]]))
        np.testing.assert_allclose(c.i_pos[0], np.minimum(e_p * DT * tick, 0.004), rtol=1e-12)
    # after 10 ticks: i_pos (0.004, 0, 0.004); v_sp = 2 e_p + (0, 0, 0.5 * 0.004)
    v_sp = np.array([0.2, 0.0, 0.202])
    # the velocity integrator: 10 ticks of about 0.2 x 0.01 = 0.002 each would be 0.02: held at 0.01
    np.testing.assert_allclose(c.i_vel[0], [0.01, 0.0, 0.01], rtol=1e-12)
    out = 25.0 * v_sp + np.array([1.0, 1.0, 15.0]) * np.array([0.01, 0.0, 0.01])
    thrust, z_axis = expected_command(out[:2], out[2], mass=mass)
    assert c.thrust[0] == pytest.approx(thrust, rel=1e-9)
    # the limits are symmetric: a negative error stops at -limit
    c = controller(position__i_limit=[0.004, 0.004, 0.004])
    for _ in range(10):
        c.outer(state(p=(0.0, 0.0, 1.0) + e_p), Setpoint.hold([[0.0, 0.0, 1.0]]))
    np.testing.assert_allclose(c.i_pos[0], [-0.004, 0.0, -0.004], rtol=1e-12)


def test_feed_forward_velocity_and_acceleration_and_no_negative_thrust():
    c = controller()
    mass = c.airframe.mass
    sp = Setpoint.hold([[0.0, 0.0, 1.0]])
    sp.velocity = np.array([[0.3, -0.2, 0.0]])
    sp.acceleration = np.array([[2.0, 0.0, 1.0]])
    c.outer(state(), sp)
    e_v = np.array([0.3, -0.2, 0.0])                               # no position error: v_sp = feed-forward
    out = 25.0 * e_v + np.array([1.0, 1.0, 15.0]) * e_v * DT
    thrust, z_axis = expected_command(out[:2], out[2], acc=(2.0, 0.0, 1.0), mass=mass)
    assert c.thrust[0] == pytest.approx(thrust, rel=1e-9)
    np.testing.assert_allclose(body_z(c.q_d[0]), z_axis, atol=1e-12)
    # 3 m above the setpoint and falling fast: the z output is far below minus the weight -> 0 N, not negative
    c = controller()
    c.outer(state(p=(0.0, 0.0, 4.0), v=(0.0, 0.0, 5.0)), Setpoint.hold([[0.0, 0.0, 1.0]]))
    assert c.thrust[0] == 0.0


def test_the_heading_is_the_setpoint_yaw_or_held_from_the_state():
    c = controller()
    sp = Setpoint.hold([[0.0, 0.0, 1.0]], yaw=0.7)
    c.outer(state(yaw=0.2), sp)
    w, x, y, z = c.q_d[0]
    assert Rotation.from_quat([x, y, z, w]).as_euler("ZYX")[0] == pytest.approx(0.7, abs=1e-12)
    c = controller()
    c.outer(state(yaw=-1.1), Setpoint.hold([[0.0, 0.0, 1.0]]))   # no yaw given: hold the drone's own
    w, x, y, z = c.q_d[0]
    assert Rotation.from_quat([x, y, z, w]).as_euler("ZYX")[0] == pytest.approx(-1.1, abs=1e-9)


def test_max_speed_above_the_command_changes_nothing():
    c, ref = controller(), controller()
    sp = Setpoint.hold([[0.2, 0.0, 1.1]])
    sp.max_speed = np.array([5.0])                               # the command (0.4, 0, 0.2) m/s is far below
    c.outer(state(), sp)
    ref.outer(state(), Setpoint.hold([[0.2, 0.0, 1.1]]))
    np.testing.assert_array_equal(c.i_vel, ref.i_vel)
    assert c.thrust[0] == ref.thrust[0]


def inner_ticks(c, angle: float, ticks: int):
    """Inner ticks at a constant attitude error (rotation about body x by ``angle``), hover setpoint."""
    q = np.array([[np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0]])
    s = DroneState(np.zeros((1, 3)), np.zeros((1, 3)), q, np.zeros((1, 3)))
    c.outer(s, Setpoint.hold([[0.0, 0.0, 0.0]], yaw=0.0))
    for _ in range(ticks):
        c.inner(s)


def test_the_rate_limit_and_the_rate_integrator_limit_in_gain_file_degrees():
    # rate_max 30 deg/s: a 0.3 rad roll error asks 10 x 17.2 deg = 172 deg/s of roll rate, held at -30 deg/s
    c = controller(rate__rate_max=[30.0, 30.0, 30.0])
    inner_ticks(c, 0.3, 1)
    assert c._w_sp[0, 0] == pytest.approx(-np.radians(30.0), rel=1e-12)
    # the rate integrator stops at i_limit (33.3 deg/s * s on roll): the rate error stays for 1000 ticks of 2 ms
    c = controller(rate__rate_max=[30.0, 30.0, 30.0])
    inner_ticks(c, 0.3, 1000)
    integral = c._zr_i[0, 0] * c.dt_inner                        # rad/s * s
    assert integral == pytest.approx(-np.radians(33.3), rel=1e-9)


def test_a_1_ms_physics_step_runs_the_inner_loop_every_second_step():
    c = make_controller("crazyflie2", "pid", 1, 0.001)
    assert (c.outer_div, c.inner_div) == (10, 2)
    assert c.dt_outer == pytest.approx(0.01) and c.dt_inner == pytest.approx(0.002)
