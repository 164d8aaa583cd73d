"""Gain files: every shipped file loads; bad files name the file and the field."""

from __future__ import annotations

import pytest
import yaml

from viper_sim.control.config import CONTROLLERS_DIR, load_gains, loop_divisors, make_controller
from viper_sim.errors import ConfigError


@pytest.mark.parametrize("name", ["crazyflie2_pid", "crazyflie2_lee", "x500_pid", "x500_lee"])
def test_shipped_gain_files_load(name):
    g = load_gains(CONTROLLERS_DIR / f"{name}.yaml")
    airframe, kind = name.split("_")
    assert g.airframe == airframe and g.controller == kind
    c = make_controller(airframe, kind, 3, 0.002)
    assert c.n == 3


def test_firmware_gains_are_kept_where_documented():
    g = load_gains(CONTROLLERS_DIR / "crazyflie2_pid.yaml")
    assert (g.rates_hz.position, g.rates_hz.attitude) == (100.0, 500.0)
    assert g.position.kp == (2, 2, 2) and g.position.ki == (0, 0, 0.5)
    assert g.velocity.kp == (25, 25, 25) and g.velocity.ki == (1, 1, 15)
    assert g.rate.kp == (250, 250, 120) and g.rate.ki == (500, 500, 16.7)
    assert g.rate.kd == (2.5, 2.5, 0) and g.attitude.kd == (0, 0, 0.35)
    assert g.velocity.tilt_limit_deg == 20
    c = make_controller("crazyflie2", "pid", 1, 0.002)
    assert (c.outer_div, c.inner_div) == (5, 1)
    c = make_controller("crazyflie2", "pid", 1, 0.001)
    assert (c.outer_div, c.inner_div) == (10, 2)


def _write(tmp_path, mutate):
    raw = yaml.safe_load((CONTROLLERS_DIR / "crazyflie2_pid.yaml").read_text())
    mutate(raw)
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(raw))
    return p


@pytest.mark.parametrize("mutate, field", [
    (lambda r: r["rate"].pop("kd"), "rate.kd"),
    (lambda r: r["position"].__setitem__("kp", [1, 2]), "position.kp"),
    (lambda r: r["velocity"].__setitem__("tilt_limit_deg", -3), "velocity.tilt_limit_deg"),
    (lambda r: r["units"].__setitem__("angle_unit", "grad"), "units.angle_unit"),
    (lambda r: r["attitude"].__setitem__("kpp", 1), "attitude.kpp"),
    (lambda r: r.pop("rate"), "rate is required"),
    (lambda r: r.__setitem__("controller", "mpc"), "controller"),
])
def test_bad_gain_file_names_file_and_field(tmp_path, mutate, field):
    p = _write(tmp_path, mutate)
    with pytest.raises(ConfigError) as e:
        load_gains(p)
    assert str(p) in str(e.value) and field in str(e.value)


def test_rates_must_divide_the_physics_rate(tmp_path):
    g = load_gains(_write(tmp_path, lambda r: r["rates_hz"].__setitem__("position", 300)))
    with pytest.raises(ConfigError, match="300"):
        loop_divisors(g, 0.002)
    with pytest.raises(ConfigError, match="not valid YAML"):
        (tmp_path / "x.yaml").write_text("a: [1, 2\n")
        load_gains(tmp_path / "x.yaml")
    with pytest.raises(ConfigError, match="not crazyflie2/lee"):
        make_controller("crazyflie2", "lee", 1, gains=load_gains(CONTROLLERS_DIR / "crazyflie2_pid.yaml"))


def test_quaternion_error_matrix_matches_the_product():
    import numpy as np

    from viper_sim.control.attitude import quat_error_matrix, tilt_yaw_quaternion
    from viper_sim.sim.state import quat_to_matrix, yaw_of

    def qmul(a, b):
        w1, v1, w2, v2 = a[0], a[1:], b[0], b[1:]
        return np.r_[w1 * w2 - v1 @ v2, w1 * v2 + w2 * v1 + np.cross(v1, v2)]

    rng = np.random.default_rng(0)
    q, qd = rng.normal(size=(5, 4)), rng.normal(size=(5, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    qd /= np.linalg.norm(qd, axis=1, keepdims=True)
    got = np.matmul(quat_error_matrix(qd), q[:, :, None])[:, :, 0]
    want = np.array([qmul(q[i] * [1, -1, -1, -1], qd[i]) for i in range(5)])
    assert np.allclose(got, want)
    # tilt-then-yaw: body z along d, heading exact when level
    d = np.array([[0.0, 0.0, 9.81], [1.0, -2.0, 9.81]])
    qt = tilt_yaw_quaternion(d, np.array([0.7, -1.2]))
    R = quat_to_matrix(qt)
    assert np.allclose(R[:, :, 2], d / np.linalg.norm(d, axis=1, keepdims=True))
    assert yaw_of(qt[0]) == pytest.approx(0.7)
    assert abs(yaw_of(qt[1]) + 1.2) < 0.05


@pytest.mark.parametrize("airframe, kind, divisors", [("crazyflie2", "pid", (5, 1)), ("x500", "lee", (1, 1))])
def test_controllers_follow_the_controller_contract(airframe, kind, divisors):
    import numpy as np

    from viper_sim.control.base import Controller, LoopController
    from viper_sim.control.types import Setpoint
    from viper_sim.sim.state import DroneState

    c = make_controller(airframe, kind, 2, 0.002)
    assert isinstance(c, Controller) and isinstance(c, LoopController)
    assert (c.outer_div, c.inner_div) == divisors and c.steps_done == 0
    hover = DroneState(np.zeros((2, 3)), np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1)), np.zeros((2, 3)))
    motors = c.update(hover, Setpoint.hold(np.zeros((2, 3))))
    assert motors.shape == (2, 4) and c.steps_done == 1 and (motors >= 0).all()
    c.update(hover, Setpoint.hold(np.zeros((2, 3))), n_steps=3)
    assert c.steps_done == 4
    c.reset()
    assert c.steps_done == 0
    with pytest.raises(ConfigError, match="loop divisors"):
        type(c)(c.airframe, c.gains, 2, 0.002, (0, 1))
