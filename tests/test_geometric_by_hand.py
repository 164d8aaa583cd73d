"""The geometric SE(3) controller (control/geometric.py) against Lee, Leok & McClamroch (CDC 2010) by hand.

The law (mass- and inertia-normalised gains, controllers/<airframe>_lee.yaml):
  a = -kx e_p - kv e_v - ki int(e_p) + g e3 + a_d  (e_p = p - p_d, e_v = v - v_d; int e_p dt summed per tick)
  body z of R_d along a, heading the setpoint yaw; T = m a . (R e3)
  M = J (-kR e_R - kOmega Omega) + Omega x J Omega,  e_R = vee(R_d^T R - R^T R_d) / 2.
The Crazyflie's gains read here as numbers: kx 16, kv 8, ki (0, 0, 2), i_limit 0.5, tilt 30 deg, kR
(800, 800, 200), kOmega (50, 50, 25); m 0.027 kg, J (1.66, 1.67, 2.93) e-5 kg m^2 (its MJCF). The law
runs at 500 Hz (one physics step of 2 ms). The torques are read back from the four motor thrusts
through the allocation written out from the rotor layout (see test_mixer_by_hand.py), with every
case chosen inside the motor range. R_d is built here with scipy: the shortest rotation taking
world z onto a, then the yaw about body z.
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
M_CF = 0.027
J_CF = np.array([1.66e-5, 1.67e-5, 2.93e-5])
KR_CF = np.array([800.0, 800.0, 200.0])
KW_CF = np.array([50.0, 50.0, 25.0])
SIGN_Y = np.array([-1.0, -1.0, 1.0, 1.0])
SIGN_X = np.array([1.0, -1.0, -1.0, 1.0])
SIGN_K = np.array([1.0, -1.0, 1.0, -1.0])


def allocation(a: float, c: float) -> np.ndarray:
    return np.array([np.ones(4), a * SIGN_Y, -a * SIGN_X, c * SIGN_K])


B_CF = allocation(0.0325, 0.00699)
B_X500 = allocation(0.174, -0.016)


def lee(airframe="crazyflie2", n=1, dt=0.002, **changes):
    raw = yaml.safe_load(gains_path(airframe, "lee").read_text())
    for dotted, value in changes.items():
        section, key = dotted.split("__")
        raw[section][key] = value
    return make_controller(airframe, "lee", n, dt, gains=raw)


def state(p=(0.0, 0.0, 1.0), v=(0.0, 0.0, 0.0), rot: Rotation | None = None, w=(0.0, 0.0, 0.0)):
    x, y, z, qw = (rot or Rotation.identity()).as_quat()
    return DroneState(np.array([p], float), np.array([v], float), np.array([[qw, x, y, z]]), np.array([w], float))


def hold(p=(0.0, 0.0, 1.0), yaw=0.0, **kw):
    sp = Setpoint.hold([p], yaw)
    for k, v in kw.items():
        setattr(sp, k, None if v is None else np.array([v], float))
    return sp


def wrench(motors, B=B_CF, fmax=0.15):
    assert 0 < motors.min() and motors.max() < fmax   # inside the range: the mixer delivers exactly
    return B @ motors[0]


def desired_rotation(acc, yaw=0.0) -> Rotation:
    b3 = np.asarray(acc, float) / np.linalg.norm(acc)
    axis = np.cross([0.0, 0.0, 1.0], b3)
    s = np.linalg.norm(axis)
    tilt = Rotation.identity() if s < 1e-15 else Rotation.from_rotvec(axis / s * np.arctan2(s, b3[2]))
    return tilt * Rotation.from_euler("z", yaw)


def vee_error(R: Rotation, Rd: Rotation) -> np.ndarray:
    A, D = R.as_matrix(), Rd.as_matrix()
    S = D.T @ A - A.T @ D
    return np.array([S[2, 1], S[0, 2], S[1, 0]]) / 2


def expected_moment(e_R, w=(0.0, 0.0, 0.0), J=J_CF, kR=KR_CF, kW=KW_CF):
    w = np.asarray(w, float)
    return J * (-kR * e_R - kW * w) + np.cross(w, J * w)


# ---------------------------------------------------------------- hover and the thrust


def test_hover_at_the_setpoint_asks_for_the_weight_on_equal_motors():
    c = lee()
    assert c.kind == "lee" and (c.outer_div, c.inner_div) == (1, 1)
    f = c.update(state(), hold())
    assert c.thrust == pytest.approx([M_CF * G], rel=1e-12)
    assert f[0] == pytest.approx(np.full(4, M_CF * G / 4), rel=1e-9)


def test_yawed_hover_with_the_same_setpoint_yaw_needs_no_torque():
    c = lee()
    f = c.update(state(rot=Rotation.from_euler("z", 1.0)), hold(yaw=1.0))
    assert wrench(f) == pytest.approx([M_CF * G, 0, 0, 0], abs=1e-12)


def test_thrust_is_the_force_along_the_tilted_body_z():
    """Rolled 10 deg at the setpoint: F = m g e3, T = m g cos 10 deg; e_R = sin(10 deg) e1."""
    c = lee()
    R = Rotation.from_euler("x", 10, degrees=True)
    f = c.update(state(rot=R), hold())
    assert c.thrust == pytest.approx([M_CF * G * np.cos(np.radians(10))], rel=1e-9)
    e_R = vee_error(R, Rotation.identity())
    assert e_R == pytest.approx([np.sin(np.radians(10)), 0, 0], rel=1e-9)
    assert wrench(f)[1:] == pytest.approx(expected_moment(e_R), rel=1e-6, abs=1e-12)
    assert wrench(f)[1] < 0                       # rolled left (+x rotation): torque back


# ---------------------------------------------------------------- position, velocity, feed-forward


@pytest.mark.parametrize("axis", [0, 1])
def test_a_horizontal_position_error_tilts_towards_the_setpoint(axis):
    """Setpoint 5 cm ahead on x (or y): a = 16 * 0.05 = 0.8 m/s^2 towards it. Level, so T = m g;
    R_d tilts body z towards +x by atan(0.8 / g): +tau_y; towards +y: -tau_x."""
    c = lee()
    p_d = np.array([0.0, 0.0, 1.0])
    p_d[axis] = 0.05
    f = c.update(state(), hold(tuple(p_d)))
    acc = np.array([0.0, 0.0, G])
    acc[axis] = 0.8
    e_R = vee_error(Rotation.identity(), desired_rotation(acc))
    u = wrench(f)
    assert u[0] == pytest.approx(M_CF * G, rel=1e-9)
    assert u[1:] == pytest.approx(expected_moment(e_R), rel=1e-6, abs=1e-12)
    assert (u[2] > 0) if axis == 0 else (u[1] < 0)


def test_a_height_error_adds_thrust_with_this_tick_in_the_integral():
    """10 cm low: a_z = g + 16 * 0.1 + 2 * (0.1 * 0.002)."""
    c = lee()
    f = c.update(state(), hold((0.0, 0.0, 1.1)))
    T = M_CF * (G + 1.6 + 2 * 0.1 * 0.002)
    assert c.thrust == pytest.approx([T], rel=1e-12)
    assert wrench(f) == pytest.approx([T, 0, 0, 0], abs=1e-12)


def test_velocity_error_against_the_setpoint_velocity_or_against_rest():
    c = lee()
    v = (0.05, -0.04, 0.3)
    c.update(state(v=v), hold(velocity=None, acceleration=None))    # no setpoint velocity: e_v = v
    assert c.thrust == pytest.approx([M_CF * (G - 8 * 0.3)], rel=1e-12)
    c.reset()
    c.update(state(v=v), hold(velocity=v))                          # tracking it: no error
    assert c.thrust == pytest.approx([M_CF * G], rel=1e-12)
    c.reset()
    f = c.update(state(v=v), hold(velocity=(0.0, 0.0, 0.1)))        # e_v = (0.05, -0.04, 0.2)
    acc = np.array([-8 * 0.05, 8 * 0.04, G - 8 * 0.2])
    e_R = vee_error(Rotation.identity(), desired_rotation(acc))
    assert wrench(f) == pytest.approx([M_CF * acc[2], *expected_moment(e_R)], rel=1e-6, abs=1e-12)


def test_acceleration_feed_forward_is_added():
    c = lee()
    c.update(state(), hold(acceleration=(0.0, 0.0, 1.5)))
    assert c.thrust == pytest.approx([M_CF * (G + 1.5)], rel=1e-12)
    c.reset()
    f = c.update(state(), hold(acceleration=(-0.5, 0.0, 0.0)))
    e_R = vee_error(Rotation.identity(), desired_rotation([-0.5, 0.0, G]))
    assert wrench(f)[1:] == pytest.approx(expected_moment(e_R), rel=1e-6, abs=1e-12)
    assert wrench(f)[2] < 0


def test_the_tilt_limit_caps_the_angle_at_the_gain_files_30_deg():
    """Setpoint 10 m ahead on x: a_x = 160 is cut to g tan 30 deg."""
    c = lee()
    f = c.update(state(), hold((10.0, 0.0, 1.0)))
    e_R = vee_error(Rotation.identity(), desired_rotation([G * np.tan(np.radians(30)), 0.0, G]))
    assert e_R == pytest.approx([0, -0.5, 0], abs=1e-12)
    assert wrench(f) == pytest.approx([M_CF * G, *expected_moment(e_R)], rel=1e-6, abs=1e-12)
    c.reset()                                         # and 10 cm low as well: the cap is an angle, 30 deg still
    f = c.update(state(), hold((10.0, 0.0, 1.1)))
    az = G + 1.6 + 2 * 0.1 * 0.002
    assert wrench(f) == pytest.approx([M_CF * az, *expected_moment(e_R)], rel=1e-6, abs=1e-12)


def test_the_tilt_limit_keeps_the_direction_of_the_horizontal_demand():
    """Tilt limit 15 deg, setpoint 10 m away along (3, 4)/5: the demand is cut to g tan 15 deg along it."""
    c = lee(position__tilt_limit_deg=15.0)
    f = c.update(state(), hold((6.0, 8.0, 1.0)))
    h = G * np.tan(np.radians(15))
    Rd = desired_rotation([0.6 * h, 0.8 * h, G])
    assert np.degrees(np.arccos(Rd.as_matrix()[2, 2])) == pytest.approx(15.0)
    e_R = vee_error(Rotation.identity(), Rd)
    assert wrench(f) == pytest.approx([M_CF * G, *expected_moment(e_R)], rel=1e-6, abs=1e-12)


def test_a_tilt_just_inside_the_limit_is_not_cut():
    """28 deg asked for, 30 allowed: a = (g tan 28 deg, 0, g) is flown as it is."""
    c = lee()
    ax = G * np.tan(np.radians(28))
    f = c.update(state(), hold(acceleration=(ax, 0.0, 0.0)))
    e_R = vee_error(Rotation.identity(), desired_rotation([ax, 0.0, G]))
    assert e_R[1] == pytest.approx(-np.sin(np.radians(28)))
    assert wrench(f)[2] == pytest.approx(expected_moment(e_R)[1], rel=1e-6)


def test_the_vertical_demand_never_drops_below_a_tenth_of_g():
    c = lee()
    c.update(state(), hold((0.0, 0.0, -9.0)))         # 10 m above the setpoint: a_z = g - 160 -> 0.1 g
    assert c.thrust == pytest.approx([0.1 * M_CF * G], rel=1e-12)


# ---------------------------------------------------------------- attitude and rates


def test_a_heading_error_gives_the_restoring_yaw_torque():
    """Yawed +0.3 rad from the setpoint: e_R = sin(0.3) e3, tau_z = -200 J_z sin 0.3."""
    c = lee()
    f = c.update(state(rot=Rotation.from_euler("z", 0.3)), hold(yaw=0.0))
    assert wrench(f)[1:] == pytest.approx([0, 0, -200 * J_CF[2] * np.sin(0.3)], rel=1e-6, abs=1e-12)


def test_without_a_setpoint_yaw_the_heading_is_held_from_the_first_tick_until_reset():
    c = lee()
    f = c.update(state(rot=Rotation.from_euler("z", 0.3)), hold(yaw=None))
    assert wrench(f)[3] == pytest.approx(0.0, abs=1e-12)
    f = c.update(state(rot=Rotation.from_euler("z", 0.5)), hold(yaw=None))
    assert wrench(f)[3] == pytest.approx(-200 * J_CF[2] * np.sin(0.2), rel=1e-6)
    c.reset()
    f = c.update(state(rot=Rotation.from_euler("z", 0.5)), hold(yaw=None))
    assert wrench(f)[3] == pytest.approx(0.0, abs=1e-12)


def test_body_rates_are_damped_per_axis():
    c = lee()
    w = (0.5, -0.3, 0.2)
    f = c.update(state(w=w), hold())
    assert wrench(f)[1:] == pytest.approx(expected_moment(np.zeros(3), w), rel=1e-6, abs=1e-13)


def test_the_gyroscopic_term_omega_cross_J_omega_on_the_x500():
    """x500: J = (0.01408, 0.01408, 0.026), kOmega (25, 25, 12). Omega = (1, 0, 0.2) rad/s:
    -J kOmega Omega = (-0.352, 0, -0.0624), Omega x J Omega = (0, 0.2 (Jx - Jz), 0) = (0, -0.002384, 0)."""
    c = lee("x500")
    f = c.update(state(w=(1.0, 0.0, 0.2)), hold())
    u = wrench(f, B_X500, 13.0)
    assert u == pytest.approx([1.3 * G, -0.352, -0.002384, -0.0624], rel=1e-9)


# ---------------------------------------------------------------- speed cap and integrator


def test_max_speed_caps_the_velocity_command():
    """1 m behind: v_cmd = (kx / kv) 1 = 2 m/s, capped at 0.5 -> a_x = kv * 0.5 = 4 m/s^2."""
    c = lee()
    f = c.update(state(), hold((1.0, 0.0, 1.0), max_speed=0.5))
    e_R = vee_error(Rotation.identity(), desired_rotation([4.0, 0.0, G]))
    assert wrench(f)[1:] == pytest.approx(expected_moment(e_R), rel=1e-6, abs=1e-12)


def test_max_speed_caps_the_norm_of_command_plus_feed_forward():
    """v_cmd = 2 * (0.05, 0, 0) + (0.2, 0.4, 0) = (0.3, 0.4, 0), |v_cmd| 0.5 capped at 0.25:
    (0.15, 0.2, 0); the drone moves at (0.1, 0, 0): a = 8 * (0.05, 0.2, 0)."""
    c = lee()
    f = c.update(state(v=(0.1, 0.0, 0.0)), hold((0.05, 0.0, 1.0), velocity=(0.2, 0.4, 0.0), max_speed=0.25))
    e_R = vee_error(Rotation.identity(), desired_rotation([0.4, 1.6, G]))
    assert wrench(f)[1:] == pytest.approx(expected_moment(e_R), rel=1e-6, abs=1e-12)


def test_max_speed_above_the_command_is_the_plain_law():
    c = lee()
    f = c.update(state(), hold((0.05, 0.0, 1.1), max_speed=5.0))
    T = M_CF * (G + 1.6 + 2 * 0.1 * 0.002)
    e_R = vee_error(Rotation.identity(), desired_rotation([0.8, 0.0, G + 1.6 + 0.0004]))
    assert c.thrust == pytest.approx([T], rel=1e-12)
    assert wrench(f)[1:] == pytest.approx(expected_moment(e_R), rel=1e-6, abs=1e-12)


def test_the_position_integral_stops_at_its_limit_and_reset_clears_it():
    """ki (0, 0, 2), i_limit 0.01 m s; 20 cm low for 100 ticks of 2 ms: 0.04 m s, held at 0.01."""
    c = lee(position__i_limit=[0.01, 0.01, 0.01])
    s, sp = state(), hold((0.0, 0.0, 1.2))
    for k in range(100):
        c.update(s, sp)
        if k == 9:                                   # 10 ticks: 0.004 m s, still inside
            assert c.thrust == pytest.approx([M_CF * (G + 3.2 + 2 * 0.004)], rel=1e-12)
    assert c.thrust == pytest.approx([M_CF * (G + 3.2 + 2 * 0.01)], rel=1e-12)
    c.reset()
    assert c.steps_done == 0
    c.update(s, sp)
    assert c.thrust == pytest.approx([M_CF * (G + 3.2 + 2 * 0.2 * 0.002)], rel=1e-12)


def test_the_integral_below_the_setpoint_is_negative_and_limited_the_same():
    c = lee(position__i_limit=[0.01, 0.01, 0.01])
    for _ in range(100):
        c.update(state(), hold((0.0, 0.0, 0.8)))      # 20 cm high
    assert c.thrust == pytest.approx([M_CF * (G - 3.2 - 2 * 0.01)], rel=1e-12)


def test_a_1_ms_step_runs_the_law_every_second_step_with_a_2_ms_integral():
    c = lee(dt=0.001)
    assert (c.outer_div, c.inner_div) == (2, 2)
    f0 = c.update(state(), hold((0.0, 0.0, 1.1))).copy()
    f1 = c.update(state(p=(0.0, 0.0, 0.5)), hold((0.0, 0.0, 1.1)))
    assert f1 == pytest.approx(f0)                    # held between ticks
    assert c.thrust == pytest.approx([M_CF * (G + 1.6 + 2 * 0.1 * 0.002)], rel=1e-12)
    c.update(state(), hold((0.0, 0.0, 1.1)))
    assert c.thrust == pytest.approx([M_CF * (G + 1.6 + 2 * 0.2 * 0.002)], rel=1e-12)


def test_each_drone_of_a_team_gets_its_own_law():
    c = lee(n=2)
    q = Rotation.from_euler("z", 0.3).as_quat()
    s = DroneState(np.array([[0.0, 0.0, 1.0], [2.0, 0.0, 1.0]]), np.zeros((2, 3)),
                   np.array([[1.0, 0, 0, 0], [q[3], q[0], q[1], q[2]]]), np.zeros((2, 3)))
    sp = Setpoint.hold([[0.0, 0.0, 1.1], [2.0, 0.0, 1.0]], np.zeros(2))
    f = c.update(s, sp)
    T0 = M_CF * (G + 1.6 + 2 * 0.1 * 0.002)
    assert c.thrust == pytest.approx([T0, M_CF * G], rel=1e-12)
    assert B_CF @ f[0] == pytest.approx([T0, 0, 0, 0], abs=1e-12)
    assert B_CF @ f[1] == pytest.approx([M_CF * G, 0, 0, -200 * J_CF[2] * np.sin(0.3)], rel=1e-6, abs=1e-12)


def test_the_tilt_limit_of_one_drone_leaves_its_teammates_alone():
    """Drone 0 10 m from its setpoint (cut to 30 deg), drone 1 5 cm (0.8 m/s^2, flown as it is)."""
    c = lee(n=2)
    s = DroneState(np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]), np.zeros((2, 3)), np.array([[1.0, 0, 0, 0]] * 2),
                   np.zeros((2, 3)))
    f = c.update(s, Setpoint.hold([[10.0, 0.0, 1.0], [0.05, 0.0, 1.0]], np.zeros(2)))
    for k, ax in enumerate([G * np.tan(np.radians(30)), 0.8]):
        e_R = vee_error(Rotation.identity(), desired_rotation([ax, 0.0, G]))
        assert B_CF @ f[k] == pytest.approx([M_CF * G, *expected_moment(e_R)], rel=1e-6, abs=1e-12)


def test_a_small_tilt_limit_cuts_a_small_demand_to_its_angle():
    """Tilt limit 1 deg: a 5 cm error asks for 0.8 m/s^2, cut to g tan 1 deg = 0.171 m/s^2."""
    c = lee(position__tilt_limit_deg=1.0)
    assert c.dt == 0.002
    f = c.update(state(), hold((0.05, 0.0, 1.0)))
    e_R = vee_error(Rotation.identity(), desired_rotation([G * np.tan(np.radians(1.0)), 0.0, G]))
    assert wrench(f)[1:] == pytest.approx(expected_moment(e_R), rel=1e-6, abs=1e-13)


def test_the_speed_cap_is_per_drone():
    """Drone 0 1 m behind (2 m/s capped at 0.5: a_x = 4), drone 1 5 cm behind (0.1 m/s, under the cap: a_x = 0.8)."""
    c = lee(n=2)
    s = DroneState(np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]), np.zeros((2, 3)), np.array([[1.0, 0, 0, 0]] * 2),
                   np.zeros((2, 3)))
    sp = Setpoint.hold([[1.0, 0.0, 1.0], [0.05, 0.0, 1.0]], np.zeros(2))
    sp.max_speed = np.array([0.5, 0.5])
    f = c.update(s, sp)
    for k, ax in enumerate([4.0, 0.8]):
        e_R = vee_error(Rotation.identity(), desired_rotation([ax, 0.0, G]))
        assert B_CF @ f[k] == pytest.approx([M_CF * G, *expected_moment(e_R)], rel=1e-6, abs=1e-12)
