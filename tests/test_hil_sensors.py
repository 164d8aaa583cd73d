"""HIL message content without sockets: motor maps, sensor frames and units, servo packets, pacing."""

import math
import struct

import numpy as np
import pytest
from hil_peers import place_drone, quiet_sensors

from viper_sim.errors import ConfigError
from viper_sim.mavlink.ardupilot_bridge import parse_servo_packet
from viper_sim.mavlink.frames import GeodeticHome, pressure_at_altitude
from viper_sim.mavlink.hil_motors import motor_map
from viper_sim.mavlink.hil_sensors import HilSensorConfig, HilSensors
from viper_sim.mavlink.px4_bridge import Px4BridgeConfig, RealtimePacer
from viper_sim.sim.multirotor import MultiDroneSim
from viper_sim.sim.scene import build_scene


def test_motor_map_order_scaling_and_spin():
    m = motor_map("x500", "px4")
    # outputs 1..4 = FR, BL, FL, BR -> airframe M1 FR, M3 BL, M4 FL, M2 BR (0-based 0, 2, 3, 1)
    assert m.order == (0, 2, 3, 1) and not m.spin_reversed
    f = m.thrusts_from_unit([1.0, 0.5, 0.25, 0.0] + [1.0] * 12)
    assert f == pytest.approx([13.0, 0.0, 6.5, 3.25])
    assert m.thrusts_from_unit([float("nan"), -1.0, 2.0, 0.5]) == pytest.approx([0.0, 6.5, 0.0, 13.0])
    a = motor_map("x500", "ardupilot")  # MOT_THST_EXPO 0.65
    assert a.thrusts_from_pwm([1500, 1000, 2000, 900])[0] == pytest.approx(13.0 * (0.35 * 0.5 + 0.65 * 0.25))
    assert a.thrusts_from_pwm([1500, 1000, 2000, 900])[1:] == pytest.approx([0.0, 0.0, 13.0])  # M2, M3, M4
    u = np.array([0.1, 0.4, 0.7, 1.0])
    assert a.unit_from_thrust(a.thrusts_from_unit(u)[list(a.order)]) == pytest.approx(u)
    assert motor_map("crazyflie2", "px4").spin_reversed  # its M1 turns clockwise, PX4's output 1 does not
    with pytest.raises(ConfigError, match="autopilot"):
        motor_map("x500", "inav")  # not an autopilot the bridges speak to


@pytest.fixture
def x500():
    scene = build_scene(None, 1, airframe="x500", timestep=0.002)
    return MultiDroneSim(scene)




def test_hil_sensor_at_rest_frd_mag_baro(x500):
    home = GeodeticHome()
    s = HilSensors(x500, 0, home, quiet_sensors())
    x500.reset()
    x500.step(250)  # settled on the floor (0.5 s)
    accel, gyro = s.read_imu(0.004)
    assert accel == pytest.approx([0.0, 0.0, -9.81], abs=0.02)  # specific force points up: -z in FRD
    assert gyro == pytest.approx([0, 0, 0], abs=1e-3)
    f = s.hil_sensor_fields(123456)
    assert f[0] == 123456 and f[14] == 7167 and f[15] == 0  # everything but airspeed, id 0
    # yaw 0 in ENU faces east: body x = east, body y (right) = south, z down
    n, e, d = HilSensorConfig().mag_field_ned
    assert f[7:10] == pytest.approx([e, -n, d], abs=1e-3)
    z = x500.truth().position[0, 2]
    assert f[12] == pytest.approx(home.alt_m + z)
    assert f[10] == pytest.approx(pressure_at_altitude(home.alt_m + z))
    assert f[13] == pytest.approx(15.0 - 0.0065 * (home.alt_m + z))


def test_gyro_signs_under_known_rotations(x500):
    s = HilSensors(x500, 0, None, quiet_sensors())
    # FLU +x (right wing down... left side up) is FRD +x; FLU +y (nose down) is FRD -y; FLU +z (yaw left) is FRD -z
    place_drone(x500, (0, 0, 1.0), rates=(0.5, 0.2, 0.3))
    _, gyro = s.read_imu(0.004)
    assert gyro == pytest.approx([0.5, -0.2, -0.3], abs=1e-6)
    _, _, _, rates = s.truth_ned()
    assert rates == pytest.approx([0.5, -0.2, -0.3])


