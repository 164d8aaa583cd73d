"""The MuJoCo multirotor by hand (sim/multirotor.py, the Crazyflie MJCF it loads): mass, inertia, motor layout and
directions, yaw torque signs, hover thrust = m g, the reset, the thrust clip, drag, wind, gusts, ground effect.

Each case sets motor forces directly (the actuators' filter state, so the 20 ms motor lag is out of the way) and
asks MuJoCo for the accelerations with one mj_forward, or steps once: the expected numbers are Newton-Euler for a
rigid body with the DESIGN.md figures (27 g; diag(1.66e-5, 1.67e-5, 2.93e-5) kg m^2; rotors at (+-32.5, +-32.5)
mm, M1 front-right, M2 back-right, M3 back-left, M4 front-left; 0.00699 N m of reaction torque per N, M1 and M3
turning the body +z).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import viper_sim  # noqa: F401  (headless GL before mujoco)
from viper_sim.errors import ConfigError
from viper_sim.sim.airframe import load_airframe
from viper_sim.sim.multirotor import MultiDroneSim, PhysicsOptions, Randomisation
from viper_sim.sim.scene import build_scene

MASS, IXX, IYY, IZZ = 0.027, 1.66e-5, 1.67e-5, 2.93e-5
ARM = 0.0325
YAW = 0.00699
G = 9.81
HOVER = MASS * G  # 0.26487 N


def _wxyz(rot):
    """A scipy rotation as MuJoCo's quaternion (w, x, y, z); scipy gives (x, y, z, w)."""
    return np.roll(rot.as_quat(), 1)


@pytest.fixture(scope="module")
def scene():
    return build_scene(None, 2, starts=np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]]))


def _sim(scene, **physics):
    sim = MultiDroneSim(scene, PhysicsOptions(**physics) if physics else None)
    sim.reset()
    return sim


def _forces(sim, i, f):
    """Motor forces f (4,) N on drone i, now: the command and the lag filter's state both set."""
    a = sim.scene.actuator_ids[i]
    sim.data.ctrl[a] = f
    sim.data.act[sim.model.actuator_actadr[a]] = np.asarray(f) / sim.model.actuator_gainprm[a, 0]


def _accel(sim, i):
    """(linear acceleration world, angular acceleration body) of drone i after mj_forward."""
    mujoco.mj_forward(sim.model, sim.data)
    va = int(sim.scene.qvel_adr[i])
    return sim.data.qacc[va:va + 3].copy(), sim.data.qacc[va + 3:va + 6].copy()


# ---------------------------------------------------------------- the airframe's figures in the model
def test_mass_inertia_and_rotor_layout(scene):
    af = load_airframe("crazyflie2")
    assert af.mass == MASS and scene.model.body_mass[scene.body_ids] == pytest.approx([MASS, MASS])
    np.testing.assert_allclose(scene.model.body_inertia[scene.body_ids[0]], [IXX, IYY, IZZ])
    np.testing.assert_allclose(af.rotor_xy, [[ARM, -ARM], [-ARM, -ARM], [-ARM, ARM], [ARM, ARM]])
    np.testing.assert_allclose(af.yaw_coeff, [YAW, -YAW, YAW, -YAW])
    assert af.hover_thrust == pytest.approx(HOVER)
    assert (af.max_thrust, af.motor_tau) == (0.15, 0.02)
    sim = MultiDroneSim(scene)
    np.testing.assert_allclose(sim.max_thrust, 0.15)
    assert sim.dt == 0.002 and sim.n == 2


def test_hover_thrust_balances_weight_exactly(scene):
    sim = _sim(scene)
    _forces(sim, 0, [HOVER / 4] * 4)
    lin, ang = _accel(sim, 0)
    np.testing.assert_allclose(lin, 0.0, atol=1e-9)
    np.testing.assert_allclose(ang, 0.0, atol=1e-9)
    lin1, _ = _accel(sim, 1)  # drone 1, motors off: free fall
    np.testing.assert_allclose(lin1, [0.0, 0.0, -G], atol=1e-9)


def test_total_thrust_accelerates_along_body_z(scene):
    sim = _sim(scene)
    _forces(sim, 0, [0.1] * 4)
    lin, _ = _accel(sim, 0)
    np.testing.assert_allclose(lin, [0.0, 0.0, 0.4 / MASS - G], atol=1e-9)
    # pitched 30 deg nose down (about +y): thrust tips towards +x
    tilt = Rotation.from_euler("y", 30, degrees=True)
    sim.reset(positions=[[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]])
    qa = int(sim.scene.qpos_adr[0])
    sim.data.qpos[qa + 3:qa + 7] = _wxyz(tilt)
    _forces(sim, 0, [0.1] * 4)
    lin, _ = _accel(sim, 0)
    np.testing.assert_allclose(lin, tilt.as_matrix() @ [0, 0, 0.4 / MASS] - [0, 0, G], atol=1e-9)


