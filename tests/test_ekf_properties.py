"""The odometry EKF (estimation/ekf.py) for any sequence of inputs (Hypothesis).

Whatever the attitudes, intervals, sensor sigmas and measurements (outliers included):

- the covariance stays symmetric positive definite;
- a prediction is exactly ``P' = F P F^T + Q`` with the constant-acceleration model written out here
  from the state's definition (p' = p + v dt + a dt^2 / 2, v' = v + a dt, a = R (f - b) + g, so
  dp'/db = -R dt^2 / 2 and dv'/db = -R dt), and Q the accelerometer's white noise entering through
  (dt^2 / 2, dt) plus the bias random walk (Q positive semi-definite, so uncertainty is only added to
  what the model carries forward);
- an accepted measurement never grows it (P - P' positive semi-definite);
- a rejected one (the chi-square gate) leaves state and covariance exactly as they were.
"""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from viper_sim.estimation.ekf import EkfConfig, FlowOdometryEkf


def expected_predict(p: np.ndarray, rot: np.ndarray, dt: float, c: EkfConfig) -> np.ndarray:
    eye = np.eye(3)
    f = np.eye(9)
    f[0:3, 3:6] = dt * eye
    f[0:3, 6:9] = -0.5 * dt * dt * rot
    f[3:6, 6:9] = -dt * rot
    g = np.vstack([0.5 * dt * dt * eye, dt * eye, np.zeros((3, 3))])   # how an acceleration error enters
    var_a = c.accel_density ** 2 / dt + c.accel_extra ** 2              # the mean of white noise over dt
    q = g @ g.T * var_a
    q[6:, 6:] += c.accel_bias_walk ** 2 * dt * eye
    q[6:8, 6:8] += c.tilt_leak_walk ** 2 * dt * np.eye(2)                 # body x and y only (a tilt error's leak)
    return f @ p @ f.T + q


def is_spd(p: np.ndarray) -> bool:
    return bool(np.allclose(p, p.T, rtol=0, atol=1e-12 * max(1.0, np.abs(p).max()))
                and np.linalg.eigvalsh(0.5 * (p + p.T)).min() > 0)


def is_psd(m: np.ndarray, scale: float) -> bool:
    return bool(np.linalg.eigvalsh(0.5 * (m + m.T)).min() >= -1e-9 * scale)


rotation = st.tuples(st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(-np.pi, np.pi)).map(
    lambda rpy: Rotation.from_euler("xyz", rpy).as_matrix())
op = st.one_of(
    st.tuples(st.just("predict"), st.tuples(*[st.floats(-15, 15)] * 3), rotation, st.sampled_from([0.002, 0.01, 0.02])),
    st.tuples(st.just("flow"), st.tuples(st.floats(-5, 5), st.floats(-5, 5)), rotation,
              st.sampled_from([0.01, 0.1, 0.5])),
    st.tuples(st.just("outlier"), st.tuples(st.floats(200, 1e4), st.floats(-1e4, 1e4)), rotation,
              st.sampled_from([0.01, 0.1])),
    st.tuples(st.just("range"), st.floats(0.05, 4.0), rotation, st.sampled_from([0.002, 0.02, 0.1])),
)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ops=st.lists(op, min_size=1, max_size=40), takeoff_z=st.floats(0.1, 2.0),
       config=st.sampled_from([EkfConfig(), EkfConfig(accel_extra=0.0, gate_prob=0.99),
                               EkfConfig(sensor_offset=0.03, pos_sigma0=0.1, accel_bias_sigma0=0.3),
                               EkfConfig(tilt_leak_walk=0.05)]))
def test_the_covariance_stays_symmetric_positive_definite_and_moves_the_right_way(ops, takeoff_z, config):
    ekf = FlowOdometryEkf(np.array([1.0, -2.0, takeoff_z]), floor_z=0.0, config=config)
    assert is_spd(ekf.covariance)
    for kind, z, rot, arg in ops:
        x0, p0 = ekf.kf.x.copy(), ekf.covariance
        scale = float(np.abs(p0).max())
        if kind == "predict":
            ekf.predict(np.array(z), rot, arg)
            assert np.allclose(ekf.covariance, expected_predict(p0, rot, arg, config), rtol=1e-9, atol=1e-15)
            accepted = None
        elif kind == "range":
            accepted = ekf.update_range(z, rot, arg)
        else:
            accepted = ekf.update_flow(np.array(z), rot, arg)
            if kind == "outlier":
                # hundreds of rad/s against a velocity of a few m/s (chi-square distance >> 1e4)
                assume_far = abs(z[0]) > 50 * (1 + np.abs(x0[3:6]).max() / max(x0[2] + takeoff_z, 0.05))
                if assume_far:
                    assert not accepted
        if accepted is False:                                   # rejected: nothing moved
            assert np.array_equal(ekf.kf.x, x0) and np.array_equal(ekf.covariance, p0)
        elif accepted:
            assert is_psd(p0 - ekf.covariance, scale)           # information only ever added
        assert is_spd(ekf.covariance), kind
        assert np.isfinite(ekf.kf.x).all()
