"""mavlink/frames.py by hand: known vectors in, known vectors out (ENU <-> NED, FLU <-> FRD), attitude quaternions
and Euler angles of hand-built attitudes, heading wrap boundaries, the geodetic tangent plane against the published
lengths of a degree (WGS-84), and the ISA atmosphere against its published table.

Every expected value is worked out from the conventions in the module docstring (ENU: x east, y north, z up;
FLU: forward, left, up; NED: north, east, down; FRD: forward, right, down; quaternions (w, x, y, z), body -> world)
or taken from a published table, never read off the code.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from viper_sim.errors import ConfigError
from viper_sim.mavlink import frames
from viper_sim.mavlink.frames import (
    GRAVITY,
    GeodeticHome,
    enu_to_ned,
    euler_ned_frd,
    euler_ned_frd_of_enu_flu,
    flu_to_frd,
    frd_to_flu,
    ned_to_enu,
    pressure_at_altitude,
    quat_enu_flu_to_ned_frd,
    quat_ned_frd_to_enu_flu,
    temperature_at_altitude,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
)

S = math.sqrt(0.5)


# --- an independent quaternion toolkit (Hamilton product, q v q*) -------------------------------------------------
def qmul(p, q):
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return np.array([pw * qw - px * qx - py * qy - pz * qz,
                     pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx,
                     pw * qz + px * qy - py * qx + pz * qw])


def rotate(q, v):
    """Body vector v -> world with the body -> world quaternion q, as q (0, v) q*."""
    q = np.asarray(q, float) / np.linalg.norm(q)
    conj = q * [1, -1, -1, -1]
    return qmul(qmul(q, [0.0, *v]), conj)[1:]


def axis_angle(axis, deg):
    a = math.radians(deg) / 2
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.array([math.cos(a), *(math.sin(a) * axis)])


def qx(deg):
    return axis_angle([1, 0, 0], deg)


def qy(deg):
    return axis_angle([0, 1, 0], deg)


def qz(deg):
    return axis_angle([0, 0, 1], deg)


def same_rotation(a, b, tol=1e-12):
    """Quaternions equal up to sign (both represent the same rotation)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return min(np.abs(a - b).max(), np.abs(a + b).max()) < tol


# --- vectors ------------------------------------------------------------------------------------------------------
def test_enu_ned_swap_of_a_known_vector_and_its_inverse():
    # 1 m east, 2 m north, 3 m up = 2 m north, 1 m east, -3 m down
    assert enu_to_ned([1.0, 2.0, 3.0]).tolist() == [2.0, 1.0, -3.0]
    assert ned_to_enu([2.0, 1.0, -3.0]).tolist() == [1.0, 2.0, 3.0]
    # pure axes
    assert enu_to_ned([1, 0, 0]).tolist() == [0, 1, 0]      # east is NED y
    assert enu_to_ned([0, 1, 0]).tolist() == [1, 0, 0]      # north is NED x
    assert enu_to_ned([0, 0, 1]).tolist() == [0, 0, -1]     # up is minus down
    assert ned_to_enu([0, 0, 5.0]).tolist() == [0, 0, -5.0]  # 5 m below is z = -5
    # batches (..., 3) keep their shape, each row converted
    batch = np.array([[[1.0, 2.0, 3.0], [-4.0, 5.0, -6.0]]])
    out = enu_to_ned(batch)
    assert out.shape == (1, 2, 3)
    assert out.tolist() == [[[2.0, 1.0, -3.0], [5.0, -4.0, 6.0]]]
    assert ned_to_enu(out).tolist() == batch.tolist()
    # integers in, floats out
    assert enu_to_ned([1, 2, 3]).dtype == np.float64