def test_ned_vs_enu_positions_velocities_gps_state(x500):
    home = GeodeticHome()
    s = HilSensors(x500, 0, home, quiet_sensors())
    place_drone(x500, (1.0, 2.0, 0.5), vel=(0.3, -0.2, 0.1))
    p, v, q, _ = s.truth_ned()
    assert p == pytest.approx([2.0, 1.0, -0.5]) and v == pytest.approx([-0.2, 0.3, -0.1])
    assert q == pytest.approx([math.sqrt(0.5), 0, 0, math.sqrt(0.5)])  # facing east: NED heading 90 deg
    gps = s.hil_gps_fields(1000)
    assert gps[1] == 3  # 3D fix
    lat, lon, alt = home.enu_to_geodetic((1.0, 2.0, 0.5))
    assert gps[2] == round(lat * 1e7) and gps[3] == round(lon * 1e7) and gps[4] == round(alt * 1000)
    assert gps[2] > round(home.lat_deg * 1e7) and gps[3] > round(home.lon_deg * 1e7)  # north and east of home
    assert gps[8:11] == (-20, 30, -10)  # vn, ve, vd cm/s
    state = s.hil_state_fields(1000)
    assert state[8:11] == (-20, 30, -10)
    frame = s.ardupilot_frame(1.0)
    assert frame["position"] == pytest.approx([2.0, 1.0, -0.5])
    assert frame["velocity"] == pytest.approx([-0.2, 0.3, -0.1])


def test_flow_and_distance_messages(x500):
    s = HilSensors(x500, 0, None, quiet_sensors())
    # 1 m up, flying forward (body x) at 0.5 m/s, level: flow about +y (MAVLink: +x motion -> +y flow)
    place_drone(x500, (0, 0, 1.0), vel=(0.5, 0, 0))
    s.read_imu(0.01)
    s.read_range()
    d = s.distance_sensor_fields(10)
    assert d[6] == 25 and d[11] == 100  # downward, valid
    assert d[3] == pytest.approx(100 * (1.0 - 0.061), abs=1)  # the sensor sits 6.1 cm below the IMU
    s._flow_t0 = 0.0
    flow = s.hil_optical_flow_fields(10000)
    assert flow[2] == 10000  # integration time, us
    assert flow[4] == pytest.approx(0.5 * 0.01, rel=1e-6) and flow[3] == pytest.approx(0.0, abs=1e-9)
    assert flow[9] == 255 and flow[11] == pytest.approx(0.939, abs=0.002)
    # moving right (FRD +y = ENU -y when facing east... here facing east so body y is north): -x flow
    place_drone(x500, (0, 0, 1.0), vel=(0, -0.4, 0))  # ENU -y = south = body right when facing east
    s.read_imu(0.01)
    flow = s.hil_optical_flow_fields(20000)
    assert flow[3] == pytest.approx(-0.4 * 0.01, rel=1e-6)
    # pure roll rate p: +x flow and +x integrated gyro
    place_drone(x500, (0, 0, 1.0), rates=(0.3, 0, 0))
    s.read_imu(0.01)
    flow = s.hil_optical_flow_fields(30000)
    assert flow[3] == pytest.approx(0.3 * 0.01, rel=1e-6) and flow[5] == pytest.approx(0.3 * 0.01, rel=1e-6)
    # on the floor the range is invalid: flagged, max + 1
    place_drone(x500, (0, 0, 0.05))
    s.read_range()
    d = s.distance_sensor_fields(40)
    assert d[11] == 1 and d[3] == d[2] + 1


def test_servo_packets_parse_and_reject():
    pwm16 = list(range(1000, 1016))
    ok16 = parse_servo_packet(struct.pack("<HHI16H", 18458, 400, 7, *pwm16))
    assert (ok16.frame_rate, ok16.frame_count, ok16.pwm[:2]) == (400, 7, (1000, 1001))
    assert len(struct.pack("<HHI16H", 18458, 400, 7, *pwm16)) == 40
    ok32 = parse_servo_packet(struct.pack("<HHI32H", 29569, 1200, 9, *([1500] * 32)))
    assert ok32.frame_count == 9 and len(ok32.pwm) == 32
    assert parse_servo_packet(struct.pack("<HHI16H", 29569, 400, 7, *pwm16)) is None  # magic/size mismatch
    assert parse_servo_packet(struct.pack("<HHI16H", 12345, 400, 7, *pwm16)) is None
    assert parse_servo_packet(struct.pack("<HHI16H", 18458, 0, 7, *pwm16)) is None  # zero frame rate
    assert parse_servo_packet(b"\x1a\x48short") is None