@pytest.mark.parametrize("d, axis, expect", [
    # roll: the left motors (M3, M4, y = +32.5 mm) up, the right down: tau_x = 4 d arm
    ((-1, -1, 1, 1), 0, 4 * ARM / IXX),
    # pitch: the back motors (M2, M3, x = -32.5 mm) up, the front down: tau_y = -sum x f = 4 d arm (nose down)
    ((-1, 1, 1, -1), 1, 4 * ARM / IYY),
    # yaw: M1 and M3 (reaction +z) up, M2 and M4 down: tau_z = 4 d x 0.00699
    ((1, -1, 1, -1), 2, 4 * YAW / IZZ),
])
def test_motor_differentials_give_the_torques_about_each_axis(scene, d, axis, expect):
    sim = _sim(scene)
    delta = 0.01
    _forces(sim, 0, HOVER / 4 + delta * np.array(d, float))
    lin, ang = _accel(sim, 0)
    want = np.zeros(3)
    want[axis] = expect * delta
    np.testing.assert_allclose(ang, want, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(lin, 0.0, atol=1e-9)  # the total is still the weight


def test_a_single_motor_rolls_pitches_and_yaws_with_its_signs(scene):
    sim = _sim(scene)
    f = np.full(4, HOVER / 4)
    f[0] += 0.02  # M1, front-right, reaction +z: right side up (roll -), nose up (pitch -), yaw +
    _forces(sim, 0, f)
    _, ang = _accel(sim, 0)
    np.testing.assert_allclose(ang, [-ARM * 0.02 / IXX, -ARM * 0.02 / IYY, YAW * 0.02 / IZZ], rtol=1e-6)


def test_torques_are_about_the_body_axes_of_a_yawed_drone(scene):
    sim = _sim(scene)
    sim.reset(yaw=[math.pi / 2, 0.0])
    qa = int(sim.scene.qpos_adr[0])
    np.testing.assert_allclose(sim.data.qpos[qa + 3:qa + 7], [math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)])
    _forces(sim, 0, HOVER / 4 + 0.01 * np.array([-1, -1, 1, 1.0]))
    _, ang = _accel(sim, 0)
    # MuJoCo's free joint keeps angular velocity (and its rate) in the body frame: still about body x
    np.testing.assert_allclose(ang, [4 * ARM * 0.01 / IXX, 0, 0], rtol=1e-6, atol=1e-6)


# ---------------------------------------------------------------- reset and commands
def test_reset_positions_yaw_and_hover(scene):
    sim = _sim(scene)
    sim.reset(positions=[[0.5, -0.5, 0.8], [2.0, 1.0, 1.5]], yaw=0.3)
    t = sim.truth()
    np.testing.assert_allclose(t.position, [[0.5, -0.5, 0.8], [2.0, 1.0, 1.5]])
    np.testing.assert_allclose(t.quaternion, [[math.cos(0.15), 0, 0, math.sin(0.15)]] * 2)
    np.testing.assert_allclose(t.velocity, 0.0)
    np.testing.assert_allclose(sim.motor_forces(), 0.0)  # motors off
    sim.reset(hover=True)
    np.testing.assert_allclose(sim.truth().position, scene.starts)
    np.testing.assert_allclose(sim.motor_forces(), HOVER / 4, rtol=1e-12)  # spun up already, no lag transient
    sim.step(25)  # 50 ms: hovering, not falling
    assert np.abs(sim.truth().velocity).max() < 1e-6
    assert sim.time == pytest.approx(0.05)


def test_set_thrusts_clips_to_the_motor_range(scene):
    sim = _sim(scene)
    sim.set_thrusts(np.array([[-0.1, 0.05, 0.2, 0.15], [0.0, 0.0, 0.0, 0.0]]))
    np.testing.assert_allclose(sim.data.ctrl[sim.scene.actuator_ids[0]], [0.0, 0.05, 0.15, 0.15])
    sim.set_thrusts(np.array([[0.2, 0.2, 0.2, 0.2], [0.0] * 4]), clip=False)
    np.testing.assert_allclose(sim.data.ctrl[sim.scene.actuator_ids[0]], 0.2)