def test_flu_frd_of_known_body_vectors():
    # forward stays forward, left is minus right, up is minus down
    assert flu_to_frd([1.0, 2.0, 3.0]).tolist() == [1.0, -2.0, -3.0]
    assert frd_to_flu([1.0, -2.0, -3.0]).tolist() == [1.0, 2.0, 3.0]
    assert flu_to_frd([0, 0, GRAVITY]).tolist() == [0, 0, -GRAVITY]  # specific force at rest: up is -z in FRD
    assert flu_to_frd([1, 2, 3]).dtype == np.float64 and frd_to_flu([1, 2, 3]).tolist() == [1.0, -2.0, -3.0]
    out = frd_to_flu(np.array([[1.0, 1.0, 1.0], [0.0, -3.0, 2.0]]))
    assert out.shape == (2, 3) and out.tolist() == [[1.0, -1.0, -1.0], [0.0, 3.0, -2.0]]
    assert GRAVITY == 9.80665  # standard gravity (CGPM 1901)


# --- attitude quaternions -----------------------------------------------------------------------------------------
def test_level_attitudes_by_heading():
    # level, nose east (ENU identity): in NED the nose points east, i.e. heading +90 deg about down
    assert same_rotation(quat_enu_flu_to_ned_frd([1.0, 0, 0, 0]), [S, 0, 0, S])
    # level, nose north (ENU yaw +90 about up): NED identity
    assert same_rotation(quat_enu_flu_to_ned_frd(qz(90)), [1.0, 0, 0, 0])
    # level, nose west (ENU yaw 180): NED heading 270 = -90 deg
    assert same_rotation(quat_enu_flu_to_ned_frd(qz(180)), qz(-90))
    # level, nose south (ENU yaw -90): NED heading 180
    assert same_rotation(quat_enu_flu_to_ned_frd(qz(-90)), [0, 0, 0, 1.0])
    # and back
    assert same_rotation(quat_ned_frd_to_enu_flu([1.0, 0, 0, 0]), qz(90))
    assert same_rotation(quat_ned_frd_to_enu_flu([S, 0, 0, S]), [1.0, 0, 0, 0])
    assert same_rotation(quat_ned_frd_to_enu_flu([0, 0, 0, 1.0]), qz(-90))


def test_roll_keeps_its_sign_and_pitch_changes_it():
    # nose north; FLU roll +30 (about forward, left side up = right wing down) is FRD roll +30 (right wing down)
    assert same_rotation(quat_enu_flu_to_ned_frd(qmul(qz(90), qx(30))), qx(30))
    # FLU pitch +20 about left turns the nose down; FRD pitch +20 about right turns it up: the sign flips
    assert same_rotation(quat_enu_flu_to_ned_frd(qmul(qz(90), qy(20))), qy(-20))
    # and the inverse direction
    assert same_rotation(quat_ned_frd_to_enu_flu(qy(15)), qmul(qz(90), qy(-15)))
    assert same_rotation(quat_ned_frd_to_enu_flu(qx(-40)), qmul(qz(90), qx(-40)))


