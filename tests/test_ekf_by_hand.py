"""The odometry EKF (estimation/ekf.py) against answers derived by hand.

- A known accelerometer bias is estimated with the right sign and axis: the accelerometer reads the
  true specific force plus b (body frame), so a drone at rest that fuses zero flow and a constant range
  must converge to b. A sign flip in the bias Jacobian negates the estimate while the position stays
  almost right, which drift tests never see. Flown level and yawed 90 degrees, so body x is world y.
- One prediction from rest: p = a dt^2 / 2, v = a dt with a = R (f - b) + g.
- The measurement models: derotated flow = R22 (R^T v)_xy / z_s and range = z_s / R22 with z_s the
  sensor's height, and their Jacobians against finite differences of the models written out here.
- The chi-square gate at its boundary: at the initial state the innovation covariance is diagonal and
  known (S = vel_sigma0^2 + sigma^2 per flow axis, pos_sigma0^2 + sigma^2 for the range when level),
  so a sample just inside the 99.9 % quantile is accepted and one just outside rejected; a rejected
  sample changes neither the state nor the covariance, an accepted range sample gives the scalar
  Kalman update.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from viper_sim.estimation.ekf import EkfConfig, FlowOdometryEkf

G = 9.81


def hover_with_bias(bias_body, yaw: float, seconds: float = 40.0):
    rot = Rotation.from_euler("z", yaw).as_matrix()
    ekf = FlowOdometryEkf(np.array([0.5, -1.0, 1.0]), floor_z=0.0)
    f_true = rot.T @ np.array([0.0, 0.0, G])              # at rest: the specific force cancels gravity
    measured = f_true + np.asarray(bias_body, float)
    for k in range(int(seconds * 100)):
        ekf.predict(measured, rot, 0.01)
        ekf.update_flow(np.zeros(2), rot, 0.05)           # at rest: no flow
        if k % 2 == 0:
            ekf.update_range(1.0, rot, 0.005)             # 1 m above the floor, level
    return ekf


@pytest.mark.parametrize("yaw", [0.0, np.pi / 2])
def test_an_injected_accelerometer_bias_is_estimated_with_its_sign_and_axis(yaw):
    bias = np.array([0.08, -0.05, 0.12])
    ekf = hover_with_bias(bias, yaw)
    np.testing.assert_allclose(ekf.accel_bias, bias, atol=0.01)
    assert np.abs(ekf.position_local).max() < 0.02        # and the drone is believed where it is
    assert np.abs(ekf.velocity).max() < 0.01
    # and without a bias, none is invented
    ekf = hover_with_bias(np.zeros(3), yaw, seconds=10.0)
    assert np.abs(ekf.accel_bias).max() < 1e-6


def test_one_prediction_from_rest_by_hand():
    ekf = FlowOdometryEkf(np.zeros(3), floor_z=-1.0)
    rot = Rotation.from_euler("z", np.pi / 2).as_matrix()  # body x points north
    ekf.kf.x[6:9] = [0.1, 0.0, 0.0]                       # believed bias 0.1 along body x = world y
    f = np.array([1.0, 0.0, G])                           # 1 m/s^2 measured along body x
    ekf.predict(f, rot, 0.01)
    a = np.array([0.0, 0.9, 0.0])                         # R (f - b) + g
    np.testing.assert_allclose(ekf.position_local, 0.5 * a * 0.01 ** 2, atol=1e-15)
    np.testing.assert_allclose(ekf.velocity, a * 0.01, atol=1e-15)
    np.testing.assert_allclose(ekf.accel_bias, [0.1, 0.0, 0.0])


def test_the_first_prediction_may_be_any_interval():
    ekf = FlowOdometryEkf(np.zeros(3))
    ekf.predict(np.array([0.0, 0.0, G + 0.2]), np.eye(3), 1.0)      # one 1 s step: 0.2 m/s^2 up
    np.testing.assert_allclose(ekf.position_local, [0.0, 0.0, 0.1], atol=1e-12)
    np.testing.assert_allclose(ekf.velocity, [0.0, 0.0, 0.2], atol=1e-12)


def capture(ekf):
    """Record the (HJacobian, Hx) pair each update hands to filterpy."""
    seen = []
    inner = ekf.kf.update

    def update(z, HJacobian, Hx, R=None, **kw):
        seen.append((HJacobian, Hx))
        return inner(z, HJacobian, Hx, R=R, **kw)

    ekf.kf.update = update
    return seen


def numeric_jacobian(fn, x, eps=1e-7):
    cols = []
    for i in range(len(x)):
        dx = np.zeros_like(x)
        dx[i] = eps
        cols.append((np.asarray(fn(x + dx)) - np.asarray(fn(x - dx))) / (2 * eps))
    return np.column_stack(cols)


def test_flow_and_range_models_and_their_jacobians():
    cfg = EkfConfig(sensor_offset=0.02)
    ekf = FlowOdometryEkf(np.array([0.0, 0.0, 0.8]), floor_z=0.0, config=cfg)
    seen = capture(ekf)
    rot = Rotation.from_euler("xyz", [0.1, -0.15, 0.6]).as_matrix()
    x = np.array([0.1, -0.2, 0.3, 0.4, -0.3, 0.1, 0.01, 0.02, -0.01])
    ekf.kf.x = x.copy()
    ekf.update_flow(np.zeros(2), rot, 1e3)                # a huge sigma: accepted, and the models are what we read
    ekf.update_range(1.0, rot, 1e3)
    (jac_f, hx_f), (jac_r, hx_r) = seen
    r22 = rot[2, 2]
    z_s = x[2] + 0.8 - 0.02 * r22                          # sensor below the IMU by the offset along body -z
    flow = r22 * (rot.T @ x[3:6])[:2] / z_s
    np.testing.assert_allclose(hx_f(x), flow, rtol=1e-12)
    np.testing.assert_allclose(hx_r(x), [z_s / r22], rtol=1e-12)
    np.testing.assert_allclose(jac_f(x), numeric_jacobian(hx_f, x), atol=1e-6)
    np.testing.assert_allclose(jac_r(x), numeric_jacobian(hx_r, x), atol=1e-6)
    # the derotated flow of a level drone 1 m up moving 1 m/s east is 1 rad/s about... along body x
    level = FlowOdometryEkf(np.array([0.0, 0.0, 1.0]))
    seen = capture(level)
    level.update_flow(np.zeros(2), np.eye(3), 1e3)
    np.testing.assert_allclose(seen[0][1](np.r_[0, 0, 0, 1.0, 0, 0, 0, 0, 0]), [1.0, 0.0], rtol=1e-12)


@pytest.mark.parametrize("inside", [True, False])
def test_the_flow_gate_at_its_boundary_and_a_rejected_sample_changes_nothing(inside):
    cfg = EkfConfig()
    ekf = FlowOdometryEkf(np.array([0.0, 0.0, 1.0]), floor_z=0.0, config=cfg)
    sigma = 0.05
    s = cfg.vel_sigma0 ** 2 + sigma ** 2                   # H = [0 0 0 | 1 0 0 | 0..] per axis at rest, 1 m up
    d2 = chi2.ppf(cfg.gate_prob, 2) * (0.99 if inside else 1.01)
    flow = np.array([np.sqrt(d2 * s), 0.0])
    x0, p0 = ekf.kf.x.copy(), ekf.covariance
    accepted = ekf.update_flow(flow, np.eye(3), sigma)
    assert accepted is inside
    assert (ekf.stats.flow_accepted, ekf.stats.flow_rejected) == ((1, 0) if inside else (0, 1))
    if inside:
        # the scalar update on v_x: gain P/(P + sigma^2), variance P sigma^2 / (P + sigma^2)
        k = cfg.vel_sigma0 ** 2 / s
        assert ekf.velocity[0] == pytest.approx(k * flow[0], rel=1e-9)
        assert ekf.covariance[3, 3] == pytest.approx(cfg.vel_sigma0 ** 2 * sigma ** 2 / s, rel=1e-9)
    else:
        assert np.array_equal(ekf.kf.x, x0) and np.array_equal(ekf.covariance, p0)


@pytest.mark.parametrize("inside", [True, False])
def test_the_range_gate_at_its_boundary_and_the_scalar_update(inside):
    cfg = EkfConfig()
    ekf = FlowOdometryEkf(np.array([0.0, 0.0, 1.0]), floor_z=0.0, config=cfg)
    sigma = 0.01
    s = cfg.pos_sigma0 ** 2 + sigma ** 2
    innovation = np.sqrt(chi2.ppf(cfg.gate_prob, 1) * s) * (0.99 if inside else 1.01)
    x0, p0 = ekf.kf.x.copy(), ekf.covariance
    accepted = ekf.update_range(1.0 + innovation, np.eye(3), sigma)
    assert accepted is inside
    assert (ekf.stats.range_accepted, ekf.stats.range_rejected) == ((1, 0) if inside else (0, 1))
    if inside:
        k = cfg.pos_sigma0 ** 2 / s
        assert ekf.position_local[2] == pytest.approx(k * innovation, rel=1e-9)
        assert ekf.covariance[2, 2] == pytest.approx(cfg.pos_sigma0 ** 2 * sigma ** 2 / s, rel=1e-9)
    else:
        assert np.array_equal(ekf.kf.x, x0) and np.array_equal(ekf.covariance, p0)


def test_an_outlier_among_good_samples_is_rejected_and_does_not_shrink_the_covariance():
    ekf = hover_with_bias(np.zeros(3), 0.0, seconds=2.0)
    rot = np.eye(3)
    ekf.predict(np.array([0.0, 0.0, G]), rot, 0.01)
    x0, p0 = ekf.kf.x.copy(), ekf.covariance
    assert not ekf.update_flow(np.array([3.0, -2.0]), rot, 0.05)     # 3 rad/s at rest: far outside
    assert not ekf.update_range(2.5, rot, 0.005)                     # 1.5 m off
    assert not ekf.update_flow(np.array([-4.0, 1.0]), rot, 0.05)
    assert (ekf.stats.flow_rejected, ekf.stats.range_rejected) == (2, 1)   # each rejection counted
    assert np.array_equal(ekf.kf.x, x0) and np.array_equal(ekf.covariance, p0)
    # the next good sample is fused from exactly that state
    assert ekf.update_flow(np.zeros(2), rot, 0.05)
    assert ekf.covariance[3, 3] < p0[3, 3]


# --- the gyro-only attitude (fifth session, issue 27: these were "no tests" outside test_estimation.py) -----


def test_the_so3_exponential_is_the_rotation_by_the_rotation_vector():
    from viper_sim.estimation.ekf import _expm_so3

    rng = np.random.default_rng(27)
    # Rodrigues: exp([w]x) rotates by |w| about w / |w|; scipy's rotation vector is an independent reference
    for w in [np.array([0.3, 0.0, 0.0]), np.array([0.0, -1.2, 0.0]), np.array([0.0, 0.0, 2.5]),
              *rng.normal(0.0, 1.0, (20, 3)), np.array([0.0, 0.0, np.pi])]:
        np.testing.assert_allclose(_expm_so3(w), Rotation.from_rotvec(w).as_matrix(), atol=1e-12)
    # a quarter turn about z takes x to y: exp(w) x = R x with the skew matrix [w]x of w, not its transpose
    np.testing.assert_allclose(_expm_so3(np.array([0.0, 0.0, np.pi / 2])) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0],
                               atol=1e-15)
    # below 1e-9 rad: the first-order form I + [w]x (the second-order term is under 1e-18)
    w = np.array([3e-10, -2e-10, 5e-10])
    skew = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    assert np.array_equal(_expm_so3(w), np.eye(3) + skew)
    assert np.array_equal(_expm_so3(np.zeros(3)), np.eye(3))
    # just above it the closed form is used, and agrees with the first-order one to rounding
    w = np.array([0.0, 0.0, 2e-9])
    np.testing.assert_allclose(_expm_so3(w), np.eye(3) + np.array([[0, -2e-9, 0], [2e-9, 0, 0], [0, 0, 0]]),
                               atol=1e-17)


def test_the_gyro_integrator_turns_the_attitude_about_body_axes_and_stays_a_rotation():
    from viper_sim.estimation.ekf import AttitudeIntegrator

    rot0 = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    a = AttitudeIntegrator(rot0)
    rot0[0, 0] = 5.0  # the integrator keeps its own copy
    assert a.rot[0, 0] == pytest.approx(0.0, abs=1e-15)
    # a body-x rate of 0.5 rad/s for 0.2 s: R = Rz(90 deg) Rx(0.1) (body axes: multiplied on the right)
    out = a.step(np.array([0.5, 0.0, 0.0]), 0.2, accel=np.array([100.0, 0.0, 0.0]))  # accel is ignored
    expected = Rotation.from_euler("z", 90, degrees=True).as_matrix() @ Rotation.from_rotvec([0.1, 0, 0]).as_matrix()
    np.testing.assert_allclose(out, expected, atol=1e-12)
    assert out is a.rot
    # body x is world y after the yaw: the turn is about world y, so world z tilts toward world x, not y
    assert (out @ [0.0, 0.0, 1.0])[0] == pytest.approx(np.sin(0.1), abs=1e-12)
    # a matrix that is not quite a rotation is projected back onto the nearest rotation (SVD: U V^T)
    b = AttitudeIntegrator(np.diag([1.01, 0.99, 1.0]))
    np.testing.assert_allclose(b.step(np.zeros(3), 0.01), np.eye(3), atol=1e-15)
    skewed = np.eye(3) + np.array([[0.0, 0.02, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    r = AttitudeIntegrator(skewed).step(np.zeros(3), 0.01)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-14)
    u, _, vt = np.linalg.svd(skewed)
    np.testing.assert_allclose(r, u @ vt, atol=1e-15)


# --- anchor ranges (the UWB fix; fifth session, issue 27: "no tests" among the EKF's own files) ------------------
# d = |p + takeoff - anchor|, H = (p + takeoff - anchor)^T / d on the position block. At the initial state P is
# pos_sigma0^2 I on the position, so S = pos_sigma0^2 |H|^2 + sigma^2 = pos_sigma0^2 + sigma^2.

TAKEOFF = np.array([1.0, 2.0, 1.0])


def _anchor_distance(ekf, anchor):
    return float(np.linalg.norm(ekf.kf.x[:3] + TAKEOFF - np.asarray(anchor, float)))


@pytest.mark.parametrize("inside", [True, False])
def test_an_anchor_range_at_the_gate_boundary_and_the_scalar_update(inside):
    cfg = EkfConfig()
    ekf = FlowOdometryEkf(TAKEOFF, floor_z=0.0, config=cfg)
    anchor = TAKEOFF + [0.0, 4.0, 0.0]  # 4 m north of the take-off point
    sigma = 0.01
    s = cfg.pos_sigma0 ** 2 + sigma ** 2
    innovation = np.sqrt(chi2.ppf(cfg.gate_prob, 1) * s) * (0.99 if inside else 1.01)
    x0, p0 = ekf.kf.x.copy(), ekf.covariance
    assert ekf.update_anchor_range(4.0 + innovation, anchor, sigma) is inside
    assert (ekf.stats.uwb_accepted, ekf.stats.uwb_rejected, ekf.stats.uwb_reacquired) == \
        ((1, 0, 0) if inside else (0, 1, 0))
    if inside:
        # H = (0, -1, 0): a longer range than predicted moves the estimate away from the anchor, south
        k = cfg.pos_sigma0 ** 2 / s
        assert ekf.kf.x[1] == pytest.approx(-k * innovation, rel=1e-9)
        assert ekf.kf.x[0] == pytest.approx(0.0, abs=1e-15) and ekf.kf.x[2] == pytest.approx(0.0, abs=1e-15)
        assert ekf.covariance[1, 1] == pytest.approx(cfg.pos_sigma0 ** 2 * sigma ** 2 / s, rel=1e-9)
        assert ekf.covariance[0, 0] == pytest.approx(cfg.pos_sigma0 ** 2, rel=1e-12)
    else:
        assert np.array_equal(ekf.kf.x, x0) and np.array_equal(ekf.covariance, p0)


def test_an_anchor_range_pulls_the_estimate_along_the_line_to_the_anchor():
    cfg = EkfConfig()
    ekf = FlowOdometryEkf(TAKEOFF, floor_z=0.0, config=cfg)
    anchor = list(TAKEOFF + [3.0, 4.0, 0.0])  # 5 m away, given as a list
    sigma = 0.01
    e = 0.001  # well inside the gate
    assert ekf.update_anchor_range(5.0 + e, anchor, sigma)
    # H = -(0.6, 0.8, 0); K = pos_sigma0^2 H^T / S: the estimate moves e * pos_sigma0^2 / S away from the anchor
    f = cfg.pos_sigma0 ** 2 / (cfg.pos_sigma0 ** 2 + sigma ** 2)
    np.testing.assert_allclose(ekf.kf.x[:3], -np.array([0.6, 0.8, 0.0]) * e * f, rtol=1e-9, atol=1e-15)
    # 0.5 m from the anchor the direction is still a unit vector: H = -(1, 0, 0)
    ekf = FlowOdometryEkf(TAKEOFF, floor_z=0.0, config=cfg)
    assert ekf.update_anchor_range(0.5 + e, TAKEOFF + [0.5, 0.0, 0.0], sigma)
    np.testing.assert_allclose(ekf.kf.x[:3], [-e * f, 0.0, 0.0], rtol=1e-9, atol=1e-15)
    # at the anchor itself the range has no direction: the fix is taken and changes nothing
    ekf = FlowOdometryEkf(TAKEOFF, floor_z=0.0, config=cfg)
    p0 = ekf.covariance
    assert ekf.update_anchor_range(0.001, TAKEOFF.copy(), sigma)
    assert np.array_equal(ekf.kf.x, np.zeros(9)) and np.allclose(ekf.covariance, p0, rtol=0, atol=1e-18)


def test_most_recent_fixes_refused_widen_the_position_and_take_the_fix():
    cfg = EkfConfig(uwb_reacquire=4)  # more than 4 // 2 = 2 of the last 4 refused
    ekf = FlowOdometryEkf(TAKEOFF, floor_z=0.0, config=cfg)
    anchor = TAKEOFF + [0.0, 4.0, 0.0]
    sigma = 0.01
    assert not ekf.update_anchor_range(4.5, anchor, sigma)  # 0.5 m off: far outside the gate
    assert not ekf.update_anchor_range(4.5, anchor, sigma)  # two refused of the last four: not yet
    assert (ekf.stats.uwb_rejected, ekf.stats.uwb_reacquired) == (2, 0)
    p = cfg.pos_sigma0 ** 2
    assert ekf.update_anchor_range(4.5, anchor, sigma)  # the third: P += |y|^2 I (y = 0.5 m), then the update
    assert (ekf.stats.uwb_accepted, ekf.stats.uwb_rejected, ekf.stats.uwb_reacquired) == (1, 2, 1)
    wide = p + 0.25
    assert ekf.kf.x[1] == pytest.approx(-wide / (wide + sigma ** 2) * 0.5, rel=1e-9)
    assert ekf.covariance[0, 0] == pytest.approx(wide, rel=1e-9)  # widened across the line too, not updated
    assert ekf.covariance[1, 1] == pytest.approx(wide * sigma ** 2 / (wide + sigma ** 2), rel=1e-9)
    # the count starts again: the next two refusals are only refused, the third is taken again
    for rejected in (3, 4):
        assert not ekf.update_anchor_range(_anchor_distance(ekf, anchor) + 0.5, anchor, sigma)
        assert (ekf.stats.uwb_rejected, ekf.stats.uwb_reacquired) == (rejected, 1)
    assert ekf.update_anchor_range(_anchor_distance(ekf, anchor) + 0.5, anchor, sigma)
    assert (ekf.stats.uwb_accepted, ekf.stats.uwb_rejected, ekf.stats.uwb_reacquired) == (2, 4, 2)


def test_only_the_last_uwb_reacquire_fixes_count():
    cfg = EkfConfig(uwb_reacquire=4)
    ekf = FlowOdometryEkf(TAKEOFF, floor_z=0.0, config=cfg)
    anchor = TAKEOFF + [0.0, 4.0, 0.0]
    sigma = 0.01

    def good():
        assert ekf.update_anchor_range(_anchor_distance(ekf, anchor), anchor, sigma)

    def bad():
        return ekf.update_anchor_range(_anchor_distance(ekf, anchor) + 0.5, anchor, sigma)

    # refused, taken, taken, refused, refused: two of the last four (the first has left the window)
    assert not bad()
    good()
    good()
    assert not bad() and not bad() and ekf.stats.uwb_reacquired == 0
    ekf = FlowOdometryEkf(TAKEOFF, floor_z=0.0, config=cfg)
    assert not bad() and not bad()
    for _ in range(4):
        good()  # the two refusals leave the window of four
    assert ekf.stats.uwb_accepted == 4
    assert not bad() and not bad() and ekf.stats.uwb_reacquired == 0
    good()
    assert bad() and ekf.stats.uwb_reacquired == 1  # refused, refused, taken, refused: three of the last four


def test_the_height_is_measured_from_the_floor_and_the_counts_add_up():
    cfg = EkfConfig()
    # take-off 1.5 m up (global), the floor at 0.5 m: 1.0 m above the floor
    ekf = FlowOdometryEkf(np.array([0.0, 0.0, 1.5]), floor_z=0.5, config=cfg)
    assert ekf.h0 == 1.0
    assert ekf.sensor_height(np.zeros(9), 1.0) == pytest.approx(1.0 - cfg.sensor_offset)
    # a level range of exactly that height is the prediction: taken, and nothing moves
    for k in (1, 2, 3):
        assert ekf.update_range(1.0 - cfg.sensor_offset, np.eye(3), 0.005)
        assert ekf.stats.range_accepted == k
        assert ekf.position_local[2] == pytest.approx(0.0, abs=1e-12)
    for k in (1, 2):
        assert not ekf.update_range(2.0, np.eye(3), 0.005)
        assert ekf.stats.range_rejected == k
    for k in (1, 2):
        assert ekf.update_flow(np.zeros(2), np.eye(3), 0.05)
        assert ekf.stats.flow_accepted == k


def test_innovation_statistics_are_kept_only_when_asked():
    cfg = EkfConfig()
    sigma = 0.05
    flow = np.array([0.1, -0.05])
    plain = FlowOdometryEkf(np.array([0.0, 0.0, 1.0]), floor_z=0.0, config=cfg)
    assert plain.update_flow(flow, np.eye(3), sigma) and plain.stats.nis_flow == []
    kept = FlowOdometryEkf(np.array([0.0, 0.0, 1.0]), floor_z=0.0, config=cfg, keep_nis=True)
    assert kept.update_flow(flow, np.eye(3), sigma)
    # at the initial state, at rest 1 m up: S = (vel_sigma0^2 + sigma^2) I, so NIS = |flow|^2 / S
    s = cfg.vel_sigma0 ** 2 + sigma ** 2
    assert kept.stats.nis_flow == [pytest.approx(float(flow @ flow) / s, rel=1e-9)]


def test_a_non_finite_range_is_refused_without_counting_toward_the_reacquire():
    # A NaN distance fails the gate; before, it counted as a refusal, and once most recent fixes were refused the
    # reacquire branch fused it and made the whole state NaN. Now it is refused outright and leaves the filter and
    # the reacquire memory as they were: three NaNs with uwb_reacquire = 4 (more than 2 refusals would reacquire).
    e = FlowOdometryEkf(np.array([0.0, 0.0, 1.0]), config=EkfConfig(uwb_reacquire=4))
    x0, p0 = e.kf.x.copy(), e.kf.P.copy()
    for _ in range(3):
        assert e.update_anchor_range(float("nan"), np.array([0.0, 4.0, 1.0]), 0.01) is False
    assert np.array_equal(e.kf.x, x0) and np.array_equal(e.kf.P, p0)
    assert e.stats.uwb_rejected == 3 and e.stats.uwb_reacquired == 0
    # a finite range after them is fused as usual (the estimate is at the truth: accepted)
    assert e.update_anchor_range(4.0, np.array([0.0, 4.0, 1.0]), 0.01) is True
    assert np.isfinite(e.kf.x).all()
