"""The PID's fast 500 Hz loop (stacked buffers, matrix products) against the element-wise
cascade it replaces, and the mjData views the flight loop reads."""

from __future__ import annotations

import numpy as np

from viper_sim.control.attitude import quat_error_matrix
from viper_sim.control.config import make_controller
from viper_sim.control.types import Setpoint
from viper_sim.control.waypoints import trapezoid
from viper_sim.sim.multirotor import MultiDroneSim
from viper_sim.sim.scene import build_scene
from viper_sim.sim.state import DroneState


class ElementwiseInner:
    """The attitude + rate PID and mixer written out term by term (the firmware's form)."""

    def __init__(self, ctrl):
        self.c, n = ctrl, ctrl.n
        self.i_att, self.i_rate = np.zeros((n, 3)), np.zeros((n, 3))
        self.e_prev = self.er_prev = None

    def __call__(self, s: DroneState) -> np.ndarray:
        c, dt = self.c, self.c.dt_inner
        qe = np.matmul(quat_error_matrix(c.q_d), s.quaternion[:, :, None])
        e = qe[:, 1:, 0] * np.copysign(2.0, qe[:, 0])
        if self.e_prev is None:
            self.e_prev = e
        self.i_att = np.clip(self.i_att + e * dt, -c.a_il, c.a_il)
        w_sp = e * c.a_kpd + self.i_att * c.a_ki - self.e_prev * c.a_kdd
        self.e_prev = e
        e_r = w_sp - s.body_rates
        if self.er_prev is None:
            self.er_prev = e_r
        self.i_rate = np.clip(self.i_rate + e_r * dt, -c.r_il, c.r_il)
        tau = e_r * c.r_kpd + self.i_rate * c.r_ki - self.er_prev * c.r_kdd
        self.er_prev = e_r
        return c.mixer.mix(np.column_stack([c.thrust, tau]))


def random_state(rng, n, tilt):
    q = np.column_stack([np.ones(n), rng.normal(0, tilt, (n, 3))])
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[rng.random(n) < 0.3] *= -1           # the double cover: -q is the same attitude
    return DroneState(rng.normal(0, 0.3, (n, 3)), rng.normal(0, 0.5, (n, 3)), q, rng.normal(0, 2.0, (n, 3)))


def test_matrix_inner_loop_matches_the_elementwise_cascade():
    """Three drones, 400 steps of random states (some far enough off to saturate the mixer
    and the integrators): the motor thrusts agree to rounding."""
    rng = np.random.default_rng(5)
    n = 3
    ctrl = make_controller("crazyflie2", "pid", n, 0.002)
    ref = ElementwiseInner(ctrl)
    sp = Setpoint(np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)), None, np.full(n, 1.0))
    saturated = 0
    for k in range(400):
        s = random_state(rng, n, tilt=0.6 if k % 50 < 10 else 0.05)
        f = ctrl.update(s, sp)
        if k % ctrl.inner_div == 0:
            f_ref = ref(s)
            np.testing.assert_allclose(f, f_ref, rtol=1e-9, atol=1e-12)
            saturated += int(np.any(np.isclose(f_ref, 0.0)) or np.any(np.isclose(f_ref, ctrl.mixer.f_max)))
    assert saturated > 5, "the test never exercised the mixer's saturation path"


def test_trapezoid_profile_split_matches_closed_form():
    """Distance/speed/acceleration of a 1 m segment at 0.5 m/s, 1 m/s^2 (cruise reached)
    and a 0.1 m one (triangular), at times in each phase."""
    s, sd, sdd, T = trapezoid(np.array([1.0, 0.1]), np.array([0.25, 0.2]), 0.5, 1.0)
    np.testing.assert_allclose(T, [2.5, 2 * np.sqrt(0.1)])
    np.testing.assert_allclose(s, [0.5 * 0.25**2, 0.5 * 0.2**2])
    np.testing.assert_allclose(sd, [0.25, 0.2])
    np.testing.assert_allclose(sdd, [1.0, 1.0])
    s, sd, sdd, _ = trapezoid(np.array([1.0, 1.0, 1.0]), np.array([1.0, 2.25, 3.0]), 0.5, 1.0)
    np.testing.assert_allclose(s, [0.125 + 0.5 * 0.5, 1.0 - 0.5 * 0.25**2, 1.0])
    np.testing.assert_allclose(sd, [0.5, 0.25, 0.0])
    np.testing.assert_allclose(sdd, [0.0, -1.0, 0.0])