def test_quaternions_rotate_every_body_vector_to_the_same_world_vector():
    """For any attitude: world_ned(R_ned * frd(v)) == ned(R_enu * v), checked with q v q*, not matrices."""
    rng = np.random.default_rng(27)
    qs = list(rng.normal(size=(60, 4)))
    # 180-degree turns (trace <= 0: each branch of a matrix -> quaternion conversion) and near them
    qs += [np.array(q, float) for q in ([0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [0, 1, 1, 0], [0, 1, 0, 1],
                                        [0, 0, 1, 1], [0.01, 1, 0.2, -0.1], [0.01, -0.1, 1, 0.3],
                                        [0.02, 0.2, -0.1, 1], [-0.3, 0.5, -0.6, 0.5])]
    vs = [np.array(v, float) for v in ([1, 0, 0], [0, 1, 0], [0, 0, 1], [0.3, -0.7, 1.9])]
    for q in qs:
        q = q / np.linalg.norm(q)
        q_ned = quat_enu_flu_to_ned_frd(q)
        assert np.linalg.norm(q_ned) == pytest.approx(1.0, abs=1e-12)
        assert q_ned[0] >= 0.0  # the w >= 0 representative
        for v in vs:
            assert rotate(q_ned, flu_to_frd(v)) == pytest.approx(enu_to_ned(rotate(q, v)), abs=1e-9)
        q_back = quat_ned_frd_to_enu_flu(q_ned)
        assert q_back[0] >= 0.0
        assert same_rotation(q_back, q, tol=1e-9)
        # the inverse conversion on its own, from a random NED attitude
        q_enu = quat_ned_frd_to_enu_flu(q)
        for v in vs:
            assert rotate(q_enu, frd_to_flu(v)) == pytest.approx(ned_to_enu(rotate(q, v)), abs=1e-9)


def test_half_turns_come_out_exactly():
    # inverted, nose north (180 about NED north): FRD x -> north, FRD y (east) -> west, FRD z (down) -> up;
    # so FLU x -> north, FLU y (= -FRD y) -> east, FLU z (= -FRD z) -> down
    q = quat_ned_frd_to_enu_flu([0, 1.0, 0, 0])
    assert rotate(q, [1, 0, 0]) == pytest.approx([0, 1, 0], abs=1e-12)
    assert rotate(q, [0, 1, 0]) == pytest.approx([1, 0, 0], abs=1e-12)
    assert rotate(q, [0, 0, 1]) == pytest.approx([0, 0, -1], abs=1e-12)
    assert same_rotation(q, [0, S, S, 0])  # a half turn about (east + north) / sqrt 2: w = 0
    # inverted, nose south (180 about NED east): FRD x -> south, FRD y -> east, FRD z -> up;
    # so FLU x -> south, FLU y -> west, FLU z -> down
    q = quat_ned_frd_to_enu_flu([0, 0, 1.0, 0])
    assert rotate(q, [1, 0, 0]) == pytest.approx([0, -1, 0], abs=1e-12)
    assert rotate(q, [0, 1, 0]) == pytest.approx([-1, 0, 0], abs=1e-12)
    assert rotate(q, [0, 0, 1]) == pytest.approx([0, 0, -1], abs=1e-12)
    # level, nose south (180 about NED down): in ENU a yaw of -90
    assert same_rotation(quat_ned_frd_to_enu_flu([0, 0, 0, 1.0]), qz(-90))


def test_non_unit_quaternions_are_normalised():
    assert same_rotation(quat_enu_flu_to_ned_frd([2.0, 0, 0, 0]), [S, 0, 0, S])
    assert same_rotation(quat_ned_frd_to_enu_flu(3.0 * qx(30)), qmul(qz(90), qx(30)))
    assert np.linalg.norm(quat_enu_flu_to_ned_frd([0.0, 0.0, 0.0, 5.0])) == pytest.approx(1.0)
    # results near the identity (the trace branch of the matrix conversion), from scaled quaternions
    assert same_rotation(quat_enu_flu_to_ned_frd(2.0 * qz(90)), [1.0, 0, 0, 0])
    assert same_rotation(quat_ned_frd_to_enu_flu(0.5 * qz(30)), qz(60))      # NED heading 30 = ENU yaw 60
    assert same_rotation(quat_ned_frd_to_enu_flu(4.0 * qmul(qz(10), qx(5))), qmul(qz(80), qx(5)))


def rodrigues(axis, deg):
    """Rotation matrix of a turn by deg about axis (Rodrigues' formula)."""
    n = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -n[2], n[1]], [n[2], 0, -n[0]], [-n[1], n[0], 0]])
    t = math.radians(deg)
    return np.eye(3) + math.sin(t) * k + (1 - math.cos(t)) * k @ k


@pytest.mark.parametrize("deg", [0, 30, 100, 120, 125, 150, 170, 180])
def test_matrix_to_quaternion_on_every_branch(deg):
    """Every turn (axes with zero components and both signs, angles past 120 deg where the trace is <= 0) comes out as
    the quaternion (cos, sin * axis) of that turn, w >= 0."""
    vals = (-0.8, -0.6, 0.0, 0.6, 0.8)
    for axis in [(a, b, c) for a in vals for b in vals for c in vals if (a, b, c) != (0.0, 0.0, 0.0)]:
        q = frames._quat_from_matrix(rodrigues(axis, deg))
        assert np.all(np.isfinite(q)) and q[0] >= 0 and np.linalg.norm(q) == pytest.approx(1.0)
        assert same_rotation(q, axis_angle(axis, deg), tol=1e-9), (axis, deg)


