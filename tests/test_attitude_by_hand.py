"""The attitude helpers (control/attitude.py) against scipy's rotations and cases worked out by hand.

Quaternions are MuJoCo's (w, x, y, z), body to world. conj(q) (x) q_d is the rotation R^T R_d (the
desired attitude seen from the body); tilt_yaw_quaternion(d, yaw) is the shortest rotation taking
world z onto d, followed by the yaw about the new body z; held_yaw keeps the heading a setpoint
without a yaw found.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from viper_sim.control.attitude import held_yaw, quat_error_matrix, tilt_yaw_quaternion


def wxyz(r: Rotation) -> np.ndarray:
    q = np.atleast_2d(r.as_quat())
    return q[:, [3, 0, 1, 2]]


def same_rotation(q1, q2, tol=1e-12):
    """Unit quaternions q and -q are the same rotation."""
    q1, q2 = np.atleast_2d(q1), np.atleast_2d(q2)
    return np.all(np.minimum(np.abs(q1 - q2).max(1), np.abs(q1 + q2).max(1)) < tol)


def error(q, q_d):
    return np.matmul(quat_error_matrix(q_d), q[:, :, None])[:, :, 0]


def test_the_error_quaternion_is_the_body_frame_rotation_to_the_setpoint():
    R = Rotation.random(50, random_state=3)
    Rd = Rotation.random(50, random_state=4)
    got = error(wxyz(R), wxyz(Rd))
    want = wxyz(R.inv() * Rd)
    assert np.abs(got - want).max() < 1e-12          # the product itself, sign included
    assert np.linalg.norm(got, axis=1) == pytest.approx(np.ones(50))


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_the_error_of_a_rotation_about_one_axis(axis):
    """Level, setpoint turned 0.6 rad about one body axis: (cos 0.3, sin 0.3 e_axis)."""
    rotvec = np.zeros(3)
    rotvec[axis] = 0.6
    got = error(wxyz(Rotation.identity()), wxyz(Rotation.from_rotvec(rotvec)))[0]
    want = np.zeros(4)
    want[0], want[1 + axis] = np.cos(0.3), np.sin(0.3)
    assert got == pytest.approx(want, abs=1e-12)
    # and the other way round: at the setpoint's attitude, a level setpoint is the reverse turn
    got = error(wxyz(Rotation.from_rotvec(rotvec)), wxyz(Rotation.identity()))[0]
    want[1 + axis] *= -1
    assert got == pytest.approx(want, abs=1e-12)


def test_no_error_at_the_setpoint():
    q = wxyz(Rotation.random(5, random_state=8))
    assert error(q, q) == pytest.approx(np.tile([1.0, 0, 0, 0], (5, 1)), abs=1e-12)


@pytest.mark.parametrize("d, q", [
    ((1.0, 0.0, 1.0), (np.cos(np.pi / 8), 0.0, np.sin(np.pi / 8), 0.0)),     # 45 deg about +y
    ((0.0, 1.0, 1.0), (np.cos(np.pi / 8), -np.sin(np.pi / 8), 0.0, 0.0)),    # 45 deg about -x
    ((0.0, 0.0, 5.0), (1.0, 0.0, 0.0, 0.0)),
    ((-3.0, 0.0, 3.0 * np.sqrt(3.0)), (np.cos(np.pi / 12), 0.0, -np.sin(np.pi / 12), 0.0)),  # 30 deg about -y
])
def test_tilt_without_yaw_by_hand(d, q):
    got = tilt_yaw_quaternion(np.array([d]), np.array([0.0]))[0]
    assert got == pytest.approx(q, abs=1e-12)


def test_yaw_alone_turns_about_z():
    got = tilt_yaw_quaternion(np.array([[0.0, 0.0, 9.81]] * 3), np.array([0.5, -2.0, np.pi / 2]))
    want = np.array([[np.cos(h), 0, 0, np.sin(h)] for h in (0.25, -1.0, np.pi / 4)])
    assert got == pytest.approx(want, abs=1e-12)


def test_tilt_then_yaw_is_the_shortest_arc_followed_by_the_body_yaw():
    rng = np.random.default_rng(9)
    d = rng.normal(size=(40, 3))
    d[:, 2] = np.abs(d[:, 2]) + 0.05                 # any direction above the horizon
    d *= rng.uniform(0.1, 30, size=(40, 1))          # and any length
    yaw = rng.uniform(-3.1, 3.1, size=40)
    got = tilt_yaw_quaternion(d, yaw)
    for i in range(40):
        b3 = d[i] / np.linalg.norm(d[i])
        axis = np.cross([0, 0, 1.0], b3)
        tilt = Rotation.from_rotvec(axis / np.linalg.norm(axis) * np.arccos(b3[2]))
        want = wxyz(tilt * Rotation.from_euler("z", yaw[i]))
        assert same_rotation(got[i], want, 1e-9), i
    assert np.linalg.norm(got, axis=1) == pytest.approx(np.ones(40), abs=1e-12)
    # the norm handed in is the one used
    assert tilt_yaw_quaternion(d, yaw, np.linalg.norm(d, axis=1)) == pytest.approx(got, abs=1e-12)


def test_held_yaw():
    level = wxyz(Rotation.identity())
    yawed = wxyz(Rotation.from_euler("z", [[0.4], [-2.5]]))
    sp = np.array([1.0, 2.0])
    # a setpoint yaw is flown and the held one kept as it was
    assert held_yaw(sp, None, yawed) == (sp, None)
    got = held_yaw(sp, np.array([0.3, 0.3]), level)
    assert got[0] is sp and got[1] == pytest.approx([0.3, 0.3])
    # no setpoint yaw: the heading now is captured once, then kept whatever the drone does
    fly, held = held_yaw(None, None, yawed)
    assert fly == pytest.approx([0.4, -2.5]) and held == pytest.approx([0.4, -2.5])
    fly, held2 = held_yaw(None, held, level)
    assert fly == pytest.approx([0.4, -2.5]) and held2 == pytest.approx([0.4, -2.5])
