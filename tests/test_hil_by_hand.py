"""HIL motor scaling (mavlink/hil_motors.py) and sensor message fields (mavlink/hil_sensors.py) by hand: thrust curves
at their ends and their inverses, PWM scaling, refusals; the magnetometer in FRD for hand-placed attitudes, GPS course
and accuracy fields, the state message's units (cm/s, mG, degE7, mm), the distance sensor's fields and covariance
(cm^2 from the rangefinder's sigma law), the flow message's bookkeeping, rate gates, and int16 clamping.

Expected values come from the module docstrings' stated conventions and MAVLink's message definitions, worked out by
hand (attitudes are placed in MuJoCo directly; noise is off).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hil_peers import place_drone, quiet_sensors

from viper_sim.errors import ConfigError
from viper_sim.mavlink import hil_sensors as hs
from viper_sim.mavlink.frames import GeodeticHome, temperature_at_altitude
from viper_sim.mavlink.hil_motors import DEFAULT_EXPO, motor_map
from viper_sim.mavlink.hil_sensors import HilSensorConfig, HilSensors, quat_ned_frd
from viper_sim.sim.airframe import load_airframe
from viper_sim.sim.multirotor import MultiDroneSim
from viper_sim.sim.scene import build_scene

S = math.sqrt(0.5)


# --- motors ---------------------------------------------------------------------------------------------------------
def test_default_expo_per_autopilot():
    assert DEFAULT_EXPO == {"px4": 0.0, "ardupilot": 0.65, "betaflight": 0.5}
    assert motor_map("x500", "px4").expo == 0.0
    assert motor_map("x500", "ardupilot").expo == 0.65
    assert motor_map("x500", "betaflight").expo == 0.5
    assert motor_map("x500", "px4", expo=0.3).expo == 0.3


def test_thrust_curve_ends_and_middle():
    fmax = float(load_airframe("x500").max_thrust)
    assert fmax == pytest.approx(13.0)
    lin = motor_map("x500", "px4")                      # linear
    quad = motor_map("x500", "px4", expo=1.0)           # pure square
    half = motor_map("x500", "betaflight")              # expo 0.5
    order = lin.order
    for m, want in ((lin, 0.5), (quad, 0.25), (half, 0.5 * 0.5 + 0.5 * 0.25)):
        f = m.thrusts_from_unit([0.5, 0.0, 0.0, 0.0])
        assert f[order[0]] == pytest.approx(fmax * want)          # output 1 drives its motor only
        assert f.sum() == pytest.approx(fmax * want)
        assert m.thrusts_from_unit([1.0] * 4) == pytest.approx([fmax] * 4)
        assert m.thrusts_from_unit([0.0] * 4).tolist() == [0.0] * 4
        assert m.thrusts_from_unit([1.5, 1.0 + 1e-9, 7.0, 1e9]) == pytest.approx([fmax] * 4)  # clamped at full
        assert m.thrusts_from_unit([-0.5, -1e-12, float("nan"), float("-inf")]).tolist() == [0.0] * 4
    # only the first four outputs count
    assert lin.thrusts_from_unit([0.2, 0.4, 0.6, 0.8, 1.0, 1.0]).sum() == pytest.approx(fmax * 2.0)


def test_pwm_scaling():
    fmax = 13.0
    m = motor_map("x500", "ardupilot", expo=0.0)
    f = m.thrusts_from_pwm([1000, 1250, 1750, 2000])
    out = [f[k] for k in m.order]                    # back in output order
    assert out == pytest.approx([0.0, 0.25 * fmax, 0.75 * fmax, fmax])
    f = m.thrusts_from_pwm([900, 2100, 1100, 1500, 2000, 2000])
    assert [f[k] for k in m.order] == pytest.approx([0.0, fmax, 0.1 * fmax, 0.5 * fmax])
    a = motor_map("x500", "ardupilot")               # expo 0.65 at u = 0.75
    f = a.thrusts_from_pwm([1750, 1000, 1000, 1000])
    assert f[a.order[0]] == pytest.approx(fmax * (0.35 * 0.75 + 0.65 * 0.5625))


def test_thrust_inverse_by_hand():
    lin = motor_map("x500", "px4")
    assert lin.unit_from_thrust([0.0, 3.25, 6.5, 13.0]) == pytest.approx([0.0, 0.25, 0.5, 1.0])
    assert lin.unit_from_thrust([-1.0, 20.0]) == pytest.approx([0.0, 1.0])         # clipped to 0..1
    sq = motor_map("x500", "px4", expo=1.0)
    assert sq.unit_from_thrust([0.0, 3.25, 13.0, 26.0]) == pytest.approx([0.0, 0.5, 1.0, 1.0])   # sqrt
    half = motor_map("x500", "px4", expo=0.5)
    # 0.5 u + 0.5 u^2 = 0.375 at u = 0.5
    assert half.unit_from_thrust([13.0 * 0.375]) == pytest.approx([0.5])
    ap = motor_map("x500", "ardupilot")
    assert ap.unit_from_thrust([13.0 * (0.35 * 0.2 + 0.65 * 0.04)]) == pytest.approx([0.2])


def test_refusals_name_the_value():
    with pytest.raises(ConfigError) as err:
        motor_map("x500", "inav")
    assert str(err.value) == "autopilot must be one of ('px4', 'ardupilot', 'betaflight'), got 'inav'."
    for bad in (-0.01, 1.01, float("nan"), "0.5"):
        with pytest.raises(ConfigError) as err:
            motor_map("x500", "px4", expo=bad)
        assert str(err.value) == f"motor thrust expo must be a number in [0, 1], got {bad!r}."
    af = load_airframe("x500")
    two_front_right = dataclasses.replace(af, rotor_xy=np.array([[0.17, -0.17], [0.2, -0.1], [-0.17, 0.17],
                                                                 [0.17, 0.17]]))
    with pytest.raises(ConfigError, match="its rotor positions .* are not a quad X"):
        motor_map(two_front_right, "px4")
    mixed = dataclasses.replace(af, yaw_coeff=np.abs(np.asarray(af.yaw_coeff, float)))
    with pytest.raises(ConfigError, match="its rotor spin directions .* are not a quad X"):
        motor_map(mixed, "px4")
    flipped = dataclasses.replace(af, yaw_coeff=-np.asarray(af.yaw_coeff, float))
    assert motor_map(flipped, "px4").spin_reversed and not motor_map(af, "px4").spin_reversed


def test_order_follows_rotor_positions_not_indices():
    af = load_airframe("x500")
    # the asset's M1 front-right, M2 back-right, M3 back-left, M4 front-left (x forward, y left: FR has y < 0)
    xy = np.asarray(af.rotor_xy)
    assert (np.sign(xy).tolist()) == [[1, -1], [-1, -1], [-1, 1], [1, 1]]
    # rotors listed in reverse: the outputs follow them (FR is now index 3, BL index 1, FL index 0, BR index 2)
    rev = dataclasses.replace(af, rotor_xy=xy[::-1].copy(), yaw_coeff=np.asarray(af.yaw_coeff)[::-1].copy())
    assert motor_map(rev, "px4").order == (3, 1, 0, 2)
    m = motor_map("x500", "px4")
    assert (m.airframe, m.autopilot, m.max_thrust) == ("x500", "px4", 13.0)


# --- sensors --------------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def x500():
    return MultiDroneSim(build_scene(None, 1, airframe="x500", timestep=0.002))




def test_config_defaults_and_refusals():
    c = HilSensorConfig()
    assert (c.sensor_rate_hz, c.gps, c.gps_rate_hz, c.gps_noise_m, c.flow_rate_hz, c.state_rate_hz) == (
        250.0, True, 10.0, (0.05, 0.08), 100.0, 250.0)
    assert c.mag_field_ned == (0.2182, 0.0111, 0.4347) and math.hypot(*c.mag_field_ned) == pytest.approx(0.486,
                                                                                                         abs=1e-3)
    with pytest.raises(ConfigError) as err:
        HilSensorConfig(gps_noise_m=(0.1,))
    assert str(err.value) == "hil sensors gps_noise_m must be 2 numbers, got (0.1,)."
    with pytest.raises(ConfigError) as err:
        HilSensorConfig(mag_field_ned=(0.2, 0.0))
    assert str(err.value) == "hil sensors mag_field_ned must be 3 numbers, got (0.2, 0.0)."
    assert hs.FIELDS_UPDATED_ALL_BUT_AIRSPEED == (1 << 10) - 1 + (1 << 11) + (1 << 12)   # bits 0-9, 11, 12
    assert hs.SENSOR_ROTATION_DOWNWARD == 25
    assert hs.G_MG == pytest.approx(0.00980665)


def test_magnetometer_in_frd_for_placed_attitudes(x500):
    n, e, d = 0.2, 0.05, 0.4
    s = HilSensors(x500, 0, None, quiet_sensors(mag_field_ned=(n, e, d)))
    # nose north, level: FRD = NED
    place_drone(x500, (0, 0, 1.0), quat=(S, 0, 0, S))
    assert s.hil_sensor_fields(0)[7:10] == pytest.approx([n, e, d], abs=1e-9)
    # nose west (ENU yaw 180): forward = west, right = north
    place_drone(x500, (0, 0, 1.0), quat=(0, 0, 0, 1.0))
    assert s.hil_sensor_fields(0)[7:10] == pytest.approx([-e, n, d], abs=1e-9)
    # nose north, pitched 30 deg nose up (FLU -30 about left): body x (cos30, 0, -sin30), z (sin30, 0, cos30) in NED
    c30, s30 = math.cos(math.radians(30)), math.sin(math.radians(30))
    q = (S * math.cos(math.radians(-15)), -S * math.sin(math.radians(-15)), S * math.sin(math.radians(-15)),
         S * math.cos(math.radians(-15)))          # qz(90) * qy(-30)
    place_drone(x500, (0, 0, 1.0), quat=q)
    assert s.hil_sensor_fields(0)[7:10] == pytest.approx([n * c30 - d * s30, e, n * s30 + d * c30], abs=1e-9)
    # upside down, nose north (180 about north): right = west, down = up
    place_drone(x500, (0, 0, 1.0), quat=(0, S, S, 0))
    assert s.hil_sensor_fields(0)[7:10] == pytest.approx([n, -e, -d], abs=1e-9)


def test_baro_fields_and_time(x500):
    home = GeodeticHome(lat_deg=10.0, lon_deg=20.0, alt_m=1000.0)
    s = HilSensors(x500, 0, home, quiet_sensors())
    place_drone(x500, (0.5, 0.5, 2.0))
    f = s.hil_sensor_fields(987654321)
    assert len(f) == 16 and f[0] == 987654321
    assert f[12] == pytest.approx(1002.0)                     # pressure altitude, m AMSL
    assert f[10] == pytest.approx(1013.25 * (1 - 0.0065 * 1002.0 / 288.15) ** 5.25588, rel=1e-5)   # hPa
    assert f[11] == 0.0                                       # no differential pressure
    assert f[13] == pytest.approx(15.0 - 0.0065 * 1002.0)
    assert (f[14], f[15]) == (7167, 0)
    # noise on: the altitude moves, seeded, the same for the same seed
    noisy = [HilSensors(x500, 0, home, HilSensorConfig(noise="off", baro_noise_m=0.5, gps_noise_m=(0.0, 0.0),
                                                   seed=3)).hil_sensor_fields(0)[12] for _ in range(2)]
    assert noisy[0] == noisy[1] != pytest.approx(1002.0, abs=1e-6)


def test_imu_fields_are_the_latest_sample_in_frd(x500):
    s = HilSensors(x500, 0, None, quiet_sensors())
    assert s.accel_frd.tolist() == [0.0, 0.0, -9.81] and s.gyro_frd.tolist() == [0.0, 0.0, 0.0]   # before any read
    place_drone(x500, (0, 0, 1.0), rates=(0.5, 0.2, 0.3))
    s.sample_imu(0.004)
    f = s.hil_sensor_fields(0)
    assert f[4:7] == pytest.approx([0.5, -0.2, -0.3], abs=1e-6)
    assert s.gyro_frd == pytest.approx([0.5, -0.2, -0.3], abs=1e-6)
    arr = s.accel_frd
    arr[0] = 99.0
    assert s.accel_frd[0] != 99.0                              # a copy
    # the flow message integrates the gyro between its samples
    s.reset()
    s.sample_imu(0.004)
    s.sample_imu(0.006)
    assert s._flow_gyro == pytest.approx([0.5 * 0.01, -0.2 * 0.01, -0.3 * 0.01], abs=1e-8)


@pytest.mark.parametrize("vel,cog", [((0.0, 0.3, 0.0), 0), ((0.3, 0.3, 0.0), 4500), ((0.2, 0.0, 0.0), 9000),
                                     ((0.0, -0.2, 0.1), 18000), ((-0.1, 0.0, 0.0), 27000),
                                     ((-0.1, 0.1, 0.0), 31500), ((0.03, 0.03, 0.0), 65535),
                                     ((0.0, 0.0, 1.0), 65535)])
def test_gps_course_over_ground(x500, vel, cog):
    s = HilSensors(x500, 0, None, quiet_sensors())
    place_drone(x500, (0, 0, 1.0), vel=vel)
    g = s.hil_gps_fields(0)
    assert g[11] == cog                                       # cdeg from north, clockwise; 65535 when standing
    assert g[7] == round(math.hypot(vel[0], vel[1]) * 100)   # ground speed cm/s
    assert g[8:11] == (round(vel[1] * 100), round(vel[0] * 100), round(-vel[2] * 100))   # vn, ve, vd


def test_gps_fix_accuracy_and_position_units(x500):
    home = GeodeticHome()
    s = HilSensors(x500, 0, home, quiet_sensors())
    place_drone(x500, (3.0, -4.0, 1.25))
    g = s.hil_gps_fields(555)
    assert len(g) == 15 and g[0] == 555 and g[1] == 3 and g[12] == 10          # 3D fix, 10 satellites
    assert (g[5], g[6]) == (1, 1)                              # no noise: 1 cm, the floor
    lat, lon, alt = home.enu_to_geodetic([3.0, -4.0, 1.25])
    assert (g[2], g[3], g[4]) == (round(lat * 1e7), round(lon * 1e7), round(alt * 1000))
    assert g[4] == 489250                                      # mm AMSL
    assert g[2] < round(home.lat_deg * 1e7) and g[3] > round(home.lon_deg * 1e7)   # south and east of home
    s2 = HilSensors(x500, 0, home, HilSensorConfig(noise="off", baro_noise_m=0.0, gps_noise_m=(0.5, 2.0)))
    g2 = s2.hil_gps_fields(0)
    assert (g2[5], g2[6]) == (50, 200)                         # eph, epv: cm
    assert g2[2] != g[2] or g2[3] != g[3]                      # the noise moves the fix


def test_state_message_units(x500):
    home = GeodeticHome()
    s = HilSensors(x500, 0, home, quiet_sensors())
    place_drone(x500, (1.0, 2.0, 0.5), quat=(S, 0, 0, S), vel=(0.3, -0.4, 1.2), rates=(0.1, 0.2, 0.3))
    st = s.hil_state_fields(42)
    assert st[0] == 42
    assert st[1] == pytest.approx([1.0, 0.0, 0.0, 0.0], abs=1e-9)   # nose north, level: NED identity
    assert st[2:5] == pytest.approx((0.1, -0.2, -0.3))             # FRD rates
    lat, lon, alt = home.enu_to_geodetic([1.0, 2.0, 0.5])
    assert st[5:8] == (round(lat * 1e7), round(lon * 1e7), round(alt * 1000))
    assert st[8:11] == (-40, 30, -120)                             # vn, ve, vd cm/s
    assert st[11] == st[12] == 130                                 # |v| = 1.3 m/s, cm/s
    assert st[13:16] == (0, 0, -1000)                              # -9.81 m/s^2 = -1000.3 mG, rounded


def test_int16_and_cm_clamp_to_the_symmetric_range():
    assert hs._int16(32767.4) == 32767 and hs._int16(40000.0) == 32767
    assert hs._int16(-40000.0) == -32767 and hs._int16(-32767.0) == -32767
    assert hs._int16(-12.6) == -13 and hs._int16(0.4) == 0
    assert hs._cm_s(1.234) == 123 and hs._cm_s(-0.256) == -26 and hs._cm_s(500.0) == 32767
    with pytest.raises(ValueError):
        hs._int16(float("nan"))


def test_closed_form_quaternion_of_known_attitudes():
    assert quat_ned_frd([1.0, 0.0, 0.0, 0.0]) == pytest.approx([S, 0, 0, S])       # nose east: heading 90
    assert quat_ned_frd(np.array([S, 0.0, 0.0, S])) == pytest.approx([1.0, 0, 0, 0])  # nose north
    assert quat_ned_frd([0.0, 0.0, 0.0, 1.0]) == pytest.approx([S, 0, 0, -S])       # nose west: heading -90
    q = quat_ned_frd([0.0, 0.0, 0.0, -1.0])
    assert q[0] >= 0 and q == pytest.approx([S, 0, 0, -S])                          # the same, w kept >= 0


def test_rate_gates_fire_at_their_period_and_catch_up_once():
    due = hs._Due(10.0)
    assert due(0.0)
    assert not due(0.05) and not due(0.0999)
    assert due(0.1 - 1e-10)                     # within a nanosecond counts as due
    assert not due(0.15)
    assert due(0.2)
    assert due(1.0)                             # a jump: fires once...
    assert not due(1.01) and not due(1.049)     # ...then waits half a period at least, no burst
    assert due(1.05)
    due.reset()
    assert due(0.0)


def test_distance_sensor_fields(x500):
    s = HilSensors(x500, 0, None, quiet_sensors())
    assert s.max_range_cm == 400
    place_drone(x500, (0, 0, 3.061))                 # the sensor sits 6.1 cm below the IMU: 3.0 m to the floor
    s.read_range()
    d = s.distance_sensor_fields(77)
    assert d[0] == 77 and d[1] == 1 and d[2] == 400 and d[3] == 300
    assert (d[4], d[5], d[6]) == (0, 0, 25)
    # covariance cm^2 from the sigma law std_a (1 + exp(k (d - d_a))), k = ln(std_b / std_a) / (d_b - d_a)
    k = math.log(0.2 / 0.0025) / 1.5
    sigma_cm = 0.25 * (1 + math.exp(k * 0.5))
    assert d[7] == round(sigma_cm ** 2) == 2
    assert d[11] == 100
    place_drone(x500, (0, 0, 5.0))                  # beyond 4 m: invalid, max + 1, covariance unknown
    s.read_range()
    d = s.distance_sensor_fields(78)
    assert (d[3], d[7], d[11]) == (401, 255, 1)
    assert s.ardupilot_frame(0.0)["rng_1"] == -1.0


def test_flow_message_bookkeeping(x500):
    home = GeodeticHome(alt_m=488.0)
    s = HilSensors(x500, 0, home, quiet_sensors())
    place_drone(x500, (0, 0, 1.061))                # range 1.0 m, hovering still
    s.read_range()
    s.sample_imu(0.01)
    f = s.hil_optical_flow_fields(20000)
    assert f[0] == 20000 and f[1] == 0 and f[2] == 20000       # integrated since t = 0: 20 ms
    assert f[8] == round(temperature_at_altitude(488.0) * 100) == 1183   # centi-degrees
    assert f[10] == 0 and f[11] == pytest.approx(1.0, abs=1e-6)
    f = s.hil_optical_flow_fields(30000)
    assert f[2] == 10000                                      # since the last message
    assert f[5:8] == (0.0, 0.0, 0.0)                          # the gyro integral was handed over and cleared
    f = s.hil_optical_flow_fields(30000)
    assert f[2] == 100                                        # never a zero integration time: 0.1 ms
    place_drone(x500, (0, 0, 5.0))
    s.read_range()
    assert s.hil_optical_flow_fields(40000)[11] == -1.0       # no range: -1


def test_ardupilot_frame_fields(x500):
    s = HilSensors(x500, 0, None, quiet_sensors())
    place_drone(x500, (1.0, 2.0, 0.5), quat=(S, 0, 0, S), vel=(0.3, -0.2, 0.1), rates=(0.1, 0.2, 0.3))
    s.sample_imu(0.004)
    s.read_range()
    fr = s.ardupilot_frame(12.5)
    assert fr["timestamp"] == 12.5
    assert fr["position"] == pytest.approx([2.0, 1.0, -0.5]) and fr["velocity"] == pytest.approx([-0.2, 0.3, -0.1])
    assert fr["quaternion"] == pytest.approx([1.0, 0, 0, 0], abs=1e-9)
    assert fr["imu"]["gyro"] == pytest.approx([0.1, -0.2, -0.3], abs=1e-6)
    assert fr["rng_1"] == pytest.approx(0.5 - 0.061, abs=1e-6)


def test_noise_presets_and_seeded_streams(x500):
    from viper_sim.estimation.flow_sensor import FlowNoise
    from viper_sim.sim.imu import ImuNoise
    from viper_sim.sim.rangefinder import RangeNoise

    assert hs._noise_preset("full") == (ImuNoise(), FlowNoise(), RangeNoise())
    assert hs._noise_preset("white") == (ImuNoise.white_only(), FlowNoise.white_only(), RangeNoise())
    assert hs._noise_preset("off") == (ImuNoise.off(), FlowNoise.off(), RangeNoise.off())
    place_drone(x500, (1.0, 1.0, 1.0))

    def fix(seed):
        cfg = HilSensorConfig(noise="off", baro_noise_m=0.0, gps_noise_m=(0.5, 0.5), seed=seed)
        return HilSensors(x500, 0, None, cfg).hil_gps_fields(0)[2:5]

    assert fix(1) == fix(1) and fix(1) != fix(2)              # the same seed, the same noise; another seed, another


def test_flow_quality_follows_the_texture(x500):
    place_drone(x500, (0, 0, 1.061), vel=(0.2, 0, 0))
    # noise off: no texture dropout, the quality is the texture's; the full preset drops a flow below 0.35
    for noise, texture, quality in (("off", 1.0, 255), ("off", 0.5, 128), ("off", 0.2, 51), ("full", 0.2, 0),
                                    ("full", 0.3, 0), ("full", 1.0, 255)):
        s = HilSensors(x500, 0, None, HilSensorConfig(noise=noise, baro_noise_m=0.0, gps_noise_m=(0.0, 0.0),
                                                      texture_quality=texture))
        s.read_range()
        s.sample_imu(0.01)
        assert s.hil_optical_flow_fields(10000)[9] == quality, (noise, texture)   # 255 * quality, 0 invalid


def test_flow_is_body_velocity_over_height_above_the_configured_floor(x500):
    # nose north (ENU yaw 90), flying north at 0.5 m/s, 1.5 m up over a floor at 0.5 m: 1 m to the floor;
    # forward motion is +y flow (MAVLink), 0.5 rad/s for 10 ms
    s = HilSensors(x500, 0, None, quiet_sensors(floor_z=0.5))
    place_drone(x500, (0.0, 0.0, 1.5), quat=(S, 0, 0, S), vel=(0.0, 0.5, 0.0))
    s.sample_imu(0.01)
    f = s.hil_optical_flow_fields(10000)
    assert f[4] == pytest.approx(0.5 * 0.01, rel=1e-6) and f[3] == pytest.approx(0.0, abs=1e-9)
    # the same flight over the ground floor (1.5 m): a third less flow
    s = HilSensors(x500, 0, None, quiet_sensors())
    s.sample_imu(0.01)
    assert s.hil_optical_flow_fields(10000)[4] == pytest.approx(0.5 / 1.5 * 0.01, rel=1e-6)


# ---------------------------------------------------------------- survivors of the mutation run (fourth session)


def test_spin_reversed_is_a_bool_both_ways():
    af = load_airframe("x500")
    flipped = dataclasses.replace(af, yaw_coeff=-np.asarray(af.yaw_coeff, float))
    assert motor_map(af, "px4").spin_reversed is False
    assert motor_map(flipped, "ardupilot").spin_reversed is True


@pytest.mark.parametrize("expo", [0.0, 1e-9, 1e-6, 0.65, 1.0])
def test_unit_from_thrust_inverts_the_curve_near_linear_too(expo):
    """u -> f = F ((1 - e) u + e u^2) -> u again, to 1e-9 of full command, down to e = 1e-9 (where the
    quadratic formula's cancellation loses about 1e-8 and the linear shortcut is off by e u^2 only)."""
    m = motor_map("x500", "px4", expo=expo)
    u = np.array([0.1, 0.5, 0.9, 1.0])
    f = m.max_thrust * ((1 - expo) * u + expo * u * u)
    assert m.unit_from_thrust(f) == pytest.approx(u, abs=1e-9)


def test_a_rotor_with_a_zero_yaw_coefficient_is_refused_for_both_spin_directions():
    # A zero reaction torque names no spin direction: refused when the airframe is made, whichever rotor and
    # whichever way the others turn (before, a zero on a clockwise rotor was accepted and on a counter-clockwise
    # one refused by motor_map).
    af = load_airframe("crazyflie2")
    for k in range(4):
        coeff = np.asarray(af.yaw_coeff, float).copy()
        coeff[k] = 0.0
        with pytest.raises(ConfigError, match=rf"motor {k + 1}'s yaw torque per newton is 0;"):
            dataclasses.replace(af, yaw_coeff=coeff)
    coeff = np.asarray(af.yaw_coeff, float).copy()
    coeff[2] = np.nan  # no spin direction either
    with pytest.raises(ConfigError, match=r"motor 3's yaw torque per newton is nan;"):
        dataclasses.replace(af, yaw_coeff=coeff)


# --- fifth session (issue 27's mutation run) -------------------------------------------------------------------------
# Written for survivors of the run of 18 December 15:05 (80a5ea0), each checked against its mutants in the kept copy.

def test_the_sensor_period_is_one_over_the_rate(x500):
    assert HilSensors(x500, 0, None, quiet_sensors(sensor_rate_hz=200.0)).dt == pytest.approx(0.005)


def test_magnetometer_in_frd_for_a_general_attitude(x500):
    from scipy.spatial.transform import Rotation
    n, e, d = 0.2, 0.05, 0.4
    s = HilSensors(x500, 0, None, quiet_sensors(mag_field_ned=(n, e, d)))
    rot = Rotation.from_euler("zyx", [37.0, -21.0, 48.0], degrees=True)  # body FLU -> world ENU, no zero entry
    place_drone(x500, (0, 0, 1.0), quat=tuple(np.roll(rot.as_quat(), 1)))
    flu = rot.as_matrix().T @ np.array([e, n, -d])  # the field in ENU is (east, north, up)
    assert s.hil_sensor_fields(0)[7:10] == pytest.approx([flu[0], -flu[1], -flu[2]], abs=1e-9)


def test_each_accelerometer_axis_reaches_its_own_field(x500):
    s = HilSensors(x500, 0, None, quiet_sensors())
    s.imu.read = lambda dt: (np.array([0.1, 0.2, 0.3]), np.array([1.0, 2.0, 3.0]))  # FLU gyro, accel
    s.sample_imu(0.004)
    f = s.hil_sensor_fields(0)
    assert f[1:4] == pytest.approx([1.0, -2.0, -3.0]) and f[4:7] == pytest.approx([0.1, -0.2, -0.3])
    st = s.hil_state_fields(0)
    assert st[13:16] == (round(1.0 / hs.G_MG), round(-2.0 / hs.G_MG), round(-3.0 / hs.G_MG))  # mG, FRD


def test_the_ground_speed_field_clamps_at_its_uint16_top(x500):
    s = HilSensors(x500, 0, None, quiet_sensors())
    place_drone(x500, (0, 0, 1.0), vel=(700.0, 0.0, 0.0))
    assert s.hil_state_fields(0)[11:13] == (65535, 65535)
    place_drone(x500, (0, 0, 1.0), vel=(3.0, 4.0, 0.0))
    assert s.hil_state_fields(0)[11:13] == (500, 500)


def test_baro_noise_is_added_to_the_altitude(x500):
    home = GeodeticHome(lat_deg=10.0, lon_deg=20.0, alt_m=1000.0)
    place_drone(x500, (0.5, 0.5, 2.0))
    for seed in range(5):
        alt = HilSensors(x500, 0, home, HilSensorConfig(noise="off", baro_noise_m=0.5, gps_noise_m=(0.0, 0.0),
                                                        seed=seed)).hil_sensor_fields(0)[12]
        assert alt != 1002.0 and abs(alt - 1002.0) < 2.5  # within 5 sigma of the true 1002 m


def test_gps_noise_with_only_a_vertical_sigma(x500):
    home = GeodeticHome(lat_deg=10.0, lon_deg=20.0, alt_m=1000.0)
    place_drone(x500, (0.0, 0.0, 2.0))
    exact = HilSensors(x500, 0, home, quiet_sensors()).hil_gps_fields(0)
    vert = HilSensors(x500, 0, home, HilSensorConfig(noise="off", baro_noise_m=0.0, gps_noise_m=(0.0, 0.5)))
    vert = vert.hil_gps_fields(0)
    assert vert[2:4] == exact[2:4]  # latitude and longitude exact
    assert vert[4] != exact[4] and abs(vert[4] - exact[4]) < 2500  # altitude (mm) moved, within 5 sigma


def test_the_range_and_flow_noise_follow_the_seed(x500):
    place_drone(x500, (0.0, 0.0, 1.0))

    def draws(seed):
        s = HilSensors(x500, 0, None, HilSensorConfig(noise="full", seed=seed))
        return s.read_range(), s.flow.model.scale_error

    assert draws(3) == draws(3)
    a, b = draws(3), draws(4)
    assert a[0] != b[0] and a[1] != b[1]


def test_the_distance_sensor_quaternion_is_unknown_zeros(x500):
    s = HilSensors(x500, 0, None, quiet_sensors())
    place_drone(x500, (0, 0, 1.0))
    s.read_range()
    assert s.distance_sensor_fields(0)[10] == [0.0, 0.0, 0.0, 0.0]