# --- Euler angles -------------------------------------------------------------------------------------------------
def test_euler_angles_of_hand_built_attitudes():
    d = math.radians
    assert euler_ned_frd([1.0, 0, 0, 0]) == pytest.approx((0, 0, 0))
    assert euler_ned_frd(qx(30)) == pytest.approx((d(30), 0, 0))
    assert euler_ned_frd(qy(20)) == pytest.approx((0, d(20), 0))
    assert euler_ned_frd(qy(-20)) == pytest.approx((0, d(-20), 0))
    assert euler_ned_frd(qz(-120)) == pytest.approx((0, 0, d(-120)))
    # ZYX (yaw, then pitch, then roll): q = qz(yaw) qy(pitch) qx(roll)
    for roll, pitch, yaw in ((10, 20, 30), (-35, 5, 170), (60, -40, -100), (-170, 80, 1)):
        q = qmul(qz(yaw), qmul(qy(pitch), qx(roll)))
        assert euler_ned_frd(q) == pytest.approx((d(roll), d(pitch), d(yaw)), abs=1e-9)
    # pitch at the gimbal-lock ends is clamped, not NaN (a slightly denormalised quaternion would give asin(1+eps))
    p = euler_ned_frd(qy(90) * (1 + 1e-12))[1]
    assert p == pytest.approx(math.pi / 2) and not math.isnan(p)
    assert euler_ned_frd(qy(-90) * (1 + 1e-12))[1] == pytest.approx(-math.pi / 2)
    # the same clamp on the ENU path: FLU pitch +90 (nose straight down) is FRD pitch -90
    assert euler_ned_frd_of_enu_flu(qy(90) * (1 + 1e-12))[1] == pytest.approx(-math.pi / 2)
    assert euler_ned_frd_of_enu_flu(qy(-90) * (1 + 1e-12))[1] == pytest.approx(math.pi / 2)


def test_euler_of_an_enu_attitude_is_roll_minus_pitch_and_heading_from_north():
    d = math.radians
    # nose east, level: heading 90
    assert euler_ned_frd_of_enu_flu([1.0, 0, 0, 0]) == pytest.approx((0, 0, d(90)))
    # nose north: heading 0; nose west: heading -90; nose south: 180 (pi, the top of (-pi, pi])
    assert euler_ned_frd_of_enu_flu(qz(90)) == pytest.approx((0, 0, 0), abs=1e-12)
    assert euler_ned_frd_of_enu_flu(qz(180)) == pytest.approx((0, 0, d(-90)))
    assert euler_ned_frd_of_enu_flu(qz(-90))[2] == pytest.approx(math.pi)
    # nose north, FLU pitch +20 (nose down) = FRD pitch -20; FLU roll +30 = FRD roll +30
    assert euler_ned_frd_of_enu_flu(qmul(qz(90), qy(20))) == pytest.approx((0, d(-20), 0), abs=1e-12)
    assert euler_ned_frd_of_enu_flu(qmul(qz(90), qx(30))) == pytest.approx((d(30), 0, 0), abs=1e-12)
    # ENU yaw 45 (north-east), roll 10, pitch -15 (nose up in FLU): NED heading 45, roll 10, pitch 15
    q = qmul(qz(45), qmul(qy(-15), qx(10)))
    assert euler_ned_frd_of_enu_flu(q) == pytest.approx((d(10), d(15), d(45)), abs=1e-9)
    # ENU yaw 135 (north-west): NED heading -45
    assert euler_ned_frd_of_enu_flu(qz(135))[2] == pytest.approx(d(-45))