def test_motor_lag_is_first_order_with_a_20_ms_constant(scene):
    sim = _sim(scene)
    sim.set_thrusts(np.array([[0.1] * 4, [0.0] * 4]))
    sim.step(10)  # 20 ms = one time constant: about 1 - 1 / e of the step
    # MuJoCo's Euler step of the filter, act += dt (ctrl - act) / tau = 0.1 (ctrl - act), and the force read
    # back is the one computed at the start of the last step: after 9 updates, 1 - 0.9^9 of the command
    f = sim.motor_forces()[0]
    assert f == pytest.approx([0.1 * (1 - 0.9 ** 9)] * 4, rel=1e-9)
    assert f[0] == pytest.approx(0.1 * (1 - math.exp(-1)), rel=0.04)


# ---------------------------------------------------------------- aerodynamics
def test_physics_defaults_and_bounds():
    p = PhysicsOptions()
    assert (p.drag, p.drag_per_kg, p.ground_effect, p.wind_mean, p.gust_std, p.gust_tau, p.seed) == (
        False, (0.28, 0.28, 0.32), False, (0.0, 0.0, 0.0), 0.0, 1.0, 0)
    with pytest.raises(ConfigError, match="gust_tau"):
        PhysicsOptions(gust_tau=0.0)
    with pytest.raises(ConfigError, match="drag_per_kg"):
        PhysicsOptions(drag_per_kg=(0.1, -0.1, 0.1))
    with pytest.raises(ConfigError, match="motor_lag_pct"):
        Randomisation(motor_lag_pct=100.0)
    Randomisation(motor_lag_pct=99.9, mass_pct=0.0)


def _set_velocity(sim, i, v, quat=None):
    qa, va = int(sim.scene.qpos_adr[i]), int(sim.scene.qvel_adr[i])
    sim.data.qvel[va:va + 3] = v
    if quat is not None:
        sim.data.qpos[qa + 3:qa + 7] = quat
    mujoco.mj_forward(sim.model, sim.data)


def test_axisymmetric_drag_is_minus_m_c_v_in_body_axes(scene):
    sim = _sim(scene, drag=True)
    _set_velocity(sim, 0, [1.0, 0.0, 0.5])
    _set_velocity(sim, 1, [0.0, -2.0, 0.0])
    sim.step()
    f = sim.data.xfrc_applied[scene.body_ids, :3]
    np.testing.assert_allclose(f[0], [-MASS * 0.28 * 1.0, 0.0, -MASS * 0.32 * 0.5], rtol=1e-9)
    np.testing.assert_allclose(f[1], [0.0, MASS * 0.28 * 2.0, 0.0], rtol=1e-9, atol=1e-15)


def test_anisotropic_drag_on_a_yawed_drone(scene):
    sim = _sim(scene, drag=True, drag_per_kg=(0.1, 0.5, 0.3))
    yaw = Rotation.from_euler("z", 90, degrees=True)
    _set_velocity(sim, 0, [1.0, 0.0, 0.0], _wxyz(yaw))  # world +x is body -y
    sim.step()
    np.testing.assert_allclose(sim.data.xfrc_applied[scene.body_ids[0], :3], [-MASS * 0.5, 0.0, 0.0],
                               atol=1e-12)


def test_wind_pushes_a_drone_at_rest_through_drag(scene):
    sim = _sim(scene, wind_mean=(0.5, 0.0, 0.0))  # drag is on whenever there is wind, even with drag=False
    sim.step()
    np.testing.assert_allclose(sim.data.xfrc_applied[scene.body_ids, :3], [[MASS * 0.28 * 0.5, 0, 0]] * 2,
                               atol=1e-12)
    still = _sim(scene)
    still.step()
    np.testing.assert_allclose(still.data.xfrc_applied[scene.body_ids, :3], 0.0)


def test_gusts_are_a_seeded_ornstein_uhlenbeck_process(scene):
    sim = _sim(scene, gust_std=0.4, gust_tau=0.5, seed=3)
    rng = np.random.default_rng(3)
    a = math.exp(-0.002 / 0.5)
    gust = np.zeros(3)
    for _ in range(3):
        sim.step()
        gust = a * gust + 0.4 * math.sqrt(1 - a * a) * rng.standard_normal(3)
        np.testing.assert_allclose(sim.gust, gust, rtol=1e-12)
    sim.reset()  # the gusts start over from the seed
    assert np.all(sim.gust == 0.0)
    sim.step()
    np.testing.assert_allclose(sim.gust, 0.4 * math.sqrt(1 - a * a) * np.random.default_rng(3).standard_normal(3))


