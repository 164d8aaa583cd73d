"""Controllers in closed loop: hover, step, tracking, timesteps, teams, state sources."""

from __future__ import annotations

import numpy as np
import pytest

from viper_sim.control.config import make_controller
from viper_sim.control.flight import Flight
from viper_sim.control.mixer import Mixer
from viper_sim.control.tuning import step_test, track_test
from viper_sim.control.types import Setpoint
from viper_sim.control.waypoints import WaypointFollower
from viper_sim.sim.airframe import load_airframe
from viper_sim.sim.multirotor import MultiDroneSim, PhysicsOptions, Randomisation
from viper_sim.sim.scene import build_scene
from viper_sim.sim.state import DroneState, yaw_of


@pytest.mark.parametrize("dt", [0.002, 0.001])
def test_hover_stays_within_1cm_for_10s(dt):
    """Take off from the floor to 1 m (waypoint follower, 0.5 m/s) on a perturbed drone with
    drag and ground effect, then hold: over the next 10 s it stays within 1 cm."""
    scene = build_scene(None, 1, starts=[[0.0, 0.0]], timestep=dt)
    sim = MultiDroneSim(scene, physics=PhysicsOptions(drag=True, ground_effect=True),
                        randomisation=Randomisation(mass_pct=5, inertia_pct=10, motor_constant_pct=5,
                                                    motor_lag_pct=20, seed=1))
    flight = Flight(sim, make_controller("crazyflie2", "pid", 1, dt))
    target = Setpoint.hold([[0.0, 0.0, 1.0]])
    flight.run(4.0, WaypointFollower([[[0.0, 0.0, 1.0]]], speed=0.5))
    assert sim.truth().position[0, 2] > 0.95
    log = flight.run(10.0, target, reset_controller=False)
    err = np.linalg.norm(log.position[:, 0] - [0, 0, 1.0], axis=1)
    assert log.t[-1] - log.t[0] >= 9.98
    assert err.max() < 0.01


@pytest.mark.parametrize("dt", [0.002, 0.001])
def test_pid_step_settles_within_2s_under_10pct_overshoot(dt):
    m = step_test("crazyflie2", "pid", "x", 0.5, duration=4.0, dt=dt).metrics
    assert m["overshoot_pct"] < 10.0
    assert m["settling_time_s"] < 2.0
    assert abs(m["steady_state_error_m"]) < 0.005
    assert 0.2 < m["rise_time_s"] < 1.5


def test_step_results_agree_across_timesteps():
    a = step_test(dt=0.002).metrics
    b = step_test(dt=0.001).metrics
    assert a["overshoot_pct"] == pytest.approx(b["overshoot_pct"], abs=0.5)
    assert a["settling_time_s"] == pytest.approx(b["settling_time_s"], abs=0.05)


@pytest.mark.parametrize("controller", ["pid", "lee"])
@pytest.mark.parametrize("dt", [0.002, 0.001])
def test_square_at_half_metre_per_second_rmse_under_5cm(controller, dt):
    m = track_test("crazyflie2", controller, "square", 0.5, dt=dt).metrics
    assert m["rmse_m"] < 0.05 and not m["crashed"]
    assert m["rmse_z_m"] < 0.01


def test_lee_step_and_figure8():
    m = step_test("crazyflie2", "lee", "x", 0.5).metrics
    assert m["overshoot_pct"] < 10.0 and m["settling_time_s"] < 2.0
    f8 = track_test("crazyflie2", "lee", "figure8", 0.5).metrics
    assert f8["rmse_m"] < 0.05


@pytest.mark.parametrize("controller", ["pid", "lee"])
def test_x500_flies_a_step(controller):
    m = step_test("x500", controller, "x", 1.0, duration=8.0).metrics
    assert m["overshoot_pct"] < 15.0 and abs(m["steady_state_error_m"]) < 0.01 and not m["crashed"]


def test_team_is_vectorised_and_matches_solo_flights():
    starts = np.array([[0.0, 0.0, 1.0], [2.0, 0.0, 1.0], [4.0, 0.0, 1.0]])
    targets = starts + [[0.5, 0, 0], [0, -0.3, 0.2], [-0.2, 0.4, -0.3]]
    sim = MultiDroneSim(build_scene(None, 3, starts=starts))
    sim.reset(hover=True)
    team = Flight(sim, make_controller("crazyflie2", "pid", 3)).run(2.0, Setpoint.hold(targets))
    for i in range(3):
        solo_sim = MultiDroneSim(build_scene(None, 1, starts=starts[i : i + 1]))
        solo_sim.reset(hover=True)
        solo = Flight(solo_sim, make_controller("crazyflie2", "pid", 1)).run(2.0, Setpoint.hold(targets[i : i + 1]))
        assert np.allclose(team.position[:, i], solo.position[:, 0], atol=1e-9)
    assert np.linalg.norm(team.position[-1] - targets, axis=1).max() < 0.05


class OffsetEstimator:
    """A stand-in estimator: the truth shifted by a fixed offset; counts its steps."""

    def __init__(self, sim, offset):
        self.sim, self.offset, self.steps, self.resets = sim, np.asarray(offset), 0, 0

    def state(self, i):
        s = self.sim.truth().row(i)
        return DroneState(s.position + self.offset, s.velocity, s.quaternion, s.body_rates)

    def step(self, sim):
        self.steps += 1

    def reset(self, sim):
        self.resets += 1