# --- headings -----------------------------------------------------------------------------------------------------
def test_heading_conversion_and_its_wrap_boundaries():
    pi = math.pi
    assert yaw_enu_to_ned(0.0) == pytest.approx(pi / 2)         # east
    assert yaw_enu_to_ned(pi / 2) == pytest.approx(0.0)         # north
    assert yaw_enu_to_ned(pi) == pytest.approx(-pi / 2)         # west
    assert yaw_enu_to_ned(-pi / 2) == pi                        # south: exactly pi, the closed end of (-pi, pi]
    assert yaw_enu_to_ned(3 * pi / 2) == pi                     # -pi wraps to +pi, never to -pi
    assert yaw_enu_to_ned(math.radians(30)) == pytest.approx(math.radians(60))
    assert yaw_enu_to_ned(math.radians(-30)) == pytest.approx(math.radians(120))
    assert yaw_enu_to_ned(math.radians(200)) == pytest.approx(math.radians(-110))
    assert yaw_enu_to_ned(math.radians(-200)) == pytest.approx(math.radians(-70))   # 290 wraps to -70
    assert yaw_enu_to_ned(pi / 2 + 6 * pi) == pytest.approx(0.0, abs=1e-12)          # whole turns removed
    assert yaw_enu_to_ned(pi / 2 - 5 * pi) == pytest.approx(pi)                      # 5 half turns: south
    # its own inverse, and ned_to_enu is the same map
    for a in (-3.0, -1.0, 0.2, 1.4, 3.1):
        assert yaw_ned_to_enu(yaw_enu_to_ned(a)) == pytest.approx(a)
        assert yaw_ned_to_enu(a) == pytest.approx(yaw_enu_to_ned(a))
    for a in np.linspace(-20, 20, 81):
        w = yaw_enu_to_ned(float(a))
        assert -pi < w <= pi
        assert math.cos(w) == pytest.approx(math.sin(a), abs=1e-9)   # cos(pi/2 - a) = sin a
        assert math.sin(w) == pytest.approx(math.cos(a), abs=1e-9)