def test_truth_view_tracks_the_physics_and_truth_copies():
    scene = build_scene(None, 2, starts=[[0.0, 0.0], [1.0, 0.0]])
    sim = MultiDroneSim(scene)
    view, copy = sim.truth_view(), sim.truth()
    sim.set_thrusts(np.zeros((2, 4)))
    sim.reset(positions=[[0, 0, 1.0], [1, 0, 1.0]])
    sim.step(50)                                    # falling, motors off
    now = sim.truth()
    np.testing.assert_array_equal(view.position, now.position)
    np.testing.assert_array_equal(view.velocity, now.velocity)
    assert now.velocity[0, 2] < -0.5                 # 0.1 s of free fall: about -0.98 m/s
    assert copy.position[0, 2] != now.position[0, 2]  # truth() does not follow
    assert sim.truth_view() is view


def test_two_inner_ticks_match_the_firmware_pid_written_out_from_the_gain_file():
    """The folded SI gains (kp + kd/dt, dt in the integral, deg and PWM units) against the firmware's
    unfolded PID, computed here from the numbers in controllers/crazyflie2_pid.yaml: in degrees,
    out = kp e + ki sum(e dt) + kd (e - e_prev) / dt, the first tick without a derivative kick,
    the rate output times torque_per_unit in N m. The attitude error is the rotation vector
    2 sin(angle / 2) axis from the drone's attitude back to level (the hover setpoint)."""
    kp_a, ki_a, kd_a = np.array([10.0, 10.0, 6.0]), np.array([3.0, 3.0, 1.0]), np.array([0.0, 0.0, 0.35])
    kp_r, ki_r, kd_r = np.array([250.0, 250.0, 120.0]), np.array([500.0, 500.0, 16.7]), np.array([2.5, 2.5, 0.0])
    torque_per_unit = np.array([1.4877e-7, 1.4877e-7, 6.400e-8])
    dt = 0.002
    deg = 180 / np.pi

    ctrl = make_controller("crazyflie2", "pid", 1, dt)
    assert (ctrl.outer_div, ctrl.inner_div) == (5, 1)  # both ticks below are inner ticks; the outer runs once
    axis = np.array([0.6, -0.48, 0.64])                # unit length
    ticks = [(0.04, np.array([0.1, -0.2, 0.05])), (0.07, np.array([-0.3, 0.1, 0.2]))]  # (angle rad, body rates)
    i_a = i_r = 0.0
    e_prev = er_prev = None
    for angle, rates in ticks:
        q = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])[None]
        s = DroneState(np.zeros((1, 3)), np.zeros((1, 3)), q, rates[None])
        motors = ctrl.update(s, Setpoint.hold(np.zeros((1, 3)), yaw=0.0))

        e = -2 * np.sin(angle / 2) * axis * deg       # deg
        e_prev = e if e_prev is None else e_prev
        i_a = i_a + e * dt
        w_sp = kp_a * e + ki_a * i_a + kd_a * (e - e_prev) / dt     # deg/s
        e_prev = e
        e_r = w_sp - rates * deg
        er_prev = e_r if er_prev is None else er_prev
        i_r = i_r + e_r * dt
        tau = (kp_r * e_r + ki_r * i_r + kd_r * (e_r - er_prev) / dt) * torque_per_unit   # N m
        d_rate = kd_r * (e_r - er_prev) / dt
        er_prev = e_r
        thrust = ctrl.airframe.mass * 9.81                           # hover at the setpoint: the weight
        expected = ctrl.mixer.mix(np.concatenate([[thrust], tau])[None])
        assert 0 < expected.min() and expected.max() < ctrl.mixer.f_max  # the mixer does not saturate here
        np.testing.assert_allclose(motors, expected, rtol=1e-6)
    # on the second tick the derivative terms carry weight: a gain folded without its 1/dt would show
    assert np.abs(d_rate[:2]).min() > 0.2 * np.abs(kp_r * e_r)[:2].max()