class FakeClock:
    def __init__(self):
        self.t = 100.0
        self.sleeps = []

    def __call__(self):
        return self.t

    def sleep(self, s):
        self.sleeps.append(s)
        self.t += s


def test_realtime_pacer_with_fake_clock():
    clock = FakeClock()
    pacer = RealtimePacer(0.004, clock, clock.sleep, max_lag=0.1)
    starts = []
    for k in range(10):
        pacer.wait()
        starts.append(clock.t)
        clock.t += 0.001  # each step takes 1 ms of work
    assert np.diff(starts) == pytest.approx([0.004] * 9)  # paced at the sensor period
    clock.t += 0.010  # a 10 ms hiccup: the next steps run at once to catch up
    before = len(clock.sleeps)
    pacer.wait()
    pacer.wait()
    assert len(clock.sleeps) == before and pacer.overruns == 0
    clock.t += 1.0  # far behind: the backlog is dropped, counted, not raced through
    pacer.wait()
    assert pacer.overruns == 1
    t0 = clock.t
    pacer.wait()
    assert clock.t == pytest.approx(t0 + 0.004)


def test_serial_config_needs_realtime():
    with pytest.raises(ConfigError, match="real time"):
        Px4BridgeConfig(serial="serial:/dev/ttyACM0:921600")
    with pytest.raises(ConfigError, match="serial connection"):
        Px4BridgeConfig(serial="udpin:127.0.0.1:14550", lockstep=False)
    assert Px4BridgeConfig(serial="serial:/dev/ttyACM0:921600", lockstep=False).lockstep is False
    with pytest.raises(ConfigError, match="noise"):
        HilSensorConfig(noise="loud")


def test_closed_form_quaternion_matches_frames():
    from viper_sim.mavlink.frames import quat_enu_flu_to_ned_frd
    from viper_sim.mavlink.hil_sensors import quat_ned_frd

    rng = np.random.default_rng(3)
    for q in rng.normal(size=(50, 4)):
        q /= np.linalg.norm(q)
        assert quat_ned_frd(q) == pytest.approx(quat_enu_flu_to_ned_frd(q), abs=1e-9)


def test_fast_framing_is_byte_identical_to_pymavlink(x500):
    from viper_sim.mavlink import px4_bridge as pb

    s = HilSensors(x500, 0, None, HilSensorConfig())
    place_drone(x500, (1.0, 2.0, 0.7), vel=(0.3, -0.2, 0.1), rates=(0.1, 0.2, 0.3))
    s.read_imu(0.004)
    s.read_range()
    framer = pb.Mav2Framer(1, 51)
    mav = pb.mavlink.MAVLink(None, srcSystem=1, srcComponent=51)
    cases = [
        (pb._SENSOR, s.hil_sensor_fields(4000), mav.hil_sensor_encode),
        (pb._GPS, s.hil_gps_fields(4000), mav.hil_gps_encode),
        (pb._DIST, s.distance_sensor_fields(4), mav.distance_sensor_encode),
        (pb._FLOW, s.hil_optical_flow_fields(4000), mav.hil_optical_flow_encode),
        (pb._STATE, s.hil_state_fields(4000), mav.hil_state_quaternion_encode),
    ]
    for seq, (cls, fields, encode) in enumerate(cases):
        mav.seq = seq
        assert framer.pack(cls, *pb._wire_order(cls, fields)) == encode(*fields).pack(mav), cls.__name__
    packet = mav.hil_actuator_controls_encode(123, [0.25] * 4 + [0.0] * 12, 128, 1).pack(mav)
    assert pb.decode_actuator_frame(packet) == (123, 1, (0.25,) * 4 + (0.0,) * 12, 128)
    bad = bytearray(packet)
    bad[12] ^= 1
    assert pb.decode_actuator_frame(bytes(bad)) is None and pb.decode_actuator_frame(packet + b"x") is None