def test_wrap_keeps_zero_and_the_open_end():
    w = frames._wrap
    assert w(0.0) == 0.0
    assert w(math.pi) == math.pi
    assert w(-math.pi) == math.pi
    assert w(2 * math.pi) == pytest.approx(0.0, abs=1e-15)
    assert w(-0.5) == -0.5 and w(0.5) == 0.5
    assert w(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert w(-3 * math.pi / 2) == pytest.approx(math.pi / 2)


# --- geodetic -----------------------------------------------------------------------------------------------------
# Length of one degree (m) on the WGS-84 ellipsoid, published (e.g. Wikipedia "Latitude", table "Length of a degree"):
# latitude -> (one degree of latitude, one degree of longitude)
DEGREE_LENGTHS_M = {0: (110574, 111320), 15: (110649, 107551), 30: (110852, 96486), 45: (111132, 78847),
                    60: (111412, 55800), 75: (111618, 28902)}


@pytest.mark.parametrize("lat", sorted(DEGREE_LENGTHS_M))
def test_tangent_plane_matches_the_published_length_of_a_degree(lat):
    dlat_m, dlon_m = DEGREE_LENGTHS_M[lat]
    home = GeodeticHome(lat_deg=float(lat), lon_deg=10.0, alt_m=100.0)
    # 1 mm of latitude / longitude -> degrees; scaled up it is one degree's length (the table is rounded to 1 m)
    lat1, lon1, alt1 = home.enu_to_geodetic([0.0, 1.0, 0.0])
    assert 1.0 / (lat1 - lat) == pytest.approx(dlat_m, abs=1.0)
    assert lon1 == 10.0 and alt1 == 100.0
    lat2, lon2, _ = home.enu_to_geodetic([1.0, 0.0, 0.0])
    assert lat2 == float(lat)
    assert 1.0 / (lon2 - 10.0) == pytest.approx(dlon_m, abs=1.0)
    # the inverse: a point one degree east and north lies those lengths away (small-angle tangent plane)
    e, n, u = home.geodetic_to_enu(lat + 1e-3, 10.0 + 1e-3, 102.5)
    assert e == pytest.approx(dlon_m * 1e-3, abs=2e-3)
    assert n == pytest.approx(dlat_m * 1e-3, abs=2e-3)
    assert u == pytest.approx(2.5)


def test_tangent_plane_signs_altitude_and_round_trip():
    home = GeodeticHome()  # PX4 SITL's Zurich home
    assert (home.lat_deg, home.lon_deg, home.alt_m) == (47.397742, 8.545594, 488.0)
    assert home.enu_to_geodetic([0, 0, 0]) == (47.397742, 8.545594, 488.0)
    lat, lon, alt = home.enu_to_geodetic([-30.0, 20.0, 1.5])   # 30 m west, 20 m north, 1.5 m up
    assert lat > home.lat_deg and lon < home.lon_deg and alt == pytest.approx(489.5)
    assert home.geodetic_to_enu(lat, lon, alt) == pytest.approx([-30.0, 20.0, 1.5], abs=1e-9)
    south = GeodeticHome(lat_deg=-33.9, lon_deg=151.2, alt_m=0.0)  # southern hemisphere, same signs
    lat, lon, _ = south.enu_to_geodetic([10.0, -10.0, 0.0])
    assert lat < -33.9 and lon > 151.2
    assert south.geodetic_to_enu(lat, lon, -2.0) == pytest.approx([10.0, -10.0, -2.0], abs=1e-9)


def test_equator_radii_are_the_ellipsoid_axes():
    # at the equator the meridian radius is a (1 - e^2) and the prime vertical radius is a
    a, e2 = 6378137.0, 6.69437999014e-3
    home = GeodeticHome(lat_deg=0.0, lon_deg=0.0, alt_m=0.0)
    lat, lon, _ = home.enu_to_geodetic([1000.0, 1000.0, 0.0])
    assert lat == pytest.approx(math.degrees(1000.0 / (a * (1 - e2))), rel=1e-12)
    assert lon == pytest.approx(math.degrees(1000.0 / a), rel=1e-12)
    # at the pole-ward limit 89 deg a metre east is a much larger change in longitude than at the equator
    far = GeodeticHome(lat_deg=89.0, lon_deg=0.0, alt_m=0.0)
    _, lon89, _ = far.enu_to_geodetic([1.0, 0.0, 0.0])
    assert lon89 / math.degrees(1.0 / a) == pytest.approx(1 / math.cos(math.radians(89)), rel=1e-2)


@pytest.mark.parametrize("field,ok,bad", [
    ("lat_deg", (-89.0, 89.0), (-89.0001, 89.0001, 90.0)),
    ("lon_deg", (-180.0, 180.0), (-180.0001, 180.5)),
    ("alt_m", (-500.0, 9000.0), (-500.1, 9000.1)),
])
def test_home_bounds_are_closed_and_named(field, ok, bad):
    for v in ok:
        assert getattr(GeodeticHome(**{field: v}), field) == v
    lo, hi = ok
    for v in (*bad, float("nan"), float("inf"), "47"):
        with pytest.raises(ConfigError) as err:
            GeodeticHome(**{field: v})
        assert str(err.value) == f"home.{field} must be a number in [{lo:g}, {hi:g}], got {v!r}."
    assert getattr(GeodeticHome(**{field: 0}), field) == 0  # an int is a number


# --- atmosphere ---------------------------------------------------------------------------------------------------
# ISA troposphere (ICAO Doc 7488 / US Standard Atmosphere 1976): altitude m -> (pressure hPa, temperature deg C),
# pressure from its published form p0 (1 - L h / T0) ** (g M / (R L)), p0 1013.25 hPa, L 0.0065 K/m, T0 288.15 K,
# g 9.80665, M 0.0289644 kg/mol, R 8.31447 J/(mol K); it agrees with the printed table (500 m 954.6, 1000 m 898.7,
# 2000 m 795.0, 5000 m 540.2 hPa)
ISA = {0: (1013.25, 15.0), 500: (954.61, 11.75), 1000: (898.75, 8.5), 2000: (794.96, 2.0), 5000: (540.21, -17.5),
       -300: (1049.81, 16.95)}


@pytest.mark.parametrize("alt", sorted(ISA))
def test_isa_pressure_and_temperature_from_the_published_table(alt):
    p, t = ISA[alt]
    assert pressure_at_altitude(alt) == pytest.approx(p, abs=0.06)
    assert temperature_at_altitude(alt) == pytest.approx(t, abs=1e-9)


def test_pressure_falls_about_12_hpa_per_100_m_near_the_ground():
    assert pressure_at_altitude(0.0) == 1013.25
    dp = pressure_at_altitude(488.0) - pressure_at_altitude(588.0)
    assert 11.0 < dp < 12.5  # rho g * 100 m = 1.17 kg/m^3 * 9.81 * 100 / 100 = 11.5 hPa
