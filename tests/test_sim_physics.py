"""Multi-drone physics: hover thrust, crashes, randomisation, drag, gusts, ground effect."""

from __future__ import annotations

import numpy as np
import pytest

from viper_sim.control.config import make_controller
from viper_sim.control.flight import Flight
from viper_sim.control.types import Setpoint
from viper_sim.errors import ConfigError
from viper_sim.maps import OccupancyMap
from viper_sim.sim.airframe import GRAVITY, load_airframe
from viper_sim.sim.multirotor import MultiDroneSim, PhysicsOptions, Randomisation
from viper_sim.sim.scene import build_scene


def _hover(airframe="crazyflie2", randomisation=None, seconds=3.0):
    scene = build_scene(None, 2, starts=[[0, 0, 1.0], [1, 0, 1.0]], airframe=airframe)
    sim = MultiDroneSim(scene, randomisation=randomisation)
    sim.reset(hover=True)
    flight = Flight(sim, make_controller(airframe, "pid", 2))
    log = flight.run(seconds, Setpoint.hold(sim.truth().position.copy()))
    return sim, log


@pytest.mark.parametrize("airframe", ["crazyflie2", "x500"])
def test_hover_thrust_matches_weight(airframe):
    sim, log = _hover(airframe)
    weight = load_airframe(airframe).mass * GRAVITY
    assert sim.motor_forces().sum(1) == pytest.approx([weight, weight], rel=1e-3)
    assert log.thrust[-1] == pytest.approx([weight, weight], rel=1e-3)


def test_hover_thrust_matches_randomised_weight():
    r = Randomisation(mass_pct=8, inertia_pct=10, motor_constant_pct=5, motor_lag_pct=20, seed=4)
    sim, _ = _hover(randomisation=r, seconds=6.0)
    m = sim.model.body_mass[sim.scene.body_ids]
    assert not np.allclose(m, load_airframe("crazyflie2").mass)          # really perturbed
    assert sim.motor_forces().sum(1) == pytest.approx(m * GRAVITY, rel=2e-3)
    assert np.abs(sim.truth().velocity).max() < 1e-3


def test_randomisation_is_seeded_and_bounded():
    scene = lambda: build_scene(None, 4, starts=np.c_[np.arange(4.0), np.zeros(4), np.ones(4)])  # noqa: E731
    r = Randomisation(mass_pct=5, inertia_pct=10, motor_constant_pct=3, motor_lag_pct=25, seed=9)
    a, b = MultiDroneSim(scene(), randomisation=r), MultiDroneSim(scene(), randomisation=r)
    c = MultiDroneSim(scene(), randomisation=Randomisation(mass_pct=5, seed=10))
    af = load_airframe("crazyflie2")
    ma = a.model.body_mass[a.scene.body_ids]
    assert np.array_equal(ma, b.model.body_mass[b.scene.body_ids])
    assert not np.array_equal(ma, c.model.body_mass[c.scene.body_ids])
    assert np.all(np.abs(ma / af.mass - 1) <= 0.05) and len(set(ma)) == 4
    lag = a.model.actuator_dynprm[a.scene.actuator_ids, 0]
    assert np.all(np.abs(lag / af.motor_tau - 1) <= 0.25)
    gain = a.model.actuator_gainprm[a.scene.actuator_ids, 0]
    assert np.all(np.abs(gain - 1) <= 0.03) and gain.std() > 0
    with pytest.raises(ConfigError, match="mass_pct"):
        Randomisation(mass_pct=150)


def _corridor():
    # 8 m x 4 m room (0.4 m cells), a wall across x at columns 12-13 (x = 4.8 .. 5.6 m)
    free = np.ones((10, 20), bool)
    free[0, :] = free[-1, :] = free[:, 0] = free[:, -1] = False
    free[:, 12:14] = False
    return OccupancyMap.from_free(free, cell_size=0.4, origin=(0.2, 0.2))


def test_drone_flown_into_wall_crashes_and_never_passes_through():
    occ = _corridor()
    scene = build_scene(occ, 1, starts=[[3.0, 2.0, 0.5]], wall_height=1.0)
    sim = MultiDroneSim(scene)
    sim.reset(hover=True)
    flight = Flight(sim, make_controller("crazyflie2", "pid", 1))
    log = flight.run(4.0, Setpoint.hold([[7.0, 2.0, 0.5]]))          # target behind the wall
    assert sim.crashed[0] and log.crashed[0]
    ev = sim.crash_events[0]
    assert ev.drone == 0 and ev.other.startswith("wall")
    assert len(sim.crash_events) == 1
    wall_face = 0.2 + 11.5 * 0.4                                     # west face of column 12
    hull = scene.model.geom_size[scene.hull_geom_ids[0], 0]
    assert ev.position[0] == pytest.approx(wall_face - hull, abs=0.01)
    assert log.position[:, 0, 0].max() < wall_face                    # the centre never crosses the face
    assert sim.truth().position[0, 2] < 0.1                           # motors cut: it fell