def test_ground_effect_gain_by_hand(scene):
    sim = MultiDroneSim(scene, PhysicsOptions(ground_effect=True))
    sim.reset(positions=[[0.0, 0.0, 0.05], [1.0, 0.0, 0.008]], hover=True)
    sim.step()
    f = sim.data.xfrc_applied[scene.body_ids, :3]
    # Cheeseman-Bennett 1 / (1 - (R / 4z)^2), R = 22.5 mm: at 5 cm 1 / (1 - 0.1125^2); at 8 mm
    # 1 / (1 - 0.703^2) = 1.98, capped at 1.5
    gain = 1 / (1 - (0.0225 / (4 * 0.05)) ** 2)
    np.testing.assert_allclose(f[0], [0.0, 0.0, (gain - 1) * HOVER], rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(f[1], [0.0, 0.0, 0.5 * HOVER], rtol=1e-9, atol=1e-15)


def test_randomisation_starts_from_the_nominal_model_each_time(scene):
    sim = MultiDroneSim(scene)
    r = Randomisation(mass_pct=10, inertia_pct=10, motor_constant_pct=10, motor_lag_pct=10, seed=2)
    sim.randomise(r)
    first = sim.model.body_mass[scene.body_ids].copy(), sim.model.actuator_gear[scene.actuator_ids, 5].copy()
    sim.randomise(r)  # again: the same draws from the nominal figures, not compounded
    np.testing.assert_array_equal(sim.model.body_mass[scene.body_ids], first[0])
    np.testing.assert_array_equal(sim.model.actuator_gear[scene.actuator_ids, 5], first[1])
    assert np.all(np.sign(first[1]) == np.sign([YAW, -YAW, YAW, -YAW]))  # spin directions kept
    assert np.all(np.abs(np.abs(first[1]) / YAW - 1) <= 0.1)
    sim.randomise(Randomisation())  # all zero: back to nominal
    np.testing.assert_allclose(sim.model.body_mass[scene.body_ids], MASS)
    np.testing.assert_allclose(sim.model.body_inertia[scene.body_ids], [[IXX, IYY, IZZ]] * 2)


# ---------------------------------------------------------------- crashes
@pytest.fixture(scope="module")
def walled():
    from viper_sim.maps import OccupancyMap

    free = np.ones((10, 10), bool)
    free[4:6, 4:6] = False  # one 0.8 m block, x and y 1.6 .. 2.4 m, 0.5 m high
    occ = OccupancyMap.from_free(free, cell_size=0.4, origin=(0.2, 0.2))
    return build_scene(occ, 3, starts=[[0.6, 0.6, 1.0], [3.4, 0.6, 1.0], [3.4, 3.4, 1.0]], wall_height=0.5)


def test_a_hull_touching_a_wall_crashes_and_its_motors_are_cut(walled):
    sim = MultiDroneSim(walled)
    sim.reset(positions=[[1.55, 2.0, 0.3], [3.4, 0.6, 1.0], [3.4, 3.4, 0.013]], hover=True)  # 0: hull into the block
    sim.step()
    assert list(sim.crashed) == [True, False, False]  # drone 2 rests on the floor: a landing, not a crash
    (ev,) = sim.crash_events
    assert ev.drone == 0 and ev.other == "wall0" and ev.time == pytest.approx(0.002)
    np.testing.assert_allclose(sim.data.ctrl[walled.actuator_ids[0]], 0.0)
    sim.set_thrusts(np.full((3, 4), 0.1))  # the crashed drone stays cut until reset
    np.testing.assert_allclose(sim.data.ctrl[walled.actuator_ids[0]], 0.0)
    np.testing.assert_allclose(sim.data.ctrl[walled.actuator_ids[1]], 0.1)
    sim.step()
    assert len(sim.crash_events) == 1  # one event per crash, not one per step of contact
    sim.reset()
    assert not sim.crashed.any() and sim.crash_events == []


def test_two_hulls_touching_crash_both(walled):
    sim = MultiDroneSim(walled)
    sim.reset(positions=[[0.6, 0.6, 1.0], [0.65, 0.6, 1.0], [3.4, 3.4, 1.0]], hover=True)
    sim.step()
    assert list(sim.crashed) == [True, True, False]
    assert sorted((e.drone, e.other) for e in sim.crash_events) == [(0, "drone1"), (1, "drone0")]


def test_truth_is_a_copy_and_truth_view_follows_the_simulation(scene):
    sim = _sim(scene)
    t = sim.truth()
    v = sim.truth_view()
    t.position[0, 0] = 99.0  # a copy: safe to keep, changes nothing
    assert sim.truth().position[0, 0] == 0.0
    sim.step(5)  # free fall for 10 ms: the view moves with the simulation, the copy does not
    assert v.velocity[0, 2] == pytest.approx(sim.truth().velocity[0, 2]) and v.velocity[0, 2] < -0.09
    assert t.velocity[0, 2] == 0.0
    np.testing.assert_allclose(sim.truth().quaternion, [[1.0, 0, 0, 0]] * 2)
    np.testing.assert_allclose(sim.truth().body_rates, 0.0)