def test_drones_fly_on_their_state_source():
    starts = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]])
    sim = MultiDroneSim(build_scene(None, 2, starts=starts))
    sim.reset(hover=True)
    est = OffsetEstimator(sim, [0.1, -0.05, 0.0])
    flight = Flight(sim, make_controller("crazyflie2", "pid", 2), sources={1: est})
    log = flight.run(3.0, Setpoint.hold(starts))
    assert est.steps == 1500 and est.resets == 1
    # drone 1 believes it is offset, so it really ends up at target - offset; drone 0 on truth
    assert log.position[-1, 1] == pytest.approx(starts[1] - [0.1, -0.05, 0.0], abs=3e-3)
    assert log.flown_position[-1, 1] == pytest.approx(starts[1], abs=3e-3)
    assert log.position[-1, 0] == pytest.approx(starts[0], abs=1e-3)
    flight.set_source(1, None)                                       # back on the truth
    log = flight.run(3.0, Setpoint.hold(starts))
    assert log.position[-1, 1] == pytest.approx(starts[1], abs=3e-3)


def test_waypoint_follower_visits_waypoints_with_speed_limit_and_heading():
    start = np.array([[0.0, 0.0, 1.0]])
    sim = MultiDroneSim(build_scene(None, 1, starts=start))
    sim.reset(hover=True)
    wps = [np.array([[1.0, 0.0, 1.0], [1.0, 1.0, 1.2], [0.0, 1.0, 1.0]])]
    follower = WaypointFollower(wps, speed=0.6, accel=1.5, acceptance_radius=0.05, yaw_mode="heading")
    log = Flight(sim, make_controller("crazyflie2", "pid", 1)).run(12.0, follower)
    assert follower.done[0]
    p = log.position[:, 0]
    for w in wps[0]:                                                 # passes near every waypoint, in order
        assert np.linalg.norm(p - w, axis=1).min() < 0.05
    first = [np.argmin(np.linalg.norm(p - w, axis=1)) for w in wps[0]]
    assert first == sorted(first)
    speed = np.linalg.norm(log.velocity[:, 0], axis=1)
    # the limit caps reference and velocity command; attitude lag adds a transient overshoot
    assert speed.max() < 0.6 * 1.25
    assert np.median(speed[speed > 0.3]) == pytest.approx(0.6, abs=0.06)
    yaw_err = np.angle(np.exp(1j * (yaw_of(log.quaternion[-1, 0]) - np.pi)))
    assert abs(yaw_err) < 0.05                                       # last leg heads west
    assert np.linalg.norm(p[-1] - wps[0][-1]) < 0.05


def test_waypoint_follower_teams_with_different_lengths():
    starts = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]])
    sim = MultiDroneSim(build_scene(None, 2, starts=starts))
    sim.reset(hover=True)
    follower = WaypointFollower([[[0.0, 0.5, 1.0]], [[1.0, 0.5, 1.0], [1.5, 0.5, 1.0]]], speed=0.5, yaw_mode="fixed")
    log = Flight(sim, make_controller("crazyflie2", "pid", 2)).run(6.0, follower)
    assert follower.done.all()
    assert log.position[-1] == pytest.approx(np.array([[0.0, 0.5, 1.0], [1.5, 0.5, 1.0]]), abs=0.03)


def test_mixer_keeps_attitude_authority_when_saturated():
    af = load_airframe("crazyflie2")
    mix = Mixer(af)
    # near-max collective plus a large roll torque: thrust gives way, roll torque survives
    u = np.array([[0.58, 4e-3, 0.0, 0.0], [0.05, 0.0, -3e-3, 3e-3], [0.3, 0.0, 0.0, 0.0]])
    f = mix.mix(u)
    assert (f >= 0).all() and (f <= af.max_thrust + 1e-12).all()
    out = f @ af.allocation.T
    assert out[0, 1] == pytest.approx(4e-3, rel=1e-6) and out[0, 0] < 0.58
    assert out[1, 2] == pytest.approx(-3e-3, rel=1e-6) and out[1, 0] > 0.05      # collective raised to fit
    assert 0 < out[1, 3] < 3e-3                                                  # yaw gave way first
    assert out[2] == pytest.approx(u[2], abs=1e-12)                              # unsaturated: exact


def test_chained_runs_at_1ms_match_one_run():
    """Flights split into odd-length runs keep the 100/500 Hz loop ticks of one long run."""
    def fly(pieces):
        sim = MultiDroneSim(build_scene(None, 1, starts=[[0.0, 0.0, 1.0]], timestep=0.001))
        sim.reset(hover=True)
        flight = Flight(sim, make_controller("crazyflie2", "pid", 1, 0.001))
        target = Setpoint.hold([[0.3, -0.2, 1.1]])
        for i, d in enumerate(pieces):
            flight.run(d, target, reset_controller=i == 0)
        return sim.truth().position[0], sim.time

    one, t1 = fly([0.6])
    many, t2 = fly([0.003] * 200)
    assert t1 == pytest.approx(t2) and np.allclose(one, many, atol=1e-12)
    assert one[0] > 0.1                                   # it really moved