def test_drones_colliding_with_each_other_crash():
    scene = build_scene(None, 2, starts=[[0, 0, 0.5], [0.5, 0, 0.5]])
    sim = MultiDroneSim(scene)
    sim.reset(hover=True)
    flight = Flight(sim, make_controller("crazyflie2", "pid", 2))
    flight.run(3.0, Setpoint.hold([[0.5, 0, 0.5], [0.0, 0, 0.5]]))    # swap places head-on
    assert sim.crashed.all()
    assert {e.other for e in sim.crash_events} == {"drone0", "drone1"}


def test_floor_contact_is_not_a_crash():
    scene = build_scene(None, 1, starts=[[0, 0]])
    sim = MultiDroneSim(scene)
    for _ in range(200):
        sim.set_thrusts(np.zeros((1, 4)))
        sim.step()
    assert sim.data.ncon > 0 and not sim.crashed.any()


def _coast(physics, steps=500):
    scene = build_scene(None, 1, starts=[[0, 0, 1.0]])
    sim = MultiDroneSim(scene, physics=physics)
    sim.reset(hover=True)
    sim.data.qvel[0] = 1.0                                            # 1 m/s east, motors at hover thrust
    f = np.full((1, 4), load_airframe("crazyflie2").hover_thrust / 4)
    for _ in range(steps):
        sim.set_thrusts(f)
        sim.step()
    return sim


def test_drag_slows_a_coasting_drone_and_gusts_are_seeded():
    free = _coast(PhysicsOptions()).truth().velocity[0, 0]
    drag = _coast(PhysicsOptions(drag=True)).truth().velocity[0, 0]
    assert free == pytest.approx(1.0, abs=1e-6)
    # linear drag 0.28 /s per kg for 1 s: v = exp(-0.28)
    assert drag == pytest.approx(np.exp(-0.28), abs=0.01)
    g1 = _coast(PhysicsOptions(gust_std=0.5, gust_tau=0.3, seed=3), 300).truth()
    g2 = _coast(PhysicsOptions(gust_std=0.5, gust_tau=0.3, seed=3), 300).truth()
    g3 = _coast(PhysicsOptions(gust_std=0.5, gust_tau=0.3, seed=4), 300).truth()
    assert np.array_equal(g1.position, g2.position)
    assert not np.allclose(g1.position, g3.position)


def test_ground_effect_adds_lift_near_the_floor():
    def climb(z0, ge):
        scene = build_scene(None, 1, starts=[[0, 0, z0]])
        sim = MultiDroneSim(scene, physics=PhysicsOptions(ground_effect=ge))
        sim.reset(hover=True)
        f = np.full((1, 4), load_airframe("crazyflie2").hover_thrust / 4)
        for _ in range(50):
            sim.set_thrusts(f)
            sim.step()
        return sim.truth().velocity[0, 2]

    assert climb(0.02, False) == pytest.approx(0.0, abs=1e-6)
    low, high = climb(0.02, True), climb(1.0, True)
    assert low > 0.05 and high == pytest.approx(0.0, abs=1e-3)


def test_axisymmetric_drag_shortcut_matches_the_full_rotation():
    """The drag force for equal x/y coefficients equals the body-frame formula, tilted."""
    out = []
    for coeffs in ((0.28, 0.28, 0.32), (0.28, 0.28 + 1e-12, 0.32)):   # shortcut, full path
        sim = MultiDroneSim(build_scene(None, 1, starts=[[0, 0, 1.0]]),
                            physics=PhysicsOptions(drag=True, drag_per_kg=coeffs, wind_mean=(0.3, -0.2, 0.1)))
        sim.reset(yaw=0.4)
        sim.data.qpos[3:7] = np.array([0.95, 0.2, -0.15, 0.1]) / np.linalg.norm([0.95, 0.2, -0.15, 0.1])
        sim.data.qvel[:3] = [1.0, 0.5, -0.3]
        sim._apply_aero()
        out.append(sim.data.xfrc_applied[sim.scene.body_ids[0], :3].copy())
    assert np.allclose(out[0], out[1], atol=1e-9) and np.linalg.norm(out[0]) > 0.005
